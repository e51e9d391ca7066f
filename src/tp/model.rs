//! The polytopic (TP) models of the interaction matrix (13): the efficient transformation on
//! a uniform design ([`efficient_tp`], Wang et al. STEP 1–3) and the classic full-grid TP
//! transformation ([`classic_tp`], the paper's reference \[14\]) for comparison.
//!
//! Both end with the convex-hull step of [`super::simplex`] instead of SN/NN: the samples
//! are centred, their coordinates in the kept singular directions are enclosed in a simplex,
//! and its vertices lifted back are the vertex Jacobians J_r. The weights (barycentric
//! coordinates) are non-negative and sum to one on every sample by construction, and a
//! convex combination of the J_r reproduces the sample's rank-truncated Jacobian exactly.
//! Why centring: the constant function is 7 % (relative norm) off the span of the paper's 5
//! uncentred singular vectors, so exact sum-normalisation of those 5 is impossible; centred,
//! d kept directions give d + 1 vertices that are exactly sum-normalised.

use super::simplex::{enclosing_simplex, Simplex};
use super::uniform::glp_design;
use super::{
    check_samples, first_mode_singular_values, interaction_13, sample_interaction,
    TransformationSpace,
};
use crate::math::{DMat, DVec, Real};

/// Settings of the efficient (uniform-design) TP transformation.
#[derive(Debug, Clone)]
pub struct TpSettings {
    /// Runs M of the uniform design U_M(M⁵). Default 200 (the paper's).
    pub design_runs: u32,
    /// Number of vertices R; `None` keeps the centred singular values above
    /// `relative_tolerance` of the largest (R = kept + 1). Default `None`.
    pub vertices: Option<usize>,
    /// Relative singular-value threshold when `vertices` is `None`. Default 0.05, which keeps
    /// 4 centred directions (5 vertices) on the paper's Ω.
    pub relative_tolerance: Real,
}

impl Default for TpSettings {
    fn default() -> Self {
        Self {
            design_runs: 200,
            vertices: None,
            relative_tolerance: 0.05,
        }
    }
}

/// How well a TP model represents the sampled Jacobians.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Reconstruction {
    /// Largest |J(p) − Σ w_r(p) J_r| over the samples and the 12 entries.
    pub max_abs_error: Real,
    /// `max_abs_error` over the largest |J(p)| entry of the samples.
    pub max_relative_error: Real,
    /// Smallest weight over the samples (≥ 0 when the weights are convex).
    pub min_weight: Real,
    /// Largest |Σ_r w_r − 1| over the samples.
    pub max_sum_error: Real,
}

/// A polytopic model J(p) ≈ Σ_r w_r(p) J_r of (13) over Ω.
#[derive(Debug, Clone)]
pub struct TpModel {
    /// The transformation space.
    pub omega: TransformationSpace,
    /// Vertex Jacobians, row-major 2×6 each (px per m/s and px per rad/s).
    pub vertices: Vec<[Real; 12]>,
    /// Singular values of the (uncentred) first-mode unfolding, largest first.
    pub singular_values: Vec<Real>,
    /// Singular values of the centred unfolding, largest first.
    pub centred_singular_values: Vec<Real>,
    /// Centred L2 discrepancy of the design.
    pub cd2: Real,
    /// The design's generator (1, a, a², …).
    pub generator: Vec<u32>,
    /// On the design's samples.
    pub reconstruction: Reconstruction,
    mean: DVec,
    /// k × 12: the kept centred directions (scaled by nothing: orthonormal rows).
    directions: DMat,
    simplex: Simplex,
}

/// Centre the rows, keep `k` directions (or those above `tol`), enclose the coordinates.
/// Returns (mean, directions k × cols, coordinates M × k, centred singular values).
fn centred_reduction(
    samples: &DMat,
    keep: Option<usize>,
    tol: Real,
) -> Result<(DVec, DMat, DMat, Vec<Real>), String> {
    let mean = samples.row_mean().transpose();
    let centred = DMat::from_fn(samples.nrows(), samples.ncols(), |r, c| {
        samples[(r, c)] - mean[c]
    });
    let svd = crate::math::svd(&centred).map_err(|e| {
        format!(
            "SVD of the centred {}×{} samples: {e}",
            centred.nrows(),
            centred.ncols()
        )
    })?;
    // Descending already.
    let sv: Vec<Real> = svd.singular_values.iter().copied().collect();
    // Relative to the largest centred value, with a floor at rounding level of the data
    // itself (a parameter whose range is a single value gives only rounding noise).
    let floor = 1e-12 * samples.norm();
    let largest = sv.first().copied().unwrap_or(0.0);
    let k = keep.unwrap_or_else(|| {
        sv.iter()
            .filter(|&&s| s > tol * largest && s > floor)
            .count()
    });
    let k = k.min(sv.len());
    let directions = DMat::from_fn(k, samples.ncols(), |r, c| svd.v_t[(r, c)]);
    let coords = DMat::from_fn(samples.nrows(), k, |r, c| svd.u[(r, c)] * sv[c]);
    Ok((mean, directions, coords, sv))
}

fn lift(mean: &DVec, directions: &DMat, coords: &DMat) -> Vec<[Real; 12]> {
    (0..coords.nrows())
        .map(|r| {
            let j = mean + directions.transpose() * coords.row(r).transpose();
            std::array::from_fn(|c| j[c])
        })
        .collect()
}

fn reconstruction(samples: &DMat, weights: &DMat, vertices: &[[Real; 12]]) -> Reconstruction {
    let scale = samples.iter().fold(0.0 as Real, |m, v| m.max(v.abs()));
    let mut max_abs: Real = 0.0;
    for p in 0..samples.nrows() {
        for c in 0..12 {
            let rebuilt: Real = (0..vertices.len())
                .map(|r| weights[(p, r)] * vertices[r][c])
                .sum();
            max_abs = max_abs.max((rebuilt - samples[(p, c)]).abs());
        }
    }
    Reconstruction {
        max_abs_error: max_abs,
        max_relative_error: max_abs / scale,
        min_weight: weights.min(),
        max_sum_error: (0..weights.nrows())
            .map(|p| (weights.row(p).sum() - 1.0).abs())
            .fold(0.0, Real::max),
    }
}

/// Wang et al.'s efficient TP transformation: (13) sampled on U_M(M⁵) over Ω, HOSVD on the
/// first mode (centred), the convex-hull step.
///
/// # Errors
/// An invalid Ω ([`TransformationSpace::validate`]), a design of too many or too few runs
/// ([`glp_design`]), more vertices than runs, samples of (13) that are not finite or beyond
/// [`super::MAX_INTERACTION_ENTRY`], and a failed SVD or simplex step. Each message says
/// which.
pub fn efficient_tp(omega: &TransformationSpace, settings: &TpSettings) -> Result<TpModel, String> {
    omega.validate()?;
    let design = glp_design(settings.design_runs, 5)?;
    let keep = settings.vertices.map(|r| r.saturating_sub(1));
    if keep.is_some_and(|k| k >= design.runs()) {
        return Err("more vertices than design runs".into());
    }
    let samples = sample_interaction(&design, omega);
    check_samples(&samples, omega)?;
    let singular_values = first_mode_singular_values(&samples)?;
    let (mean, directions, coords, centred_singular_values) =
        centred_reduction(&samples, keep, settings.relative_tolerance)?;
    if coords.ncols() >= design.runs() {
        return Err(format!(
            "{} design runs cannot span {} directions",
            design.runs(),
            coords.ncols()
        ));
    }
    let simplex = enclosing_simplex(&coords)?;
    let vertices = lift(&mean, &directions, &simplex.vertices);
    if !vertices.iter().flatten().all(|v| v.is_finite()) {
        return Err("the TP vertices are not finite".into());
    }
    let reconstruction = reconstruction(&samples, &simplex.weights, &vertices);
    Ok(TpModel {
        omega: *omega,
        vertices,
        singular_values,
        centred_singular_values,
        cd2: design.cd2,
        generator: design.generator.clone(),
        reconstruction,
        mean,
        directions,
        simplex,
    })
}

impl TpModel {
    /// The weights w_r(p) of a parameter point (barycentric coordinates of its projection;
    /// negative when it falls outside the polytope).
    pub fn weights(&self, p: &[Real; 5]) -> DVec {
        let j = DVec::from_column_slice(&interaction_13(p));
        let coords = &self.directions * (j - &self.mean);
        self.simplex.weights_of(&coords)
    }

    /// Σ_r w_r J_r (row-major 2×6).
    pub fn combine(&self, w: &DVec) -> [Real; 12] {
        std::array::from_fn(|c| {
            (0..self.vertices.len())
                .map(|r| w[r] * self.vertices[r][c])
                .sum()
        })
    }

    /// Checks the model on `n` random points of Ω (seeded): the same figures as
    /// `reconstruction`, out of sample (the weights may be slightly negative there).
    pub fn check_random(&self, n: usize, seed: u64) -> Reconstruction {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut samples = DMat::zeros(n, 12);
        let mut weights = DMat::zeros(n, self.vertices.len());
        for i in 0..n {
            let p: [Real; 5] = std::array::from_fn(|j| {
                let [lo, hi] = self.omega.ranges[j];
                lo + rng.random::<Real>() * (hi - lo)
            });
            samples.row_mut(i).copy_from_slice(&interaction_13(&p));
            weights.row_mut(i).copy_from(&self.weights(&p).transpose());
        }
        reconstruction(&samples, &weights, &self.vertices)
    }
}

/// The classic full-grid TP transformation of (13) (HOSVD on every mode).
#[derive(Debug, Clone)]
pub struct ClassicTp {
    /// Grid points per parameter.
    pub grid_points: usize,
    /// Vertices per parameter (centred rank + 1), in the order (ū, v̄, 1/z, kx, ky).
    pub vertices_per_mode: [usize; 5],
    /// Π vertices_per_mode.
    pub vertex_count: usize,
    /// On the grid.
    pub reconstruction: Reconstruction,
}

/// n-mode product of a row-major tensor (last index fastest) with a matrix (new × old).
fn mode_product(data: &[Real], shape: &[usize], mode: usize, m: &DMat) -> (Vec<Real>, Vec<usize>) {
    let outer: usize = shape[..mode].iter().product();
    let inner: usize = shape[mode + 1..].iter().product();
    let (new, old) = m.shape();
    assert_eq!(old, shape[mode]);
    let mut out = vec![0.0; outer * new * inner];
    for a in 0..outer {
        for i in 0..new {
            for k in 0..old {
                let w = m[(i, k)];
                if w == 0.0 {
                    continue;
                }
                let src = &data[(a * old + k) * inner..(a * old + k + 1) * inner];
                let dst = &mut out[(a * new + i) * inner..(a * new + i + 1) * inner];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += w * s;
                }
            }
        }
    }
    let mut shape = shape.to_vec();
    shape[mode] = new;
    (out, shape)
}

/// The mode-`mode` unfolding (shape[mode] × rest) of a row-major tensor.
fn unfold(data: &[Real], shape: &[usize], mode: usize) -> DMat {
    let outer: usize = shape[..mode].iter().product();
    let inner: usize = shape[mode + 1..].iter().product();
    let n = shape[mode];
    DMat::from_fn(n, outer * inner, |i, col| {
        let (a, b) = (col / inner, col % inner);
        data[(a * n + i) * inner + b]
    })
}

/// Most grid points per parameter of [`try_classic_tp`]: the grid has g⁵ points (12⁵ ≈
/// 2.5·10⁵, 3·10⁶ numbers), and memory and time grow as g⁵ (measured with the dev profile,
/// `tp vertices --classic-grid g`, whole command: g = 7 0.3 s, g = 12 2.9 s).
pub const MAX_CLASSIC_GRID: usize = 12;

/// [`try_classic_tp`], for an Ω and grid known to be valid (the paper's Ω, grid ≤
/// [`MAX_CLASSIC_GRID`]).
///
/// # Panics
/// On any error of [`try_classic_tp`].
pub fn classic_tp(omega: &TransformationSpace, grid_points: usize) -> ClassicTp {
    try_classic_tp(omega, grid_points).unwrap_or_else(|e| panic!("classic TP: {e}"))
}

/// The classic TP transformation on a full grid of `grid_points` per parameter (endpoints
/// included; at least 2): each mode's centred rank (relative tolerance 1e-9) + 1 vertices,
/// the convex-hull step per mode, and the core tensor by pseudo-inverses of the weight
/// matrices.
///
/// # Errors
/// An invalid Ω, more than [`MAX_CLASSIC_GRID`] grid points, samples of (13) beyond
/// [`super::MAX_INTERACTION_ENTRY`], or a failed SVD or simplex step.
pub fn try_classic_tp(
    omega: &TransformationSpace,
    grid_points: usize,
) -> Result<ClassicTp, String> {
    omega.validate()?;
    if grid_points > MAX_CLASSIC_GRID {
        return Err(format!(
            "classic TP grid of {grid_points} points per parameter: at most {MAX_CLASSIC_GRID}"
        ));
    }
    let g = grid_points.max(2);
    let axis = |j: usize, i: usize| {
        let [lo, hi] = omega.ranges[j];
        lo + (hi - lo) * i as Real / (g - 1) as Real
    };
    let shape = vec![g, g, g, g, g, 12];
    let mut data = Vec::with_capacity(g.pow(5) * 12);
    for i0 in 0..g {
        for i1 in 0..g {
            for i2 in 0..g {
                for i3 in 0..g {
                    for i4 in 0..g {
                        let p = [
                            axis(0, i0),
                            axis(1, i1),
                            axis(2, i2),
                            axis(3, i3),
                            axis(4, i4),
                        ];
                        data.extend_from_slice(&interaction_13(&p));
                    }
                }
            }
        }
    }
    check_samples(&DMat::from_column_slice(data.len(), 1, &data), omega)?;
    let mut weights = Vec::new();
    let mut per_mode = [0usize; 5];
    for (mode, count) in per_mode.iter_mut().enumerate() {
        let x = unfold(&data, &shape, mode);
        let (_, _, coords, _) = centred_reduction(&x, None, 1e-9)?;
        let s = enclosing_simplex(&coords).map_err(|e| format!("mode {mode}: {e}"))?;
        *count = s.weights.ncols();
        weights.push(s.weights);
    }
    // Core: D ×_d W_d⁺ for every mode; rebuild: core ×_d W_d.
    let (mut core, mut core_shape) = (data.clone(), shape.clone());
    for (mode, w) in weights.iter().enumerate() {
        let pinv = crate::math::svd(w)
            .map_err(|e| format!("mode {mode} weights: {e}"))?
            .pseudo_inverse(1e-12);
        (core, core_shape) = mode_product(&core, &core_shape, mode, &pinv);
    }
    let (mut rebuilt, mut rebuilt_shape) = (core, core_shape);
    for (mode, w) in weights.iter().enumerate() {
        (rebuilt, rebuilt_shape) = mode_product(&rebuilt, &rebuilt_shape, mode, w);
    }
    let scale = data.iter().fold(0.0 as Real, |m, v| m.max(v.abs()));
    let max_abs = data
        .iter()
        .zip(&rebuilt)
        .fold(0.0 as Real, |m, (a, b)| m.max((a - b).abs()));
    let min_weight = weights
        .iter()
        .map(|w| w.min())
        .fold(Real::INFINITY, Real::min);
    let max_sum_error = weights
        .iter()
        .flat_map(|w| (0..w.nrows()).map(move |r| (w.row(r).sum() - 1.0).abs()))
        .fold(0.0, Real::max);
    Ok(ClassicTp {
        grid_points: g,
        vertices_per_mode: per_mode,
        vertex_count: per_mode.iter().product(),
        reconstruction: Reconstruction {
            max_abs_error: max_abs,
            max_relative_error: max_abs / scale,
            min_weight,
            max_sum_error,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tp::design_point;

    /// The paper's Ω on U_200(200⁵): 4 centred directions above 5 % (relative centred
    /// singular values measured 1, 0.355, 0.266, 0.148 | 0.0146, 0.0135, ...: a gap of 10×),
    /// hence 5 vertices. Every design sample's weights are convex and the vertices rebuild it
    /// within the reported error (measured 1.7 % of the largest entry).
    #[test]
    fn efficient_tp_on_the_paper_omega_has_5_convex_vertices() {
        let omega = TransformationSpace::wang_simulation();
        let m = efficient_tp(&omega, &TpSettings::default()).unwrap();
        assert_eq!(m.vertices.len(), 5);
        let r = m.reconstruction;
        assert!(r.min_weight >= 0.0 && r.max_sum_error < 1e-12, "{r:?}");
        assert!(r.max_relative_error < 0.025, "{r:?}");
        // Independently through `weights` and `combine` on the design points.
        let d = glp_design(200, 5).unwrap();
        for i in 0..d.runs() {
            let p = design_point(&d, &omega, i);
            let w = m.weights(&p);
            assert!(w.min() > -1e-9 && (w.sum() - 1.0).abs() < 1e-9, "{w}");
            let j = interaction_13(&p);
            let rebuilt = m.combine(&w);
            for c in 0..12 {
                assert!((rebuilt[c] - j[c]).abs() <= r.max_abs_error + 1e-6);
            }
        }
    }

    /// The classic full-grid TP of (13): 3·3·2·3·3 = 162 vertices (the paper's count),
    /// exact up to rounding.
    #[test]
    fn classic_tp_has_162_vertices_and_is_exact() {
        let c = classic_tp(&TransformationSpace::wang_simulation(), 7);
        assert_eq!(c.vertices_per_mode, [3, 3, 2, 3, 3]);
        assert_eq!(c.vertex_count, 162);
        let r = c.reconstruction;
        assert!(r.max_relative_error < 1e-9 && r.min_weight >= 0.0, "{r:?}");
    }

    #[test]
    fn more_vertices_reconstruct_better() {
        let omega = TransformationSpace::wang_simulation();
        let errors: Vec<Real> = [3, 5, 8]
            .iter()
            .map(|&r| {
                let s = TpSettings {
                    vertices: Some(r),
                    ..TpSettings::default()
                };
                efficient_tp(&omega, &s)
                    .unwrap()
                    .reconstruction
                    .max_abs_error
            })
            .collect();
        assert!(errors[0] > errors[1] && errors[1] > errors[2], "{errors:?}");
    }
}
