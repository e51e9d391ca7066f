//! Scripted disturbances: each kind changes what the plant measures or how it moves, the
//! controllers are not told, bad input exits 2 naming its key with nothing written, and
//! `--disturb` is the same as the table in the scene file.

use crate::cli::{assert_exit, read_json, servoscope};
use servoscope::control::{self, Command, Observation};
use servoscope::math::{DVec, Real, Vec2, Vec3};
use servoscope::robot::Robot;
use servoscope::scene::{self, disturbance, Scene};
use servoscope::sim::{self, Plant, RunIo, RunSpec};
use servoscope::telemetry::Telemetry;
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// `scene` with the disturbance `spec` (the body of a `--disturb`) added.
fn disturbed(name: &str, spec: &str) -> Scene {
    let mut s = scene::load(name).unwrap();
    s.add_disturbances(&[disturbance::parse_flag("--disturb", spec).unwrap()])
        .unwrap();
    s
}

/// The measured pixels of a plant at `t_secs` (its truth brought there first).
fn measured_at(plant: &mut Plant, t_secs: Real) -> Vec<Option<Vec2>> {
    plant.advance_to(t_secs);
    plant.sense().measured_px
}

#[test]
fn a_bump_moves_the_measured_pixels_and_the_controllers_are_not_told() {
    let plain = scene::load("han2024_2dof").unwrap();
    let bumped = disturbed(
        "han2024_2dof",
        r#"kind = "camera_bump", at_secs = 3, rotation_deg = [0, 0, 5]"#,
    );
    // The prior is built from the scene's belief: the same with and without the bump.
    let (pa, pb) = (
        sim::prior_from_scene(&plain),
        sim::prior_from_scene(&bumped),
    );
    assert_eq!(pa.intrinsics, pb.intrinsics);
    assert_eq!(pa.ee_from_camera, pb.ee_from_camera);
    assert_eq!(pa.desired_px, pb.desired_px);
    // ... and so are the controllers' commands for the same observation.
    let px: Vec<Option<Vec2>> = measured_at(&mut Plant::new(&plain, 1), 0.0);
    let (q, qd) = (plain.task.q_init.clone(), DVec::zeros(2));
    for name in ["ibvs", "ibvs_kf", "ibvs_arkf"] {
        let spec = RunSpec {
            controller: control::resolve(name, &plain.controller_presets).unwrap(),
            seed: 1,
            duration_secs: 6.0,
        };
        let mut ca = sim::build_controller(&plain, &spec).unwrap();
        let mut cb = sim::build_controller(&bumped, &spec).unwrap();
        let obs = Observation {
            step: 0,
            time_secs: 0.0,
            features_px: &px,
            q: &q,
            qd: &qd,
            true_jacobian: None,
        };
        assert_eq!(ca.step(&obs).command, cb.step(&obs).command, "{name}");
    }
    // The plant measures through the bumped mount from 3 s on, not before.
    let (mut a, mut b) = (Plant::new(&plain, 1), Plant::new(&bumped, 1));
    assert_eq!(measured_at(&mut a, 2.99), measured_at(&mut b, 2.99));
    let (before, after) = (measured_at(&mut a, 3.0), measured_at(&mut b, 3.0));
    let bump = servoscope::math::iso_from_xyz_rpy([0.0; 3], [0.0, 0.0, 5f64.to_radians()]);
    let world_from_camera = plain.robot.fk(&b.q) * plain.camera.ee_from_camera * bump;
    for (i, p) in plain.target_points_world.iter().enumerate() {
        let p_cam = world_from_camera
            .inverse_transform_point(&(*p).into())
            .coords;
        let expected = plain.camera.intrinsics.project(&p_cam).unwrap();
        let got = after[i].unwrap();
        assert!(
            (got - expected).norm() < 1e-9,
            "point {i}: {got} vs {expected}"
        );
        let jump = (got - before[i].unwrap()).norm();
        assert!(jump > 10.0, "point {i} moved only {jump} px");
    }
    assert_eq!(b.truth().ee_from_camera, plain.camera.ee_from_camera * bump);
    assert_eq!(a.truth().ee_from_camera, plain.camera.ee_from_camera);
}

#[test]
fn a_zoom_scales_the_true_projections_about_the_principal_point() {
    let plain = scene::load("free_camera_square").unwrap();
    let zoomed = disturbed(
        "free_camera_square",
        r#"kind = "zoom", at_secs = 0.5, focal_scale = 1.2"#,
    );
    let (mut a, mut b) = (Plant::new(&plain, 1), Plant::new(&zoomed, 1));
    assert_eq!(measured_at(&mut a, 0.0), measured_at(&mut b, 0.0));
    a.advance_to(0.5);
    b.advance_to(0.5);
    let (pa, pb) = (a.sense(), b.sense());
    let k = plain.camera.intrinsics;
    let c = Vec2::new(k.cx_px, k.cy_px);
    for (x, y) in pa.true_px.iter().zip(&pb.true_px) {
        let (x, y) = (x.unwrap(), y.unwrap());
        assert!(((y - c) - (x - c) * 1.2).norm() < 1e-9, "{x} → {y}");
    }
    assert_eq!(pb.intrinsics.fx_px, k.fx_px * 1.2);
    assert_eq!(b.truth().intrinsics.cx_px, k.cx_px);
}

#[test]
fn a_target_move_ramps_linearly_and_then_stays() {
    let plain = scene::load("free_camera_square").unwrap();
    let moved = disturbed(
        "free_camera_square",
        r#"kind = "target_move", at_secs = 1, over_secs = 2, translation_m = [0.04, 0, 0]"#,
    );
    let mut p = Plant::new(&moved, 1);
    let shift = |p: &Plant| p.truth().target_points_world[0] - plain.target_points_world[0];
    for (t, expected) in [
        (0.5, 0.0),
        (1.0, 0.0),
        (2.0, 0.02),
        (3.0, 0.04),
        (4.0, 0.04),
    ] {
        p.advance_to(t);
        assert!(
            (shift(&p) - Vec3::new(expected, 0.0, 0.0)).norm() < 1e-12,
            "t = {t}: {}",
            shift(&p)
        );
    }
}

#[test]
fn a_dropout_hides_its_features_in_its_window_only() {
    let s = disturbed(
        "free_camera_square",
        r#"kind = "dropout", features = [1, 3], from_secs = 0.2, to_secs = 0.4"#,
    );
    let mut p = Plant::new(&s, 1);
    let dt = s.task.dt_secs;
    for k in 0..60 {
        let t = k as Real * dt;
        let sensed = {
            p.advance_to(t);
            p.sense()
        };
        let inside = (0.2 - 1e-9..=0.4 + 1e-9).contains(&t);
        for (i, m) in sensed.measured_px.iter().enumerate() {
            let hidden = inside && (i == 1 || i == 3);
            assert_eq!(m.is_none(), hidden, "step {k}, feature {i}");
        }
        // The features are still in view: only the measurement is gone.
        assert!(sensed.visibility.iter().all(|v| v.is_visible()));
    }
}

#[test]
fn outliers_hit_about_rate_times_the_measurements_in_their_window_and_keep_the_noise() {
    let mut noisy = scene::load("free_camera_square").unwrap();
    noisy.camera.noise = servoscope::camera::PixelNoise::Gaussian { sigma_px: 0.5 };
    let mut hit = noisy.clone();
    hit.add_disturbances(&[disturbance::parse_flag(
        "--disturb",
        r#"kind = "outliers", from_secs = 1, to_secs = 3, rate = 0.25, magnitude_px = 40"#,
    )
    .unwrap()])
        .unwrap();
    let (mut a, mut b) = (Plant::new(&noisy, 7), Plant::new(&hit, 7));
    let (mut inside, mut hits) = (0usize, 0usize);
    for k in 0..400 {
        let t = k as Real * noisy.task.dt_secs;
        let (x, y) = (measured_at(&mut a, t), measured_at(&mut b, t));
        let window = (1.0 - 1e-9..=3.0 + 1e-9).contains(&t);
        for (x, y) in x.iter().zip(&y) {
            let off = (y.unwrap() - x.unwrap()).norm();
            if window {
                inside += 1;
                if off > 0.0 {
                    // A gross error of exactly the magnitude on the same noise sample.
                    assert!((off - 40.0).abs() < 1e-9, "{off}");
                    hits += 1;
                }
            } else {
                // Outside the window, bit-identical pixels (common random numbers).
                assert_eq!(off, 0.0, "t = {t}");
            }
        }
    }
    // Binomial(inside, 0.25): within 4 σ of its mean.
    let (n, rate) = (inside as Real, 0.25);
    let sd = (n * rate * (1.0 - rate)).sqrt();
    assert!(
        (hits as Real - n * rate).abs() < 4.0 * sd,
        "{hits} hits of {inside}"
    );
}

/// M, G and C q̇ of an arm with a payload `m` minus the arm's: m Jvᵀ Jv, −m Jvᵀ g and
/// m Jvᵀ J̇v q̇ (a point mass at the end effector's origin).
fn check_point_mass(robot: &dyn Robot, gravity_world: Vec3, q: &DVec) {
    let m = 1.7;
    let loaded = robot.with_payload(m).expect("a torque-controlled arm");
    let (d0, d1) = (robot.dynamics().unwrap(), loaded.dynamics().unwrap());
    let jac = robot.jacobian_world(q);
    let jv = jac.rows(0, 3).into_owned();
    let dm = d1.mass_matrix(q) - d0.mass_matrix(q);
    let expected_m = jv.transpose() * &jv * m;
    assert!((&dm - &expected_m).norm() < 1e-9, "{dm} vs {expected_m}");
    let dg = d1.gravity_torque(q) - d0.gravity_torque(q);
    let expected_g = -(jv.transpose() * gravity_world) * m;
    assert!((&dg - &expected_g).norm() < 1e-9, "{dg} vs {expected_g}");
    // Coriolis: m Jvᵀ (J̇v q̇), J̇v q̇ by central differences along q̇.
    let qd = DVec::from_iterator(q.len(), (0..q.len()).map(|i| 0.7 - 0.3 * i as Real));
    let h = 1e-6;
    let jv_at = |q: &DVec| robot.jacobian_world(q).rows(0, 3).into_owned();
    let jdot_qd = (jv_at(&(q + &qd * h)) - jv_at(&(q - &qd * h))) / (2.0 * h) * &qd;
    let dc = d1.coriolis_torque(q, &qd) - d0.coriolis_torque(q, &qd);
    let expected_c = jv.transpose() * jdot_qd * m;
    assert!((&dc - &expected_c).norm() < 1e-6, "{dc} vs {expected_c}");
    assert_eq!(robot.fk(q), loaded.fk(q));
}

#[test]
fn a_payload_is_a_point_mass_at_the_end_effector_in_the_dynamics() {
    let han = scene::load("han2024_2dof").unwrap();
    let q = DVec::from_column_slice(&[0.3, -0.7]);
    check_point_mass(han.robot.as_ref(), Vec3::new(0.0, -9.81, 0.0), &q);
    // A D-H arm with dynamics: He 2022's arm, made torque-controlled.
    let text = scene::bundled_scene_source("he2022_task1")
        .unwrap()
        .replace("dynamic = false", "dynamic = true");
    let he = scene::parse(&text, "he.toml", "he").unwrap();
    assert!(he.robot.dynamics().is_some());
    let q = DVec::from_column_slice(&[0.2, -0.4, 0.5, 0.1, -0.3, 0.6][..he.robot.dof()]);
    check_point_mass(he.robot.as_ref(), Vec3::new(0.0, 0.0, -9.81), &q);
}

#[test]
fn a_payload_changes_the_arms_motion_under_the_same_torque() {
    let plain = scene::load("han2024_2dof").unwrap();
    let loaded = disturbed(
        "han2024_2dof",
        r#"kind = "payload", at_secs = 0.1, mass_kg = 2"#,
    );
    let (mut a, mut b) = (Plant::new(&plain, 1), Plant::new(&loaded, 1));
    let tau = Command::Torque(DVec::from_column_slice(&[1.0, -0.5]));
    let dt = plain.task.dt_secs;
    for k in 0..30 {
        let t = k as Real * dt;
        a.advance_to(t);
        b.advance_to(t);
        a.actuate(&tau, dt, plain.task.substeps);
        b.actuate(&tau, dt, plain.task.substeps);
        if k < 10 {
            assert_eq!(a.q, b.q, "step {k}: before the payload");
        }
    }
    assert!((&a.q - &b.q).norm() > 1e-3, "{} vs {}", a.q, b.q);
    assert_eq!(b.truth().payload_kg, 2.0);
}

#[test]
fn the_disturbance_is_an_event_at_its_step_and_the_metrics_are_in_the_summary() {
    let s = disturbed(
        "han2024_2dof",
        r#"kind = "camera_bump", at_secs = 1, translation_m = [0.01, 0, 0]"#,
    );
    let (trace, telemetry) = run_with_telemetry(&s, "ibvs", 2.5);
    let marks: Vec<u64> = telemetry
        .into_iter()
        .filter_map(|m| match m {
            Telemetry::Step { data, .. } => Some((data.step, data.events)),
            _ => None,
        })
        .filter(|(_, events)| events.iter().any(|e| e.message.starts_with("disturbance:")))
        .map(|(step, _)| step)
        .collect();
    assert_eq!(marks, vec![100]);
    let summary = servoscope::report::summarize(&trace);
    assert_eq!(summary.disturbances.len(), 1);
    let r = &summary.disturbances[0];
    assert_eq!((r.kind.as_str(), r.at_secs), ("camera_bump", 1.0));
    // The error right after the bump is above the error just before it.
    let before = trace.rows[99].error_norm_px;
    assert!(r.peak_error_px.unwrap() > before, "{r:?}");
    assert!(r.jacobian_rmsd_after.is_some());
    let moments = servoscope::report::moments(&trace);
    assert!(moments
        .iter()
        .any(|m| m.step == 100 && m.text.starts_with("disturbance: camera_bump")));
}

/// The han2024_2dof scene file with `tables` appended, written to `dir/s.toml`.
fn scene_file(dir: &Path, tables: &str) -> String {
    let text = scene::bundled_scene_source("han2024_2dof").unwrap();
    let path = dir.join("s.toml");
    std::fs::write(&path, format!("{text}\n{tables}\n")).unwrap();
    path.display().to_string()
}

/// Runs `args` in an empty directory: exit 2, stderr naming every `needles`, nothing
/// written but the scene file.
fn refused(args: &[&str], tables: &str, needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let path = scene_file(dir.path(), tables);
    let mut all = vec!["run", path.as_str(), "--json", "r.json", "--duration", "2"];
    all.extend_from_slice(args);
    let o = servoscope(&all, dir.path());
    assert_exit(&o, 2);
    let err = String::from_utf8_lossy(&o.stderr);
    for n in needles {
        assert!(err.contains(n), "`{n}` not in: {err}");
    }
    let files: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(files, vec!["s.toml".to_string()], "{err}");
}

#[test]
fn bad_disturbances_exit_2_naming_their_key_before_anything_is_written() {
    let t = |body: &str| format!("[[disturbances]]\n{body}");
    refused(
        &[],
        &t("kind = \"camera_bump\"\nat_secs = -1.0"),
        &["disturbances[0].at_secs", "s.toml:", "-1"],
    );
    // Past the run's end (2 s with --duration 2), with the line of the key.
    refused(
        &[],
        &t("kind = \"zoom\"\nat_secs = 2.5\nfocal_scale = 1.1"),
        &["disturbances[0].at_secs", "past the run's end"],
    );
    refused(
        &[],
        &t("kind = \"outliers\"\nfrom_secs = 0.5\nto_secs = 1.0\nrate = 1.5\nmagnitude_px = 5.0"),
        &["disturbances[0].rate", "1.5"],
    );
    refused(
        &[],
        &t("kind = \"zoom\"\nat_secs = 1.0\nfocal_scale = 0.0"),
        &["disturbances[0].focal_scale"],
    );
    refused(
        &[],
        &t("kind = \"quake\"\nat_secs = 1.0"),
        &[
            "disturbances[0].kind",
            "camera_bump, zoom, target_move, payload, outliers, dropout",
        ],
    );
    refused(
        &[],
        &t("kind = \"dropout\"\nfeatures = [0, 4]\nfrom_secs = 0.5\nto_secs = 1.0"),
        &["disturbances[0].features[1]", "4 target points"],
    );
    refused(
        &[],
        &t("kind = \"dropout\"\nfeatures = [0]\nfrom_secs = 1.5\nto_secs = 1.0"),
        &["disturbances[0].from_secs"],
    );
    refused(
        &[],
        &t("kind = \"payload\"\nat_secs = 1.0\nmass_kgs = 2.0"),
        &["mass_kgs", "disturbances[0]"],
    );
    // The same checks on the flag, naming it and the key.
    refused(
        &[
            "--disturb",
            r#"kind = "outliers", from_secs = 0.5, to_secs = 1, rate = -0.1, magnitude_px = 5"#,
        ],
        "",
        &["--disturb", "`rate`"],
    );
    refused(
        &["--disturb", r#"kind = "camera_bump", at_secs = 3"#],
        "",
        &["--disturb", "`at_secs`", "past the run's end"],
    );
    refused(
        &["--disturb", r#"kind = "camera_bump" at_secs = 1"#],
        "",
        &["--disturb"],
    );
    // A payload on the free camera: not applicable, naming the robot kind.
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "run",
            "free_camera_square",
            "--json",
            "r.json",
            "--disturb",
            r#"kind = "payload", at_secs = 1, mass_kg = 1"#,
        ],
        dir.path(),
    );
    assert_exit(&o, 2);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("free_camera") && err.contains("payload"),
        "{err}"
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

/// The runs of a results document without their timing fields.
fn runs_without_timing(doc: &serde_json::Value) -> serde_json::Value {
    let mut runs = doc["runs"].clone();
    for r in runs.as_array_mut().unwrap() {
        let r = r.as_object_mut().unwrap();
        r.remove("step_time_us");
        r.remove("realtime_factor");
    }
    runs
}

#[test]
fn the_flag_equals_the_table_in_the_scene_file() {
    let dir = tempfile::tempdir().unwrap();
    let spec = r#"kind = "camera_bump", at_secs = 1, rotation_deg = [2, 0, 0], translation_m = [0.005, 0, 0]"#;
    let path = scene_file(
        dir.path(),
        "[[disturbances]]\nkind = \"camera_bump\"\nat_secs = 1.0\nrotation_deg = [2.0, 0.0, 0.0]\ntranslation_m = [0.005, 0.0, 0.0]",
    );
    let common = [
        "--controllers",
        "ibvs,ibvs_kf",
        "--duration",
        "2.5",
        "--save",
        "x.rrd",
    ];
    let mut a = vec!["compare", path.as_str(), "--json", "file.json"];
    a.extend_from_slice(&common);
    assert_exit(&servoscope(&a, dir.path()), 0);
    let mut b = vec![
        "compare",
        "han2024_2dof",
        "--json",
        "flag.json",
        "--disturb",
        spec,
    ];
    b.extend_from_slice(&common);
    let o = servoscope(&b, dir.path());
    assert_exit(&o, 0);
    assert!(String::from_utf8_lossy(&o.stderr).contains("disturbance added to every run"));
    let (file, flag) = (
        read_json(dir.path(), "file.json"),
        read_json(dir.path(), "flag.json"),
    );
    assert_eq!(runs_without_timing(&file), runs_without_timing(&flag));
    assert_eq!(file["runs"][0]["disturbances"][0]["kind"], "camera_bump");
    assert_eq!(file["runs"][1]["disturbances"][0]["at_secs"], 1.0);
    assert_eq!(flag["disturbances"][0]["kind"], "camera_bump");
    assert_eq!(flag["disturbances"][0]["rotation_deg"][0], 2.0);
    assert!(file.get("disturbances").is_none());
    // An undisturbed run has no block.
    let o = servoscope(
        &[
            "run",
            "han2024_2dof",
            "--duration",
            "0.5",
            "--json",
            "plain.json",
            "--save",
            "y.rrd",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let plain = read_json(dir.path(), "plain.json");
    assert!(plain["runs"][0].get("disturbances").is_none());
    assert!(plain.get("disturbances").is_none());
}

#[test]
fn the_rendered_camera_draws_the_disturbed_truth() {
    let mut s = disturbed(
        "free_camera_square",
        r#"kind = "target_move", at_secs = 0.05, translation_m = [0.002, 0, 0]"#,
    );
    s.camera.model = servoscope::vision::CameraModel::Rendered;
    let mut p = Plant::new(&s, 1);
    let mut last = None;
    for k in 0..12 {
        p.advance_to(k as Real * s.task.dt_secs);
        last = Some(p.sense());
    }
    let sensed = last.unwrap();
    // The dots are drawn where the points now are: the detections follow the moved truth.
    let plain = scene::load("free_camera_square").unwrap();
    let before = Plant::new(&plain, 1).sense().true_px;
    for (i, (d, t)) in sensed
        .detection_error_px()
        .iter()
        .zip(&sensed.true_px)
        .enumerate()
    {
        assert!(*d < 0.5, "feature {i}: detection {d} px from the truth");
        let moved = (t.unwrap() - before[i].unwrap()).norm();
        assert!(moved > 1.0, "feature {i} moved {moved} px");
    }
}

/// The bundled disturbed scenes: each loads, holds one disturbance of each kind that applies
/// to its arm (no payload on he2022's kinematic arm), and a `run` of it with its default
/// controller exits 0 with one recovery entry per disturbance. The run is the scene's own
/// length (15 s and 18 s simulated, well under a second of wall time each): a shorter
/// `--duration` would end before the last disturbance, which is refused.
#[test]
fn the_bundled_disturbed_scenes_hold_each_kind_and_run() {
    let all = [
        "camera_bump",
        "zoom",
        "target_move",
        "payload",
        "outliers",
        "dropout",
    ];
    for (name, base, kinds) in [
        ("han2024_2dof_disturbed", "han2024_2dof", &all[..]),
        (
            "he2022_task1_disturbed",
            "he2022_task1",
            &["camera_bump", "zoom", "target_move", "outliers", "dropout"][..],
        ),
    ] {
        let s = scene::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let plain = scene::load(base).unwrap();
        assert!(plain.disturbances.is_empty(), "{base}");
        let mut got: Vec<&str> = s.disturbances.iter().map(|d| d.kind_name()).collect();
        got.sort_unstable();
        let mut want = kinds.to_vec();
        want.sort_unstable();
        assert_eq!(got, want, "{name}: one disturbance of each kind");
        // The same plant and task as the base scene, but for the longer run.
        assert_eq!(s.target_points_world, plain.target_points_world, "{name}");
        assert_eq!(s.task.desired_px, plain.task.desired_px, "{name}");
        assert_eq!(s.task.q_init, plain.task.q_init, "{name}");
        assert!(s.task.duration_secs > plain.task.duration_secs, "{name}");
        let dir = tempfile::tempdir().unwrap();
        let o = servoscope(&["run", name, "--json", "r.json", "-q"], dir.path());
        assert_exit(&o, 0);
        let doc = read_json(dir.path(), "r.json");
        let runs = doc["runs"].as_array().unwrap();
        assert_eq!(runs.len(), 1, "{name}");
        let d = runs[0]["disturbances"].as_array().unwrap();
        assert_eq!(d.len(), kinds.len(), "{name}");
    }
}

/// A run of `scene` with `controller` for `duration_secs` (seed 1): its trace and telemetry.
fn run_with_telemetry(
    scene: &Scene,
    controller: &str,
    duration_secs: Real,
) -> (servoscope::telemetry::RunTrace, Vec<Telemetry>) {
    let spec = RunSpec {
        controller: control::resolve(controller, &scene.controller_presets).unwrap(),
        seed: 1,
        duration_secs,
    };
    let c = sim::build_controller(scene, &spec).unwrap();
    let stop = AtomicBool::new(false);
    let (tx, rx) = crossbeam_channel::unbounded();
    let io = RunIo {
        telemetry: Some(&tx),
        stop: &stop,
        steps_done: None,
    };
    let trace = sim::run(scene, &spec, c, io);
    drop(tx);
    (trace, rx.iter().collect())
}

/// What the recording draws of the truth follows the disturbances: the telemetry carries
/// the moved target points at each step of a ramped move (and only then), and the zoomed
/// intrinsics and their frustum at the zoom's step; the saved recording logs the world's
/// target and the camera's projection at those steps.
#[test]
fn the_recording_draws_the_moved_target_and_the_zoomed_camera() {
    let mut s = disturbed(
        "han2024_2dof",
        r#"kind = "target_move", at_secs = 0.5, over_secs = 0.05, translation_m = [0.01, 0, 0]"#,
    );
    s.add_disturbances(&[disturbance::parse_flag(
        "--disturb",
        r#"kind = "zoom", at_secs = 1, focal_scale = 1.1"#,
    )
    .unwrap()])
        .unwrap();
    let (mut moved, mut zoomed) = (Vec::new(), Vec::new());
    for m in run_with_telemetry(&s, "ibvs", 1.5).1 {
        if let Telemetry::Step { data, .. } = m {
            if let Some(points) = &data.target_points_world {
                moved.push((data.step, points[0] - s.target_points_world[0]));
            }
            if let Some(camera) = &data.true_camera {
                zoomed.push((data.step, *camera));
            }
        }
    }
    // The ramp from 0.5 s to 0.55 s: steps 51–55 move it (step 50 is its start, at 0).
    let steps: Vec<u64> = moved.iter().map(|m| m.0).collect();
    assert_eq!(steps, vec![51, 52, 53, 54, 55], "{moved:?}");
    for (step, shift) in &moved {
        let expected = 0.01 * ((*step as Real - 50.0) / 5.0);
        assert!(
            (shift - Vec3::new(expected, 0.0, 0.0)).norm() < 1e-12,
            "step {step}: {shift}"
        );
    }
    assert_eq!(zoomed.len(), 1, "{zoomed:?}");
    let (step, camera) = zoomed[0];
    assert_eq!(step, 100);
    let k = &s.camera.intrinsics;
    assert_eq!(camera.intrinsics.fx_px, k.fx_px * 1.1);
    assert_eq!(camera.intrinsics.cx_px, k.cx_px);
    let plant = {
        let mut p = Plant::new(&s, 1);
        p.advance_to(1.0);
        p.frustum().corners_in_camera()
    };
    assert_eq!(camera.frustum_corners_camera, plant);

    // The saved recording.
    let dir = tempfile::tempdir().unwrap();
    let path = scene_file(
        dir.path(),
        r#"
[[disturbances]]
kind = "target_move"
at_secs = 0.5
over_secs = 0.05
translation_m = [0.01, 0, 0]

[[disturbances]]
kind = "zoom"
at_secs = 1
focal_scale = 1.1
"#,
    );
    let o = servoscope(
        &[
            "run",
            &path,
            "-c",
            "ibvs",
            "--duration",
            "1.5",
            "--save",
            "r.rrd",
            "-q",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let contents = servoscope::record::read_rrd(&dir.path().join("r.rrd")).unwrap();
    let steps_of = |entity: &str| -> Vec<i64> {
        contents
            .steps
            .get(entity)
            .map(|s| s.iter().copied().collect())
            .unwrap_or_default()
    };
    assert_eq!(steps_of("/world/target"), vec![0, 51, 52, 53, 54, 55]);
    let camera = steps_of("/runs/ibvs/camera");
    assert!(
        camera.contains(&0) && camera.contains(&100),
        "the camera's projection at 0 and at the zoom: {camera:?}"
    );
}
