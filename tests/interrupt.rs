//! Ctrl-C on every long-running command: the process's one handler stops the work, what
//! was recorded so far is a valid file, results files are complete or absent (never
//! partial), and the exit code is 130. Regression for issue 14 (`experiment wang` and
//! `he2022` ignored Ctrl-C from their second scene on and exited 0; `koopman-rmsd` had no
//! handler).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Starts servoscope with `args` in `dir`, waits until `ready` holds (or `wait` passed),
/// sends SIGINT and returns the output.
pub(crate) fn interrupt(
    args: &[&str],
    dir: &Path,
    ready: impl Fn() -> bool,
    wait: Duration,
) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_servoscope"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !ready() || started.elapsed() < wait {
        if started.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            panic!("{args:?}: never ready");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    // It must stop soon after the signal; never hang the suite.
    let signalled = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if signalled.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("{args:?}: still running 60 s after Ctrl-C");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The recording at `path` is complete (footer written) and decodes.
pub(crate) fn assert_valid_rrd(path: &Path) -> servoscope::record::RrdContents {
    let contents =
        servoscope::record::read_rrd(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(contents.complete, "{} is not complete", path.display());
    contents
}

fn grows(path: std::path::PathBuf) -> impl Fn() -> bool {
    move || path.metadata().is_ok_and(|m| m.len() > 0)
}

const SOON: Duration = Duration::from_millis(1500);

#[test]
fn compare_stops_and_keeps_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "compare",
        "han2024_2dof",
        "--controllers",
        "ibvs,kin_mpc",
        "--duration",
        "3000",
        "--save",
        "c.rrd",
        "--json",
        "c.json",
    ];
    interrupt(&args, dir.path(), grows(dir.path().join("c.rrd")), SOON);
    let rrd = assert_valid_rrd(&dir.path().join("c.rrd"));
    assert!(rrd.entity_paths.contains("/runs/kin_mpc/error/norm_px"));
    let json = crate::cli::read_json(dir.path(), "c.json");
    assert_eq!(json["runs"].as_array().unwrap().len(), 2);
}

#[test]
fn jacobian_rmsd_stops_and_reports_the_runs_done() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "jacobian-rmsd",
        "--runs",
        "100000",
        "--save",
        "j.rrd",
        "--json",
        "j.json",
    ];
    interrupt(&args, dir.path(), || true, SOON);
    assert_valid_rrd(&dir.path().join("j.rrd"));
    let json = crate::cli::read_json(dir.path(), "j.json");
    let done = json["details"]["runs"].as_array().unwrap().len();
    assert!(done < 100_000, "{done} runs");
}

#[test]
fn koopman_rmsd_stops_with_a_valid_recording() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "koopman-rmsd",
        "--trajectories",
        "1000000",
        "--save",
        "k.rrd",
    ];
    interrupt(&args, dir.path(), || true, SOON);
    assert_valid_rrd(&dir.path().join("k.rrd"));
}

#[test]
fn table3_stops_and_writes_complete_json() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "table3",
        "--runs",
        "100000",
        "--nlift",
        "66",
        "--json",
        "t3.json",
    ];
    interrupt(&args, dir.path(), || true, SOON);
    let json = crate::cli::read_json(dir.path(), "t3.json");
    assert_eq!(json["table"].as_array().unwrap().len(), 1);
}

#[test]
fn noise_stops_and_writes_complete_json() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "noise",
        "--scene",
        "han2024_2dof",
        "--controllers",
        "ibvs_kf",
        "--seeds",
        "100000",
        "--sigmas",
        "0.5",
        "--json",
        "n.json",
    ];
    interrupt(&args, dir.path(), || true, SOON);
    let json = crate::cli::read_json(dir.path(), "n.json");
    let rows = json["table"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    // Interrupted: fewer runs than asked, each reported.
    let runs = rows[0]["runs"].as_u64().unwrap();
    assert!(runs > 0 && runs < 100_000, "{runs}");
}

#[test]
fn table4_stops_and_keeps_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "table4",
        "--duration",
        "3000",
        "--save",
        "t4.rrd",
    ];
    interrupt(&args, dir.path(), grows(dir.path().join("t4.rrd")), SOON);
    assert_valid_rrd(&dir.path().join("t4.rrd"));
}

#[test]
fn he2022_stops_in_its_first_task_and_runs_no_other() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "he2022",
        "--duration",
        "3000",
        "--save",
        "h.rrd",
    ];
    interrupt(
        &args,
        dir.path(),
        grows(dir.path().join("h-task1.rrd")),
        SOON,
    );
    assert_valid_rrd(&dir.path().join("h-task1.rrd"));
    assert!(!dir.path().join("h-task2.rrd").exists());
}

#[test]
fn wang_stops_in_its_first_scene_and_runs_no_other() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "wang",
        "--scene",
        "wang_irb120_task1",
        "--scene",
        "wang_irb120_task2",
        "--duration",
        "3000",
        "--save",
        "w.rrd",
    ];
    let first = dir.path().join("w-wang_irb120_task1.rrd");
    interrupt(&args, dir.path(), grows(first.clone()), SOON);
    assert_valid_rrd(&first);
    assert!(!dir.path().join("w-wang_irb120_task2.rrd").exists());
}

#[test]
fn koopman_fit_and_dataset_stop_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let fit = [
        "koopman",
        "fit",
        "--trajectories",
        "1000000",
        "--out",
        "m.json",
    ];
    interrupt(&fit, dir.path(), || true, SOON);
    let data = [
        "koopman",
        "dataset",
        "--trajectories",
        "1000000",
        "--out",
        "d.npz",
    ];
    interrupt(&data, dir.path(), || true, SOON);
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "no partial output"
    );
}

#[test]
fn noise_with_a_recording_keeps_the_recordings_made_so_far() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "experiment",
        "noise",
        "--scene",
        "han2024_2dof",
        "--controllers",
        "ibvs,ibvs_kf",
        "--seeds",
        "100000",
        "--sigmas",
        "0,0.5",
        "--save",
        "n.rrd",
        "--json",
        "n.json",
    ];
    // The recorded runs come first: once the second file is open, the first is whole.
    let second = dir.path().join("n-han2024_2dof-ibvs_kf.rrd");
    let out = interrupt(&args, dir.path(), grows(second), SOON);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("2 recordings are valid and hold everything up to it"),
        "{stderr}"
    );
    for name in ["n-han2024_2dof-ibvs.rrd", "n-han2024_2dof-ibvs_kf.rrd"] {
        assert!(stderr.contains(name), "{stderr}");
        assert_valid_rrd(&dir.path().join(name));
    }
    let first = assert_valid_rrd(&dir.path().join("n-han2024_2dof-ibvs.rrd"));
    assert!(
        first.has("/runs/ibvs_σ0.5/error/norm_px"),
        "{:?}",
        first.entity_paths
    );
    let json = crate::cli::read_json(dir.path(), "n.json");
    assert!(json["table"].as_array().is_some());
}
