//! Han 2024 Table 4 baselines on the kinematic model only:
//! - `kin_mpc` (method a): MPC on joint velocities, s(i+1) = s(i) + L̂ Ĵc(q) Δt q̇(i), under
//!   |q̇| ≤ q̇_max and visibility; q̇(0) goes to the arm's joint-velocity interface (the
//!   plant's own servo, as `ibvs` uses);
//! - `kin_mpc_pid` (method b): the same outer loop, with a controller-side PID on the joint
//!   velocity error producing the torque (no model; the integral holds gravity), clipped to
//!   |τ| ≤ τ_max and |Δτ| ≤ Δτ_max per step like the torque MPCs.
//!
//! L̂ comes from the ARKF by default (`estimator = "kf"` for the KF), as in ARKF-KMPC, so the
//! comparison isolates the control structure.

use super::qp::{QpSettings, QpSolver};
use super::tracking::{self, InputBounds, InputCost, Prediction, TrackingCost, VisibilityBounds};
use crate::control::{
    Command, ControlError, ControlOutput, Controller, JacobianFeed, Observation, Prior,
    VisibleFeatures,
};
use crate::estimation::{ArkfSettings, EstimatorKind, KfSettings};
use crate::math::{DMat, DVec, Real};
use crate::telemetry::SolverStats;
use serde::Deserialize;

/// PID gains of `kin_mpc_pid`'s inner loop (per joint, on q̇_ref − q̇).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain, N·m per rad/s. Default 10 (at 100 Hz the light second link of
    /// the 2-DOF arm oscillates above ~20).
    pub kp: Real,
    /// Integral gain, N·m per rad. Default 40.
    pub ki: Real,
    /// Derivative gain, N·m per rad/s². Default 0.
    pub kd: Real,
}

impl Default for PidGains {
    fn default() -> Self {
        Self {
            kp: 10.0,
            ki: 40.0,
            kd: 0.0,
        }
    }
}

/// Settings of `kin_mpc` and `kin_mpc_pid`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KinMpcSettings {
    /// Prediction horizon, steps. Default 15.
    pub horizon_steps: usize,
    /// Stage feature weight. Default 1.
    pub feature_weight: Real,
    /// Terminal feature weight. Default 100.
    pub terminal_weight: Real,
    /// Joint-velocity weight, per (rad/s)². Default 100 (1000 for `kin_mpc_pid`).
    pub velocity_weight: Real,
    /// Cap on every joint speed, rad/s. Default: the robot's velocity limits for `kin_mpc`,
    /// 0.3 rad/s for `kin_mpc_pid` (faster references than the PID can track lose the
    /// features).
    pub max_joint_speed_rad_s: Option<Real>,
    /// Keep predicted features inside the image. Default true.
    pub visibility: bool,
    /// Distance from the border the visibility constraint keeps, px. Default 0.
    pub visibility_margin_px: Real,
    /// Penalty on the visibility slack when softened. Default 1e4.
    pub slack_weight: Real,
    /// Jacobian estimator (`kf` or `arkf`). Default `arkf`.
    pub estimator: EstimatorKind,
    /// KF settings.
    pub kf: KfSettings,
    /// ARKF settings.
    pub arkf: ArkfSettings,
    /// Inner PID gains (`kin_mpc_pid`).
    pub pid: PidGains,
    /// Torque-rate bound of the PID output, N·m per step (`kin_mpc_pid`). Default 0.5.
    pub tau_rate_max_nm: Real,
}

impl Default for KinMpcSettings {
    fn default() -> Self {
        Self {
            horizon_steps: 15,
            feature_weight: 1.0,
            terminal_weight: 100.0,
            velocity_weight: 100.0,
            max_joint_speed_rad_s: None,
            visibility: true,
            visibility_margin_px: 0.0,
            slack_weight: 1e4,
            estimator: EstimatorKind::Arkf,
            kf: KfSettings::default(),
            arkf: ArkfSettings::default(),
            pid: PidGains::default(),
            tau_rate_max_nm: 0.5,
        }
    }
}

impl KinMpcSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        if self.horizon_steps < 1 {
            return Err("horizon_steps must be ≥ 1".into());
        }
        if self.velocity_weight <= 0.0 || !self.velocity_weight.is_finite() {
            return Err("velocity_weight must be > 0".into());
        }
        if let Some(c) = self.max_joint_speed_rad_s {
            if c.is_nan() || c <= 0.0 {
                return Err("max_joint_speed_rad_s must be > 0".into());
            }
        }
        if !matches!(self.estimator, EstimatorKind::Kf | EstimatorKind::Arkf) {
            return Err("estimator must be `kf` or `arkf`".into());
        }
        if self.tau_rate_max_nm.is_nan() || self.tau_rate_max_nm <= 0.0 {
            return Err("tau_rate_max_nm must be > 0".into());
        }
        self.kf.validate().map_err(|e| format!("kf: {e}"))?;
        self.arkf.validate().map_err(|e| format!("arkf: {e}"))
    }
}

/// The inner loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InnerLoop {
    /// The arm's joint-velocity interface (`kin_mpc`).
    Servo,
    /// Controller-side PID to torques (`kin_mpc_pid`).
    Pid,
}

/// The kinematic MPC.
pub struct KinMpc {
    settings: KinMpcSettings,
    inner: InnerLoop,
    prior: Prior,
    feed: JacobianFeed,
    qd_prev: DVec,
    qd_max: DVec,
    tau_prev: DVec,
    integral: DVec,
    prev_error: DVec,
    solver: QpSolver,
}

impl KinMpc {
    /// Builds it; `kin_mpc_pid` needs a torque-controlled arm.
    pub fn new(
        name: &str,
        settings: KinMpcSettings,
        inner: InnerLoop,
        prior: Prior,
    ) -> Result<Self, ControlError> {
        let invalid = |message: String| ControlError::Invalid {
            name: name.to_string(),
            message,
        };
        settings.validate().map_err(invalid)?;
        if inner == InnerLoop::Pid && !prior.kinematics.is_torque_controlled() {
            return Err(invalid(
                "the PID inner loop needs a torque-controlled arm".into(),
            ));
        }
        if prior.kinematics.is_free_camera() {
            return Err(invalid(
                "needs an arm (joint velocities), not the free camera".into(),
            ));
        }
        let n = prior.kinematics.dof();
        let limits = &prior.kinematics.limits().qd_max_rad_s;
        let qd_max = DVec::from_iterator(
            n,
            (0..n).map(|j| settings.max_joint_speed_rad_s.unwrap_or(limits[j])),
        );
        let feed = JacobianFeed::kalman(settings.estimator, &settings.kf, &settings.arkf, &prior);
        Ok(Self {
            settings,
            inner,
            feed,
            qd_prev: DVec::zeros(n),
            qd_max,
            tau_prev: DVec::zeros(n),
            integral: DVec::zeros(n),
            prev_error: DVec::zeros(n),
            solver: QpSolver::default(),
            prior,
        })
    }

    /// PID torque for the velocity reference, clipped to the torque and rate bounds (with
    /// anti-windup: the integral does not grow while the output is clipped).
    fn pid(&mut self, qd_ref: &DVec, qd: &DVec) -> DVec {
        let dt = self.prior.dt_secs;
        let g = self.settings.pid;
        let tau_max = &self.prior.kinematics.limits().tau_max_nm;
        let rate = self.settings.tau_rate_max_nm;
        let n = qd.len();
        let error = qd_ref - qd;
        let mut tau = DVec::zeros(n);
        for j in 0..n {
            let d = (error[j] - self.prev_error[j]) / dt;
            let integral = self.integral[j] + error[j] * dt;
            let raw = g.kp * error[j] + g.ki * integral + g.kd * d;
            let clipped = raw
                .clamp(self.tau_prev[j] - rate, self.tau_prev[j] + rate)
                .clamp(-tau_max[j], tau_max[j]);
            if (clipped - raw).abs() < 1e-12 {
                self.integral[j] = integral;
            }
            tau[j] = clipped;
        }
        self.prev_error = error;
        self.tau_prev = tau.clone();
        tau
    }
}

impl Controller for KinMpc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let s = self.settings.clone();
        let n = self.prior.kinematics.dof();
        let report = self.feed.update(&self.prior, obs);
        let l_hat = self.feed.estimate().clone();
        let visible = VisibleFeatures::of(&self.prior, obs);
        let mut events = report.events;
        let mut solver_stats = None;
        let mut vis_rows = 0;
        let qd_ref = if visible.is_empty() {
            events.push("no feature visible: zero joint-velocity reference".into());
            DVec::zeros(n)
        } else {
            let p = visible.rows.len();
            let (s0, s_des) = (&visible.measured_px, &visible.desired_px);
            let jc = self.prior.camera_jacobian(obs.q);
            let jc = DMat::from_column_slice(6, n, jc.as_slice());
            let g = visible.rows_of(&l_hat) * &jc * self.prior.dt_secs;
            // s(i) = s0 + Σ_{l<i} G q̇(l): block (i, j) of Φ is G for j < i.
            let h = s.horizon_steps;
            let mut free = DVec::zeros(h * p);
            let mut phi = DMat::zeros(h * p, h * n);
            for i in 1..=h {
                free.rows_mut((i - 1) * p, p).copy_from(s0);
                for j in 0..i {
                    phi.view_mut(((i - 1) * p, j * n), (p, n)).copy_from(&g);
                }
            }
            let pred = Prediction { free, phi };
            let cost = TrackingCost {
                horizon: h,
                feature_weight: s.feature_weight,
                terminal_weight: s.terminal_weight,
                input_weight: s.velocity_weight,
                input_cost: InputCost::Absolute,
            };
            let bounds = InputBounds {
                max: self.qd_max.clone(),
                rate: None,
                prev: self.qd_prev.clone(),
            };
            let vis = VisibilityBounds {
                enabled: s.visibility,
                margin_px: s.visibility_margin_px,
                image_size_px: self.prior.image_size_px,
            };
            let (qp, rows_kept) = tracking::build_qp(&cost, &pred, s_des, &bounds, &vis, None);
            vis_rows = rows_kept;
            let settings = QpSettings::default();
            let mut sol = self.solver.solve(&qp, &settings);
            let mut time_us = sol.time_us;
            let mut iterations = sol.iterations;
            if !sol.status.usable() && rows_kept > 0 {
                let (soft, _) =
                    tracking::build_qp(&cost, &pred, s_des, &bounds, &vis, Some(s.slack_weight));
                sol = self.solver.solve(&soft, &settings);
                time_us += sol.time_us;
                iterations += sol.iterations;
                events.push("QP infeasible: visibility softened with a penalised slack".into());
            }
            solver_stats = Some(SolverStats {
                status: sol.status.name(),
                iterations,
                time_us,
                active_constraints: sol.active,
            });
            if sol.status.usable() && sol.x.iter().all(|v| v.is_finite()) {
                DVec::from_iterator(
                    n,
                    (0..n).map(|j| sol.x[j].clamp(-self.qd_max[j], self.qd_max[j])),
                )
            } else {
                events.push(format!(
                    "QP {}: zero joint-velocity reference",
                    sol.status.name()
                ));
                DVec::zeros(n)
            }
        };
        self.qd_prev = qd_ref.clone();
        let command = match self.inner {
            InnerLoop::Servo => Command::JointVelocity(qd_ref.clone()),
            InnerLoop::Pid => Command::Torque(self.pid(&qd_ref, obs.qd)),
        };
        let mut out = ControlOutput::command(command);
        out.solver = solver_stats;
        out.jacobian_used = Some(l_hat);
        out.estimator = report.scalars;
        out.events = events;
        out.scalars
            .push(("visibility_rows".into(), vis_rows as Real));
        for (j, v) in qd_ref.iter().enumerate() {
            out.scalars.push((format!("qd_ref_{j}"), *v));
        }
        out
    }
}
