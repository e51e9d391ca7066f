//! External controllers over the line protocol, with the Rust client
//! `examples/external_ibvs.rs` (built by `cargo test` with the other examples): the same
//! commands as the built-in `ibvs`, and every failure mode handled without losing the run.

use crate::cli::{assert_exit, read_json, servoscope};
use servoscope::control::{self, Command, Controller, Observation};
use servoscope::math::{DVec, Vec2};
use servoscope::scene;
use std::path::PathBuf;

/// The example `name`, next to this test binary's directory (`target/<profile>/examples`).
pub(crate) fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(|d| d.parent()).unwrap();
    let path = dir
        .join("examples")
        .join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.exists(),
        "{} is missing: `cargo test` builds the examples (or run `cargo build --example {name}` in this profile)",
        path.display()
    );
    path
}

/// The Rust client.
pub(crate) fn client() -> PathBuf {
    example("external_ibvs")
}

#[test]
fn the_custom_controller_example_runs_beside_ibvs_and_records() {
    let dir = tempfile::tempdir().unwrap();
    let o = std::process::Command::new(example("custom_controller"))
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("jacobian_transpose") && stdout.contains("ibvs"),
        "{stdout}"
    );
    let rrd = servoscope::record::read_rrd(&dir.path().join("custom_controller.rrd")).unwrap();
    assert!(rrd.complete);
    assert!(rrd
        .entity_paths
        .contains("/runs/jacobian_transpose/error/norm_px"));
}

pub(crate) fn client_cmd(extra: &str) -> String {
    format!("{} {extra}", client().display()).trim().to_string()
}

/// `compare free_camera_square --controllers ibvs,external` with `cmd`, recorded to `c.rrd`
/// in `dir`: the results JSON.
fn beside_ibvs(dir: &std::path::Path, cmd: &str) -> serde_json::Value {
    let o = servoscope(
        &[
            "compare",
            "free_camera_square",
            "--controllers",
            "ibvs,external",
            "--external-cmd",
            cmd,
            "--json",
            "c.json",
            "--save",
            "c.rrd",
            "-q",
        ],
        dir,
    );
    assert_exit(&o, 0);
    read_json(dir, "c.json")
}

#[test]
fn the_rust_client_gives_the_builtin_ibvs_commands() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let doc = beside_ibvs(d, &client_cmd(""));
    let run = |name: &str| {
        doc["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["controller"] == name)
            .unwrap_or_else(|| panic!("no run {name}"))
            .clone()
    };
    let (builtin, external) = (run("ibvs"), run("external"));
    let e = |r: &serde_json::Value| r["final_error_px"].as_f64().unwrap();
    assert!(e(&builtin) < 0.5, "{builtin}");
    assert!(
        (e(&builtin) - e(&external)).abs() < 1e-9,
        "built-in {} px, external {} px",
        e(&builtin),
        e(&external)
    );
    assert_eq!(builtin["settle_time_secs"], external["settle_time_secs"]);
    assert_eq!(external["end_reason"], "completed");
    let rrd = servoscope::record::read_rrd(&d.join("c.rrd")).unwrap();
    assert!(rrd.complete);
    // The client's named scalar goes into the recording under the run.
    assert!(
        rrd.entity_paths
            .iter()
            .any(|p| p.starts_with("/runs/external/") && p.contains("error_norm_px")),
        "{:?}",
        rrd.entity_paths
    );
}

#[test]
fn a_named_external_run_sits_beside_the_kmpc_on_a_torque_arm() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cmd = format!("mine={}", client_cmd(""));
    let o = servoscope(
        &[
            "compare",
            "han2024_2dof",
            "--controllers",
            "arkf_kmpc,external:mine",
            "--external-cmd",
            &cmd,
            "--json",
            "h.json",
            "-q",
        ],
        d,
    );
    assert_exit(&o, 0);
    let doc = read_json(d, "h.json");
    let names: Vec<&str> = doc["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["controller"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["arkf_kmpc", "mine"]);
    assert_eq!(doc["runs"][1]["controller_kind"], "external");
    // Joint velocities on a torque arm, tracked by its joint servo: it converges.
    assert!(doc["runs"][1]["converged"].as_bool().unwrap(), "{doc}");
}

/// `run free_camera_square` with the Rust client misbehaving as `client_flags`, writing
/// `r.json` and `r.rrd` in `dir`, plus `extra` arguments.
fn run_misbehaving(
    dir: &std::path::Path,
    client_flags: &str,
    extra: &[&str],
) -> std::process::Output {
    let cmd = client_cmd(client_flags);
    let mut args = vec![
        "run",
        "free_camera_square",
        "-c",
        "external",
        "--external-cmd",
        &cmd,
        "--json",
        "r.json",
        "--save",
        "r.rrd",
    ];
    args.extend_from_slice(extra);
    servoscope(&args, dir)
}

#[test]
fn a_child_that_exits_ends_the_run_and_keeps_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = run_misbehaving(d, "--exit-at 5", &[]);
    assert_exit(&o, 0);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("the controller could not go on"),
        "{stdout}"
    );
    let run = &read_json(d, "r.json")["runs"][0];
    assert_eq!(run["end_reason"], "controller_ended");
    assert_eq!(run["steps"], 6, "steps 0..=5, the last one held");
    let rrd = servoscope::record::read_rrd(&d.join("r.rrd")).unwrap();
    assert!(rrd.complete);
    assert_eq!(rrd.max_step, Some(5));
}

#[test]
fn bad_replies_in_a_recorded_run_keep_it_going_and_the_recording_valid() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = run_misbehaving(
        d,
        "--garbage-at 3 --wrong-size-at 4",
        &["--duration", "1", "-q"],
    );
    assert_exit(&o, 0);
    let run = &read_json(d, "r.json")["runs"][0];
    assert_eq!(run["end_reason"], "completed");
    assert_eq!(run["steps"], 100);
    let rrd = servoscope::record::read_rrd(&d.join("r.rrd")).unwrap();
    assert!(rrd.complete);
    assert_eq!(rrd.max_step, Some(99));
}

#[test]
fn commands_that_do_not_start_or_do_not_answer_are_input_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let fails = |args: &[&str], says: &str| {
        let o = servoscope(args, d);
        assert_exit(&o, 2);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(!d
            .join("servoscope-free_camera_square-external.rrd")
            .exists());
    };
    let run = ["run", "free_camera_square", "-c"];
    let with = |c: &str, cmd: &str| -> Vec<String> {
        run.iter()
            .map(|s| s.to_string())
            .chain([c.to_string(), "--external-cmd".into(), cmd.to_string()])
            .collect()
    };
    let v = with("external", "no-such-program-anywhere");
    fails(
        &v.iter().map(String::as_str).collect::<Vec<_>>(),
        "cannot start",
    );
    let v = with("external:mine", "true");
    fails(
        &v.iter().map(String::as_str).collect::<Vec<_>>(),
        "has no command",
    );
    // Exits at once: whether the prior's write or the wait for `ready` notices first, the
    // message names the program and its exit status.
    let v = with("external:mine", "mine=true");
    fails(&v.iter().map(String::as_str).collect::<Vec<_>>(), "`true`");
    fails(
        &v.iter().map(String::as_str).collect::<Vec<_>>(),
        "exit status: 0",
    );
    fails(
        &["run", "free_camera_square", "-c", "external"],
        "no program given",
    );
    fails(
        &["run", "free_camera_square", "--external-cmd", "true"],
        "no run names it",
    );
}

/// The prior of `scene` and the start observation, for driving a controller by hand.
pub(crate) fn start(scene_name: &str) -> (scene::Scene, control::Prior, Vec<Option<Vec2>>) {
    let scene = scene::load(scene_name).unwrap();
    let prior = servoscope::sim::prior_from_scene(&scene);
    // Pixels near the goal: the client answers with a small twist.
    let px = scene
        .task
        .desired_px
        .iter()
        .map(|p| Some(p + Vec2::new(5.0, -3.0)))
        .collect();
    (scene, prior, px)
}

fn external(extra: &str, step_timeout_ms: u64, prior: control::Prior) -> Box<dyn Controller> {
    let settings = control::ExternalSettings {
        command: control::split_command(&client_cmd(extra)).unwrap(),
        step_timeout_ms,
        ..Default::default()
    };
    Box::new(control::External::new("external", settings, prior).unwrap())
}

/// Joint readings at the scene's start and fixed pixels, observed at any step (10 ms apart).
pub(crate) struct Readings {
    q: DVec,
    qd: DVec,
    px: Vec<Option<Vec2>>,
}

impl Readings {
    pub(crate) fn at_start(scene: &scene::Scene, px: Vec<Option<Vec2>>) -> Self {
        let q = scene.task.q_init.clone();
        let qd = DVec::zeros(q.len());
        Self { q, qd, px }
    }

    pub(crate) fn obs(&self, step: u64) -> Observation<'_> {
        Observation {
            step,
            time_secs: step as f64 * 0.01,
            features_px: &self.px,
            q: &self.q,
            qd: &self.qd,
            true_jacobian: None,
        }
    }
}

pub(crate) fn twist_of(c: &Command) -> [f64; 6] {
    match c {
        Command::CameraTwist(t) => {
            let mut a = [0.0; 6];
            a.copy_from_slice(t.as_slice());
            a
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_late_and_wrong_size_replies_hold_the_previous_command_with_an_event() {
    let (scene, prior, px) = start("free_camera_square");
    let held = Readings::at_start(&scene, px);
    let obs = |step: u64| held.obs(step);
    let mut c = external(
        "--garbage-at 1 --wrong-size-at 2 --sleep-at 3:1500",
        1000,
        prior,
    );
    let first = c.step(&obs(0));
    assert!(first.events.is_empty(), "{:?}", first.events);
    let good = twist_of(&first.command);
    assert!(good.iter().any(|v| v.abs() > 1e-6));
    for (step, says) in [
        (1, "not JSON"),
        (2, "has 7 entries"),
        (3, "no reply within 1000 ms"),
    ] {
        let out = c.step(&obs(step));
        assert_eq!(
            twist_of(&out.command),
            good,
            "step {step}: the previous command"
        );
        assert!(
            out.events
                .iter()
                .any(|e| e.contains(says) && e.contains("holding the previous command")),
            "step {step}: {:?}",
            out.events
        );
        assert!(out.end_run.is_none());
    }
    // Step 3's late reply arrives during step 4 (at 1.5 s, step 4's deadline at 2 s):
    // it is recognised by its step and dropped, and step 4's reply is used.
    let out = c.step(&obs(4));
    assert!(out.events.is_empty(), "{:?}", out.events);
    assert_eq!(twist_of(&out.command), good);
    assert!(out.scalars.iter().any(|(n, _)| n == "error_norm_px"));
}

/// The keys of `schema_def` (required, and every property) against `message`'s, nested one
/// level into object-valued properties that declare their own.
fn assert_matches_schema(schema: &serde_json::Value, def: &str, message: &serde_json::Value) {
    let d = &schema["$defs"][def];
    let check = |d: &serde_json::Value, m: &serde_json::Value, at: &str| {
        let obj = m
            .as_object()
            .unwrap_or_else(|| panic!("{at}: not an object"));
        let props = d["properties"].as_object().unwrap();
        for r in d["required"].as_array().unwrap() {
            assert!(obj.contains_key(r.as_str().unwrap()), "{at}: `{r}` missing");
        }
        for k in obj.keys() {
            assert!(props.contains_key(k), "{at}: `{k}` is not in the schema");
        }
    };
    check(d, message, def);
    for (k, p) in d["properties"].as_object().unwrap() {
        if p.get("properties").is_some() {
            check(p, &message[k], &format!("{def}.{k}"));
        }
    }
    if let Some(c) = d["properties"].get("type").and_then(|t| t.get("const")) {
        assert_eq!(&message["type"], c);
    }
}

#[test]
fn the_messages_match_the_json_schema_in_the_docs() {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("docs/external-controller.schema.json"),
    )
    .unwrap();
    let schema: serde_json::Value = serde_json::from_str(&text).expect("the schema is JSON");
    for name in ["han2024_2dof", "free_camera_square", "wang_sim"] {
        let (scene, prior, px) = start(name);
        let prior_msg = control::prior_message("external", &prior);
        assert_matches_schema(&schema, "prior", &prior_msg);
        assert_eq!(prior_msg["protocol"], control::PROTOCOL_VERSION);
        let q = scene.task.q_init.clone();
        let qd = DVec::zeros(q.len());
        let mut px = px;
        px[0] = None; // a feature not visible is null
        let obs = Observation {
            step: 3,
            time_secs: 0.03,
            features_px: &px,
            q: &q,
            qd: &qd,
            true_jacobian: None,
        };
        let obs_msg = control::observation_message(&prior, &obs);
        assert_matches_schema(&schema, "observation", &obs_msg);
        assert!(obs_msg["features_px"][0].is_null());
        assert_eq!(obs_msg["camera_jacobian"].as_array().unwrap().len(), 6);
        assert_eq!(
            obs_msg["camera_jacobian"][0].as_array().unwrap().len(),
            prior.kinematics.dof()
        );
    }
    // The replies the clients send.
    for reply in [
        serde_json::json!({"type": "command", "step": 0, "qd": [0.1, 0.2], "scalars": {"g": 1.0}}),
        serde_json::json!({"type": "command", "twist": [0, 0, 0, 0, 0, 0], "note": "n"}),
    ] {
        assert_matches_schema(&schema, "command", &reply);
    }
}

#[test]
fn a_scene_defined_external_run_goes_through_the_noise_study_like_the_builtin() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut text = scene::bundled_scene_source("free_camera_square")
        .unwrap()
        .to_string();
    text.push_str(&format!(
        "\n[controllers.mine]\nkind = \"external\"\ncommand = [{:?}]\nstep_timeout_ms = 20000\n",
        client().display().to_string()
    ));
    std::fs::write(d.join("fcs.toml"), text).unwrap();
    let o = servoscope(
        &[
            "experiment",
            "noise",
            "--scene",
            "fcs.toml",
            "--controllers",
            "ibvs,mine",
            "--sigmas",
            "0,0.5",
            "--seeds",
            "2",
            "--duration",
            "4",
            "--json",
            "n.json",
            "-q",
        ],
        d,
    );
    assert_exit(&o, 0);
    let doc = read_json(d, "n.json");
    let rows = doc["table"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    // The same law over the protocol: the same runs, under noise too.
    for sigma in [0.0, 0.5] {
        let row = |c: &str| {
            rows.iter()
                .find(|r| r["controller"] == c && r["sigma_px"] == sigma)
                .unwrap()
                .clone()
        };
        let (b, m) = (row("ibvs"), row("mine"));
        for key in [
            "final_error_px_median",
            "final_error_px_p90",
            "converged_fraction",
        ] {
            let (x, y) = (b[key].as_f64().unwrap(), m[key].as_f64().unwrap());
            assert!((x - y).abs() < 1e-9, "σ {sigma} {key}: {x} vs {y}");
        }
    }
}

#[test]
fn the_python_client_gives_the_builtin_ibvs_result_where_python_is_installed() {
    let python_ok = std::process::Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !python_ok {
        eprintln!("no python3 on this machine: the Python client is not run (the Rust client's tests still are)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/external_ibvs.py");
    let doc = beside_ibvs(d, &format!("python3 {:?}", script.display().to_string()));
    let e = |i: usize| doc["runs"][i]["final_error_px"].as_f64().unwrap();
    // Its own least squares (normal equations), not servoscope's SVD: equal to round-off.
    assert!(
        (e(0) - e(1)).abs() < 1e-9,
        "built-in {} px, Python {} px",
        e(0),
        e(1)
    );
    assert_eq!(doc["runs"][1]["end_reason"], "completed");
}
