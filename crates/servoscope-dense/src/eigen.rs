//! The symmetric eigendecomposition: nalgebra's implicit QR, checked by its residuals, with a
//! cyclic Jacobi method as the fallback.
//!
//! Why not Jacobi throughout: the Koopman fit decomposes a Gram matrix of about 100×100,
//! where nalgebra's tridiagonal QR is several times faster than Jacobi (measured in
//! servoscope's `tests/linalg.rs`, `eigen_timings`), and where it is right its results stay
//! bit for bit those of before (the reproduction tables depend on them). Where it is wrong
//! (dimforge/nalgebra#1109: a 4×4 matrix whose eigenvectors come back swapped) the residuals
//! ‖AV − VΛ‖ and ‖VᵀV − I‖ show it, and Jacobi, slower but accurate on any symmetric matrix,
//! takes over. The acceptance bound, 256 n ε (relative to ‖A‖ for the first), is loose on
//! purpose: on the ~320 000 decompositions of clarabel's PSD cones in servoscope's he2022 and
//! wang_sim `qmm_mpc` runs QR reached at most 2.7 n ε and 4.3 n ε, and a failure of the
//! #1109 kind is of order 1.

use crate::{power_of_two_scale, DenseError};
use nalgebra::{DMatrix, DVector, RealField};

/// Most Jacobi sweeps before giving up (convergence is quadratic: ~10 sweeps at 100×100).
const MAX_SWEEPS: usize = 100;

/// Which method produced a [`SymmetricEigen`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EigenMethod {
    /// nalgebra's implicit symmetric QR, its residuals checked.
    ImplicitQr,
    /// Cyclic Jacobi rotations.
    Jacobi,
}

/// `A = V Λ Vᵀ` for a symmetric A.
#[derive(Debug, Clone, PartialEq)]
pub struct SymmetricEigen<T: RealField> {
    /// The eigenvalues Λ. Their order is the method's: [`symmetric_eigen`] keeps nalgebra's
    /// (unsorted), [`jacobi_eigen`] sorts them ascending; see [`Self::sorted_ascending`].
    pub eigenvalues: DVector<T>,
    /// The eigenvectors V, one unit column per eigenvalue, mutually orthogonal.
    pub eigenvectors: DMatrix<T>,
    /// The method that produced them.
    pub method: EigenMethod,
}

impl<T: RealField + Copy> SymmetricEigen<T> {
    /// The residuals of the decomposition of `a` (its lower triangle, as the solvers read
    /// it): (‖AV − VΛ‖_F / ‖A‖_F, ‖VᵀV − I‖_F); the first is 0 for A = 0.
    pub fn residuals(&self, a: &DMatrix<T>) -> (T, T) {
        residuals(&lower_symmetric(a), &self.eigenvalues, &self.eigenvectors)
    }

    /// The same decomposition with the eigenvalues in ascending order.
    pub fn sorted_ascending(mut self) -> Self {
        let n = self.eigenvalues.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&i, &j| {
            self.eigenvalues[i]
                .partial_cmp(&self.eigenvalues[j])
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        self.eigenvalues = DVector::from_iterator(n, order.iter().map(|&i| self.eigenvalues[i]));
        self.eigenvectors = DMatrix::from_fn(n, n, |r, c| self.eigenvectors[(r, order[c])]);
        self
    }
}

/// The eigendecomposition of the symmetric matrix whose lower triangle (diagonal included)
/// is `a`'s (the upper triangle is not read, as in nalgebra): nalgebra's implicit QR with an
/// iteration cap, accepted when ‖AV − VΛ‖_F ≤ 256 n ε ‖A‖_F and ‖VᵀV − I‖_F ≤ 256 n ε;
/// otherwise (or when QR does not converge) [`jacobi_eigen`]. The eigenvalues are in
/// nalgebra's order (unsorted) from QR and ascending from Jacobi.
///
/// # Errors
/// [`DenseError::NotSquare`], [`DenseError::NonFinite`] (an entry of the lower triangle),
/// or [`DenseError::NoConvergence`] if Jacobi also fails its residual check.
pub fn symmetric_eigen<T: RealField + Copy>(
    a: &DMatrix<T>,
) -> Result<SymmetricEigen<T>, DenseError> {
    let s = checked_lower_symmetric(a)?;
    let n = s.nrows();
    if n == 0 {
        return Ok(empty(EigenMethod::ImplicitQr));
    }
    // nalgebra's own `new` is `try_new(m, ε, 0)`, 0 meaning no cap. Its iterations are
    // implicit QR steps over all the eigenvalues, typically 2 or 3 per eigenvalue.
    let cap = 64 * n + 64;
    // The symmetrised copy, not `a`: nalgebra scales by the largest entry of the whole
    // matrix, and a garbage upper triangle must not change that.
    if let Some(e) = nalgebra::SymmetricEigen::try_new(s.clone(), T::default_epsilon(), cap) {
        if accepted(&s, &e.eigenvalues, &e.eigenvectors) {
            return Ok(SymmetricEigen {
                eigenvalues: e.eigenvalues,
                eigenvectors: e.eigenvectors,
                method: EigenMethod::ImplicitQr,
            });
        }
    }
    let e = jacobi_eigen(&s)?;
    if accepted(&s, &e.eigenvalues, &e.eigenvectors) {
        Ok(e)
    } else {
        Err(DenseError::NoConvergence {
            iterations: MAX_SWEEPS,
        })
    }
}

/// The eigendecomposition of the symmetric matrix whose lower triangle is `a`'s by cyclic
/// Jacobi rotations (row by row, each rotation zeroing one off-diagonal pair; a pair below
/// ε·max(√|a_pp a_qq|, ‖A‖_F / n) is set to zero, a backward error of at most ε‖A‖_F), the
/// matrix first scaled by a power of two. Eigenvalues ascending.
///
/// # Errors
/// [`DenseError::NotSquare`], [`DenseError::NonFinite`], or [`DenseError::NoConvergence`]
/// after 100 sweeps (not seen on finite input).
pub fn jacobi_eigen<T: RealField + Copy>(a: &DMatrix<T>) -> Result<SymmetricEigen<T>, DenseError> {
    let s = checked_lower_symmetric(a)?;
    let n = s.nrows();
    if n == 0 {
        return Ok(empty(EigenMethod::Jacobi));
    }
    let scale = power_of_two_scale(s.amax());
    let mut m: Vec<T> = s.scale(scale).as_slice().to_vec();
    let mut v = DMatrix::<T>::identity(n, n);
    let vd = v.as_mut_slice();
    let eps = T::default_epsilon();
    let (one, two) = (T::one(), T::one() + T::one());
    let frob = m.iter().fold(T::zero(), |acc, &x| acc + x * x).sqrt();
    let floor = frob / nalgebra::convert::<f64, T>(n as f64);
    let at = |i: usize, j: usize| i + j * n;
    let mut converged = false;
    for _ in 0..MAX_SWEEPS {
        let mut rotated = false;
        for p in 0..n {
            for q in p + 1..n {
                let apq = m[at(p, q)];
                if apq == T::zero() {
                    continue;
                }
                let (app, aqq) = (m[at(p, p)], m[at(q, q)]);
                let size = (app.abs().sqrt() * aqq.abs().sqrt()).max(floor);
                if apq.abs() <= eps * size {
                    m[at(p, q)] = T::zero();
                    m[at(q, p)] = T::zero();
                    continue;
                }
                rotated = true;
                let theta = (aqq - app) / (two * apq);
                let root = if theta.abs() > one {
                    theta.abs() * (one + (one / theta) * (one / theta)).sqrt()
                } else {
                    (one + theta * theta).sqrt()
                };
                let sign = if theta >= T::zero() { one } else { -one };
                let t = sign / (theta.abs() + root);
                let c = one / (one + t * t).sqrt();
                let s = t * c;
                m[at(p, p)] = app - t * apq;
                m[at(q, q)] = aqq + t * apq;
                m[at(p, q)] = T::zero();
                m[at(q, p)] = T::zero();
                for k in 0..n {
                    if k == p || k == q {
                        continue;
                    }
                    let (akp, akq) = (m[at(k, p)], m[at(k, q)]);
                    let (new_p, new_q) = (c * akp - s * akq, s * akp + c * akq);
                    m[at(k, p)] = new_p;
                    m[at(p, k)] = new_p;
                    m[at(k, q)] = new_q;
                    m[at(q, k)] = new_q;
                }
                for k in 0..n {
                    let (vkp, vkq) = (vd[at(k, p)], vd[at(k, q)]);
                    vd[at(k, p)] = c * vkp - s * vkq;
                    vd[at(k, q)] = s * vkp + c * vkq;
                }
            }
        }
        if !rotated {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(DenseError::NoConvergence {
            iterations: MAX_SWEEPS,
        });
    }
    Ok(SymmetricEigen {
        eigenvalues: DVector::from_fn(n, |i, _| m[at(i, i)] / scale),
        eigenvectors: v,
        method: EigenMethod::Jacobi,
    }
    .sorted_ascending())
}

fn empty<T: RealField>(method: EigenMethod) -> SymmetricEigen<T> {
    SymmetricEigen {
        eigenvalues: DVector::zeros(0),
        eigenvectors: DMatrix::zeros(0, 0),
        method,
    }
}

/// The symmetric matrix of `a`'s lower triangle.
fn lower_symmetric<T: RealField + Copy>(a: &DMatrix<T>) -> DMatrix<T> {
    DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| {
        if i >= j {
            a[(i, j)]
        } else {
            a[(j, i)]
        }
    })
}

fn checked_lower_symmetric<T: RealField + Copy>(a: &DMatrix<T>) -> Result<DMatrix<T>, DenseError> {
    let (rows, cols) = a.shape();
    if rows != cols {
        return Err(DenseError::NotSquare { rows, cols });
    }
    let s = lower_symmetric(a);
    if s.iter().all(|x| x.is_finite()) {
        Ok(s)
    } else {
        Err(DenseError::NonFinite)
    }
}

fn residuals<T: RealField + Copy>(s: &DMatrix<T>, values: &DVector<T>, v: &DMatrix<T>) -> (T, T) {
    let n = s.nrows();
    // A and Λ scaled by the same power of two (exactly): the ratio is unchanged and the
    // squares in the norms cannot overflow (clarabel's iterates reach 1e189).
    let p = power_of_two_scale(s.amax());
    let s = &s.scale(p);
    let mut av = s * v;
    for (j, &l) in values.iter().enumerate() {
        av.column_mut(j).axpy(-(l * p), &v.column(j), T::one());
    }
    let norm = s.norm();
    let relative = if norm > T::zero() {
        av.norm() / norm
    } else {
        av.norm()
    };
    let orthogonality = (v.tr_mul(v) - DMatrix::<T>::identity(n, n)).norm();
    (relative, orthogonality)
}

fn accepted<T: RealField + Copy>(s: &DMatrix<T>, values: &DVector<T>, v: &DMatrix<T>) -> bool {
    let n = s.nrows();
    let tol = T::default_epsilon() * nalgebra::convert::<f64, T>(256.0 * n as f64);
    let (relative, orthogonality) = residuals(s, values, v);
    // NaN fails both comparisons.
    relative <= tol && orthogonality <= tol
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nalgebra_1109_matrix() {
        #[rustfmt::skip]
        let a = DMatrix::<f64>::from_row_slice(4, 4, &[
            -19884.07, -10.07188, 11.277279, -188560.63,
            -10.07188, 12.518197, 1.3770627, -102.97504,
            11.277279, 1.3770627, 14.587362, 113.26099,
            -188560.63, -102.97504, 113.26099, -1788112.3,
        ]);
        for e in [symmetric_eigen(&a).unwrap(), jacobi_eigen(&a).unwrap()] {
            let (r, o) = e.residuals(&a);
            assert!(r < 1e-14 && o < 1e-14, "{:?}: {r:e} {o:e}", e.method);
        }
    }

    #[test]
    fn huge_entries_do_not_overflow_the_residual_check() {
        // A matrix clarabel's PSD cone handed to dsyevr in servoscope's he2022 qmm_mpc run.
        #[rustfmt::skip]
        let a = DMatrix::<f64>::from_row_slice(4, 4, &[
            -2.2739874279305392e188, -7.271505367030987e189, -3.4910572578590465e189, 7.759072032871896e189,
            -7.271505367030987e189, 1.7489805922702675e189, 2.7463724587363576e189, -2.8075308827479046e188,
            -3.4910572578590465e189, 2.7463724587363576e189, 6.098525724690573e188, -2.4340722946449836e189,
            7.759072032871896e189, -2.8075308827479046e188, -2.4340722946449836e189, 3.3141064642060636e189,
        ]);
        for e in [symmetric_eigen(&a).unwrap(), jacobi_eigen(&a).unwrap()] {
            let (r, o) = e.residuals(&a);
            assert!(r < 1e-14 && o < 1e-14, "{:?}: {r:e} {o:e}", e.method);
        }
        assert_eq!(symmetric_eigen(&a).unwrap().method, EigenMethod::ImplicitQr);
    }

    #[test]
    fn non_finite_and_non_square() {
        let mut a = DMatrix::<f64>::identity(3, 3);
        a[(0, 2)] = f64::NAN; // upper triangle: not read
        assert!(symmetric_eigen(&a).is_ok());
        a[(2, 0)] = f64::NAN;
        assert_eq!(symmetric_eigen(&a), Err(DenseError::NonFinite));
        assert_eq!(jacobi_eigen(&a), Err(DenseError::NonFinite));
        assert_eq!(
            symmetric_eigen(&DMatrix::<f64>::zeros(2, 3)),
            Err(DenseError::NotSquare { rows: 2, cols: 3 })
        );
    }
}
