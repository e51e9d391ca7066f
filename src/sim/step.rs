//! One step of the simulation loop, in the order it happens: sense (and the visibility
//! events), control (timed), actuate (and its events), observe, then the step's trace row and
//! telemetry. [`step_telemetry`] is the one builder of [`StepTelemetry`]: the loop adds what
//! its controller said, experiments that watch the loop (the Jacobian experiment) what their
//! estimators said.

use super::{Actuated, Advanced, Plant, Sensed, StepObserver, StepView};
use crate::control::{self, ControlOutput, Controller, Observation};
use crate::math::{DMat, Real, Vec2};
use crate::scene::Scene;
use crate::telemetry::{
    EndReason, Event, EventKind, StepTelemetry, Telemetry, TraceRow, TrueCamera,
};
use std::time::Instant;

/// Per-point and total pixel error of the noise-free projection (NaN behind the camera).
pub fn pixel_errors(sensed: &Sensed, desired: &[Vec2]) -> (Vec<Real>, Real) {
    let per: Vec<Real> = sensed
        .true_px
        .iter()
        .zip(desired)
        .map(|(p, d)| p.map_or(Real::NAN, |p| (p - d).norm()))
        .collect();
    let norm = per.iter().map(|e| e * e).sum::<Real>().sqrt();
    (per, norm)
}

/// What the plant did and sensed at `view`, with the true Jacobian when known: the
/// [`StepTelemetry`] of a step with nothing from a controller yet (no Jacobian used, no
/// twist, no internals, no events).
pub fn step_telemetry(
    scene: &Scene,
    view: &StepView<'_>,
    jacobian_true: Option<DMat>,
) -> StepTelemetry {
    let (sensed, obs) = (view.sensed, view.observation);
    let (error_per_point_px, error_norm_px) = pixel_errors(sensed, &scene.task.desired_px);
    let (tau_nm, saturated_joints) = view.actuated.map_or_else(
        || (vec![0.0; scene.robot.dof()], 0),
        |a| (a.tau_nm.iter().copied().collect(), a.saturated_joints),
    );
    StepTelemetry {
        step: view.step,
        sim_time_secs: view.time_secs,
        q: obs.q.iter().copied().collect(),
        qd: obs.qd.iter().copied().collect(),
        tau_nm,
        frames_world: sensed.frames_world.clone(),
        world_from_camera: sensed.world_from_camera,
        features_true_px: sensed.true_px.clone(),
        features_measured_px: sensed.measured_px.clone(),
        visibility: sensed.visibility.clone(),
        camera_image: sensed.image.clone(),
        detection_status: sensed.detection_status(),
        detection_error_px: sensed.detection_error_px(),
        error_per_point_px,
        error_norm_px,
        jacobian_true,
        saturated_joints,
        ..StepTelemetry::default()
    }
}

/// What the controller said at this step, with its time and the step's events.
fn add_controller_output(
    data: &mut StepTelemetry,
    out: ControlOutput,
    step_time_us: Real,
    events: Vec<Event>,
) {
    data.jacobian_used = out.jacobian_used;
    data.camera_twist_cmd = out.camera_twist;
    data.controller_scalars = out.scalars;
    data.estimator_scalars = out
        .estimator
        .into_iter()
        .map(|(n, v)| (n.to_string(), v))
        .collect();
    data.solver = out.solver;
    data.step_time_us = step_time_us;
    data.events = events;
}

/// The truth the recording draws, where a disturbance changed it at this step.
fn add_world_changes(data: &mut StepTelemetry, plant: &Plant<'_>, advanced: &Advanced) {
    if advanced.target_moved {
        data.target_points_world = Some(plant.truth().target_points_world.clone());
    }
    if advanced.intrinsics_changed {
        data.true_camera = Some(TrueCamera {
            intrinsics: plant.truth().intrinsics,
            frustum_corners_camera: plant.frustum().corners_in_camera(),
        });
    }
}

/// The telemetry sender of a run (named `run_name`); forgets the channel once the receiver
/// is gone.
pub(super) struct TelemetryOut {
    pub(super) tx: Option<crossbeam_channel::Sender<Telemetry>>,
    pub(super) run_name: String,
}

impl TelemetryOut {
    pub(super) fn is_live(&self) -> bool {
        self.tx.is_some()
    }

    pub(super) fn send(&mut self, msg: Telemetry) {
        if let Some(tx) = &self.tx {
            if tx.send(msg).is_err() {
                self.tx = None;
            }
        }
    }
}

/// What the loop carries from step to step.
pub(super) struct LoopState {
    pub(super) rows: Vec<TraceRow>,
    was_visible: Vec<bool>,
    pub(super) visibility_losses: u32,
    converged_logged: bool,
    /// Hand the controller the true image Jacobian with each observation (`diagnose`'s
    /// `+true_jacobian` variants, [`control::ResolvedController::true_jacobian`]).
    hand_true_jacobian: bool,
}

impl LoopState {
    pub(super) fn new(features: usize, steps: u64, hand_true_jacobian: bool) -> Self {
        Self {
            rows: Vec::with_capacity(steps as usize),
            was_visible: vec![true; features],
            visibility_losses: 0,
            converged_logged: false,
            hand_true_jacobian,
        }
    }

    /// The features lost and regained since the previous step.
    fn visibility_events(&mut self, sensed: &Sensed) -> Vec<Event> {
        let mut events = Vec::new();
        for (i, vis) in sensed.visibility.iter().enumerate() {
            let now = vis.is_visible();
            if self.was_visible[i] && !now {
                self.visibility_losses += 1;
                events.push(Event {
                    kind: EventKind::FeatureLost,
                    message: format!("feature {i} lost: {vis:?}"),
                });
            } else if !self.was_visible[i] && now {
                events.push(Event {
                    kind: EventKind::FeatureRegained,
                    message: format!("feature {i} visible again"),
                });
            }
            self.was_visible[i] = now;
        }
        events
    }

    /// The first step within the tolerance.
    fn converged_event(&mut self, error_norm_px: Real, tolerance_px: Real) -> Option<Event> {
        if self.converged_logged || error_norm_px > tolerance_px {
            return None;
        }
        self.converged_logged = true;
        Some(Event {
            kind: EventKind::Converged,
            message: format!("‖e‖ = {error_norm_px:.3} px ≤ tolerance {tolerance_px} px"),
        })
    }
}

/// Why the loop stops after a step, with the controller's message.
pub(super) type Stop = (EndReason, Option<String>);

/// Runs step `step`: sense → control → actuate → observe, then its trace row and (when the
/// channel is live) its telemetry. `Some` when the run ends after it.
pub(super) fn run_step<'o>(
    scene: &Scene,
    plant: &mut Plant<'_>,
    controller: &mut dyn Controller,
    state: &mut LoopState,
    step: u64,
    out_channel: &mut TelemetryOut,
    observer: Option<&mut (dyn StepObserver + 'o)>,
) -> Option<Stop> {
    let dt = scene.task.dt_secs;
    let t = step as Real * dt;
    let advanced = plant.advance_to(t);
    let sensed = plant.sense();
    let mut events: Vec<Event> = advanced
        .started
        .iter()
        .map(|label| Event {
            kind: EventKind::Disturbance,
            message: format!("disturbance: {label} (the controller is not told)"),
        })
        .collect();
    events.extend(state.visibility_events(&sensed));
    let error_norm_px = pixel_errors(&sensed, &scene.task.desired_px).1;

    let q_obs = plant.q.clone();
    let qd_obs = plant.qd.clone();
    // The truth a `+true_jacobian` variant is handed (computed once: the trace compares
    // the Jacobian used with the same matrix).
    let handed_jacobian = state
        .hand_true_jacobian
        .then(|| sensed.true_interaction_matrix(scene))
        .flatten();
    let obs = Observation {
        step,
        time_secs: t,
        features_px: &sensed.measured_px,
        q: &q_obs,
        qd: &qd_obs,
        true_jacobian: handed_jacobian.as_ref(),
    };
    let started = Instant::now();
    let mut out = controller.step(&obs);
    let step_time_us = started.elapsed().as_secs_f64() * 1e6;
    events.extend(out.events.iter().map(|message| Event {
        kind: EventKind::Controller,
        message: message.clone(),
    }));

    let actuated = command_is_finite(&out.command)
        .then(|| plant.actuate(&out.command, dt, scene.task.substeps));
    let view = StepView {
        step,
        time_secs: t,
        observation: &obs,
        sensed: &sensed,
        actuated: actuated.as_ref(),
    };
    if let Some(observer) = observer {
        observer.observe(&view);
    }
    events.extend(actuation_events(actuated.as_ref()));
    events.extend(state.converged_event(error_norm_px, scene.task.tolerance_px));
    let non_finite = actuated.is_none() || !plant.is_finite();
    if non_finite {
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

    let jacobian_true = match &handed_jacobian {
        Some(l) => Some(l.clone()),
        None => (out.jacobian_used.is_some() || out_channel.is_live())
            .then(|| sensed.true_interaction_matrix(scene))
            .flatten(),
    };
    state.rows.push(trace_row(
        &view,
        scene,
        &out,
        error_norm_px,
        jacobian_true.as_ref(),
        step_time_us,
    ));
    if out_channel.is_live() {
        let mut data = step_telemetry(scene, &view, jacobian_true);
        add_controller_output(&mut data, out, step_time_us, events);
        add_world_changes(&mut data, plant, &advanced);
        let run_name = out_channel.run_name.clone();
        out_channel.send(Telemetry::Step {
            run_name,
            data: Box::new(data),
        });
    }
    if non_finite {
        return Some((EndReason::NonFinite, None));
    }
    controller_end.map(|end| (end.reason, Some(end.message)))
}

fn command_is_finite(command: &control::Command) -> bool {
    match command {
        control::Command::Torque(v) | control::Command::JointVelocity(v) => {
            v.iter().all(|x| x.is_finite())
        }
        control::Command::CameraTwist(v) => v.iter().all(|x| x.is_finite()),
    }
}

/// The saturation, joint-limit and mismatch events of the actuation.
fn actuation_events(actuated: Option<&Actuated>) -> Vec<Event> {
    let Some(a) = actuated else {
        return Vec::new();
    };
    let mut events = Vec::new();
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
    events
}

/// The step's row of the run's trace (what the report needs, no matrices).
fn trace_row(
    view: &StepView<'_>,
    scene: &Scene,
    out: &ControlOutput,
    error_norm_px: Real,
    jacobian_true: Option<&DMat>,
    step_time_us: Real,
) -> TraceRow {
    let (sensed, actuated) = (view.sensed, view.actuated);
    let jacobian_error_fro = match (&out.jacobian_used, jacobian_true) {
        (Some(used), Some(truth)) if used.shape() == truth.shape() => Some((used - truth).norm()),
        _ => None,
    };
    TraceRow {
        sim_time_secs: view.time_secs,
        error_norm_px,
        tau_nm: actuated.map_or_else(
            || vec![0.0; scene.robot.dof()],
            |a| a.tau_nm.iter().copied().collect(),
        ),
        saturated_joints: actuated.map_or(0, |a| a.saturated_joints),
        features_missing: sensed.measured_px.iter().filter(|p| p.is_none()).count() as u32,
        features_out_of_view: sensed
            .visibility
            .iter()
            .filter(|v| matches!(v, crate::camera::Visibility::OutOfView))
            .count() as u32,
        joint_limit_hit: actuated.is_some_and(|a| !a.joint_limit_hits.is_empty()),
        step_time_us,
        jacobian_error_fro,
        solver: out.solver.clone(),
        camera_twist: out.camera_twist.map(|t| {
            let mut a = [0.0; 6];
            a.copy_from_slice(t.as_slice());
            a
        }),
        detection_status: sensed.detection_status(),
        detection_error_px: sensed.detection_error_px(),
        detection_swaps: sensed.detection_swaps(),
    }
}
