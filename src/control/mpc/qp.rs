//! Dense convex QPs min ½ xᵀHx + fᵀx s.t. A x ≤ b, solved by clarabel (interior point). The
//! condensed MPC problems here are small (tens of variables) and dense; the conversion to
//! clarabel's CSC form keeps only non-zeros, so the sparse bound rows stay cheap.

use crate::math::{DMat, DVec, Real};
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
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-7,
            max_iter: 100,
            iterative_refinement: false,
        }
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
}

impl QpSolver {
    /// Solves `qp`.
    pub fn solve(&mut self, qp: &DenseQp, settings: &QpSettings) -> QpSolution {
        let started = Instant::now();
        let n = qp.gradient.len();
        let fail = |why: String| QpSolution {
            x: DVec::zeros(n),
            status: QpStatus::Failed(why),
            iterations: 0,
            time_us: started.elapsed().as_secs_f64() * 1e6,
            active: 0,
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
        let out = finish(qp, &solver.solution, started);
        if !out.status.usable() {
            // Start the next problem from a fresh setup.
            self.cached = None;
        }
        out
    }
}

/// The outcome from clarabel's solution.
fn finish(
    qp: &DenseQp,
    sol: &clarabel::solver::DefaultSolution<Real>,
    started: Instant,
) -> QpSolution {
    let status = match sol.status {
        SolverStatus::Solved => QpStatus::Solved,
        SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            QpStatus::Infeasible
        }
        other => QpStatus::Failed(format!("{other:?}")),
    };
    let x = DVec::from_column_slice(&sol.x);
    let active = if status.usable() {
        let slack = &qp.b - &qp.a * &x;
        slack
            .iter()
            .zip(qp.b.iter())
            .filter(|(s, b)| **s <= 1e-6 * (1.0 + b.abs()))
            .count() as u32
    } else {
        0
    };
    QpSolution {
        x,
        status,
        iterations: sol.iterations,
        time_us: started.elapsed().as_secs_f64() * 1e6,
        active,
    }
}

/// Solves `qp` once, with a fresh setup.
pub fn solve(qp: &DenseQp, settings: &QpSettings) -> QpSolution {
    QpSolver::default().solve(qp, settings)
}
