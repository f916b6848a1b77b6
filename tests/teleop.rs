//! Driving by hand through the launcher (issue 19): `dataflows/teleop.yaml` in a real
//! pseudo-terminal whose session leader is a shell, as in a user's terminal. The shell records
//! the terminal's modes (`stty -g`) and its foreground process group before and after
//! `beamflow run`; the test types keys into the terminal and reads the base's true trajectory
//! and the mapper's summary afterwards.

mod common;

use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;

/// A shell in its own session on a new pseudo-terminal, running `beamflow run FILE ARGS`.
struct Terminal {
    master: std::fs::File,
    child: std::process::Child,
    screen: Arc<Mutex<Vec<u8>>>,
}

impl Terminal {
    fn start(file: &std::path::Path, args: &str) -> Self {
        let (mut m, mut s) = (-1, -1);
        // SAFETY: openpty fills the two descriptors; no name, default modes and size.
        let r = unsafe {
            libc::openpty(
                &mut m,
                &mut s,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
        // SAFETY: both descriptors were just opened and are owned here alone.
        let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
        let script = format!(
            "before=$(stty -g); \"$BEAMFLOW\" run \"$FILE\" {args}; rc=$?; after=$(stty -g); \
             same=no; [ \"$before\" = \"$after\" ] && same=yes; \
             fg=$(cut -d' ' -f8 /proc/$$/stat); \
             echo; echo \"SHELL-SAYS rc=$rc modes-restored=$same foreground=$fg shell=$$\""
        );
        let mut cmd = Command::new("/bin/sh");
        cmd.arg("-c")
            .arg(script)
            .env("BEAMFLOW", beamflow())
            .env("FILE", file)
            .stdin(Stdio::from(slave.try_clone().expect("dup")))
            .stdout(Stdio::from(slave.try_clone().expect("dup")))
            .stderr(Stdio::from(slave));
        // SAFETY: setsid and ioctl are async-signal-safe: the shell leads a new session whose
        // controlling terminal is the pty on its standard input, as a terminal emulator does.
        unsafe {
            cmd.pre_exec(|| {
                if libc::setsid() < 0 || libc::ioctl(0, libc::TIOCSCTTY, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn().expect("spawn sh");
        let master = std::fs::File::from(master);
        let screen = Arc::new(Mutex::new(Vec::new()));
        let (mut reader, sink) = (master.try_clone().expect("dup"), screen.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            // EIO once the last slave descriptor is closed: the session is over.
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock().expect("screen").extend_from_slice(&buf[..n]);
            }
        });
        Terminal {
            master,
            child,
            screen,
        }
    }

    fn screen(&self) -> String {
        String::from_utf8_lossy(&self.screen.lock().expect("screen")).into_owned()
    }

    fn wait_for(&self, text: &str, within: Duration) {
        let deadline = Instant::now() + within;
        while !self.screen().contains(text) {
            assert!(
                Instant::now() < deadline,
                "`{text}` not on the screen after {within:?}:\n{}",
                self.screen()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn type_keys(&mut self, keys: &[u8]) {
        for k in keys {
            self.master.write_all(&[*k]).expect("type");
            std::thread::sleep(Duration::from_millis(60));
        }
    }

    /// The termios local modes of the terminal now (read through the master, as `stty -a`
    /// would show them on the slave).
    fn local_modes(&self) -> libc::tcflag_t {
        // SAFETY: tcgetattr fills the zeroed termios it is given.
        unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            assert_eq!(libc::tcgetattr(self.master.as_raw_fd(), &mut t), 0);
            t.c_lflag
        }
    }

    /// The shell's report after `beamflow run` returned.
    fn finish(mut self) -> ShellSays {
        self.wait_for("SHELL-SAYS", Duration::from_secs(60));
        let _ = self.child.wait();
        let screen = self.screen();
        let line = screen
            .lines()
            .find(|l| l.starts_with("SHELL-SAYS"))
            .expect("report")
            .trim()
            .to_owned();
        let field = |k: &str| -> String {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(&format!("{k}=")))
                .unwrap_or_else(|| panic!("{k} in {line}"))
                .to_owned()
        };
        let pids = screen
            .lines()
            .filter_map(|l| l.split_once("started node `").map(|(_, r)| r))
            .filter_map(|r| r.rsplit_once(", pid ").map(|(_, p)| p.trim().to_owned()))
            .filter_map(|p| p.parse::<u32>().ok())
            .collect();
        ShellSays {
            rc: field("rc").parse().expect("rc"),
            modes_restored: field("modes-restored") == "yes",
            foreground_is_shell: field("foreground") == field("shell"),
            node_pids: pids,
            screen,
        }
    }
}

struct ShellSays {
    rc: i32,
    modes_restored: bool,
    foreground_is_shell: bool,
    node_pids: Vec<u32>,
    screen: String,
}

impl ShellSays {
    fn assert_clean_end(&self) {
        assert_eq!(self.rc, 0, "exit code:\n{}", self.screen);
        assert!(
            self.modes_restored,
            "stty -g differs after the run:\n{}",
            self.screen
        );
        assert!(
            self.foreground_is_shell,
            "the shell is not the terminal's foreground job after the run:\n{}",
            self.screen
        );
        assert!(self.node_pids.len() >= 5, "node pids: {:?}", self.node_pids);
        // Every node is gone (not even a zombie: the launcher reaped them all).
        let deadline = Instant::now() + Duration::from_secs(5);
        for pid in &self.node_pids {
            while std::path::Path::new(&format!("/proc/{pid}")).exists() {
                assert!(Instant::now() < deadline, "node pid {pid} is still there");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

/// `dataflows/teleop.yaml` with its outputs in `s`.
fn teleop_flow(s: &Scratch) -> std::path::PathBuf {
    s.write("teleop.yaml", &shipped_dataflow_in(s, "teleop.yaml"))
}

/// The TUM file's poses: (t, x, y, yaw).
fn tum(path: &std::path::Path) -> Vec<[f64; 4]> {
    std::fs::read_to_string(path)
        .expect("truth.tum")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect();
            // t x y z qx qy qz qw, a rotation about z only.
            [v[0], v[1], v[2], 2.0 * v[6].atan2(v[7])]
        })
        .collect()
}

#[test]
fn teleop_gets_the_keyboard_under_the_launcher_drives_maps_and_gives_the_terminal_back() {
    let s = Scratch::new();
    let file = teleop_flow(&s);
    let mut term = Terminal::start(&file, "--timeout 120s");
    term.wait_for("has the keyboard", Duration::from_secs(60));
    term.wait_for("CTRL-C to quit", Duration::from_secs(60));
    // The base and the mapper are up once the mapper has published (its first map).
    std::thread::sleep(Duration::from_secs(2));
    let cooked = libc::ICANON | libc::ECHO;
    assert_eq!(
        term.local_modes() & cooked,
        0,
        "teleop holds the terminal in non-canonical, no-echo mode"
    );
    assert_ne!(
        term.local_modes() & libc::ISIG,
        0,
        "Ctrl-C still interrupts"
    );

    term.type_keys(b"wwwww");
    term.wait_for("linear vel 0.05", Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(4));
    term.type_keys(b"a");
    term.wait_for("angular vel 0.1", Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(2500));
    term.type_keys(b"s");
    std::thread::sleep(Duration::from_secs(2));
    term.type_keys(&[0x03]); // Ctrl-C, to the foreground group: teleop's
    let said = term.finish();
    said.assert_clean_end();
    assert!(
        said.screen.contains("has left the keyboard"),
        "{}",
        said.screen
    );
    assert!(
        !said.screen.contains("wwwww"),
        "the keys were echoed as text: {}",
        said.screen
    );

    let poses = tum(&s.path("truth.tum"));
    assert!(poses.len() > 50, "{} poses", poses.len());
    let first = poses[0];
    let dist = |p: &[f64; 4]| ((p[1] - first[1]).powi(2) + (p[2] - first[2]).powi(2)).sqrt();
    let travelled = poses.iter().map(dist).fold(0.0, f64::max);
    let last = poses[poses.len() - 1];
    let turned = (last[3] - first[3]).abs();
    // The last second before Ctrl-C came after `s`: the base stands still.
    let still: Vec<&[f64; 4]> = poses.iter().filter(|p| p[0] >= last[0] - 1.0).collect();
    let moved_at_end = ((still[0][1] - last[1]).powi(2) + (still[0][2] - last[2]).powi(2)).sqrt();
    println!(
        "teleop: travelled {travelled:.3} m, turned {turned:.3} rad, moved {:.4} m in the last second",
        moved_at_end
    );
    assert!(travelled > 0.1, "forward {travelled:.3} m");
    assert!(turned > 0.1, "turned {turned:.3} rad");
    assert!(moved_at_end < 0.002, "still moving: {moved_at_end:.4} m");

    let mapper: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(s.path("mapper-summary.json")).expect("mapper summary"),
    )
    .expect("json");
    let known = mapper["known_cells"].as_u64().expect("known_cells");
    let first_known = mapper["first_map_known_cells"].as_u64().expect("first map");
    println!("teleop: known cells {first_known} in the first map, {known} at the end");
    assert!(
        known > first_known + 100,
        "the map gained {} cells",
        known - first_known
    );
    assert!(s.path("map.pgm").exists() && s.path("map.yaml").exists());
}

#[test]
fn ctrl_c_in_the_middle_of_driving_ends_the_run_cleanly() {
    let s = Scratch::new();
    let file = teleop_flow(&s);
    let mut term = Terminal::start(&file, "--timeout 120s");
    term.wait_for("CTRL-C to quit", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(1));
    term.type_keys(b"wwwwwwwwwwaaa");
    std::thread::sleep(Duration::from_secs(2));
    term.type_keys(&[0x03]);
    let said = term.finish();
    said.assert_clean_end();
    let poses = tum(&s.path("truth.tum"));
    let (a, b) = (poses[0], poses[poses.len() - 1]);
    let moved = ((a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!(moved > 0.05, "it was driving: {moved:.3} m");
}

#[test]
fn without_a_terminal_teleop_reads_the_launchers_standard_input() {
    let s = Scratch::new();
    let file = teleop_flow(&s);
    let mut child = Command::new(beamflow())
        .arg("run")
        .arg(&file)
        .args(["--for", "8s", "--timeout", "120s"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("beamflow run");
    let mut keys = child.stdin.take().expect("stdin");
    keys.write_all(b"wwwwwwwwww").expect("keys");
    // The pipe stays open until the run ends: an ended pipe is no reason to stop.
    let out = child.wait_with_output().expect("run");
    drop(keys);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("standard input is not a terminal"),
        "the fallback is said: {stdout}"
    );
    let poses = tum(&s.path("truth.tum"));
    let (a, b) = (poses[0], poses[poses.len() - 1]);
    let moved = ((a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!(moved > 0.3, "driven from the pipe: {moved:.3} m");
}
