//! What a controller is told before the run: the robot's [`Kinematics`] (never its
//! dynamics), the believed camera and target ([`Prior`]), and, for the oracle baselines
//! only, the truth ([`Oracle`]).

use crate::camera::Intrinsics;
use crate::math::{DMat, DVec, Iso3, Jac6, Real, Twist, Vec2};
use crate::robot::{JointLimits, Robot};
use std::sync::Arc;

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
