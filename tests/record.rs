//! Recording: what a saved `.rrd` holds after real sessions (one run, two runs, interrupted,
//! with a live sink that is unreachable or breaks), and the error paths of the sinks.

use servoscope::control;
use servoscope::record::{read_rrd, RecordError, Recorder, RrdContents, SinkOptions};
use servoscope::report::{run_session, SessionOutcome};
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, RunSpec};
use servoscope::telemetry::{EndReason, StepTelemetry, Telemetry};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn runs(
    scene: &Scene,
    controllers: &[&str],
    duration_secs: f64,
) -> Vec<(RunSpec, Box<dyn control::Controller>)> {
    controllers
        .iter()
        .map(|name| {
            let spec = RunSpec {
                controller: control::resolve(name, &scene.controller_presets).unwrap(),
                seed: 1,
                duration_secs,
            };
            let c = sim::build_controller(scene, &spec).unwrap();
            (spec, c)
        })
        .collect()
}

fn save_to(path: &Path) -> SinkOptions {
    SinkOptions {
        save: Some(path.to_path_buf()),
        ..Default::default()
    }
}

/// Records `controllers` on `scene_name` for `duration_secs` with `opts` and closes the
/// recording; returns the outcome, the notes of opening the sinks and those of closing them.
fn record(
    scene_name: &str,
    controllers: &[&str],
    duration_secs: f64,
    opts: &SinkOptions,
    stop: &AtomicBool,
) -> (SessionOutcome, Vec<String>, Vec<String>) {
    let scene = scene::load(scene_name).unwrap();
    let recorder = Recorder::open("servoscope-test", "test", opts).unwrap();
    let notes = recorder.notes().to_vec();
    let mut outcome = run_session(
        &scene,
        runs(&scene, controllers, duration_secs),
        Some(recorder),
        stop,
        false,
    );
    let mut finish_notes = Vec::new();
    if let Some(recorder) = outcome.recorder.take() {
        match recorder.finish() {
            Ok(n) => finish_notes = n,
            Err(e) => {
                outcome.record_error.get_or_insert(e);
            }
        }
    }
    (outcome, notes, finish_notes)
}

/// Every entity a step of run `run` must leave in the file.
fn run_entities(run: &str) -> Vec<String> {
    [
        "arm/links",
        "arm/joints",
        "camera",
        "frustum",
        "image/features",
        "image/features_true",
        "image/trail",
        "image/desired",
        "image/border",
        "joints/q/0",
        "joints/qd/0",
        "joints/tau/0",
        "error/norm_px",
        "error/per_point/0",
        "error/per_point/3",
        "visibility/0",
        "jacobian/true",
        "jacobian/estimated",
        "jacobian/error",
        "jacobian/error_fro",
        "jacobian/rmsd",
        "timing/step_time_us",
        "events",
    ]
    .iter()
    .map(|s| format!("/runs/{run}/{s}"))
    .collect()
}

fn assert_run_recorded(contents: &RrdContents, run: &str) {
    for path in run_entities(run) {
        assert!(
            contents.has(&path),
            "missing {path}; have {:#?}",
            contents.entity_paths
        );
    }
}

fn assert_world_recorded(contents: &RrdContents) {
    assert!(
        contents.has("/world/target"),
        "{:#?}",
        contents.entity_paths
    );
    assert!(
        contents.has("/world/obstacles/ball"),
        "{:#?}",
        contents.entity_paths
    );
}

fn temp_rrd(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}

#[test]
fn a_recorded_run_holds_the_layout_and_a_blueprint() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "one.rrd");
    let stop = AtomicBool::new(false);
    let (outcome, notes, _) = record(
        "free_camera_occlusion",
        &["ibvs"],
        2.0,
        &save_to(&path),
        &stop,
    );
    assert!(notes.is_empty(), "{notes:?}");
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    assert_eq!(outcome.traces[0].rows.len(), 200);

    let contents = read_rrd(&path).unwrap();
    assert!(contents.complete, "file has no footer");
    assert!(contents.has_blueprint);
    assert_world_recorded(&contents);
    assert_run_recorded(&contents, "ibvs");
    assert_eq!(contents.max_step, Some(199));
    // The layout's own entities: what went wrong, Ĵ as numbers; and the view properties
    // the blueprint adds (legends, image bounds).
    assert!(
        contents.has("/runs/ibvs/moments"),
        "{:#?}",
        contents.entity_paths
    );
    assert!(contents.has("/runs/ibvs/jacobian/numbers"));
    for property in ["PlotLegend", "VisualBounds2D"] {
        assert!(
            contents
                .blueprint_entity_paths
                .iter()
                .any(|p| p.starts_with("/view/") && p.ends_with(property)),
            "no {property} in {:#?}",
            contents.blueprint_entity_paths
        );
    }
    // Nothing outside the documented prefixes.
    for p in &contents.entity_paths {
        assert!(
            p.starts_with("/world/") || p.starts_with("/runs/ibvs/") || p.starts_with("/__"),
            "unexpected entity {p}"
        );
    }
}

#[test]
fn a_two_run_session_holds_both_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "two.rrd");
    let stop = AtomicBool::new(false);
    let (outcome, _, _) = record(
        "free_camera_occlusion",
        &["ibvs", "ibvs_desired"],
        1.0,
        &save_to(&path),
        &stop,
    );
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    let contents = read_rrd(&path).unwrap();
    assert!(contents.complete);
    assert!(contents.has_blueprint);
    assert_world_recorded(&contents);
    assert_run_recorded(&contents, "ibvs");
    assert_run_recorded(&contents, "ibvs_desired");
    assert_eq!(contents.max_step, Some(99));
}

#[test]
fn an_interrupted_session_still_leaves_a_complete_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "interrupted.rrd");
    let stop = AtomicBool::new(false);
    let requested_steps = 60_000; // 600 s at 100 Hz: far longer than the test waits.
    let (outcome, _, _) = std::thread::scope(|s| {
        s.spawn(|| {
            // Interrupt once steps are in the file: the blueprint and the static entities
            // alone make ~390 kB, so wait for well beyond that (steps go out in chunks).
            let started = std::time::Instant::now();
            while path.metadata().map_or(0, |m| m.len()) < 600_000
                && started.elapsed() < Duration::from_secs(30)
            {
                std::thread::sleep(Duration::from_millis(10));
            }
            stop.store(true, Ordering::SeqCst);
        });
        record(
            "free_camera_occlusion",
            &["ibvs"],
            600.0,
            &save_to(&path),
            &stop,
        )
    });
    let trace = &outcome.traces[0];
    assert_eq!(trace.end_reason, EndReason::Interrupted);
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    let contents = read_rrd(&path).unwrap();
    assert!(contents.complete, "interrupted file has no footer");
    assert_run_recorded(&contents, "ibvs");
    let last = contents.max_step.expect("steps on the timeline");
    assert_eq!(
        last + 1,
        trace.rows.len() as i64,
        "every executed step is recorded"
    );
    assert!(
        last + 1 < requested_steps,
        "run was not interrupted: {last}"
    );
}

#[test]
fn an_unreachable_viewer_with_save_records_to_the_file_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "connect.rrd");
    let opts = SinkOptions {
        save: Some(path.clone()),
        spawn: false,
        connect: Some("rerun+http://127.0.0.1:1/proxy".to_string()),
    };
    let stop = AtomicBool::new(false);
    let (outcome, notes, _) = record("free_camera_occlusion", &["ibvs"], 1.0, &opts, &stop);
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(notes[0].contains("127.0.0.1:1"), "{}", notes[0]);
    assert!(
        notes[0].contains("pip install rerun-sdk==0.36.3"),
        "{}",
        notes[0]
    );
    let contents = read_rrd(&path).unwrap();
    assert!(contents.complete);
    assert!(contents.has_blueprint);
    assert_world_recorded(&contents);
    assert_run_recorded(&contents, "ibvs");
    assert_eq!(contents.max_step, Some(99));
}

#[test]
fn a_live_sink_that_breaks_does_not_spoil_the_file() {
    // Something listens (so the sink is set up) but drops every connection: the gRPC sink
    // fails; the file must still be complete and `finish` must not fail for it.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for conn in listener.incoming() {
            drop(conn);
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "broken-live.rrd");
    let opts = SinkOptions {
        save: Some(path.clone()),
        spawn: false,
        connect: Some(format!("rerun+http://127.0.0.1:{port}/proxy")),
    };
    let stop = AtomicBool::new(false);
    let (outcome, notes, _) = record("free_camera_occlusion", &["ibvs"], 1.0, &opts, &stop);
    assert!(
        notes.is_empty(),
        "the sink should have been set up: {notes:?}"
    );
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    let contents = read_rrd(&path).unwrap();
    assert!(contents.complete);
    assert_world_recorded(&contents);
    assert_run_recorded(&contents, "ibvs");
    assert_eq!(contents.max_step, Some(99));
}

#[test]
fn connect_without_save_to_an_unused_port_is_an_error_with_install_hint() {
    let opts = SinkOptions {
        save: None,
        spawn: false,
        connect: Some("rerun+http://127.0.0.1:1/proxy".to_string()),
    };
    let err = Recorder::open("servoscope-test", "test", &opts).expect_err("must fail");
    assert!(
        matches!(err, RecordError::ViewerUnreachable { .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains("pip install rerun-sdk==0.36.3"), "{msg}");
    assert!(
        msg.contains("cargo install rerun-cli --version 0.36.3 --locked"),
        "{msg}"
    );
}

#[test]
fn a_bad_viewer_url_is_rejected() {
    let opts = SinkOptions {
        save: None,
        spawn: false,
        connect: Some("ftp://nowhere".to_string()),
    };
    let err = Recorder::open("servoscope-test", "test", &opts).expect_err("must fail");
    assert!(matches!(err, RecordError::BadUrl { .. }), "{err:?}");
}

#[test]
fn no_destination_is_an_error() {
    let err =
        Recorder::open("servoscope-test", "test", &SinkOptions::default()).expect_err("must fail");
    assert!(matches!(err, RecordError::NoSink), "{err:?}");
}

#[test]
fn a_missing_directory_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let opts = save_to(&dir.path().join("no/such/dir/x.rrd"));
    let err = Recorder::open("servoscope-test", "test", &opts).expect_err("must fail");
    assert!(matches!(err, RecordError::CreateFile { .. }), "{err:?}");
}

fn rerun_on_path() -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|dir| dir.join("rerun").is_file()))
}

#[test]
fn spawn_without_a_viewer_installed_falls_back_to_the_file_or_fails_with_install_hint() {
    if rerun_on_path() {
        eprintln!("skipped: a `rerun` executable is on PATH (this test must not start it)");
        return;
    }
    let opts = SinkOptions {
        save: None,
        spawn: true,
        connect: None,
    };
    let err = Recorder::open("servoscope-test", "test", &opts).expect_err("must fail");
    assert!(matches!(err, RecordError::ViewerNotFound), "{err:?}");
    assert!(
        err.to_string().contains("pip install rerun-sdk==0.36.3"),
        "{err}"
    );

    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "spawn.rrd");
    let opts = SinkOptions {
        save: Some(path.clone()),
        spawn: true,
        connect: None,
    };
    let recorder = Recorder::open("servoscope-test", "test", &opts).unwrap();
    assert_eq!(recorder.notes().len(), 1, "{:?}", recorder.notes());
    assert!(recorder.notes()[0].contains("cargo install rerun-cli --version 0.36.3 --locked"));
    recorder.finish().unwrap();
    assert!(read_rrd(&path).unwrap().complete);
}

#[test]
fn a_six_second_2dof_run_stays_small() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "h.rrd");
    let stop = AtomicBool::new(false);
    let started = std::time::Instant::now();
    let (outcome, _, _) = record("han2024_2dof", &["ibvs"], 6.0, &save_to(&path), &stop);
    let wall = started.elapsed();
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    let bytes = path.metadata().unwrap().len();
    eprintln!("han2024_2dof 6 s: {bytes} bytes, {wall:?} wall (debug build of the crate)");
    assert!(bytes < 10_000_000, "{bytes} bytes");
    let contents = read_rrd(&path).unwrap();
    assert_eq!(contents.max_step, Some(599));
    assert!(contents.has("/runs/ibvs/joints/tau/1"));
}

#[test]
fn reading_a_file_that_is_not_a_recording_fails() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not.rrd");
    std::fs::write(
        &path,
        "this is not a rerun recording, just text\n".repeat(10),
    )
    .unwrap();
    let err = read_rrd(&path).expect_err("must fail");
    assert!(matches!(err, RecordError::Read { .. }), "{err:?}");
    assert!(err.to_string().contains("not.rrd"), "{err}");
    let missing = read_rrd(&dir.path().join("missing.rrd")).expect_err("must fail");
    assert!(matches!(missing, RecordError::Read { .. }), "{missing:?}");
}

#[test]
fn a_truncated_recording_is_not_complete() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "full.rrd");
    let stop = AtomicBool::new(false);
    let (outcome, _, _) = record(
        "free_camera_occlusion",
        &["ibvs"],
        0.5,
        &save_to(&path),
        &stop,
    );
    assert!(outcome.record_error.is_none(), "{:?}", outcome.record_error);
    assert!(read_rrd(&path).unwrap().complete);
    let bytes = std::fs::read(&path).unwrap();
    let cut = temp_rrd(&dir, "cut.rrd");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    match read_rrd(&cut) {
        Ok(contents) => assert!(!contents.complete, "a cut file reads as complete"),
        Err(e) => assert!(matches!(e, RecordError::Read { .. }), "{e:?}"),
    }
}

#[test]
fn a_step_before_its_begin_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = temp_rrd(&dir, "orphan.rrd");
    let mut recorder = Recorder::open("servoscope-test", "test", &save_to(&path)).unwrap();
    let data = StepTelemetry {
        estimator_scalars: vec![("alpha".to_string(), 0.5)],
        ..StepTelemetry::default()
    };
    let err = recorder
        .log(&Telemetry::Step {
            run_name: "ghost".to_string(),
            data: Box::new(data),
        })
        .expect_err("must fail");
    assert!(
        matches!(&err, RecordError::UnknownRun(name) if name == "ghost"),
        "{err:?}"
    );
    recorder.finish().unwrap();
    assert!(read_rrd(&path).unwrap().complete);
}
