//! LAPACK: the symmetric eigenproblem (eigenvalues by range, optionally vectors).

use crate::strided::*;
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// Eigenvalues (ascending) and optionally eigenvectors of a symmetric matrix; range A (all),
/// V (in (vl, vu]) or I (indices il..=iu, 1-based). `A`'s triangle is destroyed as in LAPACK.
#[allow(clippy::too_many_arguments)]
unsafe fn syevr<T: RealField + Copy>(
    jobz: *const c_char,
    range: *const c_char,
    uplo: *const c_char,
    n: *const c_int,
    a: *mut T,
    lda: *const c_int,
    vl: *const T,
    vu: *const T,
    il: *const c_int,
    iu: *const c_int,
    m: *mut c_int,
    w: *mut T,
    z: *mut T,
    ldz: *const c_int,
    isuppz: *mut c_int,
    work: *mut T,
    lwork: *const c_int,
    iwork: *mut c_int,
    liwork: *const c_int,
    info: *mut c_int,
) {
    let (jobz, range, uplo) = (upper(jobz), upper(range), upper(uplo));
    if jobz != b'N' && jobz != b'V' {
        return set_info(info, -1);
    }
    if !matches!(range, b'A' | b'V' | b'I') {
        return set_info(info, -2);
    }
    if uplo != b'U' && uplo != b'L' {
        return set_info(info, -3);
    }
    if dim(n) < 0 {
        return set_info(info, -4);
    }
    let n = dim(n) as usize;
    if dim(lda) < n.max(1) as i64 {
        return set_info(info, -6);
    }
    if jobz == b'V' && dim(ldz) < n.max(1) as i64 {
        return set_info(info, -15);
    }
    let (need_work, need_iwork) = ((26 * n).max(1), (10 * n).max(1));
    if dim(lwork) == -1 || dim(liwork) == -1 {
        *work = T::from_usize(need_work).expect("workspace size");
        *iwork = need_iwork as c_int;
        return set_info(info, 0);
    }
    if dim(lwork) < need_work as i64 {
        return set_info(info, -18);
    }
    if dim(liwork) < need_iwork as i64 {
        return set_info(info, -20);
    }
    if range == b'V' && n > 0 && *vu <= *vl {
        return set_info(info, -8);
    }
    if n == 0 {
        *m = 0;
        return set_info(info, 0); // LAPACK's quick return
    }
    let mut a = strided_mut(a, n, n, dim(lda) as usize);
    let full = symmetric_from(&a, n, uplo);
    if !full.iter().all(|x| x.is_finite()) {
        return set_info(info, 1);
    }
    // Sorted ascending, as LAPACK returns them.
    let Ok(eig) = servoscope_dense::symmetric_eigen(&full).map(|e| e.sorted_ascending()) else {
        return set_info(info, 1); // LAPACK: "an internal error has occurred"
    };
    let value = |i: usize| eig.eigenvalues[i];
    let selected = match selected_indices(range, n, value, (*vl, *vu), (dim(il), dim(iu))) {
        Ok(s) => s,
        Err(code) => return set_info(info, code),
    };
    *m = selected.len() as c_int;
    let w = std::slice::from_raw_parts_mut(w, n.max(selected.len()));
    for (slot, &i) in w.iter_mut().zip(&selected) {
        *slot = eig.eigenvalues[i];
    }
    if jobz == b'V' {
        let mut z = strided_mut(z, n, selected.len(), dim(ldz) as usize);
        for (col, &i) in selected.iter().enumerate() {
            for row in 0..n {
                z.set(row, col, eig.eigenvectors[(row, i)]);
            }
        }
        // The support of each eigenvector: dense, rows 1..n.
        if n > 0 {
            let isuppz = std::slice::from_raw_parts_mut(isuppz, 2 * selected.len());
            for pair in isuppz.chunks_mut(2) {
                pair[0] = 1;
                pair[1] = n as c_int;
            }
        }
    }
    // LAPACK destroys the referenced triangle; do the same so callers cannot rely on it.
    for j in 0..n {
        for i in 0..n {
            if in_triangle(uplo, i, j) {
                a.set(i, j, T::zero());
            }
        }
    }
    set_info(info, 0);
}

/// The indices of the eigenvalues (ascending, `value(i)` the i-th) that `range` selects: all
/// (`A`), those in (vl, vu] (`V`), or il..=iu, 1-based (`I`); LAPACK's argument error (-9,
/// -10) for indices out of range.
fn selected_indices<T: RealField + Copy>(
    range: u8,
    n: usize,
    value: impl Fn(usize) -> T,
    (vl, vu): (T, T),
    (lo, hi): (i64, i64),
) -> Result<Vec<usize>, c_int> {
    let order = 0..n;
    Ok(match range {
        b'A' => order.collect(),
        b'V' => order.filter(|&i| value(i) > vl && value(i) <= vu).collect(),
        _ => {
            if n > 0 && (lo < 1 || lo > n as i64) {
                return Err(-9);
            }
            if n > 0 && (hi < lo.min(n as i64) || hi > n as i64) {
                return Err(-10);
            }
            order
                .skip((lo.max(1) - 1) as usize)
                .take((hi - lo + 1).max(0) as usize)
                .collect()
        }
    })
}

macro_rules! export {
    ($t:ty, $name:ident) => {
        /// LAPACK `?syevr` (`abstol` is ignored: `servoscope_dense::symmetric_eigen` is used).
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        #[allow(clippy::too_many_arguments)]
        pub unsafe extern "C" fn $name(
            jobz: *const c_char,
            range: *const c_char,
            uplo: *const c_char,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            vl: *const $t,
            vu: *const $t,
            il: *const c_int,
            iu: *const c_int,
            _abstol: *const $t,
            m: *mut c_int,
            w: *mut $t,
            z: *mut $t,
            ldz: *const c_int,
            isuppz: *mut c_int,
            work: *mut $t,
            lwork: *const c_int,
            iwork: *mut c_int,
            liwork: *const c_int,
            info: *mut c_int,
        ) {
            syevr(
                jobz, range, uplo, n, a, lda, vl, vu, il, iu, m, w, z, ldz, isuppz, work, lwork,
                iwork, liwork, info,
            )
        }
    };
}

export!(f64, dsyevr_);
export!(f32, ssyevr_);
