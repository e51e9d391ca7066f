//! EDMD with control (Han 2024 eqs. 24–35): [A B] = X₂ [X₁; U]⁺ on lifted data, C = [I 0].
//!
//! The least-squares problem has P ≈ 10⁵ columns and N_lift + m ≈ 70 rows. It is solved from
//! the Gram matrices G = ΨΨᵀ and H = X₂Ψᵀ (Ψ = [X₁; U]), accumulated over fixed chunks of
//! pairs on all cores (chunk partial sums are added in chunk order, so the result does not
//! depend on the thread count). For stability the rows of Ψ are equilibrated (unit RMS),
//! the pseudo-inverse of the equilibrated G keeps the singular directions of Ψ above
//! `rank_tolerance`·σ_max (the rank and condition number are reported), and one step of
//! iterative refinement with residuals computed from the data recovers the accuracy the
//! normal equations lose.

use super::data::Dataset;
use super::observables::Observables;
use crate::math::{DMat, Real};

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

/// Per-chunk work: lifts the pairs of `range` and hands (ψ column, lifted successor) to `f`.
fn for_each_pair(
    data: &Dataset,
    basis: &dyn Observables,
    range: std::ops::Range<usize>,
    mut f: impl FnMut(&[Real], &[Real], &[Real]),
) {
    let (n, m) = (data.state_dim, data.input_dim);
    let nl = basis.lifted_dim();
    let mut psi = vec![0.0; nl + m];
    let mut next = vec![0.0; nl];
    for j in range {
        basis.lift_into(&data.x[j * n..(j + 1) * n], &mut psi[..nl]);
        psi[nl..].copy_from_slice(&data.u[j * m..(j + 1) * m]);
        basis.lift_into(&data.x_next[j * n..(j + 1) * n], &mut next);
        f(&psi, &next, &data.x_next[j * n..(j + 1) * n]);
    }
}

/// Runs `work` on every chunk of pairs on the worker threads; returns the results in chunk
/// order.
fn chunked<T: Send>(
    pairs: usize,
    threads: Option<usize>,
    work: impl Fn(std::ops::Range<usize>) -> T + Sync,
) -> Vec<T> {
    let chunks = pairs.div_ceil(CHUNK_PAIRS);
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, chunks.max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<(usize, T)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let c = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if c >= chunks {
                            break;
                        }
                        let range = c * CHUNK_PAIRS..((c + 1) * CHUNK_PAIRS).min(pairs);
                        mine.push((c, work(range)));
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
    results.sort_by_key(|(c, _)| *c);
    results.into_iter().map(|(_, t)| t).collect()
}

/// Writes the regression target of one pair from (ψ, lifted successor).
type Target<'a> = &'a (dyn Fn(&[Real], &[Real], &mut [Real]) + Sync);

/// Σ over chunks of (ψψᵀ, target·ψᵀ) where `target(ψ, next)` is written into a buffer.
fn grams(
    data: &Dataset,
    basis: &dyn Observables,
    threads: Option<usize>,
    rows: usize,
    target: Target,
) -> (DMat, DMat) {
    let nl = basis.lifted_dim();
    let k = nl + data.input_dim;
    let parts = chunked(data.len(), threads, |range| {
        let len = range.len();
        let mut psi = DMat::zeros(k, len);
        let mut tgt = DMat::zeros(rows, len);
        let mut buf = vec![0.0; rows];
        let mut col = 0;
        for_each_pair(data, basis, range, |p, next, _| {
            psi.column_mut(col).copy_from_slice(p);
            target(p, next, &mut buf);
            tgt.column_mut(col).copy_from_slice(&buf);
            col += 1;
        });
        (&psi * psi.transpose(), &tgt * psi.transpose())
    });
    let mut g = DMat::zeros(k, k);
    let mut h = DMat::zeros(rows, k);
    for (pg, ph) in parts {
        g += pg;
        h += ph;
    }
    (g, h)
}

/// Fits A and B on `data` lifted by `basis`.
pub fn fit(data: &Dataset, basis: &dyn Observables, settings: &FitSettings) -> Fitted {
    let nl = basis.lifted_dim();
    let n = data.state_dim;
    let k = nl + data.input_dim;
    let threads = settings.threads;

    // Pass 1: G = ΨΨᵀ, H = X₂Ψᵀ.
    let (g, h) = grams(data, basis, threads, nl, &|_, next, out| {
        out.copy_from_slice(next)
    });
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
    let eig = nalgebra::SymmetricEigen::new(gs);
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
    let k0 = kmat.clone();
    let (_, e_psi) = grams(data, basis, threads, nl, &|p, next, out| {
        for (r, o) in out.iter_mut().enumerate() {
            let pred: Real = (0..p.len()).map(|c| k0[(r, c)] * p[c]).sum();
            *o = next[r] - pred;
        }
    });
    kmat += &e_psi * &g_pinv;

    // Pass 3: the state residual of the final model.
    let kfin = &kmat;
    let sums = chunked(data.len(), threads, |range| {
        let (mut res, mut norm) = (0.0, 0.0);
        for_each_pair(data, basis, range, |p, _, x_next| {
            for r in 0..n {
                let pred: Real = (0..p.len()).map(|c| kfin[(r, c)] * p[c]).sum();
                res += (x_next[r] - pred).powi(2);
                norm += x_next[r].powi(2);
            }
        });
        (res, norm)
    });
    let (res, norm) = sums
        .iter()
        .fold((0.0, 0.0), |(a, b), (r, s)| (a + r, b + s));
    let pairs = data.len().max(1) as Real;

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

/// max |λ| of a square matrix.
pub fn spectral_radius(a: &DMat) -> Real {
    if a.is_empty() {
        return 0.0;
    }
    a.clone()
        .complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, Real::max)
}
