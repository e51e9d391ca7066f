//! Robots that carry the camera: forward kinematics, geometric Jacobians and, for
//! torque-controlled arms, rigid-body dynamics with their integrator.
//!
//! One trait per concept: [`Robot`] (kinematics, limits, how joint velocities move the
//! configuration) and [`Dynamics`] (`M(q) q̈ + C(q,q̇) q̇ + G(q) = τ`). Implementations:
//! [`Planar2R`] (Han 2024's torque-controlled 2-link arm, closed-form Lagrangian dynamics),
//! [`DhRobot`] (any serial revolute arm in standard or modified D-H, dynamics by recursive
//! Newton–Euler) and [`FreeCamera`] (a velocity-controlled free-flying camera, no arm).
//! The integrator [`rk4_step`] lives here so that offline data generation (Koopman) can
//! simulate the arm without depending on the simulation loop.

use crate::math::{pinv, DMat, DVec, Iso3, Jac6, Real};
use std::sync::Arc;

mod dh;
mod free_camera;
mod planar2r;

pub use dh::{DhConvention, DhLink, DhRobot};
pub use free_camera::FreeCamera;
pub use planar2r::{Planar2R, Planar2RParams};

/// Every named value finite; otherwise "{context}{name} must be finite, got {value}" for
/// the first that is not (`context` is "" or a prefix such as "planar2r: ").
fn check_finite(context: &str, named: &[(&str, Real)]) -> Result<(), String> {
    for &(name, value) in named {
        if !value.is_finite() {
            return Err(format!("{context}{name} must be finite, got {value}"));
        }
    }
    Ok(())
}

/// What kind of robot carries the camera (the scene's `robot.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotKind {
    /// [`Planar2R`]: Han 2024's torque-controlled planar 2-link arm.
    Planar2r,
    /// [`DhRobot`]: a serial revolute arm in D-H parameters.
    Dh,
    /// [`FreeCamera`]: a velocity-controlled free-flying camera (no arm).
    FreeCamera,
}

impl RobotKind {
    /// Every kind, in the order the docs list them.
    pub const ALL: [RobotKind; 3] = [RobotKind::Planar2r, RobotKind::Dh, RobotKind::FreeCamera];

    /// The name used in scene files and telemetry: `planar2r`, `dh`, `free_camera`.
    pub fn as_str(self) -> &'static str {
        match self {
            RobotKind::Planar2r => "planar2r",
            RobotKind::Dh => "dh",
            RobotKind::FreeCamera => "free_camera",
        }
    }
}

impl std::fmt::Display for RobotKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Compares with the scene-file name (`kind == "dh"`), for assertions in tests; code
/// matches on the variants.
impl PartialEq<&str> for RobotKind {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

/// Position, velocity and torque limits, one entry per joint. Infinity means unlimited.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    /// Lower joint position limit, rad (`-inf` = unlimited).
    pub q_min_rad: DVec,
    /// Upper joint position limit, rad (`+inf` = unlimited).
    pub q_max_rad: DVec,
    /// Joint speed limit `|q̇| ≤ qd_max`, rad/s (`+inf` = unlimited).
    pub qd_max_rad_s: DVec,
    /// Joint torque limit `|τ| ≤ tau_max`, N·m (`+inf` = unlimited).
    pub tau_max_nm: DVec,
}

impl JointLimits {
    /// No limits at all for `n` joints.
    pub fn unlimited(n: usize) -> Self {
        Self {
            q_min_rad: DVec::from_element(n, Real::NEG_INFINITY),
            q_max_rad: DVec::from_element(n, Real::INFINITY),
            qd_max_rad_s: DVec::from_element(n, Real::INFINITY),
            tau_max_nm: DVec::from_element(n, Real::INFINITY),
        }
    }

    /// Checks that every vector has `dof` entries, none is NaN, `q_min ≤ q_max`, and the
    /// speed and torque limits are positive.
    pub fn validate(&self, dof: usize) -> Result<(), String> {
        let named = [
            ("q_min_rad", &self.q_min_rad),
            ("q_max_rad", &self.q_max_rad),
            ("qd_max_rad_s", &self.qd_max_rad_s),
            ("tau_max_nm", &self.tau_max_nm),
        ];
        for (name, v) in named {
            if v.len() != dof {
                return Err(format!(
                    "joint limits: {name} has {} entries, the robot has {dof} joints",
                    v.len()
                ));
            }
            if v.iter().any(|x| x.is_nan()) {
                return Err(format!("joint limits: {name} contains NaN"));
            }
        }
        for i in 0..dof {
            if self.q_min_rad[i] > self.q_max_rad[i] {
                return Err(format!(
                    "joint limits: joint {i} has q_min_rad {} > q_max_rad {}",
                    self.q_min_rad[i], self.q_max_rad[i]
                ));
            }
            if self.qd_max_rad_s[i] <= 0.0 {
                return Err(format!(
                    "joint limits: joint {i} has non-positive qd_max_rad_s {}",
                    self.qd_max_rad_s[i]
                ));
            }
            if self.tau_max_nm[i] <= 0.0 {
                return Err(format!(
                    "joint limits: joint {i} has non-positive tau_max_nm {}",
                    self.tau_max_nm[i]
                ));
            }
        }
        Ok(())
    }
}

/// A kinematic chain carrying the camera: forward kinematics and the geometric Jacobian of
/// its end effector.
///
/// Every method taking `q` (or `qd`) expects exactly [`Robot::dof`] entries; passing a vector
/// of another length is a programming error and panics.
pub trait Robot: Send + Sync + std::fmt::Debug {
    /// What kind of robot this is.
    fn kind(&self) -> RobotKind;

    /// Number of joints (length of `q`).
    fn dof(&self) -> usize;

    /// Forward kinematics: `world_from_ee`.
    fn fk(&self, q: &DVec) -> Iso3;

    /// `world_from_frame` for the base and every joint frame up to the end effector
    /// (dof+1 frames; first = base, last = ee). Used to draw links and for link occlusion.
    fn frames(&self, q: &DVec) -> Vec<Iso3>;

    /// Geometric Jacobian 6×dof: end-effector twist `[v of ee origin; ω]`, both in WORLD
    /// coordinates.
    fn jacobian_world(&self, q: &DVec) -> Jac6;

    /// Radius of the capsules drawn between consecutive frames, metres (0 = links do not
    /// occlude).
    fn link_radius_m(&self) -> Real;

    /// Joint limits, one entry per joint.
    fn limits(&self) -> &JointLimits;

    /// The same robot with other joint limits (`servoscope diagnose`'s unlimited variants).
    fn with_limits(&self, limits: JointLimits) -> Arc<dyn Robot>;

    /// The rigid-body dynamics, when the robot is torque-controlled; `None` for kinematic
    /// robots (joint velocities applied directly).
    fn dynamics(&self) -> Option<&dyn Dynamics>;

    /// The same arm carrying a point mass of `mass_kg` at the end effector's origin, folded
    /// into the last link's mass, centre of mass and inertia, so that its mass matrix,
    /// Coriolis and gravity terms all include it (a payload picked up); `None` for a robot
    /// without dynamics (the default).
    fn with_payload(&self, mass_kg: Real) -> Option<Arc<dyn Robot>> {
        let _ = mass_kg;
        None
    }

    /// Configuration after applying joint velocity `qd` for `dt_secs`. Default: `q + qd·dt`.
    /// [`FreeCamera`] overrides it (exact SE(3) exponential).
    fn integrate_velocity(&self, q: &DVec, qd: &DVec, dt_secs: Real) -> DVec {
        q + qd * dt_secs
    }
}

/// Rigid-body dynamics `M(q) q̈ + C(q,q̇) q̇ + G(q) = τ`.
pub trait Dynamics: Send + Sync {
    /// Joint-space mass (inertia) matrix `M(q)`, symmetric positive definite, kg·m².
    fn mass_matrix(&self, q: &DVec) -> DMat;

    /// `C(q,q̇) q̇` (Coriolis and centrifugal torques), N·m.
    fn coriolis_torque(&self, q: &DVec, qd: &DVec) -> DVec;

    /// `G(q)`, N·m.
    fn gravity_torque(&self, q: &DVec) -> DVec;

    /// Kinetic plus potential energy, J (for conservation tests and telemetry).
    fn energy(&self, q: &DVec, qd: &DVec) -> Real;

    /// `q̈ = M⁻¹(τ − C q̇ − G)` (Cholesky; default method: [`forward_dynamics_dense`]).
    fn forward_dynamics(&self, q: &DVec, qd: &DVec, tau: &DVec) -> DVec {
        forward_dynamics_dense(self, q, qd, tau)
    }
}

/// `q̈ = M⁻¹(τ − C q̇ − G)` from the mass matrix, Coriolis and gravity torques of `dynamics`
/// (the default [`Dynamics::forward_dynamics`]; an arm may compute the same on the stack).
pub fn forward_dynamics_dense<D: Dynamics + ?Sized>(
    dynamics: &D,
    q: &DVec,
    qd: &DVec,
    tau: &DVec,
) -> DVec {
    let rhs = tau - dynamics.coriolis_torque(q, qd) - dynamics.gravity_torque(q);
    solve_mass(dynamics.mass_matrix(q), rhs)
}

/// Solves `M x = rhs` for a mass matrix: Cholesky, falling back to the pseudo-inverse if `M`
/// is numerically not positive definite. Never panics or hangs: a non-finite `M` or `rhs`
/// (a diverged state) gives an all-NaN result for the caller to detect.
fn solve_mass(mass: DMat, rhs: DVec) -> DVec {
    if !(mass.iter().all(|x| x.is_finite()) && rhs.iter().all(|x| x.is_finite())) {
        return DVec::from_element(rhs.len(), Real::NAN);
    }
    match mass.clone().cholesky() {
        Some(chol) => chol.solve(&rhs),
        None => pinv(&mass) * rhs,
    }
}

/// One classic RK4 step of the dynamics with τ held constant. Returns `(q, q̇)` after
/// `dt_secs`.
pub fn rk4_step(
    dynamics: &dyn Dynamics,
    q: &DVec,
    qd: &DVec,
    tau: &DVec,
    dt_secs: Real,
) -> (DVec, DVec) {
    let h = dt_secs;
    let k1_q = qd.clone();
    let k1_v = dynamics.forward_dynamics(q, qd, tau);

    let q2 = q + &k1_q * (0.5 * h);
    let v2 = qd + &k1_v * (0.5 * h);
    let k2_v = dynamics.forward_dynamics(&q2, &v2, tau);
    let k2_q = v2;

    let q3 = q + &k2_q * (0.5 * h);
    let v3 = qd + &k2_v * (0.5 * h);
    let k3_v = dynamics.forward_dynamics(&q3, &v3, tau);
    let k3_q = v3;

    let q4 = q + &k3_q * h;
    let v4 = qd + &k3_v * h;
    let k4_v = dynamics.forward_dynamics(&q4, &v4, tau);
    let k4_q = v4;

    let q_next = q + (k1_q + k2_q * 2.0 + k3_q * 2.0 + k4_q) * (h / 6.0);
    let qd_next = qd + (k1_v + k2_v * 2.0 + k3_v * 2.0 + k4_v) * (h / 6.0);
    (q_next, qd_next)
}
