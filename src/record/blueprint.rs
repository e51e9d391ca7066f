//! The viewer layout of a session: image planes of every run side by side, one 3D view of
//! the world with every run's arm and camera, time-series panels shared by all runs, the
//! event log, and tabs with the Jacobian tensors.

use super::paths::run_root;
use rerun::blueprint::{
    Blueprint, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView, Tabs, TensorView,
    TextLogView, TimePanel, TimeSeriesView, Vertical,
};

/// A time-series view with `suffix` of every run (`suffix` relative to `/runs/<run>`, may end
/// in `/**`).
fn shared_series(title: &str, roots: &[String], suffixes: &[&str]) -> ContainerLike {
    let contents: Vec<String> = roots
        .iter()
        .flat_map(|root| suffixes.iter().map(move |s| format!("+ {root}/{s}")))
        .collect();
    TimeSeriesView::new(title)
        .with_origin("/runs")
        .with_contents(contents)
        .into()
}

/// The layout for `run_names` (one or many).
pub(crate) fn session_blueprint(run_names: &[String]) -> Blueprint {
    let roots: Vec<String> = run_names.iter().map(|n| run_root(n).to_string()).collect();

    let images: Vec<ContainerLike> = run_names
        .iter()
        .zip(&roots)
        .map(|(name, root)| {
            Spatial2DView::new(format!("{name}: image plane"))
                .with_origin(format!("{root}/image"))
                .into()
        })
        .collect();
    let mut world_contents = vec!["+ /world/**".to_string()];
    for root in &roots {
        world_contents.push(format!("+ {root}/arm/**"));
        world_contents.push(format!("+ {root}/camera"));
        world_contents.push(format!("+ {root}/frustum"));
    }
    let world = Spatial3DView::new("world")
        .with_origin("/")
        .with_contents(world_contents);

    let main_plots = Grid::new([
        shared_series("‖e‖ (px)", &roots, &["error/norm_px"]),
        shared_series("joint torques τ (N·m)", &roots, &["joints/tau/**"]),
        shared_series("joint angles q (rad)", &roots, &["joints/q/**"]),
        shared_series(
            "Jacobian error ‖Ĵ − J‖_F (and running RMSD)",
            &roots,
            &["jacobian/error_fro", "jacobian/rmsd"],
        ),
        shared_series(
            "controller step time (µs)",
            &roots,
            &["timing/step_time_us"],
        ),
    ])
    .with_name("plots");
    let solver_status: Vec<String> = roots
        .iter()
        .map(|r| format!("+ {r}/solver/status"))
        .collect();
    let more_plots = Grid::new([
        shared_series("joint velocities q̇ (rad/s)", &roots, &["joints/qd/**"]),
        shared_series("per-point error (px)", &roots, &["error/per_point/**"]),
        shared_series("visibility (1 = seen)", &roots, &["visibility/**"]),
        shared_series("controller internals", &roots, &["controller/**"]),
        shared_series("camera twist command", &roots, &["camera_twist/**"]),
        shared_series(
            "solver (time µs, iterations, active constraints)",
            &roots,
            &[
                "solver/time_us",
                "solver/iterations",
                "solver/active_constraints",
            ],
        ),
        TextLogView::new("solver status")
            .with_origin("/runs")
            .with_contents(solver_status)
            .into(),
    ])
    .with_name("more plots");

    let events: Vec<String> = roots.iter().map(|r| format!("+ {r}/events")).collect();
    let event_log = TextLogView::new("events")
        .with_origin("/runs")
        .with_contents(events);
    let tensors: Vec<ContainerLike> = run_names
        .iter()
        .zip(&roots)
        .flat_map(|(name, root)| {
            [
                (
                    format!("{name}: Ĵ used"),
                    format!("{root}/jacobian/estimated"),
                ),
                (format!("{name}: J true"), format!("{root}/jacobian/true")),
                (format!("{name}: Ĵ − J"), format!("{root}/jacobian/error")),
            ]
        })
        .map(|(title, origin)| TensorView::new(title).with_origin(origin).into())
        .collect();

    let n = run_names.len().max(1) as f32;
    let top = Horizontal::new([
        Grid::new(images).with_name("image planes").into(),
        world.into(),
    ])
    .with_column_shares([n.min(3.0) * 1.5, 2.0]);
    let bottom = Horizontal::new([
        Tabs::new([main_plots.into(), more_plots.into()]).into(),
        Vertical::new([
            event_log.into(),
            Tabs::new(tensors).with_name("jacobians").into(),
        ])
        .into(),
    ])
    .with_column_shares([3.0, 1.2]);
    Blueprint::new(Vertical::new([top.into(), bottom.into()]).with_row_shares([1.0, 1.0]))
        .with_auto_views(false)
        .with_time_panel(TimePanel::new().with_timeline("sim_time"))
}
