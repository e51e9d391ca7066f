//! Goldfarb–Idnani's dual active-set method for strictly convex dense QPs
//! `min ½ xᵀHx + fᵀx s.t. A x ≤ b` (Math. Programming 27, 1983; the structure follows
//! quadprog / eiquadprog).
//!
//! It starts at the unconstrained minimiser and adds the most violated row at a time, keeping
//! the dual feasible: every iterate is optimal for the rows active so far, and the primal
//! infeasibility decreases until no row is violated. The factors are updated by Givens
//! rotations, so an iteration costs O(n²) plus one pass over the rows: for the condensed MPC
//! QPs here (30 variables, ~100 rows, 10–20 active) a solve takes tens of microseconds where
//! an interior-point solve takes about a millisecond.
//!
//! It needs H positive definite (the MPCs' input weights make it so) and returns `None` when H
//! is not, when the rows are infeasible (no step length exists), on linearly dependent active
//! rows, or at the iteration limit: the caller then falls back to clarabel.

use crate::math::{DMat, DVec, Real};

/// Why the dual active-set solve gave up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DualFailure {
    /// H is not positive definite.
    NotPositiveDefinite,
    /// No point satisfies the rows.
    Infeasible,
    /// A row to add depends linearly on the active ones (degenerate).
    Dependent,
    /// The iteration limit was reached.
    IterationLimit,
}

/// The solution of a dual active-set solve.
#[derive(Debug, Clone)]
pub struct DualSolution {
    /// The minimiser.
    pub x: DVec,
    /// The active rows at the solution.
    pub active: Vec<usize>,
    /// Their multipliers (≥ 0).
    pub multipliers: Vec<Real>,
    /// Rows added or dropped.
    pub iterations: u32,
}

/// Applies the Givens rotation (c, s) to columns `col` and `col + 1` of `j` in place (the
/// same arithmetic as indexing entry by entry; the columns are contiguous in the
/// column-major storage, so the loop runs over two slices).
fn rotate_columns(j: &mut DMat, col: usize, c: Real, s: Real, xny: Real) {
    let n = j.nrows();
    let (left, right) = j.as_mut_slice().split_at_mut((col + 1) * n);
    let first = &mut left[col * n..];
    let second = &mut right[..n];
    for (a1, a2) in first.iter_mut().zip(second.iter_mut()) {
        let (x1, x2) = (*a1, *a2);
        *a1 = x1 * c + x2 * s;
        *a2 = xny * (x1 + *a1) - x2;
    }
}

/// Slack of row `i` at `x`: b_i − A_i x (≥ 0 when satisfied), read from column `i` of
/// `at` = Aᵀ (a row of the column-major A is strided, a column of Aᵀ is not, and the dot
/// product is the same).
#[inline]
fn slack(at: &DMat, b: &DVec, x: &DVec, i: usize) -> Real {
    b[i] - at.column(i).dot(x)
}

/// The inactive row most violated at `x` (relative to its tolerance `tol`·(1 + |b_i|)).
#[inline]
fn most_violated(at: &DMat, b: &DVec, x: &DVec, is_active: &[bool], tol: Real) -> Option<usize> {
    let mut worst: Option<(usize, Real)> = None;
    for (i, _) in is_active.iter().enumerate().filter(|(_, &on)| !on) {
        let s = slack(at, b, x, i);
        if s < -(tol * (1.0 + b[i].abs())) && worst.is_none_or(|(_, w)| s < w) {
            worst = Some((i, s));
        }
    }
    worst.map(|(p, _)| p)
}

/// The dual direction r = R⁻¹ d₁ (back substitution on the first `q` rows of R).
#[inline]
fn dual_direction(r: &DMat, d: &DVec, q: usize) -> DVec {
    let mut rr = DVec::zeros(q);
    for i in (0..q).rev() {
        let mut sum = d[i];
        for k in i + 1..q {
            sum -= r[(i, k)] * rr[k];
        }
        rr[i] = sum / r[(i, i)];
    }
    rr
}

/// The partial step: the first active multiplier to reach zero along `rr` (its step
/// length, infinite when none does, and its index).
#[inline]
fn partial_step(u: &[Real], rr: &DVec) -> (Real, Option<usize>) {
    let mut t1 = Real::INFINITY;
    let mut drop: Option<usize> = None;
    for k in 0..rr.len() {
        if rr[k] > 0.0 && u[k] / rr[k] < t1 {
            t1 = u[k] / rr[k];
            drop = Some(k);
        }
    }
    (t1, drop)
}

/// Adds a row to the `q` active ones: rotates `d` = Jᵀ n_p so that only its first q + 1
/// entries are non-zero (rotating J's columns alike) and makes it column q of R; fails when
/// the row depends linearly on the active ones.
fn add_active(j: &mut DMat, r: &mut DMat, mut d: DVec, q: usize) -> Result<(), DualFailure> {
    let n = d.len();
    let eps = Real::EPSILON;
    for col in (q + 1..n).rev() {
        let (cc, ss) = (d[col - 1], d[col]);
        let h = cc.hypot(ss);
        if h == 0.0 {
            continue;
        }
        d[col] = 0.0;
        let (mut c, mut s) = (cc / h, ss / h);
        if c < 0.0 {
            c = -c;
            s = -s;
            d[col - 1] = -h;
        } else {
            d[col - 1] = h;
        }
        let xny = s / (1.0 + c);
        rotate_columns(j, col - 1, c, s, xny);
    }
    let r_norm = (0..q).map(|i| r[(i, i)].abs()).fold(1.0, Real::max);
    if d[q].abs() <= eps * r_norm * (n as Real) {
        return Err(DualFailure::Dependent);
    }
    for i in 0..=q {
        r[(i, q)] = d[i];
    }
    Ok(())
}

/// Removes column `k` of the `q` active columns of R: shifts the later ones left and
/// restores R to upper-triangular form by Givens rotations (rotating J's columns alike).
fn drop_active(j: &mut DMat, r: &mut DMat, k: usize, q: usize) {
    let n = r.nrows();
    let q_new = q - 1;
    for col in k..q_new {
        for i in 0..n {
            r[(i, col)] = r[(i, col + 1)];
        }
    }
    for i in 0..n {
        r[(i, q_new)] = 0.0;
    }
    for col in k..q_new {
        let (cc, ss) = (r[(col, col)], r[(col + 1, col)]);
        let h = cc.hypot(ss);
        if h == 0.0 {
            continue;
        }
        let (mut c, mut s) = (cc / h, ss / h);
        r[(col + 1, col)] = 0.0;
        if c < 0.0 {
            r[(col, col)] = -h;
            c = -c;
            s = -s;
        } else {
            r[(col, col)] = h;
        }
        let xny = s / (1.0 + c);
        for m in col + 1..q_new {
            let (a1, a2) = (r[(col, m)], r[(col + 1, m)]);
            r[(col, m)] = a1 * c + a2 * s;
            r[(col + 1, m)] = xny * (a1 + r[(col, m)]) - a2;
        }
        rotate_columns(j, col, c, s, xny);
    }
}

/// Solves `min ½ xᵀHx + fᵀx s.t. A x ≤ b + tol·(1 + |b|)`.
pub fn solve(
    hessian: &DMat,
    gradient: &DVec,
    a: &DMat,
    b: &DVec,
    tol: Real,
    max_iterations: u32,
) -> Result<DualSolution, DualFailure> {
    let n = gradient.len();
    let chol = hessian
        .clone()
        .cholesky()
        .ok_or(DualFailure::NotPositiveDefinite)?;
    // J = L⁻ᵀ, so Jᵀ H J = I.
    let l = chol.l();
    let mut j = l
        .transpose()
        .try_inverse()
        .ok_or(DualFailure::NotPositiveDefinite)?;
    let mut x = chol.solve(&(-gradient));
    let mut r = DMat::zeros(n, n);
    let mut active: Vec<usize> = Vec::new();
    let mut u: Vec<Real> = Vec::new();
    let mut is_active = vec![false; b.len()];
    let eps = Real::EPSILON;
    let mut iterations = 0u32;
    let at = a.transpose();
    loop {
        let Some(p) = most_violated(&at, b, &x, &is_active, tol) else {
            return Ok(DualSolution {
                x,
                active,
                multipliers: u,
                iterations,
            });
        };
        // In GI's form n_pᵀx ≥ b_p: n_p = −A_pᵀ, and the row's violation is s = n_pᵀx − b_p.
        let np = -at.column(p);
        let mut u_plus: Real = 0.0;
        loop {
            iterations += 1;
            if iterations > max_iterations {
                return Err(DualFailure::IterationLimit);
            }
            let q = active.len();
            let d = j.transpose() * &np;
            // Primal direction z = J₂ d₂, dual direction r = R⁻¹ d₁.
            let z = j.columns(q, n - q) * d.rows(q, n - q);
            let rr = dual_direction(&r, &d, q);
            let (t1, drop) = partial_step(&u, &rr);
            // Full step: the row becomes satisfied.
            // GI's constraint value n_pᵀx + b_p = b_p − A_p x (< 0 while violated).
            let s_p = slack(&at, b, &x, p);
            let zn = z.dot(&np);
            let t2 = if z.norm() > eps * (1.0 + d.norm()) && zn > 0.0 {
                -s_p / zn
            } else {
                Real::INFINITY
            };
            let t = t1.min(t2);
            if !t.is_finite() {
                return Err(DualFailure::Infeasible);
            }
            for k in 0..q {
                u[k] -= t * rr[k];
            }
            u_plus += t;
            if t2.is_finite() {
                x += &z * t;
            }
            if t == t2 {
                add_active(&mut j, &mut r, d, q)?;
                active.push(p);
                u.push(u_plus);
                is_active[p] = true;
                break;
            }
            // Drop the row whose multiplier reached zero, and keep adding p.
            let k = drop.expect("t1 finite");
            is_active[active[k]] = false;
            active.remove(k);
            u.remove(k);
            drop_active(&mut j, &mut r, k, q);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::mpc::qp::{self, DenseQp, QpSettings};
    use rand::{Rng, SeedableRng};

    fn random_qp(rng: &mut rand_chacha::ChaCha8Rng, n: usize, rows: usize, tight: Real) -> DenseQp {
        let m = DMat::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        let hessian = &m * m.transpose() + DMat::identity(n, n) * 0.1;
        let gradient = DVec::from_fn(n, |_, _| rng.random_range(-5.0..5.0));
        let a = DMat::from_fn(rows, n, |_, _| rng.random_range(-1.0..1.0));
        let b = DVec::from_fn(rows, |_, _| rng.random_range(0.0..tight));
        DenseQp {
            hessian,
            gradient,
            a,
            b,
            lazy_rows: 0..0,
            keys: Vec::new(),
        }
    }

    /// Against clarabel (all rows, no shortcuts) on random feasible QPs (x = 0 is feasible),
    /// from loose to tight rows: the same minimiser, and the KKT conditions hold.
    #[test]
    fn matches_clarabel_on_random_qps() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let clarabel_only = QpSettings {
            constraint_generation: false,
            warm_active_set: false,
            ..QpSettings::default()
        };
        let mut active_total = 0;
        for case in 0..200 {
            let n = 1 + case % 30;
            let rows = 2 * n + case % 17;
            let tight = [0.05, 0.5, 2.0][case % 3];
            let qp = random_qp(&mut rng, n, rows, tight);
            let dual = solve(&qp.hessian, &qp.gradient, &qp.a, &qp.b, 1e-9, 500)
                .unwrap_or_else(|e| panic!("case {case}: {e:?}"));
            let reference = qp::solve(&qp, &clarabel_only);
            assert!(reference.status.usable());
            // clarabel is accurate to its 1e-7 tolerance only, which ill-conditioned cases
            // amplify in x (seen: 2.8e-5); the objectives agree closer, and the KKT check
            // below proves the dual solution optimal on its own.
            let objective = |x: &DVec| 0.5 * x.dot(&(&qp.hessian * x)) + qp.gradient.dot(x);
            let (fd, fr) = (objective(&dual.x), objective(&reference.x));
            assert!(
                fd <= fr + 1e-6 * (1.0 + fr.abs()),
                "case {case}: {fd} vs clarabel {fr}"
            );
            let err = (&dual.x - &reference.x).amax() / (1.0 + reference.x.amax());
            assert!(err < 1e-4, "case {case} (n {n}, rows {rows}): {err:.2e}");
            // KKT: H x + f + Aᵀ_W λ = 0, λ ≥ 0, every row feasible.
            let mut grad = &qp.hessian * &dual.x + &qp.gradient;
            for (&row, &lambda) in dual.active.iter().zip(&dual.multipliers) {
                assert!(lambda >= -1e-9, "case {case}: λ {lambda}");
                grad += qp.a.row(row).transpose() * lambda;
            }
            assert!(
                grad.amax() < 1e-7 * (1.0 + qp.gradient.amax()),
                "case {case}: {grad}"
            );
            let worst = (&qp.a * &dual.x - &qp.b).max();
            assert!(worst < 1e-8, "case {case}: violation {worst}");
            active_total += dual.active.len();
        }
        assert!(
            active_total > 400,
            "the rows were rarely active: {active_total}"
        );
    }

    #[test]
    fn reports_infeasible_rows_and_an_indefinite_hessian() {
        let h = DMat::identity(2, 2);
        let f = DVec::from_column_slice(&[1.0, 1.0]);
        // x₀ ≤ −1 and x₀ ≥ 1.
        let a = DMat::from_row_slice(2, 2, &[1.0, 0.0, -1.0, 0.0]);
        let b = DVec::from_column_slice(&[-1.0, -1.0]);
        assert_eq!(
            solve(&h, &f, &a, &b, 1e-9, 100).err(),
            Some(DualFailure::Infeasible)
        );
        let indefinite = DMat::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        assert_eq!(
            solve(&indefinite, &f, &a, &b, 1e-9, 100).err(),
            Some(DualFailure::NotPositiveDefinite)
        );
        // A box whose unconstrained minimiser lies outside a corner: both bounds active.
        let a = DMat::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1.0]);
        let b = DVec::from_column_slice(&[-2.0, -3.0]);
        let f = DVec::from_column_slice(&[0.0, 0.0]);
        let s = solve(&h, &f, &a, &b, 1e-12, 100).unwrap();
        assert!((s.x[0] + 2.0).abs() < 1e-12 && (s.x[1] + 3.0).abs() < 1e-12);
        assert_eq!(s.active.len(), 2);
    }
}
