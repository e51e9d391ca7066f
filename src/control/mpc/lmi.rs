//! Linear matrix inequalities on clarabel's PSD cone: a small builder for
//! `min cᵀx  s.t.  F₀ + Σ xᵥ Fᵥ ⪰ 0 (several blocks),  g + aᵀx ≥ 0`.
//!
//! Each PSD block is stored entry by entry (upper triangle) and handed to clarabel as a
//! `PSDTriangleConeT`, whose vectorisation is the upper triangle by columns with the
//! off-diagonal entries scaled by √2. The BLAS/LAPACK that the PSD cone needs come from the
//! `servoscope-blas-lapack` crate (pure Rust; default feature `bundled-blas-lapack`).

use crate::math::{DMat, Real};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, PSDTriangleConeT,
    SolverStatus,
};
use std::collections::BTreeMap;

/// An affine scalar: constant + Σ coefficient · x[variable].
type Affine = (Real, Vec<(usize, Real)>);

/// One symmetric affine matrix `F₀ + Σ xᵥ Fᵥ` of size n×n, built entry by entry.
#[derive(Debug, Clone)]
pub struct LmiBlock {
    size: usize,
    /// (row, col) with row ≤ col → constant and the (variable, coefficient) terms.
    entries: BTreeMap<(usize, usize), Affine>,
}

impl LmiBlock {
    /// An n×n block, all zero.
    pub fn new(size: usize) -> Self {
        Self {
            size,
            entries: BTreeMap::new(),
        }
    }

    fn key(&self, i: usize, j: usize) -> (usize, usize) {
        assert!(i < self.size && j < self.size, "LMI entry out of range");
        (i.min(j), i.max(j))
    }

    /// Adds `value` to the constant of entry (i, j) (and its mirror).
    pub fn add_constant(&mut self, i: usize, j: usize, value: Real) {
        if value != 0.0 {
            let k = self.key(i, j);
            self.entries.entry(k).or_default().0 += value;
        }
    }

    /// Adds `coefficient · x[var]` to entry (i, j) (and its mirror).
    pub fn add_term(&mut self, i: usize, j: usize, var: usize, coefficient: Real) {
        if coefficient != 0.0 {
            let k = self.key(i, j);
            self.entries
                .entry(k)
                .or_default()
                .1
                .push((var, coefficient));
        }
    }

    /// The block's value at `x`.
    pub fn evaluate(&self, x: &[Real]) -> DMat {
        let mut m = DMat::zeros(self.size, self.size);
        for (&(i, j), (c, terms)) in &self.entries {
            let v = c + terms.iter().map(|&(var, a)| a * x[var]).sum::<Real>();
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
        m
    }
}

/// Solver settings for the LMI solves.
#[derive(Debug, Clone)]
pub struct LmiSettings {
    /// Interior-point iteration limit. Default 100.
    pub max_iterations: u32,
    /// Feasibility and gap tolerance (absolute and relative). Default 1e-7.
    pub tolerance: Real,
}

impl Default for LmiSettings {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            tolerance: 1e-7,
        }
    }
}

/// How an LMI solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LmiStatus {
    /// Solved to tolerance.
    Solved,
    /// Solved to the reduced tolerance.
    AlmostSolved,
    /// No x satisfies the inequalities.
    Infeasible,
    /// The objective is unbounded below.
    Unbounded,
    /// Iteration limit, numerical error or any other failure.
    Failed,
}

impl LmiStatus {
    /// The status name for the recording (`solved`, `almost_solved`, `infeasible`, ...).
    pub fn name(self) -> &'static str {
        match self {
            LmiStatus::Solved => "solved",
            LmiStatus::AlmostSolved => "almost_solved",
            LmiStatus::Infeasible => "infeasible",
            LmiStatus::Unbounded => "unbounded",
            LmiStatus::Failed => "failed",
        }
    }

    /// True when `x` can be used.
    pub fn usable(self) -> bool {
        matches!(self, LmiStatus::Solved | LmiStatus::AlmostSolved)
    }
}

/// The result of an LMI solve.
#[derive(Debug, Clone)]
pub struct LmiSolution {
    /// How it ended.
    pub status: LmiStatus,
    /// The variables (meaningful when `status.usable()`).
    pub x: Vec<Real>,
    /// Objective cᵀx.
    pub objective: Real,
    /// Interior-point iterations.
    pub iterations: u32,
    /// clarabel's solve time, seconds.
    pub solve_time_secs: Real,
}

/// `min cᵀx` subject to PSD blocks and non-negativity rows.
#[derive(Debug, Clone)]
pub struct LmiProblem {
    n_vars: usize,
    cost: Vec<Real>,
    psd: Vec<LmiBlock>,
    /// (constant, terms): constant + Σ aᵥ xᵥ ≥ 0.
    nonneg: Vec<Affine>,
}

impl LmiProblem {
    /// A problem in `n_vars` variables with zero cost.
    pub fn new(n_vars: usize) -> Self {
        Self {
            n_vars,
            cost: vec![0.0; n_vars],
            psd: Vec::new(),
            nonneg: Vec::new(),
        }
    }

    /// Sets the cost coefficient of a variable.
    pub fn set_cost(&mut self, var: usize, c: Real) {
        self.cost[var] = c;
    }

    /// Adds the constraint `block ⪰ 0`.
    pub fn add_psd(&mut self, block: LmiBlock) {
        self.psd.push(block);
    }

    /// Adds `constant + Σ aᵥ xᵥ ≥ 0`.
    pub fn add_nonnegative(&mut self, constant: Real, terms: Vec<(usize, Real)>) {
        self.nonneg.push((constant, terms));
    }

    /// Total rows handed to clarabel.
    pub fn rows(&self) -> usize {
        self.nonneg.len()
            + self
                .psd
                .iter()
                .map(|b| b.size * (b.size + 1) / 2)
                .sum::<usize>()
    }

    /// Solves it with clarabel.
    pub fn solve(&self, settings: &LmiSettings) -> LmiSolution {
        #[cfg(feature = "bundled-blas-lapack")]
        servoscope_blas_lapack::ensure_linked();
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::with_capacity(self.rows());
        let mut cones = Vec::new();
        // s = b − A x ∈ K: a row "constant + Σ a x" has b = constant, A = −a.
        let mut push_row = |constant: Real, terms: &[(usize, Real)], scale: Real| {
            let r = b.len();
            b.push(scale * constant);
            for &(var, a) in terms {
                rows.push(r);
                cols.push(var);
                vals.push(-scale * a);
            }
        };
        for (c, t) in &self.nonneg {
            push_row(*c, t, 1.0);
        }
        if !self.nonneg.is_empty() {
            cones.push(NonnegativeConeT(self.nonneg.len()));
        }
        let sqrt2 = Real::sqrt(2.0);
        let empty = (0.0, Vec::new());
        for block in &self.psd {
            for j in 0..block.size {
                for i in 0..=j {
                    let (c, t) = block.entries.get(&(i, j)).unwrap_or(&empty);
                    push_row(*c, t, if i == j { 1.0 } else { sqrt2 });
                }
            }
            cones.push(PSDTriangleConeT(block.size));
        }
        let m = b.len();
        let a = CscMatrix::new_from_triplets(m, self.n_vars, rows, cols, vals);
        let p = CscMatrix::zeros((self.n_vars, self.n_vars));
        let failed = |status| LmiSolution {
            status,
            x: vec![Real::NAN; self.n_vars],
            objective: Real::NAN,
            iterations: 0,
            solve_time_secs: 0.0,
        };
        let Ok(clarabel_settings) = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(settings.max_iterations)
            .tol_feas(settings.tolerance)
            .tol_gap_abs(settings.tolerance)
            .tol_gap_rel(settings.tolerance)
            .build()
        else {
            return failed(LmiStatus::Failed);
        };
        let Ok(mut solver) = DefaultSolver::new(&p, &self.cost, &a, &b, &cones, clarabel_settings)
        else {
            return failed(LmiStatus::Failed);
        };
        solver.solve();
        let status = match solver.solution.status {
            SolverStatus::Solved => LmiStatus::Solved,
            SolverStatus::AlmostSolved => LmiStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                LmiStatus::Infeasible
            }
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
                LmiStatus::Unbounded
            }
            _ => LmiStatus::Failed,
        };
        LmiSolution {
            status,
            x: solver.solution.x.clone(),
            objective: solver.solution.obj_val,
            iterations: solver.solution.iterations,
            solve_time_secs: solver.solution.solve_time,
        }
    }
}

/// Variables of a symmetric n×n matrix: the upper triangle, column by column, from `first`.
#[derive(Debug, Clone, Copy)]
pub struct SymmetricVar {
    /// Index of the first variable.
    pub first: usize,
    /// Matrix size.
    pub size: usize,
}

impl SymmetricVar {
    /// Number of variables it uses, n(n+1)/2.
    pub fn len(size: usize) -> usize {
        size * (size + 1) / 2
    }
    /// The variable of entry (i, j) (either order).
    pub fn var(&self, i: usize, j: usize) -> usize {
        let (i, j) = (i.min(j), i.max(j));
        self.first + j * (j + 1) / 2 + i
    }
    /// Its value in a solution.
    pub fn value(&self, x: &[Real]) -> DMat {
        DMat::from_fn(self.size, self.size, |i, j| x[self.var(i, j)])
    }
}

/// Variables of a dense rows×cols matrix, column by column, from `first`.
#[derive(Debug, Clone, Copy)]
pub struct MatrixVar {
    /// Index of the first variable.
    pub first: usize,
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
}

impl MatrixVar {
    /// The variable of entry (i, j).
    pub fn var(&self, i: usize, j: usize) -> usize {
        self.first + j * self.rows + i
    }
    /// Its value in a solution.
    pub fn value(&self, x: &[Real]) -> DMat {
        DMat::from_fn(self.rows, self.cols, |i, j| x[self.var(i, j)])
    }
}
