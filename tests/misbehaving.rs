//! Nothing takes servoscope down (issue 25): an external client that stops reading, one that
//! writes an endless line, Ctrl-C while a client is stuck, an interrupted study that records,
//! and a long recorded run — each ends in bounded time and memory with a valid recording.
//! The clients are `examples/external_ibvs.rs` with its misbehaviour flags.

use crate::cli::{assert_exit, read_json};
use crate::external::{client_cmd, start, twist_of, Readings};
use crate::interrupt::assert_valid_rrd;
use servoscope::control::{self, Controller};
use servoscope::telemetry::EndReason;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A tag no other process has, passed to the client (which ignores it) so that the test can
/// tell whether the client is still alive.
fn tag(name: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("--tag={name}-{}-{nanos}", std::process::id())
}

/// Processes whose command line holds `tag` (Linux; 0 elsewhere).
fn processes_with(tag: &str) -> usize {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return 0;
    };
    entries
        .flatten()
        .filter(|e| {
            std::fs::read(e.path().join("cmdline"))
                .is_ok_and(|c| String::from_utf8_lossy(&c).contains(tag))
        })
        .count()
}

/// The client is gone within a second of servoscope's exit.
fn assert_gone(tag: &str) {
    let until = Instant::now() + Duration::from_secs(1);
    while processes_with(tag) > 0 {
        assert!(Instant::now() < until, "the client {tag} is still running");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn spawn(args: &[&str], dir: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_servoscope"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Peak resident memory of `pid` so far, MiB (`VmHWM`, Linux), if readable.
fn peak_rss_mib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Waits for `child` (killing it after `limit`), watching its peak memory: the output, the
/// largest peak seen (MiB; 0 where /proc is not readable) and the wall time.
fn wait_watching(mut child: Child, limit: Duration) -> (Output, f64, Duration) {
    let started = Instant::now();
    let mut peak: f64 = 0.0;
    while child.try_wait().unwrap().is_none() {
        if let Some(p) = peak_rss_mib(child.id()) {
            peak = peak.max(p);
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            panic!("still running after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let elapsed = started.elapsed();
    (child.wait_with_output().unwrap(), peak, elapsed)
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn a_client_that_stops_reading_ends_the_run_at_the_default_settings() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tag = tag("stuck-default");
    let cmd = client_cmd(&format!("--stuck-at 0 {tag}"));
    let args = [
        "run",
        "free_camera_square",
        "-c",
        "external",
        "--external-cmd",
        &cmd,
        "--duration",
        "2",
        "--save",
        "r.rrd",
        "--json",
        "r.json",
    ];
    let (o, _, elapsed) = wait_watching(spawn(&args, d), Duration::from_secs(60));
    assert_exit(&o, 0);
    assert!(elapsed < Duration::from_secs(30), "took {elapsed:?}");
    let run = &read_json(d, "r.json")["runs"][0];
    assert_eq!(run["end_reason"], "controller_unresponsive", "{run}");
    let detail = run["end_detail"].as_str().unwrap();
    assert!(detail.contains("wrote nothing for 10 s"), "{detail}");
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("stopped: the controller stopped answering"),
        "{stdout}"
    );
    assert!(assert_valid_rrd(&d.join("r.rrd")).has("/runs/external/error/norm_px"));
    assert_gone(&tag);
}

/// `free_camera_square` with a preset `stuck`: the client stops reading at its first
/// observation; a 1 ms step timeout makes the steps go on quickly, so that the observations
/// fill the pipe and the writer blocks; it is never declared unresponsive.
fn stuck_scene(dir: &Path, tag: &str) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut toml = std::fs::read_to_string(root.join("scenes/free_camera_square.toml")).unwrap();
    let command: Vec<String> = control::split_command(&client_cmd(&format!("--stuck-at 0 {tag}")))
        .unwrap()
        .iter()
        .map(|w| format!("{w:?}"))
        .collect();
    toml.push_str(&format!(
        "\n[controllers.stuck]\nkind = \"external\"\ncommand = [{}]\nstep_timeout_ms = 1\nunresponsive_secs = 600\n",
        command.join(", ")
    ));
    let path = dir.join("stuck.toml");
    std::fs::write(&path, toml).unwrap();
    path
}

#[test]
fn ctrl_c_with_a_stuck_client_exits_at_once_with_a_valid_recording() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tag = tag("stuck-ctrl-c");
    let scene = stuck_scene(d, &tag);
    let args = [
        "run",
        scene.to_str().unwrap(),
        "-c",
        "stuck",
        "--duration",
        "3000",
        "--save",
        "r.rrd",
        "--json",
        "r.json",
    ];
    let mut child = spawn(&args, d);
    // Long enough for the pipe to fill (a few hundred steps of 1 ms).
    std::thread::sleep(Duration::from_secs(2));
    assert!(child.try_wait().unwrap().is_none(), "ended early");
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let (o, _, after_signal) = wait_watching(child, Duration::from_secs(30));
    assert_exit(&o, 130);
    eprintln!("Ctrl-C with a stuck client: exited {after_signal:?} after the signal");
    assert!(
        after_signal < Duration::from_secs(2),
        "exited {after_signal:?} after Ctrl-C"
    );
    let stderr = text(&o.stderr);
    assert!(
        stderr.contains("the recording r.rrd is valid and holds everything up to it"),
        "{stderr}"
    );
    // The recording holds every step the run did before the signal (how many depends on
    // the machine's load: the count of 1 ms steps in 2 s is not fixed).
    let run = &read_json(d, "r.json")["runs"][0];
    assert_eq!(run["end_reason"], "interrupted");
    let steps = run["steps"].as_i64().unwrap();
    assert!(steps > 0, "{run}");
    assert_eq!(
        assert_valid_rrd(&d.join("r.rrd")).max_step,
        Some(steps - 1),
        "{run}"
    );
    assert_gone(&tag);
}

fn external_with(settings: control::ExternalSettings, prior: control::Prior) -> control::External {
    control::External::new("external", settings, prior).unwrap()
}

#[test]
fn a_step_never_blocks_on_a_client_that_stopped_reading() {
    let (scene, prior, px) = start("free_camera_square");
    let held = Readings::at_start(&scene, px);
    let obs = |step: u64| held.obs(step);
    let settings = control::ExternalSettings {
        command: control::split_command(&client_cmd("--stuck-at 1")).unwrap(),
        step_timeout_ms: 2,
        unresponsive_secs: 600.0,
        ..Default::default()
    };
    let mut c = external_with(settings, prior);
    let good = twist_of(&c.step(&obs(0)).command);
    let mut slowest = Duration::ZERO;
    let mut not_taken = 0;
    let mut seen: Vec<String> = Vec::new();
    // About 1 kB an observation: a 64 kB pipe is full after some 60 written (on a loaded
    // machine the writer may skip observations that a newer one replaced, so go on until
    // the full pipe has been seen 20 times, or 3000 steps).
    for step in 1..3000 {
        if not_taken >= 20 {
            break;
        }
        let t = Instant::now();
        let out = c.step(&obs(step));
        slowest = slowest.max(t.elapsed());
        assert_eq!(twist_of(&out.command), good, "step {step}: held");
        assert!(out.end_run.is_none());
        if out
            .events
            .iter()
            .any(|e| e.contains("not taken within 2 ms") && e.contains("does not read its input"))
        {
            not_taken += 1;
        } else if seen.len() < 5 {
            seen.extend(out.events.iter().map(|e| format!("step {step}: {e}")));
        }
    }
    assert!(
        slowest < Duration::from_millis(500),
        "a step took {slowest:?}"
    );
    assert!(
        not_taken >= 20,
        "{not_taken} steps saw the full pipe; the first others: {seen:#?}"
    );
    let t = Instant::now();
    drop(c);
    assert!(
        t.elapsed() < Duration::from_millis(500),
        "drop took {:?}",
        t.elapsed()
    );
}

#[test]
fn silence_ends_the_run_and_a_too_long_line_is_dropped_with_its_length() {
    let (scene, prior, px) = start("free_camera_square");
    let held = Readings::at_start(&scene, px);
    let obs = |step: u64| held.obs(step);
    let settings = control::ExternalSettings {
        command: control::split_command(&client_cmd("--long-line-at 1:2000000 --stuck-at 3"))
            .unwrap(),
        // Generous for a loaded machine: the 2 MB line must arrive within a step.
        step_timeout_ms: 2000,
        unresponsive_secs: 0.5,
        ..Default::default()
    };
    let mut c = external_with(settings, prior);
    let good = twist_of(&c.step(&obs(0)).command);
    let out = c.step(&obs(1));
    assert!(
        out.events.iter().any(|e| e
            .contains("a line of 2000000 bytes, longer than max_line_bytes (1048576), dropped")),
        "{:?}",
        out.events
    );
    assert_eq!(twist_of(&out.command), good);
    // Step 1's reply comes after the long line: stale at step 2, dropped; step 2's is used.
    let out = c.step(&obs(2));
    assert!(out.events.is_empty(), "{:?}", out.events);
    let started = Instant::now();
    let mut ended = None;
    for step in 3..100 {
        let out = c.step(&obs(step));
        if let Some(end) = out.end_run {
            ended = Some((step, end));
            break;
        }
    }
    let (step, end) = ended.expect("the silent client ends the run");
    assert_eq!(end.reason, EndReason::ControllerUnresponsive);
    assert!(
        end.message.contains("wrote nothing for 0.5 s"),
        "{}",
        end.message
    );
    assert!(end.message.contains("killed"), "{}", end.message);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "ended at step {step} after {:?}",
        started.elapsed()
    );
}

#[test]
fn an_endless_reply_line_keeps_memory_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 3 GiB without a newline at step 1, then the reply.
    let cmd = client_cmd("--long-line-at 1:3221225472");
    let args = [
        "run",
        "free_camera_square",
        "-c",
        "external",
        "--external-cmd",
        &cmd,
        "--duration",
        "0.5",
        "--json",
        "r.json",
        "--save",
        "r.rrd",
        "-q",
    ];
    let (o, peak_mib, elapsed) = wait_watching(spawn(&args, d), Duration::from_secs(120));
    assert_exit(&o, 0);
    eprintln!("3 GiB reply line: peak {peak_mib:.0} MiB, {elapsed:?}");
    assert!(peak_mib <= 256.0, "peak {peak_mib:.0} MiB");
    let run = &read_json(d, "r.json")["runs"][0];
    assert_eq!(run["end_reason"], "completed", "{run}");
    assert_valid_rrd(&d.join("r.rrd"));
}

#[test]
fn a_long_recorded_run_keeps_memory_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = [
        "run",
        "han2024_2dof",
        "-c",
        "ibvs",
        "--duration",
        "3000",
        "--save",
        "long.rrd",
        "-q",
    ];
    let (o, peak_mib, elapsed) = wait_watching(spawn(&args, d), Duration::from_secs(300));
    assert_exit(&o, 0);
    let mib = d.join("long.rrd").metadata().unwrap().len() as f64 / (1 << 20) as f64;
    eprintln!("recorded 3000 s run: peak {peak_mib:.0} MiB for a {mib:.0} MiB file, {elapsed:?}");
    assert!(peak_mib <= 200.0, "peak {peak_mib:.0} MiB");
}

#[test]
fn an_unreachable_viewer_is_named_once() {
    let dir = tempfile::tempdir().unwrap();
    let o = crate::cli::servoscope(
        &[
            "run",
            "--connect",
            "rerun+http://127.0.0.1:9/proxy",
            "--duration",
            "0.1",
        ],
        dir.path(),
    );
    let stderr = text(&o.stderr);
    assert_ne!(o.status.code(), Some(0), "{stderr}");
    assert_eq!(
        stderr.matches("no Rerun viewer is listening").count(),
        1,
        "{stderr}"
    );
}
