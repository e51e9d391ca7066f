//! The fixed-step simulation loop: sense → control → actuate, one control period at a time,
//! streaming [`Telemetry`] and returning a compact [`RunTrace`] for metrics. Deterministic
//! for a given seed: the only randomness is the plant's seeded noise stream.

mod plant;

pub use plant::{Actuated, Plant, Sensed};

use crate::control::{self, Controller, Kinematics, Observation, Prior, ResolvedController};
use crate::math::Real;
use crate::scene::Scene;
use crate::telemetry::{
    EndReason, Event, EventKind, RunHeader, RunTrace, StepTelemetry, Telemetry, TraceRow,
};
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
        // Oracle baselines (their names say so) see the plant's truth.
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
    let stop = io.stop;
    let mut out_channel = TelemetryOut(io.telemetry.cloned());
    out_channel.send(Telemetry::Begin(Box::new(run_header(scene, spec))));

    let dt = scene.task.dt_secs;
    let steps = step_count(spec.duration_secs, dt);
    let m = scene.target_points_world.len();
    let mut plant = Plant::new(scene, spec.seed);
    let mut rows = Vec::with_capacity(steps as usize);
    let mut was_visible = vec![true; m];
    let mut visibility_losses = 0;
    let mut converged_logged = false;
    let mut end_reason = EndReason::Completed;
    let mut end_detail = None;

    for step in 0..steps {
        if stop.load(Ordering::Relaxed) {
            end_reason = EndReason::Interrupted;
            break;
        }
        let t = step as Real * dt;
        let sensed = plant.sense();
        let mut events = Vec::new();
        for (i, vis) in sensed.visibility.iter().enumerate() {
            let now = vis.is_visible();
            if was_visible[i] && !now {
                visibility_losses += 1;
                events.push(Event {
                    kind: EventKind::FeatureLost,
                    message: format!("feature {i} lost: {vis:?}"),
                });
            } else if !was_visible[i] && now {
                events.push(Event {
                    kind: EventKind::FeatureRegained,
                    message: format!("feature {i} visible again"),
                });
            }
            was_visible[i] = now;
        }
        let (error_per_point_px, error_norm_px) = errors(&sensed, &scene.task.desired_px);

        let q_obs = plant.q.clone();
        let qd_obs = plant.qd.clone();
        let obs = Observation {
            step,
            time_secs: t,
            features_px: &sensed.measured_px,
            q: &q_obs,
            qd: &qd_obs,
        };
        let started = Instant::now();
        let mut out = controller.step(&obs);
        let step_time_us = started.elapsed().as_secs_f64() * 1e6;
        for message in &out.events {
            events.push(Event {
                kind: EventKind::Controller,
                message: message.clone(),
            });
        }

        let command_finite = match &out.command {
            control::Command::Torque(v) | control::Command::JointVelocity(v) => {
                v.iter().all(|x| x.is_finite())
            }
            control::Command::CameraTwist(v) => v.iter().all(|x| x.is_finite()),
        };
        let actuated = if command_finite {
            Some(plant.actuate(&out.command, dt, scene.task.substeps))
        } else {
            None
        };
        if let Some(observer) = observer.as_mut() {
            observer.observe(&StepView {
                step,
                time_secs: t,
                observation: &obs,
                sensed: &sensed,
                actuated: actuated.as_ref(),
            });
        }
        if let Some(a) = &actuated {
            if a.saturated_joints > 0 {
                events.push(Event {
                    kind: EventKind::Saturation,
                    message: format!(
                        "{} joint command(s) clipped at the limits",
                        a.saturated_joints
                    ),
                });
            }
            for &j in &a.joint_limit_hits {
                events.push(Event {
                    kind: EventKind::JointLimit,
                    message: format!("joint {j} stopped at its position limit"),
                });
            }
            if let Some(msg) = &a.mismatch {
                events.push(Event {
                    kind: EventKind::Controller,
                    message: msg.clone(),
                });
            }
        }
        if !converged_logged && error_norm_px <= scene.task.tolerance_px {
            converged_logged = true;
            events.push(Event {
                kind: EventKind::Converged,
                message: format!(
                    "‖e‖ = {error_norm_px:.3} px ≤ tolerance {} px",
                    scene.task.tolerance_px
                ),
            });
        }
        let stopped = actuated.is_none() || !plant.is_finite();
        if stopped {
            events.push(Event {
                kind: EventKind::Stopped,
                message: "non-finite command or state: run stopped (the recording so far is kept)"
                    .to_string(),
            });
        }
        let controller_end = out.end_run.take();
        if let Some(end) = &controller_end {
            events.push(Event {
                kind: EventKind::Stopped,
                message: format!(
                    "{}: run stopped (the recording so far is kept)",
                    end.message
                ),
            });
        }

        let tau_nm: Vec<Real> = actuated
            .as_ref()
            .map(|a| a.tau_nm.iter().copied().collect())
            .unwrap_or_else(|| vec![0.0; scene.robot.dof()]);
        let out_of_view = sensed
            .visibility
            .iter()
            .filter(|v| matches!(v, crate::camera::Visibility::OutOfView))
            .count() as u32;
        let jacobian_true = (out.jacobian_used.is_some() || out_channel.is_live())
            .then(|| sensed.true_interaction_matrix(scene))
            .flatten();
        let jacobian_error_fro = match (&out.jacobian_used, &jacobian_true) {
            (Some(used), Some(truth)) if used.shape() == truth.shape() => {
                Some((used - truth).norm())
            }
            _ => None,
        };
        rows.push(TraceRow {
            sim_time_secs: t,
            error_norm_px,
            tau_nm: tau_nm.clone(),
            saturated_joints: actuated.as_ref().map_or(0, |a| a.saturated_joints),
            features_missing: sensed.measured_px.iter().filter(|p| p.is_none()).count() as u32,
            features_out_of_view: out_of_view,
            joint_limit_hit: actuated
                .as_ref()
                .is_some_and(|a| !a.joint_limit_hits.is_empty()),
            step_time_us,
            jacobian_error_fro,
            solver: out.solver.clone(),
            camera_twist: out.camera_twist.map(|t| {
                let mut a = [0.0; 6];
                a.copy_from_slice(t.as_slice());
                a
            }),
        });
        if out_channel.is_live() {
            let data = StepTelemetry {
                step,
                sim_time_secs: t,
                q: q_obs.iter().copied().collect(),
                qd: qd_obs.iter().copied().collect(),
                tau_nm,
                jacobian_true,
                frames_world: sensed.frames_world,
                world_from_camera: sensed.world_from_camera,
                features_true_px: sensed.true_px,
                features_measured_px: sensed.measured_px,
                visibility: sensed.visibility,
                error_per_point_px,
                error_norm_px,
                jacobian_used: out.jacobian_used,
                camera_twist_cmd: out.camera_twist,
                controller_scalars: out.scalars,
                estimator_scalars: out
                    .estimator
                    .into_iter()
                    .map(|(n, v)| (n.to_string(), v))
                    .collect(),
                solver: out.solver,
                saturated_joints: actuated.as_ref().map_or(0, |a| a.saturated_joints),
                step_time_us,
                events,
            };
            out_channel.send(Telemetry::Step {
                run_name: name.clone(),
                data: Box::new(data),
            });
        }
        if let Some(counter) = io.steps_done {
            counter.fetch_add(1, Ordering::Relaxed);
        }
        if stopped {
            end_reason = EndReason::NonFinite;
            break;
        }
        if let Some(end) = controller_end {
            end_reason = end.reason;
            end_detail = Some(end.message);
            break;
        }
    }

    // Error after the last step.
    let final_error_px = if end_reason == EndReason::NonFinite {
        Real::NAN
    } else {
        errors(&plant.sense(), &scene.task.desired_px).1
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
        rows,
        final_error_px,
        visibility_losses,
        end_reason,
        end_detail,
        wall_time_secs: wall.elapsed().as_secs_f64(),
    }
}

/// Per-point and total pixel error of the noise-free projection (NaN behind the camera).
fn errors(sensed: &Sensed, desired: &[crate::math::Vec2]) -> (Vec<Real>, Real) {
    let per: Vec<Real> = sensed
        .true_px
        .iter()
        .zip(desired)
        .map(|(p, d)| p.map_or(Real::NAN, |p| (p - d).norm()))
        .collect();
    let norm = per.iter().map(|e| e * e).sum::<Real>().sqrt();
    (per, norm)
}

/// Number of control steps in `duration_secs`.
pub fn step_count(duration_secs: Real, dt_secs: Real) -> u64 {
    (duration_secs / dt_secs).round().max(1.0) as u64
}

/// The telemetry sender of a run; forgets the channel once the receiver is gone.
struct TelemetryOut(Option<Sender<Telemetry>>);

impl TelemetryOut {
    fn is_live(&self) -> bool {
        self.0.is_some()
    }

    fn send(&mut self, msg: Telemetry) {
        if let Some(tx) = &self.0 {
            if tx.send(msg).is_err() {
                self.0 = None;
            }
        }
    }
}
