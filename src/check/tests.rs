use super::*;

fn errors(src: &str) -> Vec<Diagnostic> {
    check_source(src, Path::new(".")).expect_err("should fail")
}

#[test]
fn closest_word() {
    assert_eq!(
        closest("target-motoin", ["target-motion", "teleop"]),
        Some("target-motion")
    );
    assert_eq!(closest("xyzzy", ["target-motion"]), None);
}

#[test]
fn exactly_one_start_mode() {
    let e = errors("nodes:\n  - id: a\n    node: target-motion\n    external: true\n");
    assert!(e[0].message.contains("exactly one"), "{e:?}");
}

#[test]
fn one_keyboard_per_run() {
    let two = "nodes:\n  - id: a\n    node: teleop\n  - id: b\n    node: teleop\n";
    let e = errors(two);
    assert_eq!(e.len(), 1, "{e:?}");
    assert!(
        e[0].message.contains("`a` and `b` both want the terminal"),
        "{e:?}"
    );
    assert_eq!(e[0].pos.map(|p| p.line), Some(4), "{e:?}");
    // The second one may give it up.
    let ok =
        "nodes:\n  - id: a\n    node: teleop\n  - id: b\n    node: teleop\n    terminal: false\n";
    let df = check_source(ok, Path::new(".")).expect("valid");
    assert!(df.nodes[0].wants_terminal() && !df.nodes[1].wants_terminal());
    // Any node may ask, but not one started elsewhere.
    let ext = "nodes:\n  - id: a\n    external: true\n    terminal: true\n    outputs: { cmd_vel: beamflow/Twist/v1 }\n";
    let e = errors(ext);
    assert!(e[0].message.contains("external"), "{e:?}");
    assert_eq!(e[0].pos.map(|p| p.line), Some(4), "{e:?}");
}

#[test]
fn a_recorder_by_kind_or_by_the_file() {
    let text = "nodes:\n  - id: mirror\n    node: rerun-mirror\n  - id: log\n    command: [/bin/true]\n    recorder: true\n  - id: plain\n    command: [/bin/true]\n  - id: quiet\n    node: rerun-mirror\n    recorder: false\n";
    let df = check_source(text, Path::new(".")).expect("valid");
    let is: Vec<bool> = df.nodes.iter().map(|n| n.is_recorder()).collect();
    assert_eq!(is, [true, true, false, false]);
}

#[test]
fn only_built_in_kinds_share_a_process() {
    let ok = "nodes:\n  - id: a\n    node: teleop\n    terminal: false\n    group: g\n  - id: b\n    node: teleop\n    terminal: false\n    group: g\n";
    let df = check_source(ok, Path::new(".")).expect("valid");
    assert!(df.nodes.iter().all(|n| n.group.as_deref() == Some("g")));
    for (bad, says) in [
        (
            "  - id: c\n    command: [/bin/true]\n    group: g\n",
            "not a built-in kind",
        ),
        (
            "  - id: c\n    node: rerun-mirror\n    group: g\n",
            "recorder",
        ),
        ("  - id: c\n    node: teleop\n    group: g\n", "keyboard"),
        (
            "  - id: c\n    node: lds01-driver\n    group: g\n",
            "talks to a device",
        ),
        (
            "  - id: c\n    node: teleop\n    terminal: false\n    group: a\n",
            "name of a node",
        ),
    ] {
        let e = errors(&format!(
            "nodes:\n  - id: a\n    node: teleop\n    terminal: false\n{bad}"
        ));
        assert_eq!(e.len(), 1, "{bad}: {e:?}");
        assert!(e[0].message.contains(says), "{bad}: {e:?}");
        // The `group:` line: the last of `bad`, after the file's first four lines.
        let line = 4 + bad.lines().count();
        assert_eq!(e[0].pos.map(|p| p.line), Some(line), "{bad}: {e:?}");
    }
}

#[test]
fn what_runs_on_another_machine() {
    let ok = "nodes:\n  - id: a\n    node: teleop\n    terminal: false\n    machine: arm-host\n    group: g\n  - id: b\n    node: teleop\n    terminal: false\n    machine: arm-host\n    group: g\n";
    let df = check_source(ok, Path::new(".")).expect("valid");
    assert!(
        df.nodes
            .iter()
            .all(|n| n.machine.as_deref() == Some("arm-host"))
    );
    for (bad, says) in [
        (
            "  - id: c\n    node: teleop\n    terminal: false\n    machine: a/b\n",
            "not a valid key segment",
        ),
        (
            "  - id: c\n    external: true\n    outputs: { x: beamflow/Twist/v1 }\n    machine: m\n",
            "external",
        ),
        ("  - id: c\n    node: teleop\n    machine: m\n", "keyboard"),
        (
            "  - id: c\n    node: teleop\n    terminal: false\n    group: g\n",
            "spans machines",
        ),
    ] {
        let e = errors(&format!(
            "nodes:\n  - id: a\n    node: teleop\n    terminal: false\n    machine: m\n    group: g\n{bad}"
        ));
        assert_eq!(e.len(), 1, "{bad}: {e:?}");
        assert!(e[0].message.contains(says), "{bad}: {e:?}");
    }
}
