//! End to end in a real browser: the tracking dataflow with `--rerun web`, the web viewer served
//! by the mirror itself, opened in headless Chromium (Debian's `chromium`, driven over the
//! DevTools protocol by `tests/py/screenshot.py`); the screenshot must show the viewer with the
//! arm drawn — the links' orange capsules — not a blank or loading page.
//!
//! Needs `chromium` (or `BEAMFLOW_CHROMIUM`) and the Python packages of
//! `tests/python-requirements.txt` (`./scripts/test` installs them). Without a browser the test
//! says so and passes, unless `BEAMFLOW_REQUIRE_CHROMIUM=1` (set by `.ci/run`, which installs
//! it).

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::*;

/// The links' colour in the mirror (`Capsules3D` of `…/arm/links`).
const ARM_RGB: [u8; 3] = [255, 140, 0];

fn chromium() -> Option<String> {
    let chromium = std::env::var("BEAMFLOW_CHROMIUM").unwrap_or_else(|_| "chromium".to_owned());
    let ok = Command::new(&chromium)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(chromium);
    }
    assert!(
        std::env::var("BEAMFLOW_REQUIRE_CHROMIUM").as_deref() != Ok("1"),
        "BEAMFLOW_REQUIRE_CHROMIUM=1 but `{chromium}` does not run (apt-get install chromium)"
    );
    None
}

/// Pixels of `png` within `tol` of `rgb` in every channel, and the number of distinct colours.
fn colour_stats(png: &[u8], rgb: [u8; 3], tol: u8) -> (usize, usize, (u32, u32)) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size().expect("png size")];
    let info = reader.next_frame(&mut buf).expect("png frame");
    let channels = info.color_type.samples();
    assert!(channels >= 3, "a colour screenshot: {:?}", info.color_type);
    let mut near = 0;
    let mut colours = std::collections::HashSet::new();
    for px in buf[..info.buffer_size()].chunks_exact(channels) {
        if (0..3).all(|c| px[c].abs_diff(rgb[c]) <= tol) {
            near += 1;
        }
        colours.insert([px[0], px[1], px[2]]);
    }
    (near, colours.len(), (info.width, info.height))
}

#[test]
fn the_web_viewer_draws_the_arm_in_headless_chromium() {
    let Some(chromium) = chromium() else {
        eprintln!("skipped: no chromium (set BEAMFLOW_REQUIRE_CHROMIUM=1 to make this an error)");
        return;
    };
    let python = std::env::var("BEAMFLOW_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let s = Scratch::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // In real time: a browser with a software rasterizer cannot take in a lockstep run's flood,
    // and a person watching live sees the arm move at its real pace.
    let text = shipped_dataflow_in(&s, "tracking.yaml").replace("time: lockstep", "time: realtime");
    assert!(text.contains("time: realtime"), "the plant's time mode");
    let file = s.write("flow.yaml", &text);
    let run = Running::start(
        &file,
        &["--for", "600s", "--timeout", "500s", "--rerun", "web"],
    );
    let line = run.wait_line(Duration::from_secs(90), |l| {
        l.contains("web viewer at http")
    });
    let url = line
        .split("web viewer at ")
        .nth(1)
        .and_then(|u| u.split_whitespace().next())
        .expect("url")
        .to_owned();
    assert!(
        url.starts_with("http://127.0.0.1:") && url.contains("?url=rerun%2Bhttp"),
        "{url}"
    );
    let shot = s.path("viewer.png");
    let out = Command::new(&python)
        .arg(root.join("tests/py/screenshot.py"))
        .arg(&url)
        .arg(&shot)
        .arg("180")
        .arg(ARM_RGB.map(|c| c.to_string()).join(","))
        .arg("300")
        .env("BEAMFLOW_CHROMIUM", &chromium)
        .output()
        .expect("screenshot.py");
    run.signal(libc::SIGINT);
    let mut run = run;
    let code = run.wait(Duration::from_secs(60));
    assert!(
        out.status.success(),
        "screenshot.py: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // Every shot's time and orange count (and why a shot was not taken), for a failure below.
    println!(
        "screenshot: {}\n{}",
        String::from_utf8_lossy(&out.stdout).trim(),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    let png = std::fs::read(&shot).expect("screenshot file");
    let (arm, colours, (w, h)) = colour_stats(&png, ARM_RGB, 60);
    println!("{w}×{h} px, {colours} colours, {arm} px of the arm's orange");
    assert!(w >= 1000 && h >= 600, "{w}×{h}");
    // A blank or loading page has a handful of colours; the viewer's panels, text and plots
    // have hundreds, and the arm's links are a few hundred orange pixels at this size.
    assert!(colours >= 200, "{colours} colours: not the viewer");
    assert!(arm >= 300, "{arm} px of orange: the arm is not drawn");
    assert_eq!(code, Some(0), "the run ends on Ctrl-C: {}", run.stderr());
}
