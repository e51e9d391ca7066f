//! `servoscope diagnose`: each variant substitutes exactly one thing (checked on the prior and
//! the observation the controller receives, and on the plant), the true Jacobian reaches the
//! controllers that take one and is used, the verdict logic on hand-made outcomes, and the
//! command's JSON and recording.

use crate::cli::{assert_exit, read_json, servoscope};
use servoscope::camera::PixelNoise;
use servoscope::control::{self, ControllerKind, Observation, ResolvedController};
use servoscope::experiment::diagnose::{
    pairs_to_try, seed_shares, variant, verdict, verdict_across, SeedDiagnosis, Substitution,
    VariantResult,
};
use servoscope::math::{DMat, Vec2};
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, Plant, RunSpec};
use servoscope::vision::CameraModel;
use std::collections::BTreeSet;

/// han2024_2dof with σ = 2 px, as the headline diagnosis runs it.
fn noisy() -> Scene {
    let mut s = scene::load("han2024_2dof").unwrap();
    s.camera.noise = PixelNoise::Gaussian { sigma_px: 2.0 };
    s
}

/// Everything a variant may change, by name: what the controller is told (its prior, and
/// whether it is handed the true Jacobian with each observation) and what the plant does.
fn aspects(scene: &Scene, c: &ResolvedController) -> Vec<(&'static str, String)> {
    let p = sim::prior_from_scene(scene);
    let limits = scene.robot.limits();
    vec![
        ("prior.intrinsics", format!("{:?}", p.intrinsics)),
        ("prior.ee_from_camera", format!("{:?}", p.ee_from_camera)),
        ("prior.depth_m", format!("{:?}", p.depth_m)),
        ("prior.desired_px", format!("{:?}", p.desired_px)),
        ("prior.limits", format!("{:?}", p.kinematics.limits())),
        ("observation.true_jacobian", c.true_jacobian.to_string()),
        ("controller.settings", format!("{:?}", c.settings)),
        ("plant.noise", format!("{:?}", scene.camera.noise)),
        ("plant.camera_model", format!("{:?}", scene.camera.model)),
        ("plant.intrinsics", format!("{:?}", scene.camera.intrinsics)),
        (
            "plant.ee_from_camera",
            format!("{:?}", scene.camera.ee_from_camera),
        ),
        ("plant.torque_limits", format!("{:?}", limits.tau_max_nm)),
        ("plant.speed_limits", format!("{:?}", limits.qd_max_rad_s)),
        (
            "plant.position_limits",
            format!("{:?}", (&limits.q_min_rad, &limits.q_max_rad)),
        ),
        ("plant.target", format!("{:?}", scene.target_points_world)),
        (
            "task",
            format!("{:?}", (&scene.task.q_init, scene.task.duration_secs)),
        ),
    ]
}

/// The aspects that differ between the base and the variant.
fn changed(
    base: (&Scene, &ResolvedController),
    v: (&Scene, &ResolvedController),
) -> BTreeSet<&'static str> {
    aspects(base.0, base.1)
        .into_iter()
        .zip(aspects(v.0, v.1))
        .filter(|(a, b)| a.1 != b.1)
        .map(|(a, _)| a.0)
        .collect()
}

#[test]
fn each_variant_substitutes_exactly_one_thing() {
    let mut rendered = noisy();
    rendered.camera.model = CameraModel::Rendered;
    let c = control::resolve("ibvs_arkf", &rendered.controller_presets).unwrap();
    let expect: &[(Substitution, &[&str])] = &[
        (Substitution::TrueJacobian, &["observation.true_jacobian"]),
        (Substitution::TrueDepth, &["prior.depth_m"]),
        (
            Substitution::TrueCamera,
            &["prior.intrinsics", "prior.ee_from_camera"],
        ),
        (Substitution::NoNoise, &["plant.noise"]),
        (Substitution::IdealDetector, &["plant.camera_model"]),
        // The limits the controller knows are the plant's (the arm's kinematics).
        (
            Substitution::UnlimitedTorque,
            &["plant.torque_limits", "prior.limits"],
        ),
        (
            Substitution::UnlimitedVelocity,
            &["plant.speed_limits", "prior.limits"],
        ),
    ];
    for (sub, what) in expect {
        let (vs, vc) = sub
            .apply(&rendered, &c)
            .unwrap_or_else(|e| panic!("{sub}: {e}"));
        let got = changed((&rendered, &c), (&vs, &vc));
        let want: BTreeSet<&str> = what.iter().copied().collect();
        assert_eq!(got, want, "{sub}");
        assert_eq!(vc.name, format!("ibvs_arkf+{sub}"));
        assert_eq!(vc.kind, c.kind);
    }
    // The true values, not just other ones.
    let (vs, _) = Substitution::TrueCamera.apply(&rendered, &c).unwrap();
    assert_eq!(vs.belief.intrinsics, rendered.camera.intrinsics);
    assert_eq!(vs.belief.ee_from_camera, rendered.camera.ee_from_camera);
    let (vs, _) = Substitution::TrueDepth.apply(&rendered, &c).unwrap();
    let sensed = Plant::new(&rendered, 1).sense();
    let start_mean: f64 = {
        let camera = rendered.robot.fk(&rendered.task.q_init) * rendered.camera.ee_from_camera;
        let z: Vec<f64> = rendered
            .target_points_world
            .iter()
            .map(|p| (camera.inverse() * p).z)
            .collect();
        z.iter().sum::<f64>() / z.len() as f64
    };
    assert!((vs.belief.depth_m - start_mean).abs() < 1e-12);
    assert!(sensed.true_px.iter().all(|p| p.is_some()));
    // A pair substitutes both, and only both.
    let (vs, vc) = variant(
        &rendered,
        &c,
        &[Substitution::TrueJacobian, Substitution::TrueDepth],
    )
    .unwrap();
    assert_eq!(
        changed((&rendered, &c), (&vs, &vc)),
        BTreeSet::from(["observation.true_jacobian", "prior.depth_m"])
    );
    assert_eq!(vc.name, "ibvs_arkf+true_jacobian+true_depth");
}

#[test]
fn substitutions_that_do_not_apply_say_why() {
    let plain = scene::load("han2024_2dof").unwrap();
    let why = |sub: Substitution, name: &str, s: &Scene| {
        let c = control::resolve(name, &s.controller_presets).unwrap();
        sub.apply(s, &c)
            .err()
            .unwrap_or_else(|| panic!("{sub} applies to {name}"))
    };
    assert!(why(Substitution::NoNoise, "ibvs", &plain).contains("noise-free already"));
    assert!(why(Substitution::IdealDetector, "ibvs", &plain).contains("no detector"));
    assert!(why(Substitution::TrueDynamics, "arkf_kmpc", &plain).contains("Koopman"));
    assert!(why(Substitution::TrueDynamics, "ibvs", &plain).contains("servo"));
    assert!(why(Substitution::TrueCamera, "nmpc_true_model", &plain).contains("oracle"));
    let he = scene::load("he2022_task1").unwrap();
    assert!(why(Substitution::TrueJacobian, "qmm_mpc", &he).contains("TP model"));
    assert!(why(Substitution::UnlimitedTorque, "vsc", &he).contains("kinematic"));
    // The belief already true: nothing to substitute.
    let mut exact = plain.clone();
    exact.belief.intrinsics = exact.camera.intrinsics;
    exact.belief.ee_from_camera = exact.camera.ee_from_camera;
    assert!(why(Substitution::TrueCamera, "ibvs", &exact).contains("already"));
}

/// A made-up "true" Jacobian, unlike any estimate.
fn marker(rows: usize) -> DMat {
    DMat::from_fn(rows, 6, |r, c| 1000.0 + (r * 6 + c) as f64)
}

#[test]
fn the_true_jacobian_handed_in_is_what_the_controller_uses() {
    let arm = scene::load("han2024_2dof").unwrap();
    let six = scene::load("he2022_task1").unwrap();
    let mut seen = BTreeSet::new();
    for info in control::catalog() {
        let scene = if (info.applies)(&control::Kinematics::new(arm.robot.clone())) {
            &arm
        } else {
            &six
        };
        let resolved = ResolvedController::of_kind(info.kind);
        if !info.takes_true_jacobian {
            assert!(resolved.with_true_jacobian().is_err(), "{}", info.kind);
            continue;
        }
        if !(info.applies)(&control::Kinematics::new(scene.robot.clone())) {
            continue;
        }
        let spec = RunSpec {
            controller: resolved.with_true_jacobian().unwrap(),
            seed: 1,
            duration_secs: 1.0,
        };
        let mut controller = sim::build_controller(scene, &spec).unwrap();
        let sensed = Plant::new(scene, 1).sense();
        let px: Vec<Option<Vec2>> = sensed.measured_px.clone();
        let truth = marker(2 * px.len());
        let (q, qd) = (scene.task.q_init.clone(), scene.task.q_init.clone() * 0.0);
        let obs = Observation {
            step: 0,
            time_secs: 0.0,
            features_px: &px,
            q: &q,
            qd: &qd,
            true_jacobian: Some(&truth),
        };
        let out = controller.step(&obs);
        assert_eq!(out.jacobian_used.as_ref(), Some(&truth), "{}", info.kind);
        let err = out
            .scalars
            .iter()
            .find(|(n, _)| n == "estimate_error_fro")
            .unwrap_or_else(|| panic!("{}: no estimate_error_fro", info.kind));
        assert!(err.1 > 0.0, "{}", info.kind);
        // Without it, the controller's own.
        let mut own = sim::build_controller(
            scene,
            &RunSpec {
                controller: ResolvedController::of_kind(info.kind),
                ..spec.clone()
            },
        )
        .unwrap();
        let out = own.step(&Observation {
            true_jacobian: None,
            ..obs
        });
        assert_ne!(out.jacobian_used.as_ref(), Some(&truth), "{}", info.kind);
        seen.insert(info.kind);
    }
    for kind in [
        ControllerKind::Ibvs,
        ControllerKind::ArkfKmpc,
        ControllerKind::KfKmpc,
        ControllerKind::KinMpc,
        ControllerKind::Vsc,
        ControllerKind::VscIm,
        ControllerKind::VscQn,
        ControllerKind::VscDij,
    ] {
        assert!(seen.contains(&kind), "{kind} not checked");
    }
}

#[test]
fn a_true_jacobian_run_uses_the_truth_at_every_step() {
    let scene = noisy();
    let c = control::resolve("ibvs_arkf", &scene.controller_presets).unwrap();
    let (vs, vc) = Substitution::TrueJacobian.apply(&scene, &c).unwrap();
    let spec = |controller| RunSpec {
        controller,
        seed: 1,
        duration_secs: 1.0,
    };
    let given = sim::run_headless(&scene, &spec(c)).unwrap();
    let substituted = sim::run_headless(&vs, &spec(vc)).unwrap();
    assert!(given
        .rows
        .iter()
        .all(|r| r.jacobian_error_fro.is_some_and(|e| e > 0.0)));
    assert!(substituted
        .rows
        .iter()
        .all(|r| r.jacobian_error_fro == Some(0.0)));
}

fn result(subs: &[Substitution], converged: bool, final_error_px: f64) -> VariantResult {
    VariantResult {
        name: String::new(),
        substitutions: subs.to_vec(),
        converged,
        final_error_px,
        settle_time_secs: None,
        jacobian_rmsd: None,
        saturation_count: 0,
        visibility_losses: 0,
        end_reason: "completed".into(),
    }
}

use Substitution::{NoNoise, TrueCamera, TrueDepth, TrueJacobian, UnlimitedTorque};

#[test]
fn the_verdict_names_what_fixes_what_helps_and_what_does_not() {
    // Converges as given: nothing to fix, whatever the variants did.
    let v = verdict(
        &[result(&[], true, 1.0), result(&[TrueDepth], false, 9.0)],
        4.0,
    );
    assert!(v.fixed_by.is_empty() && v.helped.is_empty());
    assert!(v.notes.contains("nothing to fix"), "{}", v.notes);

    // The true Jacobian fixes it; the depth cuts the error by 60 % (helped), the camera by
    // 40 % (not).
    let runs = [
        result(&[], false, 20.0),
        result(&[TrueJacobian], true, 0.1),
        result(&[TrueDepth], false, 8.0),
        result(&[TrueCamera], false, 12.0),
    ];
    let v = verdict(&runs, 4.0);
    assert_eq!(v.fixed_by, ["true_jacobian"]);
    assert_eq!(v.helped, ["true_depth"]);
    assert!(
        v.notes
            .contains("fixed by the true Jacobian (the image-Jacobian estimate is at fault)"),
        "{}",
        v.notes
    );
    assert!(
        v.notes.contains("the true camera does not help alone"),
        "{}",
        v.notes
    );
    assert!(pairs_to_try(&runs).is_empty());

    // Both the true Jacobian and noise-free pixels fix it: the estimator and the noise.
    let v = verdict(
        &[
            result(&[], false, 20.0),
            result(&[TrueJacobian], true, 0.1),
            result(&[NoNoise], true, 0.1),
        ],
        4.0,
    );
    assert_eq!(v.fixed_by, ["true_jacobian", "no_noise"]);
    assert!(
        v.notes.contains("does not survive the pixel noise"),
        "{}",
        v.notes
    );

    // No single fixes it: the pairs of the three best (smallest final error) are tried.
    let singles = [
        result(&[], false, 20.0),
        result(&[TrueJacobian], false, 15.0),
        result(&[TrueDepth], false, 5.0),
        result(&[TrueCamera], false, 6.0),
        result(&[NoNoise], false, 30.0),
        result(&[UnlimitedTorque], false, 7.0),
    ];
    assert_eq!(
        pairs_to_try(&singles),
        [
            [TrueDepth, TrueCamera],
            [TrueDepth, UnlimitedTorque],
            [TrueCamera, UnlimitedTorque],
        ]
    );
    let mut with_pairs = singles.to_vec();
    with_pairs.push(result(&[TrueDepth, TrueCamera], true, 0.5));
    with_pairs.push(result(&[TrueDepth, UnlimitedTorque], false, 4.5));
    let v = verdict(&with_pairs, 4.0);
    assert_eq!(v.fixed_by, ["true_depth+true_camera"]);
    assert!(v.notes.contains("together"), "{}", v.notes);
    assert!(v.helped.contains(&"true_depth".to_string()));

    // Nothing fixes or helps.
    let v = verdict(
        &[result(&[], false, 20.0), result(&[TrueDepth], false, 19.0)],
        4.0,
    );
    assert!(v.fixed_by.is_empty() && v.helped.is_empty());
    assert!(v.notes.contains("none helps"), "{}", v.notes);
    // Every variant ends at the same error: the goal is out of reach, whatever is known.
    let v = verdict(
        &[
            result(&[], false, 20.0),
            result(&[TrueJacobian], false, 20.1),
            result(&[TrueDepth], false, 19.95),
        ],
        4.0,
    );
    assert!(v.notes.contains("out of reach"), "{}", v.notes);
    // A run that ended non-finite as given: any finite variant helped.
    let v = verdict(
        &[
            result(&[], false, f64::NAN),
            result(&[TrueDepth], false, 19.0),
        ],
        4.0,
    );
    assert_eq!(v.helped, ["true_depth"]);
}

#[test]
fn across_seeds_each_substitution_gets_its_share_of_the_failing_seeds() {
    let seed = |s: u64, variants: Vec<VariantResult>| SeedDiagnosis {
        seed: s,
        verdict: verdict(&variants, 4.0),
        variants,
    };
    let seeds = [
        seed(
            1,
            vec![
                result(&[], false, 20.0),
                result(&[TrueJacobian], true, 0.1),
                result(&[TrueDepth], true, 1.0),
            ],
        ),
        seed(
            2,
            vec![
                result(&[], false, 30.0),
                result(&[TrueJacobian], true, 0.1),
                result(&[TrueDepth], false, 9.0),
            ],
        ),
        // Converges as given: not counted.
        seed(
            3,
            vec![
                result(&[], true, 1.0),
                result(&[TrueJacobian], true, 0.1),
                result(&[TrueDepth], false, 9.0),
            ],
        ),
    ];
    let shares = seed_shares(&seeds);
    let of = |fix: &str| shares.iter().find(|s| s.fix == fix).unwrap();
    assert_eq!(
        (of("true_jacobian").failing_seeds, of("true_jacobian").fixed),
        (2, 2)
    );
    assert_eq!(
        (of("true_depth").failing_seeds, of("true_depth").fixed),
        (2, 1)
    );
    assert_eq!(of("true_depth").share, Some(0.5));
    let v = verdict_across(&seeds, &shares);
    assert_eq!(v.fixed_by, ["true_jacobian"]);
    assert_eq!(v.helped, ["true_depth"]);
    assert!(v.notes.contains("2 of 3 seeds (1, 2)"), "{}", v.notes);
}

#[test]
fn diagnose_names_the_true_jacobian_for_ibvs_arkf_under_noise() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "diagnose",
            "han2024_2dof",
            "-c",
            "ibvs_arkf",
            "--pixel-noise",
            "2",
            "--seed",
            "1",
            "--json",
            "d.json",
            "--save",
            "d.rrd",
            "-q",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let doc = read_json(dir.path(), "d.json");
    let variants = doc["variants"].as_array().unwrap();
    assert_eq!(variants[0]["name"], "ibvs_arkf");
    assert_eq!(variants[0]["converged"], false);
    let names: Vec<&str> = variants
        .iter()
        .map(|v| v["name"].as_str().unwrap())
        .collect();
    for n in [
        "ibvs_arkf+true_jacobian",
        "ibvs_arkf+true_depth",
        "ibvs_arkf+true_camera",
        "ibvs_arkf+no_noise",
    ] {
        assert!(names.contains(&n), "{names:?}");
    }
    let fixed: Vec<&str> = doc["verdict"]["fixed_by"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(fixed.contains(&"true_jacobian"), "{}", doc["verdict"]);
    assert!(!fixed.contains(&"true_depth"), "{}", doc["verdict"]);
    assert!(doc["verdict"]["notes"]
        .as_str()
        .unwrap()
        .contains("the true Jacobian"));
    // The contract: runs[] holds the same runs, as given first.
    let runs = doc["runs"].as_array().unwrap();
    assert_eq!(runs.len(), variants.len());
    for (r, v) in runs.iter().zip(variants) {
        assert_eq!(r["controller"], v["name"]);
        assert_eq!(r["final_error_px"], v["final_error_px"]);
    }
    let skipped = doc["details"]["skipped"].as_array().unwrap();
    assert!(skipped
        .iter()
        .any(|s| s["substitution"] == "ideal_detector"));
    assert!(skipped.iter().any(|s| s["substitution"] == "true_dynamics"));
    // Side by side in one recording, with the verdict at /results.
    let rrd = servoscope::record::read_rrd(&dir.path().join("d.rrd")).unwrap();
    assert!(rrd.complete);
    // (An entity path escapes the `+` of a run name.)
    for n in &names {
        let root = format!("/runs/{}", n.replace('+', "\\+"));
        assert!(rrd.has(&format!("{root}/error/norm_px")), "{root}");
    }
    assert!(rrd.has("/runs/ibvs_arkf\\+true_jacobian/controller/estimate_error_fro"));
    assert!(rrd.has("/results"));
}

#[test]
fn a_converging_run_has_nothing_to_fix_and_bad_input_exits_2() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "diagnose",
            "han2024_2dof",
            "-c",
            "ibvs",
            "--json",
            "d.json",
            "--save",
            "d.rrd",
            "-q",
            "--duration",
            "3",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let doc = read_json(dir.path(), "d.json");
    assert_eq!(doc["verdict"]["fixed_by"].as_array().unwrap().len(), 0);
    assert!(doc["verdict"]["notes"]
        .as_str()
        .unwrap()
        .contains("nothing to fix"));
    for args in [
        &[
            "diagnose",
            "han2024_2dof",
            "-c",
            "no_such",
            "--save",
            "x.rrd",
        ][..],
        &[
            "diagnose",
            "han2024_2dof",
            "-c",
            "ibvs",
            "--seeds",
            "0",
            "--save",
            "x.rrd",
        ],
        &[
            "diagnose",
            "han2024_2dof",
            "-c",
            "qmm_mpc",
            "--save",
            "x.rrd",
        ],
    ] {
        let o = servoscope(args, dir.path());
        assert_exit(&o, 2);
        assert!(!dir.path().join("x.rrd").exists(), "{args:?}");
    }
}

#[test]
fn diagnose_over_seeds_reports_the_shares() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "diagnose",
            "han2024_2dof",
            "-c",
            "ibvs_arkf",
            "--pixel-noise",
            "2",
            "--seed",
            "1",
            "--seeds",
            "3",
            "--duration",
            "4",
            "--json",
            "d.json",
            "--save",
            "d.rrd",
            "-q",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let doc = read_json(dir.path(), "d.json");
    let seeds = doc["details"]["seeds"].as_array().unwrap();
    assert_eq!(seeds.len(), 3);
    let shares = doc["details"]["across_seeds"].as_array().unwrap();
    let tj = shares.iter().find(|s| s["fix"] == "true_jacobian").unwrap();
    let failing = seeds
        .iter()
        .filter(|s| s["variants"][0]["converged"] == false)
        .count();
    assert_eq!(tj["failing_seeds"].as_u64().unwrap() as usize, failing);
}

#[test]
fn the_diagnose_layout_puts_the_run_as_given_first_and_the_jacobian_error_large() {
    use servoscope::record::{Layout, Purpose, RunPanel, ViewKind};
    let names = ["ibvs_arkf", "ibvs_arkf+true_jacobian", "ibvs_arkf+no_noise"];
    let panels: Vec<RunPanel> = names
        .iter()
        .map(|n| RunPanel {
            name: n.to_string(),
            image_size_px: (640, 480),
            rendered: false,
        })
        .collect();
    let layout = Layout::diagnose(&panels);
    assert_eq!(layout.purpose, Purpose::Diagnose);
    let images = layout.views_of(ViewKind::ImagePlane);
    assert_eq!(images[0].title, "ibvs_arkf");
    assert_eq!(images.len(), 3);
    let series = layout.views_of(ViewKind::TimeSeries);
    let jacobian = series
        .iter()
        .find(|v| v.title.starts_with("‖Ĵ − J‖_F of the Jacobian used"))
        .expect("the Jacobian error panel");
    for n in names {
        let root = format!("/runs/{}", n.replace('+', "\\+"));
        assert!(jacobian.shows(&format!("{root}/jacobian/error_fro")), "{n}");
        assert!(
            jacobian.shows(&format!("{root}/controller/estimate_error_fro")),
            "{n}"
        );
    }
}
