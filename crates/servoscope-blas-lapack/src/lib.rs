//! Pure-Rust BLAS/LAPACK routines for clarabel's PSD cones (no system library).
//!
//! clarabel's `sdp` feature calls eight Fortran routines through the `blas`/`lapack` crates
//! (`?gemm ?syrk ?syr2k ?potrf ?potrs ?syevr ?gesdd ?gesvd`), and with its `blas-src` and
//! `lapack-src` features but no backend selected it links against whatever defines them.
//! This crate defines them, under their Fortran-ABI names (`dgemm_`, ... and the `s` versions
//! for f32), with the reference semantics: column-major storage with leading dimensions, only
//! the `uplo` triangle read or written where LAPACK says so, `info` set to `-i` for a bad
//! argument `i` and to `> 0` for a numerical failure, and `lwork = -1` answered with the
//! workspace size in `work[0]`. The numerics: Cholesky and the products by hand, the
//! symmetric eigenproblem and the SVD by `servoscope-dense` (a checked implicit QR with a
//! Jacobi fallback, and one-sided Jacobi: nalgebra's SVD is wrong on some rank-deficient
//! matrices, dimforge/nalgebra#1172).
//!
//! # Linking a real BLAS/LAPACK instead
//!
//! servoscope depends on this crate through its default feature `bundled-blas-lapack`. The
//! symbols are `#[no_mangle]`, so a program that also links a real BLAS/LAPACK (OpenBLAS,
//! MKL, Accelerate, reference LAPACK) would get duplicate symbols: such a program depends on
//! servoscope with `default-features = false` and selects its BLAS/LAPACK as the `blas-src` /
//! `lapack-src` crates describe (for example `blas-src = { version = "0.10", features =
//! ["openblas"] }` with `openblas-src`), which then provides the eight routines.
//!
//! The sizes clarabel uses in servoscope are small (the LMIs of `qmm_mpc` are 12×12), so the
//! code is written for clarity, not for blocking or SIMD. [`ensure_linked`] must be called
//! before any PSD-cone solve: it references every symbol, so the linker keeps them even
//! though only clarabel (which does not depend on this crate) calls them.
//!
//! One routine per file, generic over the precision and exported for f64 and f32 there;
//! `strided` holds the Fortran-array views they share, `svd` the driver of `gesdd`/`gesvd`.

mod gemm;
mod gesdd;
mod gesvd;
mod potrf;
mod potrs;
mod strided;
mod svd;
mod syevr;
mod syr2k;
mod syrk;

pub use gemm::{dgemm_, sgemm_};
pub use gesdd::{dgesdd_, sgesdd_};
pub use gesvd::{dgesvd_, sgesvd_};
pub use potrf::{dpotrf_, spotrf_};
pub use potrs::{dpotrs_, spotrs_};
pub use syevr::{dsyevr_, ssyevr_};
pub use syr2k::{dsyr2k_, ssyr2k_};
pub use syrk::{dsyrk_, ssyrk_};

/// Keeps the exported symbols in the link (call once before a PSD-cone solve; it is free).
pub fn ensure_linked() {
    let symbols: [*const (); 16] = [
        dgemm_ as *const (),
        dsyrk_ as *const (),
        dsyr2k_ as *const (),
        dpotrf_ as *const (),
        dpotrs_ as *const (),
        dsyevr_ as *const (),
        dgesdd_ as *const (),
        dgesvd_ as *const (),
        sgemm_ as *const (),
        ssyrk_ as *const (),
        ssyr2k_ as *const (),
        spotrf_ as *const (),
        spotrs_ as *const (),
        ssyevr_ as *const (),
        sgesdd_ as *const (),
        sgesvd_ as *const (),
    ];
    std::hint::black_box(symbols);
}
