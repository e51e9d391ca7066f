//! Controllers: the [`Controller`] trait, what a controller may know ([`Prior`],
//! [`Observation`]) and what it returns ([`ControlOutput`]). One file per controller; the
//! registry builds one from its name and a TOML table of settings.
//!
//! The honesty boundary lives here: a controller is built from a [`Prior`] (believed camera,
//! assumed depth, desired pixels, the robot's kinematics — never its dynamics) and each step
//! receives an [`Observation`] (noisy pixels, missing when not visible, and joint
//! readings). Neither carries a reference to the plant or to any ground truth.

mod external;
mod feed;
mod ibvs;
pub mod mpc;
mod none;
mod qmm_mpc;
mod registry;
mod vsc;

use crate::camera::Intrinsics;
use crate::math::{DMat, DVec, Iso3, Jac6, Real, Twist, Vec2};
use crate::robot::{JointLimits, Robot};
use crate::telemetry::SolverStats;
use std::sync::Arc;

pub use crate::estimation::InteractionChoice;
pub use external::{
    observation_message, prior_message, split_command, External, ExternalSettings, INBOX_CAPACITY,
    MAX_LINE_BYTES_LIMIT, PROTOCOL_VERSION,
};
pub use feed::{JacobianFeed, VisibleFeatures};
pub use ibvs::{AdaptiveGain, Ibvs, IbvsSettings};
pub use none::NoControl;
pub use qmm_mpc::{QmmMpc, QmmSettings};
pub use registry::{
    applicable, build, catalog, resolve, BuildFn, ControllerInfo, ControllerKind,
    ResolvedController, SettingDefault,
};
pub use vsc::{input_mapping_lambda, Vsc, VscSettings, VscVariant};

/// The robot's kinematics as a controller may know them: forward kinematics, geometric
/// Jacobian and limits. The dynamics of the plant are deliberately not reachable from here.
#[derive(Debug, Clone)]
pub struct Kinematics {
    robot: Arc<dyn Robot>,
}

impl Kinematics {
    /// Wraps a robot, hiding its dynamics.
    pub fn new(robot: Arc<dyn Robot>) -> Self {
        Self { robot }
    }
    /// Robot kind (`planar2r`, `dh`, `free_camera`).
    pub fn kind(&self) -> &'static str {
        self.robot.kind().as_str()
    }
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.robot.dof()
    }
    /// `world_from_ee` at `q`.
    pub fn fk(&self, q: &DVec) -> Iso3 {
        self.robot.fk(q)
    }
    /// Geometric Jacobian (world frame) at `q`.
    pub fn jacobian_world(&self, q: &DVec) -> Jac6 {
        self.robot.jacobian_world(q)
    }
    /// Joint limits.
    pub fn limits(&self) -> &JointLimits {
        self.robot.limits()
    }
    /// True when the arm takes torques (it has dynamics); false when joint velocities are
    /// applied directly (kinematic arms, the free camera).
    pub fn is_torque_controlled(&self) -> bool {
        self.robot.dynamics().is_some()
    }
    /// True for the free-flying camera, whose joint velocity is the camera twist itself.
    pub fn is_free_camera(&self) -> bool {
        self.robot.kind() == crate::robot::RobotKind::FreeCamera
    }
}

/// Everything a controller is told before the run. Believed values, not the truth.
#[derive(Debug, Clone)]
pub struct Prior {
    /// Believed (rough) camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Believed camera mount on the end effector.
    pub ee_from_camera: Iso3,
    /// Assumed depth of the features, metres.
    pub depth_m: Real,
    /// Desired feature pixels.
    pub desired_px: Vec<Vec2>,
    /// Image width and height, pixels.
    pub image_size_px: (u32, u32),
    /// Control period, seconds.
    pub dt_secs: Real,
    /// Robot kinematics (known to every controller in the papers).
    pub kinematics: Kinematics,
    /// The arm's Koopman model, identified from input–state data of the arm (Han 2024
    /// Algorithm 2), for the controllers that ask for one (`needs_koopman` in the catalogue);
    /// it holds A, B and the observables, never the equations of motion.
    pub koopman: Option<Arc<crate::koopman::KoopmanModel>>,
    /// Ground truth, for the oracle baselines only (`oracle` in the catalogue, e.g.
    /// `nmpc_true_model`); `None` for every other controller.
    pub oracle: Option<Oracle>,
}

/// The truth an oracle baseline is allowed to see: the plant's robot with its dynamics, the
/// true camera and the true target. Only controllers whose catalogue entry says `oracle`
/// get one (the simulation fills it from the scene); their names say they know the truth.
#[derive(Debug, Clone)]
pub struct Oracle {
    /// The plant's robot, dynamics included.
    pub robot: Arc<dyn Robot>,
    /// True camera intrinsics.
    pub intrinsics: Intrinsics,
    /// True camera mount on the end effector.
    pub ee_from_camera: Iso3,
    /// True target points, world frame, metres.
    pub target_points_world: Vec<crate::math::Vec3>,
}

impl Prior {
    /// The rough camera model the estimators start from (believed intrinsics, assumed
    /// depth, desired pixels).
    pub fn rough_model(&self) -> crate::estimation::RoughModel {
        crate::estimation::RoughModel {
            intrinsics: self.intrinsics,
            depth_m: self.depth_m,
            desired_px: self.desired_px.clone(),
        }
    }

    /// Jacobian of the camera twist (camera frame, believed mount) w.r.t. joint velocities.
    pub fn camera_jacobian(&self, q: &DVec) -> Jac6 {
        let k = &self.kinematics;
        crate::math::camera_jacobian(&k.fk(q), &self.ee_from_camera, &k.jacobian_world(q))
    }
}

/// Joint velocities that realise a camera twist on an arm (camera Jacobian with the believed
/// mount, pseudo-inverse), scaled down uniformly so that no joint exceeds
/// `max_joint_speed_rad_s` (or its own limit when `None`). Returns (q̇, the twist after the
/// same scaling).
pub(crate) fn joint_velocity_for_twist(
    prior: &Prior,
    q: &DVec,
    twist: &Twist,
    max_joint_speed_rad_s: Option<Real>,
) -> (DVec, Twist) {
    let n = prior.kinematics.dof();
    let j = prior.camera_jacobian(q);
    let j = DMat::from_column_slice(6, n, j.as_slice());
    let mut qd = crate::math::pinv(&j) * DVec::from_column_slice(twist.as_slice());
    let limits = &prior.kinematics.limits().qd_max_rad_s;
    let mut scale: Real = 1.0;
    for k in 0..n {
        let cap = max_joint_speed_rad_s.unwrap_or(limits[k]);
        if qd[k].abs() * scale > cap {
            scale = cap / qd[k].abs();
        }
    }
    qd *= scale;
    (qd, twist * scale)
}

/// What a controller sees in one step.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Step index, from 0.
    pub step: u64,
    /// Time since the start, seconds.
    pub time_secs: Real,
    /// Measured pixels per feature; `None` when the feature is not visible.
    pub features_px: &'a [Option<Vec2>],
    /// Measured joint positions.
    pub q: &'a DVec,
    /// Measured joint velocities.
    pub qd: &'a DVec,
}

/// What a controller asks the actuation layer to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Joint torques, N·m (torque-controlled arms).
    Torque(DVec),
    /// Joint velocities, rad/s (tracked by a joint servo on torque-controlled arms).
    JointVelocity(DVec),
    /// Camera twist `[v; ω]` in the camera frame (free camera only).
    CameraTwist(Twist),
}

/// A controller's output for one step: the command plus what it wants recorded.
#[derive(Debug, Clone)]
pub struct ControlOutput {
    /// The command.
    pub command: Command,
    /// Interaction matrix (2m×6) used this step, if any.
    pub jacobian_used: Option<DMat>,
    /// Camera twist the controller intended (camera frame), if it reasons at that level.
    pub camera_twist: Option<Twist>,
    /// Named internals to plot (gain, ...).
    pub scalars: Vec<(String, Real)>,
    /// The Jacobian estimator's internals (α, Δε, innovation norm, ...), if it has any.
    pub estimator: Vec<(&'static str, Real)>,
    /// Solver statistics if an optimisation was solved.
    pub solver: Option<SolverStats>,
    /// Messages worth an event in the recording.
    pub events: Vec<String>,
    /// The controller cannot go on (an external controller's process exited or stopped
    /// answering): the run ends after this step, with this reason and message.
    pub end_run: Option<RunEnd>,
}

/// Why a controller ends its run ([`ControlOutput::end_run`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunEnd {
    /// [`EndReason::ControllerEnded`] or [`EndReason::ControllerUnresponsive`].
    pub reason: crate::telemetry::EndReason,
    /// For the user, as the run's last event and its `end_detail`: what happened, with the
    /// child's exit status where there is one.
    pub message: String,
}

impl ControlOutput {
    /// An output with just a command.
    pub fn command(command: Command) -> Self {
        Self {
            command,
            jacobian_used: None,
            camera_twist: None,
            scalars: Vec::new(),
            estimator: Vec::new(),
            solver: None,
            events: Vec::new(),
            end_run: None,
        }
    }
}

/// A feedback law: one observation in, one command out.
pub trait Controller: Send {
    /// Computes the command for this step.
    fn step(&mut self, obs: &Observation) -> ControlOutput;
}

/// Why a controller could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// No controller or preset of that name.
    #[error("unknown controller `{name}`; valid: {valid}")]
    Unknown {
        /// What was asked for.
        name: String,
        /// Comma-separated valid names.
        valid: String,
    },
    /// The settings table does not parse.
    #[error("controller `{name}`: bad settings: {message}")]
    Settings {
        /// Controller name.
        name: String,
        /// Parser message.
        message: String,
    },
    /// Settings parse but are invalid, or the controller does not apply to this robot.
    #[error("controller `{name}`: {message}")]
    Invalid {
        /// Controller name.
        name: String,
        /// What is wrong.
        message: String,
    },
}
