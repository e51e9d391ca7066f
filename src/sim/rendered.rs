//! The rendered camera in the plant: each step it draws the frame the true camera sees
//! (`vision::render`, from the true pose and intrinsics) and hands it to the detector
//! (`vision::detect`), whose detections become the controller's measurements.
//!
//! The detector is initialised on the first frame with the true projections of the features
//! then in view: the clicks a user gives vpDot2 to start tracking. A feature out of view on
//! the first frame is clicked on the first frame it is in view (as a user would when it
//! appears). Beyond these clicks it sees only frames.

use crate::camera::{LinkCapsule, Visibility};
use crate::math::{Iso3, Real, Vec2, Vec3};
use crate::scene::{PlantTruth, Scene};
use crate::vision::detect::{Detection, Detector};
use crate::vision::render::{self, Disc, View};
use crate::vision::GreyImage;
use std::sync::Arc;

/// A recorded run keeps the camera's frame every this many seconds of simulated time (30
/// frames in a 6 s run); the others are read only where the detector looks.
pub const IMAGE_EVERY_SECS: Real = 0.2;

/// The rendered camera of one run.
pub(super) struct RenderedSensing {
    /// Created on the first frame.
    detector: Option<Detector>,
    /// The target's plane normal in the world when its points are coplanar (the dots lie on
    /// it); `None`: each dot faces the camera.
    plane_normal_world: Option<Vec3>,
    /// The points the normal was found for (a target move changes them).
    normal_of: Vec<Vec3>,
    seed: u64,
    frames: u64,
    /// Keep every this many frames whole (a recorded run); `None`: none.
    image_every_frames: Option<u64>,
}

impl RenderedSensing {
    pub(super) fn new(scene: &Scene, seed: u64) -> Self {
        Self {
            detector: None,
            plane_normal_world: plane_normal(&scene.target_points_world),
            normal_of: scene.target_points_world.clone(),
            seed,
            frames: 0,
            image_every_frames: None,
        }
    }

    /// Keeps the whole frame every `every` frames (from the first), for the recording.
    pub(super) fn keep_images(&mut self, every: u64) {
        self.image_every_frames = Some(every.max(1));
    }

    /// Draws this step's frame and detects the dots in it, with the whole frame when it is
    /// one to keep. `truth` (the true projections and visibility) gives the clicks only: on
    /// the first frame, of the features in view; later, of a feature in view that has not
    /// learnt its dot yet.
    pub(super) fn sense(
        &mut self,
        scene: &Scene,
        truth: &PlantTruth,
        world_from_camera: &Iso3,
        links: Vec<LinkCapsule>,
        (true_px, visibility): (&[Option<Vec2>], &[Visibility]),
    ) -> (Vec<Detection>, Option<Arc<GreyImage>>) {
        let settings = &scene.camera.rendered;
        if truth.target_points_world != self.normal_of {
            self.plane_normal_world = plane_normal(&truth.target_points_world);
            self.normal_of = truth.target_points_world.clone();
        }
        let view = View {
            intrinsics: truth.intrinsics,
            width_px: scene.camera.sensor.width_px,
            height_px: scene.camera.sensor.height_px,
            world_from_camera: *world_from_camera,
            near_m: scene.camera.sensor.near_m,
            discs: self.discs(scene, truth, world_from_camera),
            obstacles: &scene.obstacles,
            links,
        };
        let frame = render::render(&settings.render, view, frame_seed(self.seed, self.frames));
        let image = self
            .image_every_frames
            .filter(|every| self.frames.is_multiple_of(*every))
            .map(|_| Arc::new(GreyImage::from_frame(&frame)));
        self.frames += 1;
        let clicks_px = true_px
            .iter()
            .zip(visibility)
            .map(|(px, vis)| px.filter(|_| vis.is_visible()));
        match &mut self.detector {
            None => {
                let clicks_px: Vec<Option<Vec2>> = clicks_px.collect();
                self.detector = Some(Detector::new(settings.detector.clone(), &clicks_px));
            }
            Some(detector) => {
                for (i, click_px) in clicks_px.enumerate() {
                    if let Some(px) = click_px.filter(|_| !detector.has_learnt(i)) {
                        detector.click(i, px);
                    }
                }
            }
        }
        let detector = self.detector.as_mut().expect("created above");
        (detector.detect(&frame).to_vec(), image)
    }

    /// The target's dots (where they truly are) in the camera frame.
    fn discs(&self, scene: &Scene, truth: &PlantTruth, world_from_camera: &Iso3) -> Vec<Disc> {
        let radius_m = scene.camera.rendered.render.dot_radius_m;
        truth
            .target_points_world
            .iter()
            .map(|p| {
                let centre_camera_m = world_from_camera
                    .inverse_transform_point(&(*p).into())
                    .coords;
                let normal_camera = match self.plane_normal_world {
                    Some(n) => world_from_camera.inverse_transform_vector(&n),
                    None => -centre_camera_m.normalize(),
                };
                Disc {
                    centre_camera_m,
                    normal_camera,
                    radius_m,
                }
            })
            .collect()
    }
}

/// Points closer than this fraction of their spread to a common plane are coplanar.
const COPLANAR_TOLERANCE: Real = 1e-6;

/// The unit normal of the plane through `points` when there are at least three and they are
/// coplanar (the smallest principal direction of their spread).
fn plane_normal(points: &[Vec3]) -> Option<Vec3> {
    if points.len() < 3 {
        return None;
    }
    let mean = points.iter().sum::<Vec3>() / points.len() as Real;
    let scatter = points
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<nalgebra::Matrix3<Real>>();
    let eig = scatter.symmetric_eigen();
    let (smallest, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let largest = eig.eigenvalues.max();
    let normal = eig.eigenvectors.column(smallest).into_owned();
    let spread = largest.sqrt();
    let off_plane = points
        .iter()
        .map(|p| (p - mean).dot(&normal).abs())
        .fold(0.0, Real::max);
    (spread > 0.0 && off_plane <= COPLANAR_TOLERANCE * spread).then_some(normal)
}

/// The stream of [`crate::seed::derive`] the frames' read noise is drawn from (ASCII
/// "FRAM"; no other stream uses it).
const FRAME_NOISE_STREAM: u64 = 0x4652_414D;

/// The seed of frame `frame` of a run seeded `seed`: the read noise of a frame depends on
/// the run's seed and the frame only.
fn frame_seed(seed: u64, frame: u64) -> u64 {
    crate::seed::derive(seed, FRAME_NOISE_STREAM, frame as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_square_is_coplanar_and_a_tetrahedron_is_not() {
        let square = [
            Vec3::new(0.0, 0.0, 0.5),
            Vec3::new(0.1, 0.0, 0.5),
            Vec3::new(0.1, 0.1, 0.5),
            Vec3::new(0.0, 0.1, 0.5),
        ];
        let n = plane_normal(&square).expect("coplanar");
        assert!((n.z.abs() - 1.0).abs() < 1e-12);
        let mut tetra = square;
        tetra[3].z = 0.6;
        assert!(plane_normal(&tetra).is_none());
    }

    #[test]
    fn frame_seeds_differ_by_frame_and_repeat_by_seed() {
        assert_ne!(frame_seed(1, 0), frame_seed(1, 1));
        assert_ne!(frame_seed(1, 0), frame_seed(2, 0));
        assert_eq!(frame_seed(7, 3), frame_seed(7, 3));
    }
}
