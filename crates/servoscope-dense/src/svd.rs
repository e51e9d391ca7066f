//! The singular value decomposition by one-sided Jacobi rotations (Hestenes).
//!
//! For an m×n matrix with m ≥ n, the columns of W = A V are orthogonalised pairwise by plane
//! rotations accumulated in V until every pair is orthogonal to working precision; then
//! σ_j = ‖w_j‖ and u_j = w_j / σ_j. (m < n goes through Aᵀ.) One-sided Jacobi computes every
//! singular value with a small error relative to ‖A‖ (small ones included, which is what a
//! pseudo-inverse's rank decision needs) and orthonormal singular vectors, for any rank; it
//! is slower than bidiagonalisation (O(m n²) per sweep, a handful of sweeps), which does not
//! matter at the sizes here (interaction matrices, LMI blocks). A tall matrix (m > 2n, such
//! as the TP unfoldings of 200×12 up to 10⁵×12) is first factored A = QR by Householder
//! reflections and the sweeps run on R (as LAPACK's dgesvj suggests), then U = Q U_R.

use crate::{power_of_two_scale, DenseError};
use nalgebra::{DMatrix, DVector, RealField};

/// Most sweeps before giving up. Jacobi converges quadratically: the sizes here take 5 to 10.
const MAX_SWEEPS: usize = 60;

/// A thin singular value decomposition `A = U Σ Vᵀ` of an m×n matrix, k = min(m, n).
#[derive(Debug, Clone, PartialEq)]
pub struct Svd<T: RealField> {
    /// m × k, orthonormal columns. Columns of (numerically) zero singular values are an
    /// orthonormal completion.
    pub u: DMatrix<T>,
    /// The k singular values, non-negative and in descending order.
    pub singular_values: DVector<T>,
    /// k × n, orthonormal rows.
    pub v_t: DMatrix<T>,
}

/// The thin SVD of `a` by one-sided Jacobi rotations (see the module doc): singular values
/// descending, `U` and `Vᵀ` orthonormal, for any shape and rank (an empty matrix gives empty
/// factors). The matrix is first scaled by a power of two (exactly), so entries up to the
/// largest finite value do not overflow.
///
/// # Errors
/// [`DenseError::NonFinite`] if an entry is NaN or infinite; [`DenseError::NoConvergence`] if
/// the rotations have not converged after 60 sweeps (not seen on finite input).
pub fn svd<T: RealField + Copy>(a: &DMatrix<T>) -> Result<Svd<T>, DenseError> {
    let (m, n) = a.shape();
    if !a.iter().all(|x| x.is_finite()) {
        return Err(DenseError::NonFinite);
    }
    if m < n {
        let t = svd(&a.transpose())?;
        return Ok(Svd {
            u: t.v_t.transpose(),
            singular_values: t.singular_values,
            v_t: t.u.transpose(),
        });
    }
    if n == 0 {
        return Ok(Svd {
            u: DMatrix::zeros(m, 0),
            singular_values: DVector::zeros(0),
            v_t: DMatrix::zeros(0, 0),
        });
    }
    let scale = power_of_two_scale(a.amax());
    let w = a.scale(scale);
    let (u, sigma, v_t) = if m > TALL * n {
        // Tall: Householder QR first (direct, O(m n²) once), Jacobi on the n×n factor R.
        let qr = w.qr();
        let (q, r) = (qr.q(), qr.r());
        let (u_r, sigma, v_t) = jacobi(r)?;
        (q * u_r, sigma, v_t)
    } else {
        jacobi(w)?
    };
    Ok(Svd {
        u,
        singular_values: DVector::from_iterator(n, sigma.iter().map(|&s| s / scale)),
        v_t,
    })
}

/// Above this ratio of rows to columns the SVD starts with a QR factorisation: the Jacobi
/// sweeps then run on n×n instead of m×n (the TP transformation's unfoldings are 10⁵ × 12).
const TALL: usize = 2;

/// The thin SVD of `w` (m × n, m ≥ n ≥ 1, entries at most about 1) by one-sided Jacobi:
/// (U m×n, σ descending, Vᵀ n×n).
#[allow(clippy::type_complexity)]
fn jacobi<T: RealField + Copy>(
    mut w: DMatrix<T>,
) -> Result<(DMatrix<T>, Vec<T>, DMatrix<T>), DenseError> {
    let (m, n) = w.shape();
    let mut v = DMatrix::<T>::identity(n, n);
    orthogonalise_columns(&mut w, &mut v)?;
    let norms: Vec<T> = (0..n).map(|j| w.column(j).norm()).collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| {
        norms[j]
            .partial_cmp(&norms[i])
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let eps = T::default_epsilon();
    let tiny = norms[order[0]] * eps * from_usize::<T>(m);
    // U: W's columns normalised; those of (numerically) zero singular values completed.
    let mut columns: Vec<DVector<T>> = Vec::with_capacity(n);
    for &j in &order {
        if norms[j] > tiny && norms[j] > T::zero() {
            columns.push(w.column(j) / norms[j]);
        }
    }
    let rank = columns.len();
    let u_rank = if rank == 0 {
        DMatrix::zeros(m, 0)
    } else {
        DMatrix::from_columns(&columns)
    };
    let u = if rank < n {
        crate::complete_basis(&u_rank, n)
    } else {
        u_rank
    };
    let sigma = order.iter().map(|&j| norms[j]).collect();
    let v_t = DMatrix::from_fn(n, n, |r, c| v[(c, order[r])]);
    Ok((u, sigma, v_t))
}

fn from_usize<T: RealField>(n: usize) -> T {
    nalgebra::convert(n as f64)
}

/// Rotates column pairs of `w` (m × n, m ≥ n, entries at most about 1) until they are
/// orthogonal, accumulating the rotations in `v`. A pair is rotated unless
/// |w_pᵀw_q| ≤ ε ‖w_p‖ ‖w_q‖; the sweeps end when none is.
fn orthogonalise_columns<T: RealField + Copy>(
    w: &mut DMatrix<T>,
    v: &mut DMatrix<T>,
) -> Result<(), DenseError> {
    let (m, n) = w.shape();
    let eps = T::default_epsilon();
    let (one, two) = (T::one(), T::one() + T::one());
    let mut worst = T::zero();
    for _ in 0..MAX_SWEEPS {
        let mut rotated = false;
        worst = T::zero();
        for p in 0..n {
            for q in p + 1..n {
                let alpha = w.column(p).norm_squared();
                let beta = w.column(q).norm_squared();
                let gamma = w.column(p).dot(&w.column(q));
                if gamma == T::zero() || gamma.abs() <= eps * (alpha * beta).sqrt() {
                    continue;
                }
                let relative = gamma.abs() / (alpha.sqrt() * beta.sqrt());
                if relative > worst {
                    worst = relative;
                }
                let zeta = (beta - alpha) / (two * gamma);
                let sign = if zeta >= T::zero() { one } else { -one };
                let zeta2 = zeta * zeta;
                let root = if zeta2.is_finite() {
                    (one + zeta2).sqrt()
                } else {
                    zeta.abs() * (one + (one / zeta) * (one / zeta)).sqrt()
                };
                let t = sign / (zeta.abs() + root);
                if t == T::zero() {
                    continue;
                }
                rotated = true;
                let c = one / (one + t * t).sqrt();
                let s = c * t;
                rotate(w.as_mut_slice(), m, p, q, c, s);
                rotate(v.as_mut_slice(), n, p, q, c, s);
            }
        }
        if !rotated {
            return Ok(());
        }
    }
    // Still rotating after the cap: accept rounding-level leftovers only (the inner products
    // of long columns carry about √m ε of noise).
    if worst <= eps * from_usize::<T>(m).sqrt() * from_usize::<T>(100) {
        Ok(())
    } else {
        Err(DenseError::NoConvergence {
            iterations: MAX_SWEEPS,
        })
    }
}

/// Columns p and q of a column-major array with `rows` rows: (x, y) ← (c x − s y, s x + c y).
fn rotate<T: RealField + Copy>(data: &mut [T], rows: usize, p: usize, q: usize, c: T, s: T) {
    for r in 0..rows {
        let (x, y) = (data[p * rows + r], data[q * rows + r]);
        data[p * rows + r] = c * x - s * y;
        data[q * rows + r] = s * x + c * y;
    }
}

impl<T: RealField + Copy> Svd<T> {
    /// The number of singular values above `eps`.
    pub fn rank(&self, eps: T) -> usize {
        self.singular_values.iter().filter(|&&s| s > eps).count()
    }

    /// `U Σ Vᵀ`.
    pub fn recompose(&self) -> DMatrix<T> {
        let mut us = self.u.clone();
        for (j, &s) in self.singular_values.iter().enumerate() {
            us.column_mut(j).scale_mut(s);
        }
        us * &self.v_t
    }

    /// The pseudo-inverse `V Σ⁺ Uᵀ` (n × m), singular values ≤ `eps` taken as zero (as
    /// nalgebra's `SVD::pseudo_inverse`).
    pub fn pseudo_inverse(&self, eps: T) -> DMatrix<T> {
        let mut vt = self.v_t.clone();
        for (i, &s) in self.singular_values.iter().enumerate() {
            let inv = if s > eps { T::one() / s } else { T::zero() };
            vt.row_mut(i).scale_mut(inv);
        }
        vt.tr_mul(&self.u.transpose())
    }

    /// The least-squares solution of least norm of `A x = b`, `V Σ⁺ Uᵀ b`, singular values
    /// ≤ `eps` taken as zero (as nalgebra's `SVD::solve`).
    pub fn solve(&self, b: &DVector<T>, eps: T) -> DVector<T> {
        let mut c = self.u.tr_mul(b);
        for (ci, &s) in c.iter_mut().zip(self.singular_values.iter()) {
            *ci = if s > eps { *ci / s } else { T::zero() };
        }
        self.v_t.tr_mul(&c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_all_ones_3x5_matrix_has_one_singular_value_sqrt_15() {
        let a = DMatrix::<f64>::from_element(3, 5, 1.0);
        let d = svd(&a).unwrap();
        assert!((d.singular_values[0] - 15f64.sqrt()).abs() < 1e-14);
        assert!(d.singular_values[1] < 1e-14 && d.singular_values[2] < 1e-14);
        assert!((d.recompose() - &a).norm() < 1e-13);
    }

    #[test]
    fn huge_and_non_finite_entries() {
        let a = DMatrix::<f64>::from_row_slice(2, 2, &[1e300, 0.0, 0.0, 1e299]);
        let d = svd(&a).unwrap();
        assert!((d.singular_values[0] / 1e300 - 1.0).abs() < 1e-15);
        assert!((d.singular_values[1] / 1e299 - 1.0).abs() < 1e-15);
        let mut b = a.clone();
        b[(1, 0)] = f64::NAN;
        assert_eq!(svd(&b), Err(DenseError::NonFinite));
        b[(1, 0)] = f64::INFINITY;
        assert_eq!(svd(&b), Err(DenseError::NonFinite));
    }

    #[test]
    fn empty_shapes() {
        for (m, n) in [(0, 0), (0, 3), (3, 0)] {
            let d = svd(&DMatrix::<f64>::zeros(m, n)).unwrap();
            assert_eq!(d.u.shape(), (m, 0));
            assert_eq!(d.singular_values.len(), 0);
            assert_eq!(d.v_t.shape(), (0, n));
        }
    }
}
