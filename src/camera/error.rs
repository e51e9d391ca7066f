//! Errors of the camera module.

/// Why a camera model could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The pinhole intrinsics are not usable (non-positive or non-finite focal length, ...).
    #[error("invalid camera intrinsics: {0}")]
    InvalidIntrinsics(String),
    /// The sensor (image size, clipping planes) is not usable.
    #[error("invalid camera sensor: {0}")]
    InvalidSensor(String),
    /// parry3d could not build a convex polyhedron from the frustum corners.
    #[error("the camera frustum is degenerate (no convex hull of its 8 corners)")]
    DegenerateFrustum,
}
