//! `beamflow arm ...` as a user runs it: JSON out, exit code 2 on bad arguments.

mod common;

use common::beamflow_cmd;

fn json(args: &[&str]) -> serde_json::Value {
    let out = beamflow_cmd(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn model(name: &str) -> String {
    format!("{}/models/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

#[test]
fn fk_of_the_stretched_report_arm_is_the_sum_of_its_offsets() {
    let m = model("lbr-iiwa-report.yaml");
    let v = json(&["arm", "fk", "--model", &m, "--q-deg", "0,0,0,0,0,0"]);
    let p = f64s(&v["tool"]["position_m"]);
    // d1 + d3 + d5 + d7 = 360 + 420 + 399.5 + 205.5 mm straight up.
    assert!(
        (p[0]).abs() < 1e-12 && (p[1]).abs() < 1e-12 && (p[2] - 1.385).abs() < 1e-12,
        "{p:?}"
    );
    assert_eq!(v["frames"].as_array().expect("frames").len(), 6);
}

#[test]
fn jacobian_rows_are_six_by_dof() {
    let v = json(&[
        "arm",
        "jacobian",
        "--model",
        &model("lbr-iiwa7-r800.urdf"),
        "--q-deg",
        "0,30,0,-60,0,60,0",
    ]);
    let rows = v["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 6);
    assert!(rows.iter().all(|r| r.as_array().expect("row").len() == 7));
    // The first joint's axis is the world z: its angular column is (0, 0, 1).
    assert_eq!(
        [f64s(&rows[3])[0], f64s(&rows[4])[0], f64s(&rows[5])[0]],
        [0.0, 0.0, 1.0]
    );
}

#[test]
fn gravity_with_a_downward_push_on_the_tool_adds_jt_f() {
    // Pushing the tool down (F_ext = −10 N z) adds Jᵀ·10 N to what holds the arm: the
    // difference of the two torque vectors is −Jᵀ F_ext, computed here from `arm jacobian`.
    let m = model("lbr-iiwa7-r800.urdf");
    let q = "0,30,0,-60,0,60,0";
    let g = json(&[
        "arm",
        "gravity",
        "--model",
        &m,
        "--q-deg",
        q,
        "--wrench",
        "0,0,-10,0,0,0",
    ]);
    let j = json(&["arm", "jacobian", "--model", &m, "--q-deg", q]);
    let (gravity, stat) = (f64s(&g["gravity_nm"]), f64s(&g["static_tau_nm"]));
    let vz = f64s(&j["rows"][2]);
    for i in 0..7 {
        assert!(
            (stat[i] - gravity[i] - 10.0 * vz[i]).abs() < 1e-9,
            "joint {i}"
        );
    }
}

#[test]
fn ik_reaches_a_pose_and_fk_confirms_it() {
    let m = model("lbr-iiwa-report.yaml");
    let v = json(&[
        "arm",
        "ik",
        "--model",
        &m,
        "--q-deg",
        "0,30,-45,0,75,0",
        "--xyz",
        "0.6,0.1,0.5",
    ]);
    assert_eq!(v["converged"], true);
    assert!(v["residual_m"].as_f64().expect("r") < 1e-9);
    let q: Vec<String> = f64s(&v["q_deg"]).iter().map(|d| d.to_string()).collect();
    let fk = json(&["arm", "fk", "--model", &m, "--q-deg", &q.join(",")]);
    let p = f64s(&fk["tool"]["position_m"]);
    assert!(
        (p[0] - 0.6).abs() < 1e-9 && (p[1] - 0.1).abs() < 1e-9 && (p[2] - 0.5).abs() < 1e-9,
        "{p:?}"
    );
}

#[test]
fn bad_arguments_exit_2_with_a_clear_message() {
    let m = model("lbr-iiwa-report.yaml");
    for (args, expect) in [
        (
            vec!["arm", "fk", "--model", &m, "--q-deg", "0,0,0"],
            "--q-deg has 3 values; `lbr-iiwa-report` has 6 moving joints",
        ),
        (
            vec!["arm", "fk", "--model", &m, "--q-deg", "0,130,0,0,0,0"],
            "joint `theta2`: 130° is outside its range [-120.0°, 120.0°]",
        ),
        (
            vec![
                "arm",
                "gravity",
                "--model",
                &m,
                "--q-deg",
                "0,0,0,0,0,0",
                "--wrench",
                "1,2",
            ],
            "--wrench needs 6 finite values",
        ),
        (
            vec!["arm", "fk", "--model", "no/such.urdf", "--q-deg", "0"],
            "no/such.urdf: cannot read",
        ),
    ] {
        let out = beamflow_cmd(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
}

#[test]
fn circle_reproduces_the_report_and_measures_both_methods() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().to_string_lossy().into_owned();
    let v = json(&[
        "arm",
        "circle",
        "--model",
        &model("lbr-iiwa-report.yaml"),
        "--out",
        &out,
    ]);
    let closed = v["closed_loop"]["radius_error_rms_mm"]
        .as_f64()
        .expect("rms");
    let open = v["open_loop"]["radius_error_rms_mm"].as_f64().expect("rms");
    assert!(closed < 0.01, "closed loop {closed} mm");
    assert!(
        open > 0.1,
        "open loop {open} mm: the report's integration drifts"
    );
    for f in [
        "circle_open_loop.csv",
        "circle_closed_loop.csv",
        "circle.png",
    ] {
        assert!(dir.path().join(f).metadata().expect(f).len() > 1000, "{f}");
    }
    let csv = std::fs::read_to_string(dir.path().join("circle_closed_loop.csv")).expect("csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some(
            "t_s,x_m,y_m,z_m,radius_error_m,tau_theta1_nm,tau_theta2_nm,tau_theta4_nm,tau_theta5_nm,tau_theta6_nm,tau_theta7_nm"
        )
    );
    assert_eq!(lines.count(), 500);
    let png = std::fs::read(dir.path().join("circle.png")).expect("png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

/// Issue 17, "what users trip on": a number list that starts with a minus sign is a value, not
/// an option (`--q-deg -10,30,…` failed with "unexpected argument '-1'"). The first joint at
/// −10° turns the tool the other way from +10°: y mirrored, x the same.
#[test]
fn a_number_list_may_start_with_a_minus_sign() {
    let m = model("lbr-iiwa-report.yaml");
    let tool =
        |q: &str| f64s(&json(&["arm", "fk", "--model", &m, "--q-deg", q])["tool"]["position_m"]);
    let (minus, plus) = (tool("-10,30,0,-60,0,90"), tool("10,30,0,-60,0,90"));
    assert!(minus[1].abs() > 0.01, "{minus:?}");
    assert!((minus[0] - plus[0]).abs() < 1e-12 && (minus[1] + plus[1]).abs() < 1e-12);
    // A wrench list too: pushing down (−z) on the tool adds to gravity's load.
    let g = |w: &str| {
        json(&[
            "arm",
            "gravity",
            "--model",
            &m,
            "--q-deg",
            "-10,30,0,-60,0,90",
            "--wrench",
            w,
        ])
    };
    let (down, up) = (g("0,0,-50,0,0,0"), g("0,0,50,0,0,0"));
    assert_ne!(down, up, "{down}");
}
