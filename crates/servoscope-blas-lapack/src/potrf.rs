//! LAPACK: the Cholesky factorisation.

use crate::strided::*;
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// Cholesky factorisation in place: `A = Uᵀ U` (uplo U) or `A = L Lᵀ` (uplo L). Only the
/// `uplo` triangle is read and written. `info = j > 0` if the leading minor of order j is not
/// positive definite.
unsafe fn potrf<T: RealField + Copy>(
    uplo: *const c_char,
    n: *const c_int,
    a: *mut T,
    lda: *const c_int,
    info: *mut c_int,
) {
    let uplo = upper(uplo);
    if uplo != b'U' && uplo != b'L' {
        return set_info(info, -1);
    }
    if dim(n) < 0 {
        return set_info(info, -2);
    }
    let n = dim(n) as usize;
    if dim(lda) < n.max(1) as i64 {
        return set_info(info, -4);
    }
    let mut a = strided_mut(a, n, n, dim(lda) as usize);
    // Work on L (lower, row i ≥ column j); for uplo U, L(i, j) is stored at U(j, i).
    let idx = |i: usize, j: usize| if uplo == b'L' { (i, j) } else { (j, i) };
    for j in 0..n {
        let (r, c) = idx(j, j);
        let mut d = a.get(r, c);
        for l in 0..j {
            let (r, c) = idx(j, l);
            let v = a.get(r, c);
            d -= v * v;
        }
        if d <= T::zero() || !d.is_finite() {
            return set_info(info, (j + 1) as c_int);
        }
        let d = d.sqrt();
        let (r, c) = idx(j, j);
        a.set(r, c, d);
        for i in j + 1..n {
            let (r, c) = idx(i, j);
            let mut s = a.get(r, c);
            for l in 0..j {
                let (ri, ci) = idx(i, l);
                let (rj, cj) = idx(j, l);
                s -= a.get(ri, ci) * a.get(rj, cj);
            }
            a.set(r, c, s / d);
        }
    }
    set_info(info, 0);
}

macro_rules! export {
    ($t:ty, $name:ident) => {
        /// LAPACK `?potrf`.
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        pub unsafe extern "C" fn $name(
            uplo: *const c_char,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            info: *mut c_int,
        ) {
            potrf(uplo, n, a, lda, info)
        }
    };
}

export!(f64, dpotrf_);
export!(f32, spotrf_);
