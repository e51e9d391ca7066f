//! EDMD with control (Han 2024 eqs. 24–35): [A B] = X₂ [X₁; U]⁺ on lifted data, C = [I 0].
//!
//! The least-squares problem has P ≈ 10⁵ columns and N_lift + m ≈ 70 rows. The data are
//! lifted once, in fixed chunks of pairs on all cores; it is solved from the Gram matrices
//! G = ΨΨᵀ and H = X₂Ψᵀ (Ψ = [X₁; U]) summed over the chunks in chunk order (so the result
//! does not depend on the thread count). For stability the rows of Ψ are equilibrated (unit RMS),
//! the pseudo-inverse of the equilibrated G keeps the singular directions of Ψ above
//! `rank_tolerance`·σ_max (the rank and condition number are reported; the eigenvectors of
//! G come from `math::symmetric_eigen`, residual-checked), and one step of
//! iterative refinement with residuals computed from the data recovers the accuracy the
//! normal equations lose.

use super::data::Dataset;
use super::observables::Observables;
use crate::math::{DMat, DVec, Real};

/// Pairs per chunk of the Gram accumulation.
const CHUNK_PAIRS: usize = 4096;

/// Settings of the fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitSettings {
    /// Singular values of the equilibrated [X₁; U] below this fraction of the largest are
    /// dropped. Default 1e-7 (about what normal equations resolve in f64).
    pub rank_tolerance: Real,
    /// Worker threads. Default: the available cores.
    pub threads: Option<usize>,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            rank_tolerance: 1e-7,
            threads: None,
        }
    }
}

/// What the fit reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitReport {
    /// Rows of [X₁; U] (N_lift + m).
    pub regressors: usize,
    /// Numerical rank kept.
    pub rank: usize,
    /// The tolerance used.
    pub rank_tolerance: Real,
    /// σ_max / σ_min over the kept singular values of the equilibrated regressors.
    pub condition_number: Real,
    /// RMS over the pairs of ‖x(j+1) − C(A g(x(j)) + B u(j))‖, state units.
    pub residual_rms_state: Real,
    /// The same relative to the RMS of ‖x(j+1)‖.
    pub residual_relative_state: Real,
    /// max |λ(A)|.
    pub spectral_radius: Real,
}

/// The fitted matrices.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    /// N_lift × N_lift.
    pub a: DMat,
    /// N_lift × m.
    pub b: DMat,
    /// How the fit went.
    pub report: FitReport,
}

/// Lifts the pairs of `range`: (Ψ = [g(x); u] as (N_lift + m) × len, g(x⁺) as N_lift × len).
fn lift_chunk(
    data: &Dataset,
    basis: &dyn Observables,
    range: std::ops::Range<usize>,
) -> (DMat, DMat) {
    let (n, m) = (data.state_dim, data.input_dim);
    let nl = basis.lifted_dim();
    let mut psi = DMat::zeros(nl + m, range.len());
    let mut next = DMat::zeros(nl, range.len());
    for (col, j) in range.enumerate() {
        let mut c = psi.column_mut(col);
        let buf = c.as_mut_slice();
        basis.lift_into(&data.x[j * n..(j + 1) * n], &mut buf[..nl]);
        buf[nl..].copy_from_slice(&data.u[j * m..(j + 1) * m]);
        basis.lift_into(
            &data.x_next[j * n..(j + 1) * n],
            next.column_mut(col).as_mut_slice(),
        );
    }
    (psi, next)
}

/// Maps `f` over `items` on the worker threads; results in item order.
fn par_map<T: Sync, R: Send>(
    items: &[T],
    threads: Option<usize>,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, items.len().max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<(usize, R)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= items.len() {
                            break;
                        }
                        mine.push((i, f(&items[i])));
                    }
                    mine
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("fit thread panicked"))
            .collect()
    });
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

/// Sums matrices in order.
fn sum_in_order(parts: impl IntoIterator<Item = DMat>, rows: usize, cols: usize) -> DMat {
    parts
        .into_iter()
        .fold(DMat::zeros(rows, cols), |acc, p| acc + p)
}

/// Fits A and B on `data` lifted by `basis`.
pub fn fit(data: &Dataset, basis: &dyn Observables, settings: &FitSettings) -> Fitted {
    let nl = basis.lifted_dim();
    let n = data.state_dim;
    let k = nl + data.input_dim;
    let threads = settings.threads;
    let pairs = data.len();
    let ranges: Vec<std::ops::Range<usize>> = (0..pairs.div_ceil(CHUNK_PAIRS))
        .map(|c| c * CHUNK_PAIRS..((c + 1) * CHUNK_PAIRS).min(pairs))
        .collect();
    // Lift once; every pass below is matrix products on the lifted chunks.
    let chunks = par_map(&ranges, threads, |r| lift_chunk(data, basis, r.clone()));

    // Pass 1: G = ΨΨᵀ, H = X₂Ψᵀ.
    let parts = par_map(&chunks, threads, |(psi, z)| {
        (psi * psi.transpose(), z * psi.transpose())
    });
    let (gs_parts, hs_parts): (Vec<DMat>, Vec<DMat>) = parts.into_iter().unzip();
    let g = sum_in_order(gs_parts, k, k);
    let h = sum_in_order(hs_parts, nl, k);

    // Equilibrate and invert with a rank tolerance.
    let d: Vec<Real> = (0..k)
        .map(|i| {
            let s = g[(i, i)].sqrt();
            if s > 0.0 {
                s
            } else {
                1.0
            }
        })
        .collect();
    let gs = DMat::from_fn(k, k, |i, j| g[(i, j)] / (d[i] * d[j]));
    // The crate's checked eigensolver (nalgebra's QR, Jacobi if its residuals are off). A
    // non-finite Gram matrix (NaN in the data) keeps no direction: rank 0, not a hang.
    let eig = crate::math::symmetric_eigen(&gs).unwrap_or_else(|_| crate::math::SymmetricEigen {
        eigenvalues: DVec::from_element(k, Real::NAN),
        eigenvectors: DMat::zeros(k, k),
        method: crate::math::EigenMethod::Jacobi,
    });
    let lambda_max = eig.eigenvalues.max().max(0.0);
    let floor = lambda_max * settings.rank_tolerance.powi(2);
    let kept: Vec<usize> = (0..k).filter(|&i| eig.eigenvalues[i] > floor).collect();
    let lambda_min = kept
        .iter()
        .map(|&i| eig.eigenvalues[i])
        .fold(Real::INFINITY, Real::min);
    let mut gs_pinv = DMat::zeros(k, k);
    for &i in &kept {
        let v = eig.eigenvectors.column(i);
        gs_pinv += (v * v.transpose()) / eig.eigenvalues[i];
    }
    // G⁺ = D⁻¹ Gs⁺ D⁻¹.
    let g_pinv = DMat::from_fn(k, k, |i, j| gs_pinv[(i, j)] / (d[i] * d[j]));
    let mut kmat = &h * &g_pinv;

    // Pass 2: one step of iterative refinement, E Ψᵀ with E = X₂ − KΨ from the data.
    let e_psi = sum_in_order(
        par_map(&chunks, threads, |(psi, z)| {
            let e = z - &kmat * psi;
            &e * psi.transpose()
        }),
        nl,
        k,
    );
    kmat += &e_psi * &g_pinv;

    // Pass 3: the state residual of the final model (the first n lifted rows are x⁺).
    let k_state = kmat.rows(0, n).into_owned();
    let sums = par_map(&chunks, threads, |(psi, z)| {
        let x_next = z.rows(0, n);
        let e = x_next - &k_state * psi;
        (e.norm_squared(), x_next.norm_squared())
    });
    let (res, norm) = sums
        .iter()
        .fold((0.0, 0.0), |(a, b), (r, s)| (a + r, b + s));
    let pairs = pairs.max(1) as Real;

    let a = kmat.columns(0, nl).into_owned();
    let b = kmat.columns(nl, data.input_dim).into_owned();
    let spectral_radius = spectral_radius(&a);
    Fitted {
        report: FitReport {
            regressors: k,
            rank: kept.len(),
            rank_tolerance: settings.rank_tolerance,
            condition_number: (lambda_max / lambda_min).sqrt(),
            residual_rms_state: (res / pairs).sqrt(),
            residual_relative_state: (res / norm.max(Real::MIN_POSITIVE)).sqrt(),
            spectral_radius,
        },
        a,
        b,
    }
}

/// max |λ| of a square matrix (NaN if an entry is not finite: nalgebra's Schur iteration has
/// no cap and would not end).
pub fn spectral_radius(a: &DMat) -> Real {
    if a.is_empty() {
        return 0.0;
    }
    if !a.iter().all(|v| v.is_finite()) {
        return Real::NAN;
    }
    a.clone()
        .complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, Real::max)
}
