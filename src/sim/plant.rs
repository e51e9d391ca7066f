//! The plant: robot state, the true camera, the target and obstacles, and the actuation
//! layer. It is the only owner of ground truth during a run.

use super::rendered::RenderedSensing;
use crate::camera::{interaction_matrix, Frustum, Intrinsics, LinkCapsule, Visibility};
use crate::control::Command;
use crate::math::{twist_transform, DMat, DVec, Iso3, Real, Vec2, Vec3};
use crate::robot::{rk4_step, RobotKind};
use crate::scene::disturbance::Schedule;
use crate::scene::{PlantTruth, Scene};
use crate::vision::detect::{Detection, DetectionStatus};
use crate::vision::{CameraModel, GreyImage};
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// What the plant's sensors see at one instant, with the ground truth beside it.
#[derive(Debug, Clone)]
pub struct Sensed {
    /// The measurements handed to the controller: the true projections (points camera) or
    /// the detections (rendered camera), plus the scene's `camera.noise`; None when not
    /// visible or not detected.
    pub measured_px: Vec<Option<Vec2>>,
    /// The rendered camera's detections, one per feature (None with the points camera).
    pub detections: Option<Vec<Detection>>,
    /// The rendered camera's whole frame, on the steps a recorded run keeps it.
    pub image: Option<Arc<GreyImage>>,
    /// Noise-free projections (None behind the camera).
    pub true_px: Vec<Option<Vec2>>,
    /// Visibility of each point.
    pub visibility: Vec<Visibility>,
    /// True depth of each point in the camera frame, metres.
    pub depths_m: Vec<Real>,
    /// True camera pose.
    pub world_from_camera: Iso3,
    /// Robot frames in the world, base first.
    pub frames_world: Vec<Iso3>,
    /// The true intrinsics at this instant (a zoom changes them).
    pub intrinsics: Intrinsics,
    /// The true mount at this instant (a camera bump changes it).
    pub ee_from_camera: Iso3,
}

impl Sensed {
    /// The detector's status per feature (empty with the points camera).
    pub fn detection_status(&self) -> Vec<DetectionStatus> {
        self.detections.iter().flatten().map(|d| d.status).collect()
    }

    /// `(i, j)` for every feature i whose detection lies nearer the true projection of
    /// another feature j than its own (empty with the points camera).
    pub fn detection_swaps(&self) -> Vec<(usize, usize)> {
        let Some(detections) = &self.detections else {
            return Vec::new();
        };
        let distance = |a: Vec2, b: Option<Vec2>| b.map_or(Real::INFINITY, |b| (a - b).norm());
        detections
            .iter()
            .enumerate()
            .filter_map(|(i, d)| {
                let px = d.px?;
                let own = distance(px, self.true_px[i]);
                let (j, nearest) = self
                    .true_px
                    .iter()
                    .enumerate()
                    .map(|(j, t)| (j, distance(px, *t)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))?;
                (j != i && nearest < own).then_some((i, j))
            })
            .collect()
    }

    /// ‖detection − true projection‖ per feature, px: NaN when not detected (or behind the
    /// camera); empty with the points camera.
    pub fn detection_error_px(&self) -> Vec<Real> {
        self.detections
            .iter()
            .flatten()
            .zip(&self.true_px)
            .map(|(d, truth)| match (d.px, truth) {
                (Some(px), Some(truth)) => (px - truth).norm(),
                _ => Real::NAN,
            })
            .collect()
    }

    /// The true image Jacobian when every point is in front of the camera: pixel velocity
    /// per twist of the camera frame the controllers *believe in* (the believed mount),
    /// `L(s, Z; true intrinsics) · Ad(true camera ← believed camera)`. That is the map an
    /// estimator fed with Δr from the kinematics and the believed mount can converge to;
    /// with an exact mount belief it is the classic interaction matrix. The true camera is
    /// the one of this instant (after any bump or zoom); the belief is the scene's.
    pub fn true_interaction_matrix(&self, scene: &Scene) -> Option<DMat> {
        let px: Option<Vec<Vec2>> = self.true_px.iter().copied().collect();
        let px = px?;
        if self.depths_m.iter().any(|&z| z <= 0.0) {
            return None;
        }
        let l_true_camera = interaction_matrix(&self.intrinsics, &px, &self.depths_m);
        let true_from_believed = self.ee_from_camera.inverse() * scene.belief.ee_from_camera;
        let ad = twist_transform(&true_from_believed);
        Some(l_true_camera * DMat::from_column_slice(6, 6, ad.as_slice()))
    }
}

/// Result of applying a command for one control period.
#[derive(Debug, Clone)]
pub struct Actuated {
    /// Torque applied (mean over the substeps for servoed commands), N·m; zeros when kinematic.
    pub tau_nm: DVec,
    /// Joints whose command was clipped at a limit.
    pub saturated_joints: u32,
    /// Joints that hit a position limit.
    pub joint_limit_hits: Vec<usize>,
    /// A message when the command does not fit the robot.
    pub mismatch: Option<String>,
}

/// What [`Plant::advance_to`] changed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Advanced {
    /// The label of each disturbance that starts now (for the recording's events).
    pub started: Vec<String>,
    /// Whether the true target points moved.
    pub target_moved: bool,
    /// Whether the true intrinsics changed (a zoom).
    pub intrinsics_changed: bool,
}

/// The simulated robot, camera and world. It owns its truth ([`PlantTruth`]: camera mount,
/// intrinsics, target points, the arm with any payload), which the scene's disturbances
/// change as time goes on; the rest (image size, obstacles, the joint servo's gain and
/// model) it reads from the scene.
pub struct Plant<'s> {
    scene: &'s Scene,
    truth: PlantTruth,
    schedule: Schedule,
    /// Time of the last [`Plant::advance_to`], seconds.
    time_secs: Real,
    frustum: Frustum,
    /// Joint positions.
    pub q: DVec,
    /// Joint velocities.
    pub qd: DVec,
    rng: ChaCha8Rng,
    /// The rendered camera, when the scene's camera is rendered.
    rendered: Option<RenderedSensing>,
}

impl<'s> Plant<'s> {
    /// A plant at the scene's initial configuration, at rest. The noise stream depends on the
    /// seed only, so every controller run with the same seed sees the same noise sequence.
    pub fn new(scene: &'s Scene, seed: u64) -> Self {
        let n = scene.robot.dof();
        Self {
            scene,
            truth: PlantTruth::of_scene(scene),
            schedule: Schedule::new(scene, seed),
            time_secs: 0.0,
            frustum: Frustum::new(&scene.camera.intrinsics, &scene.camera.sensor),
            q: scene.task.q_init.clone(),
            qd: DVec::zeros(n),
            rng: ChaCha8Rng::seed_from_u64(seed),
            rendered: (scene.camera.model == CameraModel::Rendered)
                .then(|| RenderedSensing::new(scene, seed)),
        }
    }

    /// With the rendered camera, keeps the whole frame every `every_steps` steps (for the
    /// recording); nothing with the points camera.
    pub fn keep_images(&mut self, every_steps: u64) {
        if let Some(rendered) = &mut self.rendered {
            rendered.keep_images(every_steps);
        }
    }

    /// The frustum of the true camera.
    pub fn frustum(&self) -> &Frustum {
        &self.frustum
    }

    /// The plant's truth now (plant side only: for telemetry and tests, never a controller).
    pub fn truth(&self) -> &PlantTruth {
        &self.truth
    }

    /// Brings the truth to time `t_secs` (the start of a step, before it is sensed): the
    /// scene's disturbances due by then act. Says which disturbances start now and what of
    /// the truth the recording draws changed.
    pub fn advance_to(&mut self, t_secs: Real) -> Advanced {
        self.time_secs = t_secs;
        if self.schedule.is_empty() {
            return Advanced::default();
        }
        let intrinsics_before = self.truth.intrinsics;
        let target_before = self.truth.target_points_world.clone();
        let started = self
            .schedule
            .advance(&mut self.truth, t_secs)
            .into_iter()
            .map(|d| d.label())
            .collect();
        let intrinsics_changed = self.truth.intrinsics != intrinsics_before;
        if intrinsics_changed {
            self.frustum = Frustum::new(&self.truth.intrinsics, &self.scene.camera.sensor);
        }
        Advanced {
            started,
            target_moved: self.truth.target_points_world != target_before,
            intrinsics_changed,
        }
    }

    /// Link capsules of the arm at the current configuration (for occlusion).
    fn link_capsules(&self, frames: &[Iso3]) -> Vec<LinkCapsule> {
        let r = self.truth.robot.link_radius_m();
        if r <= 0.0 {
            return Vec::new();
        }
        frames
            .windows(2)
            .enumerate()
            .filter_map(|(i, w)| {
                let a = w[0].translation.vector;
                let b = w[1].translation.vector;
                ((a - b).norm() > 1e-9).then(|| LinkCapsule {
                    name: format!("link{}", i + 1),
                    a_world: a,
                    b_world: b,
                    radius_m: r,
                })
            })
            .collect()
    }

    /// Takes an image: true projections, visibility, and the measurements. The points camera
    /// measures the true projections, the rendered camera the detections of the dots in the
    /// frame it draws; to either the scene's `camera.noise` adds one sample per point, drawn
    /// whether or not the point is visible (common random numbers).
    pub fn sense(&mut self) -> Sensed {
        let scene = self.scene;
        let robot = &self.truth.robot;
        let frames_world = robot.frames(&self.q);
        let world_from_camera = robot.fk(&self.q) * self.truth.ee_from_camera;
        let links = self.link_capsules(&frames_world);
        let visibility = crate::camera::visibility(
            &self.frustum,
            &world_from_camera,
            &self.truth.target_points_world,
            &scene.obstacles,
            &links,
        );
        let (mut sensed, noise_px) = self.project(world_from_camera, frames_world, visibility);
        if let Some(rendered) = &mut self.rendered {
            let (detections, image) = rendered.sense(
                scene,
                &self.truth,
                &world_from_camera,
                links,
                (&sensed.true_px, &sensed.visibility),
            );
            sensed.measured_px = detections
                .iter()
                .zip(&noise_px)
                .map(|(d, noise)| d.px.map(|px| px + noise))
                .collect();
            sensed.detections = Some(detections);
            sensed.image = image;
        }
        if !self.schedule.is_empty() {
            self.schedule
                .corrupt(&mut sensed.measured_px, self.time_secs);
        }
        sensed
    }

    /// True projections and depths, the noisy measurements of the points camera, and this
    /// step's noise sample per point.
    fn project(
        &mut self,
        world_from_camera: Iso3,
        frames_world: Vec<Iso3>,
        visibility: Vec<Visibility>,
    ) -> (Sensed, Vec<Vec2>) {
        let scene = self.scene;
        let truth = &self.truth;
        let points_camera = self.rendered.is_none();
        let mut true_px = Vec::new();
        let mut depths_m = Vec::new();
        let mut measured_px = Vec::new();
        let mut noise_px = Vec::new();
        for (p, vis) in truth.target_points_world.iter().zip(&visibility) {
            let p_cam: Vec3 = world_from_camera
                .inverse_transform_point(&(*p).into())
                .coords;
            let px = truth.intrinsics.project(&p_cam);
            depths_m.push(p_cam.z);
            true_px.push(px);
            let noise = scene.camera.noise.sample(&mut self.rng);
            noise_px.push(noise);
            if points_camera {
                measured_px.push(match (px, vis.is_visible()) {
                    (Some(px), true) => Some(px + noise),
                    _ => None,
                });
            }
        }
        let sensed = Sensed {
            measured_px,
            detections: None,
            image: None,
            true_px,
            visibility,
            depths_m,
            world_from_camera,
            frames_world,
            intrinsics: truth.intrinsics,
            ee_from_camera: truth.ee_from_camera,
        };
        (sensed, noise_px)
    }

    /// Applies a command for one control period `dt_secs` in `substeps` RK4 substeps. The
    /// arm moves by its true dynamics (with any payload); the joint servo of a
    /// joint-velocity command computes its torque from the arm's model without the payload
    /// (tuned before it was picked up), so a payload shows as a tracking error the visual
    /// loop must correct.
    pub fn actuate(&mut self, command: &Command, dt_secs: Real, substeps: u32) -> Actuated {
        let robot = &self.truth.robot.clone();
        let servo_model = self.scene.robot.dynamics();
        let n = robot.dof();
        let limits = robot.limits().clone();
        let h = dt_secs / substeps as Real;
        let mut saturated = vec![false; n];
        let mut tau_sum = DVec::zeros(n);
        let mut mismatch = None;

        let clip = |v: &DVec, cap: &DVec, saturated: &mut [bool]| -> DVec {
            DVec::from_iterator(
                v.len(),
                v.iter().zip(cap.iter()).enumerate().map(|(i, (&x, &c))| {
                    if x.abs() > c {
                        saturated[i] = true;
                        x.signum() * c
                    } else {
                        x
                    }
                }),
            )
        };

        match robot.dynamics() {
            Some(dyn_model) => {
                // Torque-controlled arm.
                let qd_cmd = match command {
                    Command::Torque(_) => None,
                    Command::JointVelocity(qd) => Some(qd.clone()),
                    Command::CameraTwist(_) => {
                        mismatch = Some(
                            "camera twist commanded on an arm: controllers must command joints; holding still".to_string(),
                        );
                        Some(DVec::zeros(n))
                    }
                };
                for _ in 0..substeps {
                    let tau_raw = match (&qd_cmd, command) {
                        (None, Command::Torque(tau)) => tau.clone(),
                        (Some(qd_cmd), _) => {
                            // Joint servo of the robot itself (plant side, knows its own
                            // model): computed-torque velocity tracking.
                            let servo = servo_model.unwrap_or(dyn_model);
                            let m = servo.mass_matrix(&self.q);
                            let bias = servo.coriolis_torque(&self.q, &self.qd)
                                + servo.gravity_torque(&self.q);
                            m * ((qd_cmd - &self.qd) * self.scene.velocity_servo_gain_per_s) + bias
                        }
                        _ => DVec::zeros(n),
                    };
                    let tau = clip(&tau_raw, &limits.tau_max_nm, &mut saturated);
                    let (q, qd) = rk4_step(dyn_model, &self.q, &self.qd, &tau, h);
                    self.q = q;
                    self.qd = qd;
                    tau_sum += tau;
                }
            }
            None => {
                let qd_cmd = match command {
                    Command::JointVelocity(qd) => qd.clone(),
                    Command::CameraTwist(t) if robot.kind() == RobotKind::FreeCamera => {
                        DVec::from_column_slice(t.as_slice())
                    }
                    Command::CameraTwist(_) | Command::Torque(_) => {
                        mismatch = Some(format!(
                            "{} command on a kinematic {}: it takes joint velocities; holding still",
                            if matches!(command, Command::Torque(_)) { "torque" } else { "camera twist" },
                            robot.kind()
                        ));
                        DVec::zeros(n)
                    }
                };
                let qd = clip(&qd_cmd, &limits.qd_max_rad_s, &mut saturated);
                self.q = robot.integrate_velocity(&self.q, &qd, dt_secs);
                self.qd = qd;
            }
        }

        // Joint position limits: stop at the limit.
        let mut joint_limit_hits = Vec::new();
        if robot.kind() != RobotKind::FreeCamera {
            for i in 0..n {
                let (lo, hi) = (limits.q_min_rad[i], limits.q_max_rad[i]);
                if self.q[i] < lo || self.q[i] > hi {
                    self.q[i] = self.q[i].clamp(lo, hi);
                    self.qd[i] = 0.0;
                    joint_limit_hits.push(i);
                }
            }
        }
        Actuated {
            tau_nm: tau_sum / substeps as Real,
            saturated_joints: saturated.iter().filter(|&&s| s).count() as u32,
            joint_limit_hits,
            mismatch,
        }
    }

    /// True when the state is finite.
    pub fn is_finite(&self) -> bool {
        self.q.iter().chain(self.qd.iter()).all(|x| x.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn detected(px: Option<Vec2>) -> Detection {
        Detection {
            px,
            status: if px.is_some() {
                DetectionStatus::Tracked
            } else {
                DetectionStatus::Lost
            },
            area_px: 1.0,
        }
    }

    #[test]
    fn a_dot_out_of_view_on_the_first_frame_is_tracked_once_it_comes_into_view() {
        let mut scene = crate::scene::load("free_camera_square").unwrap();
        scene.camera.model = CameraModel::Rendered;
        let points_scene = crate::scene::load("free_camera_square").unwrap();
        let mut points = Plant::new(&points_scene, 1);
        let mut plant = Plant::new(&scene, 1);
        let q0 = plant.q.clone();
        // Slide the camera along its first coordinate until some dots leave the view.
        let sensed = (1..400)
            .find_map(|k| {
                points.q = q0.clone();
                points.q[0] += 0.005 * f64::from(k);
                let sensed = points.sense().visibility;
                let out = sensed.iter().filter(|v| !v.is_visible()).count();
                (out > 0 && out < sensed.len()).then_some(sensed)
            })
            .expect("a shift with some dots out of view");
        plant.q = points.q.clone();
        let first = plant.sense();
        for (status, vis) in first.detection_status().iter().zip(&sensed) {
            let expected = if vis.is_visible() {
                DetectionStatus::Tracked
            } else {
                DetectionStatus::Lost
            };
            assert_eq!(*status, expected);
        }
        // Slide back in small steps (≈ 1 px per frame at the dots), as in a run.
        let shift = plant.q[0] - q0[0];
        let steps = (shift / 0.001).ceil() as usize;
        for k in 1..steps {
            plant.q[0] = q0[0] + shift * (1.0 - k as f64 / steps as f64);
            plant.sense();
        }
        plant.q = q0;
        let back = plant.sense();
        assert!(back.visibility.iter().all(Visibility::is_visible));
        assert!(
            back.detection_status()
                .iter()
                .all(|s| matches!(s, DetectionStatus::Tracked | DetectionStatus::Redetected)),
            "{:?}",
            back.detection_status()
        );
        assert!(back.detection_error_px().iter().all(|e| *e < 0.5));
    }

    #[test]
    fn detections_on_each_others_dots_are_swaps_and_errors_are_against_the_truth() {
        let (a, b, c) = (
            Vec2::new(10.0, 10.0),
            Vec2::new(50.0, 10.0),
            Vec2::new(90.0, 10.0),
        );
        let sensed = Sensed {
            measured_px: vec![],
            detections: Some(vec![
                detected(Some(b + Vec2::new(0.5, 0.0))),
                detected(Some(a)),
                detected(None),
            ]),
            image: None,
            true_px: vec![Some(a), Some(b), Some(c)],
            visibility: vec![Visibility::Visible; 3],
            depths_m: vec![1.0; 3],
            world_from_camera: Iso3::identity(),
            frames_world: vec![],
            intrinsics: Intrinsics {
                fx_px: 1.0,
                fy_px: 1.0,
                cx_px: 0.0,
                cy_px: 0.0,
            },
            ee_from_camera: Iso3::identity(),
        };
        assert_eq!(sensed.detection_swaps(), vec![(0, 1), (1, 0)]);
        let errors = sensed.detection_error_px();
        assert!((errors[0] - 40.5).abs() < 1e-12 && (errors[1] - 40.0).abs() < 1e-12);
        assert!(errors[2].is_nan());
        assert_eq!(
            sensed.detection_status(),
            vec![
                DetectionStatus::Tracked,
                DetectionStatus::Tracked,
                DetectionStatus::Lost
            ]
        );
    }
}
