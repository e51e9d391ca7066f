//! Nonlinear MPC by sequential quadratic programming (Gauss–Newton SQP with Levenberg–Marquardt
//! damping, a trust-region method),
//! shared by the oracle baselines of Han 2024 Table 4:
//! - `nmpc_true_model`: torques over the horizon, outputs = the true feature pixels
//!   (true dynamics, true camera, true target: an oracle);
//! - the inner loop of `kin_mpc_nmpc`: torques over the horizon, outputs = joint velocities
//!   tracking the kinematic MPC's reference (true dynamics).
//!
//! Each control step solves min_U Σ q_i ‖y_i(U) − y*‖² + input term under |τ| ≤ τ_max,
//! |Δτ| ≤ Δτ_max and (for pixel outputs) visibility, where y(U) comes from simulating the
//! nonlinear dynamics (RK4). One SQP iteration:
//! 1. roll out the dynamics from the current state under U_k, and the output Jacobian
//!    ∂y/∂U by forward differences (causal: a perturbation of τ(i) is simulated only from
//!    step i on);
//! 2. build the tracking QP of the linearisation y ≈ y(U_k) + J (U − U_k) (the same QP
//!    builder as the linear MPCs), add the damping μ‖U − U_k‖² (the trust region in
//!    Levenberg–Marquardt form: it adds no constraint rows, so clarabel's setup is reused
//!    between iterations), solve it with clarabel (softening visibility with a penalised
//!    slack if it is infeasible);
//! 3. accept the step when the ℓ1 merit φ = cost + ν Σ visibility violations decreases by at
//!    least 10 % of the decrease the model predicted; relax μ after good steps, raise it
//!    after poor or rejected ones.
//!
//! It stops when the predicted decrease is below `tolerance`·(1 + φ), when μ blows up (no
//! descent left), or after `max_iterations`. The next control step starts from the shifted
//! solution.

use super::qp::{DenseQp, QpSettings, QpSolution, QpSolver};
use super::tracking::{
    self, InputBounds, InputCost, Phi, Prediction, TrackingCost, VisibilityBounds,
};
use crate::math::{DMat, DVec, Real};
use crate::robot::{rk4_step, Dynamics};
use crate::settings::range;
use serde::Deserialize;

/// Settings of the SQP iterations (both NMPCs).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SqpSettings {
    /// SQP iterations per control step at most. Default 8.
    pub max_iterations: u32,
    /// Levenberg–Marquardt damping μ each control step starts from, per (N·m)² of change
    /// from the current iterate. Default 0.1 (the torque weight of the paper's cost).
    pub damping: Real,
    /// Stop when the model predicts a merit decrease below this × (1 + merit). Default 1e-6.
    pub tolerance: Real,
    /// RK4 substeps per control period of the prediction model. Default 2.
    pub model_substeps: u32,
    /// Forward-difference step for ∂y/∂τ, N·m. Default 1e-6.
    pub difference_step_nm: Real,
    /// QP tolerance (clarabel gap and feasibility). Default 1e-7.
    pub qp_tolerance: Real,
    /// Exact constraint generation in each QP (see [`super::qp`]). Default true.
    pub qp_constraint_generation: bool,
}

impl Default for SqpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 8,
            damping: 0.1,
            tolerance: 1e-6,
            model_substeps: 2,
            difference_step_nm: 1e-6,
            qp_tolerance: 1e-7,
            qp_constraint_generation: true,
        }
    }
}

impl SqpSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        range::count("max_iterations", self.max_iterations, 1, 1000)?;
        range::count(
            "model_substeps",
            self.model_substeps,
            1,
            range::MAX_SUBSTEPS,
        )?;
        range::positive("damping", self.damping, range::MAX_WEIGHT)?;
        range::positive("tolerance", self.tolerance, 1.0)?;
        range::within("difference_step_nm", self.difference_step_nm, 1e-12, 1.0)?;
        QpSettings::check_tolerance(self.qp_tolerance)
    }
}

/// The arm state (q, q̇).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ArmState {
    /// Joint positions, rad.
    pub q: DVec,
    /// Joint velocities, rad/s.
    pub qd: DVec,
}

/// What the NMPC predicts: the arm's dynamics over one control period and an output map.
pub(crate) trait OutputModel {
    /// Outputs per step (p).
    fn outputs(&self) -> usize;
    /// The outputs at a state, written into `y` (length p).
    fn output(&self, x: &ArmState, y: &mut [Real]);
}

/// Rigid-body dynamics with τ held over a control period, integrated by RK4.
pub(crate) struct ArmDynamics<'a> {
    /// The equations of motion.
    pub dynamics: &'a dyn Dynamics,
    /// Control period, s.
    pub dt_secs: Real,
    /// RK4 substeps per period.
    pub substeps: u32,
}

impl ArmDynamics<'_> {
    /// The state one control period later.
    pub fn step(&self, x: &ArmState, tau: &DVec) -> ArmState {
        let h = self.dt_secs / self.substeps as Real;
        let (mut q, mut qd) = (x.q.clone(), x.qd.clone());
        for _ in 0..self.substeps {
            (q, qd) = rk4_step(self.dynamics, &q, &qd, tau, h);
        }
        ArmState { q, qd }
    }
}

/// One NMPC problem: cost, bounds, visibility (pixel outputs only), target.
pub(crate) struct NmpcProblem<'a> {
    /// The tracking cost.
    pub cost: TrackingCost,
    /// Torque and torque-rate bounds (prev = the torque applied last step).
    pub bounds: InputBounds,
    /// Visibility rows (disabled for velocity outputs).
    pub visibility: VisibilityBounds,
    /// Penalty ν of visibility violations in the merit and the QP slack.
    pub slack_weight: Real,
    /// Target y*: p entries (every step) or N·p (one per step).
    pub target: &'a DVec,
}

/// How one control step's SQP ended.
#[derive(Debug, Clone)]
pub(crate) struct SqpOutcome {
    /// Torque sequence U (N·m), feasible for the bounds.
    pub inputs: DVec,
    /// SQP iterations done.
    pub iterations: u32,
    /// Interior-point iterations over all QPs.
    pub qp_iterations: u32,
    /// clarabel time over all QPs, µs.
    pub qp_time_us: Real,
    /// `solved` (converged), `max_iterations`, `no_descent` or `qp_failed: ...`.
    pub status: String,
    /// Merit at the returned inputs.
    pub merit: Real,
    /// QPs that had to be softened.
    pub softened: u32,
    /// Active inequality rows of the last accepted QP.
    pub active: u32,
}

/// The SQP solver with its warm start and clarabel setup kept between control steps.
#[derive(Default)]
pub(crate) struct Sqp {
    warm: Option<DVec>,
    solver: QpSolver,
}

/// Outputs y(U) (N·p) and the states x(0..N) of a rollout.
fn rollout(
    arm: &ArmDynamics,
    model: &dyn OutputModel,
    x0: &ArmState,
    inputs: &DVec,
    m: usize,
    horizon: usize,
) -> (DVec, Vec<ArmState>) {
    let p = model.outputs();
    let mut y = DVec::zeros(horizon * p);
    let mut states = Vec::with_capacity(horizon + 1);
    states.push(x0.clone());
    for i in 0..horizon {
        let tau = inputs.rows(i * m, m).into_owned();
        let next = arm.step(&states[i], &tau);
        model.output(&next, &mut y.as_mut_slice()[i * p..(i + 1) * p]);
        states.push(next);
    }
    (y, states)
}

/// ∂y/∂U around a rollout, from the linearised dynamics: per step the state and input
/// Jacobians A_i = ∂x(i+1)/∂x(i), B_i = ∂x(i+1)/∂τ(i) and the output Jacobian
/// C_i = ∂y(i)/∂x(i) by forward differences, then block (l, i) = C_{l+1} A_l ⋯ A_{i+1} B_i
/// (causal: zero for l < i). About 2n + m + 1 step simulations per horizon step instead of
/// one rollout per input.
fn output_jacobian(
    arm: &ArmDynamics,
    model: &dyn OutputModel,
    inputs: &DVec,
    nominal: &(DVec, Vec<ArmState>),
    m: usize,
    horizon: usize,
    step_nm: Real,
) -> DMat {
    let p = model.outputs();
    let (y0, states) = nominal;
    let n = states[0].q.len();
    let nx = 2 * n;
    let flat = |x: &ArmState| DVec::from_iterator(nx, x.q.iter().chain(x.qd.iter()).copied());
    let unflat = |v: &DVec| ArmState {
        q: v.rows(0, n).into_owned(),
        qd: v.rows(n, n).into_owned(),
    };
    // State perturbation: relative to the state's scale, as for the inputs.
    let state_step = step_nm.max(1e-9);
    let mut a_mats = Vec::with_capacity(horizon);
    let mut b_mats = Vec::with_capacity(horizon);
    let mut c_mats = Vec::with_capacity(horizon);
    let mut y = vec![0.0; p];
    for i in 0..horizon {
        let tau = inputs.rows(i * m, m).into_owned();
        let x = flat(&states[i]);
        let next = flat(&states[i + 1]);
        let mut a = DMat::zeros(nx, nx);
        for c in 0..nx {
            let mut xp = x.clone();
            xp[c] += state_step;
            let d = (flat(&arm.step(&unflat(&xp), &tau)) - &next) / state_step;
            a.set_column(c, &d);
        }
        let mut b = DMat::zeros(nx, m);
        for j in 0..m {
            let mut tp = tau.clone();
            tp[j] += step_nm;
            let d = (flat(&arm.step(&states[i], &tp)) - &next) / step_nm;
            b.set_column(j, &d);
        }
        let mut cm = DMat::zeros(p, nx);
        for c in 0..nx {
            let mut xp = next.clone();
            xp[c] += state_step;
            model.output(&unflat(&xp), &mut y);
            for r in 0..p {
                cm[(r, c)] = (y[r] - y0[i * p + r]) / state_step;
            }
        }
        a_mats.push(a);
        b_mats.push(b);
        c_mats.push(cm);
    }
    let mut jac = DMat::zeros(horizon * p, horizon * m);
    for (i, b) in b_mats.iter().enumerate() {
        // Sensitivity of x(l+1) to τ(i), for l = i, i+1, ….
        let mut sens = b.clone();
        for l in i..horizon {
            if l > i {
                sens = &a_mats[l] * &sens;
            }
            let block = &c_mats[l] * &sens;
            jac.view_mut((l * p, i * m), (p, m)).copy_from(&block);
        }
    }
    jac
}

/// The cost of outputs `y` and inputs `u` (the QP's objective up to its constant).
fn cost_of(problem: &NmpcProblem, y: &DVec, u: &DVec) -> Real {
    let c = &problem.cost;
    let p = y.len() / c.horizon;
    let m = problem.bounds.prev.len();
    let target = |i: usize| {
        if problem.target.len() == p {
            problem.target.rows(0, p)
        } else {
            problem.target.rows(i * p, p)
        }
    };
    let mut total = 0.0;
    for i in 0..c.horizon {
        let w = if i + 1 == c.horizon {
            c.terminal_weight
        } else {
            c.feature_weight
        };
        total += w * (y.rows(i * p, p) - target(i)).norm_squared();
        let tau = u.rows(i * m, m);
        total += c.input_weight
            * match c.input_cost {
                InputCost::Absolute => tau.norm_squared(),
                InputCost::Increment => {
                    let before = if i == 0 {
                        problem.bounds.prev.clone()
                    } else {
                        u.rows((i - 1) * m, m).into_owned()
                    };
                    (tau - before).norm_squared()
                }
            };
    }
    total
}

/// Σ of visibility violations of the outputs `y` (pixel pairs), px.
fn violation_of(problem: &NmpcProblem, y: &DVec) -> Real {
    let v = &problem.visibility;
    if !v.enabled {
        return 0.0;
    }
    let (w, h) = (v.image_size_px.0 as Real, v.image_size_px.1 as Real);
    y.iter()
        .enumerate()
        .map(|(r, &s)| {
            let upper = if r % 2 == 0 { w } else { h } - v.margin_px;
            (s - upper).max(0.0) + (v.margin_px - s).max(0.0)
        })
        .sum()
}

/// The inputs clamped, in order, into the rate and box bounds (a feasible point).
fn project_feasible(u: &DVec, bounds: &InputBounds) -> DVec {
    let m = bounds.prev.len();
    let rate = bounds.rate.unwrap_or(Real::INFINITY);
    let mut out = u.clone();
    let mut before = bounds.prev.clone();
    for i in 0..u.len() / m {
        for j in 0..m {
            let k = i * m + j;
            out[k] = out[k]
                .clamp(before[j] - rate, before[j] + rate)
                .clamp(-bounds.max[j], bounds.max[j]);
        }
        before = out.rows(i * m, m).into_owned();
    }
    out
}

/// Adds μ‖U − U_k‖² to a QP whose first `nu` variables are U.
fn with_damping(mut qp: DenseQp, centre: &DVec, mu: Real) -> DenseQp {
    for k in 0..centre.len() {
        qp.hessian[(k, k)] += 2.0 * mu;
        qp.gradient[k] -= 2.0 * mu * centre[k];
    }
    qp
}

/// The first iterate of a control step: the last step's solution `warm` shifted by one
/// step (its last input repeated), else the held torque `prev` over the horizon (`nu`
/// inputs).
fn warm_start(warm: Option<DVec>, prev: &DVec, nu: usize) -> DVec {
    let m = prev.len();
    match warm {
        Some(w) if w.len() == nu => {
            let mut s = DVec::zeros(nu);
            s.rows_mut(0, nu - m).copy_from(&w.rows(m, nu - m));
            s.rows_mut(nu - m, m).copy_from(&w.rows(nu - m, m));
            s
        }
        _ => DVec::from_iterator(nu, (0..nu).map(|k| prev[k % m])),
    }
}

/// Solves the damped QP of the linearisation `lin` around the iterate `u`, again with
/// visibility softened when it is infeasible; adds its iterations, time and softening to
/// `out`.
fn subproblem(
    solver: &mut QpSolver,
    problem: &NmpcProblem,
    lin: &Prediction,
    u: &DVec,
    mu: Real,
    qp_settings: &QpSettings,
    out: &mut SqpOutcome,
) -> QpSolution {
    let build = |slack: Option<Real>| {
        let (qp, _) = tracking::build_qp(
            &problem.cost,
            lin,
            problem.target,
            &problem.bounds,
            &problem.visibility,
            slack,
        );
        with_damping(qp, u, mu)
    };
    let mut sol = solver.solve(&build(None), qp_settings);
    out.qp_iterations += sol.iterations;
    out.qp_time_us += sol.time_us;
    if !sol.status.usable() && problem.visibility.enabled {
        sol = solver.solve(&build(Some(problem.slack_weight)), qp_settings);
        out.qp_iterations += sol.iterations;
        out.qp_time_us += sol.time_us;
        out.softened += 1;
    }
    sol
}

/// The Levenberg–Marquardt damping after a step with the given ratio of actual to
/// predicted decrease: relaxed after a good accepted step, raised after a poor or rejected
/// one, never below 1e-9.
fn updated_damping(mu: Real, ratio: Real, accepted: bool) -> Real {
    let mu = if !accepted {
        mu * 4.0
    } else if ratio > 0.75 {
        mu / 3.0
    } else if ratio < 0.25 {
        mu * 2.0
    } else {
        mu
    };
    mu.max(1e-9)
}

impl Sqp {
    /// Solves one control step's NMPC from state `x0`.
    pub fn solve(
        &mut self,
        settings: &SqpSettings,
        arm: &ArmDynamics,
        model: &dyn OutputModel,
        problem: &NmpcProblem,
        x0: &ArmState,
    ) -> SqpOutcome {
        let n = problem.cost.horizon;
        let m = problem.bounds.prev.len();
        let nu = n * m;
        let start = warm_start(self.warm.take(), &problem.bounds.prev, nu);
        let mut u = project_feasible(&start, &problem.bounds);
        let merit = |y: &DVec, u: &DVec| {
            cost_of(problem, y, u) + problem.slack_weight * violation_of(problem, y)
        };
        let mut nominal = rollout(arm, model, x0, &u, m, n);
        let mut phi_k = merit(&nominal.0, &u);
        let mut mu = settings.damping;
        let qp_settings = QpSettings {
            tolerance: settings.qp_tolerance,
            constraint_generation: settings.qp_constraint_generation,
            ..QpSettings::default()
        };
        let mut out = SqpOutcome {
            inputs: u.clone(),
            iterations: 0,
            qp_iterations: 0,
            qp_time_us: 0.0,
            status: "max_iterations".into(),
            merit: phi_k,
            softened: 0,
            active: 0,
        };
        // The linearisation around the current iterate; kept when a step is rejected (the
        // iterate, and so the linearisation, did not change).
        let mut pred: Option<Prediction> = None;
        while out.iterations < settings.max_iterations {
            out.iterations += 1;
            let lin = pred.get_or_insert_with(|| {
                let jac =
                    output_jacobian(arm, model, &u, &nominal, m, n, settings.difference_step_nm);
                Prediction {
                    free: &nominal.0 - &jac * &u,
                    phi: Phi::Dense(jac),
                }
            });
            let sol = subproblem(
                &mut self.solver,
                problem,
                lin,
                &u,
                mu,
                &qp_settings,
                &mut out,
            );
            if !sol.status.usable() || sol.x.iter().any(|v| !v.is_finite()) {
                out.status = format!("qp_failed: {}", sol.status.name());
                break;
            }
            let candidate = project_feasible(&sol.x.rows(0, nu).into_owned(), &problem.bounds);
            let y_model = &lin.free + lin.phi.apply(&candidate);
            let predicted = phi_k - merit(&y_model, &candidate);
            if predicted <= settings.tolerance * (1.0 + phi_k.abs()) {
                out.status = "solved".into();
                out.active = sol.active;
                break;
            }
            let trial = rollout(arm, model, x0, &candidate, m, n);
            let phi_trial = merit(&trial.0, &candidate);
            let ratio = (phi_k - phi_trial) / predicted;
            let accepted = ratio > 0.1 && phi_trial.is_finite();
            if accepted {
                u = candidate;
                nominal = trial;
                phi_k = phi_trial;
                out.active = sol.active;
                pred = None;
            }
            mu = updated_damping(mu, ratio, accepted);
            if mu > 1e12 {
                out.status = "no_descent".into();
                break;
            }
        }
        out.inputs = u.clone();
        out.merit = phi_k;
        self.warm = Some(u);
        out
    }
}

/// Outputs = joint velocities (the inner loop of `kin_mpc_nmpc`).
pub(crate) struct JointVelocityOutput {
    /// Joints.
    pub dof: usize,
}

impl OutputModel for JointVelocityOutput {
    fn outputs(&self) -> usize {
        self.dof
    }
    fn output(&self, x: &ArmState, y: &mut [Real]) {
        y.copy_from_slice(x.qd.as_slice());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Iso3;
    use crate::robot::{JointLimits, Planar2R, Planar2RParams, Robot};

    fn problem_for<'a>(target: &'a DVec, horizon: usize, prev: DVec) -> NmpcProblem<'a> {
        NmpcProblem {
            cost: TrackingCost {
                horizon,
                feature_weight: 100.0,
                terminal_weight: 100.0,
                input_weight: 1e-3,
                input_cost: InputCost::Increment,
            },
            bounds: InputBounds {
                max: DVec::from_element(2, 10.0),
                rate: Some(0.5),
                prev,
            },
            visibility: VisibilityBounds {
                enabled: false,
                margin_px: 0.0,
                image_size_px: (640, 480),
            },
            slack_weight: 1e4,
            target,
        }
    }

    /// Han 2024's arm (default parameters), unlimited.
    fn arm_2r() -> &'static Planar2R {
        static ARM: std::sync::OnceLock<Planar2R> = std::sync::OnceLock::new();
        ARM.get_or_init(|| {
            Planar2R::new(
                Planar2RParams::default(),
                JointLimits::unlimited(2),
                Iso3::identity(),
            )
        })
    }

    /// Its dynamics at 100 Hz with 2 RK4 substeps, and its joint velocities as the output.
    fn arm_and_velocity_output() -> (ArmDynamics<'static>, JointVelocityOutput) {
        let arm = ArmDynamics {
            dynamics: arm_2r().dynamics().expect("torque arm"),
            dt_secs: 0.01,
            substeps: 2,
        };
        (arm, JointVelocityOutput { dof: 2 })
    }

    /// The 2-joint state (q, q̇).
    fn state(q: [Real; 2], qd: [Real; 2]) -> ArmState {
        ArmState {
            q: DVec::from_row_slice(&q),
            qd: DVec::from_row_slice(&qd),
        }
    }

    #[test]
    fn finite_difference_jacobian_matches_central_differences() {
        let (arm, model) = arm_and_velocity_output();
        let x0 = state([0.3, -0.2], [0.1, 0.2]);
        let (n, m) = (5, 2);
        let u = DVec::from_fn(n * m, |k, _| 0.3 * (k as Real).sin());
        let nominal = rollout(&arm, &model, &x0, &u, m, n);
        let jac = output_jacobian(&arm, &model, &u, &nominal, m, n, 1e-6);
        for c in 0..n * m {
            let mut up = u.clone();
            let mut down = u.clone();
            up[c] += 1e-4;
            down[c] -= 1e-4;
            let yu = rollout(&arm, &model, &x0, &up, m, n).0;
            let yd = rollout(&arm, &model, &x0, &down, m, n).0;
            let central = (yu - yd) / 2e-4;
            let err = (jac.column(c) - &central).amax();
            assert!(err < 1e-5 * (1.0 + central.amax()), "column {c}: {err}");
        }
        // Causality: outputs before step i do not depend on τ(i).
        for i in 1..n {
            for r in 0..i * m {
                assert_eq!(jac[(r, i * m)], 0.0);
            }
        }
    }

    #[test]
    fn sqp_reduces_the_merit_and_keeps_the_bounds() {
        let (arm, model) = arm_and_velocity_output();
        let x0 = state([0.3, -0.2], [0.0, 0.0]);
        let target = DVec::from_vec(vec![0.2, -0.1]);
        let prev = DVec::zeros(2);
        let problem = problem_for(&target, 10, prev.clone());
        let mut sqp = Sqp::default();
        let settings = SqpSettings {
            max_iterations: 20,
            ..SqpSettings::default()
        };
        let start = project_feasible(&DVec::zeros(20), &problem.bounds);
        let (y0, _) = rollout(&arm, &model, &x0, &start, 2, 10);
        let merit0 = cost_of(&problem, &y0, &start);
        let out = sqp.solve(&settings, &arm, &model, &problem, &x0);
        assert!(out.merit < 0.5 * merit0, "{} vs {merit0}", out.merit);
        let mut before = prev;
        for i in 0..10 {
            for j in 0..2 {
                let t = out.inputs[i * 2 + j];
                assert!(t.abs() <= 10.0 + 1e-9);
                assert!((t - before[j]).abs() <= 0.5 + 1e-7, "step {i} joint {j}");
            }
            before = out.inputs.rows(i * 2, 2).into_owned();
        }
    }
}
