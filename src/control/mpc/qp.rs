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
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-7,
            max_iter: 100,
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

/// Solves `qp`.
pub fn solve(qp: &DenseQp, settings: &QpSettings) -> QpSolution {
    let started = Instant::now();
    let n = qp.gradient.len();
    let fail = |why: String, started: Instant| QpSolution {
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
        return fail("non-finite problem data".into(), started);
    }
    let p = csc(&qp.hessian, true);
    let a = csc(&qp.a, false);
    let cones = [NonnegativeConeT(qp.b.len())];
    let tol = settings.tolerance;
    let built = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(settings.max_iter)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .presolve_enable(false)
        .build();
    let Ok(solver_settings) = built else {
        return fail("invalid solver settings".into(), started);
    };
    let mut solver = match DefaultSolver::new(
        &p,
        qp.gradient.as_slice(),
        &a,
        qp.b.as_slice(),
        &cones,
        solver_settings,
    ) {
        Ok(s) => s,
        Err(e) => return fail(e.to_string(), started),
    };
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
