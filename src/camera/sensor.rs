//! Image size and clipping planes of the camera.

use crate::math::{Real, Vec2};

/// Image size and clipping planes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    /// Image width, pixels (u runs from 0 to `width_px`).
    pub width_px: u32,
    /// Image height, pixels (v runs from 0 to `height_px`).
    pub height_px: u32,
    /// Near clipping distance along the optical axis, metres (> 0).
    pub near_m: Real,
    /// Far clipping distance along the optical axis, metres (> `near_m`).
    pub far_m: Real,
}

impl Sensor {
    /// Whether a pixel lies in the image: `0 ≤ u ≤ width` and `0 ≤ v ≤ height`.
    pub fn contains_pixel(&self, p: &Vec2) -> bool {
        (0.0..=Real::from(self.width_px)).contains(&p.x)
            && (0.0..=Real::from(self.height_px)).contains(&p.y)
    }

    /// Checks a non-empty image and finite clipping planes with `0 < near < far`.
    pub fn validate(&self) -> Result<(), String> {
        if self.width_px == 0 || self.height_px == 0 {
            return Err(format!(
                "image size must be positive, got {}×{} px",
                self.width_px, self.height_px
            ));
        }
        if !self.near_m.is_finite() || self.near_m <= 0.0 {
            return Err(format!(
                "near_m must be finite and > 0, got {}",
                self.near_m
            ));
        }
        if !self.far_m.is_finite() || self.far_m <= self.near_m {
            return Err(format!(
                "far_m must be finite and > near_m = {}, got {}",
                self.near_m, self.far_m
            ));
        }
        Ok(())
    }
}
