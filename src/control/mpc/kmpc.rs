//! Koopman MPC for uncalibrated IBVS (Han 2024 §4.3, Algorithm 3): each step the image
//! Jacobian estimate L̂ (ARKF or KF) and the Koopman model give the linear prediction
//! (36)–(37) over N_p steps — z(i+1) = A z(i) + B τ(i), s(i+1) = s(i) + L̂ Ĵc(q) Δt q̇(i) with
//! q̇(i) read from z(i) — and a condensed QP in the torques is solved under the visibility
//! (38), torque (39a) and torque-rate (39b) constraints (by the DAQP-class dual active set
//! unless `qp_algorithm` says otherwise; clarabel takes over when it fails).
//!
//! Three kinds share this file, differing in defaults only:
//! - `arkf_kmpc`: the paper's cost (40), Σ‖s_d − s‖²_F + ‖s_d − s(N)‖²_R + Σ‖τ‖²_G;
//! - `arkf_kmpc_of`: offset-free — the torque term penalises Δτ instead of τ, so holding the
//!   arm against gravity costs nothing and the steady-state error (40) causes goes away;
//! - `kf_kmpc`: the paper's cost with the plain KF, to isolate the estimator.
//!
//! What the controller knows: the believed camera (for Δr and the starting L̂), the robot's
//! kinematics, and the Koopman model identified from input–state data of the arm (A, B and
//! the observables — never M, C or G).
//!
//! Constraint handling: visibility rows that cannot become active for any torques within
//! the bounds (interval bound on the affine prediction) are dropped, which does not change
//! the solution. If the QP is infeasible, visibility is softened by one slack with a large
//! penalty (an event says so); if the solver still fails, the previous torque is held
//! (within the limits) and an event says so. The applied torque is always finite and inside
//! |τ| ≤ τ_max, |Δτ| ≤ Δτ_max.

use super::cost;
use super::qp::{DenseQp, QpAlgorithm, QpMethod, QpSettings, QpSolution, QpSolver, QpStatus};
use super::tracking::{
    self, InputBounds, Phi, Prediction, ToeplitzFactors, TrackingCost, VisibilityBounds,
};
use crate::control::{
    Command, ControlError, ControlOutput, Controller, JacobianFeed, Observation, Prior,
    VisibleFeatures,
};
use crate::estimation::{ArkfSettings, EstimatorKind, KfSettings};
use crate::koopman::KoopmanModel;
use crate::math::{DMat, DVec, Real};
use crate::settings::{keys, range};
use crate::telemetry::SolverStats;
use serde::Deserialize;
use std::sync::Arc;

pub use super::tracking::InputCost as TorqueCost;

/// Settings of the KMPC kinds (scene table `[controllers.<name>]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct KmpcSettings {
    /// Prediction horizon N_p, steps. Default 15 (0.15 s).
    pub horizon_steps: usize,
    /// Stage feature weight F* (per px²). Default 1.
    pub feature_weight: Real,
    /// Terminal feature weight R*. Default 100.
    pub terminal_weight: Real,
    /// Torque weight G* (per (N·m)²). Default 0.1.
    pub torque_weight: Real,
    /// What the torque term penalises. Default: `absolute` (`increment` for `arkf_kmpc_of`).
    pub torque_cost: TorqueCost,
    /// Largest torque change per step |Δτ|, N·m. Default 0.5.
    pub tau_rate_max_nm: Real,
    /// Keep predicted features inside the image (38). Default true.
    pub visibility: bool,
    /// Distance from the image border the visibility constraint keeps, px. Default 0.
    pub visibility_margin_px: Real,
    /// Penalty on the visibility slack when the QP must be softened (linear and quadratic,
    /// per px). Default 1e4.
    pub slack_weight: Real,
    /// N_lift of the Koopman model. Default 66.
    pub n_lift: usize,
    /// Jacobian estimator (`kf` or `arkf`). Default `arkf` (`kf` for `kf_kmpc`).
    pub estimator: EstimatorKind,
    /// KF settings. Defaults: see [`KfSettings`].
    pub kf: KfSettings,
    /// ARKF settings. Defaults: see [`ArkfSettings`].
    pub arkf: ArkfSettings,
    /// QP tolerance (gap and feasibility) of clarabel and the `chain` path. The `daqp`
    /// algorithm keeps its own, tighter tolerances (each row satisfied to 1e-9 · (1 + |b_i|),
    /// see [`super::daqp::DaqpSettings`]) and hands a QP it cannot solve to clarabel at this
    /// one. Default 1e-7 (1e-6 measured slower here with the chain: 369 vs 255 ms per 6 s
    /// run).
    pub qp_tolerance: Real,
    /// Exact constraint generation in the QP (skip clarabel when the unconstrained
    /// minimiser is feasible; add the dense visibility rows only when violated). Default
    /// true; false gives clarabel every row on every step.
    pub qp_constraint_generation: bool,
    /// Exact warm active set: try the previous step's active constraints (KKT-checked)
    /// before clarabel. Default true; with both this and `qp_constraint_generation` false,
    /// clarabel solves every step's full QP.
    pub qp_warm_active_set: bool,
    /// Exact dual active set (Goldfarb–Idnani) before clarabel when the shortcuts above do
    /// not give the solution. Default true.
    pub qp_dual_active_set: bool,
    /// The QP algorithm: `daqp` (the DAQP-class dual active set, warm-started from the
    /// previous step's working set, clarabel only when it fails; the three keys above do
    /// not apply) or `chain` (unconstrained minimiser, warm active set, Goldfarb–Idnani,
    /// clarabel, as the three keys above allow). Default `daqp`.
    pub qp_algorithm: QpAlgorithm,
}

keys::deserialize_naming_keys!(KmpcSettings);

impl Default for KmpcSettings {
    /// The defaults of `arkf_kmpc` (the catalogue's `arkf_kmpc_of` and `kf_kmpc` set
    /// `torque_cost` and `estimator` on top of them).
    fn default() -> Self {
        Self {
            horizon_steps: 15,
            feature_weight: cost::FEATURE_WEIGHT,
            terminal_weight: cost::TERMINAL_WEIGHT,
            torque_weight: cost::TORQUE_WEIGHT,
            torque_cost: TorqueCost::Absolute,
            tau_rate_max_nm: cost::TAU_RATE_MAX_NM,
            visibility: cost::VISIBILITY,
            visibility_margin_px: cost::VISIBILITY_MARGIN_PX,
            slack_weight: cost::SLACK_WEIGHT,
            n_lift: crate::koopman::DEFAULT_N_LIFT,
            estimator: EstimatorKind::Arkf,
            kf: KfSettings::default(),
            arkf: ArkfSettings::default(),
            qp_tolerance: 1e-7,
            qp_constraint_generation: true,
            qp_warm_active_set: true,
            qp_dual_active_set: true,
            qp_algorithm: QpAlgorithm::Daqp,
        }
    }
}

impl KmpcSettings {
    /// Checks weights, horizon and limits.
    pub fn validate(&self) -> Result<(), String> {
        let weights = [self.feature_weight, self.terminal_weight, self.slack_weight];
        cost::check_horizon_and_weights(self.horizon_steps, 2, weights)?;
        cost::check_torque_weight(self.torque_weight)
            .map_err(|e| format!("{e} (the QP needs a positive definite Hessian)"))?;
        cost::check_tau_rate(self.tau_rate_max_nm)?;
        cost::check_visibility_margin(self.visibility_margin_px)?;
        range::count("n_lift", self.n_lift, 1, MAX_N_LIFT)?;
        QpSettings::check_tolerance(self.qp_tolerance)?;
        self.estimator.check_mpc()?;
        self.kf.validate().map_err(|e| keys::nested("kf", e))?;
        self.arkf.validate().map_err(|e| keys::nested("arkf", e))
    }
}

/// Largest N_lift of the Koopman model (the fit and every MPC step grow with N_lift²).
pub const MAX_N_LIFT: usize = 1000;

/// The Koopman MPC controller.
pub struct Kmpc {
    settings: KmpcSettings,
    prior: Prior,
    model: Arc<KoopmanModel>,
    feed: JacobianFeed,
    /// τ applied at the previous step.
    tau_prev: DVec,
    tau_max: DVec,
    softened: u64,
    fallbacks: u64,
    /// clarabel with its setup kept between steps.
    solver: QpSolver,
    /// The model's part of the condensed prediction, computed once.
    powers: ModelPowers,
}

impl Kmpc {
    /// Builds it; fails without a torque-controlled arm, without a Koopman model that fits
    /// the arm, or with invalid settings.
    pub fn new(name: &str, settings: KmpcSettings, prior: Prior) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        if !prior.kinematics.is_torque_controlled() {
            return Err(invalid("needs a torque-controlled arm".into()));
        }
        let model = prior
            .koopman
            .clone()
            .ok_or_else(|| invalid("no Koopman model was identified for this scene".into()))?;
        let dof = prior.kinematics.dof();
        if model.state_dim() != 2 * dof || model.input_dim() != dof {
            return Err(invalid(format!(
                "the Koopman model is for {} joints, the arm has {dof}",
                model.input_dim()
            )));
        }
        // The KMPC moves faster than IBVS: its estimator starts from the looser prior p0
        // unless the scene says otherwise (measured in docs/noise.md: `arkf_kmpc` at
        // σ = 1 px converges in 5 of 5 seeds with it, 4 of 5 with the rough model's, which
        // also settles 0.7 s later at σ = 0).
        let (mut kf, mut arkf) = (settings.kf.clone(), settings.arkf.clone());
        kf.robust = kf.robust.with_prior_default(0.0);
        arkf.robust = arkf.robust.with_prior_default(0.0);
        let feed = JacobianFeed::kalman(settings.estimator, &kf, &arkf, &prior);
        let tau_max = prior.kinematics.limits().tau_max_nm.clone();
        let powers = ModelPowers::new(&model, dof, settings.horizon_steps);
        Ok(Self {
            settings,
            powers,
            model,
            feed,
            tau_prev: DVec::zeros(dof),
            tau_max,
            prior,
            softened: 0,
            fallbacks: 0,
            solver: QpSolver::default(),
        })
    }

    /// The held previous torque, within the limits.
    fn safe_torque(&self) -> DVec {
        DVec::from_iterator(
            self.tau_prev.len(),
            self.tau_prev
                .iter()
                .zip(self.tau_max.iter())
                .map(|(t, m)| t.clamp(-m, *m)),
        )
    }
}

/// The parts of the condensed prediction (36)–(37) that depend only on the Koopman model
/// and the horizon, computed once per controller. With E reading q̇ out of the lifted state
/// (rows dof..2·dof of z, the state being [q; q̇] first), the feature map of a step is
/// M = L̂ Ĵc Δt E, so every product M X is (L̂ Ĵc Δt)(E X): only the q̇ rows of the model's
/// powers are kept. Per step only the products with L = L̂ Ĵc Δt remain:
/// - the free response s̄(i) = s0 + L (E Σ_{l≤i} Aˡ) z0, from precomputed dof × N_lift sums
///   (instead of stepping z(l + 1) = A z(l) N times);
/// - block (i, j) of Φ is L D_{i−j} with D_t = Σ_{r<t} E Aʳ B (dof × m), also precomputed;
///   the QP's cost is formed from L and the D_t (see [`ToeplitzFactors`]).
struct ModelPowers {
    /// [D_0 … D_{N−1}] with D_t = Σ_{r<t} E Aʳ B (dof × N·m; D_0 = 0: τ(i) moves s first
    /// at step i + 2).
    input_sums: DMat,
    /// (E Σ_{l≤i} Aˡ)ᵀ (N_lift × dof, so that each of its rows is a contiguous column),
    /// i = 0..N−1.
    free_rows: Vec<DMat>,
}

impl ModelPowers {
    fn new(model: &KoopmanModel, dof: usize, horizon: usize) -> Self {
        let (nz, m) = model.b.shape();
        let mut a_pow_b = model.b.clone(); // Aʳ B
        let mut input_sums = DMat::zeros(dof, horizon * m);
        for t in 1..horizon {
            let previous = input_sums.columns((t - 1) * m, m) + a_pow_b.rows(dof, dof);
            input_sums.columns_mut(t * m, m).copy_from(&previous);
            a_pow_b = &model.a * &a_pow_b;
        }
        let mut e_pow = DMat::from_fn(dof, nz, |r, c| Real::from(u8::from(c == dof + r))); // E Aˡ
        let mut free_rows = Vec::with_capacity(horizon);
        let mut sum = DMat::zeros(dof, nz);
        for _ in 0..horizon {
            sum += &e_pow;
            free_rows.push(sum.transpose());
            e_pow = &e_pow * &model.a;
        }
        Self {
            input_sums,
            free_rows,
        }
    }

    /// The prediction of the visible feature rows from `s0` and the lifted state `z0`,
    /// with `ljc` = L̂ Ĵc Δt of those rows (p × dof).
    fn condense(&self, ljc: &DMat, s0: &DVec, z0: &DVec) -> Prediction {
        let (p, n) = (ljc.nrows(), self.free_rows.len());
        let (dof, m) = (ljc.ncols(), self.input_sums.ncols() / n);
        let mut free = DVec::zeros(n * p);
        let mut qd_sum = vec![0.0; dof];
        for (i, w) in self.free_rows.iter().enumerate() {
            // E Σ_{l≤i} Aˡ z0.
            for (v, column) in qd_sum.iter_mut().zip(w.column_iter()) {
                *v = column.dot(z0);
            }
            for r in 0..p {
                let moved: Real = (0..dof).map(|d| ljc[(r, d)] * qd_sum[d]).sum();
                free[i * p + r] = s0[r] + moved;
            }
        }
        Prediction {
            free,
            phi: Phi::Toeplitz(ToeplitzFactors::new(
                ljc.clone(),
                self.input_sums.clone(),
                m,
            )),
        }
    }
}

impl Controller for Kmpc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let s = self.settings.clone();
        let report = self.feed.update(&self.prior, obs);
        let (l_hat, estimate_error) =
            crate::control::feed::jacobian_in_use(obs, self.feed.estimate());
        let visible = VisibleFeatures::of(&self.prior, obs);
        let mut events = report.events;
        let mut out = if visible.is_empty() {
            let tau = self.safe_torque();
            events.push("no feature visible: holding the previous torque".into());
            self.tau_prev = tau.clone();
            ControlOutput::command(Command::Torque(tau))
        } else {
            let pred = self.predict(obs, &l_hat, &visible);
            let solved = self.solve_qp(&s, &pred, &visible.desired_px, &mut events);
            let tau = self.torque_of(&s, &solved.sol, &mut events);
            self.tau_prev = tau.clone();
            solved.output(tau)
        };
        out.jacobian_used = Some(l_hat);
        out.estimator = report.scalars;
        out.scalars.extend(estimate_error);
        out.events = events;
        out
    }
}

impl Kmpc {
    /// The condensed prediction of the visible features from their measured pixels s0 and
    /// L̂ Ĵc Δt of their rows (M = L̂ Ĵc Δt E), and the lifted state.
    fn predict(&self, obs: &Observation, l_hat: &DMat, visible: &VisibleFeatures) -> Prediction {
        let dof = self.prior.kinematics.dof();
        let jc = self.prior.camera_jacobian(obs.q);
        let jc = DMat::from_column_slice(6, dof, jc.as_slice());
        let ljc = visible.rows_of(l_hat) * &jc * self.prior.dt_secs; // p × dof
        let x: Vec<Real> = obs.q.iter().chain(obs.qd.iter()).copied().collect();
        let z0 = self.model.lift(&x);
        self.powers.condense(&ljc, &visible.measured_px, &z0)
    }

    /// Solves the step's QP; when it is infeasible with visibility rows, solves it again
    /// with visibility softened by a penalised slack (an event says so).
    fn solve_qp(
        &mut self,
        s: &KmpcSettings,
        pred: &Prediction,
        s_des: &DVec,
        events: &mut Vec<String>,
    ) -> StepSolve {
        let (tau_prev, tau_max) = (&self.tau_prev, &self.tau_max);
        let image_size_px = self.prior.image_size_px;
        let qp_of = |slack_weight: Option<Real>| {
            let built = build_qp(
                s,
                pred,
                s_des,
                tau_prev,
                tau_max,
                image_size_px,
                slack_weight,
            );
            super::qp::record(&built.0, || {
                let column = |v: &DVec| DMat::from_column_slice(v.len(), 1, v.as_slice());
                let scalars = [
                    s.horizon_steps as Real,
                    s.feature_weight,
                    s.terminal_weight,
                    s.torque_weight,
                    Real::from(u8::from(s.torque_cost == TorqueCost::Increment)),
                    s.tau_rate_max_nm,
                    Real::from(u8::from(s.visibility)),
                    s.visibility_margin_px,
                    image_size_px.0 as Real,
                    image_size_px.1 as Real,
                    slack_weight.unwrap_or(Real::NAN),
                ];
                let Phi::Toeplitz(factors) = &pred.phi else {
                    unreachable!("the KMPC's Φ is Toeplitz")
                };
                vec![
                    ("left", factors.left.clone()),
                    ("right", factors.right.clone()),
                    ("free", column(&pred.free)),
                    ("s_des", column(s_des)),
                    ("tau_prev", column(tau_prev)),
                    ("tau_max", column(tau_max)),
                    ("settings", DMat::from_row_slice(1, scalars.len(), &scalars)),
                ]
            });
            built
        };
        let (qp, vis_rows) = qp_of(None);
        let settings = QpSettings {
            tolerance: s.qp_tolerance,
            constraint_generation: s.qp_constraint_generation,
            warm_active_set: s.qp_warm_active_set,
            dual_active_set: s.qp_dual_active_set,
            algorithm: s.qp_algorithm,
            ..QpSettings::default()
        };
        let sol = self.solver.solve(&qp, &settings);
        let mut solved = StepSolve {
            time_us: sol.time_us,
            iterations: sol.iterations,
            solves: sol.solves,
            sol,
            vis_rows,
            softened: false,
        };
        if solved.sol.status == QpStatus::Infeasible && vis_rows > 0 {
            let (soft, _) = qp_of(Some(s.slack_weight));
            let sol = self.solver.solve(&soft, &settings);
            solved.time_us += sol.time_us;
            solved.iterations += sol.iterations;
            solved.solves += sol.solves;
            solved.sol = sol;
            solved.softened = true;
            self.softened += 1;
            events.push(format!(
                "QP infeasible with {vis_rows} visibility rows: visibility softened with a penalised slack ({} so far)",
                self.softened
            ));
        }
        solved
    }

    /// The torque of the solution (exact in the QP; clipped only against round-off at the
    /// 1e-7 level), or the held torque when the solve failed (an event says so).
    fn torque_of(&mut self, s: &KmpcSettings, sol: &QpSolution, events: &mut Vec<String>) -> DVec {
        let m = self.prior.kinematics.dof();
        if sol.status.usable() && sol.x.iter().all(|v| v.is_finite()) {
            let raw = sol.x.rows(0, m).into_owned();
            DVec::from_iterator(
                m,
                (0..m).map(|j| {
                    let rate = s.tau_rate_max_nm;
                    raw[j]
                        .clamp(self.tau_prev[j] - rate, self.tau_prev[j] + rate)
                        .clamp(-self.tau_max[j], self.tau_max[j])
                }),
            )
        } else {
            self.fallbacks += 1;
            events.push(format!(
                "QP {}: holding the previous torque ({} fallbacks so far)",
                sol.status.name(),
                self.fallbacks
            ));
            self.safe_torque()
        }
    }
}

/// A step's QP solve: the solution and what it took (over both solves when softened).
struct StepSolve {
    sol: QpSolution,
    /// Visibility rows of the QP.
    vis_rows: usize,
    time_us: Real,
    iterations: u32,
    solves: u32,
    /// Whether visibility was softened.
    softened: bool,
}

impl StepSolve {
    /// The output applying `tau`, with the solver's statistics and scalars.
    fn output(&self, tau: DVec) -> ControlOutput {
        let sol = &self.sol;
        let mut out = ControlOutput::command(Command::Torque(tau));
        out.solver = Some(SolverStats {
            status: if self.softened {
                format!("{} (softened)", sol.status.name())
            } else {
                sol.status.name()
            },
            iterations: self.iterations,
            time_us: self.time_us,
            active_constraints: sol.active,
        });
        out.scalars
            .push(("visibility_rows".into(), self.vis_rows as Real));
        out.scalars.push(("qp_solves".into(), self.solves as Real));
        out.scalars.push((
            "qp_method".into(),
            match sol.method {
                QpMethod::Unconstrained => 0.0,
                QpMethod::WarmActiveSet => 1.0,
                QpMethod::Clarabel => 2.0,
                QpMethod::DualActiveSet => 3.0,
                QpMethod::Daqp => 4.0,
            },
        ));
        if self.softened {
            if let Some(eps) = sol.x.as_slice().last() {
                out.scalars.push(("visibility_slack_px".into(), *eps));
            }
        }
        out
    }
}

/// The KMPC's QP rebuilt from what [`super::qp::record_qps`] recorded of it (the inputs of
/// [`super::qp::RecordedQp`]) by the function that built it, so the same QP to the last
/// bit: for test data. Panics when an input is missing.
pub fn rebuild_recorded_qp(inputs: &[(&str, DMat)]) -> DenseQp {
    let input = |name: &str| {
        inputs
            .iter()
            .find(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("the recording has no `{name}`"))
            .1
            .clone()
    };
    let column = |name: &str| DVec::from_column_slice(input(name).as_slice());
    let row = input("settings");
    let v = row.as_slice();
    let s = KmpcSettings {
        horizon_steps: v[0] as usize,
        feature_weight: v[1],
        terminal_weight: v[2],
        torque_weight: v[3],
        torque_cost: if v[4] == 1.0 {
            TorqueCost::Increment
        } else {
            TorqueCost::Absolute
        },
        tau_rate_max_nm: v[5],
        visibility: v[6] == 1.0,
        visibility_margin_px: v[7],
        ..KmpcSettings::default()
    };
    let tau_prev = column("tau_prev");
    let pred = Prediction {
        free: column("free"),
        phi: Phi::Toeplitz(ToeplitzFactors::new(
            input("left"),
            input("right"),
            tau_prev.len(),
        )),
    };
    let image_size_px = (v[8] as u32, v[9] as u32);
    let slack_weight = (!v[10].is_nan()).then_some(v[10]);
    let (qp, _) = build_qp(
        &s,
        &pred,
        &column("s_des"),
        &tau_prev,
        &column("tau_max"),
        image_size_px,
        slack_weight,
    );
    qp
}

/// The condensed QP of these settings (see [`tracking::build_qp`]).
fn build_qp(
    s: &KmpcSettings,
    pred: &Prediction,
    s_des: &DVec,
    tau_prev: &DVec,
    tau_max: &DVec,
    image_size_px: (u32, u32),
    slack_weight: Option<Real>,
) -> (DenseQp, usize) {
    tracking::build_qp(
        &TrackingCost {
            horizon: s.horizon_steps,
            feature_weight: s.feature_weight,
            terminal_weight: s.terminal_weight,
            input_weight: s.torque_weight,
            input_cost: s.torque_cost,
        },
        pred,
        s_des,
        &InputBounds {
            max: tau_max.clone(),
            rate: Some(s.tau_rate_max_nm),
            prev: tau_prev.clone(),
        },
        &VisibilityBounds {
            enabled: s.visibility,
            margin_px: s.visibility_margin_px,
            image_size_px,
        },
        slack_weight,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::koopman::{Basis, FitReport, Provenance};
    use rand::{Rng, SeedableRng};

    fn linear_model(seed: u64) -> KoopmanModel {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let a = DMat::from_fn(4, 4, |i, j| {
            (if i == j { 0.95 } else { 0.0 }) + rng.random_range(-0.05..0.05)
        });
        let b = DMat::from_fn(4, 2, |_, _| rng.random_range(-0.2..0.2));
        KoopmanModel {
            basis: Basis::StateOnly { state_dim: 4 },
            a,
            b,
            provenance: Provenance {
                scene: "test".into(),
                robot_kind: crate::robot::RobotKind::Planar2r.as_str().into(),
                dof: 2,
                dt_secs: 0.01,
                substeps: 1,
                seed,
                basis_seed: seed,
                trajectories: 0,
                snapshots: 0,
                input_std_nm: 0.0,
                state_range: 0.0,
                fit: FitReport {
                    regressors: 6,
                    rank: 6,
                    rank_tolerance: 0.0,
                    condition_number: 1.0,
                    residual_rms_state: 0.0,
                    residual_relative_state: 0.0,
                    spectral_radius: 1.0,
                },
                servoscope_version: "test".into(),
            },
        }
    }

    /// Features predicted by stepping the model forward (no condensing).
    fn simulate(model: &KoopmanModel, m_rows: &DMat, s0: &DVec, z0: &DVec, u: &DVec) -> Vec<DVec> {
        let (mut s, mut z) = (s0.clone(), z0.clone());
        let mut out = Vec::new();
        for i in 0..u.len() / 2 {
            let tau = u.rows(2 * i, 2).into_owned();
            s = &s + m_rows * &z;
            z = &model.a * &z + &model.b * tau;
            out.push(s.clone());
        }
        out
    }

    /// The model's powers for the 2-joint test model (`m_rows` reads q̇: columns 2..4).
    fn powers(model: &KoopmanModel, m_rows: &DMat, horizon: usize) -> ModelPowers {
        assert!(m_rows.columns(0, 2).iter().all(|v| *v == 0.0));
        ModelPowers::new(model, 2, horizon)
    }

    /// L̂ Ĵc Δt of the test's feature map M = L̂ Ĵc Δt E.
    fn ljc(m_rows: &DMat) -> DMat {
        m_rows.columns(2, 2).into_owned()
    }

    fn setup() -> (KoopmanModel, DMat, DVec, DVec, DVec) {
        let model = linear_model(1);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let m_rows = DMat::from_fn(8, 4, |_, c| {
            if c >= 2 {
                rng.random_range(-30.0..30.0)
            } else {
                0.0
            }
        });
        let s0 = DVec::from_fn(8, |_, _| rng.random_range(300.0..700.0));
        let z0 = DVec::from_fn(4, |_, _| rng.random_range(-1.0..1.0));
        let s_des = DVec::from_fn(8, |_, _| rng.random_range(300.0..700.0));
        (model, m_rows, s0, z0, s_des)
    }

    #[test]
    fn condensed_prediction_equals_stepping_the_model() {
        let (model, m_rows, s0, z0, _) = setup();
        let n = 15;
        let pred = powers(&model, &m_rows, n).condense(&ljc(&m_rows), &s0, &z0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let u = DVec::from_fn(2 * n, |_, _| rng.random_range(-5.0..5.0));
        let condensed = &pred.free + pred.phi.apply(&u);
        for (i, s) in simulate(&model, &m_rows, &s0, &z0, &u).iter().enumerate() {
            let c = condensed.rows(8 * i, 8);
            assert!((c - s).amax() < 1e-9, "step {i}");
        }
    }

    /// The cost J(U) evaluated by simulation, for a brute-force LQ solution.
    #[allow(clippy::too_many_arguments)]
    fn cost(
        s: &KmpcSettings,
        model: &KoopmanModel,
        m_rows: &DMat,
        s0: &DVec,
        z0: &DVec,
        s_des: &DVec,
        tau_prev: &DVec,
        u: &DVec,
    ) -> Real {
        let n = s.horizon_steps;
        let mut j = 0.0;
        for (i, si) in simulate(model, m_rows, s0, z0, u).iter().enumerate() {
            let w = if i + 1 == n {
                s.terminal_weight
            } else {
                s.feature_weight
            };
            j += w * (si - s_des).norm_squared();
        }
        for i in 0..n {
            let tau = u.rows(2 * i, 2).into_owned();
            j += s.torque_weight
                * match s.torque_cost {
                    TorqueCost::Absolute => tau.norm_squared(),
                    TorqueCost::Increment => {
                        let prev = if i == 0 {
                            tau_prev.clone()
                        } else {
                            u.rows(2 * (i - 1), 2).into_owned()
                        };
                        (tau - prev).norm_squared()
                    }
                };
        }
        j
    }

    #[test]
    fn without_active_constraints_the_first_move_is_the_lq_solution() {
        let (model, m_rows, s0, z0, s_des) = setup();
        for torque_cost in [TorqueCost::Absolute, TorqueCost::Increment] {
            let s = KmpcSettings {
                visibility: false,
                torque_cost,
                tau_rate_max_nm: 1e6,
                ..KmpcSettings::default()
            };
            let n = s.horizon_steps;
            let tau_prev = DVec::from_vec(vec![0.3, -0.2]);
            let tau_max = DVec::from_element(2, 1e6);
            let pred = powers(&model, &m_rows, n).condense(&ljc(&m_rows), &s0, &z0);
            let (qp, vis) = build_qp(&s, &pred, &s_des, &tau_prev, &tau_max, (1024, 1024), None);
            assert_eq!(vis, 0);
            let sol = crate::control::mpc::qp::solve(&qp, &QpSettings::default());
            assert!(sol.status.usable(), "{:?}", sol.status);
            // The LQ solution from the simulated cost: J is quadratic, so its Hessian and
            // gradient follow exactly from values at 0, e_i and e_i + e_j.
            let dim = 2 * n;
            let j = |u: &DVec| cost(&s, &model, &m_rows, &s0, &z0, &s_des, &tau_prev, u);
            let zero = DVec::zeros(dim);
            let e = |i: usize| {
                let mut v = DVec::zeros(dim);
                v[i] = 1.0;
                v
            };
            let j0 = j(&zero);
            let ji: Vec<Real> = (0..dim).map(|i| j(&e(i))).collect();
            let h = DMat::from_fn(dim, dim, |a, b| j(&(e(a) + e(b))) - ji[a] - ji[b] + j0);
            let grad = DVec::from_fn(dim, |a, _| ji[a] - j0 - 0.5 * h[(a, a)]);
            let lq = -h
                .clone()
                .cholesky()
                .expect("positive definite")
                .solve(&grad);
            let first = sol.x.rows(0, 2);
            let scale = lq.rows(0, 2).amax().max(1.0);
            assert!(
                (first - lq.rows(0, 2)).amax() < 1e-4 * scale,
                "{torque_cost:?}: QP {first} vs LQ {}",
                lq.rows(0, 2)
            );
        }
    }

    #[test]
    fn the_bounds_hold_and_an_infeasible_visibility_row_is_reported() {
        let (model, m_rows, s0, z0, s_des) = setup();
        // (This random prediction drifts out of the image whatever the torques: no
        // visibility rows for the bound check.)
        let s = KmpcSettings {
            visibility: false,
            ..KmpcSettings::default()
        };
        let tau_prev = DVec::from_vec(vec![9.8, -9.9]);
        let tau_max = DVec::from_element(2, 10.0);
        let pred = powers(&model, &m_rows, s.horizon_steps).condense(&ljc(&m_rows), &s0, &z0);
        let (qp, _) = build_qp(&s, &pred, &s_des, &tau_prev, &tau_max, (1024, 1024), None);
        let sol = crate::control::mpc::qp::solve(&qp, &QpSettings::default());
        assert!(sol.status.usable());
        for i in 0..s.horizon_steps {
            for j in 0..2 {
                let t = sol.x[2 * i + j];
                let prev = if i == 0 {
                    tau_prev[j]
                } else {
                    sol.x[2 * (i - 1) + j]
                };
                assert!(t.abs() <= 10.0 + 1e-6 && (t - prev).abs() <= 0.5 + 1e-6);
            }
        }
        // A margin the current features already violate: no torque can help at step 1.
        let tight = KmpcSettings {
            visibility: true,
            visibility_margin_px: 450.0,
            ..KmpcSettings::default()
        };
        let tight_qp = |slack| {
            build_qp(
                &tight,
                &pred,
                &s_des,
                &tau_prev,
                &tau_max,
                (1024, 1024),
                slack,
            )
        };
        let (qp, vis) = tight_qp(None);
        assert!(vis > 0);
        assert_eq!(
            crate::control::mpc::qp::solve(&qp, &QpSettings::default()).status,
            QpStatus::Infeasible
        );
        let (soft, _) = tight_qp(Some(1e4));
        let sol = crate::control::mpc::qp::solve(&soft, &QpSettings::default());
        assert!(sol.status.usable(), "{:?}", sol.status);
        assert!(
            *sol.x.as_slice().last().unwrap() > 0.0,
            "the slack takes the violation"
        );
    }
}
