//! What changed between two steps, as the data-driven estimators measure it: the camera's
//! pose change Δr(k) ([`pose_change`]) and the pixel increments Z(k) = s(k) − s(k−1)
//! ([`PixelHistory`]).

use crate::math::{Iso3, Twist, Vec2};

/// Δr between two camera poses (world_from_camera at k−1 and at k), in the camera frame at
/// k−1: `[R₀ᵀ(p₁ − p₀); θ]` with θ the rotation vector of `R₀ᵀR₁`. To first order this is the
/// body twist times the period, which is what L multiplies.
pub fn pose_change(world_from_camera_prev: &Iso3, world_from_camera: &Iso3) -> Twist {
    let rel = world_from_camera_prev.inverse() * world_from_camera;
    let dp = rel.translation.vector;
    let dth = rel.rotation.scaled_axis();
    Twist::new(dp.x, dp.y, dp.z, dth.x, dth.y, dth.z)
}

/// The previous step's pixels of a data-driven estimator.
#[derive(Debug, Clone, Default)]
pub(crate) struct PixelHistory {
    prev_px: Option<Vec<Option<Vec2>>>,
}

impl PixelHistory {
    /// Stores s(k) and returns Z(k) = s(k) − s(k−1) as `(feature, Δs)` for the features
    /// visible at both steps; `None` at the first step (the estimator initialises then).
    pub fn advance(&mut self, px: &[Option<Vec2>]) -> Option<Vec<(usize, Vec2)>> {
        let prev = self.prev_px.replace(px.to_vec())?;
        Some(
            prev.iter()
                .zip(px)
                .enumerate()
                .filter_map(|(i, (p, c))| match (p, c) {
                    (Some(p), Some(c)) => Some((i, c - p)),
                    _ => None,
                })
                .collect(),
        )
    }
}
