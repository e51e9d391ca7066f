//! The command line: exit codes, clear messages, no partial output on bad input, and the
//! results JSON contract.

use std::path::Path;
use std::process::Command;

/// Runs the servoscope binary in `dir` and waits for it.
pub(crate) fn servoscope(args: &[&str], dir: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_servoscope"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("binary runs")
}

/// The per-run fields of the results JSON that external checks rely on (docs/ARCHITECTURE.md, "The results JSON").
pub(crate) fn assert_run_contract(run: &serde_json::Value) {
    for key in [
        "controller",
        "final_error_px",
        "converged",
        "settle_time_secs",
        "max_abs_torque",
        "constraint_violations",
        "step_time_us",
    ] {
        assert!(run.get(key).is_some(), "missing {key}: {run}");
    }
    for key in ["median", "p99", "max"] {
        assert!(run["step_time_us"][key].is_number(), "{run}");
    }
}

/// The JSON file `name` in `dir`.
pub(crate) fn read_json(dir: &Path, name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join(name))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join(name).display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Asserts the exit code, showing stderr when it differs.
pub(crate) fn assert_exit(o: &std::process::Output, code: i32) {
    assert_eq!(o.status.code(), Some(code), "{}", stderr(o));
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn dir_is_empty_but(dir: &Path, allowed: &[&str]) -> bool {
    std::fs::read_dir(dir).unwrap().all(|e| {
        let name = e.unwrap().file_name();
        allowed.iter().any(|a| name.to_string_lossy() == *a)
    })
}

#[test]
fn malformed_scene_exits_2_names_the_place_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let text = include_str!("../scenes/free_camera_square.toml")
        .replace("substeps = 1", "substeps = \"one\"");
    std::fs::write(dir.path().join("bad.toml"), &text).unwrap();
    let line = text.lines().position(|l| l.contains("\"one\"")).unwrap() + 1;
    let o = servoscope(
        &["run", "bad.toml", "--json", "out.json", "--save", "out.rrd"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains(&format!("bad.toml:{line}:")), "{err}");
    assert!(err.contains("task.substeps"), "{err}");
    assert_eq!(err.lines().count(), 1, "one clear message: {err}");
    assert!(
        dir_is_empty_but(dir.path(), &["bad.toml"]),
        "partial output left behind"
    );
}

#[test]
fn invalid_physics_exits_2_before_any_file() {
    let dir = tempfile::tempdir().unwrap();
    let text = include_str!("../scenes/han2024_2dof.toml").replace("m2_kg = 3.880", "m2_kg = 0.0");
    std::fs::write(dir.path().join("heavy.toml"), text).unwrap();
    let o = servoscope(&["run", "heavy.toml"], dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("robot.planar2r") && err.contains("m2_kg"),
        "{err}"
    );
    assert!(dir_is_empty_but(dir.path(), &["heavy.toml"]));
}

#[test]
fn unknown_names_exit_2_and_list_the_valid_ones() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(&["run", "nowhere"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("free_camera_square"), "{}", stderr(&o));
    let o = servoscope(
        &["run", "free_camera_square", "--controller", "magic"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(
        err.contains("ibvs") && err.contains("none") && err.contains("ibvs_mean"),
        "{err}"
    );
    assert!(dir_is_empty_but(dir.path(), &[]));
}

#[test]
fn a_run_writes_the_recording_and_the_results_json() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "run",
            "free_camera_square",
            "--duration",
            "2",
            "--seed",
            "3",
            "--json",
            "r.json",
            "--save",
            "r.rrd",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("rerun r.rrd"), "{stdout}");
    assert!(dir.path().join("r.rrd").metadata().unwrap().len() > 1000);
    let json: serde_json::Value = read_json(dir.path(), "r.json");
    assert_eq!(json["scene"], "free_camera_square");
    assert_eq!(json["seed"], 3);
    let run = &json["runs"][0];
    assert_eq!(run["controller"], "ibvs");
    assert_run_contract(run);
    for key in ["median", "p99", "max"] {
        assert!(run["step_time_us"][key].is_number(), "{run}");
    }
    assert!(json["table"].is_array());
}

#[test]
fn without_a_sink_the_recording_goes_to_a_default_file() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &["run", "free_camera_square", "--duration", "0.5"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let expected = "servoscope-free_camera_square-ibvs.rrd";
    assert!(dir.path().join(expected).is_file());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains(&format!("rerun {expected}")));
    // What went wrong, in the terminal as in the recording; the report in the recording.
    assert!(stdout.contains("what went wrong"), "{stdout}");
    assert!(
        stdout
            .lines()
            .any(|l| l.contains("ibvs") && l.contains("settled")),
        "{stdout}"
    );
    let contents = servoscope::record::read_rrd(&dir.path().join(expected)).unwrap();
    assert!(contents.has(servoscope::record::RESULTS_ENTITY));
    assert!(contents.has("/runs/ibvs/moments"));
}

#[test]
fn scenes_and_controllers_are_listed() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(&["scenes"], dir.path());
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    for s in servoscope::scene::bundled_scene_names() {
        assert!(out.contains(s), "{out}");
    }
    let o = servoscope(&["controllers"], dir.path());
    assert!(String::from_utf8_lossy(&o.stdout).contains("ibvs"));
}

#[test]
fn ctrl_c_stops_the_run_keeps_the_recording_and_exits_130() {
    let dir = tempfile::tempdir().unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_servoscope"))
        .args([
            "run",
            "han2024_2dof",
            "--duration",
            "3000",
            "--save",
            "long.rrd",
        ])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until steps are in the file (the blueprint and static entities alone make
    // ~390 kB), then interrupt.
    let path = dir.path().join("long.rrd");
    let started = std::time::Instant::now();
    while path.metadata().map_or(0, |m| m.len()) < 600_000 {
        assert!(started.elapsed().as_secs() < 60, "recording never grew");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let contents = servoscope::record::read_rrd(&path).unwrap();
    assert!(contents.entity_paths.contains("/runs/ibvs/error/norm_px"));
    let last = contents.max_step.expect("steps recorded");
    assert!(last > 10 && last < 299_999, "last step {last}");
}
