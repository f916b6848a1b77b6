//! Where a recording goes: `.rrd` files in parts, and the web viewer served from this process.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::params::*;

/// A `.rrd` file sink (with the footer that indexes it, unless `footer` is false).
pub fn file_sink(path: &Path, footer: bool) -> anyhow::Result<rerun::sink::FileSink> {
    rerun::sink::FileSink::with_options(
        path,
        rerun::sink::FileSinkOptions {
            write_footer: footer,
        },
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// A recording saved in parts (see [`Params::part_minutes`]).
pub(crate) struct Parts {
    /// The parts written so far, the first first.
    pub(crate) written: Vec<PathBuf>,
    /// How often a new part starts.
    pub(crate) every: Duration,
    /// When the current part started.
    pub(crate) since: std::time::Instant,
}

impl Parts {
    pub(crate) fn next_path(&self) -> PathBuf {
        beamflow_kit::recording_part(&self.written[0], self.written.len() + 1)
    }
}

/// A port of `bind` that is free now (the OS's pick), for a server that needs a number.
pub(crate) fn free_port(bind: &str) -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind((bind, 0))
        .map_err(|e| anyhow::anyhow!("finding a free port on {bind}: {e}"))?;
    Ok(listener.local_addr()?.port())
}

/// The gRPC server the recording streams to and the web viewer's HTTP server, and the URL that
/// opens the viewer on that stream.
pub(crate) fn serve_web(
    builder: rerun::RecordingStreamBuilder,
    w: &WebSink,
) -> anyhow::Result<(
    rerun::RecordingStream,
    Box<dyn std::any::Any + Send>,
    String,
)> {
    let grpc_port = match w.grpc_port {
        0 => free_port(&w.bind)?,
        p => p,
    };
    let rec = builder
        .serve_grpc_opts(
            &w.bind,
            grpc_port,
            rerun::ServerOptions {
                memory_limit: rerun::MemoryLimit::from_bytes(w.history_mb * 1_000_000),
                ..Default::default()
            },
        )
        .map_err(|e| anyhow::anyhow!("serving gRPC on {}:{grpc_port}: {e}", w.bind))?;
    let host = match w.bind.as_str() {
        "0.0.0.0" | "::" => "127.0.0.1",
        other => other,
    };
    let proxy = format!("rerun+http://{host}:{grpc_port}/proxy");
    let server = rerun::serve_web_viewer(rerun::web_viewer::WebViewerConfig {
        bind_ip: w.bind.clone(),
        web_port: w.web_port.into(),
        connect_to: vec![proxy.clone()],
        open_browser: false,
        ..Default::default()
    })
    .map_err(|e| anyhow::anyhow!("serving the web viewer on {}:{}: {e}", w.bind, w.web_port))?;
    let url = format!("{}/?url={}", server.server_url(), percent_encode(&proxy));
    Ok((rec, Box::new(server), url))
}

/// Percent-encodes everything but ASCII letters and digits (as the viewer's own URLs do).
pub(crate) fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}
