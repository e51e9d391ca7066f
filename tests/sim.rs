//! Simulation runs: IBVS convergence, determinism, occlusion, and the honesty boundary.

use servoscope::camera::Visibility;
use servoscope::control::{self, Observation};
use servoscope::math::{DVec, Vec2};
use servoscope::report::{summarize, RunSummary};
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, RunIo, RunSpec};
use servoscope::telemetry::{RunTrace, Telemetry};
use std::sync::atomic::AtomicBool;

/// Runs a spec and collects every event message.
pub(crate) fn run_with_events(scene: &Scene, spec: &RunSpec) -> (RunTrace, Vec<String>) {
    let c = sim::build_controller(scene, spec).unwrap();
    let stop = AtomicBool::new(false);
    let (tx, rx) = crossbeam_channel::unbounded();
    let io = RunIo {
        telemetry: Some(&tx),
        stop: &stop,
        steps_done: None,
    };
    let trace = sim::run(scene, spec, c, io);
    drop(tx);
    let events = rx
        .iter()
        .filter_map(|m| match m {
            Telemetry::Step { data, .. } => Some(data.events),
            _ => None,
        })
        .flatten()
        .map(|e| e.message)
        .collect();
    (trace, events)
}

fn spec(scene: &Scene, controller: &str, seed: u64, duration_secs: f64) -> RunSpec {
    RunSpec {
        controller: control::resolve(controller, &scene.controller_presets).unwrap(),
        seed,
        duration_secs,
    }
}

fn run(scene: &Scene, controller: &str, seed: u64, duration_secs: f64) -> RunTrace {
    sim::run_headless(scene, &spec(scene, controller, seed, duration_secs)).unwrap()
}

#[test]
fn ibvs_with_exact_beliefs_converges_below_half_a_pixel() {
    let mut s = scene::load("free_camera_square").unwrap();
    s.belief.intrinsics = s.camera.intrinsics;
    s.belief.depth_m = 0.5; // the true depth at the goal
    for name in ["ibvs", "ibvs_desired", "ibvs_mean"] {
        let t = run(&s, name, 1, 10.0);
        assert!(t.final_error_px < 0.5, "{name}: {} px", t.final_error_px);
        assert_eq!(t.visibility_losses, 0, "{name} lost a feature");
    }
}

#[test]
fn ibvs_with_rough_beliefs_still_converges() {
    let s = scene::load("free_camera_square").unwrap();
    assert_ne!(
        s.belief.intrinsics, s.camera.intrinsics,
        "scene should be uncalibrated"
    );
    let t = run(&s, "ibvs", 1, 10.0);
    let initial = t.rows[0].error_norm_px;
    assert!(initial > 100.0, "task is not trivial: {initial} px");
    assert!(t.final_error_px < 0.5, "final {} px", t.final_error_px);
}

#[test]
fn ibvs_brings_the_2dof_arm_to_the_paper_goal() {
    let s = scene::load("han2024_2dof").unwrap();
    let t = run(&s, "ibvs", 1, 6.0);
    let summary = summarize(&t);
    assert!(summary.converged, "{summary:?}");
    assert!(summary.max_abs_torque.iter().all(|&tau| tau <= 10.0 + 1e-9));
}

fn without_timing(mut s: RunSummary) -> RunSummary {
    s.step_time_us.median = 0.0;
    s.step_time_us.p99 = 0.0;
    s.step_time_us.max = 0.0;
    s.realtime_factor = 0.0;
    s
}

#[test]
fn same_seed_gives_identical_results() {
    let s = scene::load("free_camera_occlusion").unwrap();
    let a = without_timing(summarize(&run(&s, "ibvs", 7, 3.0)));
    let b = without_timing(summarize(&run(&s, "ibvs", 7, 3.0)));
    let c = without_timing(summarize(&run(&s, "ibvs", 8, 3.0)));
    assert_eq!(a, b);
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    assert_ne!(
        a.final_error_px, c.final_error_px,
        "the seed must matter under noise"
    );
}

#[test]
fn the_occlusion_scene_hides_exactly_feature_2() {
    let s = scene::load("free_camera_occlusion").unwrap();
    let spec = spec(&s, "ibvs", 1, s.task.duration_secs);
    let c = sim::build_controller(&s, &spec).unwrap();
    let (tx, rx) = crossbeam_channel::unbounded();
    let stop = AtomicBool::new(false);
    let io = RunIo {
        telemetry: Some(&tx),
        stop: &stop,
        steps_done: None,
    };
    let trace = sim::run(&s, &spec, c, io);
    drop(tx);
    let mut occluded_steps = [0usize; 4];
    let mut other_losses = 0;
    let mut measured_while_hidden = 0;
    for msg in rx.iter() {
        if let Telemetry::Step { data, .. } = msg {
            for (i, v) in data.visibility.iter().enumerate() {
                match v {
                    Visibility::Occluded { by } => {
                        assert_eq!(by, "ball");
                        occluded_steps[i] += 1;
                        if data.features_measured_px[i].is_some() {
                            measured_while_hidden += 1;
                        }
                    }
                    Visibility::OutOfView => other_losses += 1,
                    Visibility::Visible => {}
                }
            }
        }
    }
    assert!(
        occluded_steps[2] > 5,
        "feature 2 hidden for {} steps",
        occluded_steps[2]
    );
    assert_eq!(occluded_steps[0] + occluded_steps[1] + occluded_steps[3], 0);
    assert_eq!(other_losses, 0);
    assert_eq!(
        measured_while_hidden, 0,
        "a hidden feature reached the controller"
    );
    assert_eq!(trace.visibility_losses, 1);
    assert!(
        summarize(&trace).converged,
        "final {} px",
        trace.final_error_px
    );
}

/// The honesty boundary: a controller built from two scenes that differ only in the truth
/// (true intrinsics, true mount) commands exactly the same for the same observation.
#[test]
fn controllers_never_see_the_true_camera() {
    let a = scene::load("han2024_2dof").unwrap();
    let mut b = a.clone();
    b.camera.intrinsics.fx_px *= 1.3;
    b.camera.intrinsics.cy_px += 40.0;
    b.camera.ee_from_camera = servoscope::math::iso_from_xyz_rpy([0.01, 0.0, 0.0], [0.0, 0.1, 2.0]);
    let px: Vec<Option<Vec2>> = vec![
        Some(Vec2::new(530.0, 100.0)),
        Some(Vec2::new(730.0, 98.0)),
        None,
        Some(Vec2::new(528.0, 296.0)),
    ];
    let q = DVec::from_column_slice(&[-0.1, 0.1]);
    let qd = DVec::zeros(2);
    for name in ["ibvs", "ibvs_mean", "none"] {
        let spec_a = spec(&a, name, 1, 1.0);
        let mut ca = sim::build_controller(&a, &spec_a).unwrap();
        let mut cb = sim::build_controller(&b, &spec_a).unwrap();
        let obs = Observation {
            step: 0,
            time_secs: 0.0,
            features_px: &px,
            q: &q,
            qd: &qd,
            true_jacobian: None,
        };
        assert_eq!(ca.step(&obs).command, cb.step(&obs).command, "{name}");
    }
}
