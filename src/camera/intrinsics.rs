//! Pinhole intrinsics, projection and the analytic interaction matrix (image Jacobian) of
//! point features in pixel coordinates.

use crate::math::{DMat, Real, Vec2, Vec3};
use nalgebra::Matrix2x6;

/// Pinhole intrinsics in pixels (no distortion).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Horizontal focal length, pixels (must be > 0).
    pub fx_px: Real,
    /// Vertical focal length, pixels (must be > 0).
    pub fy_px: Real,
    /// Principal point abscissa `u`, pixels.
    pub cx_px: Real,
    /// Principal point ordinate `v`, pixels.
    pub cy_px: Real,
}

impl Intrinsics {
    /// Pixel of a point in camera coordinates (z forward, x right, y down); `None` when
    /// `z ≤ 0` (the point is not in front of the camera).
    pub fn project(&self, point_in_camera: &Vec3) -> Option<Vec2> {
        let z = point_in_camera.z;
        if z.is_nan() || z <= 0.0 {
            return None;
        }
        Some(Vec2::new(
            self.fx_px * point_in_camera.x / z + self.cx_px,
            self.fy_px * point_in_camera.y / z + self.cy_px,
        ))
    }

    /// Point in camera coordinates that projects to `pixel` at depth `depth_m` (its z).
    pub fn back_project(&self, pixel: &Vec2, depth_m: Real) -> Vec3 {
        Vec3::new(
            (pixel.x - self.cx_px) / self.fx_px * depth_m,
            (pixel.y - self.cy_px) / self.fy_px * depth_m,
            depth_m,
        )
    }

    /// 2×6 interaction matrix of one point in PIXEL coordinates: `ṡ = L [v; ω]` with the
    /// camera twist expressed in the camera frame and `depth_m` the point's z in the camera
    /// frame. General form for `fx ≠ fy`, with `ū = u − cx`, `v̄ = v − cy`:
    ///
    /// ```text
    /// row u: [−fx/Z, 0, ū/Z, ū v̄/fy, −(fx + ū²/fx), fx v̄/fy]
    /// row v: [0, −fy/Z, v̄/Z, fy + v̄²/fy, −ū v̄/fx, −fy ū/fx]
    /// ```
    pub fn interaction_matrix_point(&self, pixel: &Vec2, depth_m: Real) -> Matrix2x6<Real> {
        let (fx, fy) = (self.fx_px, self.fy_px);
        let ub = pixel.x - self.cx_px;
        let vb = pixel.y - self.cy_px;
        let inv_z = 1.0 / depth_m;
        #[rustfmt::skip]
        let rows = [
            -fx * inv_z, 0.0, ub * inv_z, ub * vb / fy, -(fx + ub * ub / fx), fx * vb / fy,
            0.0, -fy * inv_z, vb * inv_z, fy + vb * vb / fy, -ub * vb / fx, -fy * ub / fx,
        ];
        Matrix2x6::from_row_slice(&rows)
    }

    /// Checks that both focal lengths are finite and positive and the principal point is
    /// finite.
    pub fn validate(&self) -> Result<(), String> {
        for (name, f) in [("fx_px", self.fx_px), ("fy_px", self.fy_px)] {
            if !f.is_finite() || f <= 0.0 {
                return Err(format!("{name} must be finite and > 0, got {f}"));
            }
        }
        for (name, c) in [("cx_px", self.cx_px), ("cy_px", self.cy_px)] {
            if !c.is_finite() {
                return Err(format!("{name} must be finite, got {c}"));
            }
        }
        Ok(())
    }
}

/// Stacked `2m×6` interaction matrix of `m` points: rows `2i, 2i+1` are
/// [`Intrinsics::interaction_matrix_point`] of `pixels[i]` at depth `depths_m[i]`.
///
/// # Panics
/// If `pixels` and `depths_m` have different lengths.
pub fn interaction_matrix(intrinsics: &Intrinsics, pixels: &[Vec2], depths_m: &[Real]) -> DMat {
    assert_eq!(
        pixels.len(),
        depths_m.len(),
        "interaction_matrix: one depth per pixel is required"
    );
    let mut l = DMat::zeros(2 * pixels.len(), 6);
    for (i, (pixel, &depth_m)) in pixels.iter().zip(depths_m).enumerate() {
        l.fixed_view_mut::<2, 6>(2 * i, 0)
            .copy_from(&intrinsics.interaction_matrix_point(pixel, depth_m));
    }
    l
}
