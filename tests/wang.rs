//! Wang et al. (TP model + quasi-min-max MPC): the LMI controllers on the wang scenes.

use servoscope::control;
use servoscope::experiment::wang::oscillation_px;
use servoscope::report::summarize;
use servoscope::scene;
use servoscope::sim::{self, RunSpec};
use servoscope::telemetry::RunTrace;

/// Prints a run step by step (scratch probe; `--ignored --nocapture`).
#[test]
#[ignore]
fn probe() {
    let path = std::env::var("PROBE_SCENE").unwrap_or("wang_sim".into());
    let kind = std::env::var("PROBE_KIND").unwrap_or("qmm_mpc".into());
    let scene = scene::load(&path).unwrap();
    let spec = RunSpec {
        controller: control::resolve(&kind, &scene.controller_presets).unwrap(),
        seed: 1,
        duration_secs: std::env::var("PROBE_SECS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(scene.task.duration_secs),
    };
    let trace = sim::run_headless(&scene, &spec).unwrap();
    for (k, r) in trace.rows.iter().enumerate() {
        if k % 5 == 0 || k + 1 == trace.rows.len() || r.features_out_of_view > 0 {
            println!(
                "{:6.2} e {:8.2} miss {} out {} {:?} tw {:?}",
                r.sim_time_secs,
                r.error_norm_px,
                r.features_missing,
                r.features_out_of_view,
                r.solver
                    .as_ref()
                    .map(|s| (s.status.clone(), s.iterations, s.time_us as u64)),
                r.camera_twist
                    .map(|t| t.map(|v| (v * 1000.0).round() / 1000.0))
            );
        }
    }
    println!("final {:.3}", trace.final_error_px);
}

fn run(scene_name: &str, kind: &str, extra: &[(&str, toml::Value)], secs: f64) -> RunTrace {
    let scene = scene::load(scene_name).unwrap();
    let mut controller = control::resolve(kind, &scene.controller_presets).unwrap();
    for (k, v) in extra {
        controller.settings.insert(k.to_string(), v.clone());
    }
    let spec = RunSpec {
        controller,
        seed: 1,
        duration_secs: secs,
    };
    sim::run_headless(&scene, &spec).unwrap()
}

/// (18): every applied camera twist is within the input bound, and every LMI was solved.
#[test]
fn qmm_mpc_applies_inputs_within_the_bound_in_every_step() {
    for (kind, speed, rate) in [("qmm_mpc", 0.05, 0.2), ("qmm_mpc_nominal", 0.08, 0.3)] {
        let trace = run(
            "wang_sim",
            kind,
            &[
                ("max_speed_m_s", toml::Value::Float(speed)),
                ("max_rate_rad_s", toml::Value::Float(rate)),
            ],
            2.0,
        );
        assert_eq!(trace.rows.len(), 50);
        let bounds = [speed, speed, speed, rate, rate, rate];
        let mut at_bound = 0;
        for row in &trace.rows {
            let twist = row.camera_twist.expect("qmm_mpc records its twist");
            for l in 0..6 {
                assert!(
                    twist[l].abs() <= bounds[l] + 1e-12,
                    "{kind} t {}: {twist:?}",
                    row.sim_time_secs
                );
                if twist[l].abs() > 0.999 * bounds[l] {
                    at_bound += 1;
                }
            }
            let s = row.solver.as_ref().expect("solver stats");
            assert_eq!(s.status, "solved", "{kind} t {}", row.sim_time_secs);
        }
        // The bound is active (the approach speed saturates), so the check is not vacuous.
        assert!(at_bound > 10, "{kind}: the bound was never reached");
    }
}

/// The target on `wang_sim` (docs/wang.md): with Â at the uncertainty bound, 1/z = 16 and ±5 px
/// noise, qmm_mpc ends within the noise level and oscillates less over the last second than
/// qmm_mpc_nominal. The noise level: ±5 px per coordinate on 8 coordinates is at most
/// 5·√8 = 14.1 px in ‖e‖ (RMS 8.2 px). Measured: qmm_mpc final 8.61 px, oscillation 9.95 px;
/// qmm_mpc_nominal 119.35 px, 114.87 px (it has not converged after 10 s).
#[test]
fn qmm_mpc_converges_on_wang_sim_to_the_noise_level_with_less_oscillation_than_nominal() {
    let noise_norm_max = 5.0 * 8f64.sqrt();
    let robust = run("wang_sim", "qmm_mpc", &[], 10.0);
    let nominal = run("wang_sim", "qmm_mpc_nominal", &[], 10.0);
    let (osc_r, osc_n) = (oscillation_px(&robust), oscillation_px(&nominal));
    assert!(
        robust.final_error_px < noise_norm_max && osc_r < noise_norm_max,
        "qmm_mpc final {:.2} px, oscillation {osc_r:.2} px",
        robust.final_error_px
    );
    assert!(
        osc_r < osc_n,
        "oscillation: qmm_mpc {osc_r:.2} px, nominal {osc_n:.2} px"
    );
    // It starts 196 px away.
    assert!(robust.rows[0].error_norm_px > 150.0);
}

/// The IRB120 tasks (an arm, joint velocities from the camera twist): all three converge
/// (3 px tolerance) with no constraint violation (out of view or joint limit).
#[test]
fn qmm_mpc_completes_the_three_irb120_tasks_without_violations() {
    for name in [
        "wang_irb120_task1",
        "wang_irb120_task2",
        "wang_irb120_task3",
    ] {
        let scene = scene::load(name).unwrap();
        let trace = run(name, "qmm_mpc", &[], scene.task.duration_secs);
        let summary = summarize(&trace);
        assert!(
            summary.converged,
            "{name}: final {:.2} px",
            trace.final_error_px
        );
        assert_eq!(summary.constraint_violations, 0, "{name}");
        assert!(trace
            .rows
            .iter()
            .all(|r| r.solver.as_ref().is_some_and(|s| s.status == "solved")));
    }
}

/// A bound that cannot hold (e_max = 0.5 px while the error is 196 px) makes the LMIs
/// infeasible: the step says so in an event and is solved again without (20)–(21), and the
/// run goes on.
#[test]
fn an_infeasible_output_bound_degrades_with_an_event() {
    let scene = scene::load("wang_sim").unwrap();
    let mut controller = control::resolve("qmm_mpc", &scene.controller_presets).unwrap();
    controller
        .settings
        .insert("max_error_px".into(), toml::Value::Float(0.5));
    let spec = RunSpec {
        controller,
        seed: 1,
        duration_secs: 0.2,
    };
    let (trace, events) = crate::sim::run_with_events(&scene, &spec);
    assert_eq!(trace.rows.len(), 5);
    let dropped = events
        .iter()
        .filter(|e| e.contains("(20)-(21): infeasible; solved again without it"))
        .count();
    assert_eq!(dropped, 5, "{events:?}");
    assert!(
        events.iter().any(|e| e.starts_with("TP model: 5 vertices")),
        "{events:?}"
    );
    assert!(trace
        .rows
        .iter()
        .all(|r| r.solver.as_ref().is_some_and(|s| s.status == "solved")));
    // Without the bound the camera still moves (it approaches the target).
    assert!(trace
        .rows
        .iter()
        .all(|r| r.camera_twist.is_some_and(|t| t[2].abs() > 0.01)));
}

/// The nominal model collapses 1/z, kx and ky to the believed values: a different polytope
/// (3 vertices on wang_sim, against the robust model's 5), and bad settings are refused.
#[test]
fn the_nominal_polytope_and_settings_validation() {
    use servoscope::experiment::wang::vertices;
    let scene = scene::load("wang_sim").unwrap();
    let robust = control::resolve("qmm_mpc", &scene.controller_presets).unwrap();
    let nominal = control::resolve("qmm_mpc_nominal", &scene.controller_presets).unwrap();
    assert_eq!(vertices(&scene, &robust).unwrap(), 5);
    assert_eq!(vertices(&scene, &nominal).unwrap(), 3);
    for (key, value) in [
        (
            "omega_fx_px",
            toml::Value::Array(vec![500.0.into(), 350.0.into()]),
        ),
        ("max_speed_m_s", toml::Value::Float(-1.0)),
        ("design_runs", toml::Value::Integer(3)),
    ] {
        let mut bad = robust.clone();
        bad.settings.insert(key.into(), value);
        let spec = RunSpec {
            controller: bad,
            seed: 1,
            duration_secs: 0.1,
        };
        let err = sim::build_controller(&scene, &spec).err().expect("refused");
        assert!(err.to_string().contains(key), "{key}: {err}");
    }
}

/// `experiment wang` at a small size: rows with the fields of docs/wang.md, the vertex counts, the
/// recordings; `tp vertices --json` prints and writes the design, vertices and errors.
#[test]
fn the_experiment_and_tp_vertices_write_their_json() {
    use servoscope::experiment::{wang, Context, Outcome};
    let dir = tempfile::tempdir().unwrap();
    let sinks = servoscope::record::SinkOptions {
        save: Some(dir.path().join("w.rrd")),
        ..Default::default()
    };
    let stop = std::sync::atomic::AtomicBool::new(false);
    let ctx = Context {
        recording: Some(&sinks),
        ..Context::quiet(&stop)
    };
    let settings = wang::WangSettings {
        scenes: vec!["wang_irb120_task2".into()],
        duration_secs: Some(0.4),
        ..Default::default()
    };
    let mut out = wang::run(&ctx, &settings).unwrap();
    servoscope::experiment::close_recordings(&mut out);
    assert!(out.meta().record_error.is_none() && !out.meta().interrupted);
    let json = out.json();
    let rows = json["table"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, kind) in rows.iter().zip(["qmm_mpc", "qmm_mpc_nominal"]) {
        assert_eq!(row["scene"], "wang_irb120_task2");
        assert_eq!(row["controller"], kind);
        for key in [
            "vertices",
            "final_error_px",
            "converged",
            "constraint_violations",
            "step_time_us_median",
            "oscillation_px",
        ] {
            assert!(row.get(key).is_some(), "missing {key}: {row}");
        }
        assert!(row["vertices"].as_u64().unwrap() >= 2);
    }
    for run in json["runs"].as_array().unwrap() {
        crate::cli::assert_run_contract(run);
    }
    assert_eq!(json["details"]["tp_vertices"]["uniform_design"], 5);
    assert_eq!(json["details"]["tp_vertices"]["classic"], 162);
    assert_eq!(
        out.meta().recordings,
        vec![dir.path().join("w-wang_irb120_task2.rrd")]
    );
    assert!(
        dir.path()
            .join("w-wang_irb120_task2.rrd")
            .metadata()
            .unwrap()
            .len()
            > 1000
    );

    let o = crate::cli::servoscope(&["tp", "vertices", "--json", "tp.json"], dir.path());
    crate::cli::assert_exit(&o, 0);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("vertices: 5 (paper: 5)") && out.contains("162"),
        "{out}"
    );
    let tp: serde_json::Value = crate::cli::read_json(dir.path(), "tp.json");
    assert_eq!(tp["vertices"], 5);
    assert_eq!(
        tp["vertex_jacobians_row_major"].as_array().unwrap().len(),
        5
    );
    assert!(tp["reconstruction_design"]["min_weight"].as_f64().unwrap() >= 0.0);
    // The Ω of a scene's preset (the IRB120 camera): still a convex polytope.
    let o = crate::cli::servoscope(
        &[
            "tp",
            "vertices",
            "--scene",
            "wang_irb120_task1",
            "--json",
            "irb.json",
        ],
        dir.path(),
    );
    crate::cli::assert_exit(&o, 0);
    let irb: serde_json::Value = crate::cli::read_json(dir.path(), "irb.json");
    assert_eq!(irb["omega"][3][0], 912.0);
    assert!(irb["reconstruction_design"]["min_weight"].as_f64().unwrap() >= 0.0);
    let o = crate::cli::servoscope(
        &[
            "tp",
            "vertices",
            "--scene",
            "wang_sim",
            "--controller",
            "ibvs",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    let o = crate::cli::servoscope(&["tp", "vertices", "--m", "1"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    let o = crate::cli::servoscope(&["experiment", "wang", "--scene", "nope"], dir.path());
    assert_eq!(o.status.code(), Some(2));
}

/// On he2022_task1's wide field of view (normalised coordinates up to 0.8) with the default
/// Ω (9 vertices), the LMIs with the output bound (20)–(21) fail on some steps (measured
/// 2026-12-16): such a step solves again without the bound and says so, and the
/// camera still converges (measured: 775 px at the start, 3.6 px after 1 s). Before the
/// crate's own SVD and checked eigensolver backed clarabel's routines, some steps failed the robust LMI
/// altogether; that second fallback is tested on an unsolvable robust LMI in
/// `control::qmm_mpc`'s unit tests.
#[test]
fn a_failing_output_bound_degrades_to_the_lmis_without_it() {
    let scene = scene::load("he2022_task1").unwrap();
    let spec = RunSpec {
        controller: control::resolve("qmm_mpc", &scene.controller_presets).unwrap(),
        seed: 1,
        duration_secs: 1.0,
    };
    let (trace, events) = crate::sim::run_with_events(&scene, &spec);
    let degraded = events
        .iter()
        .filter(|e| e.contains("solved again without it"))
        .count();
    assert!(degraded >= 1, "no degraded step: {events:?}");
    assert!(trace.rows[0].error_norm_px > 700.0);
    assert!(
        trace.final_error_px < 10.0,
        "final {:.2} px",
        trace.final_error_px
    );
}
