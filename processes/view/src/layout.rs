//! The viewer's layout (a Rerun blueprint sent with the recording): the camera with its
//! overlays large, the policy beside it, and the plots grouped by what they measure.

use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, TimePanel,
    TimeSeriesView, Vertical,
};

/// The layout, made active when the view starts (a viewer keeps the last layout it saw
/// for an application otherwise, its own automatic one included).
pub fn blueprint() -> Blueprint {
    let camera = Spatial2DView::new("camera: tracked (green, id), truth (blue), tool, move")
        .with_origin("/camera");
    let policy = Horizontal::new([
        Spatial2DView::new("value map (dx right, dy down)")
            .with_origin("/policy")
            .with_contents(["/policy/value_map"])
            .into(),
        Spatial2DView::new("greedy action around the tool")
            .with_origin("/greedy_field")
            .into(),
    ]);
    let left = Vertical::new([camera.into(), policy.into()]).with_row_shares([2.0, 1.0]);
    let plots = Vertical::new([
        TimeSeriesView::new("reward, ε")
            .with_origin("/learning")
            .with_contents(["/learning/avg_reward", "/learning/epsilon"])
            .into(),
        TimeSeriesView::new("tracking")
            .with_origin("/tracking")
            .into(),
        TimeSeriesView::new("latency (ms)")
            .with_origin("/latency")
            .with_contents([
                "/latency/e2e_command_ms",
                "/latency/tracker_compute_ms",
                "/latency/learner_compute_ms",
                "/latency/frames_transit_ms",
            ])
            .into(),
        TimeSeriesView::new("frames/s, dropped")
            .with_origin("/view")
            .into(),
    ]);
    Blueprint::new(Horizontal::new([left.into(), plots.into()]).with_column_shares([3.0, 2.0]))
        .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_state(PanelState::Collapsed)
                .with_timeline("frame"),
        )
}
