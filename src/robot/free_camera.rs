//! A free-flying, velocity-controlled camera body (no arm), as in Wang et al.'s simulations.
//!
//! The configuration is `q = [x, y, z, rx, ry, rz]`: the world position of the end effector
//! (the camera body) and the rotation vector (axis × angle, rad) of `world_from_ee`. Its
//! "joint velocity" is the body twist `[v; ω]` in the end-effector frame, applied exactly
//! with the SE(3) exponential.

use super::{Dynamics, JointLimits, Robot, RobotKind};
use crate::math::{integrate_body_twist, DVec, Iso3, Jac6, Real, Rot3, Twist, Vec3};

/// A 6-DOF velocity-controlled free-flying body carrying the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct FreeCamera {
    limits: JointLimits,
}

impl FreeCamera {
    /// Free camera with the given limits (6 entries each: position limits apply to the
    /// components of `q`, speed limits to the components of the body twist `[v; ω]`,
    /// torque limits are unused).
    pub fn new(limits: JointLimits) -> Self {
        Self { limits }
    }

    /// Configuration `[x, y, z, rx, ry, rz]` of a pose `world_from_ee` (rotation vector of
    /// angle in `[0, π]`).
    pub fn q_from_pose(world_from_ee: &Iso3) -> DVec {
        let t = world_from_ee.translation.vector;
        let r = world_from_ee.rotation.scaled_axis();
        DVec::from_column_slice(&[t.x, t.y, t.z, r.x, r.y, r.z])
    }

    /// Pose `world_from_ee` of a configuration `[x, y, z, rx, ry, rz]`.
    pub fn pose_from_q(q: &DVec) -> Iso3 {
        Iso3::from_parts(
            Vec3::new(q[0], q[1], q[2]).into(),
            Rot3::from_scaled_axis(Vec3::new(q[3], q[4], q[5])),
        )
    }
}

impl Default for FreeCamera {
    /// A free camera without limits.
    fn default() -> Self {
        Self::new(JointLimits::unlimited(6))
    }
}

impl Robot for FreeCamera {
    fn kind(&self) -> RobotKind {
        RobotKind::FreeCamera
    }

    fn dof(&self) -> usize {
        6
    }

    fn fk(&self, q: &DVec) -> Iso3 {
        Self::pose_from_q(q)
    }

    /// The base coincides with the end effector: two identical frames, no links.
    fn frames(&self, q: &DVec) -> Vec<Iso3> {
        let pose = self.fk(q);
        vec![pose, pose]
    }

    /// Maps the body twist to the world twist: `[[R, 0], [0, R]]`.
    fn jacobian_world(&self, q: &DVec) -> Jac6 {
        let r = self.fk(q).rotation.to_rotation_matrix().into_inner();
        let mut jac = Jac6::zeros(6);
        jac.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        jac.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        jac
    }

    fn link_radius_m(&self) -> Real {
        0.0
    }

    fn limits(&self) -> &JointLimits {
        &self.limits
    }

    fn with_limits(&self, limits: JointLimits) -> std::sync::Arc<dyn Robot> {
        let mut robot = self.clone();
        robot.limits = limits;
        std::sync::Arc::new(robot)
    }

    fn dynamics(&self) -> Option<&dyn Dynamics> {
        None
    }

    /// `pose ∘ exp_se3(twist·dt)`, converted back to `q`.
    fn integrate_velocity(&self, q: &DVec, qd: &DVec, dt_secs: Real) -> DVec {
        let twist = Twist::from_iterator(qd.iter().copied());
        Self::q_from_pose(&integrate_body_twist(&self.fk(q), &twist, dt_secs))
    }
}
