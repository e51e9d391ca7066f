//! BLAS level 3: the general matrix product.

use crate::strided::*;
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// `C ← α op(A) op(B) + β C`, op ∈ {N, T, C}.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm<T: RealField + Copy>(
    transa: *const c_char,
    transb: *const c_char,
    m: *const c_int,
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
    let (ta, tb) = (upper(transa) != b'N', upper(transb) != b'N');
    let (m, n, k) = (dim(m) as usize, dim(n) as usize, dim(k) as usize);
    let (alpha, beta) = (*alpha, *beta);
    let (ar, ac) = if ta { (k, m) } else { (m, k) };
    let (br, bc) = if tb { (n, k) } else { (k, n) };
    let a = strided(a, ar, ac, dim(lda) as usize);
    let b = strided(b, br, bc, dim(ldb) as usize);
    let mut c = strided_mut(c, m, n, dim(ldc) as usize);
    for j in 0..n {
        for i in 0..m {
            let mut sum = T::zero();
            if alpha != T::zero() {
                for l in 0..k {
                    let aij = if ta { a.get(l, i) } else { a.get(i, l) };
                    let blj = if tb { b.get(j, l) } else { b.get(l, j) };
                    sum += aij * blj;
                }
            }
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
        /// BLAS `?gemm`.
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        #[allow(clippy::too_many_arguments)]
        pub unsafe extern "C" fn $name(
            transa: *const c_char,
            transb: *const c_char,
            m: *const c_int,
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
            gemm(transa, transb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc)
        }
    };
}

export!(f64, dgemm_);
export!(f32, sgemm_);
