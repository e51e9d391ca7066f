//! The convex-hull step of the TP transformation (in place of SN/NN): a simplex that encloses
//! a point cloud, with the points' barycentric coordinates as the convex weights.
//!
//! The points are the samples' coordinates in the kept (centred) singular directions, so a
//! cloud of rank d gets d + 1 vertices. The simplex is built in two steps:
//! 1. a large simplex spanned by d + 1 of the points (greedy: each next point the farthest
//!    from the affine hull of those chosen, then swap passes that keep the largest volume);
//! 2. every facet moved outward, parallel to itself, until no point is outside. With λ the
//!    barycentric coordinates of the spanning simplex and μ_f = min over the points of λ_f,
//!    the new coordinates are w_f = (λ_f − μ_f) / (1 − Σ μ): non-negative on every point,
//!    summing to one, and affine in the point, so a convex combination of the lifted vertices
//!    reproduces every sample's coordinates exactly.
//!
//! Both steps are bounded: step 1 picks d + 1 points and makes at most [`MAX_SWAP_PASSES`]
//! swap passes, step 2 is one pass over the points. The points are scaled by a power of two
//! (exact) so that volumes do not overflow; non-finite points, too few points, a degenerate
//! spanning simplex and non-finite weights are errors.

use crate::math::{DMat, DVec, Real};

/// Most swap passes of step 1 (each visits every vertex slot and every point once).
pub const MAX_SWAP_PASSES: usize = 10;

/// An enclosing simplex and the points' convex weights.
#[derive(Debug, Clone)]
pub struct Simplex {
    /// (d + 1) × d: one vertex per row.
    pub vertices: DMat,
    /// M × (d + 1): the points' weights (non-negative, rows sum to one).
    pub weights: DMat,
}

impl Simplex {
    /// Barycentric coordinates of a point (may be negative outside the simplex).
    pub fn weights_of(&self, point: &DVec) -> DVec {
        let d = self.vertices.ncols();
        // Solve [V₁ − V₀ … V_d − V₀] a = p − V₀; w = (1 − Σa, a).
        let v0 = self.vertices.row(0).transpose();
        if d == 0 {
            return DVec::from_element(1, 1.0);
        }
        let edges = DMat::from_fn(d, d, |r, c| self.vertices[(c + 1, r)] - v0[r]);
        let a = edges
            .lu()
            .solve(&(point - &v0))
            .unwrap_or_else(|| DVec::from_element(d, Real::NAN));
        let mut w = DVec::zeros(d + 1);
        w[0] = 1.0 - a.sum();
        w.rows_mut(1, d).copy_from(&a);
        w
    }
}

/// Absolute volume (up to the constant 1/d!) of the simplex with these vertex rows of `points`.
fn volume(points: &DMat, chosen: &[usize]) -> Real {
    let d = points.ncols();
    let p0 = points.row(chosen[0]);
    let edges = DMat::from_fn(d, d, |r, c| points[(chosen[c + 1], r)] - p0[r]);
    edges.determinant().abs()
}

/// Distances of every row of `points` from the affine hull of the `chosen` rows (least
/// squares by the crate's SVD of the hull's edges, singular values ≤ `eps` dropped).
fn hull_distances(points: &DMat, chosen: &[usize], eps: Real) -> Result<Vec<Real>, String> {
    let (m, d) = points.shape();
    let p0 = points.row(chosen[0]).transpose();
    let target = |p: usize| points.row(p).transpose() - &p0;
    if chosen.len() == 1 {
        return Ok((0..m).map(|p| target(p).norm()).collect());
    }
    let edges = DMat::from_fn(d, chosen.len() - 1, |r, c| {
        points[(chosen[c + 1], r)] - p0[r]
    });
    let svd = crate::math::svd(&edges).map_err(|e| format!("simplex: {e}"))?;
    Ok((0..m)
        .map(|p| {
            let t = target(p);
            let coef = svd.solve(&t, eps);
            (t - &edges * coef).norm()
        })
        .collect())
}

/// A power of two `p` with `max_abs · p` about 1 (1 if `max_abs` is 0): scaling by it is
/// exact.
fn power_of_two_scale(max_abs: Real) -> Real {
    if max_abs > 0.0 && max_abs.is_finite() {
        let p = (2.0 as Real).powi(-(max_abs.log2().floor() as i32));
        if p.is_finite() && p > 0.0 {
            return p;
        }
    }
    1.0
}

/// Encloses the rows of `points` (M × d, rank d) in a simplex of d + 1 vertices.
///
/// # Errors
/// When M ≤ d, a point is not finite, the points do not span d dimensions (the spanning
/// simplex is degenerate), or the weights come out non-finite.
pub fn enclosing_simplex(points: &DMat) -> Result<Simplex, String> {
    let (m, d) = points.shape();
    if m <= d {
        return Err(format!(
            "simplex: {m} points cannot span {d} dimensions (need more points than dimensions)"
        ));
    }
    if !points.iter().all(|v| v.is_finite()) {
        return Err("simplex: a point is not finite".into());
    }
    if d == 0 {
        return Ok(Simplex {
            vertices: DMat::zeros(1, 0),
            weights: DMat::from_element(m, 1, 1.0),
        });
    }
    // Exact rescaling: every comparison below is unchanged by it, and volumes (products of d
    // coordinates) stay far from overflow.
    let scale = power_of_two_scale(points.amax());
    let points = &points.scale(scale);
    let chosen = spanning_points(points, scale)?;
    let spanning_volume = volume(points, &chosen);
    if !(spanning_volume > 0.0 && spanning_volume.is_finite()) {
        return Err(format!(
            "simplex: the points do not span {d} dimensions (spanning volume {spanning_volume:e})"
        ));
    }
    let spanning = Simplex {
        vertices: DMat::from_fn(d + 1, d, |r, c| points[(chosen[r], c)]),
        weights: DMat::zeros(0, d + 1),
    };
    enclosing_of(points, &spanning, scale)
}

/// Step 1: the rows of a greedy spanning simplex of `points` (rescaled by `scale`), enlarged
/// by swap passes.
fn spanning_points(points: &DMat, scale: Real) -> Result<Vec<usize>, String> {
    let (m, d) = points.shape();
    // Greedy from the point farthest from the centroid. (Edges with singular values ≤ 1e-12
    // in the points' units count as degenerate.)
    let centroid = points.row_mean();
    let first = (0..m)
        .max_by(|&a, &b| {
            let da = (points.row(a) - &centroid).norm();
            let db = (points.row(b) - &centroid).norm();
            da.total_cmp(&db)
        })
        .expect("m > 0");
    let mut chosen = vec![first];
    while chosen.len() < d + 1 {
        let distances = hull_distances(points, &chosen, 1e-12 * scale)?;
        let next = (0..m)
            .filter(|p| !chosen.contains(p))
            .max_by(|&a, &b| distances[a].total_cmp(&distances[b]))
            .expect("m > d");
        chosen.push(next);
    }
    swap_passes(points, &mut chosen);
    Ok(chosen)
}

/// Swap passes: replace a vertex by any point that enlarges the volume (at most
/// [`MAX_SWAP_PASSES`] passes).
fn swap_passes(points: &DMat, chosen: &mut [usize]) {
    let (m, d) = points.shape();
    for _ in 0..MAX_SWAP_PASSES {
        let mut improved = false;
        for slot in 0..=d {
            let mut best = volume(points, chosen);
            for p in 0..m {
                if chosen.contains(&p) {
                    continue;
                }
                let old = chosen[slot];
                chosen[slot] = p;
                let v = volume(points, chosen);
                if v > best * (1.0 + 1e-12) {
                    best = v;
                    improved = true;
                } else {
                    chosen[slot] = old;
                }
            }
        }
        if !improved {
            break;
        }
    }
}

/// Step 2: the simplex that encloses `points` (rescaled by `scale`), from the `spanning`
/// simplex with each facet moved out to the farthest point beyond it; vertices in the
/// points' own units.
fn enclosing_of(points: &DMat, spanning: &Simplex, scale: Real) -> Result<Simplex, String> {
    let (m, d) = points.shape();
    // Barycentric coordinates in the spanning simplex.
    let mut lambda = DMat::zeros(m, d + 1);
    for p in 0..m {
        let w = spanning.weights_of(&points.row(p).transpose());
        lambda.row_mut(p).copy_from(&w.transpose());
    }
    if !lambda.iter().all(|v| v.is_finite()) {
        return Err("simplex: non-finite barycentric coordinates".into());
    }
    let mu: Vec<Real> = (0..=d).map(|f| lambda.column(f).min().min(0.0)).collect();
    let scale_weights = 1.0 - mu.iter().sum::<Real>();
    let weights = DMat::from_fn(m, d + 1, |p, f| {
        ((lambda[(p, f)] - mu[f]) / scale_weights).max(0.0)
    });
    // Vertex r: λ_f = μ_f for f ≠ r, λ_r = 1 − Σ_{f≠r} μ_f.
    let mu_sum: Real = mu.iter().sum();
    let vertices = DMat::from_fn(d + 1, d, |r, c| {
        (0..=d)
            .map(|f| {
                let lf = if f == r {
                    1.0 - (mu_sum - mu[r])
                } else {
                    mu[f]
                };
                lf * spanning.vertices[(f, c)]
            })
            .sum::<Real>()
            / scale
    });
    if !vertices.iter().chain(weights.iter()).all(|v| v.is_finite()) {
        return Err("simplex: non-finite vertices or weights".into());
    }
    Ok(Simplex { vertices, weights })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn encloses_random_clouds_with_convex_weights_that_reproduce_the_points() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for d in 1..=4 {
            let points = DMat::from_fn(60, d, |_, c| rng.random_range(-1.0..1.0) * (c + 1) as Real);
            let s = enclosing_simplex(&points).unwrap();
            assert_eq!(s.vertices.shape(), (d + 1, d));
            for p in 0..60 {
                let w = s.weights.row(p);
                assert!(w.min() >= 0.0, "d {d}: negative weight {w}");
                assert!((w.sum() - 1.0).abs() < 1e-12);
                let rebuilt = w * &s.vertices;
                assert!((rebuilt - points.row(p)).norm() < 1e-9, "d {d}, point {p}");
                // weights_of agrees with the stored weights.
                let w2 = s.weights_of(&points.row(p).transpose());
                assert!((w2.transpose() - w).norm() < 1e-9);
            }
        }
    }
}
