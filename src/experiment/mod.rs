//! Experiments: every command that runs simulations, in one shape.
//!
//! Each module has a settings struct (public fields, documented defaults, `Default`), a
//! `run(&Context, &Settings) -> Result<Outcome, ExperimentError>` and an outcome type that
//! implements [`Outcome`]: it serialises to the results JSON ([`Outcome::results`]) and
//! renders its terminal table ([`Outcome::render`]). The command line only maps arguments
//! to settings; tests call the same functions at small sizes.
//!
//! - [`compare`]: `run` and `compare` (one or several controllers on a scene, side by side),
//! - [`jacobian_rmsd`]: Han 2024 Fig. 5, [`koopman_rmsd`]: Table 2, [`table3`], [`table4`],
//! - [`he2022`]: He 2022 Figs. 8, 10–12, [`wang`]: Wang et al. §4,
//! - [`noise`]: convergence against pixel noise, per scene, controller and σ,
//! - [`disturbance`]: recovery from a disturbance, per scene, controller and magnitude,
//! - [`tp_vertices`]: the TP model of Wang et al. (vertex counts, reconstruction),
//! - [`detector`]: the rendered camera's dot detector against the truth, on static frames.

/// Implements the [`Outcome`] methods that read a field, inside an `impl Outcome for …`
/// block: `meta` gives [`Outcome::meta`] and [`Outcome::meta_mut`] from a field `meta`
/// ([`Meta`]); `partial` adds [`Outcome::partial`] from a field `partial`
/// (`Option<`[`shard::Partial`]`<…>>`).
macro_rules! outcome_fields {
    (meta) => {
        fn meta(&self) -> &$crate::experiment::Meta {
            &self.meta
        }

        fn meta_mut(&mut self) -> &mut $crate::experiment::Meta {
            &mut self.meta
        }
    };
    (meta, partial) => {
        outcome_fields!(meta);

        fn partial(&self) -> Option<&dyn $crate::experiment::shard::PartialDocument> {
            self.partial
                .as_ref()
                .map(|p| p as &dyn $crate::experiment::shard::PartialDocument)
        }
    };
}

pub mod compare;
pub mod detector;
pub mod diagnose;
pub mod disturbance;
pub mod he2022;
pub mod jacobian_rmsd;
pub mod koopman_rmsd;
pub mod noise;
pub mod shard;
pub mod table3;
pub mod table4;
pub mod tp_vertices;
pub mod wang;

use crate::camera::PixelNoise;
use crate::control::ControlError;
use crate::record::{RecordError, Recorder, SinkOptions};
use crate::report::Results;
use crate::scene::{Disturbance, Scene, SceneError};
use crate::vision::{CameraModel, RenderedCamera};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// What every experiment gets from its caller besides its settings.
#[derive(Debug, Clone, Copy)]
pub struct Context<'a> {
    /// Set (by Ctrl-C) to stop early: runs end at the next step, batches start no new run;
    /// the outcome holds what was done and says it was interrupted.
    pub stop: &'a AtomicBool,
    /// Show progress bars on stderr.
    pub progress: bool,
    /// Where the recording goes; `None`: nothing is recorded (experiments that write several
    /// recordings derive one file per part from `save`).
    pub recording: Option<&'a SinkOptions>,
    /// Pixel noise of every run, replacing each scene's `camera.noise` (CLI `--pixel-noise`,
    /// `--pixel-noise-uniform`); `None`: each scene's own.
    pub pixel_noise: Option<PixelNoise>,
    /// The camera model of every run, replacing each scene's `camera.model` (CLI
    /// `--camera`); `None`: each scene's own.
    pub camera_model: Option<CameraModel>,
    /// Disturbances added to every scene (CLI `--disturb`, an experiment's own), after the
    /// scene's `[[disturbances]]`; empty: none added.
    pub disturbances: &'a [Disturbance],
}

impl<'a> Context<'a> {
    /// A context without progress bars or recording.
    pub fn quiet(stop: &'a AtomicBool) -> Self {
        Self {
            stop,
            progress: false,
            recording: None,
            pixel_noise: None,
            camera_model: None,
            disturbances: &[],
        }
    }

    /// `scene` with this context's overrides applied (the pixel noise, the camera model, the
    /// added disturbances); a rendered camera on an image too large to render, or a
    /// disturbance that does not fit the scene, is an error.
    pub fn scene(&self, scene: &Scene) -> Result<Scene, ExperimentError> {
        let mut scene = scene.clone();
        scene.add_disturbances(self.disturbances)?;
        if let Some(noise) = self.pixel_noise {
            scene.camera.noise = noise;
        }
        if let Some(model) = self.camera_model {
            scene.camera.model = model;
            if model == CameraModel::Rendered {
                let sensor = &scene.camera.sensor;
                RenderedCamera::check_frame_size(sensor.width_px, sensor.height_px).map_err(
                    |e| {
                        ExperimentError::Invalid(format!(
                            "--camera rendered on `{}`: {e}",
                            scene.name
                        ))
                    },
                )?;
            }
        }
        Ok(scene)
    }

    /// Loads a scene (path or bundled name) and applies this context's overrides.
    pub fn load_scene(&self, name: &str) -> Result<Scene, ExperimentError> {
        self.scene(&crate::scene::load(name)?)
    }

    /// The notes an outcome carries when the pixel noise or the camera was overridden.
    pub fn override_notes(&self) -> Vec<String> {
        let noise = self.pixel_noise.map(|n| {
            format!(
                "pixel noise {} in every run (replacing the scenes' own)",
                n.label()
            )
        });
        let camera = self.camera_model.map(|m| {
            format!(
                "camera `{}` in every run (replacing the scenes' own)",
                m.as_str()
            )
        });
        let disturbances = self.disturbances.iter().map(|d| {
            format!(
                "disturbance added to every run: {} (the controllers are not told)",
                d.label()
            )
        });
        noise
            .into_iter()
            .chain(camera)
            .chain(disturbances)
            .collect()
    }

    /// True once a stop was requested.
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Opens the recording (titled `name`) when a sink is given; with `save_as`, the file
    /// sink writes there instead of to `recording.save`. Sink notes go to `meta`.
    pub fn open_recorder(
        &self,
        name: &str,
        save_as: Option<PathBuf>,
        meta: &mut Meta,
    ) -> Result<Option<Recorder>, ExperimentError> {
        let Some(sinks) = self.recording else {
            return Ok(None);
        };
        let mut sinks = sinks.clone();
        if save_as.is_some() {
            sinks.save = save_as;
        }
        if sinks.save.is_none() && !sinks.spawn && sinks.connect.is_none() {
            return Ok(None);
        }
        if let Some(path) = &sinks.save {
            check_writable(path)?;
        }
        let recorder = Recorder::open("servoscope", name, &sinks)?;
        meta.notes.extend(recorder.notes().iter().cloned());
        if let Some(path) = &sinks.save {
            meta.recordings.push(path.clone());
        }
        Ok(Some(recorder))
    }

    /// `X.rrd` → `X-<part>.rrd` for experiments that write one recording per part.
    pub fn part_file(&self, part: &str) -> Option<PathBuf> {
        let path = self.recording?.save.as_ref()?;
        let stem = path
            .file_stem()
            .map_or("servoscope".into(), |s| s.to_string_lossy().to_string());
        Some(path.with_file_name(format!("{stem}-{part}.rrd")))
    }

    /// A progress bar over `len` items named `what`, when progress is on.
    pub fn progress_bar(&self, len: u64, what: &str) -> Option<indicatif::ProgressBar> {
        self.progress.then(|| {
            let bar = indicatif::ProgressBar::new(len);
            bar.set_style(
                indicatif::ProgressStyle::with_template(&format!(
                    "{{spinner}} {what} [{{bar:40}}] {{pos}}/{{len}} ({{elapsed}}, eta {{eta}})"
                ))
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar
        })
    }
}

/// What every outcome carries besides its results.
#[derive(Debug, Default)]
pub struct Meta {
    /// Notes for the user (a model fitted because none was shipped, a sink's warning); the
    /// command line prints them on stderr.
    pub notes: Vec<String>,
    /// True when a stop request ended the experiment early.
    pub interrupted: bool,
    /// The recording files written.
    pub recordings: Vec<PathBuf>,
    /// The recorder's error, if recording failed part-way (the results are still complete;
    /// the file holds what was written before the failure).
    pub record_error: Option<RecordError>,
    /// The pixel noise that replaced the scenes' own (`--pixel-noise`); written to the
    /// results JSON as `pixel_noise`.
    pub pixel_noise: Option<PixelNoise>,
    /// The camera model that replaced the scenes' own (`--camera`); written to the results
    /// JSON as `camera`.
    pub camera_model: Option<CameraModel>,
    /// The disturbances added to the scenes (`--disturb`); written to the results JSON as
    /// `disturbances` (absent when none).
    pub disturbances: Vec<Disturbance>,
    /// Recordings still open: [`close_recordings`] writes the report into them and closes
    /// them (dropped unclosed, a file is still complete, without the report).
    pub open_recordings: OpenRecordings,
}

/// Recordings an experiment keeps open until its report is known.
#[derive(Debug, Default)]
pub struct OpenRecordings(Vec<Recorder>);

/// Writes `outcome`'s report ([`Outcome::render`]) into every recording it keeps open, as the
/// text document [`crate::record::RESULTS_ENTITY`], and closes them: the files are complete
/// when this returns. Errors and notes go to the outcome's meta.
pub fn close_recordings(outcome: &mut dyn Outcome) {
    if outcome.meta().open_recordings.0.is_empty() {
        return;
    }
    let report = outcome.render();
    let meta = outcome.meta_mut();
    for mut recorder in std::mem::take(&mut meta.open_recordings.0) {
        let logged = recorder.log_results(&report);
        meta.record_failed(logged.err());
        match recorder.finish() {
            Ok(notes) => meta.notes.extend(notes),
            Err(e) => meta.record_failed(Some(e)),
        }
    }
}

impl Meta {
    /// The meta of an experiment run in `ctx`: the pixel-noise and camera overrides and
    /// their notes.
    pub fn of(ctx: &Context) -> Self {
        Self {
            notes: ctx.override_notes(),
            pixel_noise: ctx.pixel_noise,
            camera_model: ctx.camera_model,
            disturbances: ctx.disturbances.to_vec(),
            ..Self::default()
        }
    }

    /// Keeps the first recording error.
    pub fn record_failed(&mut self, error: Option<RecordError>) {
        if let Some(e) = error {
            self.record_error.get_or_insert(e);
        }
    }

    /// Keeps a recording open for [`close_recordings`].
    pub fn keep_open(&mut self, recorder: Option<Recorder>) {
        self.open_recordings.0.extend(recorder);
    }

    /// Takes what a session left: its recording error, and its recorder kept open.
    pub fn absorb(&mut self, outcome: &mut crate::report::SessionOutcome) {
        self.record_failed(outcome.record_error.take());
        self.keep_open(outcome.recorder.take());
    }
}

/// The result of an experiment.
pub trait Outcome {
    /// The results JSON document.
    fn results(&self) -> Results;
    /// With a shard, its partial document (default: none).
    fn partial(&self) -> Option<&dyn shard::PartialDocument> {
        None
    }
    /// What `--json` writes: the shard's partial document ([`Outcome::partial`]) or else the
    /// results document, unless the command says otherwise.
    fn json(&self) -> serde_json::Value {
        match self.partial() {
            Some(p) => p.document(self.meta()),
            None => results_json(self),
        }
    }
    /// The terminal report: the shard's line ([`Outcome::partial`]) or else the report of
    /// the results ([`Outcome::render_results`]).
    fn render(&self) -> String {
        match self.partial() {
            Some(p) => p.render(),
            None => self.render_results(),
        }
    }
    /// The report of the results: the table, the paper's statements beside ours.
    fn render_results(&self) -> String;
    /// Notes, interruption, recordings.
    fn meta(&self) -> &Meta;
    /// The same, to close the recordings ([`close_recordings`]).
    fn meta_mut(&mut self) -> &mut Meta;
}

/// The results JSON of `outcome`: [`Outcome::results`] and the pixel-noise override.
pub fn results_json<O: Outcome + ?Sized>(outcome: &O) -> serde_json::Value {
    let mut doc = serde_json::to_value(outcome.results()).unwrap_or_default();
    let meta = outcome.meta();
    if let Some(map) = doc.as_object_mut() {
        if let Some(noise) = meta.pixel_noise {
            map.insert("pixel_noise".into(), noise.to_json());
        }
        if let Some(model) = meta.camera_model {
            map.insert("camera".into(), model.as_str().into());
        }
        if !meta.disturbances.is_empty() {
            map.insert(
                "disturbances".into(),
                serde_json::to_value(&meta.disturbances).unwrap_or_default(),
            );
        }
    }
    doc
}

/// Why an experiment could not run or finish. [`ExperimentError::is_bad_input`] tells the
/// user's mistakes (exit code 2) from runtime failures (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The scene does not load or validate.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// A controller cannot be resolved or built.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// A setting or the scene does not fit the experiment (names the setting).
    #[error("{0}")]
    Invalid(String),
    /// An output path cannot be written.
    #[error("{0}")]
    Output(String),
    /// The recording could not be opened or written (its message is the whole story: no
    /// `source`, so that a chain of causes does not print it twice).
    #[error("recording failed: {0}")]
    Record(RecordError),
    /// A computation failed at run time.
    #[error("{0}")]
    Runtime(String),
}

impl From<RecordError> for ExperimentError {
    fn from(e: RecordError) -> Self {
        Self::Record(e)
    }
}

impl ExperimentError {
    /// True for the user's mistakes (bad scene, settings, output path): exit code 2.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            Self::Scene(_) | Self::Control(_) | Self::Invalid(_) | Self::Output(_)
        )
    }

    /// The process exit code for this error: 2 for bad input, 1 for a runtime failure.
    pub fn exit_code(&self) -> u8 {
        if self.is_bad_input() {
            2
        } else {
            1
        }
    }
}

/// Fails early (before any simulation) when an output path cannot be written.
pub fn check_writable(path: &Path) -> Result<(), ExperimentError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(ExperimentError::Output(format!(
            "cannot write {}: directory {} does not exist",
            path.display(),
            dir.display()
        )));
    }
    if path.is_dir() {
        return Err(ExperimentError::Output(format!(
            "cannot write {}: it is a directory",
            path.display()
        )));
    }
    Ok(())
}

/// Runs `job(j)` for every `j` of `indices` on `threads` worker threads (each takes the next
/// index), starting no new job once `stop` is set, one tick of `bar` per job; returns
/// `(j, result)` in index order. The results do not depend on the number of threads.
pub(crate) fn run_parallel<R: Send>(
    indices: &[usize],
    threads: usize,
    stop: &AtomicBool,
    bar: Option<&indicatif::ProgressBar>,
    job: impl Fn(usize) -> R + Sync,
) -> Vec<(usize, R)> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::with_capacity(indices.len()));
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, indices.len().max(1)) {
            scope.spawn(|| loop {
                let o = next.fetch_add(1, Ordering::Relaxed);
                if o >= indices.len() || stop.load(Ordering::Relaxed) {
                    break;
                }
                let out = job(indices[o]);
                results
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .push((indices[o], out));
                if let Some(bar) = bar {
                    bar.inc(1);
                }
            });
        }
    });
    let mut results = results
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    results.sort_by_key(|(j, _)| *j);
    results
}

/// A run count of worker threads: `threads` or the available cores, at least 1.
pub fn worker_threads(threads: Option<usize>) -> usize {
    threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1)
}

/// The controllers a Monte Carlo experiment runs on `scene`: the named ones (each must
/// resolve and build, else the error), or those of `defaults` the scene has (resolving and
/// building). `seed` and `duration_secs` are those of the runs.
pub fn scene_controllers(
    scene: &Scene,
    names: Option<&[String]>,
    defaults: &[&str],
    seed: u64,
    duration_secs: f64,
) -> Result<Vec<crate::control::ResolvedController>, ExperimentError> {
    let spec = |c: crate::control::ResolvedController| crate::sim::RunSpec {
        controller: c,
        seed,
        duration_secs,
    };
    match names {
        Some(names) => names
            .iter()
            .map(|n| {
                let c = crate::control::resolve(n, &scene.controller_presets)?;
                crate::sim::prepare_controller(scene, &spec(c.clone()))?;
                Ok(c)
            })
            .collect(),
        None => Ok(defaults
            .iter()
            .filter_map(|n| crate::control::resolve(n, &scene.controller_presets).ok())
            .filter(|c| crate::sim::prepare_controller(scene, &spec(c.clone())).is_ok())
            .collect()),
    }
}

/// With a recording: for every scene and controller of `planned`, one recording
/// (`<save>-<scene>-<controller>.rrd`, titled `<scene> · <controller> · <what>`) holding the
/// runs `variants` gives (each a scene and the controller under its run name), side by side,
/// with the base seed `seed`. Stops at a stop request; without a sink, records nothing.
pub fn record_variants(
    ctx: &Context,
    planned: &[(Scene, Vec<crate::control::ResolvedController>)],
    what: &str,
    (seed, duration_secs): (u64, Option<f64>),
    variants: impl Fn(
        &Scene,
        &crate::control::ResolvedController,
    ) -> Result<Vec<(Scene, crate::control::ResolvedController)>, ExperimentError>,
    meta: &mut Meta,
) -> Result<(), ExperimentError> {
    for (scene, controllers) in planned {
        for c in controllers {
            if ctx.stopped() {
                return Ok(());
            }
            let part = ctx.part_file(&format!("{}-{}", scene.name, c.name));
            let title = format!("{} · {} · {what}", scene.name, c.name);
            let Some(recorder) = ctx.open_recorder(&title, part, meta)? else {
                return Ok(());
            };
            let mut runs = Vec::new();
            for (scene, controller) in variants(scene, c)? {
                let spec = crate::sim::RunSpec {
                    controller,
                    seed,
                    duration_secs: duration_secs.unwrap_or(scene.task.duration_secs),
                };
                let built = crate::sim::build_controller(&scene, &spec)?;
                runs.push((scene, spec, built));
            }
            let mut outcome =
                crate::report::run_session_of_scenes(runs, Some(recorder), ctx.stop, ctx.progress);
            meta.absorb(&mut outcome);
        }
    }
    Ok(())
}

/// The value at quantile `q` (nearest rank) of sorted `v`; NaN when empty.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// Checks a duration in seconds: finite and > 0.
pub fn check_duration(what: &str, secs: f64) -> Result<(), ExperimentError> {
    if secs.is_finite() && secs > 0.0 {
        Ok(())
    } else {
        Err(ExperimentError::Invalid(format!(
            "{what} must be a number of seconds > 0, got {secs}"
        )))
    }
}

/// The paper's statements beside ours, as the results JSON holds them
/// (`{"paper": …, "ours": …}` each).
pub(crate) fn statements_json(statements: &[(String, String)]) -> Vec<serde_json::Value> {
    statements
        .iter()
        .map(|(p, o)| serde_json::json!({"paper": p, "ours": o}))
        .collect()
}

/// The paper's statements beside ours, as text lines.
pub(crate) fn render_statements(statements: &[(String, String)]) -> String {
    let mut out = String::new();
    for (paper, ours) in statements {
        out.push_str(&format!("paper: {paper}\n  ours: {ours}\n"));
    }
    out
}
