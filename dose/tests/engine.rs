//! The dose engine validated against its own beam model, independently of the node: one beam
//! into water reproduces the model's depth and off-axis factors at the voxel centres; the
//! inverse square between two source distances; two opposed beams give a symmetric profile;
//! dose scales exactly with MU; a voxel outside every beam gets none.

use beamflow_dose::anatomy::V3;
use beamflow_dose::beam_data::BeamModel;
use beamflow_dose::engine::{BeamPose, add_beam};
use beamflow_dose::{Grid, Medium, PoseBins};

const WATER: Medium = Medium::Water { surface_z_mm: 40.0 };

fn down(cone_mm: f64, sad_mm: f64) -> BeamPose {
    BeamPose {
        source_mm: V3::new(0.0, 0.0, sad_mm),
        axis: V3::new(0.0, 0.0, -1.0),
        cone_mm,
    }
}

#[test]
fn one_beam_in_water_reproduces_its_depth_and_off_axis_model_at_the_voxel_centres() {
    let m = BeamModel::default();
    let mut g = Grid::centred(41, 2.0);
    let beam = down(30.0, 800.0);
    add_beam(&mut g, &m, &WATER, &beam, 100.0);
    let mut checked = 0;
    for n in 0..g.len() {
        let p = g.centre(n);
        let z = 800.0 - p.z;
        let depth = (40.0 - p.z).max(0.0);
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let r_sad = r * 800.0 / z;
        // Built up from the model's own factors, by hand.
        let want = 100.0 * 0.01 * m.output_factor(30.0) * m.tpr(depth, 30.0) / m.tpr(15.0, 60.0)
            * (800.0 / z).powi(2)
            * m.oar(30.0, r_sad, depth);
        if want > 0.01 * 100.0 * 0.01 {
            checked += 1;
            assert!(
                (g.data[n] / want - 1.0).abs() < 0.005,
                "{p:?}: {} vs {want}",
                g.data[n]
            );
        } else {
            assert!(g.data[n] <= 0.0101, "{p:?}: {}", g.data[n]);
        }
    }
    assert!(checked > 2000, "{checked} voxels in the beam");
}

#[test]
fn the_inverse_square_law_holds_between_two_source_distances() {
    let m = BeamModel::default();
    // The same depth (the phantom moves with the source): only the distance changes.
    let at = |sad: f64| {
        let mut g = Grid::centred(11, 2.0);
        let water = Medium::Water { surface_z_mm: 50.0 };
        add_beam(&mut g, &m, &water, &down(20.0, sad), 100.0);
        let c = g.index(5, 5, 5);
        (g.data[c], sad)
    };
    let (d1, z1) = at(800.0);
    let (d2, z2) = at(1000.0);
    let ratio = d1 / d2;
    let want = (z2 / z1).powi(2);
    assert!((ratio / want - 1.0).abs() < 0.005, "{ratio} vs {want}");
}

#[test]
fn two_opposed_beams_give_a_symmetric_profile() {
    let m = BeamModel::default();
    let mut g = Grid::centred(31, 2.0);
    // A water slab |x| ≤ 40 mm is not one of the media; an all-water medium is: the surface
    // far above everything, each beam entering the same depth of water on its side.
    let water = Medium::Water { surface_z_mm: 1e6 };
    for dir in [1.0, -1.0] {
        let beam = BeamPose {
            source_mm: V3::new(-800.0 * dir, 0.0, 0.0),
            axis: V3::new(dir, 0.0, 0.0),
            cone_mm: 25.0,
        };
        add_beam(&mut g, &m, &water, &beam, 50.0);
    }
    for k in 0..31 {
        for j in 0..31 {
            for i in 0..31 {
                let a = g.data[g.index(i, j, k)];
                let b = g.data[g.index(30 - i, j, k)];
                assert!(
                    (a - b).abs() <= 1e-12 * a.max(1.0),
                    "({i},{j},{k}): {a} vs {b}"
                );
            }
        }
    }
    let c = g.data[g.index(15, 15, 15)];
    assert!(c > 0.0);
}

#[test]
fn dose_scales_exactly_with_mu_and_a_voxel_outside_every_beam_gets_none() {
    let m = BeamModel::default();
    let mut a = Grid::centred(21, 2.0);
    let mut b = a.clone();
    let beam = down(10.0, 800.0);
    add_beam(&mut a, &m, &WATER, &beam, 10.0);
    add_beam(&mut b, &m, &WATER, &beam, 30.0);
    for (x, y) in a.data.iter().zip(&b.data) {
        assert!((3.0 * x - y).abs() <= 1e-12 * y.max(1e-30), "{x} {y}");
    }
    // 10 mm cone: 5 mm radius plus 5 σ (< 3 mm) at SAD; a voxel 20 mm off axis is outside.
    let far = a.index(20, 10, 10);
    assert!(a.centre(far).x >= 20.0);
    assert_eq!(a.data[far], 0.0);
    assert_eq!(b.data[far], 0.0);
}

#[test]
fn binning_poses_keeps_every_mu_and_the_dose_of_the_unbinned_states() {
    let m = BeamModel::default();
    let water = Medium::Water { surface_z_mm: 60.0 };
    let mut bins = PoseBins::default();
    let mut direct = Grid::centred(21, 2.0);
    // 400 states wobbling 0.3 mm about one pose, as a tracked beam does.
    for i in 0..400 {
        let t = i as f64 * 0.1;
        let beam = BeamPose {
            source_mm: V3::new(0.3 * t.sin(), 0.3 * (1.3 * t).cos(), 800.0),
            axis: V3::new(1e-4 * t.cos(), 0.0, -1.0).normalize(),
            cone_mm: 20.0,
        };
        bins.add(&beam, 0.25);
        add_beam(&mut direct, &m, &water, &beam, 0.25);
    }
    assert!((bins.total_mu() - 100.0).abs() < 1e-9);
    assert!(bins.len() < 400, "{} bins", bins.len());
    let mut binned = direct.zeros_like();
    bins.compute(&mut binned, &m, &water);
    let max = direct.max();
    for (a, b) in direct.data.iter().zip(&binned.data) {
        assert!((a - b).abs() < 0.005 * max, "{a} vs {b}");
    }
}
