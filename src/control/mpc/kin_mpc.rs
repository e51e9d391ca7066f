//! Han 2024 Table 4 baselines on the kinematic model only:
//! - `kin_mpc` (method a): MPC on joint velocities, s(i+1) = s(i) + L̂ Ĵc(q) Δt q̇(i), under
//!   |q̇| ≤ q̇_max and visibility; q̇(0) goes to the arm's joint-velocity interface (the
//!   plant's own servo, as `ibvs` uses);
//! - `kin_mpc_pid` (method b): the same outer loop, with a controller-side PID on the joint
//!   velocity error producing the torque (no model; the integral holds gravity), clipped to
//!   |τ| ≤ τ_max and |Δτ| ≤ Δτ_max per step like the torque MPCs;
//! - `kin_mpc_nmpc` (method c): the same outer loop, with a nonlinear MPC on the TRUE
//!   dynamics tracking the outer loop's planned velocities q̇(0..N) (Gauss–Newton SQP,
//!   [`super::nmpc`]) under the same torque bounds. It knows the arm's equations of motion
//!   (oracle inner loop). Tracking only the first planned velocity, held over the inner
//!   horizon, ends in a limit cycle (131.6 px after 6 s on han2024_2dof): the inner loop
//!   then cannot anticipate the plan's braking.
//!
//! L̂ comes from the ARKF by default (`estimator = "kf"` for the KF), as in ARKF-KMPC, so the
//! comparison isolates the control structure.

use super::cost;
use super::nmpc::{ArmDynamics, ArmState, JointVelocityOutput, NmpcProblem, Sqp, SqpSettings};
use super::qp::{QpSettings, QpSolver};
use super::tracking::{
    self, InputBounds, InputCost, Phi, Prediction, TrackingCost, VisibilityBounds,
};
use crate::control::{
    Command, ControlError, ControlOutput, Controller, JacobianFeed, Observation, Prior,
    VisibleFeatures,
};
use crate::estimation::{ArkfSettings, EstimatorKind, KfSettings};
use crate::math::{DMat, DVec, Real};
use crate::robot::Robot;
use crate::settings::{keys, range};
use crate::telemetry::SolverStats;
use serde::Deserialize;
use std::sync::Arc;
use std::time::Instant;

/// The inner NMPC of `kin_mpc_nmpc`: torques over its horizon so that q̇ tracks the outer
/// loop's reference, on the true dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InnerNmpcSettings {
    /// Horizon, steps. Default 10.
    pub horizon_steps: usize,
    /// Weight of the velocity error, per (rad/s)². Default 1e4.
    pub velocity_weight: Real,
    /// Weight of the torque change Δτ, per (N·m)². Default 1 (Δτ, so holding the arm
    /// against gravity costs nothing).
    pub torque_rate_weight: Real,
    /// SQP settings.
    pub sqp: SqpSettings,
}

impl Default for InnerNmpcSettings {
    fn default() -> Self {
        Self {
            horizon_steps: 10,
            velocity_weight: 1e4,
            torque_rate_weight: 1.0,
            sqp: SqpSettings::default(),
        }
    }
}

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
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct KinMpcSettings {
    /// Prediction horizon, steps. Default 15.
    pub horizon_steps: usize,
    /// Stage feature weight. Default 1.
    pub feature_weight: Real,
    /// Terminal feature weight. Default 100.
    pub terminal_weight: Real,
    /// Joint-velocity weight, per (rad/s)². Default 100 (1000 for `kin_mpc_pid` and
    /// `kin_mpc_nmpc`).
    pub velocity_weight: Real,
    /// Cap on every joint speed, rad/s. Default: the robot's velocity limits for `kin_mpc`,
    /// 0.3 rad/s for `kin_mpc_pid` and `kin_mpc_nmpc` (faster references than the
    /// rate-limited torque loops can track lose the features).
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
    /// Inner NMPC (`kin_mpc_nmpc`).
    pub nmpc: InnerNmpcSettings,
    /// Torque-rate bound of the inner loop's output, N·m per step (`kin_mpc_pid`,
    /// `kin_mpc_nmpc`). Default 0.5.
    pub tau_rate_max_nm: Real,
}

keys::deserialize_naming_keys!(KinMpcSettings);

impl Default for KinMpcSettings {
    fn default() -> Self {
        Self {
            horizon_steps: 15,
            feature_weight: cost::FEATURE_WEIGHT,
            terminal_weight: cost::TERMINAL_WEIGHT,
            velocity_weight: 100.0,
            max_joint_speed_rad_s: None,
            visibility: cost::VISIBILITY,
            visibility_margin_px: cost::VISIBILITY_MARGIN_PX,
            slack_weight: cost::SLACK_WEIGHT,
            estimator: EstimatorKind::Arkf,
            kf: KfSettings::default(),
            arkf: ArkfSettings::default(),
            pid: PidGains::default(),
            nmpc: InnerNmpcSettings::default(),
            tau_rate_max_nm: cost::TAU_RATE_MAX_NM,
        }
    }
}

impl KinMpcSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        let weights = [self.feature_weight, self.terminal_weight, self.slack_weight];
        cost::check_horizon_and_weights(self.horizon_steps, 1, weights)?;
        range::positive("velocity_weight", self.velocity_weight, range::MAX_WEIGHT)?;
        if let Some(c) = self.max_joint_speed_rad_s {
            range::positive("max_joint_speed_rad_s", c, range::MAX_SPEED)?;
        }
        cost::check_visibility_margin(self.visibility_margin_px)?;
        self.estimator.check_mpc()?;
        cost::check_tau_rate(self.tau_rate_max_nm)?;
        for (name, v) in [
            ("kp", self.pid.kp),
            ("ki", self.pid.ki),
            ("kd", self.pid.kd),
        ] {
            range::non_negative(&format!("pid.{name}"), v, 1e6)?;
        }
        let inner = &self.nmpc;
        range::count(
            "nmpc.horizon_steps",
            inner.horizon_steps,
            1,
            range::MAX_HORIZON_STEPS,
        )?;
        range::positive(
            "nmpc.velocity_weight",
            inner.velocity_weight,
            range::MAX_WEIGHT,
        )?;
        range::positive(
            "nmpc.torque_rate_weight",
            inner.torque_rate_weight,
            range::MAX_WEIGHT,
        )?;
        inner
            .sqp
            .validate()
            .map_err(|e| keys::nested("nmpc.sqp", e))?;
        self.kf.validate().map_err(|e| keys::nested("kf", e))?;
        self.arkf.validate().map_err(|e| keys::nested("arkf", e))
    }
}

/// The inner loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InnerLoop {
    /// The arm's joint-velocity interface (`kin_mpc`).
    Servo,
    /// Controller-side PID to torques (`kin_mpc_pid`).
    Pid,
    /// Nonlinear MPC on the true dynamics to torques (`kin_mpc_nmpc`, oracle inner loop).
    Nmpc,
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
    /// The arm with its dynamics (`kin_mpc_nmpc` only, from the oracle).
    true_robot: Option<Arc<dyn Robot>>,
    sqp: Sqp,
}

impl KinMpc {
    /// Builds it; `kin_mpc_pid` needs a torque-controlled arm.
    pub fn new(
        name: &str,
        settings: KinMpcSettings,
        inner: InnerLoop,
        prior: Prior,
    ) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        if inner != InnerLoop::Servo && !prior.kinematics.is_torque_controlled() {
            return Err(invalid(
                "the PID and NMPC inner loops need a torque-controlled arm".into(),
            ));
        }
        let true_robot = match inner {
            InnerLoop::Nmpc => Some(
                prior
                    .oracle
                    .as_ref()
                    .map(|o| o.robot.clone())
                    .ok_or_else(|| invalid("the NMPC inner loop needs the true dynamics".into()))?,
            ),
            _ => None,
        };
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
            true_robot,
            sqp: Sqp::default(),
            prior,
        })
    }

    /// Inner NMPC torque for the velocity reference (true dynamics; within |τ| ≤ τ_max and
    /// |Δτ| ≤ Δτ_max by construction).
    fn nmpc(&mut self, plan: &DVec, obs: &Observation, out: &mut ControlOutput) -> DVec {
        let n = obs.q.len();
        let started = Instant::now();
        let robot = self.true_robot.as_ref().expect("set in new for Nmpc");
        let s = self.settings.nmpc;
        // Target: the outer plan's q̇(i), held at its last value beyond the outer horizon.
        let outer = plan.len() / n;
        let target = DVec::from_iterator(
            s.horizon_steps * n,
            (0..s.horizon_steps).flat_map(|i| {
                let k = i.min(outer - 1);
                (0..n).map(move |j| plan[k * n + j])
            }),
        );
        let arm = ArmDynamics {
            dynamics: robot.dynamics().expect("torque arm, checked in new"),
            dt_secs: self.prior.dt_secs,
            substeps: s.sqp.model_substeps,
        };
        let problem = NmpcProblem {
            cost: TrackingCost {
                horizon: s.horizon_steps,
                feature_weight: s.velocity_weight,
                terminal_weight: s.velocity_weight,
                input_weight: s.torque_rate_weight,
                input_cost: InputCost::Increment,
            },
            bounds: InputBounds {
                max: self.prior.kinematics.limits().tau_max_nm.clone(),
                rate: Some(self.settings.tau_rate_max_nm),
                prev: self.tau_prev.clone(),
            },
            visibility: VisibilityBounds {
                enabled: false,
                margin_px: 0.0,
                image_size_px: self.prior.image_size_px,
            },
            slack_weight: 0.0,
            target: &target,
        };
        let x0 = ArmState {
            q: obs.q.clone(),
            qd: obs.qd.clone(),
        };
        let model = JointVelocityOutput { dof: n };
        let sol = self.sqp.solve(&s.sqp, &arm, &model, &problem, &x0);
        if sol.status.starts_with("qp_failed") {
            out.events.push(format!(
                "inner NMPC stopped after {} iterations ({}): applying the best feasible torques so far",
                sol.iterations, sol.status
            ));
        }
        let inner_us = started.elapsed().as_secs_f64() * 1e6;
        out.scalars.extend([
            ("inner_sqp_iterations".to_string(), sol.iterations as Real),
            ("inner_qp_iterations".to_string(), sol.qp_iterations as Real),
            ("inner_time_us".to_string(), inner_us),
        ]);
        // The step's solver time includes the inner NMPC's.
        if let Some(stats) = out.solver.as_mut() {
            stats.time_us += inner_us;
        }
        let tau = sol.inputs.rows(0, n).into_owned();
        self.tau_prev = tau.clone();
        tau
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

/// The outer loop's result of a step: the first planned joint velocity, the whole plan
/// (for the NMPC inner loop), the QP's statistics and its visibility rows.
struct OuterPlan {
    qd_ref: DVec,
    plan: DVec,
    solver: Option<SolverStats>,
    vis_rows: usize,
}

/// The kinematic prediction s(i) = s0 + Σ_{l<i} G q̇(l) over `h` steps: block (i, j) of Φ
/// is G for j < i.
fn kinematic_prediction(g: &DMat, s0: &DVec, h: usize) -> Prediction {
    let (p, n) = g.shape();
    let mut free = DVec::zeros(h * p);
    let mut phi = DMat::zeros(h * p, h * n);
    for i in 1..=h {
        free.rows_mut((i - 1) * p, p).copy_from(s0);
        for j in 0..i {
            phi.view_mut(((i - 1) * p, j * n), (p, n)).copy_from(g);
        }
    }
    Prediction {
        free,
        phi: Phi::Dense(phi),
    }
}

impl KinMpc {
    /// The outer MPC on joint velocities for the visible features (softening visibility
    /// when the QP is infeasible; a zero reference when it fails, with an event).
    fn plan(
        &mut self,
        s: &KinMpcSettings,
        obs: &Observation,
        l_hat: &DMat,
        visible: &VisibleFeatures,
        events: &mut Vec<String>,
    ) -> OuterPlan {
        let n = self.prior.kinematics.dof();
        let s_des = &visible.desired_px;
        let jc = self.prior.camera_jacobian(obs.q);
        let jc = DMat::from_column_slice(6, n, jc.as_slice());
        let g = visible.rows_of(l_hat) * &jc * self.prior.dt_secs;
        let h = s.horizon_steps;
        let pred = kinematic_prediction(&g, &visible.measured_px, h);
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
        let solver = Some(SolverStats {
            status: sol.status.name(),
            iterations,
            time_us,
            active_constraints: sol.active,
        });
        let (qd_ref, plan) = if sol.status.usable() && sol.x.iter().all(|v| v.is_finite()) {
            let plan = DVec::from_iterator(
                h * n,
                (0..h * n).map(|k| sol.x[k].clamp(-self.qd_max[k % n], self.qd_max[k % n])),
            );
            (plan.rows(0, n).into_owned(), plan)
        } else {
            events.push(format!(
                "QP {}: zero joint-velocity reference",
                sol.status.name()
            ));
            (DVec::zeros(n), DVec::zeros(n))
        };
        OuterPlan {
            qd_ref,
            plan,
            solver,
            vis_rows: rows_kept,
        }
    }
}

impl Controller for KinMpc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let s = self.settings.clone();
        let n = self.prior.kinematics.dof();
        let report = self.feed.update(&self.prior, obs);
        let (l_hat, estimate_error) =
            crate::control::feed::jacobian_in_use(obs, self.feed.estimate());
        let visible = VisibleFeatures::of(&self.prior, obs);
        let mut events = report.events;
        let OuterPlan {
            qd_ref,
            plan,
            solver,
            vis_rows,
        } = if visible.is_empty() {
            events.push("no feature visible: zero joint-velocity reference".into());
            OuterPlan {
                qd_ref: DVec::zeros(n),
                plan: DVec::zeros(n),
                solver: None,
                vis_rows: 0,
            }
        } else {
            self.plan(&s, obs, &l_hat, &visible, &mut events)
        };
        self.qd_prev = qd_ref.clone();
        let mut out = ControlOutput::command(Command::JointVelocity(qd_ref.clone()));
        out.solver = solver;
        out.command = match self.inner {
            InnerLoop::Servo => Command::JointVelocity(qd_ref.clone()),
            InnerLoop::Pid => Command::Torque(self.pid(&qd_ref, obs.qd)),
            InnerLoop::Nmpc => Command::Torque(self.nmpc(&plan, obs, &mut out)),
        };
        out.jacobian_used = Some(l_hat);
        out.estimator = report.scalars;
        out.scalars.extend(estimate_error);
        events.append(&mut out.events);
        out.events = events;
        out.scalars
            .push(("visibility_rows".into(), vis_rows as Real));
        for (j, v) in qd_ref.iter().enumerate() {
            out.scalars.push((format!("qd_ref_{j}"), *v));
        }
        out
    }
}
