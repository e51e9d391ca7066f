//! Plain data a simulation run sends out: a header once, one record per control step, and an
//! end marker. It carries ground truth (true pixels, true interaction matrix) for logging and
//! metrics only; nothing here flows back to a controller. `record` and `report` know a run
//! only through these types.

use crate::camera::{Intrinsics, Obstacle, Visibility};
use crate::math::{DMat, Iso3, Real, Twist, Vec2, Vec3};
use crate::vision::detect::DetectionStatus;
use crate::vision::{CameraModel, GreyImage};
use std::sync::Arc;

/// What the recorder and the report need to know about a run before its first step.
#[derive(Debug, Clone)]
pub struct RunHeader {
    /// Name of the run: the controller (or preset) name, used in entity paths `/runs/<name>`.
    pub run_name: String,
    /// Controller kind behind the name (e.g. `ibvs` for the preset `ibvs_mean`).
    pub controller_kind: String,
    /// Scene name.
    pub scene_name: String,
    /// Seed of every random draw of the run.
    pub seed: u64,
    /// Control period, seconds.
    pub dt_secs: Real,
    /// Simulated duration requested, seconds.
    pub duration_secs: Real,
    /// Robot kind (`planar2r`, `dh`, `free_camera`).
    pub robot_kind: String,
    /// Number of joints (6 for the free camera).
    pub dof: usize,
    /// Torque limits per joint, N·m (infinite when unlimited or kinematic).
    pub tau_max_nm: Vec<Real>,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// The true camera intrinsics (ground truth, for drawing the pinhole).
    pub true_intrinsics: Intrinsics,
    /// Frustum corners in the camera frame (near plane first), for drawing.
    pub frustum_corners_camera: [Vec3; 8],
    /// Desired feature pixels.
    pub desired_px: Vec<Vec2>,
    /// Target points in the world frame, metres.
    pub target_points_world: Vec<Vec3>,
    /// Obstacles in the world.
    pub obstacles: Vec<Obstacle>,
    /// Convergence tolerance on ‖e‖₂, pixels.
    pub tolerance_px: Real,
    /// The camera: points, or rendered (the recording then holds its frames).
    pub camera_model: CameraModel,
}

/// The true camera's intrinsics and the frustum they give (for drawing the pinhole).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueCamera {
    /// The true intrinsics.
    pub intrinsics: Intrinsics,
    /// Frustum corners in the camera frame (near plane first).
    pub frustum_corners_camera: [Vec3; 8],
}

/// Statistics of an optimisation solved by a controller in one step.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverStats {
    /// Solver status, e.g. `Solved`, `MaxIterations`, `PrimalInfeasible`.
    pub status: String,
    /// Iterations used.
    pub iterations: u32,
    /// Solve time, microseconds.
    pub time_us: Real,
    /// Number of inequality constraints active at the solution.
    pub active_constraints: u32,
}

/// Kind of a notable event, logged to the recording's `events` text log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// A feature became invisible (out of view or occluded).
    FeatureLost,
    /// A feature became visible again.
    FeatureRegained,
    /// The actuation layer clipped a command at a limit.
    Saturation,
    /// A joint passed its position limit.
    JointLimit,
    /// A controller-side message (e.g. infeasible QP, estimator rejected a measurement).
    Controller,
    /// The run stopped early: non-finite state, interrupted, or diverged.
    Stopped,
    /// The error first dropped below the tolerance.
    Converged,
    /// A scripted disturbance started (the scene's `[[disturbances]]`, `--disturb`): the
    /// marker on the timeline.
    Disturbance,
}

impl EventKind {
    /// Severity used for the text log: `"INFO"`, `"WARN"` or `"ERROR"`.
    pub fn level(self) -> &'static str {
        match self {
            EventKind::FeatureRegained | EventKind::Converged => "INFO",
            EventKind::FeatureLost
            | EventKind::Saturation
            | EventKind::JointLimit
            | EventKind::Controller
            | EventKind::Disturbance => "WARN",
            EventKind::Stopped => "ERROR",
        }
    }
}

/// How much a [`Moment`] matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Worth knowing (the settle time).
    Info,
    /// Something went wrong but the run went on (a feature lost, a saturation).
    Warn,
    /// The run failed (diverging estimate, non-finite state, never within tolerance).
    Error,
}

impl Level {
    /// `"INFO"`, `"WARN"` or `"ERROR"`, as Rerun's text log levels.
    pub fn as_str(self) -> &'static str {
        match self {
            Level::Info => "INFO",
            Level::Warn => "WARN",
            Level::Error => "ERROR",
        }
    }
}

/// A moment that matters in a finished run ("what went wrong"), found in its trace by
/// `report::moments`.
#[derive(Debug, Clone, PartialEq)]
pub struct Moment {
    /// Step index.
    pub step: u64,
    /// Simulated time, seconds.
    pub time_secs: Real,
    /// How much it matters.
    pub level: Level,
    /// What happened, one line.
    pub text: String,
}

/// One event of a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// What happened.
    pub kind: EventKind,
    /// Human-readable detail.
    pub message: String,
}

/// Everything that happened in one control step (state at the start of the step, the
/// command computed from it, and the controller's internals). Built in one place,
/// `sim::step_telemetry`; a new per-step signal is a field here with its default.
#[derive(Debug, Clone, Default)]
pub struct StepTelemetry {
    /// Step index, from 0.
    pub step: u64,
    /// Simulated time at the start of the step, seconds.
    pub sim_time_secs: Real,
    /// Joint positions, radians (free camera: position and rotation vector).
    pub q: Vec<Real>,
    /// Joint velocities, rad/s.
    pub qd: Vec<Real>,
    /// Torque applied during the step after saturation, N·m (zeros on kinematic robots).
    pub tau_nm: Vec<Real>,
    /// World poses of the robot's frames, base first, end effector last.
    pub frames_world: Vec<Iso3>,
    /// True camera pose.
    pub world_from_camera: Iso3,
    /// Noise-free projection of every target point (None when behind the camera).
    pub features_true_px: Vec<Option<Vec2>>,
    /// What the controller received: noisy pixels, None when not visible.
    pub features_measured_px: Vec<Option<Vec2>>,
    /// Visibility of every target point.
    pub visibility: Vec<Visibility>,
    /// Rendered camera: the whole frame, on the steps a recorded run keeps it.
    pub camera_image: Option<Arc<GreyImage>>,
    /// Rendered camera: the detector's status for every target point (empty with the points
    /// camera).
    pub detection_status: Vec<DetectionStatus>,
    /// Rendered camera: ‖detection − true projection‖ for every target point, pixels (NaN
    /// when not detected; empty with the points camera).
    pub detection_error_px: Vec<Real>,
    /// Per-point error ‖s_i − s_i*‖ of the noise-free projection, pixels (NaN if behind).
    pub error_per_point_px: Vec<Real>,
    /// ‖s − s*‖₂ over all points, noise-free, pixels.
    pub error_norm_px: Real,
    /// True image Jacobian (2m×6: true intrinsics and depths, for twists in the believed
    /// camera frame) when all points are in front.
    pub jacobian_true: Option<DMat>,
    /// Interaction matrix the controller used this step, if it has one.
    pub jacobian_used: Option<DMat>,
    /// Camera twist the controller asked for (camera frame), if it works at that level.
    pub camera_twist_cmd: Option<Twist>,
    /// Named controller internals (gain, adaptive factor, ...), logged as scalars.
    pub controller_scalars: Vec<(String, Real)>,
    /// Named internals of the controller's Jacobian estimator (α, Δε, innovation norm, ...),
    /// logged under `jacobian/`.
    pub estimator_scalars: Vec<(String, Real)>,
    /// Solver statistics when the controller solved an optimisation.
    pub solver: Option<SolverStats>,
    /// Number of joints whose command was clipped by the actuation layer this step.
    pub saturated_joints: u32,
    /// Wall time of the controller's `step`, microseconds.
    pub step_time_us: Real,
    /// Events of this step.
    pub events: Vec<Event>,
    /// The true target points (world, m) at a step where a disturbance moved them; `None`
    /// at every other step (the run header's, or the last ones given, hold).
    pub target_points_world: Option<Vec<Vec3>>,
    /// The true camera at a step where a disturbance changed its intrinsics (a zoom);
    /// `None` at every other step (the run header's, or the last one given, holds).
    pub true_camera: Option<TrueCamera>,
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndReason {
    /// The requested duration elapsed.
    Completed,
    /// Ctrl-C or a stop request.
    Interrupted,
    /// The state or the command became non-finite; the run was stopped.
    NonFinite,
    /// The controller could not go on (an external controller's process exited).
    ControllerEnded,
    /// The controller stopped answering (an external controller that wrote nothing for
    /// `unresponsive_secs`; it was killed).
    ControllerUnresponsive,
}

impl EndReason {
    /// The name in the results JSON (`end_reason`).
    pub fn as_str(self) -> &'static str {
        match self {
            EndReason::Completed => "completed",
            EndReason::Interrupted => "interrupted",
            EndReason::NonFinite => "non_finite",
            EndReason::ControllerEnded => "controller_ended",
            EndReason::ControllerUnresponsive => "controller_unresponsive",
        }
    }
}

/// A message on the telemetry channel.
#[derive(Debug, Clone)]
pub enum Telemetry {
    /// Start of a run.
    Begin(Box<RunHeader>),
    /// One control step of the named run.
    Step {
        /// Run the step belongs to.
        run_name: String,
        /// The step's data.
        data: Box<StepTelemetry>,
    },
    /// End of the named run.
    End {
        /// Run that ended.
        run_name: String,
        /// Why it ended.
        reason: EndReason,
    },
}

/// The compact per-step trace a run returns for metrics (no matrices, no poses).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TraceRow {
    /// Simulated time at the start of the step, seconds.
    pub sim_time_secs: Real,
    /// ‖s − s*‖₂ of the noise-free projection, pixels.
    pub error_norm_px: Real,
    /// Applied torque per joint, N·m.
    pub tau_nm: Vec<Real>,
    /// Joints clipped by the actuation layer.
    pub saturated_joints: u32,
    /// Features not visible this step.
    pub features_missing: u32,
    /// Features outside the image or behind the camera (a field-of-view violation).
    pub features_out_of_view: u32,
    /// A joint position limit was hit this step.
    pub joint_limit_hit: bool,
    /// Controller wall time, microseconds.
    pub step_time_us: Real,
    /// ‖L̂ − L‖_F between the controller's Jacobian and the truth, when both exist.
    pub jacobian_error_fro: Option<Real>,
    /// The controller's solver this step, if it solved an optimisation.
    pub solver: Option<SolverStats>,
    /// The camera twist the controller intended (camera frame, [v m/s; ω rad/s]), if it
    /// reasons at that level.
    pub camera_twist: Option<[Real; 6]>,
    /// Rendered camera: the detector's status per target point (empty with the points
    /// camera).
    pub detection_status: Vec<DetectionStatus>,
    /// Rendered camera: ‖detection − true projection‖ per target point, pixels (NaN when
    /// not detected).
    pub detection_error_px: Vec<Real>,
    /// Rendered camera: `(i, j)` when feature i's detection lies nearer feature j's true
    /// projection than its own (a swap of the two).
    pub detection_swaps: Vec<(usize, usize)>,
}

/// What a finished run hands to `report`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunTrace {
    /// Run name (controller or preset).
    pub run_name: String,
    /// Controller kind.
    pub controller_kind: String,
    /// Control period, seconds.
    pub dt_secs: Real,
    /// Convergence tolerance, pixels.
    pub tolerance_px: Real,
    /// One row per executed step.
    pub rows: Vec<TraceRow>,
    /// ‖e‖ after the last step, pixels.
    pub final_error_px: Real,
    /// Times a feature went from visible to not visible.
    pub visibility_losses: u32,
    /// Why the run ended.
    pub end_reason: EndReason,
    /// What the controller said when it ended the run ([`crate::control::RunEnd`]).
    pub end_detail: Option<String>,
    /// Wall time of the simulation loop, seconds (excluding recording back-pressure waits
    /// is not attempted: it is the loop's elapsed time).
    pub wall_time_secs: Real,
    /// The scene's scripted disturbances (empty for a stationary scene), for the recovery
    /// metrics.
    pub disturbances: Vec<DisturbanceMark>,
}

/// A scripted disturbance as the report knows it: its kind, when it starts and what it does.
#[derive(Debug, Clone, PartialEq)]
pub struct DisturbanceMark {
    /// Its kind (`camera_bump`, `zoom`, `target_move`, `payload`, `outliers`, `dropout`).
    pub kind: String,
    /// When it starts, s (`at_secs`, or `from_secs` for a window).
    pub at_secs: Real,
    /// What it does, one line.
    pub label: String,
}
