//! End to end: a node's `cpu_affinity` pins every thread of its process (as `taskset`), and a
//! CPU the machine does not offer is a warning, the node then unpinned.

mod common;

use std::time::Duration;

use common::*;

/// The CPUs the launcher itself may use, from /proc (what an unpinned node inherits).
fn own_cpus() -> String {
    let status = std::fs::read_to_string("/proc/self/status").expect("status");
    status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .expect("Cpus_allowed_list")
        .trim()
        .to_owned()
}

#[test]
fn cpu_affinity_pins_the_process_and_a_missing_cpu_is_a_warning() {
    let first: usize = own_cpus()
        .split([',', '-'])
        .next()
        .and_then(|c| c.parse().ok())
        .expect("a cpu");
    let s = Scratch::new();
    let file = s.write(
        "flow.yaml",
        &format!(
            r#"
namespace: pin
nodes:
  - id: pinned
    command: ["sh", "-c", "grep Cpus_allowed_list /proc/self/status"]
    cpu_affinity: [{first}]
  - id: nowhere
    command: ["sh", "-c", "grep Cpus_allowed_list /proc/self/status"]
    cpu_affinity: [4000]
"#
        ),
    );
    let mut run = Running::start(&file, &["--timeout", "60s"]);
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );
    let out = run.stdout();
    let allowed = |id: &str| -> String {
        out.lines()
            .find_map(|l| {
                l.strip_prefix(&format!("[{id:<7}] Cpus_allowed_list:"))
                    .map(|c| c.trim().to_owned())
            })
            .unwrap_or_else(|| panic!("`{id}` printed no CPU list:\n{out}"))
    };
    assert_eq!(allowed("pinned"), first.to_string(), "{out}");
    assert_eq!(allowed("nowhere"), own_cpus(), "{out}");
    assert!(
        out.contains("node `nowhere`: cpu_affinity [4000] names CPUs this machine does not offer ([4000]); it runs unpinned"),
        "{out}"
    );
}
