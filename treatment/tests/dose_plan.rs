//! The shipped plan is normalised: its planned dose (no motion, exact aim, the patient model of
//! `beamflow-dose`) covers 95 % of the PTV with the prescription per fraction, to the 0.1 MU
//! rounding of its beams; and its tumour gets what a physicist would accept of a forward plan.

use beamflow_dose::summary::{Scoring, figures};
use beamflow_dose::{Anatomy, Grid, Medium};
use beamflow_treatment::Plan;
use beamflow_treatment::dose_plan::{normalise, planned_dose};

fn shipped() -> Plan {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../plans/cyberknife-example.yaml"
    );
    Plan::load(std::path::Path::new(path)).expect("plan")
}

#[test]
fn the_shipped_plan_covers_95_percent_of_the_ptv_with_its_prescription() {
    let plan = shipped();
    let a = Anatomy::default();
    let rx = plan.prescription.dose_gy / f64::from(plan.prescription.fractions);
    let scoring = Scoring {
        rx_gy: rx,
        fractions: plan.prescription.fractions,
        lq: Default::default(),
        clonogens_per_cc: 1e7,
    };
    let g = planned_dose(&plan, &Grid::shipped(), &Medium::Patient(a));
    let f = figures(&g, &a, &scoring);
    assert!(
        (f.ptv.d95_gy / rx - 1.0).abs() < 0.005,
        "PTV D95 {} of {rx}",
        f.ptv.d95_gy
    );
    assert!(f.gtv.d95_gy > rx && f.gtv.v100 == 1.0, "{:?}", f.gtv);
    // The prescription isodose hugs the PTV (a Paddick CI of 0.6–0.8 is usual for CyberKnife
    // lung plans) and the dose falls off outside it.
    assert!(f.paddick_ci > 0.6 && f.gradient_index < 5.0, "{f:?}");
    assert!(f.normal_tissue.mean_gy < 0.5 * rx, "{:?}", f.normal_tissue);
    // Normalising it again changes nothing beyond the rounding.
    let mut again = plan.clone();
    let scale = normalise(&mut again, &a, &Grid::shipped());
    assert!((scale - 1.0).abs() < 0.005, "{scale}");
}
