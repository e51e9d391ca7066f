//! Pure-Rust BLAS/LAPACK routines (`servoscope_blas_lapack`) against direct nalgebra
//! computations: every transpose/uplo/job/range option, edge sizes (1×1, n = 0), non-square
//! shapes, leading dimensions larger than the row count (the padding must stay untouched),
//! arrays the routine must not read (NaN garbage), `info` for failures and bad arguments, and
//! the `lwork = -1` workspace queries. Each check is generic over the precision, so the `s…`
//! (f32) routines run the same checks with a looser tolerance.

use nalgebra::{DMatrix, RealField};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servoscope_blas_lapack::{
    dgemm_, dgesdd_, dgesvd_, dpotrf_, dpotrs_, dsyevr_, dsyr2k_, dsyrk_, sgemm_, sgesdd_, sgesvd_,
    spotrf_, spotrs_, ssyevr_, ssyr2k_, ssyrk_,
};
use std::os::raw::{c_char, c_int};

// ----------------------------------------------------------------------------------------
// The routines of one precision, as Fortran-ABI function pointers
// ----------------------------------------------------------------------------------------

type Gemm<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_int,
    *const c_int,
    *const c_int,
    *const T,
    *const T,
    *const c_int,
    *const T,
    *const c_int,
    *const T,
    *mut T,
    *const c_int,
);
type Syrk<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_int,
    *const c_int,
    *const T,
    *const T,
    *const c_int,
    *const T,
    *mut T,
    *const c_int,
);
type Syr2k<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_int,
    *const c_int,
    *const T,
    *const T,
    *const c_int,
    *const T,
    *const c_int,
    *const T,
    *mut T,
    *const c_int,
);
type Potrf<T> = unsafe extern "C" fn(*const c_char, *const c_int, *mut T, *const c_int, *mut c_int);
type Potrs<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_int,
    *const c_int,
    *const T,
    *const c_int,
    *mut T,
    *const c_int,
    *mut c_int,
);
type Syevr<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    *const c_int,
    *mut T,
    *const c_int,
    *const T,
    *const T,
    *const c_int,
    *const c_int,
    *const T,
    *mut c_int,
    *mut T,
    *mut T,
    *const c_int,
    *mut c_int,
    *mut T,
    *const c_int,
    *mut c_int,
    *const c_int,
    *mut c_int,
);
type Gesdd<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_int,
    *const c_int,
    *mut T,
    *const c_int,
    *mut T,
    *mut T,
    *const c_int,
    *mut T,
    *const c_int,
    *mut T,
    *const c_int,
    *mut c_int,
    *mut c_int,
);
type Gesvd<T> = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_int,
    *const c_int,
    *mut T,
    *const c_int,
    *mut T,
    *mut T,
    *const c_int,
    *mut T,
    *const c_int,
    *mut T,
    *const c_int,
    *mut c_int,
);

/// A precision: its tolerance and its eight routines.
trait Scalar: RealField + Copy {
    /// Relative tolerance of the checks.
    const TOL: f64;
    const GEMM: Gemm<Self>;
    const SYRK: Syrk<Self>;
    const SYR2K: Syr2k<Self>;
    const POTRF: Potrf<Self>;
    const POTRS: Potrs<Self>;
    const SYEVR: Syevr<Self>;
    const GESDD: Gesdd<Self>;
    const GESVD: Gesvd<Self>;
    fn of(x: f64) -> Self;
    fn f64(self) -> f64;
}

impl Scalar for f64 {
    const TOL: f64 = 1e-10;
    const GEMM: Gemm<f64> = dgemm_;
    const SYRK: Syrk<f64> = dsyrk_;
    const SYR2K: Syr2k<f64> = dsyr2k_;
    const POTRF: Potrf<f64> = dpotrf_;
    const POTRS: Potrs<f64> = dpotrs_;
    const SYEVR: Syevr<f64> = dsyevr_;
    const GESDD: Gesdd<f64> = dgesdd_;
    const GESVD: Gesvd<f64> = dgesvd_;
    fn of(x: f64) -> f64 {
        x
    }
    fn f64(self) -> f64 {
        self
    }
}

impl Scalar for f32 {
    const TOL: f64 = 1e-4;
    const GEMM: Gemm<f32> = sgemm_;
    const SYRK: Syrk<f32> = ssyrk_;
    const SYR2K: Syr2k<f32> = ssyr2k_;
    const POTRF: Potrf<f32> = spotrf_;
    const POTRS: Potrs<f32> = spotrs_;
    const SYEVR: Syevr<f32> = ssyevr_;
    const GESDD: Gesdd<f32> = sgesdd_;
    const GESVD: Gesvd<f32> = sgesvd_;
    fn of(x: f64) -> f32 {
        x as f32
    }
    fn f64(self) -> f64 {
        f64::from(self)
    }
}

// ----------------------------------------------------------------------------------------
// Fortran arrays with padding, random matrices, comparisons
// ----------------------------------------------------------------------------------------

/// The value of the padding rows (`rows..ld` of every column) and of untouched outputs.
const PAD: f64 = -777.25;

/// A column-major `rows × cols` array with leading dimension `ld ≥ max(rows, 1)`.
#[derive(Clone)]
struct Array<T> {
    data: Vec<T>,
    rows: usize,
    cols: usize,
    ld: usize,
}

impl<T: Scalar> Array<T> {
    /// `rows × cols`, every element (and the padding) `value`; `extra` padding rows.
    fn filled(rows: usize, cols: usize, extra: usize, value: f64) -> Self {
        let ld = rows.max(1) + extra;
        let mut data = vec![T::of(PAD); (ld * cols).max(1)];
        for j in 0..cols {
            for i in 0..rows {
                data[i + j * ld] = T::of(value);
            }
        }
        Array {
            data,
            rows,
            cols,
            ld,
        }
    }

    /// A copy of `m` with `extra` padding rows holding [`PAD`].
    fn from(m: &DMatrix<T>, extra: usize) -> Self {
        let mut array = Self::filled(m.nrows(), m.ncols(), extra, PAD);
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                array.data[i + j * array.ld] = m[(i, j)];
            }
        }
        array
    }

    fn matrix(&self) -> DMatrix<T> {
        DMatrix::from_fn(self.rows, self.cols, |i, j| self.data[i + j * self.ld])
    }

    fn ld(&self) -> c_int {
        self.ld as c_int
    }

    fn assert_padding(&self, what: &str) {
        for j in 0..self.cols {
            for i in self.rows..self.ld {
                assert!(
                    self.data[i + j * self.ld] == T::of(PAD),
                    "{what}: padding ({i}, {j}) overwritten"
                );
            }
        }
    }
}

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Entries uniform in (-1, 1).
fn random<T: Scalar>(rng: &mut ChaCha8Rng, rows: usize, cols: usize) -> DMatrix<T> {
    DMatrix::from_fn(rows, cols, |_, _| T::of(rng.random_range(-1.0..1.0)))
}

/// A well-conditioned symmetric positive definite matrix `M Mᵀ + n I`.
fn random_spd<T: Scalar>(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<T> {
    let m = random::<T>(rng, n, n);
    &m * m.transpose() + DMatrix::identity(n, n) * T::of(n as f64)
}

fn random_symmetric<T: Scalar>(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<T> {
    let m = random::<T>(rng, n, n);
    (&m + m.transpose()) * T::of(0.5)
}

/// A random orthogonal matrix (Q of a QR factorisation).
fn random_orthogonal<T: Scalar>(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<T> {
    random::<T>(rng, n, n).qr().q()
}

fn max_abs<T: Scalar>(m: &DMatrix<T>) -> f64 {
    m.iter().fold(0.0, |acc, x| acc.max(x.f64().abs()))
}

/// Every entry of `m` within `TOL · max(scale, 1)` of zero.
fn assert_small<T: Scalar>(m: &DMatrix<T>, scale: f64, what: &str) {
    let err = max_abs(m);
    assert!(
        err <= T::TOL * scale.max(1.0),
        "{what}: max error {err:e} (scale {scale:e})"
    );
}

fn assert_close<T: Scalar>(got: &DMatrix<T>, want: &DMatrix<T>, what: &str) {
    assert_eq!(got.shape(), want.shape(), "{what}: shape");
    assert_small(&(got - want), max_abs(want), what);
}

fn assert_identity<T: Scalar>(m: &DMatrix<T>, what: &str) {
    assert_close(m, &DMatrix::identity(m.nrows(), m.ncols()), what);
}

fn vector<T: Scalar>(values: &[T]) -> DMatrix<T> {
    DMatrix::from_column_slice(values.len(), 1, values)
}

/// Equal, or both NaN (untouched garbage).
fn same<T: Scalar>(a: T, b: T) -> bool {
    a == b || (a.f64().is_nan() && b.f64().is_nan())
}

fn assert_same_data<T: Scalar>(got: &Array<T>, before: &Array<T>, what: &str) {
    let equal = got.data.len() == before.data.len()
        && got.data.iter().zip(&before.data).all(|(&a, &b)| same(a, b));
    assert!(equal, "{what}: array modified");
}

fn op<T: Scalar>(trans: u8, m: &DMatrix<T>) -> DMatrix<T> {
    if trans == b'N' {
        m.clone()
    } else {
        m.transpose()
    }
}

fn in_triangle(uplo: u8, i: usize, j: usize) -> bool {
    if uplo == b'U' {
        i <= j
    } else {
        i >= j
    }
}

/// `m` with the triangle other than `uplo` (strictly) set to NaN: a routine that must only
/// read the `uplo` triangle is then caught reading the other one.
fn with_nan_outside<T: Scalar>(m: &DMatrix<T>, uplo: u8) -> DMatrix<T> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| {
        if in_triangle(uplo, i, j) {
            m[(i, j)]
        } else {
            T::of(f64::NAN)
        }
    })
}

fn letter(c: u8) -> c_char {
    c as c_char
}

// ----------------------------------------------------------------------------------------
// BLAS level 3: gemm, syrk, syr2k
// ----------------------------------------------------------------------------------------

/// `C ← α op(A) op(B) + β C`, the sizes taken from the arrays.
fn call_gemm<T: Scalar>(
    ta: u8,
    tb: u8,
    alpha: f64,
    a: &Array<T>,
    b: &Array<T>,
    beta: f64,
    c: &mut Array<T>,
) {
    let (m, n) = (c.rows as c_int, c.cols as c_int);
    let k = if ta.eq_ignore_ascii_case(&b'N') {
        a.cols
    } else {
        a.rows
    } as c_int;
    let (alpha, beta) = (T::of(alpha), T::of(beta));
    // SAFETY: the arrays span the sizes and leading dimensions passed.
    unsafe {
        T::GEMM(
            &letter(ta),
            &letter(tb),
            &m,
            &n,
            &k,
            &alpha,
            a.data.as_ptr(),
            &a.ld(),
            b.data.as_ptr(),
            &b.ld(),
            &beta,
            c.data.as_mut_ptr(),
            &c.ld(),
        )
    }
}

/// (alpha, beta) pairs: beta = 0 (C must not be read: it holds NaN), alpha = 0, general.
const SCALARS: [(f64, f64); 5] = [(1.0, 0.0), (0.7, -1.3), (-2.0, 1.0), (0.0, 0.5), (1.5, 0.0)];

/// `C` for a call with `beta`: NaN garbage when beta = 0, random otherwise.
fn initial_c<T: Scalar>(rng: &mut ChaCha8Rng, rows: usize, cols: usize, beta: f64) -> DMatrix<T> {
    if beta == 0.0 {
        DMatrix::from_element(rows, cols, T::of(f64::NAN))
    } else {
        random(rng, rows, cols)
    }
}

fn check_gemm<T: Scalar>(seed: u64, shapes: &[(usize, usize, usize)], letters: &[(u8, u8)]) {
    let mut rng = rng(seed);
    for &(m, n, k) in shapes {
        for &(ta, tb) in letters {
            let (ta_up, tb_up) = (ta.to_ascii_uppercase(), tb.to_ascii_uppercase());
            for (alpha, beta) in SCALARS {
                let what = format!(
                    "gemm {}{} m={m} n={n} k={k} alpha={alpha} beta={beta}",
                    ta as char, tb as char
                );
                let (op_a, op_b) = (random::<T>(&mut rng, m, k), random::<T>(&mut rng, k, n));
                let a = Array::from(&op(ta_up, &op_a), 2);
                let b = Array::from(&op(tb_up, &op_b), 1);
                let c0 = initial_c::<T>(&mut rng, m, n, beta);
                let mut c = Array::from(&c0, 3);
                let (a_before, b_before) = (a.clone(), b.clone());
                call_gemm(ta, tb, alpha, &a, &b, beta, &mut c);
                let mut want = &op_a * &op_b * T::of(alpha);
                if beta != 0.0 {
                    want += c0 * T::of(beta);
                }
                assert_close(&c.matrix(), &want, &what);
                c.assert_padding(&what);
                assert_same_data(&a, &a_before, &what);
                assert_same_data(&b, &b_before, &what);
            }
        }
    }
}

const NT: [(u8, u8); 4] = [(b'N', b'N'), (b'N', b'T'), (b'T', b'N'), (b'T', b'T')];

#[test]
fn dgemm_all_transposes_and_scalars_match_nalgebra() {
    let shapes = [
        (1, 1, 1),
        (3, 4, 5),
        (6, 2, 3),
        (2, 7, 1),
        (5, 5, 5),
        (0, 3, 2),
        (3, 0, 2),
        (3, 2, 0),
        (0, 0, 0),
    ];
    check_gemm::<f64>(1, &shapes, &NT);
}

#[test]
fn dgemm_accepts_lowercase_and_conjugate_transpose_letters() {
    let letters = [(b'n', b't'), (b't', b'n'), (b'C', b'c'), (b'c', b'N')];
    check_gemm::<f64>(2, &[(4, 3, 5), (1, 1, 1)], &letters);
}

#[test]
fn sgemm_matches_nalgebra() {
    check_gemm::<f32>(3, &[(1, 1, 1), (4, 3, 5), (2, 6, 3)], &NT);
}

/// For syrk/syr2k: the `uplo` triangle of `got` equals that of `want`, the other triangle is
/// `before` unchanged (bit for bit, NaN included).
fn check_triangle<T: Scalar>(
    got: &DMatrix<T>,
    before: &DMatrix<T>,
    want: &DMatrix<T>,
    uplo: u8,
    what: &str,
) {
    let tol = T::TOL * (1.0 + max_abs(want));
    for j in 0..got.ncols() {
        for i in 0..got.nrows() {
            let (g, w) = (got[(i, j)], want[(i, j)]);
            if in_triangle(uplo, i, j) {
                let err = (g - w).f64().abs();
                assert!(
                    err <= tol,
                    "{what}: ({i}, {j}) got {} want {}",
                    g.f64(),
                    w.f64()
                );
            } else {
                assert!(
                    same(g, before[(i, j)]),
                    "{what}: ({i}, {j}) outside the triangle"
                );
            }
        }
    }
}

/// `syrk` (when `b` is `None`) or `syr2k`: the sizes taken from the arrays.
fn call_rank_k<T: Scalar>(
    uplo: u8,
    trans: u8,
    alpha: f64,
    a: &Array<T>,
    b: Option<&Array<T>>,
    beta: f64,
    c: &mut Array<T>,
) {
    let n = c.rows as c_int;
    let k = if trans == b'N' { a.cols } else { a.rows } as c_int;
    let (alpha, beta) = (T::of(alpha), T::of(beta));
    // SAFETY: the arrays span the sizes and leading dimensions passed.
    unsafe {
        match b {
            None => T::SYRK(
                &letter(uplo),
                &letter(trans),
                &n,
                &k,
                &alpha,
                a.data.as_ptr(),
                &a.ld(),
                &beta,
                c.data.as_mut_ptr(),
                &c.ld(),
            ),
            Some(b) => T::SYR2K(
                &letter(uplo),
                &letter(trans),
                &n,
                &k,
                &alpha,
                a.data.as_ptr(),
                &a.ld(),
                b.data.as_ptr(),
                &b.ld(),
                &beta,
                c.data.as_mut_ptr(),
                &c.ld(),
            ),
        }
    }
}

/// syrk (`two = false`: `α op(A) op(A)ᵀ`) or syr2k (`α (op(A) op(B)ᵀ + op(B) op(A)ᵀ)`), with
/// op(A) n×k stored as A (trans N) or Aᵀ (trans T).
fn check_rank_k<T: Scalar>(seed: u64, two: bool, shapes: &[(usize, usize)]) {
    let mut rng = rng(seed);
    for &(n, k) in shapes {
        for uplo in [b'U', b'L'] {
            for trans in [b'N', b'T'] {
                for (alpha, beta) in SCALARS {
                    let what = format!(
                        "{} uplo={} trans={} n={n} k={k} alpha={alpha} beta={beta}",
                        if two { "syr2k" } else { "syrk" },
                        uplo as char,
                        trans as char
                    );
                    let (op_a, op_b) = (random::<T>(&mut rng, n, k), random::<T>(&mut rng, n, k));
                    let a = Array::from(&op(trans, &op_a), 2);
                    let b = Array::from(&op(trans, &op_b), 1);
                    let c0 = initial_c::<T>(&mut rng, n, n, beta);
                    let mut c = Array::from(&c0, 3);
                    let (a_before, b_before) = (a.clone(), b.clone());
                    let product = if two {
                        &op_a * op_b.transpose() + &op_b * op_a.transpose()
                    } else {
                        &op_a * op_a.transpose()
                    };
                    call_rank_k(uplo, trans, alpha, &a, two.then_some(&b), beta, &mut c);
                    let mut want = product * T::of(alpha);
                    if beta != 0.0 {
                        want += &c0 * T::of(beta);
                    }
                    check_triangle(&c.matrix(), &c0, &want, uplo, &what);
                    c.assert_padding(&what);
                    assert_same_data(&a, &a_before, &what);
                    assert_same_data(&b, &b_before, &what);
                }
            }
        }
    }
}

const RANK_K_SHAPES: [(usize, usize); 8] = [
    (1, 1),
    (4, 3),
    (3, 6),
    (6, 1),
    (5, 5),
    (0, 2),
    (3, 0),
    (0, 0),
];

#[test]
fn dsyrk_writes_only_the_named_triangle() {
    check_rank_k::<f64>(10, false, &RANK_K_SHAPES);
}

#[test]
fn dsyr2k_writes_only_the_named_triangle() {
    check_rank_k::<f64>(11, true, &RANK_K_SHAPES);
}

#[test]
fn ssyrk_and_ssyr2k_match_nalgebra() {
    check_rank_k::<f32>(12, false, &[(1, 1), (4, 3), (3, 5)]);
    check_rank_k::<f32>(13, true, &[(1, 1), (4, 3), (3, 5)]);
}

// ----------------------------------------------------------------------------------------
// LAPACK: potrf, potrs
// ----------------------------------------------------------------------------------------

fn call_potrf<T: Scalar>(uplo: u8, a: &mut Array<T>) -> c_int {
    let (n, mut info) = (a.rows as c_int, 99);
    // SAFETY: `a` spans n×n with its leading dimension.
    unsafe { T::POTRF(&letter(uplo), &n, a.data.as_mut_ptr(), &a.ld(), &mut info) };
    info
}

fn call_potrs<T: Scalar>(uplo: u8, factor: &Array<T>, b: &mut Array<T>) -> c_int {
    let (n, nrhs, mut info) = (factor.rows as c_int, b.cols as c_int, 99);
    // SAFETY: `factor` spans n×n and `b` n×nrhs with their leading dimensions.
    unsafe {
        T::POTRS(
            &letter(uplo),
            &n,
            &nrhs,
            factor.data.as_ptr(),
            &factor.ld(),
            b.data.as_mut_ptr(),
            &b.ld(),
            &mut info,
        )
    };
    info
}

/// The `uplo` triangle of `m`, zeros elsewhere.
fn triangle<T: Scalar>(m: &DMatrix<T>, uplo: u8) -> DMatrix<T> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| {
        if in_triangle(uplo, i, j) {
            m[(i, j)]
        } else {
            T::zero()
        }
    })
}

/// Factorises a random SPD matrix of each size with both triangles (the other triangle NaN),
/// checks `UᵀU = A` / `LLᵀ = A` and the factor against nalgebra's Cholesky, then solves
/// `A X = B` for each number of right-hand sides.
fn check_cholesky<T: Scalar>(seed: u64, sizes: &[usize], nrhs: &[usize]) {
    let mut rng = rng(seed);
    for &n in sizes {
        for uplo in [b'U', b'L'] {
            let what = format!("potrf uplo={} n={n}", uplo as char);
            let a = random_spd::<T>(&mut rng, n);
            let mut factor = Array::from(&with_nan_outside(&a, uplo), 2);
            assert_eq!(call_potrf(uplo, &mut factor), 0, "{what}: info");
            factor.assert_padding(&what);
            let got = factor.matrix();
            let t = triangle(&got, uplo);
            let product = if uplo == b'U' {
                t.transpose() * &t
            } else {
                &t * t.transpose()
            };
            assert_close(&product, &a, &format!("{what}: reconstruction"));
            let l = nalgebra::Cholesky::new(a.clone()).expect("SPD").l();
            let want = if uplo == b'U' { l.transpose() } else { l };
            assert_close(&t, &want, &format!("{what}: factor vs nalgebra"));
            for i in 0..n {
                for j in 0..n {
                    if !in_triangle(uplo, i, j) {
                        assert!(got[(i, j)].f64().is_nan(), "{what}: ({i}, {j}) written");
                    }
                }
            }
            for &r in nrhs {
                let what = format!("potrs uplo={} n={n} nrhs={r}", uplo as char);
                let rhs = random::<T>(&mut rng, n, r);
                let mut b = Array::from(&rhs, 1);
                let factor_before = factor.clone();
                assert_eq!(call_potrs(uplo, &factor, &mut b), 0, "{what}: info");
                b.assert_padding(&what);
                assert_same_data(&factor, &factor_before, &what);
                let x = b.matrix();
                assert_small(&(&a * &x - &rhs), max_abs(&a) * (1.0 + max_abs(&x)), &what);
                let want = nalgebra::Cholesky::new(a.clone()).expect("SPD").solve(&rhs);
                assert_close(&x, &want, &format!("{what}: vs nalgebra"));
            }
        }
    }
}

#[test]
fn dpotrf_dpotrs_factor_and_solve_like_nalgebra() {
    check_cholesky::<f64>(20, &[0, 1, 2, 5, 8], &[0, 1, 3]);
}

#[test]
fn spotrf_spotrs_factor_and_solve_like_nalgebra() {
    check_cholesky::<f32>(21, &[1, 4, 6], &[2]);
}

#[test]
fn dpotrf_accepts_lowercase_uplo() {
    let mut rng = rng(22);
    let a = random_spd::<f64>(&mut rng, 4);
    for (lower, upper) in [(b'u', b'U'), (b'l', b'L')] {
        let mut got = Array::from(&a, 1);
        let mut want = Array::from(&a, 1);
        assert_eq!(call_potrf(lower, &mut got), 0);
        assert_eq!(call_potrf(upper, &mut want), 0);
        assert_same_data(&got, &want, "potrf lowercase uplo");
        let mut x = Array::from(&DMatrix::from_element(4, 1, 1.0), 0);
        let mut y = x.clone();
        assert_eq!(call_potrs(lower, &got, &mut x), 0);
        assert_eq!(call_potrs(upper, &want, &mut y), 0);
        assert_same_data(&x, &y, "potrs lowercase uplo");
    }
}

#[test]
fn dpotrf_reports_the_order_of_the_failing_minor() {
    // Leading minors 4, 4, -3 (third fails), then positive again (the 3 on the diagonal).
    let third = DMatrix::from_row_slice(
        4,
        4,
        &[
            4.0, 2.0, 0.0, 0.0, //
            2.0, 2.0, 1.0, 0.0, //
            0.0, 1.0, 0.25, 0.0, //
            0.0, 0.0, 0.0, 3.0,
        ],
    );
    let cases: [(&str, DMatrix<f64>, c_int); 5] = [
        ("third minor negative", third, 3),
        (
            "negative (1,1)",
            DMatrix::from_diagonal_element(3, 3, -1.0),
            1,
        ),
        ("1×1 zero", DMatrix::zeros(1, 1), 1),
        (
            "singular PSD [[1,1],[1,1]]",
            DMatrix::from_element(2, 2, 1.0),
            2,
        ),
        (
            "NaN on the diagonal",
            DMatrix::from_diagonal(&nalgebra::dvector![1.0, f64::NAN]),
            2,
        ),
    ];
    for (what, a, want) in cases {
        for uplo in [b'U', b'L'] {
            let mut array = Array::from(&a, 1);
            let info = call_potrf(uplo, &mut array);
            assert_eq!(info, want, "{what} uplo={}", uplo as char);
            array.assert_padding(what);
        }
    }
}

#[test]
fn potrf_potrs_reject_bad_arguments() {
    let a = Array::from(&DMatrix::<f64>::identity(3, 3), 0);
    let mut b = Array::from(&DMatrix::<f64>::zeros(3, 1), 0);
    assert_eq!(call_potrf(b'X', &mut a.clone()), -1, "potrf bad uplo");
    assert_eq!(call_potrs(b'X', &a, &mut b), -1, "potrs bad uplo");
    let mut info = 0;
    let (bad, three, one, two) = (-1, 3, 1, 2);
    let mut data = a.data.clone();
    // SAFETY: the array spans 3×3 with leading dimension 3; bad sizes are rejected up front.
    unsafe {
        dpotrf_(&letter(b'U'), &bad, data.as_mut_ptr(), &three, &mut info);
        assert_eq!(info, -2, "potrf n < 0");
        dpotrf_(&letter(b'U'), &three, data.as_mut_ptr(), &two, &mut info);
        assert_eq!(info, -4, "potrf lda < n");
        let mut rhs = [0.0; 3];
        dpotrs_(
            &letter(b'L'),
            &bad,
            &one,
            data.as_ptr(),
            &three,
            rhs.as_mut_ptr(),
            &three,
            &mut info,
        );
        assert_eq!(info, -2, "potrs n < 0");
        dpotrs_(
            &letter(b'L'),
            &three,
            &bad,
            data.as_ptr(),
            &three,
            rhs.as_mut_ptr(),
            &three,
            &mut info,
        );
        assert_eq!(info, -3, "potrs nrhs < 0");
    }
    assert_same_data(&Array { data, ..a.clone() }, &a, "rejected calls leave A");
}

// ----------------------------------------------------------------------------------------
// LAPACK: syevr
// ----------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug)]
enum Range {
    All,
    /// Eigenvalues in (vl, vu].
    Values(f64, f64),
    /// Eigenvalues il..=iu (1-based).
    Indices(usize, usize),
}

struct Eigen<T> {
    info: c_int,
    /// The count of eigenvalues found.
    m: usize,
    /// The first `m` entries of `w`.
    values: Vec<T>,
    /// n×m, for jobz V.
    vectors: Option<DMatrix<T>>,
}

fn eigen_ranges(range: Range) -> (u8, f64, f64, c_int, c_int) {
    match range {
        Range::All => (b'A', 0.0, 0.0, 0, 0),
        Range::Values(vl, vu) => (b'V', vl, vu, 0, 0),
        Range::Indices(il, iu) => (b'I', 0.0, 0.0, il as c_int, iu as c_int),
    }
}

/// Calls syevr on `a` (the `uplo` triangle is read) after a workspace query, whose answer
/// (≥ 26n and ≥ 10n, A untouched) is checked and used as lwork/liwork. Checks the padding of
/// A and Z and the isuppz ranges.
fn call_syevr<T: Scalar>(jobz: u8, range: Range, uplo: u8, a: &mut Array<T>) -> Eigen<T> {
    let n = a.rows;
    let (range_letter, vl, vu, il, iu) = eigen_ranges(range);
    let (vl, vu, abstol) = (T::of(vl), T::of(vu), T::zero());
    let mut z = if jobz == b'V' {
        Array::<T>::filled(n, n, 1, PAD)
    } else {
        Array::<T>::filled(1, 1, 0, PAD)
    };
    let mut w = vec![T::of(PAD); n.max(1)];
    let mut isuppz: Vec<c_int> = vec![-7; 2 * n.max(1)];
    let (mut m, mut info): (c_int, c_int) = (-7, 99);
    let call = |a: &mut Array<T>,
                m: &mut c_int,
                w: &mut [T],
                z: &mut Array<T>,
                isuppz: &mut [c_int],
                work: &mut [T],
                lwork: c_int,
                iwork: &mut [c_int],
                liwork: c_int,
                info: &mut c_int| {
        // SAFETY: every array spans what n, the job and the leading dimensions describe.
        unsafe {
            T::SYEVR(
                &letter(jobz),
                &letter(range_letter),
                &letter(uplo),
                &(n as c_int),
                a.data.as_mut_ptr(),
                &a.ld(),
                &vl,
                &vu,
                &il,
                &iu,
                &abstol,
                m,
                w.as_mut_ptr(),
                z.data.as_mut_ptr(),
                &z.ld(),
                isuppz.as_mut_ptr(),
                work.as_mut_ptr(),
                &lwork,
                iwork.as_mut_ptr(),
                &liwork,
                info,
            )
        }
    };
    let before = a.clone();
    let (mut work, mut iwork) = (vec![T::zero(); 1], vec![0; 1]);
    call(
        a,
        &mut m,
        &mut w,
        &mut z,
        &mut isuppz,
        &mut work,
        -1,
        &mut iwork,
        -1,
        &mut info,
    );
    if info != 0 {
        return Eigen {
            info,
            m: 0,
            values: vec![],
            vectors: None,
        };
    }
    assert_same_data(a, &before, "syevr workspace query");
    let (lwork, liwork) = (work[0].f64() as usize, iwork[0] as usize);
    assert!(lwork >= (26 * n).max(1), "syevr lwork {lwork} for n={n}");
    assert!(liwork >= (10 * n).max(1), "syevr liwork {liwork} for n={n}");
    let (mut work, mut iwork) = (vec![T::zero(); lwork], vec![0; liwork]);
    let (lwork, liwork) = (lwork as c_int, liwork as c_int);
    call(
        a,
        &mut m,
        &mut w,
        &mut z,
        &mut isuppz,
        &mut work,
        lwork,
        &mut iwork,
        liwork,
        &mut info,
    );
    a.assert_padding("syevr A");
    z.assert_padding("syevr Z");
    if info != 0 {
        return Eigen {
            info,
            m: 0,
            values: vec![],
            vectors: None,
        };
    }
    let m = usize::try_from(m).expect("m ≥ 0");
    assert!(m <= n, "syevr m={m} > n={n}");
    let vectors = (jobz == b'V').then(|| z.matrix().columns(0, m).into_owned());
    if jobz == b'V' {
        for pair in isuppz[..2 * m].chunks(2) {
            let ok = 1 <= pair[0] && pair[0] <= pair[1] && pair[1] <= n as c_int;
            assert!(ok, "syevr isuppz {pair:?} for n={n}");
        }
    }
    Eigen {
        info,
        m,
        values: w[..m].to_vec(),
        vectors,
    }
}

/// The eigenvalues (ascending) of symmetric `a` that `range` selects.
fn selected<T: Scalar>(sorted: &[f64], range: Range) -> Vec<T> {
    let chosen: Vec<f64> = match range {
        Range::All => sorted.to_vec(),
        Range::Values(vl, vu) => sorted
            .iter()
            .copied()
            .filter(|&x| x > vl && x <= vu)
            .collect(),
        Range::Indices(il, iu) => sorted[il - 1..iu].to_vec(),
    };
    chosen.into_iter().map(T::of).collect()
}

fn sorted_eigenvalues<T: Scalar>(a: &DMatrix<T>) -> Vec<f64> {
    let mut values: Vec<f64> = a.symmetric_eigenvalues().iter().map(|x| x.f64()).collect();
    values.sort_by(|x, y| x.partial_cmp(y).expect("finite"));
    values
}

/// syevr on symmetric `a` for one job/range/uplo: the `uplo` triangle only is read (the other
/// holds NaN and stays untouched), m is the count, the values ascend and match nalgebra's,
/// and for jobz V: `A V = V Λ` and `VᵀV = I`.
fn check_syevr<T: Scalar>(a: &DMatrix<T>, jobz: u8, range: Range, uplo: u8) {
    let n = a.nrows();
    let what = format!(
        "syevr jobz={} {range:?} uplo={} n={n}",
        jobz as char, uplo as char
    );
    let sorted = sorted_eigenvalues(a);
    let want = selected::<T>(&sorted, range);
    let input = with_nan_outside(a, uplo);
    let mut array = Array::from(&input, 2);
    let eig = call_syevr(jobz, range, uplo, &mut array);
    assert_eq!(eig.info, 0, "{what}: info");
    assert_eq!(eig.m, want.len(), "{what}: m");
    assert!(
        eig.values.windows(2).all(|p| p[0] <= p[1]),
        "{what}: not ascending"
    );
    let scale = max_abs(a);
    assert_small(
        &(vector(&eig.values) - vector(&want)),
        scale,
        &format!("{what}: values"),
    );
    let after = array.matrix();
    for j in 0..n {
        for i in 0..n {
            if !in_triangle(uplo, i, j) {
                assert!(after[(i, j)].f64().is_nan(), "{what}: ({i}, {j}) written");
            }
        }
    }
    match (jobz, &eig.vectors) {
        (b'V', Some(v)) => {
            let lambda = DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&eig.values));
            assert_small(&(a * v - v * lambda), scale, &format!("{what}: A V = V Λ"));
            assert_identity(&(v.transpose() * v), &format!("{what}: VᵀV = I"));
        }
        (b'V', None) => panic!("{what}: no vectors"),
        _ => {}
    }
}

/// The ranges to try for n: all, an index window, a single index, a value window between
/// eigenvalues (its bounds at midpoints, so the count is exact), an empty value window, and
/// a window around all of them.
fn ranges_for(sorted: &[f64]) -> Vec<Range> {
    let n = sorted.len();
    let mid = |i: usize| 0.5 * (sorted[i] + sorted[i + 1]);
    let mut ranges = vec![
        Range::All,
        Range::Indices(1, n),
        Range::Indices(n, n),
        Range::Values(sorted[0] - 1.0, sorted[n - 1] + 1.0),
        Range::Values(sorted[n - 1] + 1.0, sorted[n - 1] + 2.0),
    ];
    if n >= 3 {
        ranges.push(Range::Indices(2, n - 1));
        ranges.push(Range::Values(mid(0), mid(n - 2)));
        // Empty: a narrow window between the two smallest eigenvalues (1e-3 of their gap,
        // so it stays a proper window, vl < vu, in f32 too).
        let w = 1e-3 * (sorted[1] - sorted[0]).max(1e-6);
        ranges.push(Range::Values(mid(0) - w, mid(0) + w));
    }
    ranges
}

fn check_syevr_all_options<T: Scalar>(seed: u64, sizes: &[usize]) {
    let mut rng = rng(seed);
    for &n in sizes {
        let a = random_symmetric::<T>(&mut rng, n);
        for range in ranges_for(&sorted_eigenvalues(&a)) {
            for jobz in [b'N', b'V'] {
                for uplo in [b'U', b'L'] {
                    check_syevr(&a, jobz, range, uplo);
                }
            }
        }
    }
}

#[test]
fn dsyevr_all_jobs_ranges_and_triangles_match_nalgebra() {
    check_syevr_all_options::<f64>(30, &[1, 2, 3, 5, 8]);
}

#[test]
fn ssyevr_matches_nalgebra() {
    check_syevr_all_options::<f32>(31, &[1, 4, 6]);
}

#[test]
fn dsyevr_repeated_zero_and_closed_form_eigenvalues() {
    let mut rng = rng(32);
    // The second-difference matrix tridiag(-1, 2, -1): λ_k = 2 - 2 cos(kπ/(n+1)).
    let n = 6;
    let second_difference = DMatrix::from_fn(n, n, |i, j| match i.abs_diff(j) {
        0 => 2.0,
        1 => -1.0,
        _ => 0.0,
    });
    let second_difference_values = (1..=n)
        .map(|k| 2.0 - 2.0 * (k as f64 * std::f64::consts::PI / (n + 1) as f64).cos())
        .collect();
    let q = random_orthogonal::<f64>(&mut rng, 5);
    let diag = nalgebra::dvector![0.0, 2.0, 0.0, 5.0, 2.0];
    let rank3 = &q * DMatrix::from_diagonal(&diag) * q.transpose();
    let u = random::<f64>(&mut rng, 4, 1);
    let cases = [
        (
            "rank 3, double 0 and double 2",
            rank3,
            vec![0.0, 0.0, 2.0, 2.0, 5.0],
        ),
        ("zero 3×3", DMatrix::zeros(3, 3), vec![0.0; 3]),
        ("identity 4×4", DMatrix::identity(4, 4), vec![1.0; 4]),
        (
            "outer product u uᵀ",
            &u * u.transpose(),
            vec![0.0, 0.0, 0.0, u.norm_squared()],
        ),
        (
            "all-ones 5×5",
            DMatrix::from_element(5, 5, 1.0),
            vec![0.0, 0.0, 0.0, 0.0, 5.0],
        ),
        (
            "tridiag(-1, 2, -1) 6×6",
            second_difference,
            second_difference_values,
        ),
    ];
    for (what, a, want) in cases {
        for jobz in [b'N', b'V'] {
            for uplo in [b'U', b'L'] {
                check_syevr(&a, jobz, Range::All, uplo);
                check_syevr(&a, jobz, Range::Indices(1, 2), uplo);
                let mut array = Array::from(&a, 0);
                let eig = call_syevr(jobz, Range::All, uplo, &mut array);
                let got = vector(&eig.values);
                assert_small(&(got - vector(&want)), 1.0, &format!("{what}: values"));
            }
        }
    }
}

/// Calls syevr with `jobz = V`, `range = A` and explicit workspace sizes; returns
/// (info, work[0], iwork[0]) and checks whether A changed.
fn syevr_with_workspace(n: usize, lwork: c_int, liwork: c_int) -> (c_int, f64, c_int, bool) {
    let a = Array::from(&random_symmetric::<f64>(&mut rng(33), n), 1);
    let mut array = a.clone();
    let mut z = vec![0.0; (n * n).max(1)];
    let mut w = vec![0.0; n.max(1)];
    let mut isuppz = vec![0; (2 * n).max(1)];
    let mut work = vec![0.0; lwork.max(1) as usize];
    let mut iwork = vec![0; liwork.max(1) as usize];
    let (mut m, mut info) = (0, 99);
    let (zero, ldz) = (0.0, n.max(1) as c_int);
    // SAFETY: the arrays span n×n (Z, with ldz = n), n values, 2n isuppz and the workspaces.
    unsafe {
        dsyevr_(
            &letter(b'V'),
            &letter(b'A'),
            &letter(b'L'),
            &(n as c_int),
            array.data.as_mut_ptr(),
            &array.ld(),
            &zero,
            &zero,
            &0,
            &0,
            &zero,
            &mut m,
            w.as_mut_ptr(),
            z.as_mut_ptr(),
            &ldz,
            isuppz.as_mut_ptr(),
            work.as_mut_ptr(),
            &lwork,
            iwork.as_mut_ptr(),
            &liwork,
            &mut info,
        )
    };
    let unchanged = array.data == a.data;
    (info, work[0], iwork[0], unchanged)
}

#[test]
fn dsyevr_workspace_query_and_too_small_workspaces() {
    for n in [1, 3, 12] {
        for (lwork, liwork) in [(-1, -1), (-1, 10 * n as c_int), (26 * n as c_int, -1)] {
            let (info, work0, iwork0, unchanged) = syevr_with_workspace(n, lwork, liwork);
            let what = format!("query n={n} lwork={lwork} liwork={liwork}");
            assert_eq!(info, 0, "{what}: info");
            assert!(work0 >= (26 * n) as f64, "{what}: work[0] = {work0}");
            assert!(iwork0 >= (10 * n) as c_int, "{what}: iwork[0] = {iwork0}");
            assert!(unchanged, "{what}: A modified by the query");
        }
        let (lwork, liwork) = (26 * n as c_int, 10 * n as c_int);
        assert_eq!(
            syevr_with_workspace(n, lwork, liwork).0,
            0,
            "n={n} exact workspace"
        );
        assert_eq!(
            syevr_with_workspace(n, lwork - 1, liwork).0,
            -18,
            "n={n} lwork short"
        );
        assert_eq!(
            syevr_with_workspace(n, lwork, liwork - 1).0,
            -20,
            "n={n} liwork short"
        );
    }
}

#[test]
fn dsyevr_rejects_bad_arguments() {
    let a = random_symmetric::<f64>(&mut rng(34), 3);
    let cases: [(u8, Range, u8, c_int); 7] = [
        (b'X', Range::All, b'U', -1),
        (b'V', Range::All, b'X', -3),
        (b'V', Range::Indices(0, 2), b'U', -9),
        (b'V', Range::Indices(4, 4), b'U', -9),
        (b'V', Range::Indices(2, 1), b'U', -10),
        (b'V', Range::Indices(1, 4), b'U', -10),
        (b'N', Range::Indices(3, 2), b'L', -10),
    ];
    for (jobz, range, uplo, want) in cases {
        let mut array = Array::from(&a, 0);
        let eig = call_syevr(jobz, range, uplo, &mut array);
        assert_eq!(
            eig.info, want,
            "jobz={} {range:?} uplo={}",
            jobz as char, uplo as char
        );
    }
    // A bad range letter, through the raw call (Range cannot express it).
    let (mut m, mut info, n, zero) = (0, 99, 3, 0.0);
    let mut data = Array::from(&a, 0).data;
    let (mut w, mut z, mut isuppz) = ([0.0; 3], [0.0; 9], [0; 6]);
    let (mut work, mut iwork) = ([0.0; 78], [0; 30]);
    // SAFETY: the arrays span what n = 3 needs.
    unsafe {
        dsyevr_(
            &letter(b'V'),
            &letter(b'X'),
            &letter(b'U'),
            &n,
            data.as_mut_ptr(),
            &n,
            &zero,
            &zero,
            &1,
            &1,
            &zero,
            &mut m,
            w.as_mut_ptr(),
            z.as_mut_ptr(),
            &n,
            isuppz.as_mut_ptr(),
            work.as_mut_ptr(),
            &78,
            iwork.as_mut_ptr(),
            &30,
            &mut info,
        )
    };
    assert_eq!(info, -2, "bad range letter");
}

// ----------------------------------------------------------------------------------------
// LAPACK: gesdd, gesvd
// ----------------------------------------------------------------------------------------

struct Svd<T> {
    info: c_int,
    s: Vec<T>,
    /// m×m (job A) or m×k (job S).
    u: Option<DMatrix<T>>,
    /// n×n (job A) or k×n (job S).
    vt: Option<DMatrix<T>>,
}

/// Columns of U (rows of Vᵀ) a job letter asks for, with `full` = m (n) and k = min(m, n).
fn job_count(job: u8, full: usize, k: usize) -> Option<usize> {
    match job {
        b'A' => Some(full),
        b'S' => Some(k),
        _ => None,
    }
}

/// LAPACK's documented minimal lwork (3.7+): gesdd when `jobvt` is `None`, else gesvd.
fn minimal_lwork(jobu: u8, jobvt: Option<u8>, m: usize, n: usize) -> usize {
    let (k, l) = (m.min(n), m.max(n));
    let need = match jobvt {
        None if jobu == b'N' => 3 * k + l.max(7 * k),
        None => 3 * k + l.max(4 * k * k + 4 * k),
        Some(_) => (3 * k + l).max(5 * k),
    };
    if k == 0 {
        1
    } else {
        need
    }
}

/// gesdd (`jobvt = None`: one job for both) or gesvd on a copy of `a` with padded leading
/// dimensions: a workspace query first (its answer ≥ LAPACK's minimum, A untouched), then the
/// call with that lwork. Checks the padding of A, U and Vᵀ.
fn call_svd<T: Scalar>(jobu: u8, jobvt: Option<u8>, a: &DMatrix<T>) -> Svd<T> {
    let (m, n) = a.shape();
    let k = m.min(n);
    let job_v = jobvt.unwrap_or(jobu);
    let (u_cols, vt_rows) = (job_count(jobu, m, k), job_count(job_v, n, k));
    let mut u = match u_cols {
        Some(cols) => Array::<T>::filled(m, cols, 2, PAD),
        None => Array::filled(1, 1, 0, PAD),
    };
    let mut vt = match vt_rows {
        Some(rows) => Array::<T>::filled(rows, n, 1, PAD),
        None => Array::filled(1, 1, 0, PAD),
    };
    let mut array = Array::from(a, 3);
    let mut s = vec![T::of(PAD); k.max(1)];
    let mut iwork: Vec<c_int> = vec![0; (8 * k).max(1)];
    let (mi, ni) = (m as c_int, n as c_int);
    let mut info: c_int = 99;
    let mut call = |array: &mut Array<T>, work: &mut [T], lwork: c_int, info: &mut c_int| {
        // SAFETY: every array spans what m, n, the jobs and the leading dimensions describe.
        unsafe {
            match jobvt {
                None => T::GESDD(
                    &letter(jobu),
                    &mi,
                    &ni,
                    array.data.as_mut_ptr(),
                    &array.ld(),
                    s.as_mut_ptr(),
                    u.data.as_mut_ptr(),
                    &u.ld(),
                    vt.data.as_mut_ptr(),
                    &vt.ld(),
                    work.as_mut_ptr(),
                    &lwork,
                    iwork.as_mut_ptr(),
                    info,
                ),
                Some(jv) => T::GESVD(
                    &letter(jobu),
                    &letter(jv),
                    &mi,
                    &ni,
                    array.data.as_mut_ptr(),
                    &array.ld(),
                    s.as_mut_ptr(),
                    u.data.as_mut_ptr(),
                    &u.ld(),
                    vt.data.as_mut_ptr(),
                    &vt.ld(),
                    work.as_mut_ptr(),
                    &lwork,
                    info,
                ),
            }
        }
    };
    let before = array.clone();
    let mut work = vec![T::zero(); 1];
    call(&mut array, &mut work, -1, &mut info);
    assert_eq!(info, 0, "svd workspace query: info");
    assert_same_data(&array, &before, "svd workspace query");
    let lwork = work[0].f64() as usize;
    let need = minimal_lwork(jobu, jobvt, m, n);
    assert!(lwork >= need, "svd lwork {lwork} < {need} for {m}×{n}");
    let mut work = vec![T::zero(); lwork];
    call(&mut array, &mut work, lwork as c_int, &mut info);
    array.assert_padding("svd A");
    u.assert_padding("svd U");
    vt.assert_padding("svd Vt");
    Svd {
        info,
        s: s[..k].to_vec(),
        u: u_cols.map(|_| u.matrix()),
        vt: vt_rows.map(|_| vt.matrix()),
    }
}

/// The SVD of `a` for one job combination: info 0, s descending and equal to nalgebra's, U
/// and Vᵀ orthonormal (all m / n of them for job A), `U_kᵀ A` and `A V_k` with orthogonal
/// rows/columns of norms s (so each vector set is right even without the other), the
/// completed vectors of job A orthogonal to the range of A (Aᵀ), and `U Σ Vᵀ = A`.
fn check_svd<T: Scalar>(a: &DMatrix<T>, jobu: u8, jobvt: Option<u8>) {
    let (m, n) = a.shape();
    let k = m.min(n);
    let what = match jobvt {
        None => format!("gesdd jobz={} {m}×{n}", jobu as char),
        Some(jv) => format!("gesvd jobu={} jobvt={} {m}×{n}", jobu as char, jv as char),
    };
    let out = call_svd(jobu, jobvt, a);
    assert_eq!(out.info, 0, "{what}: info");
    assert!(
        out.s.windows(2).all(|p| p[0] >= p[1]),
        "{what}: not descending"
    );
    assert!(
        out.s.iter().all(|&x| x >= T::zero()),
        "{what}: negative singular value"
    );
    let want = a.clone().svd(false, false).singular_values;
    let s = vector(&out.s);
    let (sum_s2, frobenius2) = (s.norm_squared().f64(), a.norm_squared().f64());
    let frobenius_err = (sum_s2 - frobenius2).abs();
    assert!(
        frobenius_err <= T::TOL * frobenius2.max(1.0),
        "{what}: Σσ² = {sum_s2} but ‖A‖²_F = {frobenius2}"
    );
    assert_close(
        &s,
        &DMatrix::from_column_slice(k, 1, want.as_slice()),
        &format!("{what}: s"),
    );
    let smax = max_abs(&s);
    let sigma2 = DMatrix::from_diagonal(&s.column(0).map(|x| x * x));
    if let Some(u) = &out.u {
        assert_eq!(u.nrows(), m, "{what}: U rows");
        assert_identity(&(u.transpose() * u), &format!("{what}: UᵀU = I"));
        let g = u.columns(0, k).transpose() * a;
        assert_small(
            &(&g * g.transpose() - &sigma2),
            smax * smax,
            &format!("{what}: U_kᵀA"),
        );
        if u.ncols() > k {
            let rest = u.columns(k, u.ncols() - k).transpose() * a;
            assert_small(&rest, smax, &format!("{what}: completed U ⟂ range A"));
        }
    }
    if let Some(vt) = &out.vt {
        assert_eq!(vt.ncols(), n, "{what}: Vt columns");
        assert_identity(&(vt * vt.transpose()), &format!("{what}: VVᵀ = I"));
        let h = a * vt.rows(0, k).transpose();
        assert_small(
            &(h.transpose() * &h - &sigma2),
            smax * smax,
            &format!("{what}: A V_k"),
        );
        if vt.nrows() > k {
            let rest = a * vt.rows(k, vt.nrows() - k).transpose();
            assert_small(&rest, smax, &format!("{what}: completed V ⟂ range Aᵀ"));
        }
    }
    if let (Some(u), Some(vt)) = (&out.u, &out.vt) {
        let sigma = DMatrix::from_diagonal(&s.column(0).into_owned());
        let product = u.columns(0, k) * sigma * vt.rows(0, k);
        assert_close(&product, a, &format!("{what}: U Σ Vᵀ = A"));
    }
}

const SVD_SHAPES: [(usize, usize); 9] = [
    (1, 1),
    (4, 4),
    (6, 3),
    (3, 6),
    (7, 2),
    (2, 7),
    (5, 1),
    (1, 5),
    (9, 9),
];
const JOBS: [u8; 3] = [b'S', b'A', b'N'];

fn check_gesdd<T: Scalar>(seed: u64, shapes: &[(usize, usize)]) {
    let mut rng = rng(seed);
    for &(m, n) in shapes {
        let a = random::<T>(&mut rng, m, n);
        for jobz in JOBS {
            check_svd(&a, jobz, None);
        }
    }
}

fn check_gesvd<T: Scalar>(seed: u64, shapes: &[(usize, usize)]) {
    let mut rng = rng(seed);
    for &(m, n) in shapes {
        let a = random::<T>(&mut rng, m, n);
        for jobu in JOBS {
            for jobvt in JOBS {
                check_svd(&a, jobu, Some(jobvt));
            }
        }
    }
}

#[test]
fn dgesdd_jobs_and_shapes_match_nalgebra() {
    check_gesdd::<f64>(40, &SVD_SHAPES);
}

#[test]
fn dgesvd_all_job_combinations_and_shapes_match_nalgebra() {
    check_gesvd::<f64>(41, &SVD_SHAPES);
}

#[test]
fn sgesdd_and_sgesvd_match_nalgebra() {
    check_gesdd::<f32>(42, &[(1, 1), (5, 3), (3, 5)]);
    check_gesvd::<f32>(43, &[(4, 2), (2, 4)]);
}

#[test]
fn svd_of_rank_deficient_matrices() {
    let mut rng = rng(44);
    let (u, v) = (random::<f64>(&mut rng, 5, 1), random::<f64>(&mut rng, 4, 1));
    let outer = &u * v.transpose();
    let mut zero_column = random::<f64>(&mut rng, 5, 4);
    zero_column.column_mut(2).fill(0.0);
    let cases = [
        ("outer product 5×4", outer.clone(), 1),
        ("outer product 4×5", outer.transpose(), 1),
        ("zero column 5×4", zero_column.clone(), 3),
        ("zero row 4×5", zero_column.transpose(), 3),
        ("zero 3×2", DMatrix::zeros(3, 2), 0),
        ("zero 1×1", DMatrix::zeros(1, 1), 0),
    ];
    for (what, a, rank) in cases {
        for jobz in JOBS {
            check_svd(&a, jobz, None);
        }
        for jobu in JOBS {
            for jobvt in JOBS {
                check_svd(&a, jobu, Some(jobvt));
            }
        }
        let s = call_svd(b'N', None, &a).s;
        let tiny = s.iter().filter(|&&x| x <= 1e-12).count();
        assert_eq!(s.len() - tiny, rank, "{what}: numerical rank of {s:?}");
    }
    let s = call_svd(b'S', Some(b'N'), &outer).s;
    assert!(
        (s[0] - u.norm() * v.norm()).abs() <= 1e-12,
        "outer product: s[0] = ‖u‖‖v‖"
    );
}

/// Matrices with known singular values on which nalgebra's `SVD::new(_, true, true)` (the
/// decomposition behind gesdd/gesvd) is known to go wrong (dimforge/nalgebra#1172): all-ones
/// and repeated-row matrices and a small full-rank integer matrix. Every failing case and job
/// is listed before the test fails.
#[test]
fn svd_of_all_ones_repeated_row_and_integer_matrices() {
    let mut rng = rng(48);
    let row = random::<f64>(&mut rng, 1, 6);
    // A random 3×6 found to fail (seed 44 after 29 draws), made rank 2 by a repeated row.
    let mut rng44 = self::rng(44);
    let _skipped = random::<f64>(&mut rng44, 29, 1);
    let mut repeated_row = random::<f64>(&mut rng44, 3, 6);
    let first_row = repeated_row.row(0).into_owned();
    repeated_row.row_mut(2).copy_from(&first_row);
    // Checked against numpy.linalg.svd (LAPACK) to 1e-15.
    let repeated_row_s = repeated_row.clone().svd(false, false).singular_values;
    let integer = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 2.0, 2.0, -1.0, -1.0, 2.0, 1.0, -1.0]);
    let integer_s = vec![10f64.sqrt(), 10f64.sqrt(), 1.0];
    let ones = |m: usize, n: usize| DMatrix::from_element(m, n, 1.0);
    let rank_one = |m: usize, n: usize, sigma: f64| {
        let mut s = vec![0.0; m.min(n)];
        s[0] = sigma;
        s
    };
    let all_ones = |m: usize, n: usize| rank_one(m, n, ((m * n) as f64).sqrt());
    let cases: Vec<(&str, DMatrix<f64>, Vec<f64>)> = vec![
        ("all-ones 3×5", ones(3, 5), all_ones(3, 5)),
        ("all-ones 5×3", ones(5, 3), all_ones(5, 3)),
        ("all-ones 6×21", ones(6, 21), all_ones(6, 21)),
        ("all-ones 4×4", ones(4, 4), all_ones(4, 4)),
        (
            "one random row three times",
            DMatrix::from_fn(3, 6, |_, j| row[j]),
            rank_one(3, 6, 3f64.sqrt() * row.norm()),
        ),
        (
            "random 3×6, row 3 = row 1",
            repeated_row,
            repeated_row_s.as_slice().to_vec(),
        ),
        (
            "integer [[1,2,2],[2,-1,-1],[2,1,-1]]",
            integer.clone(),
            integer_s.clone(),
        ),
        ("its transpose", integer.transpose(), integer_s),
    ];
    let mut failures = Vec::new();
    for (what, a, exact) in &cases {
        for (jobu, jobvt) in [
            (b'N', None),
            (b'S', None),
            (b'A', Some(b'A')),
            (b'N', Some(b'S')),
        ] {
            let out = call_svd(jobu, jobvt, a);
            let s_err = (vector(&out.s) - vector(exact)).amax() / exact[0].max(1.0);
            let product = match (&out.u, &out.vt) {
                (Some(u), Some(vt)) => {
                    let k = out.s.len();
                    let sigma = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(out.s.clone()));
                    Some((u.columns(0, k) * sigma * vt.rows(0, k) - a).amax())
                }
                _ => None,
            };
            if s_err > 1e-10 || product.is_some_and(|e| e > 1e-10) {
                let job = match jobvt {
                    None => format!("gesdd jobz={}", jobu as char),
                    Some(jv) => format!("gesvd jobu={} jobvt={}", jobu as char, jv as char),
                };
                failures.push(format!(
                    "{what}, {job}: s = {:?}, exact {exact:?}, max |UΣVᵀ - A| = {product:?}",
                    out.s
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn svd_1x1_negative_entry() {
    let a = DMatrix::from_element(1, 1, -3.5);
    for jobz in JOBS {
        let out = call_svd(jobz, None, &a);
        assert_eq!(out.s, vec![3.5], "gesdd jobz={}", jobz as char);
        if let (Some(u), Some(vt)) = (out.u, out.vt) {
            assert_eq!(
                u[(0, 0)] * vt[(0, 0)],
                -1.0,
                "gesdd jobz={}: sign",
                jobz as char
            );
        }
    }
}

/// One raw f64 call (gesdd when `jobvt` is `None`, else gesvd) on the m×n column-major
/// `a` (lda = m) with U m×m-capable (ldu = m) and Vᵀ n×n (ldvt = n); returns info.
fn raw_svd(
    jobu: u8,
    jobvt: Option<u8>,
    m: c_int,
    n: c_int,
    a: &mut [f64],
    lwork: c_int,
) -> (c_int, f64) {
    let (mu, nu) = (m.max(1) as usize, n.max(1) as usize);
    let (mut s, mut u, mut vt) = (
        vec![0.0; mu.min(nu)],
        vec![0.0; mu * mu],
        vec![0.0; nu * nu],
    );
    let mut work = vec![0.0; lwork.max(1) as usize];
    let mut iwork = vec![0; 8 * mu.min(nu)];
    let mut info = 99;
    // SAFETY: A m×n (lda m), U m×m (ldu m), Vᵀ n×n (ldvt n), the workspaces as sized.
    unsafe {
        match jobvt {
            None => dgesdd_(
                &letter(jobu),
                &m,
                &n,
                a.as_mut_ptr(),
                &m,
                s.as_mut_ptr(),
                u.as_mut_ptr(),
                &m,
                vt.as_mut_ptr(),
                &n,
                work.as_mut_ptr(),
                &lwork,
                iwork.as_mut_ptr(),
                &mut info,
            ),
            Some(jv) => dgesvd_(
                &letter(jobu),
                &letter(jv),
                &m,
                &n,
                a.as_mut_ptr(),
                &m,
                s.as_mut_ptr(),
                u.as_mut_ptr(),
                &m,
                vt.as_mut_ptr(),
                &n,
                work.as_mut_ptr(),
                &lwork,
                &mut info,
            ),
        }
    };
    (info, work[0])
}

/// gesdd and gesvd (jobs S) with the given lwork on a 4×3 matrix; returns (info, work[0],
/// whether A is unchanged).
fn svd_with_lwork(gesdd: bool, lwork: c_int) -> (c_int, f64, bool) {
    let a = Array::from(&random::<f64>(&mut rng(45), 4, 3), 0);
    let mut array = a.clone();
    let jobvt = (!gesdd).then_some(b'S');
    let (info, work0) = raw_svd(b'S', jobvt, 4, 3, &mut array.data, lwork);
    (info, work0, array.data == a.data)
}

#[test]
fn svd_workspace_query_and_bad_lwork() {
    for (gesdd, bad_lwork_info) in [(true, -12), (false, -13)] {
        let name = if gesdd { "gesdd" } else { "gesvd" };
        let (info, work0, unchanged) = svd_with_lwork(gesdd, -1);
        assert_eq!(info, 0, "{name} query: info");
        let need = minimal_lwork(b'S', (!gesdd).then_some(b'S'), 4, 3);
        assert!(
            work0 >= need as f64,
            "{name} query: work[0] = {work0} < {need}"
        );
        assert!(unchanged, "{name} query: A modified");
        assert_eq!(
            svd_with_lwork(gesdd, work0 as c_int).0,
            0,
            "{name} queried lwork"
        );
        assert_eq!(
            svd_with_lwork(gesdd, 0).0,
            bad_lwork_info,
            "{name} lwork = 0"
        );
    }
    // The query inside call_svd checks the other jobs and shapes.
    for (m, n) in [(1, 1), (8, 2), (2, 8), (6, 6)] {
        let a = random::<f64>(&mut rng(46), m, n);
        for job in JOBS {
            assert_eq!(call_svd(job, None, &a).info, 0);
            assert_eq!(call_svd(job, Some(job), &a).info, 0);
        }
    }
}

#[test]
fn svd_rejects_bad_job_letters() {
    let a = random::<f64>(&mut rng(47), 3, 2);
    for (jobu, jobvt, want) in [
        (b'X', None, -1),
        (b'X', Some(b'N'), -1),
        (b'N', Some(b'X'), -2),
    ] {
        let mut array = Array::from(&a, 0);
        let (info, _) = raw_svd(jobu, jobvt, 3, 2, &mut array.data, 100);
        assert_eq!(info, want, "jobu={} jobvt={jobvt:?}", jobu as char);
    }
}

// ----------------------------------------------------------------------------------------
// Zero sizes of syevr and the SVDs (LAPACK: a quick return with info = 0), each in a child
// process of this test binary, so that an abort (a panic cannot unwind out of an
// `extern "C"` function) fails only its own test instead of the whole binary.
// ----------------------------------------------------------------------------------------

const CHILD_ENV: &str = "SERVOSCOPE_BLAS_LAPACK_CHILD";

/// Runs `body` in a child process that runs only the test `name` of this binary.
fn in_child_process(name: &str, body: fn()) {
    if std::env::var_os(CHILD_ENV).is_some() {
        // Report the first panic and stop: no slow forced backtrace of the abort that would
        // follow a panic inside an `extern "C"` routine.
        std::panic::set_hook(Box::new(|info| {
            eprintln!("{info}");
            std::process::abort();
        }));
        return body();
    }
    let exe = std::env::current_exe().expect("test binary");
    let output = std::process::Command::new(exe)
        .args([name, "--exact", "--nocapture"])
        .env(CHILD_ENV, "1")
        .output()
        .expect("spawn the test binary");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success() && stdout.contains("1 passed"),
        "{name} in a child process: {}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        output.status
    );
}

#[test]
fn dsyevr_n_zero_returns_no_eigenvalues() {
    in_child_process("dsyevr_n_zero_returns_no_eigenvalues", || {
        for jobz in [b'N', b'V'] {
            for range in [Range::All, Range::Indices(1, 0), Range::Values(-1.0, 1.0)] {
                let mut a = Array::<f64>::filled(0, 0, 0, PAD);
                let eig = call_syevr(jobz, range, b'U', &mut a);
                assert_eq!((eig.info, eig.m), (0, 0), "jobz={} {range:?}", jobz as char);
            }
        }
    });
}

#[test]
fn svd_with_a_zero_dimension_returns_empty_factors() {
    in_child_process("svd_with_a_zero_dimension_returns_empty_factors", || {
        for (m, n) in [(0, 0), (0, 3), (3, 0)] {
            let a = DMatrix::<f64>::zeros(m, n);
            for jobu in JOBS {
                let out = call_svd(jobu, None, &a);
                assert_eq!(out.info, 0, "gesdd jobz={} {m}×{n}", jobu as char);
                for jobvt in JOBS {
                    let out = call_svd(jobu, Some(jobvt), &a);
                    assert_eq!(
                        out.info, 0,
                        "gesvd {}{} {m}×{n}",
                        jobu as char, jobvt as char
                    );
                }
            }
        }
    });
}
