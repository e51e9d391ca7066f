//! `experiment noise` and the noise-aware estimators in closed loop.

use servoscope::experiment::noise::{self, NoiseSettings};
use servoscope::experiment::{Context, ExperimentError};
use servoscope::scene;
use std::sync::atomic::AtomicBool;

/// han2024_2dof with the preset `preset` (a `[controllers.NAME]` table) beside the bundled
/// ones, written to `dir/file`.
fn han_with(dir: &std::path::Path, file: &str, preset: &str) -> String {
    let mut text = scene::bundled_scene_source("han2024_2dof")
        .unwrap()
        .to_string();
    text.push_str(preset);
    let path = dir.join(file);
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// han2024_2dof with `ibvs_kf` as printed (`robust = false`) beside the bundled one.
fn han_with_printed_kf(dir: &std::path::Path) -> String {
    han_with(
        dir,
        "han_printed.toml",
        "\n[controllers.ibvs_kf_printed]\nkind = \"ibvs\"\ngain = 2.0\nestimator = \"kf\"\nkf = { robust = false }\n",
    )
}

fn small(scene: String) -> NoiseSettings {
    NoiseSettings {
        scenes: vec![scene],
        controllers: Some(vec!["ibvs_kf".into(), "ibvs_kf_printed".into()]),
        sigmas_px: vec![0.0, 0.5],
        seeds: 2,
        duration_secs: Some(4.0),
        ..NoiseSettings::default()
    }
}

/// The measured claim of the noise-aware KF, in closed loop: at σ = 0.5 px `ibvs_kf`
/// converges on han2024_2dof in every seed, and the filter as printed does not (measured
/// 2026-12-16: 0.04–0.06 px against 60–80 px). At σ = 0 both reach the least-squares limit.
#[test]
fn the_noise_aware_kf_survives_half_a_pixel_and_the_printed_one_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let settings = small(han_with_printed_kf(dir.path()));
    let stop = AtomicBool::new(false);
    let out = noise::run(&Context::quiet(&stop), &settings).unwrap();
    assert_eq!(out.rows.len(), 4);
    let row = |c: &str, s: f64| {
        out.rows
            .iter()
            .find(|r| r.controller == c && r.sigma_px == s)
            .unwrap()
    };
    for c in ["ibvs_kf", "ibvs_kf_printed"] {
        let r = row(c, 0.0);
        assert_eq!(r.converged_fraction, 1.0, "{c} at σ = 0");
        // σ = 0: every seed is the same run.
        assert_eq!(r.final_error_px_median, r.final_error_px_p90);
    }
    let robust = row("ibvs_kf", 0.5);
    assert_eq!(robust.converged_fraction, 1.0, "{robust:?}");
    assert!(robust.final_error_px_p90 < 1.0, "{robust:?}");
    let printed = row("ibvs_kf_printed", 0.5);
    assert_eq!(printed.converged_fraction, 0.0, "{printed:?}");
    let breakdown = |c: &str| {
        out.breakdowns
            .iter()
            .find(|b| b.controller == c)
            .unwrap()
            .breakdown_sigma_px
    };
    assert_eq!(breakdown("ibvs_kf"), Some(0.5));
    assert_eq!(breakdown("ibvs_kf_printed"), Some(0.0));
    assert_eq!(out.runs.len(), 8);
}

#[test]
fn results_do_not_depend_on_threads() {
    let stop = AtomicBool::new(false);
    let base = NoiseSettings {
        scenes: vec!["han2024_2dof".into()],
        controllers: Some(vec!["ibvs_broyden".into()]),
        sigmas_px: vec![0.25],
        seeds: 3,
        duration_secs: Some(1.0),
        ..NoiseSettings::default()
    };
    let one = noise::run(
        &Context::quiet(&stop),
        &NoiseSettings {
            threads: Some(1),
            ..base.clone()
        },
    )
    .unwrap();
    let two = noise::run(
        &Context::quiet(&stop),
        &NoiseSettings {
            threads: Some(2),
            ..base
        },
    )
    .unwrap();
    assert_eq!(one.rows, two.rows);
    assert_eq!(one.runs, two.runs);
    // Different seeds, different noise: not all runs end alike.
    assert!(one
        .runs
        .windows(2)
        .any(|w| w[0].final_error_px != w[1].final_error_px));
}

#[test]
fn bad_settings_are_input_errors_naming_the_flag() {
    let stop = AtomicBool::new(false);
    let ctx = Context::quiet(&stop);
    for (settings, flag) in [
        (
            NoiseSettings {
                sigmas_px: vec![0.5, -1.0],
                ..NoiseSettings::default()
            },
            "--sigmas",
        ),
        (
            NoiseSettings {
                sigmas_px: vec![f64::NAN],
                ..NoiseSettings::default()
            },
            "--sigmas",
        ),
        (
            NoiseSettings {
                seeds: 0,
                ..NoiseSettings::default()
            },
            "--seeds",
        ),
        (
            NoiseSettings {
                controllers: Some(vec!["nope".into()]),
                ..NoiseSettings::default()
            },
            "nope",
        ),
    ] {
        let err = noise::run(&ctx, &settings).unwrap_err();
        assert!(err.is_bad_input(), "{err}");
        assert!(err.to_string().contains(flag), "{err}");
    }
    assert!(matches!(
        noise::run(
            &ctx,
            &NoiseSettings {
                scenes: vec!["no_such_scene".into()],
                ..NoiseSettings::default()
            }
        ),
        Err(ExperimentError::Scene(_))
    ));
}

#[test]
fn pixel_noise_flags_override_the_scene_and_reach_the_json() {
    let dir = tempfile::tempdir().unwrap();
    let o = crate::cli::servoscope(
        &[
            "run",
            "han2024_2dof",
            "--controller",
            "ibvs",
            "--duration",
            "0.2",
            "--pixel-noise",
            "0.5",
            "--save",
            "a.rrd",
            "--json",
            "a.json",
        ],
        dir.path(),
    );
    crate::cli::assert_exit(&o, 0);
    assert!(String::from_utf8_lossy(&o.stderr).contains("gaussian σ 0.5 px"));
    let doc: serde_json::Value = crate::cli::read_json(dir.path(), "a.json");
    assert_eq!(doc["pixel_noise"]["kind"], "gaussian");
    assert_eq!(doc["pixel_noise"]["sigma_px"], 0.5);
    for bad in [
        vec!["--pixel-noise", "-1"],
        vec!["--pixel-noise", "nan"],
        vec!["--pixel-noise-uniform", "1e9"],
        vec!["--pixel-noise", "1", "--pixel-noise-uniform", "1"],
    ] {
        let mut args = vec![
            "run",
            "han2024_2dof",
            "--duration",
            "0.1",
            "--save",
            "b.rrd",
        ];
        args.extend(bad.iter().copied());
        let o = crate::cli::servoscope(&args, dir.path());
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {o:?}");
    }
    assert!(!dir.path().join("b.rrd").exists());
}

/// han2024_2dof with `ibvs_broyden` without the structured prior beside the bundled one.
fn han_with_unstructured_broyden(dir: &std::path::Path) -> String {
    han_with(
        dir,
        "han_unstructured.toml",
        "\n[controllers.ibvs_broyden_unstructured]\nkind = \"ibvs\"\ngain = 2.0\nestimator = \"broyden\"\nbroyden = { robust = { rotation_prior_relative_error = 0.0 } }\n",
    )
}

/// The structured prior (rotational columns at 10 %, translational at 30 %) in closed loop:
/// seeds 9–18 at σ = 0.5 px on han2024_2dof hold the three seeds (9, 16, 18) where
/// `ibvs_broyden` with one variance per row learnt its rotational columns from the noise and
/// stopped at 11–13 px (measured 2026-12-17); with the structured prior every seed converges.
#[test]
fn the_structured_prior_fixes_the_failing_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let settings = NoiseSettings {
        scenes: vec![han_with_unstructured_broyden(dir.path())],
        controllers: Some(vec![
            "ibvs_broyden".into(),
            "ibvs_broyden_unstructured".into(),
        ]),
        sigmas_px: vec![0.5],
        seeds: 10,
        seed: 9,
        ..NoiseSettings::default()
    };
    let stop = AtomicBool::new(false);
    let out = noise::run(&Context::quiet(&stop), &settings).unwrap();
    let row = |c: &str| out.rows.iter().find(|r| r.controller == c).unwrap();
    let structured = row("ibvs_broyden");
    assert_eq!(structured.converged_fraction, 1.0, "{structured:?}");
    assert!(structured.final_error_px_p90 < 1.0, "{structured:?}");
    let flat = row("ibvs_broyden_unstructured");
    assert!(flat.converged_fraction <= 0.8, "{flat:?}");
}

/// `--save`: one recording per scene and controller, the base seed at every σ side by side.
#[test]
fn save_records_every_sigma_side_by_side() {
    let dir = tempfile::tempdir().unwrap();
    let sinks = servoscope::record::SinkOptions {
        save: Some(dir.path().join("n.rrd")),
        ..Default::default()
    };
    let stop = AtomicBool::new(false);
    let ctx = Context {
        recording: Some(&sinks),
        ..Context::quiet(&stop)
    };
    let settings = NoiseSettings {
        scenes: vec!["free_camera_square".into()],
        controllers: Some(vec!["ibvs".into()]),
        sigmas_px: vec![0.0, 1.0],
        seeds: 2,
        duration_secs: Some(1.0),
        ..NoiseSettings::default()
    };
    let mut out = noise::run(&ctx, &settings).unwrap();
    servoscope::experiment::close_recordings(&mut out);
    let path = dir.path().join("n-free_camera_square-ibvs.rrd");
    assert_eq!(out.meta.recordings, vec![path.clone()]);
    let rrd = servoscope::record::read_rrd(&path).unwrap();
    assert!(rrd.complete && rrd.has_blueprint);
    for sigma in [0.0, 1.0] {
        let name = noise::recorded_run_name("ibvs", sigma);
        assert!(
            rrd.entity_paths
                .iter()
                .any(|p| p.starts_with("/runs/") && p.contains(&name)),
            "{name} not in {:?}",
            rrd.entity_paths.iter().take(5).collect::<Vec<_>>()
        );
    }
}
