//! The Koopman MPC kinds on the 2-DOF arm: convergence, the torque and torque-rate bounds on
//! every applied command, the visibility constraint, and softening when it cannot hold.

use servoscope::control;
use servoscope::report::summarize;
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, RunSpec};
use servoscope::telemetry::RunTrace;
use std::sync::atomic::AtomicBool;

/// Runs `kind` with extra settings; returns the trace and every event message.
fn run(
    scene: &Scene,
    kind: &str,
    extra: &[(&str, toml::Value)],
    duration_secs: f64,
) -> (RunTrace, Vec<String>) {
    let mut resolved = control::resolve(kind, &scene.controller_presets).unwrap();
    for (k, v) in extra {
        resolved.settings.insert(k.to_string(), v.clone());
    }
    let spec = RunSpec {
        controller: resolved,
        seed: 1,
        duration_secs,
    };
    crate::sim::run_with_events(scene, &spec)
}

fn assert_torque_bounds(trace: &RunTrace, tau_max: f64, rate_max: f64) {
    let mut prev = vec![0.0; 2];
    for (k, row) in trace.rows.iter().enumerate() {
        for (j, t) in row.tau_nm.iter().enumerate() {
            assert!(
                t.is_finite() && t.abs() <= tau_max + 1e-9,
                "step {k} joint {j}: τ = {t}"
            );
            assert!(
                (t - prev[j]).abs() <= rate_max + 1e-9,
                "step {k} joint {j}: Δτ = {}",
                t - prev[j]
            );
        }
        prev.clone_from(&row.tau_nm);
    }
}

#[test]
fn the_kmpc_kinds_converge_on_the_2dof_arm_within_the_torque_bounds() {
    let scene = scene::load("han2024_2dof").unwrap();
    for kind in ["arkf_kmpc", "arkf_kmpc_of", "kf_kmpc"] {
        let (trace, _) = run(&scene, kind, &[], 6.0);
        let s = summarize(&trace);
        assert!(s.converged, "{kind}: final {} px", s.final_error_px);
        assert!(s.final_error_px <= 4.0, "{kind}");
        assert_eq!(s.constraint_violations, 0, "{kind}");
        assert_eq!(s.saturation_count, 0, "{kind}: the plant never had to clip");
        let solver = s.solver.as_ref().expect("solver statistics in the summary");
        assert_eq!(solver.not_solved_steps, 0, "{kind}");
        assert!(solver.time_us.median > 0.0);
        assert_torque_bounds(&trace, 10.0, 0.5);
    }
}

#[test]
fn the_exact_qp_shortcuts_agree_with_clarabel_in_closed_loop() {
    // Warm active set, constraint generation and the dual active set on (default) vs
    // clarabel on every full QP.
    // Each QP agrees to clarabel's own accuracy (~1e-7 N·m here, the unit tests in
    // `control::mpc::qp` compare single QPs); the closed loop (ARKF, arm) then amplifies
    // those differences slowly (to 1e-3 N·m after ~35 steps), so the first steps are
    // compared tightly and then the end result.
    let scene = scene::load("han2024_2dof").unwrap();
    let (fast, _) = run(&scene, "arkf_kmpc", &[], 6.0);
    let off = [
        ("qp_warm_active_set", toml::Value::Boolean(false)),
        ("qp_constraint_generation", toml::Value::Boolean(false)),
        ("qp_dual_active_set", toml::Value::Boolean(false)),
    ];
    let (full, _) = run(&scene, "arkf_kmpc", &off, 6.0);
    let (s_fast, s_full) = (summarize(&fast), summarize(&full));
    assert!(s_full.solver.as_ref().unwrap().iterations_median >= 1.0);
    assert!(s_fast.converged && s_full.converged);
    assert_eq!(fast.rows.len(), full.rows.len());
    for (k, (a, b)) in fast.rows.iter().zip(&full.rows).take(10).enumerate() {
        for (x, y) in a.tau_nm.iter().zip(b.tau_nm.iter()) {
            assert!((x - y).abs() < 1e-6, "step {k}: {x} vs {y} N·m");
        }
    }
    let (e_fast, e_full) = (s_fast.final_error_px, s_full.final_error_px);
    // Measured: 0.089400 vs 0.089401 px.
    assert!((e_fast - e_full).abs() < 1e-3, "{e_fast} vs {e_full} px");
}

#[test]
fn the_visibility_constraint_keeps_the_features_in_the_image() {
    // Desired square moved up by 400 px: feature 0's goal (v ≈ −22 px) lies outside the image.
    let mut scene = scene::load("han2024_2dof").unwrap();
    for d in &mut scene.task.desired_px {
        d.y -= 400.0;
    }
    let (free, _) = run(&scene, "arkf_kmpc", &[("visibility", false.into())], 4.0);
    let lost = free
        .rows
        .iter()
        .filter(|r| r.features_out_of_view > 0)
        .count();
    assert!(
        lost > 0,
        "without the constraint a feature leaves the image"
    );
    // The prediction uses the estimated L̂ (10–20 % off at first), so the true features
    // move faster than predicted; a 30 px margin absorbs that. At 0 px (the paper's bounds)
    // the first-step prediction, which no torque can change, crosses the border before the
    // QP reacts, visibility is softened and a feature escapes (docs/han2024.md: ARKF-KMPC).
    let (kept, events) = run(
        &scene,
        "arkf_kmpc",
        &[("visibility_margin_px", 30.0.into())],
        4.0,
    );
    assert!(
        events.iter().any(|e| e.contains("softened")),
        "the constraint was active"
    );
    let lost = kept
        .rows
        .iter()
        .filter(|r| r.features_out_of_view > 0)
        .count();
    assert_eq!(
        lost, 0,
        "with the constraint every feature stays in the image"
    );
    assert_torque_bounds(&kept, 10.0, 0.5);
}

#[test]
fn an_infeasible_visibility_constraint_is_softened_with_an_event() {
    // A 450 px margin: the features start where no torque can satisfy it.
    let scene = scene::load("han2024_2dof").unwrap();
    let (trace, events) = run(
        &scene,
        "arkf_kmpc",
        &[("visibility_margin_px", 450.0.into())],
        0.5,
    );
    assert!(
        events.iter().any(|e| e.contains("softened")),
        "{:?}",
        &events[..events.len().min(5)]
    );
    assert_torque_bounds(&trace, 10.0, 0.5);
    assert!(trace.rows.iter().all(|r| r.error_norm_px.is_finite()));
}

#[test]
fn kmpc_needs_a_torque_controlled_arm() {
    let scene = scene::load("free_camera_square").unwrap();
    let spec = RunSpec {
        controller: control::resolve("arkf_kmpc", &scene.controller_presets).unwrap(),
        seed: 1,
        duration_secs: 1.0,
    };
    let err = sim::build_controller(&scene, &spec).err().expect("refused");
    assert!(
        err.to_string().contains("torque-controlled") || err.to_string().contains("dynamics"),
        "{err}"
    );
    let names = control::applicable(
        &scene.controller_presets,
        &control::Kinematics::new(scene.robot.clone()),
    );
    assert!(!names.iter().any(|n| n.contains("kmpc")), "{names:?}");
}

#[test]
fn the_kinematic_baselines_converge_and_the_pid_respects_the_torque_bounds() {
    let scene = scene::load("han2024_2dof").unwrap();
    for kind in ["kin_mpc", "kin_mpc_pid"] {
        let (trace, _) = run(&scene, kind, &[], 6.0);
        let s = summarize(&trace);
        assert!(s.converged, "{kind}: final {} px", s.final_error_px);
        assert_eq!(s.constraint_violations, 0, "{kind}");
        if kind == "kin_mpc_pid" {
            // Torques come from the controller's PID, clipped like the torque MPCs'.
            assert_torque_bounds(&trace, 10.0, 0.5);
            assert_eq!(s.saturation_count, 0);
        }
    }
}

#[test]
fn the_nonlinear_mpcs_converge_within_the_torque_bounds() {
    let scene = scene::load("han2024_2dof").unwrap();
    // Both settle within about 1.2 s (measured 0.63 s and 1.20 s); short runs keep the test
    // fast.
    for (kind, secs) in [("nmpc_true_model", 2.0), ("kin_mpc_nmpc", 3.0)] {
        let (trace, events) = run(&scene, kind, &[], secs);
        let s = summarize(&trace);
        assert!(s.converged, "{kind}: final {} px", s.final_error_px);
        assert_eq!(s.constraint_violations, 0, "{kind}");
        assert_torque_bounds(&trace, 10.0, 0.5);
        assert_eq!(s.saturation_count, 0, "{kind}");
        let solver = s.solver.expect("solver statistics");
        assert_eq!(solver.not_solved_steps, 0, "{kind}: {events:?}");
    }
}

#[test]
fn only_the_oracle_baselines_see_the_truth_and_they_need_it() {
    let oracles: Vec<&str> = control::catalog()
        .iter()
        .filter(|c| c.oracle)
        .map(|c| c.kind.as_str())
        .collect();
    assert_eq!(oracles, ["kin_mpc_nmpc", "nmpc_true_model"]);
    for c in control::catalog().iter().filter(|c| c.oracle) {
        assert!(
            c.summary.contains("TRUE") || c.summary.contains("ORACLE"),
            "{}: the summary must say it sees the truth",
            c.kind
        );
    }
    let scene = scene::load("han2024_2dof").unwrap();
    // The prior a scene gives carries no truth; an oracle kind refuses to run without it.
    let prior = sim::prior_from_scene(&scene);
    assert!(prior.oracle.is_none());
    for kind in oracles {
        let resolved = control::resolve(kind, &scene.controller_presets).unwrap();
        let err = match control::build(&resolved, prior.clone()) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{kind} built without the truth"),
        };
        assert!(
            err.contains("true") || err.contains("truth"),
            "{kind}: {err}"
        );
    }
}

#[test]
fn table4_rows_carry_the_contract_fields_and_the_papers_values() {
    let dir = tempfile::tempdir().unwrap();
    let o = crate::cli::servoscope(
        &[
            "experiment",
            "table4",
            "--json",
            "t.json",
            "--save",
            "t.rrd",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = crate::cli::read_json(dir.path(), "t.json");
    let table = json["table"].as_array().unwrap();
    let row = |c: &str| table.iter().find(|r| r["controller"] == c).unwrap().clone();
    for key in [
        "controller",
        "final_error_px",
        "step_time_us_median",
        "step_time_us_p99",
        "constraint_violations",
        "converged",
    ] {
        assert!(row("arkf_kmpc").get(key).is_some(), "missing {key}");
    }
    assert_eq!(row("arkf_kmpc")["paper_final_error_px"], 3.78);
    assert_eq!(row("arkf_kmpc")["converged"], true);
    assert_eq!(row("nmpc_true_model")["paper_final_error_px"], 2.72);
    for c in ["nmpc_true_model", "kin_mpc_nmpc"] {
        assert!(row(c)["final_error_px"].is_number(), "{c} ran");
        assert_eq!(row(c)["constraint_violations"], 0, "{c}");
    }
    for run in json["runs"].as_array().unwrap() {
        crate::cli::assert_run_contract(run);
    }
    let rrd = servoscope::record::read_rrd(&dir.path().join("t.rrd")).unwrap();
    assert!(rrd.has_blueprint);
    for c in [
        "kin_mpc",
        "kin_mpc_pid",
        "arkf_kmpc",
        "arkf_kmpc_of",
        "kf_kmpc",
        "kin_mpc_nmpc",
        "nmpc_true_model",
    ] {
        let p = format!("/runs/{c}/solver/time_us");
        assert!(rrd.entity_paths.contains(&p), "missing {p}");
    }
}

#[test]
fn table3_runs_are_seeded_and_report_one_row_per_n_lift() {
    use servoscope::experiment::{
        table3::{self, Table3Settings},
        Context, Outcome,
    };
    let scene = scene::load("han2024_2dof").unwrap();
    let settings = Table3Settings {
        runs: 2,
        n_lifts: vec![66],
        duration_secs: Some(2.0),
        ..Table3Settings::default()
    };
    let stop = AtomicBool::new(false);
    let ctx = Context::quiet(&stop);
    let out = table3::run(&ctx, &scene, &settings).unwrap();
    assert!(
        out.meta().notes.is_empty(),
        "the shipped model is used: {:?}",
        out.meta().notes
    );
    let rows = out.rows;
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].n_lift, 66);
    assert_eq!(rows[0].paper_final_error_px, Some(3.7641));
    assert!(rows[0].final_error_px_std > 0.0, "the runs differ");
    let again = table3::run(
        &ctx,
        &scene,
        &Table3Settings {
            threads: Some(1),
            ..settings
        },
    )
    .unwrap()
    .rows;
    let strip = |r: &table3::Table3Row| table3::Table3Row {
        step_time_us_median: 0.0,
        ..r.clone()
    };
    assert_eq!(
        rows.iter().map(strip).collect::<Vec<_>>(),
        again.iter().map(strip).collect::<Vec<_>>(),
        "same seeds, same rows (timings aside), whatever the threads"
    );
}

/// `experiment table4` as a library call (issue 14): one row per controller of the table in
/// its order, each beside the paper's values, and the runs' contract fields.
#[test]
fn table4_reports_every_row_beside_the_paper() {
    use servoscope::experiment::{table4, Context, Outcome};
    let stop = AtomicBool::new(false);
    let settings = table4::Table4Settings {
        duration_secs: Some(0.2),
        ..Default::default()
    };
    let out = table4::run(&Context::quiet(&stop), &settings).unwrap();
    let kinds: Vec<&str> = table4::ROWS.iter().map(|(k, _, _)| *k).collect();
    assert_eq!(
        out.rows
            .iter()
            .map(|r| r.controller.as_str())
            .collect::<Vec<_>>(),
        kinds
    );
    for r in &out.rows {
        assert!(r.final_error_px.is_some_and(f64::is_finite), "{r:?}");
    }
    let arkf = out
        .rows
        .iter()
        .find(|r| r.controller == "arkf_kmpc")
        .unwrap();
    assert_eq!(arkf.paper_final_error_px, Some(3.78));
    let json = out.json();
    assert_eq!(json["runs"].as_array().unwrap().len(), kinds.len());
    for run in json["runs"].as_array().unwrap() {
        crate::cli::assert_run_contract(run);
    }
    assert!(out.render().contains("Table 4 on han2024_2dof"));
}

/// Every controller kind has exactly one catalogue entry, its name round-trips, and a
/// kind's defaults land in the resolved settings (issue 14: one entry per kind).
#[test]
fn the_catalogue_has_one_entry_per_kind_with_its_defaults() {
    use clap::ValueEnum;
    use servoscope::control::ControllerKind;
    let kinds = ControllerKind::value_variants();
    assert_eq!(control::catalog().len(), kinds.len());
    for kind in kinds {
        assert_eq!(kind.info().kind, *kind);
        assert_eq!(ControllerKind::parse(kind.as_str()), Some(*kind));
        let from_toml: ControllerKind = toml::Value::String(kind.as_str().into())
            .try_into()
            .unwrap();
        assert_eq!(from_toml, *kind);
    }
    let presets = Default::default();
    let of = control::resolve("arkf_kmpc_of", &presets).unwrap();
    assert_eq!(of.settings["torque_cost"].as_str(), Some("increment"));
    let kf = control::resolve("kf_kmpc", &presets).unwrap();
    assert_eq!(kf.settings["estimator"].as_str(), Some("kf"));
    // A preset's own value wins over the kind's default.
    let mut table = toml::Table::new();
    table.insert("kind".into(), "kf_kmpc".into());
    table.insert("estimator".into(), "arkf".into());
    let presets = [("mine".to_string(), table)].into_iter().collect();
    let mine = control::resolve("mine", &presets).unwrap();
    assert_eq!(mine.settings["estimator"].as_str(), Some("arkf"));
    assert_eq!(mine.koopman_n_lift().unwrap(), Some(66));
    assert_eq!(
        control::resolve("ibvs", &presets)
            .unwrap()
            .koopman_n_lift()
            .unwrap(),
        None
    );
}
