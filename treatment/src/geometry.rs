//! Collision primitives and their signed distances: spheres, capsules and oriented boxes.
//!
//! A distance is signed: positive is the gap between the two surfaces, negative the depth of
//! their overlap (for a capsule or a sphere against anything, exactly; for a box, the signed
//! distance of the box, as in Quilez's box SDF, exact outside the box and the depth of the
//! nearest face inside).
//!
//! - Closest points of two segments: Ericson, *Real-Time Collision Detection* (2005), §5.1.9
//!   (`ClosestPtSegmentSegment`), with its handling of degenerate (point) segments.
//! - Segment against box: the box's signed distance along the segment is convex in the segment
//!   parameter (the signed distance of a convex set is convex, and composed with an affine map it
//!   stays so), so its minimum is found by golden-section search (Kiefer 1953) to 1e-9 of the
//!   segment's length.

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

/// A point in the robot world frame, m.
pub type P3 = Vector3<f64>;

/// A collision primitive, in the robot world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A ball.
    Sphere {
        /// Centre, m.
        centre: P3,
        /// Radius, m.
        radius: f64,
    },
    /// The points within `radius` of the segment `a`–`b`.
    Capsule {
        /// One end of the axis, m.
        a: P3,
        /// The other end, m.
        b: P3,
        /// Radius, m.
        radius: f64,
    },
    /// An oriented box.
    Cuboid {
        /// Centre, m.
        centre: P3,
        /// World from box rotation (columns are the box's axes).
        rotation: Matrix3<f64>,
        /// Half the side lengths along the box's axes, m.
        half: P3,
    },
}

impl Shape {
    /// The shape moved rigidly: rotated by `r` about the origin, then translated by `t`.
    pub fn transformed(&self, r: &Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Shape {
        match *self {
            Shape::Sphere { centre, radius } => Shape::Sphere {
                centre: r * centre + t,
                radius,
            },
            Shape::Capsule { a, b, radius } => Shape::Capsule {
                a: r * a + t,
                b: r * b + t,
                radius,
            },
            Shape::Cuboid {
                centre,
                rotation,
                half,
            } => Shape::Cuboid {
                centre: r * centre + t,
                rotation: r * rotation,
                half,
            },
        }
    }
}

/// A shape as a room file writes it: lengths in m, angles in degrees (roll, pitch, yaw about
/// fixed x, y, z, as URDF's `rpy`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum ShapeSpec {
    /// `sphere: {centre_m, radius_m}`.
    Sphere {
        /// Centre, m.
        centre_m: [f64; 3],
        /// Radius, m.
        radius_m: f64,
    },
    /// `capsule: {a_m, b_m, radius_m}`.
    Capsule {
        /// One end, m.
        a_m: [f64; 3],
        /// The other end, m.
        b_m: [f64; 3],
        /// Radius, m.
        radius_m: f64,
    },
    /// `box: {centre_m, size_m, rpy_deg}`.
    Box {
        /// Centre, m.
        centre_m: [f64; 3],
        /// Side lengths, m.
        size_m: [f64; 3],
        /// Orientation (URDF rpy), degrees.
        #[serde(default)]
        rpy_deg: [f64; 3],
    },
}

impl ShapeSpec {
    /// The shape, or why it is not one (a negative or non-finite size).
    pub fn shape(&self) -> Result<Shape, String> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match self {
            ShapeSpec::Sphere { centre_m, radius_m } => {
                if !(finite(centre_m) && *radius_m >= 0.0 && radius_m.is_finite()) {
                    return Err("a sphere needs a finite centre and a radius ≥ 0".into());
                }
                Ok(Shape::Sphere {
                    centre: P3::from(*centre_m),
                    radius: *radius_m,
                })
            }
            ShapeSpec::Capsule { a_m, b_m, radius_m } => {
                if !(finite(a_m) && finite(b_m) && *radius_m >= 0.0 && radius_m.is_finite()) {
                    return Err("a capsule needs finite ends and a radius ≥ 0".into());
                }
                Ok(Shape::Capsule {
                    a: P3::from(*a_m),
                    b: P3::from(*b_m),
                    radius: *radius_m,
                })
            }
            ShapeSpec::Box {
                centre_m,
                size_m,
                rpy_deg,
            } => {
                if !finite(centre_m) || !finite(rpy_deg) || !size_m.iter().all(|s| *s > 0.0) {
                    return Err("a box needs a finite centre and pose and sizes > 0".into());
                }
                let [r, p, y] = rpy_deg.map(f64::to_radians);
                let rotation = *nalgebra::Rotation3::from_euler_angles(r, p, y).matrix();
                Ok(Shape::Cuboid {
                    centre: P3::from(*centre_m),
                    rotation,
                    half: P3::from(*size_m) * 0.5,
                })
            }
        }
    }
}

/// The closest points of segments `p1`–`q1` and `p2`–`q2` (Ericson §5.1.9): the parameters
/// `(s, t)` in [0, 1] and the squared distance.
pub fn segment_segment(p1: &P3, q1: &P3, p2: &P3, q2: &P3) -> (f64, f64, f64) {
    const EPS: f64 = 1e-18;
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    let (s, t);
    if a <= EPS && e <= EPS {
        return (0.0, 0.0, r.norm_squared());
    }
    if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    let c1 = p1 + d1 * s;
    let c2 = p2 + d2 * t;
    (s, t, (c1 - c2).norm_squared())
}

/// Signed distance of world point `p` to a box (Quilez's box SDF in the box's frame).
#[inline]
fn box_sdf(centre: &P3, rotation: &Matrix3<f64>, half: &P3, p: &P3) -> f64 {
    let local = rotation.tr_mul(&(p - centre));
    let q = local.abs() - half;
    let outside = q.map(|v| v.max(0.0)).norm();
    let inside = q.x.max(q.y).max(q.z).min(0.0);
    outside + inside
}

/// Minimum over the segment `a`–`b` of the box's signed distance, and where (parameter in
/// [0, 1]): golden-section search on the convex function.
fn segment_box(a: &P3, b: &P3, centre: &P3, rotation: &Matrix3<f64>, half: &P3) -> (f64, f64) {
    let f = |t: f64| box_sdf(centre, rotation, half, &(a + (b - a) * t));
    let len = (b - a).norm();
    if len < 1e-12 {
        return (f(0.0), 0.0);
    }
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    while (hi - lo) * len > 1e-9 {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = f(x2);
        }
    }
    // The ends are candidates too (the minimum of a convex function on [0, 1] may sit there).
    let mid = 0.5 * (lo + hi);
    [(f(mid), mid), (f(0.0), 0.0), (f(1.0), 1.0)]
        .into_iter()
        .fold(
            (f64::INFINITY, 0.0),
            |best, c| if c.0 < best.0 { c } else { best },
        )
}

/// A shape as a segment (possibly a point) with a radius, or a box.
enum Core<'a> {
    Swept(P3, P3, f64),
    Cuboid(&'a P3, &'a Matrix3<f64>, &'a P3),
}

fn core(s: &Shape) -> Core<'_> {
    match s {
        Shape::Sphere { centre, radius } => Core::Swept(*centre, *centre, *radius),
        Shape::Capsule { a, b, radius } => Core::Swept(*a, *b, *radius),
        Shape::Cuboid {
            centre,
            rotation,
            half,
        } => Core::Cuboid(centre, rotation, half),
    }
}

/// Signed distance between two shapes, m. Two boxes are not a pair this crate needs (the room's
/// boxes are static; the arm is capsules): their distance is measured between their centres'
/// segment-free cores as spheres of their half diagonals, a lower bound, and documented so.
pub fn distance(x: &Shape, y: &Shape) -> f64 {
    match (core(x), core(y)) {
        (Core::Swept(a1, b1, r1), Core::Swept(a2, b2, r2)) => {
            segment_segment(&a1, &b1, &a2, &b2).2.sqrt() - r1 - r2
        }
        (Core::Swept(a, b, r), Core::Cuboid(c, rot, h))
        | (Core::Cuboid(c, rot, h), Core::Swept(a, b, r)) => segment_box(&a, &b, c, rot, h).0 - r,
        (Core::Cuboid(c1, _, h1), Core::Cuboid(c2, _, h2)) => {
            (c1 - c2).norm() - h1.norm() - h2.norm()
        }
    }
}

/// The closest points of two shapes, one on each surface (`x`'s first): where [`distance`] is
/// measured, for drawing the closest pair. Two boxes give their centres.
pub fn closest_points(x: &Shape, y: &Shape) -> (P3, P3) {
    // From points `p` (of x's core) and `q` (of y's), each pushed out by its radius.
    let surfaces = |p: P3, rp: f64, q: P3, rq: f64| {
        let d = q - p;
        let n = d.norm();
        if n < 1e-12 {
            return (p, q);
        }
        let u = d / n;
        (p + u * rp, q - u * rq)
    };
    let on_box = |c: &P3, rot: &Matrix3<f64>, h: &P3, p: &P3| {
        let local = rot.tr_mul(&(p - c));
        c + rot
            * P3::new(
                local.x.clamp(-h.x, h.x),
                local.y.clamp(-h.y, h.y),
                local.z.clamp(-h.z, h.z),
            )
    };
    match (core(x), core(y)) {
        (Core::Swept(a1, b1, r1), Core::Swept(a2, b2, r2)) => {
            let (s, t, _) = segment_segment(&a1, &b1, &a2, &b2);
            surfaces(a1 + (b1 - a1) * s, r1, a2 + (b2 - a2) * t, r2)
        }
        (Core::Swept(a, b, r), Core::Cuboid(c, rot, h)) => {
            let p = a + (b - a) * segment_box(&a, &b, c, rot, h).1;
            surfaces(p, r, on_box(c, rot, h, &p), 0.0)
        }
        (Core::Cuboid(c, rot, h), Core::Swept(a, b, r)) => {
            let p = a + (b - a) * segment_box(&a, &b, c, rot, h).1;
            let (on_capsule, on_cuboid) = surfaces(p, r, on_box(c, rot, h, &p), 0.0);
            (on_cuboid, on_capsule)
        }
        (Core::Cuboid(c1, _, _), Core::Cuboid(c2, _, _)) => (*c1, *c2),
    }
}

/// A cheap lower bound of [`distance`] (exact for spheres and capsules; for a box, the larger
/// of the distance to its circumscribed sphere and the Lipschitz bound from the midpoint): a query skips the exact box distance when this bound is
/// already above its best pair.
pub fn distance_lower_bound(x: &Shape, y: &Shape) -> f64 {
    let sphere_of = |c: &P3, h: &P3| (*c, *c, h.norm());
    // A box's signed distance is 1-Lipschitz: along a segment it is at least its value at the
    // midpoint less half the length.
    let lipschitz = |a: &P3, b: &P3, r: f64, c: &P3, rot: &Matrix3<f64>, h: &P3| {
        box_sdf(c, rot, h, &((a + b) * 0.5)) - (b - a).norm() * 0.5 - r
    };
    let tighter = match (core(x), core(y)) {
        (Core::Swept(a, b, r), Core::Cuboid(c, rot, h))
        | (Core::Cuboid(c, rot, h), Core::Swept(a, b, r)) => lipschitz(&a, &b, r, c, rot, h),
        _ => f64::NEG_INFINITY,
    };
    let (a1, b1, r1) = match core(x) {
        Core::Swept(a, b, r) => (a, b, r),
        Core::Cuboid(c, _, h) => sphere_of(c, h),
    };
    let (a2, b2, r2) = match core(y) {
        Core::Swept(a, b, r) => (a, b, r),
        Core::Cuboid(c, _, h) => sphere_of(c, h),
    };
    (segment_segment(&a1, &b1, &a2, &b2).2.sqrt() - r1 - r2).max(tighter)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn capsule(a: [f64; 3], b: [f64; 3], radius: f64) -> Shape {
        Shape::Capsule {
            a: P3::from(a),
            b: P3::from(b),
            radius,
        }
    }

    fn unit_box(rpy_deg: [f64; 3]) -> Shape {
        ShapeSpec::Box {
            centre_m: [0.0; 3],
            size_m: [2.0, 2.0, 2.0],
            rpy_deg,
        }
        .shape()
        .expect("a box")
    }

    #[test]
    fn parallel_crossing_and_point_segments_give_their_known_distances() {
        // Parallel, offset by 1 in y, overlapping in x.
        let d = distance(
            &capsule([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], 0.1),
            &capsule([1.0, 1.0, 0.0], [3.0, 1.0, 0.0], 0.2),
        );
        assert!((d - 0.7).abs() < 1e-12, "{d}");
        // Crossing at right angles, 0.5 apart in z.
        let d = distance(
            &capsule([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.0),
            &capsule([0.0, -1.0, 0.5], [0.0, 1.0, 0.5], 0.0),
        );
        assert!((d - 0.5).abs() < 1e-12, "{d}");
        // End to end along a line.
        let d = distance(
            &capsule([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.0),
            &capsule([3.0, 0.0, 0.0], [5.0, 0.0, 0.0], 0.0),
        );
        assert!((d - 2.0).abs() < 1e-12, "{d}");
        // Spheres: overlap is negative.
        let s = |x: f64, r: f64| Shape::Sphere {
            centre: P3::new(x, 0.0, 0.0),
            radius: r,
        };
        assert!((distance(&s(0.0, 1.0), &s(1.5, 1.0)) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn segment_box_distance_matches_dense_sampling_on_random_poses() {
        // A deterministic spread of segments around a rotated box, against 20 001 samples of
        // the segment (the sampled minimum is an upper bound within the sampling step).
        let b = unit_box([20.0, -35.0, 50.0]);
        let Shape::Cuboid {
            centre,
            rotation,
            half,
        } = b
        else {
            unreachable!()
        };
        let mut worst: f64 = 0.0;
        for k in 0..200 {
            let f = k as f64;
            let a = P3::new(
                (f * 0.37).sin() * 3.0,
                (f * 0.71).cos() * 3.0,
                (f * 0.13).sin(),
            );
            let e = P3::new(
                (f * 0.29).cos() * 3.0,
                (f * 0.53).sin() * 3.0,
                (f * 1.7).cos(),
            );
            let exact = distance(&capsule(a.into(), e.into(), 0.0), &b);
            let sampled = (0..=20_000)
                .map(|i| box_sdf(&centre, &rotation, &half, &(a + (e - a) * (i as f64 / 2e4))))
                .fold(f64::INFINITY, f64::min);
            assert!(
                exact <= sampled + 1e-9,
                "k {k}: {exact} > sampled {sampled}"
            );
            let bound = distance_lower_bound(&capsule(a.into(), e.into(), 0.0), &b);
            assert!(bound <= exact + 1e-12, "k {k}: bound {bound} > {exact}");
            worst = worst.max(sampled - exact);
        }
        // Each sample is within half a step (≤ 6.7 m / 20 000 / 2) of the true minimum.
        assert!(worst < 2e-4, "search misses the minimum by {worst} m");
    }

    #[test]
    fn the_closest_points_lie_on_both_surfaces_at_the_distance_apart() {
        let b = unit_box([20.0, -35.0, 50.0]);
        for k in 0..100 {
            let f = k as f64;
            let a = P3::new((f * 0.37).sin() * 3.0 + 3.5, (f * 0.71).cos() * 3.0, 0.2);
            let e = P3::new((f * 0.29).cos() * 3.0 + 3.5, (f * 0.53).sin(), 1.0);
            let c = capsule(a.into(), e.into(), 0.05);
            let other = capsule([-0.5, -4.0, 0.0], [-0.5, -4.0, 1.0], 0.1);
            for (x, y) in [(&c, &b), (&b, &c), (&c, &other)] {
                let d = distance(x, y);
                if d <= 0.0 {
                    continue;
                }
                let (p, q) = closest_points(x, y);
                // Apart by the distance (the box's search is to 1e-9 of the segment).
                assert!(
                    ((p - q).norm() - d).abs() < 1e-6,
                    "k {k}: {} vs {d}",
                    (p - q).norm()
                );
                // Each on its own shape's surface: at distance 0 from it, d from the other.
                for (point, own, far) in [(p, x, y), (q, y, x)] {
                    let dot = Shape::Sphere {
                        centre: point,
                        radius: 0.0,
                    };
                    assert!(distance(&dot, own).abs() < 1e-6, "k {k}: off its surface");
                    assert!((distance(&dot, far) - d).abs() < 1e-6, "k {k}");
                }
            }
        }
    }

    #[test]
    fn inside_a_box_the_distance_is_the_depth_of_the_nearest_face() {
        let b = unit_box([0.0; 3]);
        let d = distance(
            &Shape::Sphere {
                centre: P3::new(0.7, 0.0, 0.0),
                radius: 0.1,
            },
            &b,
        );
        assert!((d + 0.4).abs() < 1e-12, "{d}");
        assert!(
            ShapeSpec::Box {
                centre_m: [0.0; 3],
                size_m: [1.0, 0.0, 1.0],
                rpy_deg: [0.0; 3]
            }
            .shape()
            .is_err()
        );
    }
}
