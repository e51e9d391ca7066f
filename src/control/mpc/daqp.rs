//! A dual active-set solver for dense strictly convex QPs `min ½ xᵀHx + fᵀx s.t. A x ≤ b`, in
//! the class of DAQP: D. Arnström, A. Bemporad, D. Axehill, "A dual active-set solver for
//! embedded quadratic programming using recursive LDLᵀ updates", IEEE Transactions on
//! Automatic Control 67(8), 2022. The method is the paper's; the code is written here.
//!
//! The method:
//! - **Least-distance form.** With H = RᵀR (Cholesky, once per solve) and u = R x + R⁻ᵀ f the
//!   QP becomes `min ½‖u‖² s.t. M u ≤ d`, M = A R⁻¹, d = b + A H⁻¹ f = b − A x₀ (x₀ = −H⁻¹f,
//!   the unconstrained minimiser). A row with a single non-zero a_ik (a box bound on x_k) has
//!   M row a_ik · (row k of R⁻¹): a scaled copy, no product. Every M row is a combination of
//!   the rows of R⁻¹ over the row's non-zeros, computed only when the row first enters the
//!   working set; feasibility is checked in x, on the sparse rows of A.
//! - **Dual active set.** The dual `min ½ λᵀ M Mᵀ λ + dᵀλ, λ ≥ 0` is solved by a primal
//!   active-set method on the working set W: λ* solves M_W M_Wᵀ λ* = −d_W; if λ* ≥ 0 the
//!   primal point is u = −M_Wᵀ λ*, and the most violated row (by distance a_i x − b_i over
//!   ‖a_i‖) joins W, or, when none is violated, x = x₀ + R⁻¹ u is optimal (every KKT
//!   condition holds). If some λ*_i < 0, λ steps towards λ* until the first multiplier
//!   reaches zero and that row leaves W.
//! - **Recursive LDLᵀ.** M_W M_Wᵀ = L D Lᵀ is never refactored: a row joining W adds a row
//!   to L (one forward substitution), a row leaving W is a rank-one update of the trailing
//!   part (Gill, Golub, Murray and Saunders' method C1). The forward-substitution vector of
//!   λ* is kept for the rows that did not change. When a row of W is violated at what would
//!   be the solution (the factor has lost accuracy), λ gets iterative refinement.
//! - **Dependent rows and infeasibility.** A row whose pivot in D is (relatively) zero
//!   depends linearly on W; the dual is then linear along the null-space direction p of
//!   M_Wᵀ (p_j = 1 for the new row) and decreases along it. λ steps along p until a
//!   multiplier reaches zero, and that row leaves W. When no multiplier decreases (p ≥ 0)
//!   the dual is unbounded: p is a Farkas certificate (p ≥ 0, A_Wᵀ p = 0, b_Wᵀ p < 0) that
//!   no x satisfies the rows, checked in x before [`DaqpStatus::Infeasible`] is reported.
//! - **Warm start.** [`Daqp::solve`] takes a starting working set (an MPC passes the
//!   previous step's, shifted by one stage); the start is λ = 0, which is dual feasible for
//!   any W, and rows of it with λ* < 0 leave one per iteration. A start whose rows are
//!   linearly dependent is dropped (cold start).
//!
//! The solver keeps its workspace between solves ([`Daqp`]): after the first solve of a size
//! no solve allocates.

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
    #[inline]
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

    /// Solves Lᵀ out = D⁻¹ y (the second half of L D Lᵀ out = rhs, given L y = rhs).
    fn backward(&self, y: &[Real], out: &mut [Real]) {
        for k in (0..self.len).rev() {
            let later: Real = (k + 1..self.len).map(|r| self.at(r, k) * out[r]).sum();
            out[k] = y[k] / self.d[k] - later;
        }
    }

    /// The null-space direction of a factor whose last pivot is zero: Lᵀ p = e_last with
    /// p_last = 1, so that M_Wᵀ p = 0.
    fn null_direction(&self, p: &mut [Real]) {
        let q = self.len;
        p[q - 1] = 1.0;
        for k in (0..q - 1).rev() {
            p[k] = -(k + 1..q).map(|r| self.at(r, k) * p[r]).sum::<Real>();
        }
    }
}

/// Resizes `v` to at least `len` (allocating only when it grows).
fn grow(v: &mut Vec<Real>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

#[inline]
fn dot(a: &[Real], b: &[Real]) -> Real {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The rows of A in compressed sparse-row form, with b and each row's norm.
#[derive(Debug, Default)]
struct Rows {
    start: Vec<usize>,
    col: Vec<usize>,
    val: Vec<Real>,
    b: Vec<Real>,
    /// 1 / ‖a_i‖ (0 for a zero row).
    inv_norm: Vec<Real>,
}

impl Rows {
    /// Reads A and b; false on a non-finite entry.
    fn load(&mut self, a: &DMat, b: &DVec) -> bool {
        let (m, n) = a.shape();
        self.start.clear();
        self.col.clear();
        self.val.clear();
        self.b.clear();
        self.inv_norm.clear();
        // Room for a dense A: the capacity then depends on the sizes only, not on the
        // non-zeros (no allocation once a size has been seen).
        self.col.reserve(m * n);
        self.val.reserve(m * n);
        let data = a.as_slice();
        let mut finite = true;
        for i in 0..m {
            self.start.push(self.col.len());
            let mut norm2 = 0.0;
            for c in 0..n {
                let v = data[c * m + i];
                if v != 0.0 {
                    finite &= v.is_finite();
                    self.col.push(c);
                    self.val.push(v);
                    norm2 += v * v;
                }
            }
            self.inv_norm
                .push(if norm2 > 0.0 { 1.0 / norm2.sqrt() } else { 0.0 });
            finite &= b[i].is_finite();
            self.b.push(b[i]);
        }
        self.start.push(self.col.len());
        finite
    }

    fn len(&self) -> usize {
        self.b.len()
    }

    /// (columns, values) of row i.
    #[inline]
    fn row(&self, i: usize) -> (&[usize], &[Real]) {
        let (s, e) = (self.start[i], self.start[i + 1]);
        (&self.col[s..e], &self.val[s..e])
    }

    /// a_i x.
    #[inline]
    fn times(&self, i: usize, x: &[Real]) -> Real {
        let (cols, vals) = self.row(i);
        cols.iter().zip(vals).map(|(&c, v)| v * x[c]).sum()
    }
}

/// The dual active-set solver and its workspace (kept between solves: no allocation once
/// the sizes have been seen).
#[derive(Debug, Default)]
pub struct Daqp {
    n: usize,
    /// R⁻¹ (H = RᵀR), row-major n × n, upper triangular; first R itself during the
    /// factorisation.
    rinv: Vec<Real>,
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
    /// A; empty for a cold start). H must be symmetric (only its upper triangle is read).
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
        if self.most_violated(settings).is_none() {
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
            let next = self.most_violated(settings);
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

    /// Sizes the workspace, reads the rows, factors H and computes R⁻¹ and x₀.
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
        if !self.rows.load(a, b) || f.iter().any(|v| !v.is_finite()) {
            return Err(DaqpStatus::NonFinite);
        }
        let m = self.rows.len();
        grow(&mut self.rinv, n * n);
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
        self.invert_r();
        self.unconstrained(f);
        Ok(())
    }

    /// H = RᵀR (right-looking, row-major: every update is a contiguous row operation).
    fn factor(&mut self, h: &DMat, settings: &DaqpSettings) -> Result<(), DaqpStatus> {
        let n = self.n;
        let r = &mut self.r;
        let mut max_diag: Real = 0.0;
        for i in 0..n {
            for j in i..n {
                r[i * n + j] = h[(i, j)];
            }
            max_diag = max_diag.max(h[(i, i)].abs());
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
            for i in k + 1..n {
                let rki = row_k[i];
                if rki == 0.0 {
                    continue;
                }
                let row_i = &mut tail[(i - k - 1) * n..(i - k) * n];
                for j in i..n {
                    row_i[j] -= rki * row_k[j];
                }
            }
        }
        Ok(())
    }

    /// R⁻¹ row by row from the last: row k = (e_k − Σ_{l>k} R_kl · row l) / R_kk.
    fn invert_r(&mut self) {
        let n = self.n;
        let (r, rinv) = (&self.r, &mut self.rinv);
        for k in (0..n).rev() {
            let (head, tail) = rinv.split_at_mut((k + 1) * n);
            let row_k = &mut head[k * n..];
            row_k.fill(0.0);
            row_k[k] = 1.0;
            for l in k + 1..n {
                let rkl = r[k * n + l];
                if rkl == 0.0 {
                    continue;
                }
                let row_l = &tail[(l - k - 1) * n..(l - k) * n];
                for j in l..n {
                    row_k[j] -= rkl * row_l[j];
                }
            }
            let inv = 1.0 / r[k * n + k];
            for v in &mut row_k[k..] {
                *v *= inv;
            }
        }
    }

    /// x₀ = −R⁻¹ R⁻ᵀ f.
    fn unconstrained(&mut self, f: &DVec) {
        let n = self.n;
        let v = &mut self.scratch[..n];
        v.fill(0.0);
        // v = R⁻ᵀ f = Σ_k f_k (row k of R⁻¹).
        for k in 0..n {
            let fk = f[k];
            if fk != 0.0 {
                let row = &self.rinv[k * n..(k + 1) * n];
                for j in k..n {
                    v[j] += fk * row[j];
                }
            }
        }
        for k in 0..n {
            self.x_free[k] = -dot(&self.rinv[k * n + k..(k + 1) * n], &v[k..]);
        }
    }

    /// Computes row i of M = A R⁻¹ if it is not yet: Σ over the row's non-zeros a_ik · (row
    /// k of R⁻¹) (for a bound, a scaled copy of one row).
    fn ensure_m_row(&mut self, i: usize) {
        if self.m_ready[i] {
            return;
        }
        let n = self.n;
        let (cols, vals) = self.rows.row(i);
        let out = &mut self.m[i * n..(i + 1) * n];
        let first = cols.first().copied().unwrap_or(n);
        out[..first].fill(0.0);
        if let ([k], [v]) = (cols, vals) {
            let row = &self.rinv[k * n..(k + 1) * n];
            for j in *k..n {
                out[j] = v * row[j];
            }
        } else {
            out[first..].fill(0.0);
            for (&k, &v) in cols.iter().zip(vals) {
                let row = &self.rinv[k * n..(k + 1) * n];
                for j in k..n {
                    out[j] += v * row[j];
                }
            }
        }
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
            if l == 0.0 {
                continue;
            }
            let from = self.m_first[row];
            let m = &self.m[row * n..(row + 1) * n];
            for j in from..n {
                u[j] -= l * m[j];
            }
        }
        for k in 0..n {
            self.x[k] = self.x_free[k] + dot(&self.rinv[k * n + k..(k + 1) * n], &u[k..]);
        }
        dot(u, u)
    }

    /// Records every row's slack at x and returns the row outside the working set that x
    /// violates most (by distance, (a_i x − b_i) / ‖a_i‖), if any beyond the tolerance
    /// (rejected rows and rows of the working set only set `rejected_violated`).
    fn most_violated(&mut self, settings: &DaqpSettings) -> Option<usize> {
        let mut worst: Option<(usize, Real)> = None;
        let x = &self.x[..self.n];
        self.rejected_violated = false;
        self.work_violated = false;
        for i in 0..self.rows.len() {
            let b = self.rows.b[i];
            let s = b - self.rows.times(i, x);
            self.slack[i] = s;
            if -s <= settings.primal_tolerance * (1.0 + b.abs()) {
                continue;
            }
            if self.in_work[i] || self.rejected[i] {
                self.rejected_violated = true;
                self.work_violated |= self.in_work[i];
                continue;
            }
            let distance = -s * self.rows.inv_norm[i];
            if worst.is_none_or(|(_, w)| distance > w) {
                worst = Some((i, distance));
            }
        }
        worst.map(|(i, _)| i)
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

    /// The factorisation pieces: R⁻¹ R = I, RᵀR = H and x₀ = −H⁻¹ f.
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
        let rinv = DMat::from_fn(n, n, |i, j| if j >= i { s.rinv[i * n + j] } else { 0.0 });
        assert!((r.transpose() * &r - &h).amax() < 1e-12 * h.amax());
        assert!((&rinv * &r - DMat::identity(n, n)).amax() < 1e-10);
        let x = DVec::from_column_slice(s.x());
        assert!((&h * x + &f).amax() < 1e-10);
    }
}
