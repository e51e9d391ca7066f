//! Camera model of the simulator: pinhole projection and its analytic interaction matrix,
//! pixel noise, and the geometric visibility of features (frustum membership and occlusion
//! by obstacles and arm links, computed with parry3d).
//!
//! Frames: the camera frame has z forward (optical axis), x right and y down, so a point in
//! front of the camera has `z > 0` and projects to `u = fx x/z + cx`, `v = fy y/z + cy`.
//! Twists are `[v; ω]` of the camera expressed in the camera frame (see [`crate::math`]).
//! parry3d works in f32: only membership and ray casts go through it, everything else is f64.

mod error;
mod frustum;
mod intrinsics;
mod noise;
mod occlusion;
mod sensor;

pub use error::CameraError;
pub use frustum::Frustum;
pub use intrinsics::{interaction_matrix, Intrinsics};
pub use noise::PixelNoise;
pub use occlusion::{
    visibility, LinkCapsule, Obstacle, ObstacleShape, Visibility, OCCLUSION_TOLERANCE_M,
};
pub use sensor::Sensor;
