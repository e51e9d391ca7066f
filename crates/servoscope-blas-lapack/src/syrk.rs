//! BLAS level 3: the symmetric rank-k update.

use crate::strided::*;
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// `C ← α A Aᵀ + β C` (trans N, A n×k) or `α Aᵀ A + β C` (trans T, A k×n); `uplo` triangle.
#[allow(clippy::too_many_arguments)]
unsafe fn syrk<T: RealField + Copy>(
    uplo: *const c_char,
    trans: *const c_char,
    n: *const c_int,
    k: *const c_int,
    alpha: *const T,
    a: *const T,
    lda: *const c_int,
    beta: *const T,
    c: *mut T,
    ldc: *const c_int,
) {
    let (uplo, t) = (upper(uplo), upper(trans) != b'N');
    let (n, k) = (dim(n) as usize, dim(k) as usize);
    let (alpha, beta) = (*alpha, *beta);
    let a = if t {
        strided(a, k, n, dim(lda) as usize)
    } else {
        strided(a, n, k, dim(lda) as usize)
    };
    let at = |i: usize, l: usize| if t { a.get(l, i) } else { a.get(i, l) };
    let mut c = strided_mut(c, n, n, dim(ldc) as usize);
    for j in 0..n {
        for i in 0..n {
            if !in_triangle(uplo, i, j) {
                continue;
            }
            // Reference BLAS does not read A when α = 0.
            let terms = if alpha == T::zero() { 0 } else { k };
            let sum = (0..terms).fold(T::zero(), |s, l| s + at(i, l) * at(j, l));
            let old = if beta == T::zero() {
                T::zero()
            } else {
                beta * c.get(i, j)
            };
            c.set(i, j, alpha * sum + old);
        }
    }
}

macro_rules! export {
    ($t:ty, $name:ident) => {
        /// BLAS `?syrk`.
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        #[allow(clippy::too_many_arguments)]
        pub unsafe extern "C" fn $name(
            uplo: *const c_char,
            trans: *const c_char,
            n: *const c_int,
            k: *const c_int,
            alpha: *const $t,
            a: *const $t,
            lda: *const c_int,
            beta: *const $t,
            c: *mut $t,
            ldc: *const c_int,
        ) {
            syrk(uplo, trans, n, k, alpha, a, lda, beta, c, ldc)
        }
    };
}

export!(f64, dsyrk_);
export!(f32, ssyrk_);
