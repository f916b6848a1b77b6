//! `cargo bench -p beamflow-dose --bench dose`: one beam pose on the shipped grid (the dose
//! node's work per distinct pose at the end of a run), one bin insert (its work per beam-on
//! state), and a whole plan of 20 beams.

use beamflow_dose::anatomy::V3;
use beamflow_dose::{Anatomy, BeamModel, BeamPose, Grid, Medium, PoseBins};
use criterion::{Criterion, criterion_group, criterion_main};

fn beam(i: usize) -> BeamPose {
    let t = i as f64 * 0.37;
    let axis = V3::new(0.3 * t.sin(), 0.3 * t.cos(), -1.0).normalize();
    BeamPose {
        source_mm: -axis * 800.0,
        axis,
        cone_mm: [20.0, 25.0, 30.0][i % 3],
    }
}

fn bench(c: &mut Criterion) {
    let model = BeamModel::default();
    let medium = Medium::Patient(Anatomy::default());
    let grid = Grid::centred(51, 2.0);
    c.bench_function("dose one pose (51³ grid, 2 mm)", |b| {
        b.iter(|| {
            let mut g = grid.clone();
            beamflow_dose::engine::add_beam(&mut g, &model, &medium, &beam(1), 50.0);
            g
        })
    });
    let mut bins = PoseBins::default();
    let mut i = 0u64;
    c.bench_function("dose bin insert (per beam-on state)", |b| {
        b.iter(|| {
            i += 1;
            let mut p = beam((i % 20) as usize);
            p.source_mm.x += (i % 7) as f64 * 0.1;
            bins.add(&p, 1.0 / 60.0);
        })
    });
    c.bench_function("dose whole plan (20 poses)", |b| {
        b.iter(|| {
            let mut g = grid.clone();
            for k in 0..20 {
                beamflow_dose::engine::add_beam(&mut g, &model, &medium, &beam(k), 60.0);
            }
            g
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
