//! The motion models target-motion samples: the report's circle, Lujan breathing, a recorded
//! trace and a static point.

use beamflow_robots::motion::{Breathing, Circle, CycleVariation, Trace};
use nalgebra::Vector3;

use crate::params::MotionParams;

/// A motion model, ready to sample.
pub enum Motion {
    /// The report's circle.
    Circle(Circle),
    /// Lujan breathing.
    Breathing(Box<Breathing>),
    /// A recorded trace, offset.
    Trace(Trace, Vector3<f64>),
    /// Static.
    Static(Vector3<f64>),
}

impl Motion {
    /// Builds the model; `read` loads a trace file's text.
    pub fn new(
        params: &MotionParams,
        read: impl Fn(&str) -> Result<(String, String), String>,
    ) -> Result<Self, String> {
        Ok(match params {
            MotionParams::Circle {
                center_m,
                radius_m,
                period_s,
                phase_rad,
            } => Motion::Circle(Circle {
                center_m: Vector3::from(*center_m),
                radius_m: *radius_m,
                period_s: *period_s,
                phase_rad: *phase_rad,
            }),
            MotionParams::Breathing {
                center_m,
                direction,
                amplitude_m,
                period_s,
                n,
                phase_s,
                drift_m_s,
                amplitude_variation,
                period_variation,
                hysteresis_m,
                hysteresis_direction,
                seed,
            } => {
                let variation = (*amplitude_variation > 0.0 || *period_variation > 0.0).then_some(
                    CycleVariation {
                        amplitude_rel: *amplitude_variation,
                        period_rel: *period_variation,
                        seed: *seed,
                        horizon_s: 4.0 * 3600.0,
                    },
                );
                Motion::Breathing(Box::new(Breathing::new(
                    Vector3::from(*center_m),
                    Vector3::from(*direction),
                    *amplitude_m,
                    *period_s,
                    *n,
                    *phase_s,
                    Vector3::from(*drift_m_s),
                    *hysteresis_m,
                    Vector3::from(*hysteresis_direction),
                    variation,
                )))
            }
            MotionParams::Trace {
                file,
                offset_m,
                looped,
            } => {
                let (name, text) = read(file)?;
                let trace = Trace::parse_csv(&text, &name, *looped).map_err(|e| e.to_string())?;
                Motion::Trace(trace, Vector3::from(*offset_m))
            }
            MotionParams::Static { position_m } => Motion::Static(Vector3::from(*position_m)),
        })
    }

    /// The motion's centre: the circle's, the breathing's exhale rest, the trace's offset.
    pub fn centre(&self) -> Vector3<f64> {
        match self {
            Motion::Circle(c) => c.center_m,
            Motion::Breathing(b) => b.center_m,
            Motion::Trace(_, offset) => *offset,
            Motion::Static(p) => *p,
        }
    }

    /// Position and velocity at `t_s`.
    pub fn sample(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        match self {
            Motion::Circle(c) => c.sample(t_s),
            Motion::Breathing(b) => b.sample(t_s),
            Motion::Trace(t, offset) => {
                let (p, v) = t.sample(t_s);
                (p + offset, v)
            }
            Motion::Static(p) => (*p, Vector3::zeros()),
        }
    }
}
