//! Wang et al.'s efficient TP model transformation: uniform design tables by the
//! good-lattice-point method with their centred L2 discrepancy ([`uniform`]); the sampling of
//! the interaction matrix (13) over the transformation space Ω on a design, with the
//! singular values of its first-mode unfolding ([`sample_interaction`],
//! [`first_mode_singular_values`]); the convex-hull step that makes the weights convex
//! ([`simplex`]); and the polytopic models themselves, efficient (uniform design) and
//! classic (full grid) ([`model`]). The LMI controller that uses them is
//! `control::qmm_mpc`.
//!
//! Every step is bounded and checks what it produces: Ω must be finite and ordered
//! ([`TransformationSpace::validate`]), the design search has a cap on its runs
//! ([`uniform::MAX_DESIGN_RUNS`]), the sampled interaction matrices must be finite and below
//! [`MAX_INTERACTION_ENTRY`], the SVD (the crate's one-sided Jacobi, `math::svd`) and the
//! simplex construction have iteration caps, and a non-finite vertex or weight is an error,
//! not a result.

pub mod model;
pub mod simplex;
pub mod uniform;

use crate::math::{DMat, Real};

/// The transformation space Ω of (13): ranges of ū = u − u0, v̄ = v − v0 (px), 1/z (1/m),
/// kx and ky (px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransformationSpace {
    /// [min, max] of each of the 5 parameters, in the order (ū, v̄, 1/z, kx, ky).
    pub ranges: [[Real; 2]; 5],
}

/// Names of the five parameters of Ω, in its order, for error messages.
pub const PARAMETER_NAMES: [&str; 5] = ["ū (px)", "v̄ (px)", "1/z (1/m)", "kx (px)", "ky (px)"];

/// Largest |entry| of a sampled interaction matrix (13) accepted, px per m/s or px per rad/s.
/// A camera's are far below: |ū|, |v̄| of 10⁴ px with kx, ky of 100 px give ~10⁶, and 1/z of
/// 100 /m at a focal length of 10⁴ px gives 10⁶. Beyond this Ω is not a camera's, and the
/// LMIs built on the vertices would be ill-posed.
pub const MAX_INTERACTION_ENTRY: Real = 1e12;

/// A number for a message: plain when moderate, in exponent form when huge or tiny.
fn num(x: Real) -> String {
    if x != 0.0 && x.is_finite() && !(1e-3..1e6).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// `[lo, hi]` for a message.
fn range(lo: Real, hi: Real) -> String {
    format!("[{}, {}]", num(lo), num(hi))
}

impl TransformationSpace {
    /// Checks that every range is finite with min ≤ max, kx and ky positive (they divide in
    /// (13)) and 1/z non-negative. The error names the parameter.
    pub fn validate(&self) -> Result<(), String> {
        for (j, [lo, hi]) in self.ranges.iter().copied().enumerate() {
            let name = PARAMETER_NAMES[j];
            if !lo.is_finite() || !hi.is_finite() {
                return Err(format!("Ω range of {name} {} is not finite", range(lo, hi)));
            }
            if lo > hi {
                return Err(format!("Ω range of {name} {} has min > max", range(lo, hi)));
            }
            if j >= 3 && lo <= 0.0 {
                return Err(format!("Ω range of {name} {} must be > 0", range(lo, hi)));
            }
            if j == 2 && lo < 0.0 {
                return Err(format!("Ω range of {name} {} must be ≥ 0", range(lo, hi)));
            }
        }
        Ok(())
    }

    /// The paper's Ω: [−176, 176] × [−132, 132] × [0.7, 20] × [350, 500] × [350, 500].
    pub fn wang_simulation() -> Self {
        Self {
            ranges: [
                [-176.0, 176.0],
                [-132.0, 132.0],
                [0.7, 20.0],
                [350.0, 500.0],
                [350.0, 500.0],
            ],
        }
    }
}

/// The interaction matrix (13) of one point at p = (ū, v̄, 1/z, kx, ky), row-major 2×6.
pub fn interaction_13(p: &[Real; 5]) -> [Real; 12] {
    let [u, v, rho, kx, ky] = *p;
    [
        -kx * rho,
        0.0,
        u * rho,
        u * v / ky,
        -(kx + u * u / kx),
        kx * v / ky,
        0.0,
        -ky * rho,
        v * rho,
        ky + v * v / ky,
        -u * v / kx,
        -ky * u / kx,
    ]
}

/// Samples (13) on the design's points mapped into Ω (level l of n → lo + (l − ½)/n·(hi −
/// lo)): the first-mode unfolding of the M×2×6 tensor, M × 12.
pub fn sample_interaction(design: &uniform::Design, omega: &TransformationSpace) -> DMat {
    assert_eq!(design.factors(), 5, "(13) has 5 parameters");
    DMat::from_fn(design.runs(), 12, |i, c| {
        interaction_13(&design_point(design, omega, i))[c]
    })
}

/// Run `i` of the design mapped into Ω: the parameter point (ū, v̄, 1/z, kx, ky).
pub fn design_point(design: &uniform::Design, omega: &TransformationSpace, i: usize) -> [Real; 5] {
    std::array::from_fn(|j| {
        let [lo, hi] = omega.ranges[j];
        lo + design.unit(i, j) * (hi - lo)
    })
}

/// Singular values of the first-mode unfolding (HOSVD on mode 1), largest first (the
/// crate's Jacobi SVD, `math::svd`). Errors on a non-finite entry.
pub fn first_mode_singular_values(unfolding: &DMat) -> Result<Vec<Real>, String> {
    let svd = crate::math::svd(unfolding).map_err(|e| {
        format!(
            "SVD of the {}×{} unfolding: {e}",
            unfolding.nrows(),
            unfolding.ncols()
        )
    })?;
    // Already descending.
    Ok(svd.singular_values.iter().copied().collect())
}

/// Checks a sampled unfolding (rows of 12 entries of (13)): every entry finite and at most
/// [`MAX_INTERACTION_ENTRY`]; the error names Ω's ranges.
pub fn check_samples(samples: &DMat, omega: &TransformationSpace) -> Result<(), String> {
    let worst = samples.iter().fold(0.0 as Real, |m, v| {
        if v.is_finite() {
            m.max(v.abs())
        } else {
            Real::INFINITY
        }
    });
    if worst <= MAX_INTERACTION_ENTRY {
        return Ok(());
    }
    // Blame the parameters that reach the limit alone, the others at typical values (ū = v̄ =
    // 0 px, 1/z = 1 /m, kx = ky = 1000 px) clamped into their ranges.
    let benign: [Real; 5] = std::array::from_fn(|j| {
        let [lo, hi] = omega.ranges[j];
        ([0.0, 0.0, 1.0, 1000.0, 1000.0] as [Real; 5])[j].clamp(lo, hi)
    });
    let too_large = |p: &[Real; 5]| {
        interaction_13(p)
            .iter()
            .any(|v| !v.is_finite() || v.abs() > MAX_INTERACTION_ENTRY)
    };
    let mut culprits: Vec<String> = (0..5)
        .filter(|&j| {
            omega.ranges[j].iter().any(|&x| {
                let mut p = benign;
                p[j] = x;
                too_large(&p)
            })
        })
        .map(|j| {
            format!(
                "{} {}",
                PARAMETER_NAMES[j],
                range(omega.ranges[j][0], omega.ranges[j][1])
            )
        })
        .collect();
    if culprits.is_empty() {
        culprits = PARAMETER_NAMES
            .iter()
            .zip(omega.ranges)
            .map(|(n, [lo, hi])| format!("{n} {}", range(lo, hi)))
            .collect();
    }
    Err(format!(
        "the interaction matrix (13) over Ω reaches |J| = {} (limit {}): Ω is not a camera's \
         (check {})",
        num(worst),
        num(MAX_INTERACTION_ENTRY),
        culprits.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// U_200(200⁵) over the paper's Ω. Its CD2 rounds to the paper's 0.0207 (measured
    /// 0.020746, generator (1, 163, 169, 147, 161)). The unfolding has rank 10: the 12
    /// entries of (13) are 10 linearly independent functions of p (kx/z, ū/z, ūv̄/ky,
    /// kx + ū²/kx, kx v̄/ky, ky/z, v̄/z, ky + v̄²/ky, ūv̄/kx, ky ū/kx) and two zeros. The
    /// paper's 5 vertices are the 5 singular values above ~1 % of the largest (measured
    /// relative values 1, 0.170, 0.127, 0.071, 0.042, then 0.0070, 0.0053, 0.0038, 0.0036,
    /// 0.00026).
    #[test]
    fn the_u200_design_and_the_singular_values_of_13() {
        let d = uniform::glp_design(200, 5).unwrap();
        assert!((d.cd2 - 0.0207).abs() < 5e-5, "CD2 {}", d.cd2);
        let unfolding = sample_interaction(&d, &TransformationSpace::wang_simulation());
        assert_eq!(unfolding.shape(), (200, 12));
        let s = first_mode_singular_values(&unfolding).unwrap();
        let rel: Vec<Real> = s.iter().map(|v| v / s[0]).collect();
        assert_eq!(rel.iter().filter(|&&r| r > 1e-12).count(), 10, "{rel:?}");
        assert_eq!(rel.iter().filter(|&&r| r > 0.01).count(), 5, "{rel:?}");
    }

    #[test]
    fn interaction_13_is_the_pixel_interaction_matrix() {
        // Against the camera module's own matrix at a centred pixel.
        let k = crate::camera::Intrinsics {
            fx_px: 420.0,
            fy_px: 380.0,
            cx_px: 160.0,
            cy_px: 120.0,
        };
        let px = crate::math::Vec2::new(250.0, 40.0);
        let z = 0.8;
        let want = k.interaction_matrix_point(&px, z);
        let got = interaction_13(&[px.x - k.cx_px, px.y - k.cy_px, 1.0 / z, k.fx_px, k.fy_px]);
        for r in 0..2 {
            for c in 0..6 {
                assert!((want[(r, c)] - got[6 * r + c]).abs() < 1e-9, "({r}, {c})");
            }
        }
    }
}
