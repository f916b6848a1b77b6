//! The speed monitor: no state past a joint's speed limit, whatever torques come.

use super::*;

/// The most any joint has of its speed limit at `p`'s state.
fn speed_fraction(p: &ArmPlant) -> f64 {
    let v = p.model().velocity_limits();
    (0..p.model().dof())
        .map(|i| p.state.qd[i].abs() / v[i])
        .fold(0.0, f64::max)
}

/// A controller gone wrong that still commands within every torque limit: a transit toward
/// 1.5× every joint's speed limit, its direction flipped every `period` ticks.
fn runaway(p: &ArmPlant, period: u64) -> JointEffort {
    let even = (p.counters.ticks / period).is_multiple_of(2);
    transit(p, if even { 1.5 } else { -1.5 })
}

/// One tick can carry a wrist joint past its limit: from rest, every joint at its full torque,
/// the step would end with θ7 at 1.6× its speed limit (the monitor off); with it on, that step
/// is not taken and the stop names θ7.
#[test]
fn a_wrist_joint_passes_its_limit_within_one_tick() {
    let off = SafetyParams {
        speed_fraction: f64::INFINITY,
        ..SAFETY
    };
    let mut control = taken_over_with(off);
    let full = effort(&control, &control.model().effort_limits());
    control.command(&full);
    control.step();
    let theta7 = control.state.qd[5].abs() / control.model().joints[5].limits.velocity_rad_s;
    assert_eq!(control.model().joints[5].name, "theta7");
    assert!(
        theta7 > 1.5 && theta7 < 1.7,
        "θ7 at {theta7}× its limit after one tick"
    );

    let mut p = taken_over();
    let full = effort(&p, &p.model().effort_limits());
    p.command(&full);
    p.step();
    assert_eq!(p.safety.overspeed_stops, 1);
    let cause = p.safety.message(p.counters.ticks).cause;
    assert!(
        cause.starts_with("speed monitor: theta7 would reach"),
        "{cause}"
    );
    assert!(speed_fraction(&p) <= 1.0, "{}", speed_fraction(&p));
}

#[test]
fn no_state_passes_a_speed_limit_whatever_the_torque() {
    let off = SafetyParams {
        speed_fraction: f64::INFINITY,
        ..SAFETY
    };
    let mut control = taken_over_with(off);
    let mut peak_off: f64 = 0.0;
    for _ in 0..2000 {
        let e = runaway(&control, 300);
        control.command(&e);
        control.step();
        peak_off = peak_off.max(speed_fraction(&control));
    }
    assert!(peak_off > 1.5, "the control must overspeed: {peak_off}");
    assert_eq!(control.safety.overspeed_stops, 0);

    let mut p = taken_over();
    let (mut peak, mut cause) = (0.0_f64, String::new());
    for _ in 0..2000 {
        // Stopped, the controller holds, as the PID does on a state that reports a stop.
        let e = if p.safety.under_command() {
            runaway(&p, 300)
        } else {
            gravity(&p)
        };
        p.command(&e);
        p.step();
        peak = peak.max(speed_fraction(&p));
        if p.safety.changed() {
            let m = p.safety.message(p.counters.ticks);
            if m.state == SafetyCode::Braking {
                cause = m.cause;
            }
        }
    }
    let w = &p.safety;
    println!(
        "monitor off: peak {:.2}× a speed limit; on: peak {:.3}×, {} stops (\"{cause}\")",
        peak_off, peak, w.overspeed_stops
    );
    assert!(peak <= 1.0, "a state passed a speed limit: {peak}");
    assert!(peak > 0.9, "it came near the limit before the stop: {peak}");
    assert!(
        w.overspeed_stops >= 2,
        "stopped and taken over again: {}",
        w.overspeed_stops
    );
    assert_eq!(w.stops, w.overspeed_stops, "no stop for silence");
    assert!(cause.starts_with("speed monitor: "), "{cause}");
    assert!(cause.contains("% of its"), "{cause}");
}

/// Below the threshold nothing changes: the same motion, monitor on or off, bit for bit.
#[test]
fn a_motion_within_the_limits_is_the_same_with_the_monitor() {
    let run = |safety: SafetyParams| {
        let mut p = taken_over_with(safety);
        for _ in 0..500 {
            let e = transit(&p, 0.5);
            p.command(&e);
            p.step();
        }
        assert!(speed_fraction(&p) > 0.4, "moving: {}", speed_fraction(&p));
        (p.state.q, p.state.qd, p.safety.stops)
    };
    let off = SafetyParams {
        speed_fraction: f64::INFINITY,
        ..SAFETY
    };
    assert_eq!(run(SAFETY), run(off));
}

/// A lower threshold stops the arm earlier: at 60 %, a transit toward 80 % of the limits is
/// stopped once, before any joint passes 60 % and after one passed 50 %.
#[test]
fn the_threshold_is_a_fraction_of_each_limit() {
    let mut p = taken_over_with(SafetyParams {
        speed_fraction: 0.6,
        ..SAFETY
    });
    let mut peak: f64 = 0.0;
    for _ in 0..500 {
        let e = transit(&p, 0.8);
        p.command(&e);
        p.step();
        peak = peak.max(speed_fraction(&p));
        if !p.safety.under_command() {
            break;
        }
    }
    assert_eq!(p.safety.overspeed_stops, 1);
    assert!(peak <= 0.6 && peak > 0.5, "{peak}");
}
