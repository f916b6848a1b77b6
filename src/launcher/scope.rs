//! The run's Zenoh scope: an isolated router on a free loopback port (no multicast), or the
//! user's own network.

use std::path::PathBuf;

use anyhow::Context;
use beamflow_kit::{ZenohScope, open_session};

/// Picks a free TCP port on loopback.
pub(super) fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("binding a loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Opens the run's Zenoh session: an isolated router on loopback, or the user's network.
///
/// With `secrets`, the router admits only the run's identities (user/password) and lets each
/// touch only its keys (the generated access-control list): [`super::secure`].
///
/// With `listen`, the router also listens on those endpoints (reachable addresses), where the
/// daemons of other machines and the nodes they start join the scope.
pub(super) async fn open_scope(
    zenoh_config: Option<PathBuf>,
    secrets: Option<&super::secure::Secrets>,
    listen: &[String],
) -> anyhow::Result<(ZenohScope, zenoh::Session)> {
    if let Some(path) = zenoh_config {
        let scope = ZenohScope::ConfigFile(path.to_string_lossy().into_owned());
        let session = open_session(&scope).await?;
        return Ok((scope, session));
    }
    let mut last_error = None;
    for _ in 0..5 {
        let port = free_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut config = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))
        };
        set(&mut config, "mode", "\"router\"")?;
        let endpoints: Vec<&str> = std::iter::once(endpoint.as_str())
            .chain(listen.iter().map(String::as_str))
            .collect();
        set(
            &mut config,
            "listen/endpoints",
            &serde_json::to_string(&endpoints)?,
        )?;
        set(&mut config, "scouting/multicast/enabled", "false")?;
        beamflow_kit::tx_queue(&mut config)
            .map_err(|e| anyhow::anyhow!("zenoh config transport/link/tx/queue: {e}"))?;
        if let Some(s) = secrets {
            set(
                &mut config,
                "transport/auth/usrpwd/dictionary_file",
                &serde_json::to_string(&s.dictionary())?,
            )?;
            set(&mut config, "access_control", &s.acl.to_string())?;
        }
        match zenoh::open(config).await {
            Ok(session) => return Ok((ZenohScope::Connect(vec![endpoint]), session)),
            Err(e) => last_error = Some(e.to_string()),
        }
    }
    anyhow::bail!(
        "could not open an isolated Zenoh scope on loopback: {}",
        last_error.unwrap_or_default()
    )
}
