//! Visibility of point features: inside the frustum and not hidden by an obstacle or an arm
//! link. Ray casts go through parry3d (f32); the rays are expressed in f64 in a frame where
//! the coordinates stay small (obstacle frame, or camera-centred for links) before the cast.

use super::Frustum;
use crate::math::{to_parry_vec, Iso3, Real, Vec3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Ball, Capsule, Cuboid};

/// Distance before the feature point, in metres, where a hit no longer counts as occluding
/// (so a point lying on a surface is not hidden by that surface).
pub const OCCLUSION_TOLERANCE_M: Real = 1e-4;

/// Shape of an obstacle in its own frame, centred on the frame origin.
#[derive(Debug, Clone, PartialEq)]
pub enum ObstacleShape {
    /// Box with the given half extents along local x, y, z, metres.
    Cuboid {
        /// Half extents along local x, y, z, metres (each > 0).
        half_extents_m: Vec3,
    },
    /// Sphere.
    Ball {
        /// Radius, metres (> 0).
        radius_m: Real,
    },
    /// Capsule whose axis is the obstacle's local **z** axis: a segment from
    /// `z = −half_height_m` to `z = +half_height_m`, dilated by `radius_m`.
    Capsule {
        /// Half length of the axis segment, metres (≥ 0).
        half_height_m: Real,
        /// Radius, metres (> 0).
        radius_m: Real,
    },
}

impl ObstacleShape {
    /// Checks finite, positive dimensions (a capsule's half height may be 0).
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, x: Real| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be finite and > 0, got {x}"))
            }
        };
        match self {
            ObstacleShape::Cuboid { half_extents_m } => {
                positive("half_extents_m.x", half_extents_m.x)?;
                positive("half_extents_m.y", half_extents_m.y)?;
                positive("half_extents_m.z", half_extents_m.z)
            }
            ObstacleShape::Ball { radius_m } => positive("radius_m", *radius_m),
            ObstacleShape::Capsule {
                half_height_m,
                radius_m,
            } => {
                if !half_height_m.is_finite() || *half_height_m < 0.0 {
                    return Err(format!(
                        "half_height_m must be finite and ≥ 0, got {half_height_m}"
                    ));
                }
                positive("radius_m", *radius_m)
            }
        }
    }

    /// First hit time of a ray given in the shape's frame (solid: 0 if it starts inside).
    fn cast_local_ray(&self, ray: &Ray, max_time_of_impact: f32) -> Option<f32> {
        match self {
            ObstacleShape::Cuboid { half_extents_m } => Cuboid::new(to_parry_vec(half_extents_m))
                .cast_local_ray(ray, max_time_of_impact, true),
            ObstacleShape::Ball { radius_m } => {
                Ball::new(*radius_m as f32).cast_local_ray(ray, max_time_of_impact, true)
            }
            ObstacleShape::Capsule {
                half_height_m,
                radius_m,
            } => Capsule::new_z(*half_height_m as f32, *radius_m as f32).cast_local_ray(
                ray,
                max_time_of_impact,
                true,
            ),
        }
    }

    /// First hit time of the ray `origin_local + t · dir_local` (shape frame, `dir_local` not
    /// necessarily unit: `t` is in its units), `t ≤ max_time_of_impact`; solid, so 0 when the
    /// origin is inside. The cast goes through parry3d in f32.
    pub(crate) fn time_of_impact_local(
        &self,
        origin_local: &Vec3,
        dir_local: &Vec3,
        max_time_of_impact: Real,
    ) -> Option<Real> {
        let ray = Ray::new(to_parry_vec(origin_local), to_parry_vec(dir_local));
        self.cast_local_ray(&ray, max_time_of_impact as f32)
            .map(Real::from)
    }

    /// Radius of a ball centred on the shape frame's origin that holds the shape, metres.
    pub(crate) fn bounding_radius_m(&self) -> Real {
        match self {
            ObstacleShape::Cuboid { half_extents_m } => half_extents_m.norm(),
            ObstacleShape::Ball { radius_m } => *radius_m,
            ObstacleShape::Capsule {
                half_height_m,
                radius_m,
            } => half_height_m + radius_m,
        }
    }
}

/// An obstacle that can hide features.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Name reported in [`Visibility::Occluded`].
    pub name: String,
    /// Shape in the obstacle frame.
    pub shape: ObstacleShape,
    /// Pose of the obstacle frame in the world.
    pub world_from_obstacle: Iso3,
}

/// A link segment of the arm that can occlude: capsule between two world points.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkCapsule {
    /// Name reported in [`Visibility::Occluded`].
    pub name: String,
    /// First end of the axis segment, world frame, metres.
    pub a_world: Vec3,
    /// Second end of the axis segment, world frame, metres.
    pub b_world: Vec3,
    /// Radius, metres.
    pub radius_m: Real,
}

impl LinkCapsule {
    /// Whether a world point is inside the capsule (closed, computed in f64).
    pub fn contains_point(&self, point_world: &Vec3) -> bool {
        let ab = self.b_world - self.a_world;
        let ap = point_world - self.a_world;
        let len2 = ab.norm_squared();
        let t = if len2 > 0.0 {
            (ap.dot(&ab) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (ap - t * ab).norm() <= self.radius_m
    }

    /// First hit time of the world ray `origin_world + t · dir_world` (`dir_world` not
    /// necessarily unit: `t` is in its units) on the solid capsule, `t ≤ max_time_of_impact`;
    /// 0 when the origin is inside. The cast goes through parry3d in f32, in coordinates
    /// centred on the ray's origin (so they stay small).
    pub(crate) fn time_of_impact(
        &self,
        origin_world: &Vec3,
        dir_world: &Vec3,
        max_time_of_impact: Real,
    ) -> Option<Real> {
        let shape = Capsule::new(
            to_parry_vec(&(self.a_world - origin_world)),
            to_parry_vec(&(self.b_world - origin_world)),
            self.radius_m as f32,
        );
        let ray = Ray::new(to_parry_vec(&Vec3::zeros()), to_parry_vec(dir_world));
        shape
            .cast_local_ray(&ray, max_time_of_impact as f32, true)
            .map(Real::from)
    }
}

/// Why a feature is or is not seen.
#[derive(Debug, Clone, PartialEq)]
pub enum Visibility {
    /// Inside the frustum and not hidden.
    Visible,
    /// Outside the frustum (behind, beyond the clipping planes or outside the image).
    OutOfView,
    /// Inside the frustum but the line of sight hits an obstacle or a link first.
    Occluded {
        /// Name of the nearest obstacle or link on the line of sight.
        by: String,
    },
}

impl Visibility {
    /// `true` only for [`Visibility::Visible`].
    pub fn is_visible(&self) -> bool {
        matches!(self, Visibility::Visible)
    }
}

/// Visibility of each point: inside the frustum, and the segment from the camera centre to
/// the point not hit by an obstacle or a link capsule (parry ray casts in f32, ignoring hits
/// within [`OCCLUSION_TOLERANCE_M`] before the point). Obstacles are solid: a camera inside
/// one sees nothing. Link capsules that contain the camera centre are skipped (the camera
/// sits on the last link). When several shapes cross the line of sight, the nearest one is
/// reported.
pub fn visibility(
    frustum: &Frustum,
    world_from_camera: &Iso3,
    points_world: &[Vec3],
    obstacles: &[Obstacle],
    links: &[LinkCapsule],
) -> Vec<Visibility> {
    let centre_world = world_from_camera.translation.vector;
    let occluding_links: Vec<&LinkCapsule> = links
        .iter()
        .filter(|link| !link.contains_point(&centre_world))
        .collect();
    // Links in camera-centred world coordinates, so f32 keeps small numbers.
    let link_shapes: Vec<Capsule> = occluding_links
        .iter()
        .map(|link| {
            Capsule::new(
                to_parry_vec(&(link.a_world - centre_world)),
                to_parry_vec(&(link.b_world - centre_world)),
                link.radius_m as f32,
            )
        })
        .collect();

    points_world
        .iter()
        .map(|point_world| {
            if !frustum.contains(world_from_camera, point_world) {
                return Visibility::OutOfView;
            }
            let offset = point_world - centre_world;
            let distance_m = offset.norm();
            let max_toi_m = distance_m - OCCLUSION_TOLERANCE_M;
            if max_toi_m <= 0.0 {
                return Visibility::Visible;
            }
            let dir_world = offset / distance_m;
            let mut nearest: Option<(f32, &str)> = None;
            for obstacle in obstacles {
                let pose = &obstacle.world_from_obstacle;
                let origin = pose.inverse_transform_point(&centre_world.into()).coords;
                let dir = pose.inverse_transform_vector(&dir_world);
                let ray = Ray::new(to_parry_vec(&origin), to_parry_vec(&dir));
                if let Some(toi) = obstacle.shape.cast_local_ray(&ray, max_toi_m as f32) {
                    if nearest.is_none_or(|(best, _)| toi < best) {
                        nearest = Some((toi, obstacle.name.as_str()));
                    }
                }
            }
            let ray = Ray::new(to_parry_vec(&Vec3::zeros()), to_parry_vec(&dir_world));
            for (link, shape) in occluding_links.iter().zip(&link_shapes) {
                if let Some(toi) = shape.cast_local_ray(&ray, max_toi_m as f32, true) {
                    if nearest.is_none_or(|(best, _)| toi < best) {
                        nearest = Some((toi, link.name.as_str()));
                    }
                }
            }
            match nearest {
                Some((_, name)) => Visibility::Occluded {
                    by: name.to_string(),
                },
                None => Visibility::Visible,
            }
        })
        .collect()
}
