//! The camera's view volume (image rectangle between the near and far planes) as a parry3d
//! `ConvexPolyhedron` in the camera frame.

use super::{CameraError, Intrinsics, Sensor};
use crate::math::{to_parry_vec, Iso3, Real, Vec2, Vec3};
use parry3d::query::PointQuery;
use parry3d::shape::ConvexPolyhedron;

/// Camera frustum (image bounds between near and far) as a parry3d `ConvexPolyhedron` in
/// the camera frame.
#[derive(Debug, Clone)]
pub struct Frustum {
    corners_in_camera: [Vec3; 8],
    polyhedron: ConvexPolyhedron,
}

impl Frustum {
    /// Frustum of a camera with these intrinsics and sensor.
    ///
    /// # Panics
    /// If [`Frustum::try_new`] fails (invalid intrinsics or sensor); validate them first.
    pub fn new(intrinsics: &Intrinsics, sensor: &Sensor) -> Self {
        match Self::try_new(intrinsics, sensor) {
            Ok(frustum) => frustum,
            Err(e) => panic!("Frustum::new: {e}"),
        }
    }

    /// Frustum of a camera with these intrinsics and sensor, or why it cannot be built.
    pub fn try_new(intrinsics: &Intrinsics, sensor: &Sensor) -> Result<Self, CameraError> {
        intrinsics
            .validate()
            .map_err(CameraError::InvalidIntrinsics)?;
        sensor.validate().map_err(CameraError::InvalidSensor)?;
        let (w, h) = (Real::from(sensor.width_px), Real::from(sensor.height_px));
        let image_corners = [
            Vec2::new(0.0, 0.0),
            Vec2::new(w, 0.0),
            Vec2::new(w, h),
            Vec2::new(0.0, h),
        ];
        let mut corners_in_camera = [Vec3::zeros(); 8];
        for (i, pixel) in image_corners.iter().enumerate() {
            corners_in_camera[i] = intrinsics.back_project(pixel, sensor.near_m);
            corners_in_camera[i + 4] = intrinsics.back_project(pixel, sensor.far_m);
        }
        let points: Vec<_> = corners_in_camera.iter().map(to_parry_vec).collect();
        let polyhedron =
            ConvexPolyhedron::from_convex_hull(&points).ok_or(CameraError::DegenerateFrustum)?;
        Ok(Self {
            corners_in_camera,
            polyhedron,
        })
    }

    /// The 8 corners in the camera frame, for drawing: indices 0–3 on the near plane, 4–7 on
    /// the far plane, each quadruple in image order top-left `(0, 0)`, top-right `(w, 0)`,
    /// bottom-right `(w, h)`, bottom-left `(0, h)`. Edges: `i–(i+1)%4` and `(i+4)–((i+1)%4+4)`
    /// on the planes, `i–(i+4)` along the sides.
    pub fn corners_in_camera(&self) -> [Vec3; 8] {
        self.corners_in_camera
    }

    /// The parry3d polyhedron (camera frame, f32).
    pub fn polyhedron(&self) -> &ConvexPolyhedron {
        &self.polyhedron
    }

    /// Whether a world point lies inside the frustum of a camera at `world_from_camera`:
    /// the point is moved to the camera frame in f64, then tested with parry's point query on
    /// the polyhedron (f32, so decisions within ~1e-5 of the boundary are not exact).
    pub fn contains(&self, world_from_camera: &Iso3, point_world: &Vec3) -> bool {
        let point_in_camera = world_from_camera.inverse_transform_point(&(*point_world).into());
        self.polyhedron
            .contains_local_point(to_parry_vec(&point_in_camera.coords))
    }
}
