//! End to end: `beamflow compare` runs the same plan on the same breathing trace four ways as
//! real dataflows (real processes, real Zenoh scopes) and tabulates the dose to each — the
//! question the report's introduction asks: does tracking pay?
//!
//! In CI the plan is 6 beams on the shipped plan's nodes prescribed 4 Gy in 5 fractions (about
//! 120 MU and 25 s of treatment a run, four runs); `BEAMFLOW_TEST_FULL_TREATMENT=1` compares on
//! the shipped plan (20 beams, 50 Gy in 5), where the tumour control probability shows the loss
//! too.

mod common;

use common::*;

fn full() -> bool {
    std::env::var("BEAMFLOW_TEST_FULL_TREATMENT").is_ok_and(|v| v == "1")
}

#[test]
fn tracking_and_gating_give_the_planned_dose_and_no_tracking_underdoses_the_tumour() {
    let s = Scratch::new();
    let out = s.path("compare");
    let out_s = out.to_str().expect("utf-8").to_owned();
    let mut args = vec!["compare", "--out", &out_s];
    let plan = s.path("plan.yaml");
    let plan_s = plan.to_str().expect("utf-8").to_owned();
    let nodes = s.path("nodes.yaml");
    let nodes_s = nodes.to_str().expect("utf-8").to_owned();
    if !full() {
        let made = beamflow_cmd(&[
            "plan",
            "--dose-gy",
            "4",
            "--beams",
            "6",
            "--plan-out",
            &plan_s,
            "--out",
            &nodes_s,
        ]);
        assert!(
            made.status.success(),
            "{}",
            String::from_utf8_lossy(&made.stderr)
        );
        args.extend(["--plan", &plan_s]);
    }
    let root = env!("CARGO_MANIFEST_DIR");
    let flow = format!("{root}/dataflows/treatment.yaml");
    args.extend(["--dataflow", &flow]);
    let run = beamflow_cmd(&args);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    println!("{stdout}");
    let table: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("comparison.json")).expect("comparison.json"),
    )
    .expect("json");
    assert!(
        std::fs::read_to_string(out.join("comparison.md"))
            .expect("md")
            .contains("| motion, no tracking (aimed at the mean position) |")
    );
    let rows = table["rows"].as_array().expect("rows");
    let row = |v: &str| {
        rows.iter()
            .find(|r| r["variant"] == v)
            .unwrap_or_else(|| panic!("no row {v}: {table}"))
    };
    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k}: {r}"));
    let (still, tracked, open, blind) = (
        row("no-motion"),
        row("tracked-gated"),
        row("tracked-ungated"),
        row("untracked"),
    );
    // The reference against itself.
    assert_eq!(f(still, "gamma_pass_gtv"), 1.0);
    assert!(f(still, "gtv_d95_of_rx") >= 1.0, "{still}");
    // Tracking and gating: the prescription and the planned dose.
    assert!(f(tracked, "gtv_d95_of_rx") >= 0.98, "{tracked}");
    assert!(f(tracked, "gamma_pass_gtv") >= 0.95, "{tracked}");
    // Without gating, tracking alone still keeps the GTV covered (its error is < 2 mm).
    assert!(f(open, "gtv_d95_of_rx") >= 0.95, "{open}");
    // Without tracking, the 20 mm breathing smears the dose off the tumour.
    assert!(
        f(blind, "gtv_d95_of_rx") < f(tracked, "gtv_d95_of_rx") - 0.1,
        "untracked {blind} vs tracked {tracked}"
    );
    assert!(f(blind, "gamma_pass_gtv") < 0.5, "{blind}");
    assert!(
        f(blind, "ptv_v100") < 0.5 * f(tracked, "ptv_v100"),
        "{blind}"
    );
    // Same plan, same MU: the same beam-on time, whichever way.
    for r in [tracked, open, blind] {
        assert!((f(r, "beam_on_s") - f(still, "beam_on_s")).abs() < 0.01 * f(still, "beam_on_s"));
    }
    if full() {
        assert!(f(tracked, "tcp") > 0.9, "{tracked}");
        assert!(f(blind, "tcp") < f(tracked, "tcp"), "{blind}");
    }
}
