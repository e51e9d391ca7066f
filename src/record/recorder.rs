//! The [`Recorder`]: turns [`Telemetry`] into Rerun entities on the `step` and `sim_time`
//! timelines, following the layout of `DESIGN.md`.

use super::blueprint::session_blueprint;
use super::paths::{self, RunPaths, TWIST_NAMES};
use super::sinks::{open_stream, SinkOptions};
use super::style::{feature_color, run_color, shade, TRUE_FEATURE_GREY};
use super::RecordError;
use crate::camera::{ObstacleShape, Visibility};
use crate::math::{DMat, Iso3, Real, Vec2, Vec3};
use crate::telemetry::{EndReason, RunHeader, StepTelemetry, Telemetry};
use rerun::blueprint::BlueprintActivation;
use rerun::{AsComponents, EntityPath, RecordingStream};
use std::collections::HashMap;
use std::path::PathBuf;

/// The far plane of the drawn frustum is pulled in to this distance, metres (the simulated
/// far plane, often several metres, would dwarf the scene).
pub const FRUSTUM_DRAW_FAR_M: Real = 0.6;
/// The image-plane trail is re-logged every this many steps (and at the end of a run).
pub const TRAIL_EVERY_STEPS: u64 = 5;
/// At most this many points per feature in a logged trail.
pub const TRAIL_MAX_POINTS: usize = 200;
/// Distance of the drawn image plane from the camera centre in 3D, metres.
const IMAGE_PLANE_DISTANCE_M: f32 = 0.1;

/// Logs telemetry to a Rerun recording stream (a file, a viewer, or both).
pub struct Recorder {
    rec: RecordingStream,
    notes: Vec<String>,
    save: Option<PathBuf>,
    live: Option<String>,
    /// Run names in colour order (blueprint order, then Begin order).
    color_order: Vec<String>,
    runs: HashMap<String, RunState>,
    world_logged: bool,
}

/// What the recorder keeps per run between messages.
struct RunState {
    color: [u8; 3],
    label: String,
    paths: RunPaths,
    /// Frustum corners in the camera frame, far plane clipped to [`FRUSTUM_DRAW_FAR_M`].
    frustum_camera: [Vec3; 8],
    trails: Vec<Trail>,
    last_step: u64,
    last_time_secs: Real,
    steps: u64,
    fro_sq_sum: Real,
    fro_count: u64,
    controller_paths: HashMap<String, EntityPath>,
    twist_styled: bool,
    solver_styled: bool,
}

/// Decimated history of one feature's noise-free pixel positions: keeps every `stride`-th
/// point; when full, drops every other point and doubles the stride (so kept points never
/// move and the trail stays at most [`TRAIL_MAX_POINTS`] long).
#[derive(Default)]
struct Trail {
    kept: Vec<[f32; 2]>,
    stride: u64,
    seen: u64,
    last: Option<[f32; 2]>,
}

impl Trail {
    fn push(&mut self, p: [f32; 2]) {
        if self.stride == 0 {
            self.stride = 1;
        }
        if self.seen % self.stride == 0 {
            if self.kept.len() + 1 >= TRAIL_MAX_POINTS {
                let mut i = 0;
                self.kept.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride *= 2;
            }
            if self.seen % self.stride == 0 {
                self.kept.push(p);
            }
        }
        self.seen += 1;
        self.last = Some(p);
    }

    /// The points to draw: the kept ones and the latest.
    fn strip(&self) -> Vec<[f32; 2]> {
        let mut s = Vec::with_capacity(self.kept.len() + 1);
        s.extend_from_slice(&self.kept);
        if let Some(p) = self.last {
            if s.last() != Some(&p) {
                s.push(p);
            }
        }
        s
    }
}

fn v3(v: &Vec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn v2(v: &Vec2) -> [f32; 2] {
    [v.x as f32, v.y as f32]
}

fn quat_xyzw(iso: &Iso3) -> [f32; 4] {
    let q = iso.rotation.quaternion();
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

/// A matrix as a row-major `rows × cols` tensor.
fn tensor(m: &DMat) -> rerun::Tensor {
    let (rows, cols) = m.shape();
    let mut data = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            data.push(m[(r, c)]);
        }
    }
    rerun::Tensor::new(rerun::TensorData::new(
        vec![rows as u64, cols as u64],
        rerun::TensorBuffer::F64(data.into()),
    ))
}

fn put<A: AsComponents + ?Sized>(
    rec: &RecordingStream,
    path: &EntityPath,
    what: &A,
) -> Result<(), RecordError> {
    rec.log(path.clone(), what).map_err(|source| RecordError::Log {
        entity: path.to_string(),
        source,
    })
}

fn put_static<A: AsComponents + ?Sized>(
    rec: &RecordingStream,
    path: &EntityPath,
    what: &A,
) -> Result<(), RecordError> {
    rec.log_static(path.clone(), what)
        .map_err(|source| RecordError::Log {
            entity: path.to_string(),
            source,
        })
}

/// Logs a scalar unless it is NaN or infinite.
fn scalar(rec: &RecordingStream, path: &EntityPath, value: Real) -> Result<(), RecordError> {
    if value.is_finite() {
        put(rec, path, &rerun::Scalars::single(value))
    } else {
        Ok(())
    }
}

/// Static name and colour of a plotted series.
fn style(
    rec: &RecordingStream,
    path: &EntityPath,
    name: String,
    color: [u8; 3],
) -> Result<(), RecordError> {
    put_static(
        rec,
        path,
        &rerun::SeriesLines::new()
            .with_names([name])
            .with_colors([color])
            .with_widths([1.5f32]),
    )
}

fn text(message: impl Into<String>, level: &'static str) -> rerun::TextLog {
    rerun::TextLog::new(message.into()).with_level(level)
}

impl Recorder {
    /// Opens the sinks. `--spawn` with a missing viewer, or `--connect` to an address where no
    /// viewer listens: with `save` set, recording goes on to the file and a note (with install
    /// instructions) is added to [`Recorder::notes`]; without, it is an error. File and live
    /// sink together form one multi-sink, so both receive everything.
    pub fn open(
        app_id: &str,
        recording_name: &str,
        opts: &SinkOptions,
    ) -> Result<Recorder, RecordError> {
        let opened = open_stream(app_id, recording_name, opts)?;
        Ok(Recorder {
            rec: opened.rec,
            notes: opened.notes,
            save: opened.save,
            live: opened.live,
            color_order: Vec::new(),
            runs: HashMap::new(),
            world_logged: false,
        })
    }

    /// Notes for the user about how the sinks were set up (e.g. a viewer that could not be
    /// reached while saving to a file).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Sends the layout for `run_names` (one or many) into the recording, so it is saved in
    /// the `.rrd` and applied by the viewer: per-run image planes in a grid, one 3D view of
    /// `/world` and every run's arm and camera, time-series panels shared by all runs (‖e‖,
    /// joint torques, joint angles, Jacobian error, controller step time, and more in a
    /// second tab), the event log, and tabs with the Jacobian tensors. Fixes the run colours
    /// in this order.
    pub fn send_blueprint(&mut self, run_names: &[String]) -> Result<(), RecordError> {
        for name in run_names {
            self.color_index(name);
        }
        session_blueprint(run_names)
            .send(
                &self.rec,
                BlueprintActivation {
                    make_active: true,
                    make_default: true,
                },
            )
            .map_err(RecordError::Blueprint)
    }

    /// Logs one telemetry message.
    pub fn log(&mut self, msg: &Telemetry) -> Result<(), RecordError> {
        match msg {
            Telemetry::Begin(header) => self.begin(header),
            Telemetry::Step { run_name, data } => self.step(run_name, data),
            Telemetry::End { run_name, reason } => self.end(run_name, *reason),
        }
    }

    /// Flushes and closes every sink; the file is complete when this returns. A live viewer
    /// that went away while a file is being saved is reported on stderr, not as an error.
    pub fn finish(self) -> Result<(), RecordError> {
        let Recorder {
            rec, save, live, ..
        } = self;
        let flushed = rec.flush_blocking();
        // Dropping the last handle closes the sinks; the file sink writes its footer here.
        drop(rec);
        match (flushed, save, live) {
            (Ok(()), _, _) => Ok(()),
            (Err(e), Some(path), Some(url)) => {
                eprintln!(
                    "note: the live viewer at {url} did not receive everything ({e}); the recording file {} is complete",
                    path.display()
                );
                Ok(())
            }
            (Err(e), Some(_), None) => Err(RecordError::Flush(e.to_string())),
            (Err(e), None, _) => Err(RecordError::LiveFlush(e.to_string())),
        }
    }

    fn color_index(&mut self, name: &str) -> usize {
        match self.color_order.iter().position(|n| n == name) {
            Some(i) => i,
            None => {
                self.color_order.push(name.to_string());
                self.color_order.len() - 1
            }
        }
    }

    fn log_world(&mut self, h: &RunHeader) -> Result<(), RecordError> {
        let rec = &self.rec;
        let target: Vec<[f32; 3]> = h.target_points_world.iter().map(v3).collect();
        let labels: Vec<String> = (0..target.len()).map(|i| i.to_string()).collect();
        let colors: Vec<[u8; 3]> = (0..target.len()).map(feature_color).collect();
        put_static(
            rec,
            &paths::world_target(),
            &rerun::Points3D::new(target)
                .with_radii([0.006f32])
                .with_colors(colors)
                .with_labels(labels),
        )?;
        let obstacle_color = [200u8, 90, 60, 140];
        for o in &h.obstacles {
            let path = paths::world_obstacle(&o.name);
            let t = v3(&o.world_from_obstacle.translation.vector);
            let q = quat_xyzw(&o.world_from_obstacle);
            match &o.shape {
                ObstacleShape::Cuboid { half_extents_m } => put_static(
                    rec,
                    &path,
                    &rerun::Boxes3D::from_centers_and_half_sizes([t], [v3(half_extents_m)])
                        .with_quaternions([rerun::Quaternion::from_xyzw(q)])
                        .with_fill_mode(rerun::FillMode::Solid)
                        .with_colors([obstacle_color])
                        .with_labels([o.name.clone()]),
                )?,
                ObstacleShape::Ball { radius_m } => put_static(
                    rec,
                    &path,
                    &rerun::Ellipsoids3D::from_centers_and_radii([t], [*radius_m as f32])
                        .with_fill_mode(rerun::FillMode::Solid)
                        .with_colors([obstacle_color])
                        .with_labels([o.name.clone()]),
                )?,
                ObstacleShape::Capsule {
                    half_height_m,
                    radius_m,
                } => {
                    // Rerun's capsule runs from its origin along local +z; ours is centred.
                    let start = o.world_from_obstacle * nalgebra::Point3::new(0.0, 0.0, -half_height_m);
                    put_static(
                        rec,
                        &path,
                        &rerun::Capsules3D::from_lengths_and_radii(
                            [2.0 * *half_height_m as f32],
                            [*radius_m as f32],
                        )
                        .with_translations([v3(&start.coords)])
                        .with_quaternions([rerun::Quaternion::from_xyzw(q)])
                        .with_colors([obstacle_color])
                        .with_labels([o.name.clone()]),
                    )?
                }
            }
        }
        self.world_logged = true;
        Ok(())
    }

    fn begin(&mut self, h: &RunHeader) -> Result<(), RecordError> {
        if !self.world_logged {
            self.log_world(h)?;
        }
        let color = run_color(self.color_index(&h.run_name));
        let m = h.target_points_world.len();
        let dof = h.dof;
        let p = RunPaths::new(&h.run_name, dof, m);
        let rec = &self.rec;
        let name = &h.run_name;

        // Image plane: desired features and the image border.
        let desired: Vec<[f32; 2]> = h.desired_px.iter().map(v2).collect();
        put_static(
            rec,
            &p.desired,
            &rerun::Points2D::new(desired)
                .with_radii([6.0f32])
                .with_colors((0..h.desired_px.len()).map(|i| {
                    let c = feature_color(i);
                    [c[0], c[1], c[2], 110]
                }))
                .with_labels((0..h.desired_px.len()).map(|i| format!("{i}*"))),
        )?;
        put_static(
            rec,
            &p.border,
            &rerun::Boxes2D::from_mins_and_sizes(
                [[0.0f32, 0.0]],
                [[h.width_px as f32, h.height_px as f32]],
            )
            .with_colors([color]),
        )?;

        // Camera: the true intrinsics.
        let k = &h.true_intrinsics;
        put_static(
            rec,
            &p.camera,
            &rerun::Pinhole::new(
                rerun::components::PinholeProjection::from_focal_length_and_principal_point(
                    [k.fx_px as f32, k.fy_px as f32],
                    [k.cx_px as f32, k.cy_px as f32],
                ),
            )
            .with_resolution([h.width_px as f32, h.height_px as f32])
            .with_image_plane_distance(IMAGE_PLANE_DISTANCE_M),
        )?;

        // Series styling: one colour per run, shades for the components of a vector.
        for (paths, sym) in [(&p.q, "q"), (&p.qd, "q̇"), (&p.tau, "τ")] {
            for (i, path) in paths.iter().enumerate() {
                style(rec, path, format!("{name} {sym}{i}"), shade(color, i, dof))?;
            }
        }
        for (i, path) in p.error_per_point.iter().enumerate() {
            style(rec, path, format!("{name} ‖e{i}‖"), shade(color, i, m))?;
        }
        for (i, path) in p.visibility.iter().enumerate() {
            style(rec, path, format!("{name} seen {i}"), shade(color, i, m))?;
        }
        style(rec, &p.error_norm, format!("{name} ‖e‖"), color)?;
        style(rec, &p.jacobian_error_fro, format!("{name} ‖Ĵ−J‖_F"), color)?;
        style(
            rec,
            &p.jacobian_rmsd,
            format!("{name} RMSD ‖Ĵ−J‖_F"),
            shade(color, 1, 2),
        )?;
        style(rec, &p.step_time, format!("{name} step µs"), color)?;

        // Frustum for drawing: far plane pulled in.
        let mut frustum_camera = h.frustum_corners_camera;
        for c in frustum_camera.iter_mut().skip(4) {
            if c.z > FRUSTUM_DRAW_FAR_M {
                *c *= FRUSTUM_DRAW_FAR_M / c.z;
            }
        }

        rec.set_time_sequence("step", 0);
        rec.set_duration_secs("sim_time", 0.0);
        put(
            rec,
            &p.events,
            &text(
                format!(
                    "run `{name}` started: controller {}, scene {}, robot {} ({} dof), seed {}, dt {} s, {} s",
                    h.controller_kind,
                    h.scene_name,
                    h.robot_kind,
                    h.dof,
                    h.seed,
                    h.dt_secs,
                    h.duration_secs
                ),
                rerun::TextLogLevel::INFO,
            ),
        )?;

        self.runs.insert(
            h.run_name.clone(),
            RunState {
                color,
                label: h.run_name.clone(),
                paths: p,
                frustum_camera,
                trails: (0..m).map(|_| Trail::default()).collect(),
                last_step: 0,
                last_time_secs: 0.0,
                steps: 0,
                fro_sq_sum: 0.0,
                fro_count: 0,
                controller_paths: HashMap::new(),
                twist_styled: false,
                solver_styled: false,
            },
        );
        Ok(())
    }

    fn step(&mut self, run_name: &str, d: &StepTelemetry) -> Result<(), RecordError> {
        let rec = &self.rec;
        let run = self
            .runs
            .get_mut(run_name)
            .ok_or_else(|| RecordError::UnknownRun(run_name.to_string()))?;
        run.last_step = d.step;
        run.last_time_secs = d.sim_time_secs;
        run.steps += 1;
        rec.set_time_sequence("step", d.step as i64);
        rec.set_duration_secs("sim_time", d.sim_time_secs);
        let p = &run.paths;

        // Arm and camera in 3D.
        let frames: Vec<[f32; 3]> = d
            .frames_world
            .iter()
            .map(|f| v3(&f.translation.vector))
            .collect();
        if !frames.is_empty() {
            put(
                rec,
                &p.arm_links,
                &rerun::LineStrips3D::new([frames.clone()])
                    .with_radii([0.006f32])
                    .with_colors([run.color]),
            )?;
            put(
                rec,
                &p.arm_joints,
                &rerun::Points3D::new(frames)
                    .with_radii([0.012f32])
                    .with_colors([run.color]),
            )?;
        }
        let cam = &d.world_from_camera;
        put(
            rec,
            &p.camera,
            &rerun::Transform3D::from_translation(v3(&cam.translation.vector))
                .with_quaternion(quat_xyzw(cam)),
        )?;
        let corners: Vec<[f32; 3]> = run
            .frustum_camera
            .iter()
            .map(|c| v3(&cam.transform_point(&(*c).into()).coords))
            .collect();
        let mut strips: Vec<Vec<[f32; 3]>> = vec![
            vec![corners[0], corners[1], corners[2], corners[3], corners[0]],
            vec![corners[4], corners[5], corners[6], corners[7], corners[4]],
        ];
        strips.extend((0..4).map(|i| vec![corners[i], corners[i + 4]]));
        put(
            rec,
            &p.frustum,
            &rerun::LineStrips3D::new(strips)
                .with_radii([0.002f32])
                .with_colors([run.color]),
        )?;

        // Image plane.
        let mut seen = Vec::with_capacity(d.features_measured_px.len());
        let mut seen_colors = Vec::with_capacity(d.features_measured_px.len());
        for (i, px) in d.features_measured_px.iter().enumerate() {
            if let Some(px) = px {
                seen.push(v2(px));
                seen_colors.push(feature_color(i));
            }
        }
        put(
            rec,
            &p.features,
            &rerun::Points2D::new(seen)
                .with_radii([4.0f32])
                .with_colors(seen_colors),
        )?;
        let truth: Vec<[f32; 2]> = d.features_true_px.iter().flatten().map(v2).collect();
        put(
            rec,
            &p.features_true,
            &rerun::Points2D::new(truth)
                .with_radii([1.5f32])
                .with_colors([TRUE_FEATURE_GREY]),
        )?;
        for (trail, px) in run.trails.iter_mut().zip(&d.features_true_px) {
            if let Some(px) = px {
                trail.push(v2(px));
            }
        }
        if d.step % TRAIL_EVERY_STEPS == 0 {
            log_trail(rec, run)?;
        }
        let p = &run.paths;

        // Joints.
        for (path, v) in p.q.iter().zip(&d.q) {
            scalar(rec, path, *v)?;
        }
        for (path, v) in p.qd.iter().zip(&d.qd) {
            scalar(rec, path, *v)?;
        }
        for (path, v) in p.tau.iter().zip(&d.tau_nm) {
            scalar(rec, path, *v)?;
        }

        // Errors and visibility.
        scalar(rec, &p.error_norm, d.error_norm_px)?;
        for (path, v) in p.error_per_point.iter().zip(&d.error_per_point_px) {
            scalar(rec, path, *v)?;
        }
        for (path, v) in p.visibility.iter().zip(&d.visibility) {
            let seen = if matches!(v, Visibility::Visible) { 1.0 } else { 0.0 };
            scalar(rec, path, seen)?;
        }

        // Jacobians.
        if let Some(j) = &d.jacobian_used {
            put(rec, &p.jacobian_estimated, &tensor(j))?;
        }
        if let Some(j) = &d.jacobian_true {
            put(rec, &p.jacobian_true, &tensor(j))?;
        }
        if let (Some(used), Some(truth)) = (&d.jacobian_used, &d.jacobian_true) {
            if used.shape() == truth.shape() {
                let error = used - truth;
                let fro = error.norm();
                put(rec, &p.jacobian_error, &tensor(&error))?;
                scalar(rec, &p.jacobian_error_fro, fro)?;
                if fro.is_finite() {
                    run.fro_sq_sum += fro * fro;
                    run.fro_count += 1;
                    let rmsd = (run.fro_sq_sum / run.fro_count as Real).sqrt();
                    scalar(rec, &p.jacobian_rmsd, rmsd)?;
                }
            }
        }

        // Controller internals.
        for (name, v) in &d.controller_scalars {
            if !run.controller_paths.contains_key(name.as_str()) {
                let path = p.controller(name);
                let k = run.controller_paths.len();
                let label = format!("{} {name}", run.label);
                style(rec, &path, label, shade(run.color, k % 4, 4))?;
                run.controller_paths.insert(name.clone(), path);
            }
            let path = &run.controller_paths[name.as_str()];
            scalar(rec, path, *v)?;
        }
        if let Some(twist) = &d.camera_twist_cmd {
            if !run.twist_styled {
                run.twist_styled = true;
                for (i, path) in p.camera_twist.iter().enumerate() {
                    let label = format!("{} {}", run.label, TWIST_NAMES[i]);
                    style(rec, path, label, shade(run.color, i, 6))?;
                }
            }
            for (path, v) in p.camera_twist.iter().zip(twist.iter()) {
                scalar(rec, path, *v)?;
            }
        }
        if let Some(s) = &d.solver {
            if !run.solver_styled {
                run.solver_styled = true;
                style(rec, &p.solver_time, format!("{} solve µs", run.label), run.color)?;
                style(
                    rec,
                    &p.solver_iterations,
                    format!("{} iterations", run.label),
                    shade(run.color, 1, 3),
                )?;
                style(
                    rec,
                    &p.solver_active,
                    format!("{} active constraints", run.label),
                    shade(run.color, 2, 3),
                )?;
            }
            scalar(rec, &p.solver_time, s.time_us)?;
            scalar(rec, &p.solver_iterations, Real::from(s.iterations))?;
            scalar(rec, &p.solver_active, Real::from(s.active_constraints))?;
            let level = if s.status.eq_ignore_ascii_case("solved") {
                rerun::TextLogLevel::INFO
            } else {
                rerun::TextLogLevel::WARN
            };
            put(rec, &p.solver_status, &text(s.status.as_str(), level))?;
        }
        scalar(rec, &p.step_time, d.step_time_us)?;

        for e in &d.events {
            put(rec, &p.events, &text(e.message.as_str(), e.kind.level()))?;
        }
        Ok(())
    }

    fn end(&mut self, run_name: &str, reason: EndReason) -> Result<(), RecordError> {
        let rec = &self.rec;
        let run = self
            .runs
            .get_mut(run_name)
            .ok_or_else(|| RecordError::UnknownRun(run_name.to_string()))?;
        rec.set_time_sequence("step", run.last_step as i64);
        rec.set_duration_secs("sim_time", run.last_time_secs);
        log_trail(rec, run)?;
        let (what, level) = match reason {
            EndReason::Completed => ("completed", rerun::TextLogLevel::INFO),
            EndReason::Interrupted => ("interrupted", rerun::TextLogLevel::WARN),
            EndReason::NonFinite => ("stopped on a non-finite value", rerun::TextLogLevel::ERROR),
        };
        let rmsd = if run.fro_count > 0 {
            format!(
                ", Jacobian error RMSD {:.4}",
                (run.fro_sq_sum / run.fro_count as Real).sqrt()
            )
        } else {
            String::new()
        };
        put(
            rec,
            &run.paths.events,
            &text(
                format!("run `{run_name}` {what} after {} steps{rmsd}", run.steps),
                level,
            ),
        )
    }
}

fn log_trail(rec: &RecordingStream, run: &RunState) -> Result<(), RecordError> {
    let strips: Vec<Vec<[f32; 2]>> = run.trails.iter().map(Trail::strip).collect();
    let colors: Vec<[u8; 3]> = (0..strips.len()).map(feature_color).collect();
    put(
        rec,
        &run.paths.trail,
        &rerun::LineStrips2D::new(strips)
            .with_radii([1.0f32])
            .with_colors(colors),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trail_stays_bounded_and_keeps_the_latest_point() {
        let mut t = Trail::default();
        for i in 0..5000 {
            t.push([i as f32, 0.0]);
            assert!(t.strip().len() <= TRAIL_MAX_POINTS, "at {i}");
        }
        let s = t.strip();
        assert_eq!(s.first(), Some(&[0.0, 0.0]));
        assert_eq!(s.last(), Some(&[4999.0, 0.0]));
        assert!(s.len() > TRAIL_MAX_POINTS / 2);
        assert!(s.windows(2).all(|w| w[0][0] < w[1][0]));
    }
}
