//! LAPACK: the SVD, divide-and-conquer interface (one job for U and Vᵀ).

use crate::strided::*;
use crate::svd::{svd_driver, vector_job, SvdArgs, SvdPositions};
use nalgebra::RealField;
use std::os::raw::{c_char, c_int};

/// SVD, divide-and-conquer interface: one job for both U and Vᵀ.
#[allow(clippy::too_many_arguments)]
unsafe fn gesdd<T: RealField + Copy>(
    jobz: *const c_char,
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
    _iwork: *mut c_int,
    info: *mut c_int,
) {
    let Some(job) = vector_job(upper(jobz)) else {
        return set_info(info, -1);
    };
    let positions = SvdPositions {
        m: -2,
        n: -3,
        lda: -5,
        ldu: -8,
        ldvt: -10,
        lwork: -12,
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
    svd_driver(job, job, args, positions)
}

macro_rules! export {
    ($t:ty, $name:ident) => {
        /// LAPACK `?gesdd`.
        ///
        /// # Safety
        /// Fortran ABI: every pointer valid for the sizes its arguments describe.
        #[no_mangle]
        #[allow(clippy::too_many_arguments)]
        pub unsafe extern "C" fn $name(
            jobz: *const c_char,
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
            iwork: *mut c_int,
            info: *mut c_int,
        ) {
            gesdd(
                jobz, m, n, a, lda, s, u, ldu, vt, ldvt, work, lwork, iwork, info,
            )
        }
    };
}

export!(f64, dgesdd_);
export!(f32, sgesdd_);
