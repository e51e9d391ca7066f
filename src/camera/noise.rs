//! Pixel measurement noise, drawn from the caller's RNG so runs stay deterministic per seed.

use crate::math::{Real, Vec2};
use rand_distr::StandardNormal;

/// Pixel noise model, seeded through the caller's RNG. Each sample is independent in `u`
/// and `v`.
///
/// Serialises as the results JSON writes it: `{"kind": "gaussian", "sigma_px": 0.5}`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum PixelNoise {
    /// Exact pixels; sampling draws nothing from the RNG.
    None,
    /// Zero-mean Gaussian noise with standard deviation `sigma_px` (pixels, ≥ 0) per axis.
    Gaussian {
        /// Standard deviation per axis, pixels.
        sigma_px: Real,
    },
    /// Uniform noise in `[−bound_px, bound_px)` (pixels, ≥ 0) per axis.
    Uniform {
        /// Half-width of the interval per axis, pixels.
        bound_px: Real,
    },
}

impl PixelNoise {
    /// One noise vector `(δu, δv)` in pixels, to be added to an exact pixel. Two draws from
    /// `rng` per call for `Gaussian` and `Uniform`, none for `None`.
    pub fn sample<R: rand::Rng + ?Sized>(&self, rng: &mut R) -> Vec2 {
        match *self {
            PixelNoise::None => Vec2::zeros(),
            PixelNoise::Gaussian { sigma_px } => {
                let du: Real = rng.sample(StandardNormal);
                let dv: Real = rng.sample(StandardNormal);
                Vec2::new(sigma_px * du, sigma_px * dv)
            }
            PixelNoise::Uniform { bound_px } => {
                let du = 2.0 * rng.random::<Real>() - 1.0;
                let dv = 2.0 * rng.random::<Real>() - 1.0;
                Vec2::new(bound_px * du, bound_px * dv)
            }
        }
    }

    /// A short description: `none`, `gaussian σ 0.5 px`, `uniform ±5 px`.
    pub fn label(&self) -> String {
        match *self {
            PixelNoise::None => "none".into(),
            PixelNoise::Gaussian { sigma_px } => format!("gaussian σ {sigma_px} px"),
            PixelNoise::Uniform { bound_px } => format!("uniform ±{bound_px} px"),
        }
    }

    /// The noise as results-JSON: `{"kind": "gaussian", "sigma_px": 0.5}` and the like.
    pub fn to_json(&self) -> serde_json::Value {
        match *self {
            PixelNoise::None => serde_json::json!({ "kind": "none" }),
            PixelNoise::Gaussian { sigma_px } => {
                serde_json::json!({ "kind": "gaussian", "sigma_px": sigma_px })
            }
            PixelNoise::Uniform { bound_px } => {
                serde_json::json!({ "kind": "uniform", "bound_px": bound_px })
            }
        }
    }

    /// The standard deviation per axis, px (a uniform bound b has b/√3).
    pub fn sigma_px(&self) -> Real {
        match *self {
            PixelNoise::None => 0.0,
            PixelNoise::Gaussian { sigma_px } => sigma_px,
            PixelNoise::Uniform { bound_px } => bound_px / 3f64.sqrt(),
        }
    }

    /// Checks that `sigma_px` / `bound_px` is finite and non-negative.
    pub fn validate(&self) -> Result<(), String> {
        let (name, value) = match *self {
            PixelNoise::None => return Ok(()),
            PixelNoise::Gaussian { sigma_px } => ("sigma_px", sigma_px),
            PixelNoise::Uniform { bound_px } => ("bound_px", bound_px),
        };
        if !value.is_finite() || value < 0.0 {
            return Err(format!("{name} must be finite and ≥ 0, got {value}"));
        }
        Ok(())
    }
}
