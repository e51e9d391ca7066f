//! BLAS level 3: the symmetric rank-2k update.

use crate::strided::*;
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// `C ← α (A Bᵀ + B Aᵀ) + β C` (trans N) or `α (Aᵀ B + Bᵀ A) + β C` (trans T); `uplo` triangle.
#[allow(clippy::too_many_arguments)]
unsafe fn syr2k<T: RealField + Copy>(
    uplo: *const c_char,
    trans: *const c_char,
    n: *const c_int,
    k: *const c_int,
    alpha: *const T,
    a: *const T,
    lda: *const c_int,
    b: *const T,
    ldb: *const c_int,
    beta: *const T,
    c: *mut T,
    ldc: *const c_int,
) {
    let (uplo, t) = (upper(uplo), upper(trans) != b'N');
    let (n, k) = (dim(n) as usize, dim(k) as usize);
    let (alpha, beta) = (*alpha, *beta);
    let (rows, cols) = if t { (k, n) } else { (n, k) };
    let a = strided(a, rows, cols, dim(lda) as usize);
    let b = strided(b, rows, cols, dim(ldb) as usize);
    let at = |i: usize, l: usize| if t { a.get(l, i) } else { a.get(i, l) };
    let bt = |i: usize, l: usize| if t { b.get(l, i) } else { b.get(i, l) };
    let mut c = strided_mut(c, n, n, dim(ldc) as usize);
    for j in 0..n {
        for i in 0..n {
            if !in_triangle(uplo, i, j) {
                continue;
            }
            let terms = if alpha == T::zero() { 0 } else { k };
            let sum = (0..terms).fold(T::zero(), |s, l| {
                s + at(i, l) * bt(j, l) + bt(i, l) * at(j, l)
            });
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
        /// BLAS `?syr2k`.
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
            b: *const $t,
            ldb: *const c_int,
            beta: *const $t,
            c: *mut $t,
            ldc: *const c_int,
        ) {
            syr2k(uplo, trans, n, k, alpha, a, lda, b, ldb, beta, c, ldc)
        }
    };
}

export!(f64, dsyr2k_);
export!(f32, ssyr2k_);
