//! The [`Recorder`]: turns [`Telemetry`] into Rerun entities on the `step` and `sim_time`
//! timelines, following the recording layout of docs/ARCHITECTURE.md. Per-step data is buffered per entity and
//! sent in column chunks every [`FLUSH_EVERY_STEPS`] steps of a run at first while a viewer
//! watches live ([`FILE_FLUSH_EVERY_STEPS`] when only a file is written), up to
//! [`MAX_ROWS_PER_CHUNK`] in a long run (and when it ends); styling that does not change
//! (names, colours, radii) is logged once as static.
//!
//! Memory stays bounded in the length of a run: past [`BACKPRESSURE_AFTER_STEPS`] steps,
//! every send waits until the sinks have written what they hold, chunks grow so that the
//! file's index (an entry per chunk, kept until the file is closed) stays small, and the
//! image-plane trail is re-logged less often as its points thin out.

use super::blueprint;
use super::columns::{
    Points2DRows, Points3DRows, PoseRows, ScalarRows, Series, Strips3DRows, TensorRows,
};
use super::layout::{Layout, RESULTS_ENTITY};
use super::paths::{self, child, indexed, leaf, run_root};
use super::signals::{Components, Signal, SIGNALS, TWIST_NAMES};
use super::sinks::{open_stream, SinkOptions};
use super::style::{feature_color, run_color, shade, TRUE_FEATURE_GREY};
use super::RecordError;
use crate::camera::{Intrinsics, ObstacleShape};
use crate::math::{DMat, Iso3, Real, Vec2, Vec3};
use crate::telemetry::{EndReason, Moment, RunHeader, StepTelemetry, Telemetry};
use crate::vision::{CameraModel, GreyImage};
use rerun::{AsComponents, EntityPath, RecordingStream};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};

/// The far plane of the drawn frustum is pulled in to this distance, metres (the simulated
/// far plane, often several metres, would dwarf the scene).
pub const FRUSTUM_DRAW_FAR_M: Real = 0.6;
/// The image-plane trail is re-logged every this many steps (and at the end of a run), or
/// every quarter of its points' spacing once that is longer (long runs).
pub const TRAIL_EVERY_STEPS: u64 = 5;
/// At most this many points per feature in a logged trail.
pub const TRAIL_MAX_POINTS: usize = 200;
/// Buffered per-step rows of a run are sent every this many steps (and at its end) while a
/// viewer watches live, so that it sees a slow run (a controller of milliseconds a step)
/// move about every 100 steps...
pub const FLUSH_EVERY_STEPS: usize = 100;
/// ...or every this many when the recording only goes to a file: each send is a chunk per
/// entity, and encoding a chunk costs about the same whatever its rows (500 instead of 100
/// took a recorded 6 s `han2024_2dof` run from 317 chunks to 177: 17 % fewer instructions
/// for the whole `ibvs` process, 11 % for `arkf_kmpc`, an 11 % smaller file)...
pub const FILE_FLUSH_EVERY_STEPS: usize = 500;
/// ...or every tenth of the steps so far, up to this many rows per chunk (long runs).
pub const MAX_ROWS_PER_CHUNK: usize = 2000;
/// From this many steps of a run on, each send of its rows waits (up to
/// [`BACKPRESSURE_WAIT`]) until the sinks have written everything: the simulation cannot
/// outrun the file writer and queue the recording in memory.
pub const BACKPRESSURE_AFTER_STEPS: u64 = 10_000;
/// The longest a send waits for the sinks (a stalled live viewer must not stop the run).
pub const BACKPRESSURE_WAIT: std::time::Duration = std::time::Duration::from_secs(5);
/// JPEG quality of the rendered camera's frames in the recording (a 1024 × 1024 frame is
/// then about 100 kB; see docs/camera.md).
pub const FRAME_JPEG_QUALITY: u8 = 85;
/// Ĵ, J and Ĵ − J are logged as numbers (a markdown table) every this many steps.
pub const JACOBIAN_NUMBERS_EVERY_STEPS: u64 = 10;
/// Half size of the squares marking the desired pattern, as a fraction of the image's
/// larger side.
const DESIRED_HALF_SIZE: f32 = 0.012;
/// Distance of the drawn image plane from the camera centre in 3D, metres.
const IMAGE_PLANE_DISTANCE_M: f32 = 0.1;

/// Logs telemetry to a Rerun recording stream (a file, a viewer, or both). Runs are logged
/// either through [`Recorder::log`] (one thread) or through one [`RunLogger`] per run, each
/// in its own thread (the stream is shared; a comparison then records in parallel).
pub struct Recorder {
    rec: RecordingStream,
    notes: Vec<String>,
    save: Option<PathBuf>,
    live: Option<String>,
    shared: Arc<Shared>,
    /// Loggers of the runs seen by [`Recorder::log`].
    loggers: HashMap<String, RunLogger>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("save", &self.save)
            .field("live", &self.live)
            .field("runs", &self.loggers.len())
            .finish_non_exhaustive()
    }
}

/// What every logger of one recording shares.
#[derive(Default)]
struct Shared {
    /// Run names in colour order (blueprint order, then Begin order).
    color_order: Mutex<Vec<String>>,
    /// The static `/world` entities are logged by the first run that begins.
    world_logged: Mutex<bool>,
    /// Whether a viewer watches live (the rows are then sent more often).
    live: bool,
}

impl Shared {
    /// The fewest steps of rows per send: [`FLUSH_EVERY_STEPS`] live, else
    /// [`FILE_FLUSH_EVERY_STEPS`].
    fn flush_every_steps(&self) -> usize {
        if self.live {
            FLUSH_EVERY_STEPS
        } else {
            FILE_FLUSH_EVERY_STEPS
        }
    }

    fn color_index(&self, name: &str) -> usize {
        let mut order = self
            .color_order
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        match order.iter().position(|n| n == name) {
            Some(i) => i,
            None => {
                order.push(name.to_string());
                order.len() - 1
            }
        }
    }
}

/// Logs the telemetry of one run (one `Begin`, its steps, one `End`) into a shared
/// recording. Loggers of one [`Recorder`] may work in parallel threads; call
/// [`RunLogger::finish`] before [`Recorder::finish`].
pub struct RunLogger {
    rec: RecordingStream,
    shared: Arc<Shared>,
    run: Option<RunState>,
}

type Scalar = Series<ScalarRows>;

/// What the recorder keeps per run between messages.
struct RunState {
    color: [u8; 3],
    label: String,
    root: EntityPath,
    /// Frustum corners in the camera frame, far plane clipped to [`FRUSTUM_DRAW_FAR_M`].
    frustum_camera: [Vec3; 8],
    trails: Vec<Trail>,
    last_step: u64,
    last_time_secs: Real,
    steps: u64,
    pending_rows: usize,
    fro_sq_sum: Real,
    fro_count: u64,

    events: EntityPath,
    trail: EntityPath,
    /// The rendered camera's frame.
    frame: EntityPath,
    solver_status: EntityPath,
    arm_links: Series<Strips3DRows>,
    arm_joints: Series<Points3DRows>,
    camera: Series<PoseRows>,
    frustum: Series<Strips3DRows>,
    features: Series<Points2DRows>,
    features_true: Series<Points2DRows>,
    /// The series of each of [`SIGNALS`], created (and styled) when it first has values.
    signals: [Vec<Scalar>; SIGNALS.len()],
    /// The step's values of one signal (reused).
    values: Vec<Real>,
    /// Joints and target points (the series counts of per-joint and per-feature signals).
    dof: usize,
    points: usize,
    jacobian_estimated: Series<TensorRows>,
    jacobian_true: Series<TensorRows>,
    jacobian_error: Series<TensorRows>,
    jacobian_error_fro: Scalar,
    jacobian_rmsd: Scalar,
    jacobian_numbers: EntityPath,
    /// Created (and styled) when first seen.
    controller: Vec<(String, Scalar)>,
    /// Estimator internals under `jacobian/`, created when first seen.
    estimator: Vec<(String, Scalar)>,
}

impl RunState {
    fn new(h: &RunHeader, color: [u8; 3]) -> Self {
        let root = run_root(&h.run_name);
        let m = h.target_points_world.len();
        let frustum_camera = drawn_frustum(&h.frustum_corners_camera);
        Self {
            color,
            label: h.run_name.clone(),
            frustum_camera,
            trails: (0..m).map(|_| Trail::default()).collect(),
            last_step: 0,
            last_time_secs: 0.0,
            steps: 0,
            pending_rows: 0,
            fro_sq_sum: 0.0,
            fro_count: 0,
            events: &root / leaf::EVENTS,
            trail: &root / leaf::IMAGE_TRAIL,
            frame: &root / leaf::IMAGE_FRAME,
            solver_status: &root / leaf::SOLVER_STATUS,
            arm_links: Series::new(&root / leaf::ARM_LINKS),
            arm_joints: Series::new(&root / leaf::ARM_JOINTS),
            camera: Series::new(&root / leaf::CAMERA),
            frustum: Series::new(&root / leaf::FRUSTUM),
            features: Series::new(&root / leaf::IMAGE_FEATURES),
            features_true: Series::new(&root / leaf::IMAGE_FEATURES_TRUE),
            signals: std::array::from_fn(|_| Vec::new()),
            values: Vec::new(),
            dof: h.dof,
            points: m,
            jacobian_estimated: Series::new(&(&root / leaf::JACOBIAN) / "estimated"),
            jacobian_true: Series::new(&(&root / leaf::JACOBIAN) / "true"),
            jacobian_error: Series::new(&(&root / leaf::JACOBIAN) / "error"),
            jacobian_error_fro: Series::new(&root / leaf::JACOBIAN_ERROR_FRO),
            jacobian_rmsd: Series::new(&root / leaf::JACOBIAN_RMSD),
            jacobian_numbers: &root / leaf::JACOBIAN_NUMBERS,
            controller: Vec::new(),
            estimator: Vec::new(),
            root,
        }
    }

    /// What a disturbance changed of the drawn truth at this step: the target points, the
    /// camera's projection and its frustum.
    fn push_world_changes(
        &mut self,
        rec: &RecordingStream,
        d: &StepTelemetry,
    ) -> Result<(), RecordError> {
        if d.target_points_world.is_none() && d.true_camera.is_none() {
            return Ok(());
        }
        rec.set_time_sequence("step", d.step as i64);
        rec.set_duration_secs("sim_time", d.sim_time_secs);
        if let Some(points) = &d.target_points_world {
            put(rec, &paths::world_target(), &target_points(points))?;
        }
        if let Some(camera) = &d.true_camera {
            put(
                rec,
                self.camera.path(),
                &pinhole_projection(&camera.intrinsics),
            )?;
            self.frustum_camera = drawn_frustum(&camera.frustum_corners_camera);
        }
        Ok(())
    }

    /// The arm, the camera and its frustum in 3D.
    fn push_3d(&mut self, d: &StepTelemetry) {
        let (step, t) = (d.step, d.sim_time_secs);
        let frames: Vec<[f32; 3]> = d
            .frames_world
            .iter()
            .map(|f| v3(&f.translation.vector))
            .collect();
        self.arm_joints.row(step, t).push(&frames);
        self.arm_links.row(step, t).push([frames]);
        let cam = &d.world_from_camera;
        self.camera
            .row(step, t)
            .push(v3(&cam.translation.vector), quat_xyzw(cam));
        let c: Vec<[f32; 3]> = self
            .frustum_camera
            .iter()
            .map(|p| v3(&cam.transform_point(&(*p).into()).coords))
            .collect();
        self.frustum.row(step, t).push(
            [
                vec![c[0], c[1], c[2], c[3], c[0]],
                vec![c[4], c[5], c[6], c[7], c[4]],
            ]
            .into_iter()
            .chain((0..4).map(|i| vec![c[i], c[i + 4]])),
        );
    }

    /// The image plane: the rendered camera's frame, measured and true features, and the
    /// trail.
    fn push_image(&mut self, rec: &RecordingStream, d: &StepTelemetry) -> Result<(), RecordError> {
        let (step, t) = (d.step, d.sim_time_secs);
        if let Some(image) = &d.camera_image {
            rec.set_time_sequence("step", step as i64);
            rec.set_duration_secs("sim_time", t);
            put(rec, &self.frame, &jpeg(image)?)?;
        }
        self.features.row(step, t).push(
            d.features_measured_px
                .iter()
                .enumerate()
                .filter_map(|(i, px)| px.map(|px| (v2(&px), Some(feature_color(i))))),
        );
        self.features_true
            .row(step, t)
            .push(d.features_true_px.iter().flatten().map(|px| (v2(px), None)));
        for (trail, px) in self.trails.iter_mut().zip(&d.features_true_px) {
            if let Some(px) = px {
                trail.push(v2(px));
            }
        }
        if step.is_multiple_of(trail_period(&self.trails)) {
            rec.set_time_sequence("step", step as i64);
            rec.set_duration_secs("sim_time", t);
            log_trail(rec, self)?;
        }

        Ok(())
    }

    /// Every per-step scalar signal of [`SIGNALS`]; a signal's series are created and
    /// styled the first time it has values.
    fn push_signals(
        &mut self,
        rec: &RecordingStream,
        d: &StepTelemetry,
    ) -> Result<(), RecordError> {
        let (step, t) = (d.step, d.sim_time_secs);
        for (signal, series) in SIGNALS.iter().zip(&mut self.signals) {
            self.values.clear();
            (signal.values)(d, &mut self.values);
            if self.values.is_empty() {
                continue;
            }
            if series.is_empty() {
                *series = signal_series(
                    rec,
                    signal,
                    &self.root,
                    &self.label,
                    self.color,
                    self.dof,
                    self.points,
                )?;
            }
            for (s, v) in series.iter_mut().zip(&self.values) {
                s.push(step, t, *v);
            }
        }
        Ok(())
    }

    /// Ĵ, J, Ĵ − J, its norm and running RMSD, and now and then the numbers.
    fn push_jacobians(
        &mut self,
        rec: &RecordingStream,
        d: &StepTelemetry,
    ) -> Result<(), RecordError> {
        let (step, t) = (d.step, d.sim_time_secs);
        if let Some(j) = &d.jacobian_used {
            self.jacobian_estimated.row(step, t).push(tensor(j));
        }
        if let Some(j) = &d.jacobian_true {
            self.jacobian_true.row(step, t).push(tensor(j));
        }
        if let (Some(used), Some(truth)) = (&d.jacobian_used, &d.jacobian_true) {
            if used.shape() == truth.shape() {
                let error = used - truth;
                let fro = error.norm();
                self.jacobian_error.row(step, t).push(tensor(&error));
                if step.is_multiple_of(JACOBIAN_NUMBERS_EVERY_STEPS) {
                    rec.set_time_sequence("step", step as i64);
                    rec.set_duration_secs("sim_time", t);
                    put(
                        rec,
                        &self.jacobian_numbers,
                        &rerun::TextDocument::from_markdown(jacobian_markdown(
                            step, t, used, truth, &error,
                        )),
                    )?;
                }
                self.jacobian_error_fro.push(step, t, fro);
                if fro.is_finite() {
                    self.fro_sq_sum += fro * fro;
                    self.fro_count += 1;
                    let rmsd = (self.fro_sq_sum / self.fro_count as Real).sqrt();
                    self.jacobian_rmsd.push(step, t, rmsd);
                }
            }
        }

        Ok(())
    }

    /// Controller and estimator internals (named scalars) and the solver's status.
    fn push_internals(
        &mut self,
        rec: &RecordingStream,
        d: &StepTelemetry,
    ) -> Result<(), RecordError> {
        let (step, t) = (d.step, d.sim_time_secs);
        let base = &self.root / leaf::CONTROLLER;
        log_named(
            rec,
            &mut self.controller,
            &base,
            &self.label,
            self.color,
            &d.controller_scalars,
            step,
            t,
        )?;
        let base = &self.root / leaf::JACOBIAN;
        log_named(
            rec,
            &mut self.estimator,
            &base,
            &self.label,
            self.color,
            &d.estimator_scalars,
            step,
            t,
        )?;
        if let Some(stats) = &d.solver {
            let level = if stats.status.eq_ignore_ascii_case("solved") {
                rerun::TextLogLevel::INFO
            } else {
                rerun::TextLogLevel::WARN
            };
            rec.set_time_sequence("step", step as i64);
            rec.set_duration_secs("sim_time", t);
            put(
                rec,
                &self.solver_status,
                &text(stats.status.as_str(), level),
            )?;
        }
        Ok(())
    }

    /// The step's events.
    fn push_events(&mut self, rec: &RecordingStream, d: &StepTelemetry) -> Result<(), RecordError> {
        let (step, t) = (d.step, d.sim_time_secs);
        if !d.events.is_empty() {
            rec.set_time_sequence("step", step as i64);
            rec.set_duration_secs("sim_time", t);
            for e in &d.events {
                // The run's name leads: the viewer's entity-path column is narrow.
                let message = format!("{}: {}", self.label, e.message);
                put(rec, &self.events, &text(message, e.kind.level()))?;
            }
        }

        Ok(())
    }

    /// Sends every buffered row.
    fn flush(&mut self, rec: &RecordingStream) -> Result<(), RecordError> {
        self.pending_rows = 0;
        self.arm_links.flush(rec)?;
        self.arm_joints.flush(rec)?;
        self.camera.flush(rec)?;
        self.frustum.flush(rec)?;
        self.features.flush(rec)?;
        self.features_true.flush(rec)?;
        self.jacobian_estimated.flush(rec)?;
        self.jacobian_true.flush(rec)?;
        self.jacobian_error.flush(rec)?;
        let scalars = self
            .signals
            .iter_mut()
            .flatten()
            .chain(self.controller.iter_mut().map(|(_, s)| s))
            .chain(self.estimator.iter_mut().map(|(_, s)| s))
            .chain([&mut self.jacobian_error_fro, &mut self.jacobian_rmsd]);
        for s in scalars {
            s.flush(rec)?;
        }
        Ok(())
    }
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
        if self.seen.is_multiple_of(self.stride) {
            if self.kept.len() + 1 >= TRAIL_MAX_POINTS {
                let mut i = 0;
                self.kept.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride *= 2;
            }
            if self.seen.is_multiple_of(self.stride) {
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
fn tensor(m: &DMat) -> rerun::TensorData {
    let (rows, cols) = m.shape();
    let mut data = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            data.push(m[(r, c)]);
        }
    }
    rerun::TensorData::new(
        vec![rows as u64, cols as u64],
        rerun::TensorBuffer::F64(data.into()),
    )
}

fn put<A: AsComponents + ?Sized>(
    rec: &RecordingStream,
    path: &EntityPath,
    what: &A,
) -> Result<(), RecordError> {
    rec.log(path.clone(), what)
        .map_err(|reason| RecordError::Log {
            entity: path.to_string(),
            reason,
        })
}

fn put_static<A: AsComponents + ?Sized>(
    rec: &RecordingStream,
    path: &EntityPath,
    what: &A,
) -> Result<(), RecordError> {
    rec.log_static(path.clone(), what)
        .map_err(|reason| RecordError::Log {
            entity: path.to_string(),
            reason,
        })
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

/// A grey frame as a JPEG image (quality [`FRAME_JPEG_QUALITY`]).
fn jpeg(image: &GreyImage) -> Result<rerun::EncodedImage, RecordError> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, FRAME_JPEG_QUALITY)
        .encode(
            &image.data,
            image.width,
            image.height,
            image::ExtendedColorType::L8,
        )
        .map_err(|e| RecordError::Encode(e.to_string()))?;
    Ok(rerun::EncodedImage::from_file_contents(bytes).with_media_type(rerun::MediaType::JPEG))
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
            shared: Arc::new(Shared {
                live: opened.live.is_some(),
                ..Shared::default()
            }),
            live: opened.live,
            loggers: HashMap::new(),
        })
    }

    /// Notes for the user about how the sinks were set up (e.g. a viewer that could not be
    /// reached while saving to a file).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Sends `layout` into the recording, so it is saved in the `.rrd` and applied by the
    /// viewer. Fixes the run colours in the layout's order.
    pub fn send_blueprint(&mut self, layout: &Layout) -> Result<(), RecordError> {
        for name in &layout.runs {
            self.shared.color_index(name);
        }
        blueprint::send(layout, &self.rec)
    }

    /// Logs the moments that matter in a run (first feature loss, first saturation, the
    /// estimator diverging, solver failures, the settle time, ...) as leveled text at
    /// `/runs/<run>/moments`, each at its own step, so a click on one goes there.
    pub fn log_moments(&mut self, run_name: &str, moments: &[Moment]) -> Result<(), RecordError> {
        let path = &run_root(run_name) / leaf::MOMENTS;
        for m in moments {
            self.rec.set_time_sequence("step", m.step as i64);
            self.rec.set_duration_secs("sim_time", m.time_secs);
            put(
                &self.rec,
                &path,
                &text(format!("{run_name}: {}", m.text), m.level.as_str()),
            )?;
        }
        Ok(())
    }

    /// Logs an experiment's report as the static text document `/results`.
    pub fn log_results(&mut self, report: &str) -> Result<(), RecordError> {
        put_static(
            &self.rec,
            &EntityPath::from(RESULTS_ENTITY),
            &rerun::TextDocument::from_markdown(format!("```text\n{}\n```", report.trim_end())),
        )
    }

    /// Logs a whole scalar series at `entity` (value k at step k and time k·`dt_secs`),
    /// named `label` and drawn in `color`: for experiments whose curves are not simulation
    /// runs (e.g. a model's prediction against the truth).
    pub fn log_series(
        &mut self,
        entity: &str,
        label: &str,
        color: [u8; 3],
        dt_secs: Real,
        values: &[Real],
    ) -> Result<(), RecordError> {
        let mut series: Scalar = Series::new(EntityPath::from(entity));
        style(&self.rec, series.path(), label.to_string(), color)?;
        for (k, v) in values.iter().enumerate() {
            series.push(k as u64, k as Real * dt_secs, *v);
        }
        series.flush(&self.rec)
    }

    /// A logger for one run of this recording, to be used in its own thread.
    pub fn run_logger(&self) -> RunLogger {
        RunLogger {
            rec: self.rec.clone(),
            shared: Arc::clone(&self.shared),
            run: None,
        }
    }

    /// Logs one telemetry message of any run, in this thread.
    pub fn log(&mut self, msg: &Telemetry) -> Result<(), RecordError> {
        let name = match msg {
            Telemetry::Begin(header) => &header.run_name,
            Telemetry::Step { run_name, .. } | Telemetry::End { run_name, .. } => run_name,
        };
        if !self.loggers.contains_key(name) {
            if !matches!(msg, Telemetry::Begin(_)) {
                return Err(RecordError::UnknownRun(name.clone()));
            }
            let logger = self.run_logger();
            self.loggers.insert(name.clone(), logger);
        }
        self.loggers.get_mut(name).expect("inserted above").log(msg)
    }

    /// Sends what is still buffered, flushes and closes every sink; the file is complete
    /// when this returns. A live viewer that went away while a file is being saved is
    /// reported in the returned notes, not as an error.
    pub fn finish(mut self) -> Result<Vec<String>, RecordError> {
        let mut buffered = Ok(());
        for (_, logger) in self.loggers.drain() {
            if let Err(e) = logger.finish() {
                buffered = buffered.and(Err(e));
            }
        }
        let Recorder {
            rec, save, live, ..
        } = self;
        let flushed = rec.flush_blocking();
        // Dropping the last handle closes the sinks; the file sink writes its footer here.
        drop(rec);
        buffered?;
        match (flushed, save, live) {
            (Ok(()), _, _) => Ok(Vec::new()),
            (Err(e), Some(path), Some(url)) => Ok(vec![format!(
                "the live viewer at {url} did not receive everything ({e}); the recording file {} is complete",
                path.display()
            )]),
            (Err(e), Some(_), None) => Err(RecordError::Flush(e.to_string())),
            (Err(e), None, _) => Err(RecordError::LiveFlush(e.to_string())),
        }
    }
}

impl RunLogger {
    /// Logs one message of this logger's run (a `Begin` starts it; a second `Begin` starts
    /// it over).
    pub fn log(&mut self, msg: &Telemetry) -> Result<(), RecordError> {
        match msg {
            Telemetry::Begin(header) => self.begin(header),
            Telemetry::Step { run_name, data } => self.step(run_name, data),
            Telemetry::End { run_name, reason } => self.end(run_name, *reason),
        }
    }

    /// Sends what is still buffered.
    pub fn finish(mut self) -> Result<(), RecordError> {
        match self.run.as_mut() {
            Some(run) => run.flush(&self.rec),
            None => Ok(()),
        }
    }

    /// Logs the static `/world` entities unless another run already did.
    fn log_world(&self, h: &RunHeader) -> Result<(), RecordError> {
        let mut logged = self
            .shared
            .world_logged
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if *logged {
            return Ok(());
        }
        let rec = &self.rec;
        // On the timeline (from step 0), so that a disturbance that moves the target can
        // move it in the recording too.
        rec.set_time_sequence("step", 0);
        rec.set_duration_secs("sim_time", 0.0);
        put(
            rec,
            &paths::world_target(),
            &target_points(&h.target_points_world),
        )?;
        let obstacle_color = [200u8, 90, 60, 140];
        for o in &h.obstacles {
            let path = paths::world_obstacle(&o.name);
            let t = v3(&o.world_from_obstacle.translation.vector);
            let q = rerun::Quaternion::from_xyzw(quat_xyzw(&o.world_from_obstacle));
            match &o.shape {
                ObstacleShape::Cuboid { half_extents_m } => put_static(
                    rec,
                    &path,
                    &rerun::Boxes3D::from_centers_and_half_sizes([t], [v3(half_extents_m)])
                        .with_quaternions([q])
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
                    let start =
                        o.world_from_obstacle * nalgebra::Point3::new(0.0, 0.0, -half_height_m);
                    put_static(
                        rec,
                        &path,
                        &rerun::Capsules3D::from_lengths_and_radii(
                            [2.0 * *half_height_m as f32],
                            [*radius_m as f32],
                        )
                        .with_translations([v3(&start.coords)])
                        .with_quaternions([q])
                        .with_colors([obstacle_color])
                        .with_labels([o.name.clone()]),
                    )?
                }
            }
        }
        *logged = true;
        Ok(())
    }

    fn begin(&mut self, h: &RunHeader) -> Result<(), RecordError> {
        self.log_world(h)?;
        let color = run_color(self.shared.color_index(&h.run_name));
        if let Some(mut old) = self.run.take() {
            old.flush(&self.rec)?;
        }
        let run = RunState::new(h, color);
        let rec = &self.rec;
        log_image_plane_styles(rec, &run, h)?;
        log_3d_styles(rec, &run, h)?;
        style_run_series(rec, &run, h)?;
        log_run_started(rec, &run, h)?;
        self.run = Some(run);
        Ok(())
    }

    fn step(&mut self, run_name: &str, d: &StepTelemetry) -> Result<(), RecordError> {
        let run = match self.run.as_mut() {
            Some(run) if run.label == run_name => run,
            _ => return Err(RecordError::UnknownRun(run_name.to_string())),
        };
        let rec = &self.rec;
        let (step, t) = (d.step, d.sim_time_secs);
        run.last_step = step;
        run.last_time_secs = t;
        run.steps += 1;

        run.push_world_changes(rec, d)?;
        run.push_3d(d);
        run.push_image(rec, d)?;
        run.push_signals(rec, d)?;
        run.push_jacobians(rec, d)?;
        run.push_internals(rec, d)?;
        run.push_events(rec, d)?;
        run.pending_rows += 1;
        if run.pending_rows >= rows_per_chunk(d.step, self.shared.flush_every_steps()) {
            run.flush(rec)?;
            if d.step >= BACKPRESSURE_AFTER_STEPS {
                // Errors and timeouts surface when the recording is finished.
                let _ = rec.flush_with_timeout(BACKPRESSURE_WAIT);
            }
        }
        Ok(())
    }

    fn end(&mut self, run_name: &str, reason: EndReason) -> Result<(), RecordError> {
        let run = match self.run.as_mut() {
            Some(run) if run.label == run_name => run,
            _ => return Err(RecordError::UnknownRun(run_name.to_string())),
        };
        let rec = &self.rec;
        run.flush(rec)?;
        rec.set_time_sequence("step", run.last_step as i64);
        rec.set_duration_secs("sim_time", run.last_time_secs);
        log_trail(rec, run)?;
        let (what, level) = match reason {
            EndReason::Completed => ("completed", rerun::TextLogLevel::INFO),
            EndReason::Interrupted => ("interrupted", rerun::TextLogLevel::WARN),
            EndReason::NonFinite => ("stopped on a non-finite value", rerun::TextLogLevel::ERROR),
            EndReason::ControllerEnded => (
                "stopped: the controller could not go on",
                rerun::TextLogLevel::ERROR,
            ),
            EndReason::ControllerUnresponsive => (
                "stopped: the controller stopped answering",
                rerun::TextLogLevel::ERROR,
            ),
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
            &run.events,
            &text(
                format!("run `{run_name}` {what} after {} steps{rmsd}", run.steps),
                level,
            ),
        )
    }
}

/// Buffers named scalars under `base/<name>`, creating and styling a series the first time
/// a name appears.
#[allow(clippy::too_many_arguments)]
fn log_named(
    rec: &RecordingStream,
    series: &mut Vec<(String, Scalar)>,
    base: &EntityPath,
    label: &str,
    color: [u8; 3],
    values: &[(String, Real)],
    step: u64,
    t: Real,
) -> Result<(), RecordError> {
    for (name, v) in values {
        let i = match series.iter().position(|(n, _)| n == name) {
            Some(i) => i,
            None => {
                let s = Series::new(child(base, name));
                let k = series.len();
                style(
                    rec,
                    s.path(),
                    format!("{label} {name}"),
                    shade(color, k % 4, 4),
                )?;
                series.push((name.clone(), s));
                k
            }
        };
        series[i].1.push(step, t, *v);
    }
    Ok(())
}

/// Ĵ, J and Ĵ − J of one step as markdown tables (rows `u0 v0 u1 …`, columns the twist
/// components when there are six).
fn jacobian_markdown(step: u64, t: Real, used: &DMat, truth: &DMat, error: &DMat) -> String {
    use std::fmt::Write as _;
    let cols = used.ncols();
    let header: Vec<String> = if cols == TWIST_NAMES.len() {
        TWIST_NAMES.iter().map(|(n, _)| n.to_string()).collect()
    } else {
        (0..cols).map(|c| format!("c{c}")).collect()
    };
    let mut out = format!(
        "**step {step}, t = {t:.2} s** (updated every {JACOBIAN_NUMBERS_EVERY_STEPS} steps)  \n‖Ĵ − J‖_F = {:.4}\n",
        error.norm()
    );
    for (title, m) in [("Ĵ (used)", used), ("J (true)", truth), ("Ĵ − J", error)] {
        let _ = write!(
            out,
            "\n**{title}**\n\n| row | {} |\n|---|",
            header.join(" | ")
        );
        out.push_str(&"---:|".repeat(cols));
        out.push('\n');
        for r in 0..m.nrows() {
            let axis = if r % 2 == 0 { 'u' } else { 'v' };
            let _ = write!(out, "| {axis}{} |", r / 2);
            for c in 0..cols {
                let _ = write!(out, " {:.1} |", m[(r, c)]);
            }
            out.push('\n');
        }
    }
    out
}

/// Logs the trails of every feature (the timeline must already be set).
/// The image plane of a run: desired pattern, border, and the look of its per-step entities.
fn log_image_plane_styles(
    rec: &RecordingStream,
    run: &RunState,
    h: &RunHeader,
) -> Result<(), RecordError> {
    let color = run.color;
    let m = h.target_points_world.len();
    // Image plane: desired pattern (open squares), border, and the look of the per-step
    // entities. Radii in UI points keep the markers the same size on screen whatever the
    // panel's zoom; the squares are in pixels, a fixed fraction of the image.
    // With the rendered camera, smaller markers leave the dots of the frame visible around
    // them (a 13 px dot is about 5 screen px in a fitted 1024 px view).
    let (measured_radius, true_radius) = match h.camera_model {
        CameraModel::Points => (5.0, 2.0),
        CameraModel::Rendered => (2.5, 1.2),
    };
    let ui = rerun::components::Radius::new_ui_points;
    let half_px = DESIRED_HALF_SIZE * h.width_px.max(h.height_px) as f32;
    put_static(
        rec,
        &(&run.root / leaf::IMAGE_DESIRED),
        &rerun::Boxes2D::from_centers_and_half_sizes(
            h.desired_px.iter().map(v2),
            h.desired_px.iter().map(|_| [half_px, half_px]),
        )
        .with_radii([ui(1.2)])
        .with_colors((0..h.desired_px.len()).map(feature_color))
        .with_labels((0..h.desired_px.len()).map(|i| format!("{i}*")))
        .with_draw_order(10.0),
    )?;
    put_static(
        rec,
        &(&run.root / leaf::IMAGE_BORDER),
        &rerun::Boxes2D::from_mins_and_sizes(
            [[0.0f32, 0.0]],
            [[h.width_px as f32, h.height_px as f32]],
        )
        .with_radii([ui(1.0)])
        .with_colors([color]),
    )?;
    put_static(
        rec,
        run.features.path(),
        &rerun::Points2D::update_fields()
            .with_radii([ui(measured_radius)])
            .with_draw_order(30.0),
    )?;
    put_static(
        rec,
        run.features_true.path(),
        &rerun::Points2D::update_fields()
            .with_radii([ui(true_radius)])
            .with_colors([TRUE_FEATURE_GREY])
            .with_draw_order(31.0),
    )?;
    put_static(
        rec,
        &run.trail,
        &rerun::LineStrips2D::update_fields()
            .with_radii([ui(1.2)])
            .with_colors((0..m).map(feature_color))
            .with_draw_order(20.0),
    )?;
    Ok(())
}

/// The true target points in the world, numbered and coloured per feature.
fn target_points(points: &[Vec3]) -> rerun::Points3D {
    let labels: Vec<String> = (0..points.len()).map(|i| i.to_string()).collect();
    let colors: Vec<[u8; 3]> = (0..points.len()).map(feature_color).collect();
    rerun::Points3D::new(points.iter().map(v3))
        .with_radii([0.006f32])
        .with_colors(colors)
        .with_labels(labels)
}

/// The pinhole's projection for the true intrinsics `k` (on the timeline: a zoom changes it).
fn pinhole_projection(k: &Intrinsics) -> rerun::Pinhole {
    rerun::Pinhole::update_fields().with_image_from_camera(
        rerun::components::PinholeProjection::from_focal_length_and_principal_point(
            [k.fx_px as f32, k.fy_px as f32],
            [k.cx_px as f32, k.cy_px as f32],
        ),
    )
}

/// The drawn frustum's corners: the far plane pulled in to [`FRUSTUM_DRAW_FAR_M`].
fn drawn_frustum(corners_camera: &[Vec3; 8]) -> [Vec3; 8] {
    let mut drawn = *corners_camera;
    for c in drawn.iter_mut().skip(4) {
        if c.z > FRUSTUM_DRAW_FAR_M {
            *c *= FRUSTUM_DRAW_FAR_M / c.z;
        }
    }
    drawn
}

/// The 3D entities of a run: the camera with the true intrinsics (its projection on the
/// timeline from step 0), the arm, the frustum.
fn log_3d_styles(rec: &RecordingStream, run: &RunState, h: &RunHeader) -> Result<(), RecordError> {
    let color = run.color;
    put_static(
        rec,
        run.camera.path(),
        &rerun::Pinhole::update_fields()
            .with_resolution([h.width_px as f32, h.height_px as f32])
            .with_image_plane_distance(IMAGE_PLANE_DISTANCE_M),
    )?;
    rec.set_time_sequence("step", 0);
    rec.set_duration_secs("sim_time", 0.0);
    put(
        rec,
        run.camera.path(),
        &pinhole_projection(&h.true_intrinsics),
    )?;
    put_static(
        rec,
        run.arm_links.path(),
        &rerun::LineStrips3D::update_fields()
            .with_radii([0.006f32])
            .with_colors([color]),
    )?;
    put_static(
        rec,
        run.arm_joints.path(),
        &rerun::Points3D::update_fields()
            .with_radii([0.012f32])
            .with_colors([color]),
    )?;
    put_static(
        rec,
        run.frustum.path(),
        &rerun::LineStrips3D::update_fields()
            .with_radii([0.002f32])
            .with_colors([color]),
    )?;
    Ok(())
}

/// The series of a run: one colour per run, shades for the components of a vector.
fn style_run_series(
    rec: &RecordingStream,
    run: &RunState,
    h: &RunHeader,
) -> Result<(), RecordError> {
    let (color, name) = (run.color, &h.run_name);
    style(
        rec,
        run.jacobian_error_fro.path(),
        format!("{name} ‖Ĵ−J‖_F"),
        color,
    )?;
    style(
        rec,
        run.jacobian_rmsd.path(),
        format!("{name} RMSD ‖Ĵ−J‖_F"),
        shade(color, 1, 2),
    )?;
    Ok(())
}

/// The series of one signal of a run, styled: one colour per run, shades of it for the
/// components of a vector.
fn signal_series(
    rec: &RecordingStream,
    signal: &Signal,
    root: &EntityPath,
    run_name: &str,
    color: [u8; 3],
    dof: usize,
    points: usize,
) -> Result<Vec<Scalar>, RecordError> {
    let base = root / signal.leaf;
    let named: Vec<(EntityPath, String, [u8; 3])> = match signal.components {
        Components::One(label) => vec![(base, label.to_string(), color)],
        Components::PerJoint(label) | Components::PerFeature(label) => {
            let n = if matches!(signal.components, Components::PerJoint(_)) {
                dof
            } else {
                points
            };
            indexed(&base, n)
                .into_iter()
                .enumerate()
                .map(|(i, path)| {
                    (
                        path,
                        label.replace("{i}", &i.to_string()),
                        shade(color, i, n),
                    )
                })
                .collect()
        }
        Components::Named(names) => names
            .iter()
            .enumerate()
            .map(|(i, (name, label))| {
                (
                    child(&base, name),
                    label.to_string(),
                    shade(color, i, names.len()),
                )
            })
            .collect(),
    };
    named
        .into_iter()
        .map(|(path, label, color)| {
            let series = Series::new(path);
            style(rec, series.path(), format!("{run_name} {label}"), color)?;
            Ok(series)
        })
        .collect()
}

/// The run's first event: what runs where.
fn log_run_started(
    rec: &RecordingStream,
    run: &RunState,
    h: &RunHeader,
) -> Result<(), RecordError> {
    let name = &h.run_name;
    rec.set_time_sequence("step", 0);
    rec.set_duration_secs("sim_time", 0.0);
    put(
        rec,
        &run.events,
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
    Ok(())
}

/// Rows per chunk at `step` of a run: `fewest`, growing with the run to
/// [`MAX_ROWS_PER_CHUNK`].
fn rows_per_chunk(step: u64, fewest: usize) -> usize {
    usize::try_from(step / 10)
        .unwrap_or(usize::MAX)
        .clamp(fewest, MAX_ROWS_PER_CHUNK)
}

/// How often the trail is re-logged: [`TRAIL_EVERY_STEPS`], or a quarter of the spacing of
/// its kept points once that is longer (the kept points change only that often).
fn trail_period(trails: &[Trail]) -> u64 {
    let stride = trails.iter().map(|t| t.stride).max().unwrap_or(1);
    (stride / 4).max(TRAIL_EVERY_STEPS)
}

fn log_trail(rec: &RecordingStream, run: &RunState) -> Result<(), RecordError> {
    put(
        rec,
        &run.trail,
        &rerun::LineStrips2D::new(run.trails.iter().map(Trail::strip)),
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
