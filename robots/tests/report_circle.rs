//! The report's validation circle (r = 100 mm, 5 s, N = 500, XZ plane, q0 = [0,30,−45,0,75,0]°),
//! open loop as the report integrates it, and closed loop.

use std::path::PathBuf;

use beamflow_robots::arm::circle::{CircleMethod, draw_circle, report_circle};
use beamflow_robots::arm::{load_model, tool_pose};
use nalgebra::Vector6;

#[test]
fn closed_loop_radius_error_is_under_a_hundredth_of_a_millimetre_and_open_loop_drifts() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/lbr-iiwa-report.yaml");
    let m = load_model(&path).expect("model");
    let q0_deg = [0.0f64, 30.0, -45.0, 0.0, 75.0, 0.0];
    let q0 = m.jvec(&q0_deg.map(f64::to_radians)).expect("q0");
    let circle = report_circle(&m, &q0);
    let wrench = Vector6::new(0.0, -5.0, 0.0, 0.0, 0.0, 0.0);
    let run = |method| draw_circle(&m, &q0, &circle, 500, &wrench, method).expect("no singularity");
    let open = run(CircleMethod::OpenLoop);
    let closed = run(CircleMethod::ClosedLoop);
    let start = tool_pose(&m, &q0).translation;
    println!(
        "open loop: radius error RMS {:.4} mm, max {:.4} mm, out of plane {:.4} mm, closure {:.4} mm",
        open.radius_error_rms_m() * 1e3,
        open.radius_error_max_m() * 1e3,
        open.plane_error_max_m() * 1e3,
        open.closure_error_m(&start) * 1e3
    );
    println!(
        "closed loop: radius error RMS {:.2e} mm, max {:.2e} mm, out of plane {:.2e} mm",
        closed.radius_error_rms_m() * 1e3,
        closed.radius_error_max_m() * 1e3,
        closed.plane_error_max_m() * 1e3
    );
    assert_eq!(closed.samples.len(), 500);
    assert!(
        closed.radius_error_rms_m() < 1e-5,
        "closed loop RMS {} m",
        closed.radius_error_rms_m()
    );
    assert!(closed.plane_error_max_m() < 1e-5);
    assert!(closed.closure_error_m(&start) < 1e-5);
    // Open loop is first-order Euler on a curved path: it drifts outward, clearly worse.
    assert!(open.radius_error_rms_m() > 100.0 * closed.radius_error_rms_m());
    // The torques are finite and the joints stay inside their limits.
    for s in closed.samples.iter().chain(&open.samples) {
        assert!(s.tau_nm.iter().all(|t| t.is_finite()));
        for (i, j) in m.joints.iter().enumerate() {
            assert!(s.q[i] >= j.limits.lower_rad && s.q[i] <= j.limits.upper_rad);
        }
    }
}
