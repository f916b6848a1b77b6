//! The mirror's default layout (a Rerun blueprint).
//!
//! One plot per quantity and unit, so that no quantity flattens another on a shared axis: joint
//! positions (rad), velocities (rad/s) and torques as a fraction of their limits, each in its
//! own tab; the target and the beam point per axis in mm; the tracker's error against the
//! treatment's gate; the MU delivered. The 3-D view holds the arm, the target and — with a room
//! and a plan — the couch, the patient, the imaging system, the pedestal, the plan's nodes and
//! paths and the beam (the floor, walls and ceiling are in the recording, under `/room/room/`,
//! but left out of the view so that it opens on the arm). The map gets its view only when the
//! mirror draws a world. The time panel follows the newest data, so a viewer that joins mid-run
//! shows the live end.

use rerun::blueprint::ContainerLike;

/// What the recording holds, so the layout shows only views with something in them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Views {
    /// The arm and the tracking plots.
    pub arm: bool,
    /// The treatment: room, plan, beam and MU.
    pub treatment: bool,
    /// The map (a world is drawn).
    pub map: bool,
}

fn plot(name: &str, contents: &[&str]) -> ContainerLike {
    rerun::blueprint::TimeSeriesView::new(name)
        .with_origin("/")
        .with_contents(contents.iter().map(|c| c.to_string()))
        .into()
}

/// The default layout for what the recording holds: the 3-D and 2-D views on the left, the
/// plots and the text log on the right.
pub fn default_blueprint(v: Views) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::components::{PanelState, PlayState};
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView, Tabs,
        TextLogView, TimePanel, Vertical,
    };
    let mut left: Vec<ContainerLike> = Vec::new();
    let mut right: Vec<ContainerLike> = Vec::new();
    if v.arm || v.treatment {
        let mut contents = vec![
            "+ /plant/state/arm/**",
            "+ /target/truth/point",
            "+ /target/observed/point",
            "+ /target/observed/trail",
        ];
        if v.treatment {
            contents.extend([
                "+ /room/**",
                "- /room/room/**",
                "+ /room/room/pedestal",
                "+ /plan/**",
                "+ /treatment/beam/line",
                "+ /monitor/proximity/closest",
                "+ /dose/dose/isodose/**",
            ]);
        }
        let name = if v.treatment { "treatment room" } else { "arm" };
        let room: ContainerLike = Spatial3DView::new(name)
            .with_origin("/")
            .with_contents(contents)
            .into();
        if v.treatment {
            // The dose node's isodose bands, close up: blue 50 %, green 80 %, yellow 100 %,
            // red 110 % of the prescription, on the three planes through the target.
            let dose: ContainerLike = Spatial3DView::new("dose (isodose 50/80/100/110 % of Rx)")
                .with_origin("/")
                .with_contents(["+ /dose/dose/isodose/**", "+ /target/truth/point"])
                .into();
            left.push(Tabs::new([room, dose]).into());
        } else {
            left.push(room);
        }
        right.push(
            Tabs::new([
                plot("joint position (rad)", &["+ /plant/state/position/**"]),
                plot("joint velocity (rad/s)", &["+ /plant/state/velocity/**"]),
                plot(
                    "torque / limit",
                    &[
                        "+ /plant/state/torque_fraction/**",
                        "+ /pid/effort/torque_fraction/**",
                    ],
                ),
            ])
            .into(),
        );
        right.push(
            Tabs::new(["x", "y", "z"].map(|a| {
                plot(
                    &format!("target and beam point {a} (mm)"),
                    &[
                        &format!("+ /target/truth/mm/{a}"),
                        &format!("+ /target/observed/mm/{a}"),
                        &format!("+ /plant/state/beam_point_mm/{a}"),
                    ],
                )
            }))
            .into(),
        );
        right.push(plot(
            if v.treatment {
                "error and gate (mm)"
            } else {
                "error (mm)"
            },
            &[
                "+ /tracker/status/error_mm",
                "+ /tracker/status/error_to_truth_mm",
                "+ /tracker/status/gate_mm",
            ],
        ));
        if v.treatment {
            right.push(
                Tabs::new([
                    plot(
                        "MU",
                        &[
                            "+ /treatment/beam/mu_delivered",
                            "+ /treatment/beam/mu_planned",
                        ],
                    ),
                    Spatial2DView::new("DVH (volume % up, dose % of Rx across)")
                        .with_origin("/dose/dose/dvh")
                        .with_contents(["+ /dose/dose/dvh/**"])
                        .into(),
                ])
                .into(),
            );
        }
    }
    if v.map {
        left.push(
            Spatial2DView::new("map")
                .with_origin("/")
                .with_contents([
                    "+ /mapper/map/**",
                    "+ /world/**",
                    "+ /base/truth/**",
                    "+ /base/odom/**",
                    "+ /mapper/pose/**",
                    "+ /mapper/graph/**",
                    "+ /lidar/scan/**",
                ])
                .into(),
        );
    }
    right.push(TextLogView::new("log").into());
    let mut columns: Vec<ContainerLike> = Vec::new();
    if !left.is_empty() {
        columns.push(Vertical::new(left).into());
    }
    columns.push(Vertical::new(right).into());
    Blueprint::new(Horizontal::new(columns))
        // The views get the room; the panels are a click away. The time axis is simulated
        // time, following the newest data.
        .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_timeline("sim_time")
                .with_play_state(PlayState::Following),
        )
}
