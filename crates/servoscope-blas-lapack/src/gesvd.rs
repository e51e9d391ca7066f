//! LAPACK: the SVD, QR-iteration interface (separate jobs for U and Vᵀ).

use crate::strided::*;
use crate::svd::{svd_driver, vector_job, SvdArgs, SvdPositions};
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// SVD, QR-iteration interface: separate jobs for U and Vᵀ.
#[allow(clippy::too_many_arguments)]
unsafe fn gesvd<T: RealField + Copy>(
    jobu: *const c_char,
    jobvt: *const c_char,
    m: *const c_int,
    n: *const c_int,
    a: *mut T,
    lda: *const c_int,
    s: *mut T,
    u: *mut T,
    ldu: *const c_int,
    vt: *mut T,
    ldvt: *const c_int,
    work: *mut T,
    lwork: *const c_int,
    info: *mut c_int,
) {
    let Some(ju) = vector_job(upper(jobu)) else {
        return set_info(info, -1);
    };
    let Some(jv) = vector_job(upper(jobvt)) else {
        return set_info(info, -2);
    };
    let positions = SvdPositions {
        m: -3,
        n: -4,
        lda: -6,
        ldu: -9,
        ldvt: -11,
        lwork: -13,
    };
    let args = SvdArgs {
        m,
        n,
        a,
        lda,
        s,
        u,
        ldu,
        vt,
        ldvt,
        work,
        lwork,
        info,
    };
    svd_driver(ju, jv, args, positions)
}

macro_rules! export {
    ($t:ty, $name:ident) => {
        /// LAPACK `?gesvd`.
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        #[allow(clippy::too_many_arguments)]
        pub unsafe extern "C" fn $name(
            jobu: *const c_char,
            jobvt: *const c_char,
            m: *const c_int,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            s: *mut $t,
            u: *mut $t,
            ldu: *const c_int,
            vt: *mut $t,
            ldvt: *const c_int,
            work: *mut $t,
            lwork: *const c_int,
            info: *mut c_int,
        ) {
            gesvd(
                jobu, jobvt, m, n, a, lda, s, u, ldu, vt, ldvt, work, lwork, info,
            )
        }
    };
}

export!(f64, dgesvd_);
export!(f32, sgesvd_);
