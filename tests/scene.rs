//! Scene files: bundled scenes load, the Han 2024 geometry reproduces the paper's pixels,
//! and bad input gets one clear error naming file, line, column and key.

use servoscope::math::{DVec, Vec2};
use servoscope::scene::{self, Scene, SceneError};

/// A bundled scene with stand-in target points in front of the camera (its file may hold
/// placeholders or old values, and the checker insists on visible points at the start), for
/// its arm and camera; `zero_q_init` also replaces `task.q_init` by six zeros (6-DOF arms).
pub(crate) fn with_stand_in_target(name: &str, zero_q_init: bool) -> Scene {
    let text = scene::bundled_scene_source(name).unwrap();
    [-2.0, 2.0]
        .iter()
        .flat_map(|&a| [[0.0, 0.0, a], [a, 0.0, 0.0], [0.0, a, 0.0]])
        .find_map(|c| {
            let pts: Vec<String> = (0..4)
                .map(|i| {
                    format!(
                        "[{}, {}, {}]",
                        c[0] + 0.01 * i as f64,
                        c[1] + 0.01 * (i / 2) as f64,
                        c[2]
                    )
                })
                .collect();
            let mut t = text.to_string();
            let start = t.find("points_m = [").unwrap();
            let end = start + t[start..].find("\n]").unwrap() + 2;
            t.replace_range(start..end, &format!("points_m = [{}]", pts.join(", ")));
            if zero_q_init {
                let start = t.find("q_init = ").unwrap();
                let end = start + t[start..].find('\n').unwrap();
                t.replace_range(start..end, "q_init = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]");
            }
            scene::parse(&t, name, name).ok()
        })
        .expect("a stand-in target in front of the camera")
}

fn project_all(scene: &Scene, q: &DVec) -> Vec<Vec2> {
    let world_from_camera = scene.robot.fk(q) * scene.camera.ee_from_camera;
    scene
        .target_points_world
        .iter()
        .map(|p| {
            let p_cam = world_from_camera
                .inverse_transform_point(&(*p).into())
                .coords;
            scene.camera.intrinsics.project(&p_cam).expect("in front")
        })
        .collect()
}

#[test]
fn every_bundled_scene_loads() {
    for name in scene::bundled_scene_names() {
        let s = scene::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.name, name);
        assert!(!s.description.is_empty(), "{name} has no description");
        assert_eq!(s.task.desired_px.len(), s.target_points_world.len());
    }
}

#[test]
fn han2024_reproduces_the_paper_pixels_within_half_a_pixel() {
    let s = scene::load("han2024_2dof").unwrap();
    let a = 0.100759;
    let initial = [(529.5, 97.8), (729.5, 97.8), (729.5, 297.8), (529.5, 297.8)];
    let desired = [
        (454.8, 377.7),
        (654.8, 377.7),
        (654.8, 577.7),
        (454.8, 577.7),
    ];
    let at_init = project_all(&s, &DVec::from_column_slice(&[-a, a]));
    let at_goal = project_all(&s, &DVec::from_column_slice(&[a, -a]));
    for i in 0..4 {
        let e0 = (at_init[i] - Vec2::new(initial[i].0, initial[i].1)).norm();
        let e1 = (at_goal[i] - Vec2::new(desired[i].0, desired[i].1)).norm();
        assert!(
            e0 < 0.5,
            "initial pixel {i}: {:?} off by {e0:.3} px",
            at_init[i]
        );
        assert!(
            e1 < 0.5,
            "desired pixel {i}: {:?} off by {e1:.3} px",
            at_goal[i]
        );
    }
    // The scene's desired pixels are the paper's, and the goal holds against gravity.
    for (got, want) in s.task.desired_px.iter().zip(desired) {
        assert!((got - Vec2::new(want.0, want.1)).norm() < 1e-9);
    }
    let g = s
        .robot
        .dynamics()
        .expect("torque-controlled")
        .gravity_torque(&DVec::from_column_slice(&[a, -a]));
    assert!(
        g.amax() < 10.0,
        "holding torque {g} exceeds the 10 N·m limit"
    );
}

const GOOD: &str = include_str!("../scenes/free_camera_square.toml");

fn parse(text: &str) -> Result<Scene, SceneError> {
    scene::parse(text, "test.toml", "test")
}

#[test]
fn a_wrong_type_names_file_line_column_and_key() {
    let text = GOOD.replace("dt_secs = 0.01", "dt_secs = \"fast\"");
    let line = text.lines().position(|l| l.contains("\"fast\"")).unwrap() + 1;
    match parse(&text) {
        Err(SceneError::Parse {
            path,
            line: l,
            column,
            key,
            message,
        }) => {
            assert_eq!(path, "test.toml");
            assert_eq!(l, line, "{message}");
            assert_eq!(column, 11, "column of the value");
            assert_eq!(key, "task.dt_secs");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn a_syntax_error_names_line_and_key() {
    let text = GOOD.replace("tolerance_px = 0.5", "tolerance_px = = 0.5");
    let line = text.lines().position(|l| l.contains("= = 0.5")).unwrap() + 1;
    let err = parse(&text).unwrap_err();
    let msg = err.to_string();
    assert!(msg.starts_with(&format!("test.toml:{line}:")), "{msg}");
    assert!(msg.contains("tolerance_px"), "{msg}");
}

#[test]
fn an_unknown_key_is_rejected_with_its_name() {
    let text = GOOD.replace("substeps = 1", "substeps = 1\nsubstepz = 2");
    let msg = parse(&text).unwrap_err().to_string();
    assert!(msg.contains("substepz"), "{msg}");
}

fn invalid_key(text: &str) -> String {
    match parse(text) {
        Err(SceneError::Invalid { key, .. }) => key,
        other => panic!("expected an invalid-scene error, got {other:?}"),
    }
}

#[test]
fn invalid_physics_is_rejected_before_a_run() {
    assert_eq!(
        invalid_key(&GOOD.replace("dt_secs = 0.01", "dt_secs = 0.0")),
        "task.dt_secs"
    );
    assert_eq!(
        invalid_key(&GOOD.replace("dt_secs = 0.01", "dt_secs = -0.01")),
        "task.dt_secs"
    );
    assert_eq!(
        invalid_key(&GOOD.replace("fx_px = 600.0", "fx_px = 0.0")),
        "camera.intrinsics.fx_px"
    );
    // Target behind the camera at the start: the camera looks up instead of down.
    let up = GOOD.replace(
        "camera_init = { xyz_m = [0.05, -0.03, 0.7], rpy_deg = [180.0, 0.0, 70.0] }",
        "camera_init = { xyz_m = [0.05, -0.03, 0.7], rpy_deg = [0.0, 0.0, 70.0] }",
    );
    assert!(invalid_key(&up).starts_with("target.points_m"));
    // Non-positive mass of an arm.
    let han = scene::bundled_scene_source("han2024_2dof").unwrap();
    let bad = han.replace("m1_kg = 23.902", "m1_kg = -1.0");
    assert_eq!(
        scene::parse(&bad, "han.toml", "han")
            .map(|_| ())
            .map_err(|e| match e {
                SceneError::Invalid { key, .. } => key,
                e => e.to_string(),
            }),
        Err("robot.planar2r.m1_kg".to_string())
    );
}

#[test]
fn an_unknown_scene_lists_the_bundled_ones() {
    let msg = scene::load("no_such_scene").unwrap_err().to_string();
    for name in scene::bundled_scene_names() {
        assert!(msg.contains(name), "{msg}");
    }
}

fn invalid(text: &str) -> (String, Option<usize>, String) {
    match parse(text) {
        Err(SceneError::Invalid {
            key, line, message, ..
        }) => (key, line, message),
        other => panic!("expected an invalid-scene error, got {other:?}"),
    }
}

#[test]
fn an_invalid_value_names_its_line_and_column() {
    let text = GOOD.replace("dt_secs = 0.01", "dt_secs = 0.0");
    let line = text
        .lines()
        .position(|l| l.contains("dt_secs = 0.0"))
        .unwrap()
        + 1;
    let err = parse(&text).unwrap_err();
    match &err {
        SceneError::Invalid {
            line: l, column, ..
        } => {
            assert_eq!(*l, Some(line));
            assert_eq!(*column, Some(11), "column of the value");
        }
        other => panic!("{other:?}"),
    }
    assert!(
        err.to_string().starts_with(&format!(
            "test.toml:{line}:11: invalid scene: `task.dt_secs`"
        )),
        "{err}"
    );
    // A value inside an inline table and a list.
    let text = GOOD.replace(
        "[0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]",
        "[0.1, 0.1, 0.0], [-0.1, 0.1, 1e300]]",
    );
    let (key, line, _) = invalid(&text);
    assert_eq!(key, "target.points_m[3][2]");
    assert_eq!(
        line,
        Some(text.lines().position(|l| l.contains("1e300")).unwrap() + 1)
    );
}

#[test]
fn a_missing_key_is_named_in_full() {
    let text = GOOD.replace("points_m = ", "points = ");
    match parse(&text) {
        Err(SceneError::Parse { key, message, .. }) => {
            // Unknown `points` or missing `points_m`, whichever serde reports first.
            assert!(key.starts_with("target"), "{key}: {message}");
        }
        other => panic!("{other:?}"),
    }
    let han = scene::bundled_scene_source("han2024_2dof").unwrap();
    let text = han.replacen("width_px = 1024\n", "", 1);
    assert!(text.len() < han.len());
    match scene::parse(&text, "han.toml", "han") {
        Err(SceneError::Parse { key, .. }) => assert_eq!(key, "camera.width_px"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_unknown_robot_kind_lists_the_valid_ones() {
    let text = GOOD.replace("kind = \"free_camera\"", "kind = \"scara\"");
    match parse(&text) {
        Err(SceneError::Parse { key, message, .. }) => {
            assert_eq!(key, "robot.kind");
            for kind in servoscope::robot::RobotKind::ALL {
                assert!(message.contains(kind.as_str()), "{message}");
            }
        }
        other => panic!("{other:?}"),
    }
}

/// (scene, text to replace, replacement, key the error must name).
const OUT_OF_RANGE: &[(&str, &str, &str, &str)] = &[
    // The two reported hangs' scene side and their relatives.
    (
        "he2022_task1",
        "[[427.0, 522.0]",
        "[[1e300, 522.0]",
        "task.desired_px[0][0]",
    ),
    (
        "he2022_task1",
        "[[427.0, 522.0]",
        "[[-1.0, 522.0]",
        "task.desired_px[0][0]",
    ),
    (
        "he2022_task1",
        "[[427.0, 522.0]",
        "[[427.0, 961.0]",
        "task.desired_px[0][1]",
    ),
    (
        "he2022_task1",
        "fx_px = 886.1879",
        "fx_px = 1e300",
        "camera.intrinsics.fx_px",
    ),
    (
        "he2022_task1",
        "cx_px = 696.1657",
        "cx_px = 1e9",
        "camera.intrinsics.cx_px",
    ),
    (
        "he2022_task1",
        "cx_px = 686.1657",
        "cx_px = -1e9",
        "belief.intrinsics.cx_px",
    ),
    (
        "he2022_task1",
        "depth_m = 0.5",
        "depth_m = 1e300",
        "belief.depth_m",
    ),
    (
        "he2022_task1",
        "d_m = 0.242",
        "d_m = 1e300",
        "robot.links[0].d_m",
    ),
    (
        "he2022_task1",
        "joint_sign = -1.0",
        "joint_sign = 0.5",
        "robot.links[4].joint_sign",
    ),
    (
        "he2022_task1",
        "far_m = 5.0",
        "far_m = 1e300",
        "camera.far_m",
    ),
    (
        "he2022_task1",
        "dt_secs = 0.04",
        "dt_secs = 1e300",
        "task.dt_secs",
    ),
    (
        "he2022_task1",
        "dt_secs = 0.04",
        "dt_secs = 1e-300",
        "task.dt_secs",
    ),
    (
        "he2022_task1",
        "substeps = 1",
        "substeps = 100000",
        "task.substeps",
    ),
    // 50 000 s at 40 ms is 1.25·10⁶ steps, over the bound.
    (
        "he2022_task1",
        "duration_secs = 8.0",
        "duration_secs = 50000.0",
        "task.duration_secs",
    ),
    (
        "he2022_task1",
        "duration_secs = 8.0",
        "duration_secs = 1e300",
        "task.duration_secs",
    ),
    (
        "he2022_task1",
        "tolerance_px = 5.0",
        "tolerance_px = 1e300",
        "task.tolerance_px",
    ),
    (
        "he2022_task1",
        "q_init = [-0.0008121,",
        "q_init = [1e300,",
        "task.q_init[0]",
    ),
    // q_init outside the joint limits.
    (
        "he2022_task1",
        "q_init = [-0.0008121,",
        "q_init = [3.5,",
        "task.q_init[0]",
    ),
    (
        "he2022_task1",
        "q_min_rad = [-3.14,",
        "q_min_rad = [-1e300,",
        "robot.limits.q_min_rad[0]",
    ),
    (
        "he2022_task1",
        "q_min_rad = [-3.14,",
        "q_min_rad = [inf,",
        "robot.limits.q_min_rad[0]",
    ),
    (
        "he2022_task1",
        "qd_max_rad_s = [1.5,",
        "qd_max_rad_s = [1e300,",
        "robot.limits.qd_max_rad_s[0]",
    ),
    (
        "he2022_task1",
        "rpy_deg = [0.4384632,",
        "rpy_deg = [1e300,",
        "camera.mount.rpy_deg[0]",
    ),
    (
        "he2022_task1",
        "xyz_m = [-0.0361,",
        "xyz_m = [1e300,",
        "camera.mount.xyz_m[0]",
    ),
    (
        "han2024_2dof",
        "m1_kg = 23.902",
        "m1_kg = 1e300",
        "robot.planar2r.m1_kg",
    ),
    (
        "han2024_2dof",
        "gravity_m_s2 = 9.81",
        "gravity_m_s2 = 1e300",
        "robot.planar2r.gravity_m_s2",
    ),
    (
        "han2024_2dof",
        "tau_max_nm = [10.0, 10.0]",
        "tau_max_nm = [10.0, -1.0]",
        "robot.limits.tau_max_nm[1]",
    ),
    // The joint servo (computed torque, gain 5000 /s) at h = 1 ms is unstable under RK4.
    (
        "han2024_2dof",
        "[robot]",
        "[robot]\nvelocity_servo_gain_per_s = 5000.0",
        "robot.velocity_servo_gain_per_s",
    ),
    (
        "free_camera_occlusion",
        "radius_m = 0.012",
        "radius_m = 1e300",
        "obstacles[0].radius_m",
    ),
    (
        "free_camera_occlusion",
        "sigma_px = 0.3",
        "sigma_px = 1e300",
        "camera.noise.sigma_px",
    ),
    (
        "free_camera_square",
        "camera_desired = { xyz_m = [0.0, 0.0, 0.5]",
        "camera_desired = { xyz_m = [0.3, 0.0, 0.5]",
        "task.camera_desired",
    ),
    (
        "free_camera_square",
        "width_px = 640",
        "width_px = 4000000",
        "camera.width_px",
    ),
];

#[test]
fn out_of_range_values_are_rejected_naming_the_key() {
    for (name, from, to, key) in OUT_OF_RANGE {
        let source = scene::bundled_scene_source(name).unwrap();
        assert!(source.contains(from), "{name}: `{from}` not found");
        let text = source.replacen(from, to, 1);
        let started = std::time::Instant::now();
        match scene::parse(&text, "edited.toml", name) {
            Err(SceneError::Invalid {
                key: got, message, ..
            }) => assert_eq!(got, *key, "{name}: {to}: {message}"),
            other => panic!("{name}: {to}: expected an error on `{key}`, got {other:?}"),
        }
        assert!(
            started.elapsed().as_secs_f64() < 1.0,
            "{name}: {to} took long"
        );
    }
}

/// The two reported hangs (issue 14), driven as the CLI does, each within a few seconds:
/// the scene-side one is rejected by the scene, the controller-side one by the controller.
#[test]
fn the_reported_hangs_end_with_named_errors() {
    use servoscope::{control, sim};
    let run = |name: &'static str, from: &'static str, to: &'static str| {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let text = scene::bundled_scene_source(name)
                .unwrap()
                .replacen(from, to, 1);
            let result = scene::parse(&text, "edited.toml", name)
                .map_err(|e| e.to_string())
                .and_then(|s| {
                    let controller = control::resolve(&s.default_controller, &s.controller_presets)
                        .map_err(|e| e.to_string())?;
                    let spec = sim::RunSpec {
                        controller,
                        seed: 1,
                        duration_secs: 10.0 * s.task.dt_secs,
                    };
                    sim::build_controller(&s, &spec)
                        .map(|_| ())
                        .map_err(|e| e.to_string())
                });
            let _ = tx.send(result);
        });
        rx.recv_timeout(std::time::Duration::from_secs(10))
            .unwrap_or_else(|_| panic!("{name}: {to} hangs"))
    };
    let e = run("he2022_task1", "[[427.0, 522.0]", "[[1e300, 522.0]").unwrap_err();
    assert!(e.contains("task.desired_px[0][0]"), "{e}");
    let e = run(
        "wang_irb120_task1",
        "omega_u_px = [-289.0, 352.0]",
        "omega_u_px = [-289.0, 1e300]",
    )
    .unwrap_err();
    assert!(e.contains("qmm_mpc") && e.contains("omega_u_px"), "{e}");
}
