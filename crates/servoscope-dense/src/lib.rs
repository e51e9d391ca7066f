//! Dense decompositions for servoscope, on nalgebra matrices: the singular value
//! decomposition ([`svd`], one-sided Jacobi) and the symmetric eigendecomposition
//! ([`symmetric_eigen`], nalgebra's implicit QR checked by its residuals, cyclic Jacobi as
//! the fallback).
//!
//! Why not nalgebra's own: nalgebra 0.34's bidiagonal SVD returns wrong factors for some
//! rank-deficient matrices (dimforge/nalgebra#1172; the 3×5 all-ones matrix gets σ₁ = 4.54
//! instead of √15), and its `SymmetricEigen` has an open report of wrong eigenvectors on a
//! 4×4 matrix (dimforge/nalgebra#1109). Both of nalgebra's `new` constructors also iterate
//! without a cap, so a NaN in the input can hang them. Everything here checks its input
//! (non-finite → [`DenseError::NonFinite`]) and caps its iterations
//! ([`DenseError::NoConvergence`]).
//!
//! The crate is used by servoscope itself (`math::pinv`, the TP model, the Koopman fit) and by
//! its optional BLAS/LAPACK shim (`servoscope-blas-lapack`), so it is a crate of its own: the
//! shim can be switched off without losing these. Every routine is generic over nalgebra's
//! `RealField + Copy` (f64 and f32).

mod basis;
mod eigen;
mod svd;

pub use basis::complete_basis;
pub use eigen::{jacobi_eigen, symmetric_eigen, EigenMethod, SymmetricEigen};
pub use svd::{svd, Svd};

/// Why a decomposition was refused or failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DenseError {
    /// The input has a NaN or infinite entry.
    NonFinite,
    /// A square matrix was needed.
    NotSquare {
        /// Rows of the input.
        rows: usize,
        /// Columns of the input.
        cols: usize,
    },
    /// The iteration did not converge within its cap.
    NoConvergence {
        /// The cap that was reached (sweeps or iterations, per routine).
        iterations: usize,
    },
}

impl std::fmt::Display for DenseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NonFinite => write!(f, "the matrix has a NaN or infinite entry"),
            Self::NotSquare { rows, cols } => {
                write!(f, "a square matrix is needed, got {rows}×{cols}")
            }
            Self::NoConvergence { iterations } => {
                write!(f, "no convergence within {iterations} iterations")
            }
        }
    }
}

impl std::error::Error for DenseError {}

/// A power of two `p` such that `max_abs · p` is about 1, or 1 when none is representable.
/// Scaling by it is exact (no rounding), and it keeps the squares and products of the
/// routines far from overflow and underflow.
fn power_of_two_scale<T: nalgebra::RealField + Copy>(max_abs: T) -> T {
    if max_abs == T::zero() || !max_abs.is_finite() {
        return T::one();
    }
    let e: f64 = nalgebra::try_convert(max_abs.log2().floor()).unwrap_or(0.0);
    let e = e.clamp(-4096.0, 4096.0) as i32;
    let two = T::one() + T::one();
    let p = two.powi(e.abs());
    if !p.is_finite() || p == T::zero() {
        return T::one();
    }
    if e > 0 {
        T::one() / p
    } else {
        p
    }
}
