//! The crate's one SVD (`math::svd`, one-sided Jacobi) and `math::pinv` on the rank-deficient
//! matrices nalgebra 0.34's SVD gets wrong (dimforge/nalgebra#1172); the checked symmetric
//! eigensolver (`math::symmetric_eigen`, Jacobi fallback) on random, repeated-eigenvalue and
//! the dimforge/nalgebra#1109 matrices; and the TP construction's bounds on extreme Ω.

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servoscope::camera::{interaction_matrix, Intrinsics};
use servoscope::math::{pinv, svd, symmetric_eigen, DMat, EigenMethod, Real, Vec2};
use servoscope::tp::model::{efficient_tp, try_classic_tp, TpSettings};
use servoscope::tp::simplex::enclosing_simplex;
use servoscope::tp::uniform::glp_design;
use servoscope::tp::TransformationSpace;
use std::time::{Duration, Instant};

fn random(rng: &mut ChaCha8Rng, rows: usize, cols: usize) -> DMat {
    DMat::from_fn(rows, cols, |_, _| rng.random_range(-1.0..1.0))
}

/// A random orthogonal n×n matrix (Q of a random matrix's QR).
fn orthogonal(rng: &mut ChaCha8Rng, n: usize) -> DMat {
    random(rng, n, n).qr().q()
}

fn assert_orthonormal_columns(q: &DMat, what: &str) {
    let e = (q.tr_mul(q) - DMat::identity(q.ncols(), q.ncols())).norm();
    assert!(e < 1e-13, "{what}: ‖QᵀQ − I‖ = {e:e}");
}

/// The four Moore–Penrose conditions, each relative to the size of its terms.
fn assert_moore_penrose(a: &DMat, what: &str) {
    let p = pinv(a);
    assert_eq!(p.shape(), (a.ncols(), a.nrows()), "{what}");
    let (na, np) = (a.norm(), p.norm());
    let checks = [
        ("A A⁺ A = A", (a * &p * a - a).norm() / na),
        ("A⁺ A A⁺ = A⁺", (&p * a * &p - &p).norm() / np),
        ("(A A⁺)ᵀ = A A⁺", {
            let ap = a * &p;
            (ap.transpose() - &ap).norm()
        }),
        ("(A⁺ A)ᵀ = A⁺ A", {
            let pa = &p * a;
            (pa.transpose() - &pa).norm()
        }),
    ];
    for (name, e) in checks {
        assert!(e < 1e-12, "{what}: {name} off by {e:e}");
    }
}

/// The rank pinv sees: the trace of the projector A A⁺.
fn pinv_rank(a: &DMat) -> Real {
    (a * pinv(a)).trace()
}

// ----------------------------------------------------------------------------------------
// SVD and pinv
// ----------------------------------------------------------------------------------------

/// nalgebra 0.34 gives σ₁ = 4.54 and ‖A A⁺ A − A‖ = 1.06 here.
#[test]
fn pinv_of_the_3x5_all_ones_matrix() {
    let a = DMat::from_element(3, 5, 1.0);
    let s = svd(&a).unwrap();
    assert!((s.singular_values[0] - 15f64.sqrt()).abs() < 1e-14, "{s:?}");
    assert!((a.clone() * pinv(&a) * &a - &a).norm() < 1e-12);
    assert_moore_penrose(&a, "ones 3×5");
    assert_moore_penrose(&a.transpose(), "ones 5×3");
    // A⁺ = Aᵀ / 15 for the all-ones matrix.
    assert!((pinv(&a) - a.transpose() / 15.0).norm() < 1e-14);
    assert!((pinv_rank(&a) - 1.0).abs() < 1e-12);
}

fn camera() -> Intrinsics {
    Intrinsics {
        fx_px: 420.0,
        fy_px: 380.0,
        cx_px: 160.0,
        cy_px: 120.0,
    }
}

/// The image Jacobian of one visible point (2×6, rank 2) and of two (4×6, rank 4), from the
/// camera module's analytic interaction matrix, at several pixels and depths; and of the same
/// point seen twice (4×6, rank 2). nalgebra 0.34's pinv is right on the first two but not on
/// the last: measured on 20 000 random pixels and depths, 34 % of the doubled points give
/// ‖A A⁺ A − A‖/‖A‖ > 1e-12 (worst 6e-2; 3.7e-4 at (10, 230) px, z = 0.8 m, below).
#[test]
fn pinv_of_interaction_matrices_with_one_and_two_visible_points() {
    let k = camera();
    let pixels = [
        Vec2::new(160.0, 120.0),
        Vec2::new(250.0, 40.0),
        Vec2::new(10.0, 230.0),
        Vec2::new(300.0, 120.0),
    ];
    for (i, p) in pixels.iter().enumerate() {
        for z in [0.3, 0.8, 2.5] {
            let one = interaction_matrix(&k, &[*p], &[z]);
            assert_eq!(one.shape(), (2, 6));
            assert_moore_penrose(&one, &format!("one point {p:?} z {z}"));
            assert!((pinv_rank(&one) - 2.0).abs() < 1e-12);
            let q = pixels[(i + 1) % pixels.len()];
            let two = interaction_matrix(&k, &[*p, q], &[z, 1.3 * z]);
            assert_eq!(two.shape(), (4, 6));
            assert_moore_penrose(&two, &format!("two points {p:?}, {q:?} z {z}"));
            assert!((pinv_rank(&two) - 4.0).abs() < 1e-12);
            // Full row rank: A A⁺ = I.
            assert!((&two * pinv(&two) - DMat::identity(4, 4)).norm() < 1e-12);
            // The same point twice: rank 2 in a 4×6 matrix.
            let twice = interaction_matrix(&k, &[*p, *p], &[z, z]);
            assert_moore_penrose(&twice, &format!("the same point twice {p:?} z {z}"));
            assert!((pinv_rank(&twice) - 2.0).abs() < 1e-12);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..300 {
        let mut pixel = || Vec2::new(rng.random_range(0.0..320.0), rng.random_range(0.0..240.0));
        let (p, q) = (pixel(), pixel());
        let z = rng.random_range(0.2..3.0);
        let cases = [
            (interaction_matrix(&k, &[p], &[z]), 2.0),
            (interaction_matrix(&k, &[p, q], &[z, 1.1 * z]), 4.0),
            (interaction_matrix(&k, &[p, p], &[z, z]), 2.0),
        ];
        for (a, rank) in cases {
            assert_moore_penrose(&a, &format!("random {p:?}, {q:?}, z {z}"));
            assert!((pinv_rank(&a) - rank).abs() < 1e-12);
        }
    }
}

fn check_svd(a: &DMat, want: &[Real], what: &str) {
    let s = svd(a).unwrap();
    let k = a.nrows().min(a.ncols());
    assert_eq!(s.u.shape(), (a.nrows(), k), "{what}");
    assert_eq!(s.v_t.shape(), (k, a.ncols()), "{what}");
    let scale = a.norm().max(1.0);
    for (i, (&got, &w)) in s.singular_values.iter().zip(want).enumerate() {
        assert!((got - w).abs() < 1e-13 * scale, "{what}: σ{i} {got} vs {w}");
    }
    for i in 1..k {
        assert!(
            s.singular_values[i - 1] >= s.singular_values[i],
            "{what}: order"
        );
    }
    assert!(
        (s.recompose() - a).norm() < 1e-13 * scale,
        "{what}: UΣVᵀ ≠ A"
    );
    assert_orthonormal_columns(&s.u, &format!("{what}: U"));
    assert_orthonormal_columns(&s.v_t.transpose(), &format!("{what}: V"));
}

#[test]
fn svd_of_rank_deficient_shapes() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    // All ones m×n: one σ = √(mn).
    for (m, n) in [(1, 1), (3, 5), (5, 3), (4, 4), (2, 7), (12, 3)] {
        let mut want = vec![0.0; m.min(n)];
        want[0] = ((m * n) as Real).sqrt();
        check_svd(
            &DMat::from_element(m, n, 1.0),
            &want,
            &format!("ones {m}×{n}"),
        );
    }
    // Zero matrices.
    for (m, n) in [(3, 2), (2, 3), (4, 4)] {
        check_svd(
            &DMat::zeros(m, n),
            &vec![0.0; m.min(n)],
            &format!("zero {m}×{n}"),
        );
    }
    // Prescribed singular values (some zero, some repeated) between random orthogonal
    // factors.
    let cases: [(usize, usize, &[Real]); 6] = [
        (5, 3, &[3.0, 1e-3, 0.0]),
        (3, 5, &[2.0, 2.0, 0.0]),
        (6, 6, &[5.0, 4.0, 4.0, 1.0, 0.0, 0.0]),
        (8, 4, &[1.0, 0.0, 0.0, 0.0]),
        (4, 9, &[7.0, 1e-8, 1e-8, 0.0]),
        (
            200,
            12,
            &[
                9.0, 3.0, 2.0, 1.0, 0.5, 0.1, 0.05, 0.01, 1e-3, 1e-4, 0.0, 0.0,
            ],
        ),
    ];
    for (m, n, sigma) in cases {
        let (u, v) = (orthogonal(&mut rng, m), orthogonal(&mut rng, n));
        let mut s = DMat::zeros(m, n);
        for (i, &x) in sigma.iter().enumerate() {
            s[(i, i)] = x;
        }
        check_svd(
            &(u * s * v.transpose()),
            sigma,
            &format!("prescribed {m}×{n}"),
        );
    }
    // Repeated rows and columns, an integer matrix.
    let rows = DMat::from_row_slice(
        4,
        3,
        &[1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 2.0, 4.0, 6.0],
    );
    check_svd(
        &rows,
        &[(14.0 * 7.0 as Real).sqrt(), 0.0, 0.0],
        "repeated rows",
    );
    // [[1, 2], [2, 4], [3, 6]] = (1, 2, 3)ᵀ (1, 2): σ = √14 √5.
    let outer = DMat::from_row_slice(3, 2, &[1.0, 2.0, 2.0, 4.0, 3.0, 6.0]);
    check_svd(&outer, &[(14.0 * 5.0 as Real).sqrt(), 0.0], "outer product");
    // Huge entries (σ ~ 1e300) do not overflow.
    let huge = DMat::from_element(3, 5, 1e300);
    let s = svd(&huge).unwrap();
    assert!((s.singular_values[0] / (15f64.sqrt() * 1e300) - 1.0).abs() < 1e-14);
}

#[test]
fn svd_and_pinv_of_non_finite_matrices_end() {
    let mut a = DMat::from_element(3, 5, 1.0);
    a[(1, 2)] = Real::NAN;
    assert!(svd(&a).is_err());
    assert!(pinv(&a).iter().all(|v| v.is_nan()));
    a[(1, 2)] = Real::INFINITY;
    assert!(svd(&a).is_err());
    assert_eq!(pinv(&DMat::zeros(0, 3)).shape(), (3, 0));
}

/// Random full-rank and low-rank matrices: pinv agrees with the normal-equations inverse
/// where that is well conditioned, and satisfies Moore–Penrose everywhere.
#[test]
fn pinv_of_random_matrices() {
    let mut rng = ChaCha8Rng::seed_from_u64(1172);
    for (m, n) in [(2, 6), (4, 6), (6, 6), (8, 6), (6, 2), (1, 6)] {
        let a = random(&mut rng, m, n);
        assert_moore_penrose(&a, &format!("random {m}×{n}"));
        if m <= n {
            let right = a.transpose() * (&a * a.transpose()).try_inverse().unwrap();
            assert!((pinv(&a) - right).norm() < 1e-10, "{m}×{n}");
        }
        let low = random(&mut rng, m, 1) * random(&mut rng, 1, n);
        assert_moore_penrose(&low, &format!("rank one {m}×{n}"));
    }
}

// ----------------------------------------------------------------------------------------
// Symmetric eigen
// ----------------------------------------------------------------------------------------

fn check_eigen(a: &DMat, what: &str) -> EigenMethod {
    let e = symmetric_eigen(a).unwrap();
    let (r, o) = e.residuals(a);
    let tol = 1e-13 * (a.nrows() as Real).max(1.0);
    assert!(
        r < tol && o < tol,
        "{what} ({:?}): ‖AV − VΛ‖/‖A‖ {r:e}, ‖VᵀV − I‖ {o:e}",
        e.method
    );
    let j = servoscope_dense::jacobi_eigen(a).unwrap();
    let (r, o) = j.residuals(a);
    assert!(r < tol && o < tol, "{what} (Jacobi): {r:e}, {o:e}");
    // Both give the same spectrum.
    let qr = e.clone().sorted_ascending().eigenvalues;
    let scale = a.norm().max(1.0);
    assert!(
        (qr - &j.eigenvalues).amax() < 1e-13 * scale,
        "{what}: spectra differ"
    );
    e.method
}

#[test]
fn symmetric_eigen_of_random_matrices() {
    let mut rng = ChaCha8Rng::seed_from_u64(1109);
    for n in [1, 2, 3, 4, 5, 8, 13, 30, 64] {
        for _ in 0..4 {
            let b = random(&mut rng, n, n);
            let a = &b + b.transpose();
            check_eigen(&a, &format!("random {n}×{n}"));
            // Positive semidefinite of low rank (a Gram matrix).
            let g = random(&mut rng, n, (n / 3).max(1));
            check_eigen(&(&g * g.transpose()), &format!("Gram {n}×{n}"));
        }
    }
}

#[test]
fn symmetric_eigen_with_repeated_eigenvalues() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let spectra: [&[Real]; 5] = [
        &[1.0, 1.0, 1.0, 1.0],
        &[2.0, 2.0, -3.0, -3.0, 0.0],
        &[1.0, 1.0, 1.0, 2.0, 2.0, -3.0],
        &[0.0, 0.0, 0.0, 5.0],
        &[1e6, 1e6, 1e-6, 1e-6, 1.0],
    ];
    for spectrum in spectra {
        let n = spectrum.len();
        let q = orthogonal(&mut rng, n);
        let a = &q
            * DMat::from_diagonal(&nalgebra::DVector::from_column_slice(spectrum))
            * q.transpose();
        let a = (&a + a.transpose()) / 2.0;
        check_eigen(&a, &format!("spectrum {spectrum:?}"));
        let mut want = spectrum.to_vec();
        want.sort_by(|a, b| a.total_cmp(b));
        let got = symmetric_eigen(&a).unwrap().sorted_ascending().eigenvalues;
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g - w).abs() < 1e-9 * (1.0 + w.abs()),
                "{spectrum:?}: {g} vs {w}"
            );
        }
    }
    check_eigen(&DMat::zeros(3, 3), "zero");
    check_eigen(&DMat::identity(5, 5), "identity");
}

/// dimforge/nalgebra#1109: nalgebra (0.31, when reported) returned two eigenvectors swapped
/// for this matrix (a relative reconstruction error of 3.4). nalgebra 0.34.2 gets it right
/// (residual 3e-16, static and dynamic matrices alike); if a version gets it wrong again, the
/// residual check must reject it and Jacobi take over.
#[test]
fn symmetric_eigen_of_the_nalgebra_1109_matrix() {
    #[rustfmt::skip]
    let a = DMatrix::<f64>::from_row_slice(4, 4, &[
        -19884.07, -10.07188, 11.277279, -188560.63,
        -10.07188, 12.518197, 1.3770627, -102.97504,
        11.277279, 1.3770627, 14.587362, 113.26099,
        -188560.63, -102.97504, 113.26099, -1788112.3,
    ]);
    let raw = nalgebra::SymmetricEigen::new(a.clone());
    let raw_error =
        (&raw.eigenvectors * DMat::from_diagonal(&raw.eigenvalues) * raw.eigenvectors.transpose()
            - &a)
            .norm()
            / a.norm();
    let method = check_eigen(&a, "nalgebra#1109");
    if raw_error > 1e-10 {
        assert_eq!(
            method,
            EigenMethod::Jacobi,
            "nalgebra's off by {raw_error:e}"
        );
    }
    let e = symmetric_eigen(&a).unwrap();
    let rebuilt =
        &e.eigenvectors * DMat::from_diagonal(&e.eigenvalues) * e.eigenvectors.transpose();
    assert!((rebuilt - &a).norm() / a.norm() < 1e-14);
}

#[test]
fn symmetric_eigen_refuses_non_finite_input() {
    let mut a = DMat::identity(3, 3);
    a[(2, 1)] = Real::NAN;
    assert!(symmetric_eigen(&a).is_err());
    assert!(symmetric_eigen(&DMat::zeros(2, 3)).is_err());
}

/// The times behind `symmetric_eigen`'s design (QR checked, Jacobi as fallback): run with
/// `cargo test --test tests linalg::eigen_timings -- --ignored --nocapture`.
#[test]
#[ignore]
fn eigen_timings() {
    let mut rng = ChaCha8Rng::seed_from_u64(100);
    for n in [12, 50, 104, 200] {
        // An equilibrated Gram matrix like the Koopman fit's.
        let psi = random(&mut rng, n, 4 * n);
        let g = &psi * psi.transpose();
        let d: Vec<Real> = (0..n).map(|i| g[(i, i)].sqrt()).collect();
        let gs = DMat::from_fn(n, n, |i, j| g[(i, j)] / (d[i] * d[j]));
        let reps = (2000 / n).max(3);
        let time = |f: &dyn Fn()| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64 * 1e3
        };
        let qr = time(&|| {
            nalgebra::SymmetricEigen::new(gs.clone());
        });
        let checked = time(&|| {
            symmetric_eigen(&gs).unwrap();
        });
        let jacobi = time(&|| {
            servoscope_dense::jacobi_eigen(&gs).unwrap();
        });
        let e = symmetric_eigen(&gs).unwrap();
        let (r, o) = e.residuals(&gs);
        let unit = n as Real * Real::EPSILON;
        println!(
            "n {n}: nalgebra QR {qr:.3} ms, checked QR {checked:.3} ms, Jacobi {jacobi:.3} ms; \
             {:?}, residuals {:.2} n ε, {:.2} n ε",
            e.method,
            r / unit,
            o / unit
        );
    }
}

// ----------------------------------------------------------------------------------------
// TP construction on extreme inputs: an error, quickly
// ----------------------------------------------------------------------------------------

fn within<T>(limit: Duration, what: &str, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let out = f();
    assert!(t.elapsed() < limit, "{what} took {:?}", t.elapsed());
    out
}

fn irb120_omega() -> TransformationSpace {
    TransformationSpace {
        ranges: [
            [-289.0, 352.0],
            [-235.0, 246.0],
            [2.0, 7.0],
            [912.0, 1009.0],
            [904.0, 999.0],
        ],
    }
}

#[test]
fn efficient_tp_rejects_extreme_omega_quickly() {
    let bad: [(usize, [Real; 2]); 9] = [
        (0, [-289.0, 1e300]),
        (0, [-289.0, Real::INFINITY]),
        (0, [Real::NAN, 352.0]),
        (0, [352.0, -289.0]),
        (0, [-1e8, 1e8]),
        (1, [-1e300, 0.0]),
        (2, [-1.0, 7.0]),
        (3, [0.0, 1009.0]),
        (4, [904.0, 1e300]),
    ];
    for (j, range) in bad {
        let mut omega = irb120_omega();
        omega.ranges[j] = range;
        let what = format!("Ω[{j}] = {range:?}");
        let out = within(Duration::from_secs(5), &what, || {
            efficient_tp(&omega, &TpSettings::default())
        });
        let err = out.err().unwrap_or_else(|| panic!("{what}: accepted"));
        assert!(err.contains('Ω'), "{what}: {err}");
        // The message names the parameter at fault, and only that one.
        let names = servoscope::tp::PARAMETER_NAMES;
        assert!(err.contains(names[j]), "{what}: {err}");
        for (i, other) in names.iter().enumerate() {
            assert!(i == j || !err.contains(other), "{what}: {err}");
        }
        assert!(err.len() < 400, "{what}: {err}");
        let classic = within(Duration::from_secs(5), &what, || try_classic_tp(&omega, 7));
        assert!(classic.is_err(), "{what}: classic accepted");
    }
    // Large but camera-like ranges still build.
    let mut omega = irb120_omega();
    omega.ranges[0] = [-5000.0, 5000.0];
    let m = within(Duration::from_secs(20), "wide ū", || {
        efficient_tp(&omega, &TpSettings::default())
    })
    .unwrap();
    assert!(m.reconstruction.min_weight >= 0.0);
}

#[test]
fn tp_design_and_grid_sizes_are_capped() {
    for runs in [501, 100_000, u32::MAX] {
        let err = within(Duration::from_secs(1), "design", || glp_design(runs, 5)).unwrap_err();
        assert!(err.contains("at most"), "{err}");
        let settings = TpSettings {
            design_runs: runs,
            ..TpSettings::default()
        };
        assert!(efficient_tp(&irb120_omega(), &settings).is_err());
    }
    assert!(glp_design(3, 5).is_err());
    let err = try_classic_tp(&irb120_omega(), 1000).unwrap_err();
    assert!(err.contains("at most"), "{err}");
    let settings = TpSettings {
        vertices: Some(usize::MAX),
        ..TpSettings::default()
    };
    assert!(efficient_tp(&irb120_omega(), &settings).is_err());
}

#[test]
fn enclosing_simplex_rejects_bad_point_clouds() {
    // Too few points, NaN, and a flat cloud (all on a line in 2-D).
    assert!(enclosing_simplex(&DMat::zeros(2, 2)).is_err());
    let mut nan = DMat::from_fn(10, 2, |r, c| (r * (c + 1)) as Real);
    nan[(3, 1)] = Real::NAN;
    assert!(enclosing_simplex(&nan).is_err());
    let flat = DMat::from_fn(10, 2, |r, _| r as Real);
    assert!(enclosing_simplex(&flat).is_err());
    // Huge coordinates: the power-of-two rescaling keeps the volumes finite.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cloud = random(&mut rng, 40, 4);
    let huge = &cloud * 1e250;
    let (s, h) = (
        enclosing_simplex(&cloud).unwrap(),
        enclosing_simplex(&huge).unwrap(),
    );
    for p in 0..40 {
        let e = (s.weights.row(p) * &s.vertices - cloud.row(p)).norm();
        let eh = ((h.weights.row(p) * &h.vertices - huge.row(p)) / 1e250).norm();
        assert!(e < 1e-9 && eh < 1e-9, "point {p}: {e:e} {eh:e}");
    }
}
