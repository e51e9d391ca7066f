//! The session runner: one simulation thread per controller on the same scene and seed (common
//! random numbers); with a recording, each simulation sends its telemetry over a bounded
//! channel to its own logger thread, and all loggers write into one recording stream.
//! `run` is a session of one; `compare` a session of several.

use super::moments::moments;
use crate::control::Controller;
use crate::record::{Layout, RecordError, Recorder, RunPanel};
use crate::scene::Scene;
use crate::sim::{self, RunIo, RunSpec};
use crate::telemetry::{Moment, RunTrace, Telemetry};
use crossbeam_channel::Sender;
use indicatif::{ProgressBar, ProgressStyle};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::{Scope, ScopedJoinHandle};
use std::time::Duration;

/// Capacity of each run's telemetry channel, in steps. Full ⇒ the simulation waits (back-pressure).
pub const TELEMETRY_CHANNEL_CAPACITY: usize = 256;

/// How often the progress bar is refreshed.
const PROGRESS_PERIOD: Duration = Duration::from_millis(50);

/// What a session produced.
#[derive(Debug)]
pub struct SessionOutcome {
    /// One trace per run, in the order of the specs.
    pub traces: Vec<RunTrace>,
    /// The moments that matter in each run ([`super::moments()`]), in the order of the specs.
    pub moments: Vec<Vec<Moment>>,
    /// The recorder, still open, with every run and its moments logged: the caller adds what
    /// it knows only now (the results table) and then calls [`Recorder::finish`] (dropping
    /// it closes the file too, without reporting errors).
    pub recorder: Option<Recorder>,
    /// The recorder's error, if recording failed part-way (the runs still completed).
    pub record_error: Option<RecordError>,
}

/// Runs every `(spec, controller)` pair in its own thread. With a recorder, telemetry goes
/// to it (its blueprint, [`Layout::session`], lists every run), then each run's moments; the
/// recorder is handed back open in the outcome. Shows a progress bar when `progress` is true.
pub fn run_session(
    scene: &Scene,
    runs: Vec<(RunSpec, Box<dyn Controller>)>,
    recorder: Option<Recorder>,
    stop: &AtomicBool,
    progress: bool,
) -> SessionOutcome {
    let runs = runs
        .into_iter()
        .map(|(spec, controller)| (scene.clone(), spec, controller))
        .collect();
    run_session_of_scenes(runs, recorder, stop, progress)
}

/// [`run_session`] with a scene per run: the variants of one scene side by side (for
/// example the same task at several pixel noises, `experiment noise --save`).
pub fn run_session_of_scenes(
    runs: Vec<(Scene, RunSpec, Box<dyn Controller>)>,
    recorder: Option<Recorder>,
    stop: &AtomicBool,
    progress: bool,
) -> SessionOutcome {
    run_session_laid_out(runs, Layout::session, recorder, stop, progress)
}

/// [`run_session_of_scenes`] with the recording's layout built by `layout` from its runs
/// (`diagnose`: [`Layout::diagnose`]).
pub fn run_session_laid_out(
    runs: Vec<(Scene, RunSpec, Box<dyn Controller>)>,
    layout: fn(&[RunPanel]) -> Layout,
    recorder: Option<Recorder>,
    stop: &AtomicBool,
    progress: bool,
) -> SessionOutcome {
    let steps_done = AtomicU64::new(0);
    let bar = progress.then(|| progress_bar(&runs));
    std::thread::scope(|s| {
        let mut recorder = recorder;
        let panels: Vec<RunPanel> = runs
            .iter()
            .map(|(scene, spec, _)| RunPanel {
                name: spec.controller.name.clone(),
                image_size_px: (scene.camera.sensor.width_px, scene.camera.sensor.height_px),
                rendered: scene.camera.model == crate::vision::CameraModel::Rendered,
            })
            .collect();
        let mut record_error = recorder
            .as_mut()
            .and_then(|r| r.send_blueprint(&layout(&panels)).err());
        let steps_done = &steps_done;
        let mut logger_threads = Vec::new();
        let handles: Vec<_> = runs
            .into_iter()
            .map(|(scene, spec, controller)| {
                let tx = recorder.as_ref().map(|r| {
                    let (tx, logger) = spawn_logger(s, r);
                    logger_threads.push(logger);
                    tx
                });
                s.spawn(move || {
                    let io = RunIo {
                        telemetry: tx.as_ref(),
                        stop,
                        steps_done: Some(steps_done),
                    };
                    sim::run(&scene, &spec, controller, io)
                })
            })
            .collect();
        let traces = join_runs(handles, bar.as_ref(), steps_done);
        for h in logger_threads {
            if let Err(e) = h.join().expect("recorder thread panicked") {
                record_error.get_or_insert(e);
            }
        }
        let moments: Vec<Vec<Moment>> = traces.iter().map(moments).collect();
        if let Some(recorder) = recorder.as_mut() {
            for (trace, m) in traces.iter().zip(&moments) {
                if let Err(e) = recorder.log_moments(&trace.run_name, m) {
                    record_error.get_or_insert(e);
                }
            }
        }
        SessionOutcome {
            traces,
            moments,
            recorder,
            record_error,
        }
    })
}

/// The session's progress bar over the steps of every run, named for its controllers and
/// scenes.
fn progress_bar(runs: &[(Scene, RunSpec, Box<dyn Controller>)]) -> ProgressBar {
    let total_steps: u64 = runs
        .iter()
        .map(|(scene, spec, _)| sim::step_count(spec.duration_secs, scene.task.dt_secs))
        .sum();
    let names: Vec<String> = runs
        .iter()
        .map(|(_, s, _)| s.controller.name.clone())
        .collect();
    let bar = ProgressBar::new(total_steps);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg} [{bar:40}] {pos}/{len} steps ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut scenes: Vec<&str> = runs
        .iter()
        .map(|(scene, _, _)| scene.name.as_str())
        .collect();
    scenes.dedup();
    bar.set_message(format!("{} on {}", names.join(", "), scenes.join(", ")));
    bar
}

/// One logger thread per run, fed by its own bounded channel: runs record in parallel into
/// the shared stream. The logger stops when its simulation drops the sender, and returns
/// its first error.
fn spawn_logger<'scope>(
    s: &'scope Scope<'scope, '_>,
    recorder: &Recorder,
) -> (
    Sender<Telemetry>,
    ScopedJoinHandle<'scope, Result<(), RecordError>>,
) {
    let (tx, rx) = crossbeam_channel::bounded::<Telemetry>(TELEMETRY_CHANNEL_CAPACITY);
    let mut logger = recorder.run_logger();
    let handle = s.spawn(move || -> Result<(), RecordError> {
        let mut first_error = None;
        for msg in rx.iter() {
            if first_error.is_none() {
                first_error = logger.log(&msg).err();
            }
        }
        let flushed = logger.finish();
        first_error.map_or(flushed, Err)
    });
    (tx, handle)
}

/// Waits for every simulation thread (updating `bar`, if any, from `steps_done`) and returns
/// their traces in order.
fn join_runs(
    handles: Vec<ScopedJoinHandle<'_, RunTrace>>,
    bar: Option<&ProgressBar>,
    steps_done: &AtomicU64,
) -> Vec<RunTrace> {
    // Only the progress bar needs polling; without it, join straight away (a polling
    // sleep would add up to one period of latency to every session).
    if let Some(bar) = bar {
        while !handles.iter().all(|h| h.is_finished()) {
            bar.set_position(steps_done.load(Ordering::Relaxed));
            std::thread::sleep(PROGRESS_PERIOD);
        }
    }
    // A logger stops when its simulation drops the sender.
    let traces: Vec<RunTrace> = handles
        .into_iter()
        .map(|h| h.join().expect("simulation thread panicked"))
        .collect();
    if let Some(bar) = bar {
        bar.set_position(steps_done.load(Ordering::Relaxed));
        bar.finish_and_clear();
    }
    traces
}
