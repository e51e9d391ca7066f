//! The fixed-step simulation loop: sense → control → actuate, one control period at a time,
//! streaming [`Telemetry`] and returning a compact [`RunTrace`] for metrics. Deterministic
//! for a given seed: the only randomness is the plant's seeded noise stream.

mod plant;
mod rendered;
mod step;

pub use plant::{Actuated, Advanced, Plant, Sensed};
pub use step::{pixel_errors, step_telemetry};
use step::{run_step, LoopState, Stop, TelemetryOut};

use crate::control::{self, Controller, Kinematics, Observation, Prior, ResolvedController};
use crate::math::Real;
use crate::scene::Scene;
use crate::telemetry::{EndReason, RunHeader, RunTrace, Telemetry};
use crossbeam_channel::Sender;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// What to run: which controller, which seed, for how long.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// The controller, resolved from its name.
    pub controller: ResolvedController,
    /// Seed of the noise stream.
    pub seed: u64,
    /// Simulated duration, seconds.
    pub duration_secs: Real,
}

/// The prior knowledge a controller gets from a scene: the belief, the desired pixels and
/// the robot's kinematics. Nothing from the true camera except the image size.
pub fn prior_from_scene(scene: &Scene) -> Prior {
    Prior {
        intrinsics: scene.belief.intrinsics,
        ee_from_camera: scene.belief.ee_from_camera,
        depth_m: scene.belief.depth_m,
        desired_px: scene.task.desired_px.clone(),
        image_size_px: (scene.camera.sensor.width_px, scene.camera.sensor.height_px),
        dt_secs: scene.task.dt_secs,
        kinematics: Kinematics::new(scene.robot.clone()),
        koopman: None,
        oracle: None,
    }
}

/// Builds the run's controller and runs it to the end without telemetry or a stop request
/// (benchmarks, tests, batch experiments that only need the trace).
pub fn run_headless(scene: &Scene, spec: &RunSpec) -> Result<RunTrace, control::ControlError> {
    let controller = build_controller(scene, spec)?;
    let stop = AtomicBool::new(false);
    let io = RunIo {
        telemetry: None,
        stop: &stop,
        steps_done: None,
    };
    Ok(run(scene, spec, controller, io))
}

/// Builds the controller of a run spec for a scene (notes, such as a Koopman model fitted
/// because none was shipped for the arm, are dropped; [`prepare_controller`] returns them).
pub fn build_controller(
    scene: &Scene,
    spec: &RunSpec,
) -> Result<Box<dyn Controller>, control::ControlError> {
    prepare_controller(scene, spec).map(|(controller, _)| controller)
}

/// Builds the controller of a run spec for a scene, with the notes for the user (e.g. that
/// a Koopman model was fitted because none was shipped for this arm).
pub fn prepare_controller(
    scene: &Scene,
    spec: &RunSpec,
) -> Result<(Box<dyn Controller>, Vec<String>), control::ControlError> {
    let mut prior = prior_from_scene(scene);
    let mut notes = Vec::new();
    let info = spec.controller.info();
    if let Some(n_lift) = spec.controller.koopman_n_lift()? {
        // The identification experiment of Algorithm 2 on the arm (plant side): the
        // controller gets the identified model, not the equations of motion.
        let (model, note) = crate::koopman::model_for_scene(scene, n_lift).map_err(|e| {
            control::ControlError::Invalid {
                name: spec.controller.name.clone(),
                message: e.to_string(),
            }
        })?;
        notes.extend(note);
        prior.koopman = Some(model);
    }
    if info.oracle {
        // Oracle baselines (their names say so) see the plant's truth: that of the start
        // (scripted disturbances change only the plant's own copy).
        prior.oracle = Some(control::Oracle {
            robot: scene.robot.clone(),
            intrinsics: scene.camera.intrinsics,
            ee_from_camera: scene.camera.ee_from_camera,
            target_points_world: scene.target_points_world.clone(),
        });
    }
    Ok((spec.controller.build(prior)?, notes))
}

/// The run header sent before the first step.
pub fn run_header(scene: &Scene, spec: &RunSpec) -> RunHeader {
    run_header_for(
        scene,
        &spec.controller.name,
        spec.controller.kind.as_str(),
        spec.seed,
        spec.duration_secs,
    )
}

/// The header of a run named `run_name` of `kind` on `scene` (also used by experiments that
/// record several estimators on one motion).
pub fn run_header_for(
    scene: &Scene,
    run_name: &str,
    kind: &str,
    seed: u64,
    duration_secs: Real,
) -> RunHeader {
    let frustum = crate::camera::Frustum::new(&scene.camera.intrinsics, &scene.camera.sensor);
    let limits = scene.robot.limits();
    RunHeader {
        run_name: run_name.to_string(),
        controller_kind: kind.to_string(),
        scene_name: scene.name.clone(),
        seed,
        dt_secs: scene.task.dt_secs,
        duration_secs,
        robot_kind: scene.robot.kind().to_string(),
        dof: scene.robot.dof(),
        tau_max_nm: if scene.robot.dynamics().is_some() {
            limits.tau_max_nm.iter().copied().collect()
        } else {
            vec![Real::INFINITY; scene.robot.dof()]
        },
        width_px: scene.camera.sensor.width_px,
        height_px: scene.camera.sensor.height_px,
        true_intrinsics: scene.camera.intrinsics,
        frustum_corners_camera: frustum.corners_in_camera(),
        desired_px: scene.task.desired_px.clone(),
        target_points_world: scene.target_points_world.clone(),
        obstacles: scene.obstacles.clone(),
        tolerance_px: scene.task.tolerance_px,
        camera_model: scene.camera.model,
    }
}

/// How a run talks to the outside: telemetry out, a stop flag in, a progress counter out.
#[derive(Clone, Copy)]
pub struct RunIo<'a> {
    /// Telemetry channel; sending blocks when it is full (back-pressure, nothing dropped).
    /// If the receiver is gone the run goes on without it.
    pub telemetry: Option<&'a Sender<Telemetry>>,
    /// Set to stop the run early (Ctrl-C).
    pub stop: &'a AtomicBool,
    /// Incremented once per finished step.
    pub steps_done: Option<&'a AtomicU64>,
}

/// What an experiment sees of one step, beside the controller: the observation the
/// controller got, the plant's truth at that instant and what the actuation did. For
/// plant-side measurements (scoring an estimator against the truth), never for control.
pub struct StepView<'a> {
    /// Step index, from 0.
    pub step: u64,
    /// Time of the observation, seconds.
    pub time_secs: Real,
    /// What the controller saw.
    pub observation: &'a Observation<'a>,
    /// The plant's sensing at the observation: measured and true pixels, visibility, true
    /// camera pose and frames.
    pub sensed: &'a Sensed,
    /// What the actuation did with the controller's command (`None` when the command was
    /// not finite and the run stops).
    pub actuated: Option<&'a Actuated>,
}

/// An extension point of the simulation loop: called once per step, after the command is
/// applied (see [`run_observed`]).
pub trait StepObserver {
    /// Looks at one step.
    fn observe(&mut self, view: &StepView<'_>);
}

/// Runs one controller on a scene. Stops early when `io.stop` becomes true or the state
/// turns non-finite.
pub fn run(scene: &Scene, spec: &RunSpec, controller: Box<dyn Controller>, io: RunIo) -> RunTrace {
    run_observed(scene, spec, controller, io, None)
}

/// [`run`] with an observer that sees every step (experiments that measure something
/// beside the controller, e.g. estimators fed the same pixels).
pub fn run_observed(
    scene: &Scene,
    spec: &RunSpec,
    mut controller: Box<dyn Controller>,
    io: RunIo,
    mut observer: Option<&mut dyn StepObserver>,
) -> RunTrace {
    let wall = Instant::now();
    let name = spec.controller.name.clone();
    let mut out_channel = TelemetryOut {
        tx: io.telemetry.cloned(),
        run_name: name.clone(),
    };
    out_channel.send(Telemetry::Begin(Box::new(run_header(scene, spec))));

    let dt = scene.task.dt_secs;
    let steps = step_count(spec.duration_secs, dt);
    let mut plant = Plant::new(scene, spec.seed);
    if out_channel.is_live() {
        plant.keep_images(((rendered::IMAGE_EVERY_SECS / dt).round() as u64).max(1));
    }
    let mut state = LoopState::new(
        scene.target_points_world.len(),
        steps,
        spec.controller.true_jacobian,
    );
    let mut end: Stop = (EndReason::Completed, None);
    for step in 0..steps {
        if io.stop.load(Ordering::Relaxed) {
            end.0 = EndReason::Interrupted;
            break;
        }
        let stopped = run_step(
            scene,
            &mut plant,
            controller.as_mut(),
            &mut state,
            step,
            &mut out_channel,
            observer.as_deref_mut(),
        );
        if let Some(counter) = io.steps_done {
            counter.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(stopped) = stopped {
            end = stopped;
            break;
        }
    }
    let (end_reason, end_detail) = end;

    // Error after the last step.
    let final_error_px = if end_reason == EndReason::NonFinite {
        Real::NAN
    } else {
        plant.advance_to(state.rows.len() as Real * dt);
        pixel_errors(&plant.sense(), &scene.task.desired_px).1
    };
    out_channel.send(Telemetry::End {
        run_name: name.clone(),
        reason: end_reason,
    });
    RunTrace {
        run_name: name,
        controller_kind: spec.controller.kind.to_string(),
        dt_secs: dt,
        tolerance_px: scene.task.tolerance_px,
        rows: state.rows,
        final_error_px,
        visibility_losses: state.visibility_losses,
        end_reason,
        end_detail,
        wall_time_secs: wall.elapsed().as_secs_f64(),
        disturbances: scene
            .disturbances
            .iter()
            .map(|d| crate::telemetry::DisturbanceMark {
                kind: d.kind_name().to_string(),
                at_secs: d.start_secs(),
                label: d.label(),
            })
            .collect(),
    }
}

/// Number of control steps in `duration_secs`.
pub fn step_count(duration_secs: Real, dt_secs: Real) -> u64 {
    (duration_secs / dt_secs).round().max(1.0) as u64
}
