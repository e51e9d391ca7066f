//! LAPACK: solving with a Cholesky factor.

use crate::strided::*;
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// Solves `A X = B` with the factor from `potrf` (B is n×nrhs, overwritten by X).
#[allow(clippy::too_many_arguments)]
unsafe fn potrs<T: RealField + Copy>(
    uplo: *const c_char,
    n: *const c_int,
    nrhs: *const c_int,
    a: *const T,
    lda: *const c_int,
    b: *mut T,
    ldb: *const c_int,
    info: *mut c_int,
) {
    let uplo = upper(uplo);
    if uplo != b'U' && uplo != b'L' {
        return set_info(info, -1);
    }
    if dim(n) < 0 {
        return set_info(info, -2);
    }
    if dim(nrhs) < 0 {
        return set_info(info, -3);
    }
    let (n, nrhs) = (dim(n) as usize, dim(nrhs) as usize);
    if dim(lda) < n.max(1) as i64 {
        return set_info(info, -5);
    }
    if dim(ldb) < n.max(1) as i64 {
        return set_info(info, -7);
    }
    let a = strided(a, n, n, dim(lda) as usize);
    let mut b = strided_mut(b, n, nrhs, dim(ldb) as usize);
    let l = |i: usize, j: usize| {
        if uplo == b'L' {
            a.get(i, j)
        } else {
            a.get(j, i)
        }
    };
    for col in 0..nrhs {
        // L y = b (forward), then Lᵀ x = y (backward).
        for i in 0..n {
            let mut s = b.get(i, col);
            for j in 0..i {
                s -= l(i, j) * b.get(j, col);
            }
            b.set(i, col, s / l(i, i));
        }
        for i in (0..n).rev() {
            let mut s = b.get(i, col);
            for j in i + 1..n {
                s -= l(j, i) * b.get(j, col);
            }
            b.set(i, col, s / l(i, i));
        }
    }
    set_info(info, 0);
}

macro_rules! export {
    ($t:ty, $name:ident) => {
        /// LAPACK `?potrs`.
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        #[allow(clippy::too_many_arguments)]
        pub unsafe extern "C" fn $name(
            uplo: *const c_char,
            n: *const c_int,
            nrhs: *const c_int,
            a: *const $t,
            lda: *const c_int,
            b: *mut $t,
            ldb: *const c_int,
            info: *mut c_int,
        ) {
            potrs(uplo, n, nrhs, a, lda, b, ldb, info)
        }
    };
}

export!(f64, dpotrs_);
export!(f32, spotrs_);
