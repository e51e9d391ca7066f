//! Dense convex QPs min ½ xᵀHx + fᵀx s.t. A x ≤ b, solved by clarabel (interior point). The
//! condensed MPC problems here are small (tens of variables) and dense; the conversion to
//! clarabel's CSC form keeps only non-zeros, so the sparse bound rows stay cheap.
//!
//! Constraint generation (on by default, exact): first the unconstrained minimiser −H⁻¹f
//! (Cholesky); if it satisfies every row it is the solution (a convex QP's unconstrained
//! minimiser that is feasible is optimal) and clarabel is not called. Otherwise clarabel
//! solves the QP with the eager rows and those of the lazy rows ([`DenseQp::lazy_rows`], the
//! dense visibility rows) violated so far, and the rows its solution violates are added
//! until none is: the last solution satisfies every row and is optimal for a relaxation, so
//! it is optimal for the full QP. `constraint_generation = false` gives clarabel every row
//! every time.
//!
//! Warm active set (on by default, exact): an MPC's active constraints change little from
//! one step to the next. When the rows carry [`RowKey`]s, the solver first tries the
//! previous solution's active set, as it is and shifted by one step: it solves the
//! equality-constrained QP on those rows (Cholesky of H and of the Schur complement) and
//! accepts the point only if it satisfies the KKT conditions of the whole QP — every row
//! feasible and every multiplier ≥ 0, which for a convex QP proves optimality. Otherwise
//! clarabel solves it. `warm_active_set = false` turns this off.
//!
//! Dual active set (on by default, exact): when neither shortcut gives the solution and H is
//! positive definite, Goldfarb–Idnani's dual method ([`super::dual_active_set`]) solves the
//! whole QP (tens of microseconds here, against ~1 ms for an interior-point solve). Its
//! solution satisfies every row to the tolerance and is optimal for the rows it made
//! active; if it reports the rows infeasible, dependent or runs out of iterations, clarabel
//! solves the QP as before (and reports infeasibility itself). `dual_active_set = false`
//! turns this off.
//!
//! All of the above is the [`QpAlgorithm::Chain`]. [`QpAlgorithm::Daqp`] instead solves every
//! QP with the DAQP-class dual active-set solver of [`super::daqp`] (least-distance form,
//! recursive LDLᵀ updates), warm-started from the previous solve's working set shifted by
//! one horizon stage (through the [`RowKey`]s); it reports infeasibility itself, and
//! clarabel solves the QP only when it ends any other way (iteration limit, H not positive
//! definite, non-finite data, numerical trouble).

use super::daqp::{Daqp, DaqpSettings, DaqpStatus};
use crate::math::{DMat, DVec, Real};
use crate::settings::range;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use std::time::Instant;

/// A dense QP with inequality rows.
#[derive(Debug, Clone)]
pub struct DenseQp {
    /// H, symmetric positive semidefinite (n × n).
    pub hessian: DMat,
    /// f (n).
    pub gradient: DVec,
    /// A (rows × n).
    pub a: DMat,
    /// b (rows).
    pub b: DVec,
    /// Rows that constraint generation may leave out until a solution violates them (dense
    /// rows that are rarely active); the others always go to clarabel.
    pub lazy_rows: std::ops::Range<usize>,
    /// What each row means (empty: unknown), for the warm active set.
    pub keys: Vec<RowKey>,
}

/// The meaning of a constraint row, stable from one MPC step to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowKey {
    /// Row family (e.g. input bound, rate bound, visibility, slack).
    pub family: u8,
    /// Horizon step the row constrains.
    pub step: u32,
    /// Input or output index within the step.
    pub index: u32,
    /// Upper (true) or lower (false) side.
    pub upper: bool,
}

/// How a solution was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpMethod {
    /// The unconstrained minimiser was feasible.
    Unconstrained,
    /// The previous step's active set passed the KKT check.
    WarmActiveSet,
    /// clarabel.
    Clarabel,
    /// Goldfarb–Idnani's dual active-set method.
    DualActiveSet,
    /// The DAQP-class dual active-set solver ([`QpAlgorithm::Daqp`]).
    Daqp,
}

/// Which algorithm solves the QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QpAlgorithm {
    /// The unconstrained minimiser, the warm active set, Goldfarb–Idnani and clarabel, each
    /// as its setting allows (module docs).
    Chain,
    /// The DAQP-class dual active set ([`super::daqp`]), warm-started; clarabel when it
    /// neither solves the QP nor proves it infeasible.
    Daqp,
}

/// How a solve ended.
#[derive(Debug, Clone, PartialEq)]
pub enum QpStatus {
    /// Solved to tolerance.
    Solved,
    /// Solved to reduced accuracy.
    AlmostSolved,
    /// The constraints admit no point.
    Infeasible,
    /// Anything else (iteration limit, numerical error, bad data).
    Failed(String),
}

impl QpStatus {
    /// The status name for the recording (`solved`, `almost_solved`, `infeasible`, ...).
    pub fn name(&self) -> String {
        match self {
            QpStatus::Solved => "solved".into(),
            QpStatus::AlmostSolved => "almost_solved".into(),
            QpStatus::Infeasible => "infeasible".into(),
            QpStatus::Failed(why) => format!("failed: {why}"),
        }
    }

    /// True when the solution can be used.
    pub fn usable(&self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }
}

/// A solve's outcome.
#[derive(Debug, Clone)]
pub struct QpSolution {
    /// The minimiser (meaningful only when the status is usable).
    pub x: DVec,
    /// How it ended.
    pub status: QpStatus,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Wall time of setup and solve, microseconds.
    pub time_us: Real,
    /// Inequality rows active at the solution.
    pub active: u32,
    /// clarabel solves (0 when the unconstrained minimiser or the warm active set gave it).
    pub solves: u32,
    /// How the solution was found.
    pub method: QpMethod,
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSettings {
    /// Absolute and relative gap and feasibility tolerance. Default 1e-7.
    pub tolerance: Real,
    /// Iteration limit. Default 100.
    pub max_iter: u32,
    /// Clarabel's iterative refinement of each KKT solve. Default off: on a 30-variable,
    /// 120-row QP of this kind the solutions agree within 1e-6 and a solve takes 837 µs
    /// instead of 1083 µs (debug build, this machine).
    pub iterative_refinement: bool,
    /// Exact constraint generation (module docs). Default on.
    pub constraint_generation: bool,
    /// Exact warm active set from the previous solve (module docs). Default on.
    pub warm_active_set: bool,
    /// Goldfarb–Idnani's dual active-set method before clarabel (module docs). Default on.
    pub dual_active_set: bool,
    /// The algorithm. Default [`QpAlgorithm::Chain`] (the settings above apply to it only,
    /// except `tolerance`, `max_iter` and `iterative_refinement`, which clarabel uses in
    /// both).
    pub algorithm: QpAlgorithm,
    /// Settings of [`QpAlgorithm::Daqp`]. Defaults: see [`DaqpSettings`].
    pub daqp: DaqpSettings,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-7,
            max_iter: 100,
            iterative_refinement: false,
            constraint_generation: true,
            warm_active_set: true,
            dual_active_set: true,
            algorithm: QpAlgorithm::Chain,
            daqp: DaqpSettings::default(),
        }
    }
}

impl QpSettings {
    /// Checks a scene's `qp_tolerance` key: the range every QP tolerance lies in.
    pub(crate) fn check_tolerance(tolerance: Real) -> Result<(), String> {
        range::within(
            "qp_tolerance",
            tolerance,
            range::MIN_TOLERANCE,
            range::MAX_TOLERANCE,
        )?;
        Ok(())
    }
}

/// Dense → CSC; with `upper` only the upper triangle (clarabel's P).
fn csc(m: &DMat, upper: bool) -> CscMatrix<Real> {
    let (rows, cols) = m.shape();
    let mut colptr = Vec::with_capacity(cols + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..cols {
        let last = if upper { (j + 1).min(rows) } else { rows };
        for i in 0..last {
            let v = m[(i, j)];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// The clarabel settings of `settings`.
fn solver_settings(settings: &QpSettings) -> Option<clarabel::solver::DefaultSettings<Real>> {
    let tol = settings.tolerance;
    DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(settings.max_iter)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .presolve_enable(false)
        .iterative_refinement_enable(settings.iterative_refinement)
        .build()
        .ok()
}

/// Dense upper triangle with every entry structural (so the pattern never changes).
fn csc_upper_full(m: &DMat) -> CscMatrix<Real> {
    let n = m.ncols();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(n * (n + 1) / 2);
    let mut nzval = Vec::with_capacity(n * (n + 1) / 2);
    colptr.push(0);
    for j in 0..n {
        for i in 0..=j {
            rowval.push(i);
            nzval.push(m[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(n, n, colptr, rowval, nzval)
}

/// Solves a sequence of QPs, reusing clarabel's setup (scaling, KKT structure) while the
/// sparsity pattern of A and the sizes stay the same, and updating the data in place.
#[derive(Default)]
pub struct QpSolver {
    cached: Option<(DefaultSolver<Real>, Vec<usize>, Vec<usize>)>,
    /// Solves that reused the setup.
    pub reused: u64,
    /// Keys of the rows active at the previous solution.
    active_keys: Vec<RowKey>,
    /// The DAQP-class solver and its workspace.
    daqp: Daqp,
    /// Keys of its working set at the previous solution.
    daqp_keys: Vec<RowKey>,
    /// Its warm start for the current QP (row indices).
    daqp_warm: Vec<usize>,
    /// The previous keys, encoded and sorted.
    daqp_codes: Vec<u64>,
}

/// Rows violated by `x` beyond the feasibility tolerance.
fn violated(qp: &DenseQp, x: &DVec, rows: std::ops::Range<usize>, tol: Real) -> Vec<usize> {
    // Aᵀ once: a row of the column-major A is strided, a column of Aᵀ is not (and the dot
    // product is the same).
    let at = qp.a.transpose();
    rows.filter(|&r| at.column(r).dot(x) > qp.b[r] + tol * (1.0 + qp.b[r].abs()))
        .collect()
}

/// The QP with only the listed rows.
fn with_rows(qp: &DenseQp, rows: &[usize]) -> DenseQp {
    DenseQp {
        hessian: qp.hessian.clone(),
        gradient: qp.gradient.clone(),
        a: DMat::from_fn(rows.len(), qp.a.ncols(), |r, c| qp.a[(rows[r], c)]),
        b: DVec::from_iterator(rows.len(), rows.iter().map(|&r| qp.b[r])),
        lazy_rows: 0..0,
        keys: Vec::new(),
    }
}

/// H⁻¹ a_rᵀ for the rows of a QP, each solved once, when first needed: the warm active
/// set's rounds and shifts reuse them instead of solving with H for every working set. (A
/// column solved alone is the same to the last bit as in a solve of several columns.)
struct RowSolves<'a> {
    qp: &'a DenseQp,
    chol: &'a nalgebra::Cholesky<Real, nalgebra::Dyn>,
    solved: Vec<Option<DVec>>,
}

impl<'a> RowSolves<'a> {
    fn new(qp: &'a DenseQp, chol: &'a nalgebra::Cholesky<Real, nalgebra::Dyn>) -> Self {
        Self {
            qp,
            chol,
            solved: vec![None; qp.b.len()],
        }
    }

    /// H⁻¹ a_rᵀ.
    fn get(&mut self, r: usize) -> &DVec {
        let (qp, chol) = (self.qp, self.chol);
        self.solved[r].get_or_insert_with(|| chol.solve(&qp.a.row(r).transpose()))
    }
}

/// Active-set rounds from a warm start: solve the QP with the rows `w` as equalities; drop
/// rows with negative multipliers, add the rows the point violates; stop at a point that
/// satisfies the KKT conditions of the whole QP (every row feasible, every multiplier
/// ≥ 0: optimal for a convex QP), or give up after `rounds` (or on dependent rows).
fn warm_active_set_rounds(
    qp: &DenseQp,
    rows: &mut RowSolves,
    x_free: &DVec,
    mut w: Vec<usize>,
    tol: Real,
    max_rounds: usize,
) -> Option<DVec> {
    let n = x_free.len();
    for _ in 0..max_rounds {
        let (x, lambda) = if w.is_empty() {
            (x_free.clone(), DVec::zeros(0))
        } else {
            let a_w = DMat::from_fn(w.len(), n, |r, c| qp.a[(w[r], c)]);
            // H⁻¹ A_Wᵀ, column by column from the cache.
            let mut z = DMat::zeros(n, w.len());
            for (k, &r) in w.iter().enumerate() {
                z.set_column(k, rows.get(r));
            }
            let schur = &a_w * &z;
            let rhs = &a_w * x_free - DVec::from_iterator(w.len(), w.iter().map(|&r| qp.b[r]));
            let lambda = schur.cholesky()?.solve(&rhs);
            (x_free - z * &lambda, lambda)
        };
        if lambda.iter().any(|l| !l.is_finite()) {
            return None;
        }
        let scale = 1.0 + lambda.amax();
        let negative: Vec<usize> = (0..w.len())
            .filter(|&k| lambda[k] < -1e-9 * scale)
            .collect();
        let bad = violated(qp, &x, 0..qp.b.len(), tol);
        if negative.is_empty() && bad.is_empty() {
            return Some(x);
        }
        let keep: Vec<usize> = (0..w.len())
            .filter(|k| !negative.contains(k))
            .map(|k| w[k])
            .collect();
        w = keep;
        w.extend(
            bad.into_iter()
                .filter(|r| !w.contains(r))
                .collect::<Vec<_>>(),
        );
    }
    None
}

impl QpSolver {
    /// Solves `qp` (warm active set and constraint generation unless the settings turn
    /// them off).
    pub fn solve(&mut self, qp: &DenseQp, settings: &QpSettings) -> QpSolution {
        if settings.algorithm == QpAlgorithm::Daqp {
            return self.solve_daqp(qp, settings);
        }
        let out = self.solve_uncached(qp, settings);
        if out.status.usable() && !qp.keys.is_empty() {
            let slack = &qp.b - &qp.a * &out.x;
            self.active_keys = (0..qp.b.len())
                .filter(|&r| slack[r] <= 1e-6 * (1.0 + qp.b[r].abs()))
                .map(|r| qp.keys[r])
                .collect();
        } else {
            self.active_keys.clear();
        }
        out
    }

    /// [`QpAlgorithm::Daqp`]: the dual active set from the previous working set shifted one
    /// stage earlier; clarabel when it neither solves the QP nor proves it infeasible.
    fn solve_daqp(&mut self, qp: &DenseQp, settings: &QpSettings) -> QpSolution {
        let started = Instant::now();
        self.shifted_working_set(qp);
        let status = self.daqp.solve(
            &qp.hessian,
            &qp.gradient,
            &qp.a,
            &qp.b,
            &self.daqp_warm,
            &settings.daqp,
        );
        self.daqp_keys.clear();
        let n = qp.gradient.len();
        let iterations = self.daqp.iterations();
        let (x, status, active) = match status {
            DaqpStatus::Solved => {
                if qp.keys.len() == qp.b.len() {
                    let keys = self.daqp.active_rows().iter().map(|&r| qp.keys[r]);
                    self.daqp_keys.extend(keys);
                }
                let active = self
                    .daqp
                    .slacks()
                    .iter()
                    .zip(qp.b.iter())
                    .filter(|(s, b)| **s <= 1e-6 * (1.0 + b.abs()))
                    .count() as u32;
                let x = DVec::from_column_slice(self.daqp.x());
                (x, QpStatus::Solved, active)
            }
            DaqpStatus::Infeasible => (DVec::zeros(n), QpStatus::Infeasible, 0),
            _ => {
                let mut out = self.solve_all_rows(qp, settings);
                out.time_us = started.elapsed().as_secs_f64() * 1e6;
                return out;
            }
        };
        QpSolution {
            x,
            status,
            iterations,
            time_us: started.elapsed().as_secs_f64() * 1e6,
            active,
            solves: 0,
            method: QpMethod::Daqp,
        }
    }

    /// The rows of `qp` whose keys were in the previous working set one stage later (the
    /// receding horizon moves each constraint one step earlier), into `daqp_warm`.
    fn shifted_working_set(&mut self, qp: &DenseQp) {
        self.daqp_warm.clear();
        if qp.keys.len() != qp.b.len() || self.daqp_keys.is_empty() {
            return;
        }
        let code = |k: &RowKey, shift: u32| {
            (u64::from(k.family) << 56)
                | (u64::from(k.step + shift) << 32)
                | (u64::from(k.index) << 1)
                | u64::from(k.upper)
        };
        self.daqp_codes.clear();
        self.daqp_codes
            .extend(self.daqp_keys.iter().map(|k| code(k, 0)));
        self.daqp_codes.sort_unstable();
        for (r, k) in qp.keys.iter().enumerate() {
            if self.daqp_codes.binary_search(&code(k, 1)).is_ok() {
                self.daqp_warm.push(r);
            }
        }
    }

    /// The warm active set: the previous active rows as they are, then shifted one step
    /// earlier (the receding horizon).
    fn warm_start(
        &self,
        qp: &DenseQp,
        chol: &nalgebra::Cholesky<Real, nalgebra::Dyn>,
        x_free: &DVec,
        tol: Real,
    ) -> Option<DVec> {
        if self.active_keys.is_empty() || qp.keys.len() != qp.b.len() {
            return None;
        }
        let mut rows = RowSolves::new(qp, chol);
        // Shifted first: the receding horizon moves each constraint one step earlier.
        for shift in [1, 0] {
            let w: Vec<usize> = (0..qp.keys.len())
                .filter(|&r| {
                    let k = qp.keys[r];
                    self.active_keys.iter().any(|a| {
                        a.family == k.family
                            && a.index == k.index
                            && a.upper == k.upper
                            && a.step == k.step + shift
                    })
                })
                .collect();
            if w.is_empty() {
                continue;
            }
            if let Some(x) = warm_active_set_rounds(qp, &mut rows, x_free, w, tol, 8) {
                return Some(x);
            }
        }
        None
    }

    fn solve_uncached(&mut self, qp: &DenseQp, settings: &QpSettings) -> QpSolution {
        let started = Instant::now();
        let finite = qp
            .hessian
            .iter()
            .chain(qp.gradient.iter())
            .chain(qp.a.iter())
            .chain(qp.b.iter())
            .all(|v| v.is_finite());
        let generate = settings.constraint_generation;
        if !finite || !(generate || settings.warm_active_set) {
            return self.solve_all_rows(qp, settings);
        }
        let tol = settings.tolerance;
        let all = 0..qp.b.len();
        let mut lazy_in: Vec<usize> = Vec::new();
        if let Some(chol) = qp.hessian.clone().cholesky() {
            let x = chol.solve(&(-&qp.gradient));
            let bad = violated(qp, &x, all.clone(), tol);
            if generate && bad.is_empty() {
                return QpSolution {
                    x,
                    status: QpStatus::Solved,
                    iterations: 0,
                    time_us: started.elapsed().as_secs_f64() * 1e6,
                    active: 0,
                    solves: 0,
                    method: QpMethod::Unconstrained,
                };
            }
            if settings.warm_active_set {
                if let Some(x) = self.warm_start(qp, &chol, &x, tol) {
                    let mut out = finish(qp, &x, QpStatus::Solved, 0, started);
                    out.method = QpMethod::WarmActiveSet;
                    return out;
                }
            }
            if settings.dual_active_set {
                let limit = 10 * (qp.b.len() as u32 + 10);
                if let Ok(sol) = super::dual_active_set::solve(
                    &qp.hessian,
                    &qp.gradient,
                    &qp.a,
                    &qp.b,
                    tol,
                    limit,
                ) {
                    let mut out = finish(qp, &sol.x, QpStatus::Solved, sol.iterations, started);
                    out.method = QpMethod::DualActiveSet;
                    return out;
                }
            }
            lazy_in.extend(bad.into_iter().filter(|r| qp.lazy_rows.contains(r)));
        }
        if !generate {
            let mut out = self.solve_all_rows(qp, settings);
            out.time_us = started.elapsed().as_secs_f64() * 1e6;
            return out;
        }
        let eager: Vec<usize> = all.filter(|r| !qp.lazy_rows.contains(r)).collect();
        let (mut iterations, mut solves) = (0, 0);
        // Each round adds at least one row, so it ends; the cap only bounds the work.
        for _ in 0..qp.lazy_rows.len().min(30) + 1 {
            let mut rows = eager.clone();
            rows.extend(&lazy_in);
            rows.sort_unstable();
            let mut sol = self.solve_all_rows(&with_rows(qp, &rows), settings);
            iterations += sol.iterations;
            solves += 1;
            if !sol.status.usable() {
                sol.iterations = iterations;
                sol.solves = solves;
                sol.time_us = started.elapsed().as_secs_f64() * 1e6;
                return sol;
            }
            let missing: Vec<usize> = violated(qp, &sol.x, qp.lazy_rows.clone(), tol)
                .into_iter()
                .filter(|r| !lazy_in.contains(r))
                .collect();
            if missing.is_empty() {
                let mut out = finish(qp, &sol.x, sol.status, iterations, started);
                out.solves = solves;
                return out;
            }
            lazy_in.extend(missing);
        }
        let mut out = self.solve_all_rows(qp, settings);
        out.iterations += iterations;
        out.solves += solves;
        out.time_us = started.elapsed().as_secs_f64() * 1e6;
        out
    }

    /// Solves `qp` with every row in one clarabel call.
    fn solve_all_rows(&mut self, qp: &DenseQp, settings: &QpSettings) -> QpSolution {
        let started = Instant::now();
        let n = qp.gradient.len();
        let fail = |why: String| QpSolution {
            x: DVec::zeros(n),
            status: QpStatus::Failed(why),
            iterations: 0,
            time_us: started.elapsed().as_secs_f64() * 1e6,
            active: 0,
            solves: 0,
            method: QpMethod::Clarabel,
        };
        if qp
            .hessian
            .iter()
            .chain(qp.gradient.iter())
            .chain(qp.a.iter())
            .chain(qp.b.iter())
            .any(|v| !v.is_finite())
        {
            self.cached = None;
            return fail("non-finite problem data".into());
        }
        let p = csc_upper_full(&qp.hessian);
        let a = csc(&qp.a, false);
        let same = self.cached.as_ref().is_some_and(|(_, colptr, rowval)| {
            *colptr == a.colptr && *rowval == a.rowval && p.n == n
        });
        let reuse = same && {
            let (solver, _, _) = self.cached.as_mut().expect("checked");
            solver.update_P(&p.nzval).is_ok()
                && solver.update_q(&qp.gradient.as_slice().to_vec()).is_ok()
                && solver.update_A(&a.nzval).is_ok()
                && solver.update_b(&qp.b.as_slice().to_vec()).is_ok()
        };
        if reuse {
            self.reused += 1;
        } else {
            let Some(settings) = solver_settings(settings) else {
                return fail("invalid solver settings".into());
            };
            let cones = [NonnegativeConeT(qp.b.len())];
            match DefaultSolver::new(
                &p,
                qp.gradient.as_slice(),
                &a,
                qp.b.as_slice(),
                &cones,
                settings,
            ) {
                Ok(s) => self.cached = Some((s, a.colptr.clone(), a.rowval.clone())),
                Err(e) => {
                    self.cached = None;
                    return fail(e.to_string());
                }
            }
        }
        let (solver, _, _) = self.cached.as_mut().expect("set above");
        solver.solve();
        let sol = &solver.solution;
        let status = match sol.status {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                QpStatus::Infeasible
            }
            other => QpStatus::Failed(format!("{other:?}")),
        };
        let mut out = finish(
            qp,
            &DVec::from_column_slice(&sol.x),
            status,
            sol.iterations,
            started,
        );
        out.solves = 1;
        if !out.status.usable() {
            // Start the next problem from a fresh setup.
            self.cached = None;
        }
        out
    }
}

/// The outcome of a solution `x` of `qp`.
fn finish(
    qp: &DenseQp,
    x: &DVec,
    status: QpStatus,
    iterations: u32,
    started: Instant,
) -> QpSolution {
    let active = if status.usable() {
        let slack = &qp.b - &qp.a * x;
        slack
            .iter()
            .zip(qp.b.iter())
            .filter(|(s, b)| **s <= 1e-6 * (1.0 + b.abs()))
            .count() as u32
    } else {
        0
    };
    QpSolution {
        x: x.clone(),
        status,
        iterations,
        time_us: started.elapsed().as_secs_f64() * 1e6,
        active,
        solves: 0,
        method: QpMethod::Clarabel,
    }
}

/// A QP recorded by [`record_qps`], with the inputs it was built from, named by its builder.
/// The KMPC's (rebuilt by [`super::rebuild_recorded_qp`]): `left` (L = L̂ Ĵc Δt of the
/// visible rows) and `right` ([D_0 … D_{N−1}]), Φ's Toeplitz factors, `free` (s̄), `s_des`,
/// `tau_prev`, `tau_max` (columns) and
/// `settings`, one row: horizon N, feature weight, terminal weight, torque weight, 1 for the
/// `increment` torque cost, Δτ_max, 1 with visibility, its margin px, image width and height
/// px, and the slack weight (NaN when the QP has no slack).
#[derive(Debug, Clone)]
pub struct RecordedQp {
    /// The QP as it went to the solver.
    pub qp: DenseQp,
    /// What it was built from.
    pub inputs: Vec<(&'static str, DMat)>,
}

thread_local! {
    /// The QPs recorded on this thread, while [`record_qps`] runs.
    static RECORDED: std::cell::RefCell<Option<Vec<RecordedQp>>> =
        const { std::cell::RefCell::new(None) };
}

/// Runs `run` and returns, with its result, every QP a builder on this thread recorded
/// meanwhile (the KMPC records each QP it solves): a hook for test data such as
/// `tests/data/kmpc_qps.txt`. Outside it nothing is recorded, and the builders pay one
/// thread-local check per QP.
pub fn record_qps<R>(run: impl FnOnce() -> R) -> (R, Vec<RecordedQp>) {
    RECORDED.with(|r| *r.borrow_mut() = Some(Vec::new()));
    let out = run();
    let recorded = RECORDED.with(|r| r.borrow_mut().take()).unwrap_or_default();
    (out, recorded)
}

/// Records `qp` and the inputs `inputs()` gives, when [`record_qps`] runs on this thread.
pub(crate) fn record(qp: &DenseQp, inputs: impl FnOnce() -> Vec<(&'static str, DMat)>) {
    RECORDED.with(|r| {
        if let Some(list) = r.borrow_mut().as_mut() {
            list.push(RecordedQp {
                qp: qp.clone(),
                inputs: inputs(),
            });
        }
    });
}

/// Solves `qp` once, with a fresh setup.
pub fn solve(qp: &DenseQp, settings: &QpSettings) -> QpSolution {
    QpSolver::default().solve(qp, settings)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Random strictly convex QPs with sparse eager rows and dense lazy rows, many of them
    /// active: constraint generation must give clarabel's all-rows solution.
    #[test]
    fn constraint_generation_gives_the_all_rows_solution() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut skipped_clarabel = 0;
        for case in 0..40 {
            let n = rng.random_range(2..12);
            let l = DMat::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
            let hessian = &l * l.transpose() + DMat::identity(n, n) * 0.1;
            let scale = if case % 4 == 0 { 0.01 } else { 3.0 };
            let gradient = DVec::from_fn(n, |_, _| rng.random_range(-scale..scale));
            let eager = 2 * n;
            let lazy = rng.random_range(0..3 * n);
            let a = DMat::from_fn(eager + lazy, n, |r, c| {
                if r < eager {
                    if c == r / 2 {
                        if r % 2 == 0 {
                            1.0
                        } else {
                            -1.0
                        }
                    } else {
                        0.0
                    }
                } else {
                    rng.random_range(-1.0..1.0)
                }
            });
            let b = DVec::from_fn(eager + lazy, |_, _| rng.random_range(0.05..1.0));
            let qp = DenseQp {
                hessian,
                gradient,
                a,
                b,
                lazy_rows: eager..eager + lazy,
                keys: Vec::new(),
            };
            let all = QpSettings {
                constraint_generation: false,
                dual_active_set: false,
                ..QpSettings::default()
            };
            let full = solve(&qp, &all);
            let generation_only = QpSettings {
                dual_active_set: false,
                ..QpSettings::default()
            };
            let generated = solve(&qp, &generation_only);
            // The default path (dual active set when the shortcuts fail) as well.
            let dual = solve(&qp, &QpSettings::default());
            assert_eq!(dual.status, QpStatus::Solved, "case {case}");
            assert!(violated(&qp, &dual.x, 0..qp.b.len(), 1e-7).is_empty());
            assert!((&full.x - &dual.x).amax() < 1e-4, "case {case}: dual");
            assert_eq!(full.status, QpStatus::Solved, "case {case}");
            assert_eq!(generated.status, QpStatus::Solved, "case {case}");
            // Same minimiser: the objective values agree to clarabel's gap tolerance and
            // both points are feasible (x itself is only as accurate as the interior point
            // allows on ill-conditioned cases, ~1e-5).
            let objective = |x: &DVec| 0.5 * x.dot(&(&qp.hessian * x)) + qp.gradient.dot(x);
            let (f_full, f_gen) = (objective(&full.x), objective(&generated.x));
            assert!(
                (f_full - f_gen).abs() <= 1e-6 * (1.0 + f_full.abs()),
                "case {case}: objective {f_full} vs {f_gen}"
            );
            assert!(violated(&qp, &generated.x, 0..qp.b.len(), 1e-7).is_empty());
            let diff = (&full.x - &generated.x).amax();
            assert!(diff < 1e-4, "case {case}: {diff}");
            if generated.solves == 0 {
                skipped_clarabel += 1;
            }
        }
        // Both paths are exercised: some minimisers are feasible, most are not.
        assert!(
            skipped_clarabel > 0 && skipped_clarabel < 40,
            "{skipped_clarabel}"
        );
    }

    /// A sequence of slowly changing box-and-rate QPs (an MPC's): the warm active set must
    /// give clarabel's solution whenever it is used, and be used on most steps; the dual
    /// active set takes the other steps. The reference is clarabel alone at tolerance 1e-10:
    /// at its default 1e-7 its minimiser is off by up to 1.4e-4 on these degenerate QPs (many
    /// box and rate rows active together), which the exact active-set solutions are not.
    #[test]
    fn the_warm_active_set_gives_clarabels_solution() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let n = 12;
        let l = DMat::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        let hessian = &l * l.transpose() + DMat::identity(n, n) * 0.5;
        let mut rows = Vec::new();
        let mut keys = Vec::new();
        for i in 0..n {
            for upper in [true, false] {
                let sign = if upper { 1.0 } else { -1.0 };
                let mut r = DVec::zeros(n);
                r[i] = sign;
                rows.push((r, 1.0));
                keys.push(RowKey {
                    family: 0,
                    step: i as u32,
                    index: 0,
                    upper,
                });
                if i > 0 {
                    let mut r = DVec::zeros(n);
                    r[i] = sign;
                    r[i - 1] = -sign;
                    rows.push((r, 0.3));
                    keys.push(RowKey {
                        family: 1,
                        step: i as u32,
                        index: 0,
                        upper,
                    });
                }
            }
        }
        let a = DMat::from_fn(rows.len(), n, |r, c| rows[r].0[c]);
        let b = DVec::from_iterator(rows.len(), rows.iter().map(|r| r.1));
        let mut warm = QpSolver::default();
        let cold = QpSettings {
            constraint_generation: false,
            warm_active_set: false,
            dual_active_set: false,
            tolerance: 1e-10,
            ..QpSettings::default()
        };
        let mut used = 0;
        for k in 0..60 {
            let t = k as Real * 0.1;
            let gradient = DVec::from_fn(n, |i, _| 8.0 * (t + 0.3 * i as Real).sin());
            let qp = DenseQp {
                hessian: hessian.clone(),
                gradient,
                a: a.clone(),
                b: b.clone(),
                lazy_rows: 0..0,
                keys: keys.clone(),
            };
            let w = warm.solve(&qp, &QpSettings::default());
            let c = solve(&qp, &cold);
            assert_eq!(w.status, QpStatus::Solved, "step {k}");
            let objective = |x: &DVec| 0.5 * x.dot(&(&qp.hessian * x)) + qp.gradient.dot(x);
            let (fw, fc) = (objective(&w.x), objective(&c.x));
            assert!(
                (fw - fc).abs() <= 1e-6 * (1.0 + fc.abs()),
                "step {k} ({:?}): {fw} vs {fc}",
                w.method
            );
            assert!(
                (&w.x - &c.x).amax() < 1e-4,
                "step {k}: {:?} {:?} {:?} {:?} {}",
                w.method,
                c.method,
                w.status,
                c.status,
                (&w.x - &c.x).amax()
            );
            used += usize::from(w.method == QpMethod::WarmActiveSet);
            assert_ne!(w.method, QpMethod::Clarabel, "step {k}");
        }
        assert!(used > 30, "warm active set used on {used} of 60 steps");
    }
}
