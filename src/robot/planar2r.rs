//! Han 2024's torque-controlled 2-link planar arm (Table 1 / Appendix B) in its physically
//! correct Lagrangian form.
//!
//! Geometry, in the base frame: the arm moves in the x–y plane, both joint axes point along
//! +z, gravity acts along −y and `q = 0` hangs straight down. The elbow is at
//! `l1 (sin q1, −cos q1, 0)` and the end effector at
//! `elbow + l2 (sin(q1+q2), −cos(q1+q2), 0)`. The end-effector frame has x along link 2,
//! z = base z (rotation `Rz(q1+q2−π/2)`).
//!
//! The paper's printed C matrix and M11 are not those of a rigid body (Ṁ − 2C is not
//! skew-symmetric and energy is not conserved with τ = 0); this file uses the standard
//! Lagrangian model with the paper's Table 1 values. Table 1 gives no l2; 0.30 m is chosen.

use std::f64::consts::FRAC_PI_2;

use serde::{Deserialize, Serialize};

use super::{Dynamics, JointLimits, Robot, RobotKind};
use crate::math::{DMat, DVec, Iso3, Jac6, Real, Rot3, Vec3};

/// Physical parameters of the planar 2-link arm (defaults: Han 2024, Table 1).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Planar2RParams {
    /// Length of link 1 (shoulder to elbow), m. Default 0.45.
    pub l1_m: Real,
    /// Length of link 2 (elbow to end effector), m. Default 0.30 (not given by the paper).
    pub l2_m: Real,
    /// Distance from the shoulder to the centre of mass of link 1, m. Default 0.091.
    pub lc1_m: Real,
    /// Distance from the elbow to the centre of mass of link 2, m. Default 0.048.
    pub lc2_m: Real,
    /// Mass of link 1, kg. Default 23.902.
    pub m1_kg: Real,
    /// Mass of link 2, kg. Default 3.880.
    pub m2_kg: Real,
    /// Moment of inertia of link 1 about its centre of mass (z axis), kg·m². Default 1.266.
    pub h1_kgm2: Real,
    /// Moment of inertia of link 2 about its centre of mass (z axis), kg·m². Default 0.093.
    pub h2_kgm2: Real,
    /// Gravitational acceleration along base −y, m/s². Default 9.81 (0 = no gravity).
    pub gravity_m_s2: Real,
    /// Radius of the link capsules for drawing and occlusion, m. Default 0.02.
    pub link_radius_m: Real,
}

impl Default for Planar2RParams {
    fn default() -> Self {
        Self {
            l1_m: 0.45,
            l2_m: 0.30,
            lc1_m: 0.091,
            lc2_m: 0.048,
            m1_kg: 23.902,
            m2_kg: 3.880,
            h1_kgm2: 1.266,
            h2_kgm2: 0.093,
            gravity_m_s2: 9.81,
            link_radius_m: 0.02,
        }
    }
}

impl Planar2RParams {
    /// Rejects non-finite values, non-positive lengths, masses and inertias, a centre of
    /// mass beyond its link (`lc > l`), negative gravity and a negative link radius.
    pub fn validate(&self) -> Result<(), String> {
        let all = [
            ("l1_m", self.l1_m),
            ("l2_m", self.l2_m),
            ("lc1_m", self.lc1_m),
            ("lc2_m", self.lc2_m),
            ("m1_kg", self.m1_kg),
            ("m2_kg", self.m2_kg),
            ("h1_kgm2", self.h1_kgm2),
            ("h2_kgm2", self.h2_kgm2),
            ("gravity_m_s2", self.gravity_m_s2),
            ("link_radius_m", self.link_radius_m),
        ];
        super::check_finite("planar2r: ", &all)?;
        for (name, value) in &all[..8] {
            if *value <= 0.0 {
                return Err(format!("planar2r: {name} must be positive, got {value}"));
            }
        }
        if self.lc1_m > self.l1_m {
            return Err(format!(
                "planar2r: lc1_m ({}) must not exceed l1_m ({})",
                self.lc1_m, self.l1_m
            ));
        }
        if self.lc2_m > self.l2_m {
            return Err(format!(
                "planar2r: lc2_m ({}) must not exceed l2_m ({})",
                self.lc2_m, self.l2_m
            ));
        }
        if self.gravity_m_s2 < 0.0 {
            return Err(format!(
                "planar2r: gravity_m_s2 must be non-negative, got {}",
                self.gravity_m_s2
            ));
        }
        if self.link_radius_m < 0.0 {
            return Err(format!(
                "planar2r: link_radius_m must be non-negative, got {}",
                self.link_radius_m
            ));
        }
        Ok(())
    }
}

/// Han 2024's torque-controlled planar 2-link arm (closed-form Lagrangian dynamics).
#[derive(Debug, Clone, PartialEq)]
pub struct Planar2R {
    params: Planar2RParams,
    limits: JointLimits,
    world_from_base: Iso3,
}

impl Planar2R {
    /// Arm with the given parameters (check them with [`Planar2RParams::validate`] first),
    /// limits (2 entries each) and base pose. All kinematics are expressed through
    /// `world_from_base`; gravity acts along base −y.
    pub fn new(params: Planar2RParams, limits: JointLimits, world_from_base: Iso3) -> Self {
        Self {
            params,
            limits,
            world_from_base,
        }
    }

    /// The physical parameters.
    pub fn params(&self) -> &Planar2RParams {
        &self.params
    }

    /// Pose of the base in the world.
    pub fn world_from_base(&self) -> &Iso3 {
        &self.world_from_base
    }

    /// `h = m2 l1 lc2 sin q2`, the common factor of the velocity-dependent terms.
    fn h(&self, q: &DVec) -> Real {
        let p = &self.params;
        p.m2_kg * p.l1_m * p.lc2_m * q[1].sin()
    }

    /// Coriolis/centrifugal matrix `C(q,q̇)` (Christoffel form, so `Ṁ − 2C` is skew).
    pub fn coriolis_matrix(&self, q: &DVec, qd: &DVec) -> DMat {
        let h = self.h(q);
        DMat::from_row_slice(2, 2, &[-h * qd[1], -h * (qd[0] + qd[1]), h * qd[0], 0.0])
    }

    /// Time derivative of the mass matrix, `Ṁ(q, q̇)`.
    pub fn mass_matrix_derivative(&self, q: &DVec, qd: &DVec) -> DMat {
        let h = self.h(q);
        DMat::from_row_slice(2, 2, &[-2.0 * h * qd[1], -h * qd[1], -h * qd[1], 0.0])
    }

    /// Elbow and end-effector positions in the base frame.
    fn points_in_base(&self, q: &DVec) -> (Vec3, Vec3) {
        let p = &self.params;
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        let elbow = Vec3::new(p.l1_m * s1, -p.l1_m * c1, 0.0);
        let ee = elbow + Vec3::new(p.l2_m * s12, -p.l2_m * c12, 0.0);
        (elbow, ee)
    }
}

/// Frame at `point` (base coordinates) rotated by `angle_rad` about base z.
fn planar_frame(point: Vec3, angle_rad: Real) -> Iso3 {
    Iso3::from_parts(
        point.into(),
        Rot3::from_axis_angle(&Vec3::z_axis(), angle_rad),
    )
}

impl Robot for Planar2R {
    fn kind(&self) -> RobotKind {
        RobotKind::Planar2r
    }

    fn dof(&self) -> usize {
        2
    }

    fn fk(&self, q: &DVec) -> Iso3 {
        let (_, ee) = self.points_in_base(q);
        self.world_from_base * planar_frame(ee, q[0] + q[1] - FRAC_PI_2)
    }

    fn frames(&self, q: &DVec) -> Vec<Iso3> {
        let (elbow, ee) = self.points_in_base(q);
        vec![
            self.world_from_base,
            self.world_from_base * planar_frame(elbow, q[0] - FRAC_PI_2),
            self.world_from_base * planar_frame(ee, q[0] + q[1] - FRAC_PI_2),
        ]
    }

    fn jacobian_world(&self, q: &DVec) -> Jac6 {
        let p = &self.params;
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        let r = self.world_from_base.rotation;
        let v_cols = [
            Vec3::new(p.l1_m * c1 + p.l2_m * c12, p.l1_m * s1 + p.l2_m * s12, 0.0),
            Vec3::new(p.l2_m * c12, p.l2_m * s12, 0.0),
        ];
        let w_world = r * Vec3::z();
        let mut jac = Jac6::zeros(2);
        for (j, v_base) in v_cols.iter().enumerate() {
            let v_world = r * v_base;
            for i in 0..3 {
                jac[(i, j)] = v_world[i];
                jac[(i + 3, j)] = w_world[i];
            }
        }
        jac
    }

    fn link_radius_m(&self) -> Real {
        self.params.link_radius_m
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
        Some(self)
    }

    /// Link 2 with the point mass at its end (`l2` from the elbow): mass `m2 + m`, centre of
    /// mass `(m2 lc2 + m l2) / (m2 + m)`, inertia about it by the parallel-axis theorem.
    fn with_payload(&self, mass_kg: Real) -> Option<std::sync::Arc<dyn Robot>> {
        let p = &self.params;
        let mass = p.m2_kg + mass_kg;
        let lc2 = (p.m2_kg * p.lc2_m + mass_kg * p.l2_m) / mass;
        let h2 = p.h2_kgm2 + p.m2_kg * (lc2 - p.lc2_m).powi(2) + mass_kg * (p.l2_m - lc2).powi(2);
        let params = Planar2RParams {
            m2_kg: mass,
            lc2_m: lc2,
            h2_kgm2: h2,
            ..p.clone()
        };
        Some(std::sync::Arc::new(Self::new(
            params,
            self.limits.clone(),
            self.world_from_base,
        )))
    }
}

impl Planar2R {
    /// `M(q)` entries `(m11, m12, m22)`.
    fn mass_entries(&self, q: &DVec) -> (Real, Real, Real) {
        let p = &self.params;
        let c2 = q[1].cos();
        let m22 = p.h2_kgm2 + p.m2_kg * p.lc2_m * p.lc2_m;
        let m12 = m22 + p.m2_kg * p.l1_m * p.lc2_m * c2;
        let m11 = p.h1_kgm2
            + p.h2_kgm2
            + p.m1_kg * p.lc1_m * p.lc1_m
            + p.m2_kg * (p.l1_m * p.l1_m + p.lc2_m * p.lc2_m + 2.0 * p.l1_m * p.lc2_m * c2);
        (m11, m12, m22)
    }

    /// `C(q, q̇) q̇`, summed as the dense product sums it (column 0 times q̇₀, plus column 1
    /// times q̇₁).
    fn coriolis_entries(&self, q: &DVec, qd: &DVec) -> [Real; 2] {
        let h = self.h(q);
        let (c00, c01, c10, c11) = (-h * qd[1], -h * (qd[0] + qd[1]), h * qd[0], 0.0);
        [c00 * qd[0] + c01 * qd[1], c10 * qd[0] + c11 * qd[1]]
    }

    /// `G(q)` entries.
    fn gravity_entries(&self, q: &DVec) -> [Real; 2] {
        let p = &self.params;
        let g = p.gravity_m_s2;
        let g12 = g * p.m2_kg * p.lc2_m * (q[0] + q[1]).sin();
        let g1 = g * (p.m1_kg * p.lc1_m + p.m2_kg * p.l1_m) * q[0].sin() + g12;
        [g1, g12]
    }
}

impl Dynamics for Planar2R {
    fn mass_matrix(&self, q: &DVec) -> DMat {
        let (m11, m12, m22) = self.mass_entries(q);
        DMat::from_row_slice(2, 2, &[m11, m12, m12, m22])
    }

    fn coriolis_torque(&self, q: &DVec, qd: &DVec) -> DVec {
        DVec::from_column_slice(&self.coriolis_entries(q, qd))
    }

    fn gravity_torque(&self, q: &DVec) -> DVec {
        DVec::from_column_slice(&self.gravity_entries(q))
    }

    /// [`super::forward_dynamics_dense`] on the stack (a 2×2 Cholesky): the same operations
    /// in the same order, so the same bits (`tests/robot.rs` checks it on random states),
    /// without its allocations. A mass matrix that is not positive definite, or a
    /// non-finite state, takes the dense path.
    fn forward_dynamics(&self, q: &DVec, qd: &DVec, tau: &DVec) -> DVec {
        let (m11, m12, m22) = self.mass_entries(q);
        let c = self.coriolis_entries(q, qd);
        let g = self.gravity_entries(q);
        let rhs = nalgebra::Vector2::new(tau[0] - c[0] - g[0], tau[1] - c[1] - g[1]);
        let mass = nalgebra::Matrix2::new(m11, m12, m12, m22);
        let finite = mass.iter().chain(rhs.iter()).all(|x| x.is_finite());
        match mass.cholesky().filter(|_| finite) {
            Some(chol) => {
                let x = chol.solve(&rhs);
                DVec::from_column_slice(x.as_slice())
            }
            None => super::forward_dynamics_dense(self, q, qd, tau),
        }
    }

    fn energy(&self, q: &DVec, qd: &DVec) -> Real {
        let p = &self.params;
        let g = p.gravity_m_s2;
        let kinetic = 0.5 * qd.dot(&(self.mass_matrix(q) * qd));
        let potential = -g * (p.m1_kg * p.lc1_m + p.m2_kg * p.l1_m) * q[0].cos()
            - g * p.m2_kg * p.lc2_m * (q[0] + q[1]).cos();
        kinetic + potential
    }
}
