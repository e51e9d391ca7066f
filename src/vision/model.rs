//! Which camera a scene has: the point projector (`points`: each feature's measurement is its
//! true projection plus the scene's pixel noise) or the rendered camera (`rendered`: an image
//! is drawn and a detector finds the features in it), and the rendered camera's settings.

use super::detect::DetectorSettings;
use super::render::RenderSettings;
use serde::{Deserialize, Serialize};

/// The largest frame the rendered camera draws, pixels (4096 × 4096): a frame is read whole
/// when a lost dot is searched for or the image is recorded, so its size bounds the memory
/// and the time of a step.
pub const MAX_RENDERED_FRAME_PX: u64 = 4096 * 4096;

/// `camera.model` (or `--camera`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraModel {
    /// True projections plus the scene's pixel noise (the papers' camera). The default.
    #[default]
    Points,
    /// A rendered image of dots and a dot detector (`[camera.render]`, `[camera.detector]`).
    Rendered,
}

impl CameraModel {
    /// Both models, in the order `--help` lists them.
    pub const ALL: [CameraModel; 2] = [CameraModel::Points, CameraModel::Rendered];

    /// The name in scene files, flags and the results JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            CameraModel::Points => "points",
            CameraModel::Rendered => "rendered",
        }
    }
}

impl std::str::FromStr for CameraModel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("unknown camera model `{s}` (expected `points` or `rendered`)"))
    }
}

/// The rendered camera's settings: how it draws (`[camera.render]`) and how its detector
/// finds the dots (`[camera.detector]`). A scene holds them whichever its model, so that
/// `--camera rendered` on a `points` scene uses the scene's tables (or the defaults).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct RenderedCamera {
    /// `[camera.render]`.
    pub render: RenderSettings,
    /// `[camera.detector]`.
    pub detector: DetectorSettings,
}

impl RenderedCamera {
    /// Checks that a `width × height` frame is small enough to render
    /// ([`MAX_RENDERED_FRAME_PX`]).
    pub fn check_frame_size(width_px: u32, height_px: u32) -> Result<(), String> {
        let px = u64::from(width_px) * u64::from(height_px);
        if px > MAX_RENDERED_FRAME_PX {
            return Err(format!(
                "the rendered camera draws at most {MAX_RENDERED_FRAME_PX} pixels (4096 × 4096); \
                 this image has {width_px} × {height_px} = {px}"
            ));
        }
        Ok(())
    }
}
