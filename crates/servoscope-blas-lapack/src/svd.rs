//! The SVD driver `gesdd` and `gesvd` share: job letters, argument checks, the workspace
//! query, and the Jacobi SVD of `servoscope-dense` written into the Fortran arrays.

use crate::strided::*;
use nalgebra::{DMatrix, RealField};
use std::os::raw::c_int;

/// Which singular vectors a job letter asks for.
#[derive(Clone, Copy, PartialEq)]
pub(crate) enum VectorJob {
    /// All m (or n) vectors.
    All,
    /// The first min(m, n).
    Thin,
    /// None.
    None,
}

/// The job a letter names (`None` for a bad letter).
pub(crate) fn vector_job(c: u8) -> Option<VectorJob> {
    match c {
        b'A' => Some(VectorJob::All),
        b'S' => Some(VectorJob::Thin),
        b'N' => Some(VectorJob::None),
        // 'O' (overwrite A) is not used by clarabel and is rejected as a bad argument.
        _ => None,
    }
}

/// The SVD shared by `gesdd` and `gesvd`: fills s (descending), u and vt per the jobs.
#[allow(clippy::too_many_arguments)]
unsafe fn svd_into<T: RealField + Copy>(
    jobu: VectorJob,
    jobvt: VectorJob,
    m: usize,
    n: usize,
    a: &mut StridedMut<T>,
    s: *mut T,
    u: *mut T,
    ldu: usize,
    vt: *mut T,
    ldvt: usize,
) -> c_int {
    let k = m.min(n);
    if k == 0 {
        return 0; // LAPACK's quick return
    }
    let full = DMatrix::from_fn(m, n, |i, j| a.get(i, j));
    if !full.iter().all(|x| x.is_finite()) {
        return 1;
    }
    let Ok(svd) = servoscope_dense::svd(&full) else {
        return 1; // LAPACK: "the algorithm failed to converge"
    };
    let s = std::slice::from_raw_parts_mut(s, k);
    s.copy_from_slice(svd.singular_values.as_slice());
    let (u_thin, v_thin) = (svd.u, svd.v_t.transpose());
    let u_cols = match jobu {
        VectorJob::All => servoscope_dense::complete_basis(&u_thin, m),
        VectorJob::Thin => u_thin,
        VectorJob::None => DMatrix::zeros(m, 0),
    };
    let v_cols = match jobvt {
        VectorJob::All => servoscope_dense::complete_basis(&v_thin, n),
        VectorJob::Thin => v_thin,
        VectorJob::None => DMatrix::zeros(n, 0),
    };
    let mut uo = strided_mut(u, m, u_cols.ncols(), ldu);
    for c in 0..u_cols.ncols() {
        for r in 0..m {
            uo.set(r, c, u_cols[(r, c)]);
        }
    }
    let mut vo = strided_mut(vt, v_cols.ncols(), n, ldvt);
    for r in 0..v_cols.ncols() {
        for c in 0..n {
            vo.set(r, c, v_cols[(c, r)]);
        }
    }
    // LAPACK destroys A (for jobs other than 'O'); do the same.
    for j in 0..n {
        for i in 0..m {
            a.set(i, j, T::zero());
        }
    }
    0
}

/// The pointer arguments both SVD interfaces share.
pub(crate) struct SvdArgs<T> {
    pub(crate) m: *const c_int,
    pub(crate) n: *const c_int,
    pub(crate) a: *mut T,
    pub(crate) lda: *const c_int,
    pub(crate) s: *mut T,
    pub(crate) u: *mut T,
    pub(crate) ldu: *const c_int,
    pub(crate) vt: *mut T,
    pub(crate) ldvt: *const c_int,
    pub(crate) work: *mut T,
    pub(crate) lwork: *const c_int,
    pub(crate) info: *mut c_int,
}

/// Where each argument sits in an interface's list: the `info = -i` of a bad one.
pub(crate) struct SvdPositions {
    pub(crate) m: c_int,
    pub(crate) n: c_int,
    pub(crate) lda: c_int,
    pub(crate) ldu: c_int,
    pub(crate) ldvt: c_int,
    pub(crate) lwork: c_int,
}

/// Checks the arguments, answers a workspace query, or computes the SVD.
pub(crate) unsafe fn svd_driver<T: RealField + Copy>(
    jobu: VectorJob,
    jobvt: VectorJob,
    args: SvdArgs<T>,
    at: SvdPositions,
) {
    let (m, n) = (dim(args.m), dim(args.n));
    let k = m.min(n);
    let u_rows_needed = if jobu == VectorJob::None { 1 } else { m.max(1) };
    let vt_rows_needed = match jobvt {
        VectorJob::All => n.max(1),
        VectorJob::Thin => k.max(1),
        VectorJob::None => 1,
    };
    for (bad, index) in [
        (m < 0, at.m),
        (n < 0, at.n),
        (dim(args.lda) < m.max(1), at.lda),
        (dim(args.ldu) < u_rows_needed, at.ldu),
        (dim(args.ldvt) < vt_rows_needed, at.ldvt),
    ] {
        if bad {
            return set_info(args.info, index);
        }
    }
    let (m, n) = (m as usize, n as usize);
    if dim(args.lwork) == -1 {
        *args.work = T::from_usize(svd_workspace(m, n)).expect("workspace size");
        return set_info(args.info, 0);
    }
    if dim(args.lwork) < 1 {
        return set_info(args.info, at.lwork);
    }
    let mut a = strided_mut(args.a, m, n, dim(args.lda) as usize);
    let status = svd_into(
        jobu,
        jobvt,
        m,
        n,
        &mut a,
        args.s,
        args.u,
        dim(args.ldu) as usize,
        args.vt,
        dim(args.ldvt) as usize,
    );
    set_info(args.info, status);
}

/// Workspace size reported for the SVDs (any value ≥ 1 is valid: the work is not used).
fn svd_workspace(m: usize, n: usize) -> usize {
    let (k, l) = (m.min(n), m.max(n));
    (3 * k * k + (l).max(4 * k * k + 4 * k)).max(1)
}
