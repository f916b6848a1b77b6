//! The mirror's default layout (a Rerun blueprint).

/// The default layout: the arm in 3-D and the map in 2-D on the left, the joint and tracking
/// plots and the text log on the right.
pub fn default_blueprint() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::components::PanelState;
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView,
        TextLogView, TimePanel, TimeSeriesView, Vertical,
    };
    Blueprint::new(Horizontal::new([
        Vertical::new([
            Spatial3DView::new("arm")
                .with_origin("/")
                .with_contents(["+ /plant/**", "+ /target/**", "- /plant/state/joints/**"])
                .into(),
            Spatial2DView::new("map")
                .with_origin("/")
                .with_contents([
                    "+ /mapper/map/**",
                    "+ /world/**",
                    "+ /base/truth/**",
                    "+ /base/odom/**",
                    "+ /mapper/pose/**",
                    "+ /lidar/scan/**",
                ])
                .into(),
        ])
        .into(),
        Vertical::new([
            TimeSeriesView::new("joints")
                .with_origin("/plant/state/joints")
                .into(),
            TimeSeriesView::new("tracking")
                .with_origin("/tracker/status")
                .into(),
            TextLogView::new("log").into(),
        ])
        .into(),
    ]))
    // The views get the room; the panels are a click away. The time axis is simulated time.
    .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
    .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
    .with_time_panel(TimePanel::new().with_timeline("sim_time"))
}
