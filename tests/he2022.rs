//! He 2022's scenes: the solved geometry reproduces Table II's pixels through the true
//! camera, and regenerating it gives the numbers in the scene files.

use servoscope::math::{DVec, Iso3, Real, Vec2, Vec3};
use servoscope::scene::{self, solve, Scene};

/// Four pixels.
type Pixels = [[Real; 2]; 4];

/// Table II: (initial, desired) pixels of the two tasks.
const TABLE_II: [(Pixels, Pixels); 2] = [
    (
        [[388.0, 178.0], [388.0, 45.0], [255.0, 178.0], [255.0, 45.0]],
        [
            [427.0, 522.0],
            [408.0, 436.0],
            [333.0, 553.0],
            [318.0, 465.0],
        ],
    ),
    (
        [
            [500.0, 826.0],
            [457.0, 696.0],
            [364.0, 860.0],
            [318.0, 731.0],
        ],
        [
            [693.0, 592.0],
            [685.0, 436.0],
            [532.0, 602.0],
            [512.0, 447.0],
        ],
    ),
];

/// Desired camera positions tried in order (our choice; the camera looks straight down);
/// the first from which the initial pose is reachable is used.
const DESIRED_CAMERA_XYZ: [[Real; 3]; 6] = [
    [0.32, 0.0, 0.45],
    [0.28, 0.0, 0.45],
    [0.24, 0.0, 0.40],
    [0.32, 0.0, 0.40],
    [0.20, 0.0, 0.40],
    [0.36, 0.0, 0.50],
];

fn desired_camera(xyz: [Real; 3]) -> Iso3 {
    let down = nalgebra::UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::PI);
    Iso3::from_parts(Vec3::from(xyz).into(), down)
}

fn pixels(p: &[[Real; 2]; 4]) -> Vec<Vec2> {
    p.iter().map(|p| Vec2::new(p[0], p[1])).collect()
}

/// The desired configuration for a desired camera position.
fn q_desired(scene: &Scene, xyz: [Real; 3]) -> Result<DVec, String> {
    let q0 = DVec::from_vec(vec![0.0, 0.3, 0.6, 0.0, 0.6, 0.0]);
    solve::camera_inverse_kinematics(
        scene.robot.as_ref(),
        &scene.camera.ee_from_camera,
        &desired_camera(xyz),
        &q0,
    )
}

/// Solves task `t` (0 or 1) on the scene's arm and true camera: the first desired camera
/// position that works, and the solution.
fn solve_task(scene: &Scene, t: usize) -> ([Real; 3], solve::SolvedTask) {
    let (initial, desired) = (pixels(&TABLE_II[t].0), pixels(&TABLE_II[t].1));
    let mut why = Vec::new();
    for xyz in DESIRED_CAMERA_XYZ {
        let attempt = q_desired(scene, xyz).and_then(|q_desired| {
            solve::solve(&solve::PixelTask {
                robot: scene.robot.as_ref(),
                intrinsics: scene.camera.intrinsics,
                ee_from_camera: scene.camera.ee_from_camera,
                q_desired,
                desired_px: &desired,
                initial_px: &initial,
                depth_m: 0.5,
            })
        });
        match attempt {
            Ok(s) => return (xyz, s),
            Err(e) => why.push(format!("{xyz:?}: {e}")),
        }
    }
    panic!("no desired camera position works: {why:?}");
}

#[test]
#[ignore = "prints the geometry for the scene files"]
fn print_geometry() {
    for (t, name) in ["he2022_task1", "he2022_task2"].iter().enumerate() {
        // The file itself may hold placeholders or old values: parse it with stand-in points
        // in front of the camera (the scene checker insists), to get the arm and camera.
        let scene = crate::scene::with_stand_in_target(name, true);
        let (xyz, solved) = solve_task(&scene, t);
        println!(
            "{name}: desired camera at {xyz:?}, residual {:.4} px",
            solved.residual_px
        );
        for p in &solved.target_points_world {
            println!("  [{:.7}, {:.7}, {:.7}],", p.x, p.y, p.z);
        }
        println!("q_init = {:?}", solved.q_init.as_slice());
    }
}

/// Projects the scene's target through its true camera at `q`.
fn project_at(scene: &Scene, q: &DVec) -> Vec<Vec2> {
    let cam = scene.robot.fk(q) * scene.camera.ee_from_camera;
    scene
        .target_points_world
        .iter()
        .map(|p| {
            let pc = cam.inverse_transform_point(&(*p).into()).coords;
            scene.camera.intrinsics.project(&pc).expect("in front")
        })
        .collect()
}

#[test]
fn the_scenes_reproduce_table_ii_within_half_a_pixel() {
    // The desired camera positions recorded in the scene files' comments.
    for (t, (name, xyz)) in [
        ("he2022_task1", [0.32, 0.0, 0.45]),
        ("he2022_task2", [0.20, 0.0, 0.40]),
    ]
    .into_iter()
    .enumerate()
    {
        let scene = scene::load(name).unwrap();
        let q_d = q_desired(&scene, xyz).unwrap();
        for (q, want, what) in [
            (&scene.task.q_init, &TABLE_II[t].0, "initial"),
            (&q_d, &TABLE_II[t].1, "desired"),
        ] {
            for (k, (got, want)) in project_at(&scene, q).iter().zip(want).enumerate() {
                let err = (got - Vec2::new(want[0], want[1])).norm();
                assert!(err < 0.5, "{name} {what} point {k}: {got:?} vs {want:?}");
            }
        }
        for (got, want) in scene.task.desired_px.iter().zip(&TABLE_II[t].1) {
            assert_eq!(
                [got.x, got.y],
                *want,
                "{name}: desired pixels are Table II's"
            );
        }
        // The controllers believe the rough calibration (39)–(40), not the truth.
        assert_eq!(scene.belief.intrinsics.fx_px, 860.3766);
        assert_ne!(scene.belief.intrinsics, scene.camera.intrinsics);
    }
}

mod controllers {
    use rand::{Rng, SeedableRng};
    use servoscope::control::{self, input_mapping_lambda};
    use servoscope::math::{pinv, DMat, DVec, Real};
    use servoscope::report::summarize;
    use servoscope::scene;
    use servoscope::sim::{self, RunSpec};
    use servoscope::telemetry::RunTrace;

    fn run(scene: &scene::Scene, kind: &str, extra: &[(&str, toml::Value)]) -> RunTrace {
        let mut controller = control::resolve(kind, &scene.controller_presets).unwrap();
        for (k, v) in extra {
            controller.settings.insert(k.to_string(), v.clone());
        }
        let spec = RunSpec {
            controller,
            seed: 1,
            duration_secs: scene.task.duration_secs,
        };
        sim::run_headless(scene, &spec).unwrap()
    }

    #[test]
    fn all_vsc_controllers_converge_on_both_tasks() {
        for name in ["he2022_task1", "he2022_task2"] {
            let scene = scene::load(name).unwrap();
            for kind in ["vsc", "vsc_im", "vsc_qn", "vsc_dij"] {
                let s = summarize(&run(&scene, kind, &[]));
                assert!(s.converged, "{name} {kind}: final {} px", s.final_error_px);
                assert_eq!(s.visibility_losses, 0, "{name} {kind}");
            }
        }
    }

    /// `vsc_dij`'s depth estimates against the true depths (from the true camera pose and
    /// the target) reach the truth by the end of the run.
    #[test]
    fn vsc_dij_learns_the_depths() {
        let scene = scene::load("he2022_task1").unwrap();
        let spec = RunSpec {
            controller: control::resolve("vsc_dij", &scene.controller_presets).unwrap(),
            seed: 1,
            duration_secs: scene.task.duration_secs,
        };
        let c = sim::build_controller(&scene, &spec).unwrap();
        let stop = std::sync::atomic::AtomicBool::new(false);
        let (tx, rx) = crossbeam_channel::unbounded();
        let io = sim::RunIo {
            telemetry: Some(&tx),
            stop: &stop,
            steps_done: None,
        };
        let trace = sim::run(&scene, &spec, c, io);
        drop(tx);
        assert!(trace.final_error_px <= trace.tolerance_px);
        // (estimated, true) depths of every point, every step.
        let mut pairs = Vec::new();
        for m in rx.iter() {
            let servoscope::telemetry::Telemetry::Step { data, .. } = m else {
                continue;
            };
            let est: Vec<Real> = (0..4)
                .map(|i| {
                    data.controller_scalars
                        .iter()
                        .find(|(k, _)| *k == format!("depth_estimate_m_{i}"))
                        .map(|(_, v)| *v)
                        .unwrap()
                })
                .collect();
            let truth: Vec<Real> = scene
                .target_points_world
                .iter()
                .map(|p| {
                    data.world_from_camera
                        .inverse_transform_point(&(*p).into())
                        .z
                })
                .collect();
            pairs.push((est, truth));
        }
        let err = |k: usize| {
            let (e, t) = &pairs[k];
            e.iter()
                .zip(t)
                .map(|(a, b)| (a - b).abs() / b)
                .fold(0.0, Real::max)
        };
        // Measured (the depth filter, 2026-12-17): 43 % at the start (the assumed 0.5 m), 14 %
        // after 1 s, 1.2 % at the end (the printed gradient step: 84 % after 1 s, while the
        // rough mount and intrinsics bias the early updates, and 1.4 % at the end).
        let (start, end) = (err(0), err(pairs.len() - 1));
        assert!(start > 0.3, "{start}");
        assert!(end < 0.05, "worst relative depth error at the end {end}");
    }

    #[test]
    fn vsc_im_with_zero_learning_rate_is_vsc() {
        let scene = scene::load("he2022_task1").unwrap();
        let base = run(&scene, "vsc", &[]);
        let im = run(
            &scene,
            "vsc_im",
            &[("learning_rate", toml::Value::Float(0.0))],
        );
        let a: Vec<Real> = base.rows.iter().map(|r| r.error_norm_px).collect();
        let b: Vec<Real> = im.rows.iter().map(|r| r.error_norm_px).collect();
        assert_eq!(a, b);
        // And with the paper's η it is not (the mapping does act).
        let im = run(&scene, "vsc_im", &[]);
        let c: Vec<Real> = im.rows.iter().map(|r| r.error_norm_px).collect();
        assert_ne!(a, c);
    }

    #[test]
    fn lambda_is_zero_below_the_excitation_threshold() {
        let e = DVec::from_vec(vec![3.0, -2.0, 1.0, 4.0]);
        // ρ_max(0.1 Δeᵀ Δe) = 0.1 ‖Δe‖² for one column.
        for (scale, on) in [(1.0, false), (7.0, false), (7.1, true), (20.0, true)] {
            let de = DMat::from_column_slice(4, 1, &[scale, 0.0, 0.0, 0.0]);
            let (lambda, rho) = input_mapping_lambda(&de, &e, 0.1, 0.01, 5.0);
            assert!((rho - 0.1 * scale * scale).abs() < 1e-9);
            assert_eq!(lambda.is_some(), on, "scale {scale}: ρ = {rho}");
        }
    }

    /// Theorem 2 on a linear error model e(k+1) = e(k) + T L V with a constant L, the base
    /// law F = λ L⁺ and window data generated by the same model: one step with input mapping
    /// never ends with a larger ‖e‖_Q than the base law.
    #[test]
    fn input_mapping_never_increases_the_one_step_error_on_a_linear_model() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (t, q) = (0.04, 0.1);
        let mut active = 0;
        for case in 0..500 {
            let l = DMat::from_fn(8, 6, |_, _| rng.random_range(-500.0..500.0));
            let f = pinv(&l) * rng.random_range(0.2..5.0);
            let window = rng.random_range(1..6);
            let vs = DMat::from_fn(6, window, |_, _| rng.random_range(-0.2..0.2));
            let de = &l * &vs * t;
            let e = DVec::from_fn(8, |_, _| rng.random_range(-300.0..300.0));
            let eta = rng.random_range(0.0..2.0);
            let base = &e - &l * (&f * &e) * t;
            let (lambda, _) = input_mapping_lambda(&de, &e, q, eta, 5.0);
            let Some(lambda) = lambda else { continue };
            active += 1;
            let v = -(&f * (&e + &de * &lambda)) + &vs * &lambda;
            let mapped = &e + &l * v * t;
            let (nb, nm) = (base.norm_squared() * q, mapped.norm_squared() * q);
            assert!(nm <= nb * (1.0 + 1e-9) + 1e-9, "case {case}: {nm} > {nb}");
        }
        assert!(active > 400, "{active}");
    }
}

#[test]
fn the_experiment_writes_rows_for_both_tasks_and_the_sweeps() {
    use servoscope::experiment::{he2022, Context, Outcome};
    let dir = tempfile::tempdir().unwrap();
    let sinks = servoscope::record::SinkOptions {
        save: Some(dir.path().join("h.rrd")),
        ..Default::default()
    };
    let stop = std::sync::atomic::AtomicBool::new(false);
    let ctx = Context {
        recording: Some(&sinks),
        ..Context::quiet(&stop)
    };
    let settings = he2022::He2022Settings {
        sweeps: vec![he2022::Sweep::parse("l=2,8").unwrap()],
        ..Default::default()
    };
    let mut out = he2022::run(&ctx, &settings).unwrap();
    servoscope::experiment::close_recordings(&mut out);
    assert!(!out.meta().interrupted && out.meta().record_error.is_none());
    assert_eq!(out.meta().recordings.len(), 2);
    let json = out.json();
    let table = json["table"].as_array().unwrap();
    // 4 controllers + 2 sweep points, per task.
    assert_eq!(table.len(), 12);
    for r in table {
        for key in [
            "task",
            "controller",
            "time_to_eps_secs",
            "final_error_px",
            "max_camera_speed",
            "step_time_us_max",
        ] {
            assert!(r.get(key).is_some(), "missing {key}");
        }
        assert!(r["max_camera_speed"].as_f64().unwrap() > 0.0);
    }
    assert!(table.iter().any(|r| r["sweep"] == "l=8"));
    for run in json["runs"].as_array().unwrap() {
        crate::cli::assert_run_contract(run);
    }
    let text = out.render();
    assert!(
        text.contains("paper: ") && text.contains("he2022_task2"),
        "{text}"
    );
    // The recordings (one per task) carry λ(k) of Fig. 9, the window and ‖e‖².
    for task in ["task1", "task2"] {
        let path = dir.path().join(format!("h-{task}.rrd"));
        let rrd = servoscope::record::read_rrd(&path).unwrap();
        for p in [
            "/runs/vsc_im/controller/im_lambda_0",
            "/runs/vsc_im/controller/im_rho_max",
            "/runs/vsc_im_l8/controller/im_lambda_7",
            "/runs/vsc_im_l8/controller/im_delta_e_norm_7",
            "/runs/vsc/controller/error_sq_px2",
        ] {
            assert!(rrd.entity_paths.contains(p), "{task}: missing {p}");
        }
    }
    // A bad sweep is an input error that names the key.
    let o = crate::cli::servoscope(&["experiment", "he2022", "--sweep", "window=3"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown sweep key `window`"));
}
