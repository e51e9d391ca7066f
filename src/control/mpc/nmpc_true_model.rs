//! `nmpc_true_model` — Han 2024's "original nonlinear dynamics model" comparison (Table 4):
//! nonlinear MPC on the image error with the TRUE dynamics, the TRUE camera and the TRUE
//! target. An oracle baseline: it shows what the torque MPC could do with perfect models,
//! which no uncalibrated controller has.
//!
//! Prediction: the arm's equations of motion (RK4) and the true projection of every target
//! point, plus a constant offset (measured − predicted pixels now) so measurement noise and
//! integration error do not bias the tracking. Cost and constraints are ARKF-KMPC's: (40)
//! over N_p steps, |τ| ≤ τ_max (39a), |Δτ| ≤ Δτ_max (39b), visibility (38). Solved by the
//! Gauss–Newton SQP of [`super::nmpc`] every step.

use super::cost;
use super::nmpc::{ArmDynamics, ArmState, NmpcProblem, OutputModel, Sqp, SqpSettings};
use super::tracking::{InputBounds, TrackingCost, VisibilityBounds};
use super::TorqueCost;
use crate::camera::Intrinsics;
use crate::control::{
    Command, ControlError, ControlOutput, Controller, Observation, Oracle, Prior,
};
use crate::math::{DVec, Iso3, Real, Vec3};
use crate::robot::Robot;
use crate::settings::keys;
use crate::telemetry::SolverStats;
use serde::Deserialize;
use std::time::Instant;

/// Settings of `nmpc_true_model`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct NmpcSettings {
    /// Prediction horizon, steps. Default 30 (0.3 s). With ARKF-KMPC's 15 the arm swings
    /// out on `han2024_2dof` (1267 px final error, features lost): within 0.15 s and
    /// |Δτ| ≤ 0.5 N·m per step the exact model cannot see how to brake, and nothing else in
    /// the cost damps the motion; 30 converges to 0.05 px.
    pub horizon_steps: usize,
    /// Stage feature weight (per px²). Default 1.
    pub feature_weight: Real,
    /// Terminal feature weight. Default 100.
    pub terminal_weight: Real,
    /// Torque weight (per (N·m)²). Default 0.1.
    pub torque_weight: Real,
    /// What the torque term penalises. Default `absolute` (the paper's (40)).
    pub torque_cost: TorqueCost,
    /// Largest torque change per step, N·m. Default 0.5.
    pub tau_rate_max_nm: Real,
    /// Keep predicted features inside the image. Default true.
    pub visibility: bool,
    /// Distance from the border the visibility constraint keeps, px. Default 0.
    pub visibility_margin_px: Real,
    /// Penalty per px of visibility violation (merit and softened QP). Default 1e4.
    pub slack_weight: Real,
    /// SQP settings.
    pub sqp: SqpSettings,
}

keys::deserialize_naming_keys!(NmpcSettings);

impl Default for NmpcSettings {
    fn default() -> Self {
        Self {
            horizon_steps: 30,
            feature_weight: cost::FEATURE_WEIGHT,
            terminal_weight: cost::TERMINAL_WEIGHT,
            torque_weight: cost::TORQUE_WEIGHT,
            torque_cost: TorqueCost::Absolute,
            tau_rate_max_nm: cost::TAU_RATE_MAX_NM,
            visibility: cost::VISIBILITY,
            visibility_margin_px: cost::VISIBILITY_MARGIN_PX,
            slack_weight: cost::SLACK_WEIGHT,
            sqp: SqpSettings::default(),
        }
    }
}

impl NmpcSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        let weights = [self.feature_weight, self.terminal_weight, self.slack_weight];
        cost::check_horizon_and_weights(self.horizon_steps, 1, weights)?;
        cost::check_torque_weight(self.torque_weight)?;
        cost::check_tau_rate(self.tau_rate_max_nm)?;
        cost::check_visibility_margin(self.visibility_margin_px)?;
        self.sqp.validate().map_err(|e| keys::nested("sqp", e))
    }
}

/// Outputs = the true pixels of every target point plus an offset.
struct PixelOutput<'a> {
    robot: &'a dyn Robot,
    intrinsics: Intrinsics,
    ee_from_camera: Iso3,
    points: &'a [Vec3],
    offset: DVec,
}

impl PixelOutput<'_> {
    /// Pixels without the offset (points behind the camera are projected from 1 mm, which
    /// keeps the model finite; such states are far outside the image anyway).
    fn raw(&self, q: &DVec, y: &mut [Real]) {
        let world_from_camera = self.robot.fk(q) * self.ee_from_camera;
        for (k, p) in self.points.iter().enumerate() {
            let c = world_from_camera.inverse_transform_point(&(*p).into());
            let z = c.z.max(1e-3);
            y[2 * k] = self.intrinsics.fx_px * c.x / z + self.intrinsics.cx_px;
            y[2 * k + 1] = self.intrinsics.fy_px * c.y / z + self.intrinsics.cy_px;
        }
    }
}

impl OutputModel for PixelOutput<'_> {
    fn outputs(&self) -> usize {
        2 * self.points.len()
    }
    fn output(&self, x: &ArmState, y: &mut [Real]) {
        self.raw(&x.q, y);
        for (v, o) in y.iter_mut().zip(self.offset.iter()) {
            *v += o;
        }
    }
}

/// The oracle NMPC.
pub struct NmpcTrueModel {
    settings: NmpcSettings,
    prior: Prior,
    oracle: Oracle,
    tau_prev: DVec,
    sqp: Sqp,
    softened: u64,
}

impl NmpcTrueModel {
    /// Builds it; needs the oracle's truth and a torque-controlled arm.
    pub fn new(name: &str, settings: NmpcSettings, prior: Prior) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        let oracle = prior
            .oracle
            .clone()
            .ok_or_else(|| invalid("an oracle baseline needs the plant's truth".into()))?;
        if oracle.robot.dynamics().is_none() {
            return Err(invalid("needs a torque-controlled arm".into()));
        }
        if oracle.target_points_world.len() != prior.desired_px.len() {
            return Err(invalid(
                "target points and desired pixels differ in number".into(),
            ));
        }
        Ok(Self {
            tau_prev: DVec::zeros(oracle.robot.dof()),
            settings,
            prior,
            oracle,
            sqp: Sqp::default(),
            softened: 0,
        })
    }
}

impl Controller for NmpcTrueModel {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let started = Instant::now();
        let s = &self.settings;
        let robot = self.oracle.robot.as_ref();
        let dof = robot.dof();
        let dynamics = robot.dynamics().expect("checked in new");
        let arm = ArmDynamics {
            dynamics,
            dt_secs: self.prior.dt_secs,
            substeps: s.sqp.model_substeps,
        };
        let mut output = PixelOutput {
            robot,
            intrinsics: self.oracle.intrinsics,
            ee_from_camera: self.oracle.ee_from_camera,
            points: &self.oracle.target_points_world,
            offset: DVec::zeros(2 * self.oracle.target_points_world.len()),
        };
        // Offset = measured − modelled pixels now, for the features that are measured.
        let mut now = vec![0.0; output.outputs()];
        output.raw(obs.q, &mut now);
        for (k, px) in obs.features_px.iter().enumerate() {
            if let Some(px) = px {
                output.offset[2 * k] = px.x - now[2 * k];
                output.offset[2 * k + 1] = px.y - now[2 * k + 1];
            }
        }
        let target = DVec::from_iterator(
            2 * self.prior.desired_px.len(),
            self.prior.desired_px.iter().flat_map(|d| [d.x, d.y]),
        );
        let problem = NmpcProblem {
            cost: TrackingCost {
                horizon: s.horizon_steps,
                feature_weight: s.feature_weight,
                terminal_weight: s.terminal_weight,
                input_weight: s.torque_weight,
                input_cost: s.torque_cost,
            },
            bounds: InputBounds {
                max: robot.limits().tau_max_nm.clone(),
                rate: Some(s.tau_rate_max_nm),
                prev: self.tau_prev.clone(),
            },
            visibility: VisibilityBounds {
                enabled: s.visibility,
                margin_px: s.visibility_margin_px,
                image_size_px: self.prior.image_size_px,
            },
            slack_weight: s.slack_weight,
            target: &target,
        };
        let x0 = ArmState {
            q: obs.q.clone(),
            qd: obs.qd.clone(),
        };
        let sol = self.sqp.solve(&s.sqp, &arm, &output, &problem, &x0);
        // The SQP's inputs are feasible by construction (projected onto the bounds).
        let tau = sol.inputs.rows(0, dof).into_owned();
        self.tau_prev = tau.clone();
        let mut out = ControlOutput::command(Command::Torque(tau));
        let mut events = Vec::new();
        if sol.softened > 0 {
            self.softened += 1;
            events.push(format!(
                "SQP subproblem infeasible: visibility softened with a penalised slack ({} steps so far)",
                self.softened
            ));
        }
        if sol.status.starts_with("qp_failed") {
            events.push(format!(
                "SQP stopped after {} iterations ({}): applying the best feasible torques so far",
                sol.iterations, sol.status
            ));
        }
        out.events = events;
        out.solver = Some(SolverStats {
            status: sol.status.clone(),
            iterations: sol.iterations,
            time_us: started.elapsed().as_secs_f64() * 1e6,
            active_constraints: sol.active,
        });
        out.scalars.extend([
            ("sqp_iterations".to_string(), sol.iterations as Real),
            ("qp_iterations".to_string(), sol.qp_iterations as Real),
            ("qp_time_us".to_string(), sol.qp_time_us),
            ("merit".to_string(), sol.merit),
        ]);
        out
    }
}
