//! Serial revolute arms described by Denavit–Hartenberg parameters (standard or modified),
//! with rigid-body dynamics by the recursive Newton–Euler algorithm (RNEA).
//!
//! Conventions. Joint `i` (1-based) turns by `θ_i = joint_sign·q_i + theta_offset`.
//! - Standard D-H: `T_{i−1,i} = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`; joint `i` turns about the
//!   z axis of frame `i−1`, through its origin.
//! - Modified D-H (Craig): `T_{i−1,i} = Rx(α_{i−1}) Tx(a_{i−1}) Rz(θ_i) Tz(d_i)`, where the
//!   link's own `a_m`/`alpha_rad` fields hold `a_{i−1}`/`α_{i−1}`; joint `i` turns about the z
//!   axis of frame `i`, through its origin.
//!
//! In both, link `i` is rigidly attached to frame `i` (the frame after joint `i`), and its
//! centre of mass and inertia are given in that frame. The end effector is
//! `world_from_base · T_01 ⋯ T_{n−1,n} · flange_from_ee`; the tool carries no mass.
//!
//! The RNEA runs in world coordinates: velocities and accelerations are propagated from
//! the base through points on the joint axes (such a point moves identically as a point of
//! either adjacent link), forces and moments back from the tip.

use serde::{Deserialize, Serialize};

use super::{solve_mass, Dynamics, JointLimits, Robot, RobotKind};
use crate::math::{DMat, DVec, Iso3, Jac6, Real, Rot3, Vec3};
use nalgebra::{Matrix3, Rotation3, Translation3};

/// Which Denavit–Hartenberg convention the link parameters follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DhConvention {
    /// Classic D-H: `T_i = Rz(θ) Tz(d) Tx(a) Rx(α)`; joint `i` about z of frame `i−1`.
    #[default]
    Standard,
    /// Craig's modified D-H: `T_i = Rx(α_{i−1}) Tx(a_{i−1}) Rz(θ) Tz(d)`; joint `i` about z
    /// of frame `i`.
    Modified,
}

/// One revolute joint and the link after it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct DhLink {
    /// Link length `a_i` (standard) or `a_{i−1}` (modified), m. Default 0.
    pub a_m: Real,
    /// Link twist `α_i` (standard) or `α_{i−1}` (modified), rad. Default 0.
    pub alpha_rad: Real,
    /// Link offset `d_i` along the joint axis, m. Default 0.
    pub d_m: Real,
    /// Constant added to the joint angle, rad: `θ = joint_sign·q + theta_offset`. Default 0.
    pub theta_offset_rad: Real,
    /// Sign with which the joint variable enters the D-H angle, ±1. Default 1 (He 2022's
    /// arm has `−θ5`).
    pub joint_sign: Real,
    /// Mass of the link, kg. Default 1.
    pub mass_kg: Real,
    /// Centre of mass in link frame `i` (the frame after this joint), m. Default `[0, 0, 0]`.
    pub com_m: [Real; 3],
    /// Inertia about the centre of mass in link frame `i`, kg·m², as
    /// `[ixx, iyy, izz, ixy, ixz, iyz]` (the entries of the symmetric inertia matrix, URDF
    /// style: `ixy` is the matrix entry, i.e. `−∫xy dm`). Default `[0.01, 0.01, 0.01, 0, 0, 0]`.
    pub inertia_kgm2: [Real; 6],
}

impl Default for DhLink {
    fn default() -> Self {
        Self {
            a_m: 0.0,
            alpha_rad: 0.0,
            d_m: 0.0,
            theta_offset_rad: 0.0,
            joint_sign: 1.0,
            mass_kg: 1.0,
            com_m: [0.0; 3],
            inertia_kgm2: [0.01, 0.01, 0.01, 0.0, 0.0, 0.0],
        }
    }
}

impl DhLink {
    /// Rejects non-finite values, a joint sign other than ±1, a non-positive mass, and an
    /// inertia that is not positive semi-definite or violates the triangle inequality of
    /// principal moments (`I1 + I2 ≥ I3`).
    pub fn validate(&self) -> Result<(), String> {
        let scalars = [
            ("a_m", self.a_m),
            ("alpha_rad", self.alpha_rad),
            ("d_m", self.d_m),
            ("theta_offset_rad", self.theta_offset_rad),
            ("joint_sign", self.joint_sign),
            ("mass_kg", self.mass_kg),
        ];
        super::check_finite("", &scalars)?;
        if self
            .com_m
            .iter()
            .chain(&self.inertia_kgm2)
            .any(|x| !x.is_finite())
        {
            return Err("com_m and inertia_kgm2 must be finite".to_string());
        }
        if self.joint_sign != 1.0 && self.joint_sign != -1.0 {
            return Err(format!(
                "joint_sign must be 1 or -1, got {}",
                self.joint_sign
            ));
        }
        if self.mass_kg <= 0.0 {
            return Err(format!("mass_kg must be positive, got {}", self.mass_kg));
        }
        let inertia = self.inertia_matrix();
        let mut eig: Vec<Real> = inertia.symmetric_eigenvalues().iter().copied().collect();
        eig.sort_by(Real::total_cmp);
        let tol = 1e-9 * inertia.trace().abs().max(1e-12);
        if eig[0] < -tol {
            return Err(format!(
                "inertia_kgm2 {:?} is not positive semi-definite (smallest principal moment {})",
                self.inertia_kgm2, eig[0]
            ));
        }
        if eig[0] + eig[1] < eig[2] - tol {
            return Err(format!(
                "inertia_kgm2 {:?} violates the triangle inequality of principal moments \
                 ({} + {} < {})",
                self.inertia_kgm2, eig[0], eig[1], eig[2]
            ));
        }
        Ok(())
    }

    /// The symmetric 3×3 inertia matrix about the centre of mass, in link frame, kg·m².
    pub fn inertia_matrix(&self) -> Matrix3<Real> {
        let [ixx, iyy, izz, ixy, ixz, iyz] = self.inertia_kgm2;
        Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)
    }

    /// Centre of mass in link frame, m.
    pub fn com(&self) -> Vec3 {
        Vec3::from(self.com_m)
    }

    /// `T_{i−1,i}` for joint variable `q_rad` in the given convention, as rotation matrix
    /// and translation (closed form of the products in the module doc).
    fn transform(&self, convention: DhConvention, q_rad: Real) -> (Matrix3<Real>, Vec3) {
        let theta = self.joint_sign * q_rad + self.theta_offset_rad;
        let (st, ct) = theta.sin_cos();
        let (sa, ca) = self.alpha_rad.sin_cos();
        let (a, d) = (self.a_m, self.d_m);
        match convention {
            // Rz(θ) Tz(d) Tx(a) Rx(α)
            DhConvention::Standard => (
                Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca),
                Vec3::new(a * ct, a * st, d),
            ),
            // Rx(α) Tx(a) Rz(θ) Tz(d)
            DhConvention::Modified => (
                Matrix3::new(ct, -st, 0.0, st * ca, ct * ca, -sa, st * sa, ct * sa, ca),
                Vec3::new(a, -d * sa, d * ca),
            ),
        }
    }
}

/// A serial revolute arm in D-H parameters; dynamics by RNEA when `dynamic`, otherwise a
/// kinematic (velocity-controlled) robot.
#[derive(Debug, Clone, PartialEq)]
pub struct DhRobot {
    convention: DhConvention,
    links: Vec<DhLink>,
    world_from_base: Iso3,
    flange_from_ee: Iso3,
    gravity_world_m_s2: Vec3,
    dynamic: bool,
    link_radius_m: Real,
    limits: JointLimits,
}

/// Everything position-dependent the kinematics and the RNEA need, computed once per `q`.
struct Kinematics {
    /// Rotation of `world_from_link_i`, i = 1..n.
    rotations: Vec<Matrix3<Real>>,
    /// Origin of link frame `i` in world, m.
    origins: Vec<Vec3>,
    /// Joint axis `i` in world times `joint_sign` (so `ω_i = ω_{i−1} + axis_i q̇_i`).
    axes: Vec<Vec3>,
    /// A point on joint axis `i`, world, m.
    joint_points: Vec<Vec3>,
    /// Centre of mass of link `i`, world, m.
    coms: Vec<Vec3>,
    /// Inertia of link `i` about its centre of mass, world axes, kg·m².
    inertias: Vec<Matrix3<Real>>,
}

impl Kinematics {
    /// `world_from_link_i` (0-based `i`) as an isometry.
    fn link_frame(&self, i: usize) -> Iso3 {
        iso_from_matrix(&self.rotations[i], &self.origins[i])
    }
}

/// Isometry from a rotation matrix (orthonormal up to round-off) and a translation.
fn iso_from_matrix(rotation: &Matrix3<Real>, translation: &Vec3) -> Iso3 {
    Iso3::from_parts(
        Translation3::from(*translation),
        Rot3::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation)),
    )
}

impl DhRobot {
    /// Builds and validates the arm.
    ///
    /// - `links`: one per joint, base to tip (at least one).
    /// - `world_from_base`: pose of D-H frame 0.
    /// - `flange_from_ee`: tool transform after the last D-H frame (massless).
    /// - `gravity_world_m_s2`: gravitational acceleration in world coordinates, e.g.
    ///   `(0, 0, −9.81)`.
    /// - `dynamic`: `true` for a torque-controlled arm ([`Robot::dynamics`] returns `Some`).
    /// - `link_radius_m`: capsule radius for drawing and occlusion (≥ 0).
    /// - `limits`: one entry per joint.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        convention: DhConvention,
        links: Vec<DhLink>,
        world_from_base: Iso3,
        flange_from_ee: Iso3,
        gravity_world_m_s2: Vec3,
        dynamic: bool,
        link_radius_m: Real,
        limits: JointLimits,
    ) -> Result<Self, String> {
        if links.is_empty() {
            return Err("dh robot: at least one link is required".to_string());
        }
        for (i, link) in links.iter().enumerate() {
            link.validate()
                .map_err(|e| format!("dh robot: link {}: {e}", i + 1))?;
        }
        let iso_finite = |iso: &Iso3| {
            iso.translation.vector.iter().all(|x| x.is_finite())
                && iso.rotation.coords.iter().all(|x| x.is_finite())
        };
        if !iso_finite(&world_from_base) {
            return Err("dh robot: world_from_base must be finite".to_string());
        }
        if !iso_finite(&flange_from_ee) {
            return Err("dh robot: flange_from_ee must be finite".to_string());
        }
        if !gravity_world_m_s2.iter().all(|x| x.is_finite()) {
            return Err("dh robot: gravity_world_m_s2 must be finite".to_string());
        }
        if !(link_radius_m.is_finite() && link_radius_m >= 0.0) {
            return Err(format!(
                "dh robot: link_radius_m must be finite and non-negative, got {link_radius_m}"
            ));
        }
        limits
            .validate(links.len())
            .map_err(|e| format!("dh robot: {e}"))?;
        Ok(Self {
            convention,
            links,
            world_from_base,
            flange_from_ee,
            gravity_world_m_s2,
            dynamic,
            link_radius_m,
            limits,
        })
    }

    /// The D-H convention of the link parameters.
    pub fn convention(&self) -> DhConvention {
        self.convention
    }

    /// The links, base to tip.
    pub fn links(&self) -> &[DhLink] {
        &self.links
    }

    /// Pose of D-H frame 0 in the world.
    pub fn world_from_base(&self) -> &Iso3 {
        &self.world_from_base
    }

    /// Tool transform after the last D-H frame.
    pub fn flange_from_ee(&self) -> &Iso3 {
        &self.flange_from_ee
    }

    /// Gravitational acceleration in world coordinates, m/s².
    pub fn gravity_world_m_s2(&self) -> Vec3 {
        self.gravity_world_m_s2
    }

    /// `world_from_link_i` for i = 1..n (the frame each link and its inertia are attached to).
    pub fn link_frames(&self, q: &DVec) -> Vec<Iso3> {
        let kin = self.kinematics(q);
        (0..self.links.len()).map(|i| kin.link_frame(i)).collect()
    }

    /// `world_from_ee` from precomputed kinematics.
    fn world_from_ee(&self, kin: &Kinematics) -> Iso3 {
        kin.link_frame(self.links.len() - 1) * self.flange_from_ee
    }

    fn kinematics(&self, q: &DVec) -> Kinematics {
        let n = self.links.len();
        let mut kin = Kinematics {
            rotations: Vec::with_capacity(n),
            origins: Vec::with_capacity(n),
            axes: Vec::with_capacity(n),
            joint_points: Vec::with_capacity(n),
            coms: Vec::with_capacity(n),
            inertias: Vec::with_capacity(n),
        };
        let mut r_prev = self
            .world_from_base
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let mut p_prev = self.world_from_base.translation.vector;
        for (i, link) in self.links.iter().enumerate() {
            let (r_local, p_local) = link.transform(self.convention, q[i]);
            let p = p_prev + r_prev * p_local;
            let r = r_prev * r_local;
            let (joint_rotation, joint_point) = match self.convention {
                DhConvention::Standard => (&r_prev, p_prev),
                DhConvention::Modified => (&r, p),
            };
            kin.axes.push(joint_rotation.column(2) * link.joint_sign);
            kin.joint_points.push(joint_point);
            kin.coms.push(p + r * link.com());
            kin.inertias.push(r * link.inertia_matrix() * r.transpose());
            kin.rotations.push(r);
            kin.origins.push(p);
            r_prev = r;
            p_prev = p;
        }
        kin
    }

    /// Inverse dynamics by recursive Newton–Euler: the joint torques (N·m) that produce
    /// `qdd` at `(q, qd)`, i.e. `M q̈ + C q̇ + G` (the `G` term only when `gravity_on`).
    pub fn rnea(&self, q: &DVec, qd: &DVec, qdd: &DVec, gravity_on: bool) -> DVec {
        self.rnea_with(&self.kinematics(q), qd, qdd, gravity_on)
    }

    fn rnea_with(&self, kin: &Kinematics, qd: &DVec, qdd: &DVec, gravity_on: bool) -> DVec {
        let n = self.links.len();
        // Gravity as an upward acceleration of the (non-rotating) base.
        let mut accel_point = if gravity_on {
            -self.gravity_world_m_s2
        } else {
            Vec3::zeros()
        };
        let mut point = self.world_from_base.translation.vector;
        let mut omega = Vec3::zeros();
        let mut omega_dot = Vec3::zeros();
        let mut forces = Vec::with_capacity(n);
        let mut moments = Vec::with_capacity(n);
        for i in 0..n {
            let axis = kin.axes[i];
            let p = kin.joint_points[i];
            // Acceleration of the joint point as a point of the previous link (it is on the
            // joint axis, so it is the same as a point of link i).
            let r_prev = p - point;
            accel_point += omega_dot.cross(&r_prev) + omega.cross(&omega.cross(&r_prev));
            omega_dot += axis * qdd[i] + omega.cross(&(axis * qd[i]));
            omega += axis * qd[i];
            point = p;
            let r_com = kin.coms[i] - p;
            let accel_com =
                accel_point + omega_dot.cross(&r_com) + omega.cross(&omega.cross(&r_com));
            let inertia = &kin.inertias[i];
            forces.push(accel_com * self.links[i].mass_kg);
            moments.push(inertia * omega_dot + omega.cross(&(inertia * omega)));
        }
        let mut tau = DVec::zeros(n);
        let mut f_child = Vec3::zeros();
        let mut n_child = Vec3::zeros();
        let mut p_child = Vec3::zeros();
        for i in (0..n).rev() {
            let p = kin.joint_points[i];
            let r_com = kin.coms[i] - p;
            // Moment about the joint point exerted on link i by link i−1.
            let n_i =
                moments[i] + r_com.cross(&forces[i]) + n_child + (p_child - p).cross(&f_child);
            let f_i = forces[i] + f_child;
            tau[i] = kin.axes[i].dot(&n_i);
            f_child = f_i;
            n_child = n_i;
            p_child = p;
        }
        tau
    }

    /// `M(q)` column by column: column `j` is the RNEA torque for `q̈ = e_j` with `q̇ = 0`
    /// and no gravity. With zero velocity every link from `j` on has angular acceleration
    /// `axis_j` and the links before `j` are at rest, so the forward pass reduces to
    /// `ω̇_i = axis_j`, `a_com_i = axis_j × (c_i − p_j)`; the backward pass is the full one.
    fn mass_matrix_with(&self, kin: &Kinematics) -> DMat {
        let n = self.links.len();
        let mut m = DMat::zeros(n, n);
        for j in 0..n {
            let axis_j = kin.axes[j];
            let p_j = kin.joint_points[j];
            let mut f_child = Vec3::zeros();
            let mut n_child = Vec3::zeros();
            let mut p_child = Vec3::zeros();
            for i in (0..n).rev() {
                let p = kin.joint_points[i];
                let mut n_i = n_child + (p_child - p).cross(&f_child);
                let mut f_i = f_child;
                if i >= j {
                    let force = axis_j.cross(&(kin.coms[i] - p_j)) * self.links[i].mass_kg;
                    n_i += kin.inertias[i] * axis_j + (kin.coms[i] - p).cross(&force);
                    f_i += force;
                }
                m[(i, j)] = kin.axes[i].dot(&n_i);
                f_child = f_i;
                n_child = n_i;
                p_child = p;
            }
        }
        // Symmetrise away round-off.
        (&m + m.transpose()) * 0.5
    }
}

impl Robot for DhRobot {
    fn kind(&self) -> RobotKind {
        RobotKind::Dh
    }

    fn dof(&self) -> usize {
        self.links.len()
    }

    fn fk(&self, q: &DVec) -> Iso3 {
        self.world_from_ee(&self.kinematics(q))
    }

    fn frames(&self, q: &DVec) -> Vec<Iso3> {
        let kin = self.kinematics(q);
        let n = self.links.len();
        let mut frames = Vec::with_capacity(n + 1);
        frames.push(self.world_from_base);
        frames.extend((0..n - 1).map(|i| kin.link_frame(i)));
        frames.push(self.world_from_ee(&kin));
        frames
    }

    fn jacobian_world(&self, q: &DVec) -> Jac6 {
        let kin = self.kinematics(q);
        let n = self.links.len();
        let p_ee =
            kin.origins[n - 1] + kin.rotations[n - 1] * self.flange_from_ee.translation.vector;
        let mut jac = Jac6::zeros(n);
        for j in 0..n {
            let z = kin.axes[j];
            let v = z.cross(&(p_ee - kin.joint_points[j]));
            for i in 0..3 {
                jac[(i, j)] = v[i];
                jac[(i + 3, j)] = z[i];
            }
        }
        jac
    }

    fn link_radius_m(&self) -> Real {
        self.link_radius_m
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
        if self.dynamic {
            Some(self)
        } else {
            None
        }
    }

    /// The last link with the point mass at the end effector's origin (`flange_from_ee`'s
    /// translation in its frame): combined mass, centre of mass, and inertia about it by the
    /// parallel-axis theorem. `None` for a kinematic arm.
    fn with_payload(&self, mass_kg: Real) -> Option<std::sync::Arc<dyn Robot>> {
        if !self.dynamic {
            return None;
        }
        let mut arm = self.clone();
        let link = arm.links.last_mut()?;
        let point = self.flange_from_ee.translation.vector;
        let mass = link.mass_kg + mass_kg;
        let com = (link.com() * link.mass_kg + point * mass_kg) / mass;
        let shift = |d: Vec3| Matrix3::identity() * d.norm_squared() - d * d.transpose();
        let inertia = link.inertia_matrix()
            + shift(link.com() - com) * link.mass_kg
            + shift(point - com) * mass_kg;
        link.mass_kg = mass;
        link.com_m = [com.x, com.y, com.z];
        link.inertia_kgm2 = [
            inertia[(0, 0)],
            inertia[(1, 1)],
            inertia[(2, 2)],
            inertia[(0, 1)],
            inertia[(0, 2)],
            inertia[(1, 2)],
        ];
        Some(std::sync::Arc::new(arm))
    }
}

impl Dynamics for DhRobot {
    fn mass_matrix(&self, q: &DVec) -> DMat {
        self.mass_matrix_with(&self.kinematics(q))
    }

    fn coriolis_torque(&self, q: &DVec, qd: &DVec) -> DVec {
        let n = self.links.len();
        self.rnea(q, qd, &DVec::zeros(n), false)
    }

    fn gravity_torque(&self, q: &DVec) -> DVec {
        let n = self.links.len();
        let zero = DVec::zeros(n);
        self.rnea(q, &zero, &zero, true)
    }

    fn energy(&self, q: &DVec, qd: &DVec) -> Real {
        let kin = self.kinematics(q);
        let mut omega = Vec3::zeros();
        let mut vel_point = Vec3::zeros();
        let mut point = self.world_from_base.translation.vector;
        let mut energy = 0.0;
        for (i, link) in self.links.iter().enumerate() {
            let p = kin.joint_points[i];
            vel_point += omega.cross(&(p - point));
            omega += kin.axes[i] * qd[i];
            point = p;
            let v_com = vel_point + omega.cross(&(kin.coms[i] - p));
            energy += 0.5 * link.mass_kg * v_com.norm_squared()
                + 0.5 * omega.dot(&(kin.inertias[i] * omega))
                - link.mass_kg * self.gravity_world_m_s2.dot(&kin.coms[i]);
        }
        energy
    }

    fn forward_dynamics(&self, q: &DVec, qd: &DVec, tau: &DVec) -> DVec {
        let kin = self.kinematics(q);
        let n = self.links.len();
        let bias = self.rnea_with(&kin, qd, &DVec::zeros(n), true);
        solve_mass(self.mass_matrix_with(&kin), tau - bias)
    }
}
