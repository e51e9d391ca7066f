//! A dual active-set solver for dense strictly convex QPs `min ½ xᵀHx + fᵀx s.t. A x ≤ b`, in
//! the class of DAQP: D. Arnström, A. Bemporad, D. Axehill, "A dual active-set solver for
//! embedded quadratic programming using recursive LDLᵀ updates", IEEE Transactions on
//! Automatic Control 67(8), 2022. The method is the paper's; the code is written here.
//!
//! The method:
//! - **Least-distance form.** With H = RᵀR (Cholesky, once per solve) and u = R x + R⁻ᵀ f the
//!   QP becomes `min ½‖u‖² s.t. M u ≤ d`, M = A R⁻¹, d = b + A H⁻¹ f = b − A x₀ (x₀ = −H⁻¹f,
//!   the unconstrained minimiser). A row of M is formed only when its row first joins the
//!   working set, m_iᵀ = R⁻ᵀ a_iᵀ by a forward substitution that starts at the row's first
//!   non-zero. A simple bound a_ik x_k ≤ b_i (one non-zero: the torque box) is handled as
//!   such: its M row is a_ik · (row k of R⁻¹), zero before k, so its substitution covers
//!   only columns k..n and no product with A is formed; its feasibility check reads one
//!   entry of x. Feasibility is checked in x, on the sparse rows of A (one or two
//!   non-zeros for bounds and rate rows).
//! - **Dual active set.** The dual `min ½ λᵀ M Mᵀ λ + dᵀλ, λ ≥ 0` is solved by a primal
//!   active-set method on the working set W: λ* solves M_W M_Wᵀ λ* = −d_W; if λ* ≥ 0 the
//!   primal point is u = −M_Wᵀ λ*, x = x₀ + R⁻¹ u (a back substitution), and the most
//!   violated row (by distance, (a_i x − b_i) / ‖a_i‖) joins W; when none is violated, x is
//!   optimal (every KKT condition holds). If some λ*_i < 0, λ steps towards λ* until the
//!   first multiplier reaches zero and that row leaves W.
//! - **Recursive LDLᵀ.** M_W M_Wᵀ = L D Lᵀ is never refactored: a row joining W adds a row
//!   to L (one forward substitution), a row leaving W is a rank-one update of the trailing
//!   part (Gill, Golub, Murray and Saunders' method C1). The forward-substitution vector of
//!   λ* is kept for the rows that did not change. When a row of W is violated at what would
//!   be the solution (the factor has lost accuracy), λ gets iterative refinement.
//! - **Dependent rows and infeasibility.** A row whose pivot in D is (relatively) zero
//!   depends linearly on W; the dual is then linear along the null-space direction p of
//!   M_Wᵀ (p_j = 1 for the new row, refined iteratively), with slope dᵀp. λ steps along
//!   ±p, downhill, until a multiplier reaches zero, and that row leaves W. When the slope
//!   is negative and no multiplier decreases along p (p ≥ 0), the dual is unbounded: p is a
//!   Farkas certificate (p ≥ 0, A_Wᵀ p = 0, b_Wᵀ p < 0) that no x satisfies the rows,
//!   checked in x before [`DaqpStatus::Infeasible`] is reported. In an infeasible QP the
//!   iterates can also grow without the certificate's rows ever meeting; as in DAQP, an
//!   objective past [`DaqpSettings::objective_bound`] is reported infeasible too, and a
//!   factor that has lost its accuracy is reported as [`DaqpStatus::Degenerate`] (the
//!   caller then asks another solver).
//! - **Warm start.** [`Daqp::solve`] takes a starting working set (an MPC passes the
//!   previous step's, shifted by one stage); the start is λ = 0, which is dual feasible for
//!   any W, and rows of it with λ* < 0 leave one per iteration (zero steps). A start whose
//!   rows are linearly dependent is dropped (cold start). The unconstrained minimiser is
//!   checked first: when it is feasible no row is added.
//!
//! The solver keeps its workspace between solves ([`Daqp`]): after the first solve of a size
//! no solve allocates (`tests/daqp.rs` counts).

use crate::math::{DMat, DVec, Real};

/// Rounds of iterative refinement of λ when a row of the working set is violated at what
/// would be the solution ([`Daqp::check_primal`]).
const REFINEMENTS: usize = 2;
/// Relative size (to the largest entry) below which an entry of a null-space direction
/// counts as zero.
const NULL_TOLERANCE: Real = 1e-12;
/// The infeasibility certificate must exclude every x up to 1 / `CERTIFICATE_TOLERANCE`
/// times the scale of the iterates ([`Daqp::certifies_infeasibility`]).
const CERTIFICATE_TOLERANCE: Real = 1e-6;

/// Settings of the dual active-set solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaqpSettings {
    /// A row is satisfied when a_i x − b_i ≤ `primal_tolerance` · (1 + |b_i|) (units of the
    /// row). Default 1e-9.
    pub primal_tolerance: Real,
    /// A multiplier of λ* counts as negative below −`dual_tolerance` · (1 + max λ*).
    /// Default 1e-12.
    pub dual_tolerance: Real,
    /// A row joining the working set depends linearly on it when its LDLᵀ pivot is below
    /// `singular_tolerance` · ‖m_j‖² (m_j its row of M = A R⁻¹). Default 1e-10 (at 1e-11,
    /// a bound beyond the reach of 15 chained rate rows, whose 16 rows are dependent, was
    /// taken as independent, and λ* on them came out wrong by 1.8e-3).
    pub singular_tolerance: Real,
    /// H is taken as not positive definite when a Cholesky pivot is below
    /// `definite_tolerance` · max_k H_kk. Default 1e-14.
    pub definite_tolerance: Real,
    /// Iterations (rows added or removed) before [`DaqpStatus::IterationLimit`]. Default 1000.
    pub max_iterations: u32,
    /// The rows are taken as infeasible when the least-distance objective ½‖u‖² =
    /// f(x) − f(x₀) of an iterate (a lower bound on that of the solution, by weak duality)
    /// exceeds it, as in DAQP: in an infeasible QP the dual is unbounded and the iterates
    /// can grow without the dependent rows of the certificate ever meeting. Default 1e30.
    pub objective_bound: Real,
}

impl Default for DaqpSettings {
    fn default() -> Self {
        Self {
            primal_tolerance: 1e-9,
            dual_tolerance: 1e-12,
            singular_tolerance: 1e-10,
            definite_tolerance: 1e-14,
            max_iterations: 1000,
            objective_bound: 1e30,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DaqpStatus {
    /// Optimal: every row satisfied, every multiplier ≥ 0.
    Solved,
    /// No x satisfies the rows: the dual is unbounded (its certificate was checked), or
    /// the objective passed [`DaqpSettings::objective_bound`].
    Infeasible,
    /// The iteration cap was reached.
    IterationLimit,
    /// H is not (numerically) positive definite.
    NotPositiveDefinite,
    /// The data hold a NaN or an infinity.
    NonFinite,
    /// A dependent working set whose infeasibility certificate did not check out
    /// (numerical trouble; the caller should use another solver).
    Degenerate,
}

/// The unit lower-triangular L and diagonal D of M_W M_Wᵀ = L D Lᵀ, row-major with a fixed
/// row stride, updated as rows join and leave the working set.
#[derive(Debug, Default)]
struct Ldl {
    /// Row stride (the largest working set).
    stride: usize,
    /// Rows in use.
    len: usize,
    /// L, row-major: L[r][c] at r·stride + c, c < r (the unit diagonal is implicit).
    l: Vec<Real>,
    /// D.
    d: Vec<Real>,
    /// A scratch vector of the stride's length.
    w: Vec<Real>,
}

impl Ldl {
    /// Empties it, sized for working sets of up to `stride` rows.
    fn reset(&mut self, stride: usize) {
        self.stride = stride;
        self.len = 0;
        grow(&mut self.l, stride * stride);
        grow(&mut self.d, stride);
        grow(&mut self.w, stride);
    }

    /// Appends the row whose products with the current rows are `g` (M_W m_j) and whose
    /// own product is `gjj` (‖m_j‖²): L z = g, l = D⁻¹ z, D_new = gjj − lᵀ z. Returns the
    /// new pivot.
    fn push(&mut self, g: &[Real], gjj: Real) -> Real {
        let (q, s) = (self.len, self.stride);
        let (done, rest) = self.l.split_at_mut(q * s);
        let row = &mut rest[..q];
        let mut pivot = gjj;
        for k in 0..q {
            let z = g[k] - dot(&done[k * s..k * s + k], &row[..k]);
            row[k] = z;
        }
        for (entry, d) in row.iter_mut().zip(&self.d[..q]) {
            let z = *entry;
            let l = z / d;
            pivot -= l * z;
            *entry = l;
        }
        self.d[q] = pivot;
        self.len = q + 1;
        pivot
    }

    /// Removes row and column `k`: the trailing factor gets the rank-one update
    /// d_k l lᵀ (l = L[k+1.., k]; Gill, Golub, Murray and Saunders' method C1, which keeps
    /// D positive), then the later rows and columns move up and left by one.
    fn remove(&mut self, k: usize) {
        let (q, s) = (self.len, self.stride);
        let t = q - k - 1;
        for r in 0..t {
            self.w[r] = self.l[(k + 1 + r) * s + k];
        }
        let mut alpha = self.d[k];
        for j in 0..t {
            let p = self.w[j];
            let dj = self.d[k + 1 + j];
            let dbar = dj + alpha * p * p;
            let gamma = p * alpha / dbar;
            alpha *= dj / dbar;
            self.d[k + 1 + j] = dbar;
            let col = k + 1 + j;
            for r in j + 1..t {
                let idx = (k + 1 + r) * s + col;
                self.w[r] -= p * self.l[idx];
                self.l[idx] += gamma * self.w[r];
            }
        }
        // Close the gap: row r > k moves to r − 1, column c > k to c − 1.
        for r in k + 1..q {
            let (src, dst) = (r * s, (r - 1) * s);
            self.l.copy_within(src..src + k, dst);
            self.l.copy_within(src + k + 1..src + r, dst + k);
            self.d[r - 1] = self.d[r];
        }
        self.len = q - 1;
    }

    /// Drops the last row.
    fn pop(&mut self) {
        self.len -= 1;
    }

    /// L[r][c] (c < r).
    #[cfg(test)]
    fn at(&self, r: usize, c: usize) -> Real {
        self.l[r * self.stride + c]
    }

    /// Continues the forward substitution L y = rhs from row `from` (rows before it are
    /// already in `y`).
    fn forward(&self, rhs: &[Real], y: &mut [Real], from: usize) {
        let s = self.stride;
        for k in from..self.len {
            y[k] = rhs[k] - dot(&self.l[k * s..k * s + k], &y[..k]);
        }
    }

    /// Solves Lᵀ out = D⁻¹ y (the second half of L D Lᵀ out = rhs, given L y = rhs), row
    /// by row of L from the last (each row contiguous).
    fn backward(&self, y: &[Real], out: &mut [Real]) {
        let q = self.len;
        for ((o, yk), dk) in out[..q].iter_mut().zip(y).zip(&self.d) {
            *o = yk / dk;
        }
        self.back_substitute(out);
    }

    /// The null-space direction of a factor whose last pivot is zero: Lᵀ p = e_last with
    /// p_last = 1, so that M_Wᵀ p = 0.
    fn null_direction(&self, p: &mut [Real]) {
        let q = self.len;
        p[..q].fill(0.0);
        p[q - 1] = 1.0;
        self.back_substitute(p);
    }

    /// Lᵀ out = t in place (t in `out`): row r of L, once out_r is final, is subtracted
    /// from the earlier entries.
    fn back_substitute(&self, out: &mut [Real]) {
        let s = self.stride;
        for r in (1..self.len).rev() {
            let v = out[r];
            if v != 0.0 {
                axpy(-v, &self.l[r * s..r * s + r], &mut out[..r]);
            }
        }
    }
}

/// Resizes `v` to at least `len` (allocating only when it grows).
fn grow(v: &mut Vec<Real>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// a · b over the shorter length.
#[inline]
fn dot(a: &[Real], b: &[Real]) -> Real {
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    let (mut s0, mut s1) = (0.0, 0.0);
    let mut i = 0;
    while i + 1 < len {
        s0 += a[i] * b[i];
        s1 += a[i + 1] * b[i + 1];
        i += 2;
    }
    if i < len {
        s0 += a[i] * b[i];
    }
    s0 + s1
}

/// y += alpha · x over the shorter length.
#[inline]
fn axpy(alpha: Real, x: &[Real], y: &mut [Real]) {
    let len = x.len().min(y.len());
    let (x, y) = (&x[..len], &mut y[..len]);
    for i in 0..len {
        y[i] += alpha * x[i];
    }
}

/// The rows of A as lists of non-zeros (row i's in slots i·n.., in column order), with b,
/// each row's norm and feasibility threshold.
#[derive(Debug, Default)]
struct Rows {
    /// Columns (n).
    n: usize,
    /// Non-zeros of each row.
    count: Vec<usize>,
    col: Vec<usize>,
    val: Vec<Real>,
    b: Vec<Real>,
    /// 1 / ‖a_i‖ (0 for a zero row).
    inv_norm: Vec<Real>,
    /// The feasibility threshold of each row, tolerance · (1 + |b_i|).
    threshold: Vec<Real>,
    /// Rows with at most two non-zeros as (columns, values), padded with a zero value
    /// (dense rows: empty values).
    pair_col: Vec<[usize; 2]>,
    pair_val: Vec<[Real; 2]>,
}

impl Rows {
    /// Reads A in one pass, column by column (contiguous in its storage), and b; false on a
    /// non-finite entry. `tolerance` gives each row its feasibility threshold
    /// tolerance · (1 + |b_i|).
    fn load(&mut self, a: &DMat, b: &DVec, tolerance: Real) -> bool {
        let (m, n) = a.shape();
        self.n = n;
        self.count.clear();
        self.count.resize(m, 0);
        if self.col.len() < m * n {
            self.col.resize(m * n, 0);
            self.val.resize(m * n, 0.0);
        }
        let mut finite = true;
        let data = a.as_slice();
        let count = &mut self.count[..m];
        for c in 0..n {
            let column = &data[c * m..(c + 1) * m];
            for i in 0..m {
                let v = column[i];
                if v != 0.0 {
                    finite &= v.is_finite();
                    let k = i * n + count[i];
                    self.col[k] = c;
                    self.val[k] = v;
                    count[i] += 1;
                }
            }
        }
        self.b.clear();
        self.b.extend_from_slice(b.as_slice());
        finite &= self.b.iter().all(|v| v.is_finite());
        self.inv_norm.clear();
        self.threshold.clear();
        self.pair_col.clear();
        self.pair_val.clear();
        for i in 0..m {
            let base = i * n;
            let (cols, vals) = (
                &self.col[base..base + 2.min(n)],
                &self.val[base..base + 2.min(n)],
            );
            match self.count[i] {
                0 => {
                    self.pair_col.push([0, 0]);
                    self.pair_val.push([0.0, 0.0]);
                }
                1 => {
                    self.pair_col.push([cols[0], cols[0]]);
                    self.pair_val.push([vals[0], 0.0]);
                }
                2 => {
                    self.pair_col.push([cols[0], cols[1]]);
                    self.pair_val.push([vals[0], vals[1]]);
                }
                _ => {
                    self.pair_col.push([0, 0]);
                    self.pair_val.push([Real::NAN, Real::NAN]);
                }
            }
            let norm2: Real = self.val[i * n..i * n + self.count[i]]
                .iter()
                .map(|v| v * v)
                .sum();
            self.inv_norm
                .push(if norm2 > 0.0 { 1.0 / norm2.sqrt() } else { 0.0 });
            self.threshold.push(tolerance * (1.0 + self.b[i].abs()));
        }
        finite
    }

    fn len(&self) -> usize {
        self.b.len()
    }

    /// (columns, values) of row i.
    #[inline]
    fn row(&self, i: usize) -> (&[usize], &[Real]) {
        let s = i * self.n;
        let e = s + self.count[i];
        (&self.col[s..e], &self.val[s..e])
    }

    /// a_i x.
    #[inline]
    fn times(&self, i: usize, x: &[Real]) -> Real {
        let (cols, vals) = self.row(i);
        match (cols, vals) {
            ([c], [v]) => v * x[*c],
            _ => cols.iter().zip(vals).map(|(&c, v)| v * x[c]).sum(),
        }
    }
}

/// The dual active-set solver and its workspace (kept between solves: no allocation once
/// the sizes have been seen).
#[derive(Debug, Default)]
pub struct Daqp {
    n: usize,
    /// L = Rᵀ, row-major lower triangular (row j of L is column j of R).
    l: Vec<Real>,
    /// R, row-major upper triangular.
    r: Vec<Real>,
    /// x₀ = −H⁻¹ f.
    x_free: Vec<Real>,
    rows: Rows,
    /// The M rows computed so far (row i at i·n), their first non-zero column, and
    /// whether they are computed.
    m: Vec<Real>,
    m_first: Vec<usize>,
    m_ready: Vec<bool>,
    /// The working set (row indices, in the order of the factor) and membership.
    work: Vec<usize>,
    in_work: Vec<bool>,
    /// Rows that left the working set the moment they joined it (dependent, with no
    /// descent along the null-space direction: a numerical dead end), not added again.
    rejected: Vec<bool>,
    /// Whether the last primal point violates a rejected row, or a row of the working set
    /// (which holds as an equality unless the factor has lost its accuracy).
    rejected_violated: bool,
    /// Whether it violates a row of the working set.
    work_violated: bool,
    ldl: Ldl,
    /// λ of the working set, λ*, the forward-substitution vector of λ* (valid for the
    /// first `fwd_valid` rows) and −d_W.
    lambda: Vec<Real>,
    lambda_star: Vec<Real>,
    fwd: Vec<Real>,
    fwd_valid: usize,
    minus_d: Vec<Real>,
    /// Scratch of the null-space direction's refinement.
    null_rhs: Vec<Real>,
    null_fwd: Vec<Real>,
    /// u, x, the slack b − A x of every row at x, and scratch of length n + 1.
    u: Vec<Real>,
    x: Vec<Real>,
    slack: Vec<Real>,
    scratch: Vec<Real>,
    iterations: u32,
}

impl Daqp {
    /// The minimiser (after [`DaqpStatus::Solved`]).
    pub fn x(&self) -> &[Real] {
        &self.x[..self.n]
    }

    /// The rows of the final working set (active at the solution).
    pub fn active_rows(&self) -> &[usize] {
        &self.work
    }

    /// Their multipliers (≥ 0 when solved): H x + f + Σ λ_i a_iᵀ = 0.
    pub fn multipliers(&self) -> &[Real] {
        &self.lambda[..self.work.len()]
    }

    /// b − A x at the last primal point, every row.
    pub fn slacks(&self) -> &[Real] {
        &self.slack[..self.rows.len()]
    }

    /// Iterations of the last solve: rows added to or removed from the working set (a
    /// feasible unconstrained minimiser takes 0).
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// Solves `min ½ xᵀHx + fᵀx s.t. A x ≤ b` from the working set `warm` (row indices of
    /// A; empty for a cold start). H must be symmetric (its lower triangle is read).
    pub fn solve(
        &mut self,
        h: &DMat,
        f: &DVec,
        a: &DMat,
        b: &DVec,
        warm: &[usize],
        settings: &DaqpSettings,
    ) -> DaqpStatus {
        self.iterations = 0;
        self.work.clear();
        if let Err(status) = self.setup(h, f, a, b, settings) {
            return status;
        }
        // The unconstrained minimiser first: the cold start's first iterate.
        self.x[..self.n].copy_from_slice(&self.x_free[..self.n]);
        if self.most_violated().is_none() {
            return DaqpStatus::Solved;
        }
        let mut singular = false;
        for &j in warm {
            if j < self.rows.len() && !self.in_work[j] && !self.add(j, settings) {
                self.clear_work();
                break;
            }
        }
        if !self.work.is_empty() {
            self.fwd_valid = 0;
        }
        loop {
            if self.iterations >= settings.max_iterations {
                return DaqpStatus::IterationLimit;
            }
            self.iterations += 1;
            if singular {
                match self.step_singular(settings) {
                    Ok(again) => singular = again,
                    Err(status) => return status,
                }
                continue;
            }
            self.solve_lambda_star();
            if let Some(k) = self.blocking(settings) {
                self.remove(k);
                continue;
            }
            self.accept_lambda_star();
            let next = match self.check_primal(settings) {
                Ok(next) => next,
                Err(status) => return status,
            };
            match next {
                None if self.rejected_violated => return DaqpStatus::Degenerate,
                None => return DaqpStatus::Solved,
                Some(j) => singular = !self.add(j, settings),
            }
        }
    }

    /// The primal point of λ and the most violated row outside the working set. When no
    /// row outside is violated but one of the working set is (its equality lost to the
    /// conditioning of the factor), λ gets up to [`REFINEMENTS`] rounds of iterative
    /// refinement first. Fails on non-finite iterates and past the objective bound.
    fn check_primal(&mut self, settings: &DaqpSettings) -> Result<Option<usize>, DaqpStatus> {
        for round in 0..=REFINEMENTS {
            let distance2 = self.primal_point();
            if !distance2.is_finite() {
                return Err(DaqpStatus::Degenerate);
            }
            if 0.5 * distance2 > settings.objective_bound {
                return Err(DaqpStatus::Infeasible);
            }
            let next = self.most_violated();
            if next.is_some() || !self.work_violated || round == REFINEMENTS {
                return Ok(next);
            }
            self.refine_lambda();
        }
        unreachable!("the last round returns")
    }

    /// One round of iterative refinement of λ on the working set: with the residual
    /// ρ = −d_W − M_W M_Wᵀ λ = −d_W + M_W u, λ += (M_W M_Wᵀ)⁻¹ ρ.
    fn refine_lambda(&mut self) {
        let (n, q) = (self.n, self.work.len());
        for (k, &row) in self.work.iter().enumerate() {
            let from = self.m_first[row];
            let mu = dot(&self.m[row * n + from..(row + 1) * n], &self.u[from..n]);
            self.null_rhs[k] = self.minus_d[k] + mu;
        }
        self.ldl
            .forward(&self.null_rhs[..q], &mut self.null_fwd[..q], 0);
        self.ldl
            .backward(&self.null_fwd[..q], &mut self.null_rhs[..q]);
        for k in 0..q {
            self.lambda[k] += self.null_rhs[k];
        }
    }

    /// Sizes the workspace, reads the rows, factors H (R and L = Rᵀ) and computes x₀.
    fn setup(
        &mut self,
        h: &DMat,
        f: &DVec,
        a: &DMat,
        b: &DVec,
        settings: &DaqpSettings,
    ) -> Result<(), DaqpStatus> {
        let n = f.len();
        assert!(h.nrows() == n && h.ncols() == n && a.ncols() == n && a.nrows() == b.len());
        self.n = n;
        if !self.rows.load(a, b, settings.primal_tolerance) || f.iter().any(|v| !v.is_finite()) {
            return Err(DaqpStatus::NonFinite);
        }
        let m = self.rows.len();
        grow(&mut self.l, n * n);
        grow(&mut self.r, n * n);
        for v in [&mut self.x_free, &mut self.u, &mut self.x] {
            grow(v, n);
        }
        grow(&mut self.scratch, n + 1);
        grow(&mut self.m, m * n);
        if self.m_first.len() < m {
            self.m_first.resize(m, 0);
        }
        self.m_ready.clear();
        self.m_ready.resize(m, false);
        self.in_work.clear();
        self.in_work.resize(m, false);
        self.rejected.clear();
        self.rejected.resize(m, false);
        grow(&mut self.slack, m);
        let stride = n.min(m) + 1;
        self.work.reserve(stride);
        self.ldl.reset(stride);
        for v in [
            &mut self.lambda,
            &mut self.lambda_star,
            &mut self.fwd,
            &mut self.minus_d,
            &mut self.null_rhs,
            &mut self.null_fwd,
        ] {
            grow(v, stride);
        }
        self.fwd_valid = 0;
        self.factor(h, settings)?;
        self.transpose_r();
        self.unconstrained(f);
        Ok(())
    }

    /// H = RᵀR (right-looking, row-major: every update is a contiguous row operation).
    fn factor(&mut self, h: &DMat, settings: &DaqpSettings) -> Result<(), DaqpStatus> {
        let n = self.n;
        let r = &mut self.r;
        // Row i of the upper triangle from column i of H's lower one (H is symmetric, and
        // a column is contiguous in its storage).
        let hs = h.as_slice();
        let mut max_diag: Real = 0.0;
        for i in 0..n {
            r[i * n + i..(i + 1) * n].copy_from_slice(&hs[i * n + i..(i + 1) * n]);
            max_diag = max_diag.max(hs[i * n + i].abs());
        }
        let floor = settings.definite_tolerance * max_diag;
        for k in 0..n {
            let pivot = r[k * n + k];
            // (Also false for NaN.)
            if !(pivot > floor && pivot.is_finite()) {
                return Err(DaqpStatus::NotPositiveDefinite);
            }
            let rkk = pivot.sqrt();
            r[k * n + k] = rkk;
            let inv = 1.0 / rkk;
            for v in &mut r[k * n + k + 1..k * n + n] {
                *v *= inv;
            }
            let (head, tail) = r.split_at_mut((k + 1) * n);
            let row_k = &head[k * n..];
            let rows_below = tail[..(n - k - 1) * n].chunks_exact_mut(n);
            for (i, row_i) in rows_below.enumerate().map(|(d, row)| (k + 1 + d, row)) {
                let rki = row_k[i];
                if rki != 0.0 {
                    axpy(-rki, &row_k[i..], &mut row_i[i..]);
                }
            }
        }
        Ok(())
    }

    /// L = Rᵀ (for the forward substitutions, whose rows are R's columns).
    fn transpose_r(&mut self) {
        let n = self.n;
        for i in 0..n {
            for j in i..n {
                self.l[j * n + i] = self.r[i * n + j];
            }
        }
    }

    /// y = R⁻ᵀ y in place (forward substitution with L = Rᵀ from row `from`; the entries
    /// before it are zero).
    fn solve_rt(l: &[Real], n: usize, from: usize, y: &mut [Real]) {
        for j in from..n {
            let row = &l[j * n..(j + 1) * n];
            y[j] = (y[j] - dot(&row[from..j], &y[from..j])) / row[j];
        }
    }

    /// x = R⁻¹ u by back substitution with the rows of R.
    fn solve_r(r: &[Real], n: usize, u: &[Real], x: &mut [Real]) {
        for k in (0..n).rev() {
            let row = &r[k * n..(k + 1) * n];
            x[k] = (u[k] - dot(&row[k + 1..], &x[k + 1..n])) / row[k];
        }
    }

    /// x₀ = −R⁻¹ R⁻ᵀ f.
    fn unconstrained(&mut self, f: &DVec) {
        let n = self.n;
        let v = &mut self.scratch[..n];
        v.copy_from_slice(f.as_slice());
        Self::solve_rt(&self.l, n, 0, v);
        for e in v.iter_mut() {
            *e = -*e;
        }
        Self::solve_r(&self.r, n, v, &mut self.x_free[..n]);
    }

    /// Computes row i of M = A R⁻¹ if it is not yet: m_iᵀ = R⁻ᵀ a_iᵀ by forward substitution
    /// from the row's first non-zero (before it m_i is zero; for a bound on x_k, a scaled
    /// row k of R⁻¹).
    fn ensure_m_row(&mut self, i: usize) {
        if self.m_ready[i] {
            return;
        }
        let n = self.n;
        let (cols, vals) = self.rows.row(i);
        let out = &mut self.m[i * n..(i + 1) * n];
        out.fill(0.0);
        let first = cols.first().copied().unwrap_or(n);
        for (&k, &v) in cols.iter().zip(vals) {
            out[k] = v;
        }
        Self::solve_rt(&self.l, n, first, out);
        self.m_first[i] = first;
        self.m_ready[i] = true;
    }

    /// m_i · m_j.
    #[inline]
    fn m_dot(&self, i: usize, j: usize) -> Real {
        let n = self.n;
        let from = self.m_first[i].max(self.m_first[j]);
        dot(
            &self.m[i * n + from..(i + 1) * n],
            &self.m[j * n + from..(j + 1) * n],
        )
    }

    /// Adds row j to the working set with λ_j = 0; false when it depends linearly on the
    /// rows already there (the factor's last pivot is then zero).
    fn add(&mut self, j: usize, settings: &DaqpSettings) -> bool {
        self.ensure_m_row(j);
        let q = self.work.len();
        // (With n rows already, a row is dependent whatever its rounded pivot says.)
        let full = q >= self.n;
        for k in 0..q {
            self.scratch[k] = self.m_dot(self.work[k], j);
        }
        let gjj = self.m_dot(j, j);
        let pivot = self.ldl.push(&self.scratch[..q], gjj);
        self.work.push(j);
        self.in_work[j] = true;
        self.lambda[q] = 0.0;
        // d_j = b_j − a_j x₀.
        self.minus_d[q] = -(self.rows.b[j] - self.rows.times(j, &self.x_free));
        !full && pivot > settings.singular_tolerance * gjj
    }

    /// Removes position k of the working set.
    fn remove(&mut self, k: usize) {
        let q = self.work.len();
        self.ldl.remove(k);
        let row = self.work.remove(k);
        self.in_work[row] = false;
        self.lambda.copy_within(k + 1..q, k);
        self.minus_d.copy_within(k + 1..q, k);
        self.fwd_valid = self.fwd_valid.min(k);
    }

    fn clear_work(&mut self) {
        for &r in &self.work {
            self.in_work[r] = false;
        }
        self.work.clear();
        self.ldl.len = 0;
        self.fwd_valid = 0;
    }

    /// λ* = −(M_W M_Wᵀ)⁻¹ d_W from the factor (the forward substitution only from the first
    /// row that changed).
    fn solve_lambda_star(&mut self) {
        let q = self.work.len();
        self.ldl
            .forward(&self.minus_d[..q], &mut self.fwd[..q], self.fwd_valid);
        self.fwd_valid = q;
        self.ldl
            .backward(&self.fwd[..q], &mut self.lambda_star[..q]);
    }

    /// When λ* has negative entries, steps λ towards λ* until the first multiplier reaches
    /// zero and returns its position (ties: the most negative λ*).
    fn blocking(&mut self, settings: &DaqpSettings) -> Option<usize> {
        let q = self.work.len();
        let scale = 1.0
            + self.lambda_star[..q]
                .iter()
                .fold(0.0, |m: Real, v| m.max(v.abs()));
        let floor = -settings.dual_tolerance * scale;
        let mut best: Option<(usize, Real, Real)> = None;
        for k in 0..q {
            let star = self.lambda_star[k];
            if star >= floor {
                continue;
            }
            let now = self.lambda[k].max(0.0);
            let t = now / (now - star);
            let better = match best {
                None => true,
                Some((_, bt, bs)) => t < bt || (t == bt && star < bs),
            };
            if better {
                best = Some((k, t, star));
            }
        }
        let (k, t, _) = best?;
        for i in 0..q {
            let now = self.lambda[i];
            self.lambda[i] = now + t * (self.lambda_star[i] - now);
        }
        self.lambda[k] = 0.0;
        Some(k)
    }

    /// λ = λ* (kept as it is, small negatives within the dual tolerance included, so that
    /// the working set's rows hold as equalities at the primal point).
    fn accept_lambda_star(&mut self) {
        let q = self.work.len();
        self.lambda[..q].copy_from_slice(&self.lambda_star[..q]);
    }

    /// u = −M_Wᵀ λ and x = x₀ + R⁻¹ u; returns ‖u‖².
    fn primal_point(&mut self) -> Real {
        let n = self.n;
        let u = &mut self.u[..n];
        u.fill(0.0);
        for (k, &row) in self.work.iter().enumerate() {
            let l = self.lambda[k];
            if l != 0.0 {
                let from = self.m_first[row];
                axpy(-l, &self.m[row * n + from..(row + 1) * n], &mut u[from..]);
            }
        }
        let x = &mut self.x[..n];
        Self::solve_r(&self.r, n, u, x);
        for (xi, x0) in x.iter_mut().zip(&self.x_free) {
            *xi += x0;
        }
        dot(u, u)
    }

    /// Records every row's slack at x and returns the row outside the working set that x
    /// violates most (by distance, (a_i x − b_i) / ‖a_i‖), if any beyond the tolerance
    /// (rejected rows and rows of the working set only set `rejected_violated`).
    fn most_violated(&mut self) -> Option<usize> {
        let rows = &self.rows;
        let (m, stride) = (rows.len(), rows.n);
        let x = &self.x[..self.n];
        let (mut worst, mut worst_distance) = (None, 0.0);
        let (mut rejected, mut work) = (false, false);
        for i in 0..m {
            let ([c0, c1], [v0, v1]) = (rows.pair_col[i], rows.pair_val[i]);
            let ax = if rows.count[i] <= 2 {
                v0 * x[c0] + v1 * x[c1]
            } else {
                let base = i * stride;
                (base..base + rows.count[i])
                    .map(|k| rows.val[k] * x[rows.col[k]])
                    .sum()
            };
            let s = rows.b[i] - ax;
            self.slack[i] = s;
            if -s <= rows.threshold[i] {
                continue;
            }
            if self.in_work[i] || self.rejected[i] {
                rejected = true;
                work |= self.in_work[i];
                continue;
            }
            let distance = -s * rows.inv_norm[i];
            if worst.is_none() || distance > worst_distance {
                (worst, worst_distance) = (Some(i), distance);
            }
        }
        self.rejected_violated = rejected;
        self.work_violated = work;
        worst
    }

    /// The dependent case. The dual objective is linear along the null-space direction p
    /// (p_last = 1, M_Wᵀ p = 0), with slope dᵀp: λ steps along p when that is negative,
    /// along −p otherwise, until a multiplier reaches zero, and that row leaves (when it is
    /// not the dependent row itself, that row is factored again). When dᵀp < 0 and no
    /// multiplier decreases along p, the dual is unbounded: the infeasibility certificate
    /// is checked. Returns whether the working set is still dependent.
    fn step_singular(&mut self, settings: &DaqpSettings) -> Result<bool, DaqpStatus> {
        let q = self.work.len();
        self.ldl.null_direction(&mut self.lambda_star[..q]);
        self.refine_null_direction();
        let p = &self.lambda_star[..q];
        // d = −minus_d.
        let slope: Real = -dot(p, &self.minus_d[..q]);
        let sign = if slope < 0.0 { 1.0 } else { -1.0 };
        // Entries at the rounding level of the largest are zeros.
        let floor = -NULL_TOLERANCE * p.iter().fold(1.0, |m: Real, v| m.max(v.abs()));
        let mut best: Option<(usize, Real)> = None;
        for (k, &pk) in p.iter().enumerate() {
            let v = sign * pk;
            if v < floor {
                let t = self.lambda[k].max(0.0) / -v;
                if best.is_none_or(|(_, bt)| t < bt) {
                    best = Some((k, t));
                }
            }
        }
        let Some((k, t)) = best else {
            return Err(if self.certifies_infeasibility(settings) {
                DaqpStatus::Infeasible
            } else {
                DaqpStatus::Degenerate
            });
        };
        for i in 0..q {
            self.lambda[i] += sign * t * self.lambda_star[i];
        }
        self.lambda[k] = 0.0;
        let (last, lambda_last) = (self.work[q - 1], self.lambda[q - 1]);
        self.ldl.pop();
        self.work.pop();
        self.in_work[last] = false;
        if k == q - 1 {
            // The dependent row itself leaves; the rest is factored already. At once (no
            // step): it would be the most violated again and again, so it stays out.
            self.rejected[last] |= t == 0.0;
            self.fwd_valid = self.fwd_valid.min(q - 1);
            return Ok(false);
        }
        self.remove(k);
        let independent = self.add(last, settings);
        let q = self.work.len();
        self.lambda[q - 1] = lambda_last;
        self.fwd_valid = self.fwd_valid.min(q - 1);
        Ok(!independent)
    }

    /// Two rounds of iterative refinement of the null-space direction p (in `lambda_star`):
    /// with r = M_Wᵀ p (zero in exact arithmetic), p_W' −= (M_W' M_W'ᵀ)⁻¹ M_W' r over the
    /// rows W' before the dependent one (whose factor is exact). The direction from the
    /// factor alone carries the error of cond(M_W' M_W'ᵀ) = cond(M_W')².
    fn refine_null_direction(&mut self) {
        let (n, q) = (self.n, self.work.len());
        for _ in 0..2 {
            let r = &mut self.u[..n];
            r.fill(0.0);
            for (k, &row) in self.work.iter().enumerate() {
                let p = self.lambda_star[k];
                let from = self.m_first[row];
                let m = &self.m[row * n..(row + 1) * n];
                for j in from..n {
                    r[j] += p * m[j];
                }
            }
            for (k, &row) in self.work[..q - 1].iter().enumerate() {
                let from = self.m_first[row];
                self.null_rhs[k] = dot(&self.m[row * n + from..(row + 1) * n], &r[from..]);
            }
            self.ldl.len = q - 1;
            self.ldl
                .forward(&self.null_rhs[..q - 1], &mut self.null_fwd[..q - 1], 0);
            self.ldl
                .backward(&self.null_fwd[..q - 1], &mut self.null_rhs[..q - 1]);
            self.ldl.len = q;
            for k in 0..q - 1 {
                self.lambda_star[k] -= self.null_rhs[k];
            }
        }
    }

    /// Whether p (in `lambda_star`, p ≥ 0) proves the rows infeasible: b_Wᵀ p < 0 and
    /// r = A_Wᵀ p ≈ 0, checked in x. Every feasible x has rᵀx ≤ b_Wᵀp, so ‖x‖₁ ≥ |b_Wᵀp| / ‖r‖∞:
    /// accepted when that radius exceeds the scale of the last iterate, 1 + ‖x‖∞, by the
    /// factor 1 / [`CERTIFICATE_TOLERANCE`].
    fn certifies_infeasibility(&mut self, settings: &DaqpSettings) -> bool {
        let n = self.n;
        let combo = &mut self.u[..n];
        combo.fill(0.0);
        let (mut bp, mut b_scale) = (0.0, 0.0);
        for (k, &row) in self.work.iter().enumerate() {
            let p = self.lambda_star[k];
            let (cols, vals) = self.rows.row(row);
            for (&c, &v) in cols.iter().zip(vals) {
                combo[c] += p * v;
            }
            bp += p * self.rows.b[row];
            b_scale += (p * self.rows.b[row]).abs();
        }
        let amax = |v: &[Real]| v.iter().fold(0.0, |m: Real, v| m.max(v.abs()));
        let residual = amax(combo);
        let scale = 1.0 + amax(&self.x[..n]);
        bp < -settings.primal_tolerance * (1.0 + b_scale)
            && residual * scale <= CERTIFICATE_TOLERANCE * -bp
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The LDLᵀ factor of G = V Vᵀ (V's rows the given vectors) from scratch.
    fn fresh(rows: &[Vec<Real>]) -> Ldl {
        let mut ldl = Ldl::default();
        // Room for any number of rows of this dimension (and one dependent).
        ldl.reset(rows.len().max(rows.first().map_or(0, Vec::len)) + 1);
        for (q, r) in rows.iter().enumerate() {
            let g: Vec<Real> = rows[..q].iter().map(|o| dot(o, r)).collect();
            ldl.push(&g, dot(r, r));
        }
        ldl
    }

    /// L D Lᵀ of the factor, entry (i, j).
    fn product(ldl: &Ldl, i: usize, j: usize) -> Real {
        let mut s = 0.0;
        for k in 0..=i.min(j) {
            let li = if k == i { 1.0 } else { ldl.at(i, k) };
            let lj = if k == j { 1.0 } else { ldl.at(j, k) };
            s += li * ldl.d[k] * lj;
        }
        s
    }

    /// The updated factor `a` reproduces the Gram matrix of `rows` (backward error 1e-12
    /// of its largest entry) and equals the fresh factor `b` entry by entry (to 1e-9 of
    /// the largest pivot for D, 1e-7 for L: near-dependent random rows make single entries
    /// sensitive).
    fn assert_same(a: &Ldl, b: &Ldl, rows: &[Vec<Real>], what: &str) {
        assert_eq!(a.len, b.len, "{what}");
        let gmax = rows.iter().map(|r| dot(r, r)).fold(0.0, Real::max);
        let dmax = b.d[..b.len].iter().fold(0.0, |m: Real, v| m.max(v.abs()));
        for r in 0..a.len {
            assert!(
                (a.d[r] - b.d[r]).abs() < 1e-9 * dmax,
                "{what}: D[{r}] {} vs {}",
                a.d[r],
                b.d[r]
            );
            for c in 0..=r {
                let g = dot(&rows[r], &rows[c]);
                let e = (product(a, r, c) - g).abs();
                assert!(e < 1e-12 * gmax, "{what}: (L D Lᵀ − G)[{r}][{c}] = {e:e}");
                if c < r {
                    let (x, y) = (a.at(r, c), b.at(r, c));
                    assert!(
                        (x - y).abs() < 1e-7 * (1.0 + y.abs()),
                        "{what}: L[{r}][{c}] {x} vs {y}"
                    );
                }
            }
        }
    }

    /// Appending rows one at a time gives the factor of the whole Gram matrix (checked
    /// against L D Lᵀ = G), and removing any row by the rank-one update gives the fresh
    /// factor of the remaining rows.
    #[test]
    fn ldl_add_and_remove_match_a_fresh_factorisation() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for case in 0..200 {
            let dim = 3 + case % 12;
            let q = 1 + case % dim;
            let rows: Vec<Vec<Real>> = (0..q)
                .map(|_| (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect())
                .collect();
            let ldl = fresh(&rows);
            assert_same(&ldl, &fresh(&rows), &rows, &format!("case {case}: fresh"));
            // Remove each row in turn, and a sequence of removals.
            for k in 0..q {
                let mut updated = fresh(&rows);
                updated.remove(k);
                let mut rest = rows.clone();
                rest.remove(k);
                assert_same(
                    &updated,
                    &fresh(&rest),
                    &rest,
                    &format!("case {case}: remove {k}"),
                );
            }
            // A random sequence of removals and additions.
            let mut updated = fresh(&rows);
            let mut rest = rows.clone();
            for op in 0..3 * dim {
                let add = rest.len() <= 1 || (rest.len() < dim && rng.random_bool(0.5));
                if add {
                    let extra: Vec<Real> = (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect();
                    let g: Vec<Real> = rest.iter().map(|o| dot(o, &extra)).collect();
                    updated.push(&g, dot(&extra, &extra));
                    rest.push(extra);
                } else {
                    let k = rng.random_range(0..rest.len());
                    updated.remove(k);
                    rest.remove(k);
                }
                assert_same(
                    &updated,
                    &fresh(&rest),
                    &rest,
                    &format!("case {case}: op {op}"),
                );
            }
        }
    }

    /// A row in the span of the others gets a zero pivot, and the null direction p has
    /// Σ p_k v_k = 0.
    #[test]
    fn a_dependent_row_gives_a_zero_pivot_and_its_null_direction() {
        let rows = vec![vec![1.0, 2.0, 0.0], vec![0.0, 1.0, 1.0]];
        let dependent = vec![2.0, 3.0, -1.0]; // 2·r0 − r1
        let mut ldl = fresh(&rows);
        let g: Vec<Real> = rows.iter().map(|o| dot(o, &dependent)).collect();
        let pivot = ldl.push(&g, dot(&dependent, &dependent));
        assert!(pivot.abs() < 1e-12, "{pivot}");
        let mut p = vec![0.0; 3];
        ldl.null_direction(&mut p);
        for c in 0..3 {
            let s = p[0] * rows[0][c] + p[1] * rows[1][c] + p[2] * dependent[c];
            assert!(s.abs() < 1e-12, "{p:?}");
        }
        assert!(
            (p[0] + 2.0).abs() < 1e-12 && (p[1] - 1.0).abs() < 1e-12,
            "{p:?}"
        );
    }

    /// The factorisation pieces: RᵀR = H, L = Rᵀ and x₀ = −H⁻¹ f.
    #[test]
    fn the_hessian_factor_and_the_unconstrained_minimiser() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let n = 13;
        let l = DMat::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        let h = &l * l.transpose() + DMat::identity(n, n) * 0.1;
        let f = DVec::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
        let a = DMat::zeros(0, n);
        let b = DVec::zeros(0);
        let mut s = Daqp::default();
        assert_eq!(
            s.solve(&h, &f, &a, &b, &[], &DaqpSettings::default()),
            DaqpStatus::Solved
        );
        let r = DMat::from_fn(n, n, |i, j| if j >= i { s.r[i * n + j] } else { 0.0 });
        let l = DMat::from_fn(n, n, |i, j| if j <= i { s.l[i * n + j] } else { 0.0 });
        assert!((r.transpose() * &r - &h).amax() < 1e-12 * h.amax());
        assert_eq!(l, r.transpose());
        let x = DVec::from_column_slice(s.x());
        assert!((&h * x + &f).amax() < 1e-10);
    }
}
