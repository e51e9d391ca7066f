//! The tracking QP shared by the MPCs: predicted feature coordinates S = s̄ + ΦU over the
//! horizon, cost Σ q_i ‖s_i − s*‖² + input term, input box and rate bounds, and visibility
//! rows (only those that can become active), optionally softened by one slack.

use super::qp::{DenseQp, RowKey};
use crate::math::{DMat, DVec, Real};
use serde::Deserialize;

/// What the input term of the cost penalises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputCost {
    /// ‖u‖² (for torques: eq. (40) as printed).
    Absolute,
    /// ‖Δu‖² (offset-free).
    Increment,
}

/// Cost of the tracking QP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TrackingCost {
    /// Horizon N, steps.
    pub horizon: usize,
    /// Stage feature weight.
    pub feature_weight: Real,
    /// Terminal feature weight.
    pub terminal_weight: Real,
    /// Input weight.
    pub input_weight: Real,
    /// What the input term penalises.
    pub input_cost: InputCost,
}

/// Input bounds: |u| ≤ max, |u_i − u_{i−1}| ≤ rate (if any), u_{−1} = prev.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct InputBounds {
    /// Per-input bound.
    pub max: DVec,
    /// Per-step change bound (all inputs).
    pub rate: Option<Real>,
    /// The input applied at the previous step.
    pub prev: DVec,
}

/// Visibility (38): margin ≤ s ≤ size − margin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct VisibilityBounds {
    /// Whether the rows are added.
    pub enabled: bool,
    /// Distance from the border, px.
    pub margin_px: Real,
    /// Image width and height, px.
    pub image_size_px: (u32, u32),
}

/// The condensed prediction of the visible feature coordinates over the horizon:
/// S = s̄ + Φ U with U = [τ(0); …; τ(N−1)].
pub(crate) struct Prediction {
    /// Free response s̄ (N·p).
    pub free: DVec,
    /// Φ (N·p × N·m).
    pub phi: Phi,
}

/// Φ of a [`Prediction`]: a dense matrix, or block lower-triangular Toeplitz by its
/// factors. The QP's cost is then formed from the factors instead of from Φ's N·p rows
/// (the same H and f up to rounding), and Φ itself is never formed: its rows and interval
/// sums come from the blocks (the same numbers as the dense matrix's).
pub(crate) enum Phi {
    /// Φ as it is.
    Dense(DMat),
    /// Φ by its Toeplitz factors.
    Toeplitz(ToeplitzFactors),
}

/// The factors of a block lower-triangular Toeplitz Φ: block (i, j) is C_{i−j} = L D_{i−j}
/// for j ≤ i and zero above (the KMPC: L = L̂ Ĵc Δt of the visible rows,
/// D_t = Σ_{r<t} E Aʳ B).
pub(crate) struct ToeplitzFactors {
    /// L (p × k).
    pub left: DMat,
    /// [D_0 D_1 … D_{N−1}] (k × N·m).
    pub right: DMat,
    /// [C_0 C_1 … C_{N−1}] = L [D_0 … D_{N−1}] (p × N·m).
    blocks: DMat,
    /// m, the columns of a block.
    inputs: usize,
}

impl ToeplitzFactors {
    /// The factors L (p × k) and [D_0 … D_{N−1}] (k × N·m) of blocks of m = `inputs`
    /// columns.
    pub fn new(left: DMat, right: DMat, inputs: usize) -> Self {
        assert!(
            inputs > 0 && right.ncols().is_multiple_of(inputs) && left.ncols() == right.nrows()
        );
        let blocks = &left * &right;
        Self {
            left,
            right,
            blocks,
            inputs,
        }
    }

    /// Horizon N, the blocks' rows p and columns m.
    fn shape(&self) -> (usize, usize, usize) {
        let (p, nm) = self.blocks.shape();
        (nm / self.inputs, p, self.inputs)
    }
}

impl Phi {
    /// Φ as a dense matrix (for the QP dump and tests).
    pub fn to_dense(&self) -> DMat {
        match self {
            Phi::Dense(phi) => phi.clone(),
            Phi::Toeplitz(t) => {
                let (n, p, m) = t.shape();
                let mut phi = DMat::zeros(n * p, n * m);
                for i in 0..n {
                    for j in 0..=i {
                        phi.view_mut((i * p, j * m), (p, m))
                            .copy_from(&t.blocks.columns((i - j) * m, m));
                    }
                }
                phi
            }
        }
    }

    /// Φ u.
    pub fn apply(&self, u: &DVec) -> DVec {
        match self {
            Phi::Dense(phi) => phi * u,
            Phi::Toeplitz(_) => self.to_dense() * u,
        }
    }

    /// `sign` × row r of Φ into `out` (N·m entries, every one written).
    fn signed_row(&self, r: usize, sign: Real, out: &mut [Real]) {
        match self {
            Phi::Dense(phi) => {
                for (c, v) in out.iter_mut().enumerate() {
                    *v = sign * phi[(r, c)];
                }
            }
            Phi::Toeplitz(t) => {
                let (_, p, m) = t.shape();
                let (i, coordinate) = (r / p, r % p);
                let blocks = t.blocks.as_slice(); // column-major, p rows
                for (j, out_block) in out.chunks_exact_mut(m).enumerate() {
                    if j <= i {
                        let base = (i - j) * m * p + coordinate;
                        for (u, v) in out_block.iter_mut().enumerate() {
                            *v = sign * blocks[base + u * p];
                        }
                    } else {
                        out_block.fill(sign * 0.0);
                    }
                }
            }
        }
    }

    /// For every row r of Φ: Σ_c Φ_rc mid_c and Σ_c |Φ_rc| half_c, each summed over c in
    /// order from the neutral element of `Iterator::sum` (the same sums, to the last bit,
    /// as summing row r alone). The Toeplitz form skips the zero blocks above the diagonal,
    /// which changes at most the sign of a zero sum.
    fn interval_sums(&self, mid: &[Real], half: &[Real]) -> (Vec<Real>, Vec<Real>) {
        let zero: Real = std::iter::empty::<Real>().sum();
        match self {
            Phi::Dense(phi) => {
                let rows = phi.nrows();
                let (mut centre, mut reach) = (vec![zero; rows], vec![zero; rows]);
                for ((column, &m), &h) in
                    phi.as_slice().chunks_exact(rows.max(1)).zip(mid).zip(half)
                {
                    for ((c, r), &v) in centre.iter_mut().zip(reach.iter_mut()).zip(column) {
                        *c += v * m;
                        *r += v.abs() * h;
                    }
                }
                (centre, reach)
            }
            Phi::Toeplitz(t) => {
                let (n, p, m) = t.shape();
                let (mut centre, mut reach) = (vec![zero; n * p], vec![zero; n * p]);
                let blocks = t.blocks.as_slice(); // column-major, p rows
                let rows = centre.chunks_exact_mut(p).zip(reach.chunks_exact_mut(p));
                for (i, (c_out, r_out)) in rows.enumerate() {
                    // Columns in order: block j = 0..=i of row block i is C_{i−j}.
                    for j in 0..=i {
                        let block = &blocks[(i - j) * m * p..][..m * p];
                        let (mids, halves) = (&mid[j * m..][..m], &half[j * m..][..m]);
                        for ((column, &mc), &hc) in block.chunks_exact(p).zip(mids).zip(halves) {
                            let out = c_out.iter_mut().zip(r_out.iter_mut());
                            for ((c, r), &v) in out.zip(column) {
                                *c += v * mc;
                                *r += v.abs() * hc;
                            }
                        }
                    }
                }
                (centre, reach)
            }
        }
    }
}

/// The condensed QP for the target `s_des`: one vector of p outputs for every step, or
/// N·p entries (a target per step). With `slack_weight`, visibility rows get one shared slack ε ≥ 0 (the
/// last variable) penalised by w·(ε + ε²). Returns the QP and the number of visibility rows.
pub(crate) fn build_qp(
    cost: &TrackingCost,
    pred: &Prediction,
    s_des: &DVec,
    bounds: &InputBounds,
    vis: &VisibilityBounds,
    slack_weight: Option<Real>,
) -> (DenseQp, usize) {
    let n = cost.horizon;
    let m = bounds.prev.len();
    let p = pred.free.len() / n;
    assert!(
        s_des.len() == p || s_des.len() == n * p,
        "target has {} entries for {p} outputs over {n} steps",
        s_des.len()
    );
    let nu = n * m;
    let nv = nu + usize::from(slack_weight.is_some());
    let (h, f) = cost_terms(cost, pred, s_des, &bounds.prev, slack_weight, nv);
    // The input rows (box and rate, both sides), some visibility rows and the slack's.
    let mut rows = Rows::new(nv, 4 * nu + p + 1);
    input_rows(&mut rows, bounds, n);
    let lazy_start = rows.len();
    let vis_rows = if vis.enabled {
        visibility_rows(&mut rows, vis, pred, bounds, n, slack_weight.is_some())
    } else {
        0
    };
    let lazy_rows = lazy_start..rows.len();
    if slack_weight.is_some() {
        rows.push(0.0, key(3, 0, 0, false))[nu] = -1.0;
    }
    let (a, b, keys) = rows.finish();
    (
        DenseQp {
            hessian: h,
            gradient: f,
            a,
            b,
            lazy_rows,
            keys,
        },
        vis_rows,
    )
}

/// The key of a row: its family (0 input box, 1 input rate, 2 visibility, 3 slack), step
/// and index, and which side it bounds.
#[inline]
fn key(family: u8, step: usize, index: usize, upper: bool) -> RowKey {
    RowKey {
        family,
        step: step as u32,
        index: index as u32,
        upper,
    }
}

/// The Hessian and gradient (H, f) over the `nv` variables of the cost
/// Σ_i q_i ‖s_i − s_d‖² + input term (+ the slack's penalty with `slack_weight`).
fn cost_terms(
    cost: &TrackingCost,
    pred: &Prediction,
    s_des: &DVec,
    tau_prev: &DVec,
    slack_weight: Option<Real>,
    nv: usize,
) -> (DMat, DVec) {
    let n = cost.horizon;
    let m = tau_prev.len();
    let p = pred.free.len() / n;
    let nu = n * m;
    let mut target = pred.free.clone();
    for i in 0..n {
        let mut blk = target.rows_mut(i * p, p);
        if s_des.len() == p {
            blk -= s_des;
        } else {
            blk -= s_des.rows(i * p, p);
        }
    }
    let mut h = DMat::zeros(nv, nv);
    let mut f = DVec::zeros(nv);
    match &pred.phi {
        Phi::Toeplitz(factors) => {
            let weights = (cost.feature_weight, cost.terminal_weight);
            toeplitz_products(factors, weights, &target, &mut h, &mut f);
        }
        Phi::Dense(phi) => {
            let mut q_diag = DVec::from_element(n * p, cost.feature_weight);
            q_diag.rows_mut((n - 1) * p, p).fill(cost.terminal_weight);
            let qphi = weighted_rows(&q_diag, phi);
            let hu = phi.transpose() * &qphi * 2.0;
            h.view_mut((0, 0), (nu, nu)).copy_from(&hu);
            transposed_times(&qphi, &target, f.rows_mut(0, nu).as_mut_slice());
        }
    }
    for v in f.rows_mut(0, nu).iter_mut() {
        *v *= 2.0;
    }
    add_input_cost(&mut h, &mut f, cost, tau_prev);
    if let Some(w) = slack_weight {
        h[(nu, nu)] = 2.0 * w;
        f[nu] = w;
    }
    (h, f)
}

/// 2 ΦᵀQΦ into the leading N·m × N·m block of `h` and ΦᵀQt into the leading N·m entries
/// of `f`, for Φ block lower-triangular Toeplitz with blocks L D_t (see
/// [`ToeplitzFactors`]) and Q = diag(q_i I_p) with q_i = w for i < N − 1 and w_T for the
/// terminal step (`weights` = (w, w_T)).
///
/// With the m × m blocks G_{a,b} = D_aᵀ (LᵀL) D_b, block (j, k ≥ j) of ΦᵀQΦ is
/// Σ_{i ≥ k} q_i G_{i−j, i−k} = w Σ_{t ≤ N−2−k} G_{t+d, t} + w_T G_{N−1−j, N−1−k} with
/// d = k − j (a running sum along each block diagonal), and block j of ΦᵀQt is
/// Σ_{i ≥ j} q_i D_{i−j}ᵀ (Lᵀ t_i). For the KMPC (N = 15, p = 8 coordinates, k = m = 2)
/// that is ≈ 3 k multiply-adds, whatever the number of features, instead of ≈ 108 k for
/// ΦᵀQΦ from Φ's rows.
fn toeplitz_products(
    factors: &ToeplitzFactors,
    weights: (Real, Real),
    t: &DVec,
    h: &mut DMat,
    f: &mut DVec,
) {
    let (w, w_terminal) = weights;
    let (left, right) = (&factors.left, &factors.right);
    let (p, k_dim, nm) = (left.nrows(), left.ncols(), right.ncols());
    let n = t.len() / p;
    let m = nm / n;
    let kd = left.tr_mul(left) * right; // (LᵀL) [D_0 … D_{N−1}]
    let (d_all, kd_all) = (right.as_slice(), kd.as_slice());
    let dot = |x: &[Real], y: &[Real]| x.iter().zip(y).map(|(a, b)| a * b).sum::<Real>();
    // G_{a,b}[u][v] for a ≥ b (column a·m + u of D against column b·m + v of K D),
    // row-major m × m at (a(a+1)/2 + b)·m².
    let mm = m * m;
    let at = |a: usize, b: usize| (a * (a + 1) / 2 + b) * mm;
    let mut gram = vec![0.0; at(n, 0)];
    for a in 0..n {
        let d_a = &d_all[a * m * k_dim..(a + 1) * m * k_dim];
        for b in 0..=a {
            let kd_b = &kd_all[b * m * k_dim..(b + 1) * m * k_dim];
            let g = &mut gram[at(a, b)..at(a, b) + mm];
            for (u, x) in d_a.chunks_exact(k_dim).enumerate() {
                for (v, y) in kd_b.chunks_exact(k_dim).enumerate() {
                    g[u * m + v] = dot(x, y);
                }
            }
        }
    }
    let rows = h.nrows();
    let h_all = h.as_mut_slice(); // column-major
    let mut diagonal = vec![0.0; mm]; // Σ_{t ≤ N−2−k} G_{t+d, t}, row-major
    for d in 0..n {
        diagonal.fill(0.0);
        for k in (d..n).rev() {
            let j = k - d;
            if k + 2 <= n {
                let t = n - 2 - k;
                for (sum, g) in diagonal
                    .iter_mut()
                    .zip(&gram[at(t + d, t)..at(t + d, t) + mm])
                {
                    *sum += g;
                }
            }
            let terminal = &gram[at(n - 1 - j, n - 1 - k)..at(n - 1 - j, n - 1 - k) + mm];
            for u in 0..m {
                let (r, sums, ends) = (j * m + u, &diagonal[u * m..][..m], &terminal[u * m..][..m]);
                for (v, (sum, end)) in sums.iter().zip(ends).enumerate() {
                    let value = 2.0 * (w * sum + w_terminal * end);
                    let c = k * m + v;
                    h_all[c * rows + r] = value;
                    h_all[r * rows + c] = value;
                }
            }
        }
    }
    // Block j of ΦᵀQt: w Σ_{j ≤ i ≤ N−2} D_{i−j}ᵀ y_i + w_T D_{N−1−j}ᵀ y_{N−1} with
    // y_i = Lᵀ t_i; entry (t·m + u, i) of Dᵀ Y is D_t[:, u] · y_i.
    let targets = DMat::from_column_slice(p, n, t.as_slice());
    let dy = right.tr_mul(&left.tr_mul(&targets));
    for j in 0..n {
        for u in 0..m {
            let stages: Real = (j..n - 1).map(|i| dy[((i - j) * m + u, i)]).sum();
            f[j * m + u] = w * stages + w_terminal * dy[((n - 1 - j) * m + u, n - 1)];
        }
    }
}

/// diag(q) Φ, column by column (the products q_r Φ_rc of `DMat::from_fn`, each column a
/// contiguous slice).
fn weighted_rows(q: &DVec, phi: &DMat) -> DMat {
    let mut out = phi.clone();
    let rows = phi.nrows().max(1);
    let q = q.as_slice();
    for column in out.as_mut_slice().chunks_exact_mut(rows) {
        for (v, w) in column.iter_mut().zip(q) {
            *v *= w;
        }
    }
    out
}

/// out = Mᵀ t with the arithmetic of nalgebra's `m.transpose() * t` (for one column:
/// out_c = M_0c t_0, then out_c = M_rc t_r + out_c for r = 1, 2, …), reading each column
/// of M as a contiguous slice instead of copying the transpose.
fn transposed_times(m: &DMat, t: &DVec, out: &mut [Real]) {
    let rows = m.nrows();
    assert!(rows > 0 && t.len() == rows && out.len() == m.ncols());
    let t = t.as_slice();
    for (o, column) in out.iter_mut().zip(m.as_slice().chunks_exact(rows)) {
        let mut acc = column[0] * t[0];
        for (v, tr) in column[1..].iter().zip(&t[1..]) {
            acc += v * tr;
        }
        *o = acc;
    }
}

/// Adds the input term of the cost to H and f.
fn add_input_cost(h: &mut DMat, f: &mut DVec, cost: &TrackingCost, tau_prev: &DVec) {
    let (n, m) = (cost.horizon, tau_prev.len());
    let nu = n * m;
    let g = cost.input_weight;
    match cost.input_cost {
        InputCost::Absolute => {
            for k in 0..nu {
                h[(k, k)] += 2.0 * g;
            }
        }
        InputCost::Increment => {
            // Σ_i ‖τ_i − τ_{i−1}‖², τ_{−1} = τ_prev: DᵀD is tridiagonal per joint.
            for i in 0..n {
                for j in 0..m {
                    let k = i * m + j;
                    h[(k, k)] += 2.0 * g * if i + 1 < n { 2.0 } else { 1.0 };
                    if i + 1 < n {
                        h[(k, k + m)] -= 2.0 * g;
                        h[(k + m, k)] -= 2.0 * g;
                    }
                }
            }
            for j in 0..m {
                f[j] -= 2.0 * g * tau_prev[j];
            }
        }
    }
}

/// The input rows over the `n` steps: (39a) |u| ≤ u_max and (39b) |u_i − u_{i−1}| ≤ Δu_max.
fn input_rows(rows: &mut Rows, bounds: &InputBounds, n: usize) {
    let (tau_prev, tau_max) = (&bounds.prev, &bounds.max);
    let m = tau_prev.len();
    // (39a) |u| ≤ u_max, for the steps where the rate bounds (39b) let u reach it (the
    // others cannot be active: |u_i − u_prev| ≤ (i+1)·Δu_max).
    let rate = bounds.rate.unwrap_or(Real::INFINITY);
    for i in 0..n {
        for j in 0..m {
            let reach = rate * (i + 1) as Real;
            if tau_prev[j] + reach >= tau_max[j] {
                rows.push(tau_max[j], key(0, i, j, true))[i * m + j] = 1.0;
            }
            if tau_prev[j] - reach <= -tau_max[j] {
                rows.push(tau_max[j], key(0, i, j, false))[i * m + j] = -1.0;
            }
        }
    }
    // (39b) |u_i − u_{i−1}| ≤ Δu_max.
    for i in 0..n {
        if bounds.rate.is_none() {
            break;
        }
        for j in 0..m {
            let k = i * m + j;
            let (b_up, b_down) = if i == 0 {
                (rate + tau_prev[j], rate - tau_prev[j])
            } else {
                (rate, rate)
            };
            for (bound, upper, sign) in [(b_up, true, 1.0), (b_down, false, -1.0)] {
                let row = rows.push(bound, key(1, i, j, upper));
                row[k] = sign;
                if i > 0 {
                    row[k - m] = -sign;
                }
            }
        }
    }
}

/// (38) margin ≤ s ≤ size − margin, only rows that can become active: every feasible U
/// lies in the box τ_i ∈ [τ_prev − (i+1)Δτ_max, τ_prev + (i+1)Δτ_max] ∩ [−τ_max, τ_max],
/// which bounds each predicted coordinate; rows that stay inside for the whole box are
/// dropped (exactly: they cannot be active). With `slacked`, each row subtracts the slack
/// (the last variable). Returns the number of rows added.
fn visibility_rows(
    rows: &mut Rows,
    vis: &VisibilityBounds,
    pred: &Prediction,
    bounds: &InputBounds,
    n: usize,
    slacked: bool,
) -> usize {
    let (tau_prev, tau_max) = (&bounds.prev, &bounds.max);
    let m = tau_prev.len();
    let (p, nu) = (pred.free.len() / n, n * m);
    let rate = bounds.rate.unwrap_or(Real::INFINITY);
    let mut vis_rows = 0;
    let (w, hgt) = (vis.image_size_px.0 as Real, vis.image_size_px.1 as Real);
    let margin = vis.margin_px;
    let (mid, half): (Vec<Real>, Vec<Real>) = (0..nu)
        .map(|c| {
            let (i, j) = (c / m, c % m);
            let reach = rate * (i + 1) as Real;
            let lo = (tau_prev[j] - reach).max(-tau_max[j]);
            let hi = (tau_prev[j] + reach).min(tau_max[j]);
            (0.5 * (lo + hi), 0.5 * (hi - lo).max(0.0))
        })
        .unzip();
    let (centres, reaches) = pred.phi.interval_sums(&mid, &half);
    for r in 0..n * p {
        let upper = if r % 2 == 0 { w } else { hgt } - margin;
        let lower = margin;
        let (centre, reach) = (centres[r], reaches[r]);
        let free = pred.free[r] + centre;
        let free_raw = pred.free[r];
        for (violable, bound, upper, sign) in [
            (free + reach > upper, upper - free_raw, true, 1.0),
            (free - reach < lower, free_raw - lower, false, -1.0),
        ] {
            if !violable {
                continue;
            }
            let row = rows.push(bound, key(2, r / p, r % p, upper));
            pred.phi.signed_row(r, sign, &mut row[..nu]);
            if slacked {
                row[nu] = -1.0;
            }
            vis_rows += 1;
        }
    }
    vis_rows
}

/// The constraint rows of a QP as they are built: A row after row in one buffer, b and the
/// rows' keys.
struct Rows {
    /// Variables (the row length).
    nv: usize,
    /// A, row-major.
    a: Vec<Real>,
    b: Vec<Real>,
    keys: Vec<RowKey>,
}

impl Rows {
    /// Room for `rows` rows before the buffers grow.
    fn new(nv: usize, rows: usize) -> Self {
        Self {
            nv,
            a: Vec::with_capacity(rows * nv),
            b: Vec::with_capacity(rows),
            keys: Vec::with_capacity(rows),
        }
    }

    fn len(&self) -> usize {
        self.b.len()
    }

    /// Adds a zero row `aᵀx ≤ bound` and returns its a to fill in.
    fn push(&mut self, bound: Real, key: RowKey) -> &mut [Real] {
        let start = self.a.len();
        self.a.resize(start + self.nv, 0.0);
        self.b.push(bound);
        self.keys.push(key);
        &mut self.a[start..]
    }

    /// (A, b, keys).
    fn finish(self) -> (DMat, DVec, Vec<RowKey>) {
        (
            DMat::from_row_slice(self.b.len(), self.nv, &self.a),
            DVec::from_vec(self.b),
            self.keys,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A Φ-like matrix with zero blocks, signed zeros and a spread of magnitudes.
    fn random_phi(rng: &mut rand_chacha::ChaCha8Rng, rows: usize, cols: usize) -> DMat {
        DMat::from_fn(rows, cols, |r, c| match rng.random_range(0..8) {
            0 => 0.0,
            1 => -0.0,
            2 => rng.random_range(-1e-12..1e-12),
            _ if r < c => 0.0,
            _ => rng.random_range(-50.0..50.0),
        })
    }

    /// The QP data's faster products give the values of the expressions they replace, to
    /// the last bit: diag(q) Φ of `DMat::from_fn`, (qΦ)ᵀ t and nalgebra's product, and the
    /// interval sums and their row-by-row iterator sums.
    #[test]
    fn the_qp_data_products_are_the_replaced_expressions_to_the_last_bit() {
        let bits = |m: &[Real]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
        for case in 0..30 {
            let (rows, cols) = ([120, 96, 8, 7][case % 4], [30, 31, 6, 2][case % 4]);
            let phi = random_phi(&mut rng, rows, cols);
            let q = DVec::from_fn(rows, |r, _| if r + 8 >= rows { 100.0 } else { 1.0 });
            let t = DVec::from_fn(rows, |_, _| rng.random_range(-300.0..300.0));
            let qphi = weighted_rows(&q, &phi);
            let reference = DMat::from_fn(rows, cols, |r, c| q[r] * phi[(r, c)]);
            assert_eq!(
                bits(qphi.as_slice()),
                bits(reference.as_slice()),
                "case {case}: qΦ"
            );
            let mut f = vec![0.0; cols];
            transposed_times(&qphi, &t, &mut f);
            let f_ref = qphi.transpose() * &t;
            assert_eq!(bits(&f), bits(f_ref.as_slice()), "case {case}: f");
            let mid: Vec<Real> = (0..cols).map(|_| rng.random_range(-10.0..10.0)).collect();
            let half: Vec<Real> = (0..cols).map(|_| rng.random_range(0.0..5.0)).collect();
            let (centre, reach) = Phi::Dense(phi.clone()).interval_sums(&mid, &half);
            for r in 0..rows {
                let c_ref: Real = (0..cols).map(|c| phi[(r, c)] * mid[c]).sum();
                let r_ref: Real = (0..cols).map(|c| phi[(r, c)].abs() * half[c]).sum();
                assert_eq!(
                    centre[r].to_bits(),
                    c_ref.to_bits(),
                    "case {case}: centre {r}"
                );
                assert_eq!(
                    reach[r].to_bits(),
                    r_ref.to_bits(),
                    "case {case}: reach {r}"
                );
            }
        }
    }

    /// The cost from the Toeplitz factors equals the cost from Φ's rows (to rounding), for
    /// horizons, feature counts, joint counts and weights of several sizes, N = 1 included.
    #[test]
    fn the_cost_from_the_toeplitz_factors_is_the_cost_from_phi() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(41);
        for case in 0..40 {
            let n = [15, 1, 2, 7][case % 4];
            let (p, k, m) = (
                [8, 2, 12, 6][case / 4 % 4],
                [2, 6, 3][case % 3],
                [2, 6, 1][case % 3],
            );
            let left = DMat::from_fn(p, k, |_, _| rng.random_range(-200.0..200.0));
            let mut right = DMat::from_fn(k, n * m, |_, _| rng.random_range(-0.02..0.02));
            if case % 2 == 0 {
                right.columns_mut(0, m).fill(0.0); // the KMPC's D_0 = 0
            }
            let blocks = &left * &right;
            let mut phi = DMat::zeros(n * p, n * m);
            for i in 0..n {
                for j in 0..=i {
                    phi.view_mut((i * p, j * m), (p, m))
                        .copy_from(&blocks.columns((i - j) * m, m));
                }
            }
            let cost = TrackingCost {
                horizon: n,
                feature_weight: rng.random_range(0.1..3.0),
                terminal_weight: rng.random_range(1.0..200.0),
                input_weight: 0.1,
                input_cost: [InputCost::Absolute, InputCost::Increment][case % 2],
            };
            let free = DVec::from_fn(n * p, |_, _| rng.random_range(0.0..1000.0));
            let s_des = DVec::from_fn(p, |_, _| rng.random_range(0.0..1000.0));
            let tau_prev = DVec::from_fn(m, |_, _| rng.random_range(-1.0..1.0));
            let nv = n * m + case % 2;
            let dense = Prediction {
                free: free.clone(),
                phi: Phi::Dense(phi.clone()),
            };
            let factored = Prediction {
                free,
                phi: Phi::Toeplitz(ToeplitzFactors::new(left, right, m)),
            };
            // Φ from the factors: the same matrix, rows and interval sums.
            assert_eq!(factored.phi.to_dense(), phi, "case {case}: Φ");
            let mid: Vec<Real> = (0..n * m).map(|_| rng.random_range(-10.0..10.0)).collect();
            let half: Vec<Real> = (0..n * m).map(|_| rng.random_range(0.0..5.0)).collect();
            assert_eq!(
                factored.phi.interval_sums(&mid, &half),
                dense.phi.interval_sums(&mid, &half),
                "case {case}: interval sums"
            );
            for r in 0..n * p {
                let (mut a, mut b) = (vec![1.0; n * m], vec![2.0; n * m]);
                factored.phi.signed_row(r, -1.0, &mut a);
                dense.phi.signed_row(r, -1.0, &mut b);
                assert_eq!(a, b, "case {case}: row {r}");
            }
            let slack = (case % 2 == 1).then_some(1e4);
            let (h_ref, f_ref) = cost_terms(&cost, &dense, &s_des, &tau_prev, slack, nv);
            let (h, f) = cost_terms(&cost, &factored, &s_des, &tau_prev, slack, nv);
            let close = |a: &[Real], b: &[Real], what: &str| {
                let scale = b.iter().fold(0.0, |s: Real, v| s.max(v.abs()));
                for (i, (x, y)) in a.iter().zip(b).enumerate() {
                    assert!(
                        (x - y).abs() <= 1e-12 * scale,
                        "case {case} (N {n}, p {p}, k {k}, m {m}): {what}[{i}] {x} vs {y}"
                    );
                }
            };
            close(h.as_slice(), h_ref.as_slice(), "H");
            close(f.as_slice(), f_ref.as_slice(), "f");
            assert_eq!(h, h.transpose(), "case {case}: H symmetric");
        }
    }
}
