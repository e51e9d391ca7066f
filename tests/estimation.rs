//! Image-Jacobian estimators: convergence on a constant map, equivalences (ARKF with α = 1
//! vs KF, block path vs full form), eq. (20), the secant condition, and robustness at rest
//! or with missing features. Plus the truth they are scored against.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use servoscope::camera::Intrinsics;
use servoscope::control::{Command, Kinematics};
use servoscope::estimation::{
    adaptive_factor, pose_change, AlphaShape, AlphaZero, Arkf, ArkfForm, ArkfSettings, Broyden,
    BroydenSettings, EstimatorInput, InitialEstimate, InnovationCovariance, JacobianEstimator, Kf,
    KfSettings, RobustSettings, RoughModel,
};
use servoscope::math::{DMat, DVec, Iso3, Real, Twist, Vec2};
use servoscope::sim::Plant;

const FEATURES: usize = 4;

fn model() -> RoughModel {
    RoughModel {
        intrinsics: Intrinsics {
            fx_px: 1450.0,
            fy_px: 1450.0,
            cx_px: 500.0,
            cy_px: 525.0,
        },
        depth_m: 0.55,
        desired_px: vec![
            Vec2::new(454.8, 377.7),
            Vec2::new(654.8, 377.7),
            Vec2::new(654.8, 577.7),
            Vec2::new(454.8, 577.7),
        ],
    }
}

/// A fixed 8×6 map of the size of a real interaction matrix (px/m, px/rad).
fn constant_map(rng: &mut ChaCha8Rng) -> DMat {
    DMat::from_fn(2 * FEATURES, 6, |_, c| {
        let scale = if c < 3 { 3000.0 } else { 1500.0 };
        rng.random_range(-1.0..1.0) * scale
    })
}

/// One synthetic step: pixels, pose change.
struct Step {
    px: Vec<Option<Vec2>>,
    dr: Option<Twist>,
}

/// Pixels that move by `l · Δr` (plus `noise_px` of Gaussian noise on Z) for random,
/// exciting Δr of size `scale_m` (metres and radians), starting at the desired pixels.
/// Feature `missing` (if any) is hidden on every third step.
fn linear_sequence(
    l: &DMat,
    steps: usize,
    scale_m: Real,
    noise_px: Real,
    missing: Option<usize>,
    seed: u64,
) -> Vec<Step> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut s: Vec<Vec2> = model().desired_px.clone();
    let mut out = vec![Step {
        px: s.iter().map(|p| Some(*p)).collect(),
        dr: None,
    }];
    for k in 1..steps {
        // Occasionally a much larger or much smaller motion, so the residual statistic moves.
        let size = scale_m * [1.0, 1.0, 0.2, 5.0][k % 4];
        let dr = Twist::from_fn(|_, _| normal.sample(&mut rng) * size);
        let dz = l * DVec::from_column_slice(dr.as_slice());
        for (i, p) in s.iter_mut().enumerate() {
            p.x += dz[2 * i] + noise_px * normal.sample(&mut rng);
            p.y += dz[2 * i + 1] + noise_px * normal.sample(&mut rng);
        }
        let px = s
            .iter()
            .enumerate()
            .map(|(i, p)| (Some(i) != missing || k % 3 != 0).then_some(*p))
            .collect();
        out.push(Step { px, dr: Some(dr) });
    }
    out
}

fn feed(e: &mut dyn JacobianEstimator, step: &Step) {
    e.update(&EstimatorInput {
        features_px: &step.px,
        pose_change: step.dr,
    });
}

fn rel_error(a: &DMat, b: &DMat) -> Real {
    (a - b).norm() / b.norm()
}

#[test]
fn kf_and_arkf_converge_to_a_constant_linear_map() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let l = constant_map(&mut rng);
    let data = linear_sequence(&l, 400, 1e-3, 0.0, None, 11);
    let mut kf = Kf::new(
        KfSettings {
            initial: InitialEstimate::Zero,
            robust: RobustSettings::off(),
            ..KfSettings::default()
        },
        model(),
    );
    let mut arkf = Arkf::new(
        ArkfSettings {
            initial: InitialEstimate::Zero,
            robust: RobustSettings::off(),
            ..ArkfSettings::default()
        },
        model(),
    );
    let mut arkf_continuous = Arkf::new(
        ArkfSettings {
            initial: InitialEstimate::Zero,
            robust: RobustSettings::off(),
            alpha_shape: Some(AlphaShape::Continuous),
            innovation_covariance: InnovationCovariance::WithR,
            ..ArkfSettings::default()
        },
        model(),
    );
    for (k, step) in data.iter().enumerate() {
        feed(&mut kf, step);
        feed(&mut arkf, step);
        feed(&mut arkf_continuous, step);
        if k == 5 {
            // Not there yet: the test can fail.
            assert!(rel_error(kf.estimate(), &l) > 1e-2);
        }
    }
    for (name, e) in [
        ("kf", kf.estimate()),
        ("arkf", arkf.estimate()),
        ("arkf_continuous", arkf_continuous.estimate()),
    ] {
        let err = rel_error(e, &l);
        assert!(err < 1e-6, "{name}: relative error {err:e}");
    }
}

/// Under 0.5 px of pixel noise on a constant map, the noise-aware estimators end closer to
/// the truth than the same estimators as printed (which track the noise: the paper's Q
/// keeps a memory of a few steps, Broyden's secant step fits every Z exactly).
#[test]
fn noise_aware_estimators_beat_the_printed_ones_under_pixel_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let l = constant_map(&mut rng);
    let data = linear_sequence(&l, 400, 1e-3, 0.5, None, 17);
    let mut errors = Vec::new();
    // The structured prior claims the rough model's rotational columns to 10 %; this map is
    // random, unrelated to the model, so it is off here (it is measured on the scenes, in
    // `noise::the_structured_prior_fixes_the_failing_seeds`).
    let robust_on = RobustSettings {
        rotation_prior_relative_error: 0.0,
        ..RobustSettings::default()
    };
    for robust in [robust_on, RobustSettings::off()] {
        let mut estimators: Vec<Box<dyn JacobianEstimator>> = vec![
            Box::new(Kf::new(
                KfSettings {
                    robust: robust.clone(),
                    ..KfSettings::default()
                },
                model(),
            )),
            Box::new(Arkf::new(
                ArkfSettings {
                    robust: robust.clone(),
                    ..ArkfSettings::default()
                },
                model(),
            )),
            Box::new(Broyden::new(
                BroydenSettings {
                    robust: robust.clone(),
                    ..BroydenSettings::default()
                },
                model(),
            )),
        ];
        for step in &data {
            for e in estimators.iter_mut() {
                e.update(&EstimatorInput {
                    features_px: &step.px,
                    pose_change: step.dr,
                });
            }
        }
        errors.push(
            estimators
                .iter()
                .map(|e| rel_error(e.estimate(), &l))
                .collect::<Vec<_>>(),
        );
    }
    println!("robust {:?}, printed {:?}", errors[0], errors[1]);
    for (k, name) in ["kf", "arkf", "broyden"].iter().enumerate() {
        assert!(
            errors[0][k] < 0.5 * errors[1][k],
            "{name}: robust {:.3} vs printed {:.3}",
            errors[0][k],
            errors[1][k]
        );
    }
}

/// α(k) = 0 (Δε beyond c1): the limit of (13)–(15) fits the measurement (K → P Hᵀ (H P Hᵀ)⁻¹,
/// computed at α = `alpha_floor`), rejection keeps the prediction.
#[test]
fn arkf_at_alpha_zero_fits_the_measurement_or_rejects_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let l = constant_map(&mut rng);
    let data = linear_sequence(&l, 2, 1e-3, 0.0, None, 3);
    for zero in [AlphaZero::Limit, AlphaZero::Reject] {
        let mut arkf = Arkf::new(
            ArkfSettings {
                c0: 1e-6,
                c1: 2e-6,
                alpha_zero: zero,
                robust: RobustSettings::off(),
                ..ArkfSettings::default()
            },
            model(),
        );
        feed(&mut arkf, &data[0]);
        let before = arkf.estimate().clone();
        let report = arkf.update(&EstimatorInput {
            features_px: &data[1].px,
            pose_change: data[1].dr,
        });
        let alpha = report
            .scalars
            .iter()
            .find(|(n, _)| *n == "alpha")
            .unwrap()
            .1;
        assert_eq!(alpha, 0.0, "{zero:?}");
        let dr = DVec::from_column_slice(data[1].dr.unwrap().as_slice());
        let z = DVec::from_fn(2 * FEATURES, |r, _| {
            let (now, prev) = (data[1].px[r / 2].unwrap(), data[0].px[r / 2].unwrap());
            (now - prev)[r % 2]
        });
        let residual = |e: &DMat| (&z - e * &dr).norm();
        match zero {
            AlphaZero::Limit => {
                assert!(
                    residual(arkf.estimate()) < 1e-2 * residual(&before),
                    "{} vs {}",
                    residual(arkf.estimate()),
                    residual(&before)
                );
                assert_eq!(arkf.rejected(), 0);
            }
            AlphaZero::Reject => {
                assert_eq!(arkf.estimate(), &before);
                assert_eq!(arkf.rejected(), 1);
            }
        }
    }
}

#[test]
fn arkf_with_alpha_one_equals_kf() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let l = constant_map(&mut rng);
    let data = linear_sequence(&l, 300, 1e-3, 0.3, Some(2), 5);
    let mut kf = Kf::new(KfSettings::default(), model());
    let mut arkf = Arkf::new(
        ArkfSettings {
            alpha_override: Some(1.0),
            ..ArkfSettings::default()
        },
        model(),
    );
    for step in &data {
        feed(&mut kf, step);
        feed(&mut arkf, step);
        let diff = (kf.estimate() - arkf.estimate()).amax();
        assert!(diff <= 1e-12 * kf.estimate().amax(), "differ by {diff:e}");
        assert!(
            (kf.covariance_trace() - arkf.covariance_trace()).abs()
                <= 1e-12 * kf.covariance_trace()
        );
    }
}

#[test]
fn arkf_block_path_equals_full_form() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let l = constant_map(&mut rng);
    // Noise and size changes make α(k) take values inside (0, 1) and 0 (rejections).
    let data = linear_sequence(&l, 200, 1e-3, 1.0, Some(1), 13);
    for (shape, innovation, unit) in [
        (AlphaShape::Printed, InnovationCovariance::Printed, 1e-3),
        (AlphaShape::Continuous, InnovationCovariance::WithR, 1e-3),
        (AlphaShape::Printed, InnovationCovariance::Printed, 1.0),
    ] {
        let settings = ArkfSettings {
            alpha_shape: Some(shape),
            innovation_covariance: innovation,
            pose_unit: unit,
            robust: RobustSettings::off(),
            // The limit α → 0 divides P by the floor 10⁻³ until the cap scales it, and the two
            // forms scale a capped P differently (a block vs its rows and columns): the forms
            // are compared on the paper's update with rejection at α = 0.
            alpha_zero: AlphaZero::Reject,
            ..ArkfSettings::default()
        };
        let mut fast = Arkf::new(settings.clone(), model());
        let mut full = Arkf::new(
            ArkfSettings {
                form: ArkfForm::Full,
                ..settings
            },
            model(),
        );
        let mut alphas = Vec::new();
        for step in &data {
            let report = fast.update(&EstimatorInput {
                features_px: &step.px,
                pose_change: step.dr,
            });
            feed(&mut full, step);
            let scale = fast.estimate().amax().max(1.0);
            let diff = (fast.estimate() - full.estimate()).amax();
            assert!(diff <= 1e-9 * scale, "{shape:?}/{unit}: differ by {diff:e}");
            // The covariance update P − PΔrΔrᵀP/s cancels when the gain is near 1 (P ≫ R),
            // which amplifies rounding by about P/R: agreement to 1e-7 here.
            let (a, b) = (fast.covariance_trace(), full.covariance_trace());
            assert!(
                (a - b).abs() <= 1e-7 * a.max(1.0),
                "{shape:?}: P traces {a} vs {b}"
            );
            alphas.extend(
                report
                    .scalars
                    .iter()
                    .filter(|(n, _)| *n == "alpha")
                    .map(|(_, v)| *v),
            );
        }
        assert_eq!(fast.rejected(), full.rejected());
        // The comparison covered the adaptive branch, not only α = 1.
        assert!(
            alphas.iter().any(|&a| a < 1.0),
            "{shape:?}/{unit}: α never left 1"
        );
    }
}

#[test]
fn adaptive_factor_of_eq_20() {
    let (c0, c1) = (1.0, 3.0);
    for shape in [AlphaShape::Printed, AlphaShape::Continuous] {
        assert_eq!(adaptive_factor(0.0, c0, c1, shape), 1.0);
        assert_eq!(adaptive_factor(0.5, c0, c1, shape), 1.0);
        assert_eq!(adaptive_factor(c0, c0, c1, shape), 1.0);
        assert_eq!(adaptive_factor(-0.5, c0, c1, shape), 1.0, "uses |Δε|");
        assert_eq!(adaptive_factor(3.0001, c0, c1, shape), 0.0);
        assert_eq!(adaptive_factor(100.0, c0, c1, shape), 0.0);
        assert_eq!(adaptive_factor(Real::NAN, c0, c1, shape), 0.0);
    }
    let close = |a: Real, b: Real| (a - b).abs() < 1e-12;
    // As printed: (c0/d)·((c0 − d)/(c1 − c0))².
    let printed = |d| adaptive_factor(d, c0, c1, AlphaShape::Printed);
    assert!(close(printed(1.5), (1.0 / 1.5) * (0.5f64 / 2.0).powi(2)));
    assert!(close(printed(2.0), 0.5 * 0.25));
    assert!(close(printed(c1), 1.0 / 3.0), "printed form at c1 is c0/c1");
    assert!(
        printed(1.0 + 1e-9) < 1e-15,
        "printed form drops to ~0 just above c0"
    );
    // Continuous (Yang et al.): (c0/d)·((c1 − d)/(c1 − c0))².
    let cont = |d| adaptive_factor(d, c0, c1, AlphaShape::Continuous);
    assert!(close(cont(1.5), (1.0 / 1.5) * (1.5f64 / 2.0).powi(2)));
    assert!(close(cont(2.0), 0.5 * 0.25));
    assert!(close(cont(c1), 0.0));
    assert!((cont(1.0 + 1e-9) - 1.0).abs() < 1e-8, "continuous at c0");
    let mut last = 1.0;
    for i in 1..200 {
        let a = cont(1.0 + 2.0 * i as Real / 200.0);
        assert!(a <= last, "continuous form decreases");
        last = a;
    }
}

#[test]
fn broyden_satisfies_the_secant_condition() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let l = constant_map(&mut rng);
    let data = linear_sequence(&l, 50, 1e-3, 0.5, Some(3), 2);
    let mut b = Broyden::new(
        BroydenSettings {
            robust: RobustSettings::off(),
            ..BroydenSettings::default()
        },
        model(),
    );
    feed(&mut b, &data[0]);
    for (k, step) in data.iter().enumerate().skip(1) {
        feed(&mut b, step);
        let dr = DVec::from_column_slice(step.dr.unwrap().as_slice());
        let predicted = b.estimate() * &dr;
        for i in 0..FEATURES {
            let (Some(p), Some(c)) = (data[k - 1].px[i], step.px[i]) else {
                continue;
            };
            let z = c - p;
            assert!(
                (predicted[2 * i] - z.x).abs() < 1e-9,
                "step {k} row {}: {} vs {}",
                2 * i,
                predicted[2 * i],
                z.x
            );
            assert!((predicted[2 * i + 1] - z.y).abs() < 1e-9);
        }
    }
    // With forgetting the residual shrinks by λ / (λ + ΔrᵀPΔr) instead of vanishing.
    let mut rls = Broyden::new(
        BroydenSettings {
            forgetting: Some(0.9),
            robust: RobustSettings::off(),
            ..BroydenSettings::default()
        },
        model(),
    );
    feed(&mut rls, &data[0]);
    let before = rls.estimate().clone();
    feed(&mut rls, &data[1]);
    let dr = DVec::from_column_slice(data[1].dr.unwrap().as_slice());
    let dz0 = data[1].px[0].unwrap() - data[0].px[0].unwrap();
    let r_before = dz0.x - (&before * &dr)[0];
    let r_after = dz0.x - (rls.estimate() * &dr)[0];
    let expected = 0.9 / (0.9 + dr.norm_squared());
    assert!((r_after - r_before * expected).abs() < 1e-9 * r_before.abs().max(1.0));
}

#[test]
fn at_rest_or_with_features_missing_nothing_blows_up() {
    let estimators: Vec<Box<dyn JacobianEstimator>> = vec![
        Box::new(Kf::new(KfSettings::default(), model())),
        Box::new(Arkf::new(ArkfSettings::default(), model())),
        Box::new(Arkf::new(
            ArkfSettings {
                form: ArkfForm::Full,
                alpha_shape: Some(AlphaShape::Continuous),
                ..ArkfSettings::default()
            },
            model(),
        )),
        Box::new(Broyden::new(
            BroydenSettings {
                forgetting: Some(0.95),
                ..BroydenSettings::default()
            },
            model(),
        )),
    ];
    let px: Vec<Option<Vec2>> = model().desired_px.iter().map(|p| Some(*p)).collect();
    let some_missing: Vec<Option<Vec2>> = px
        .iter()
        .enumerate()
        .map(|(i, p)| if i == 1 { None } else { *p })
        .collect();
    let none_visible = vec![None; FEATURES];
    for mut e in estimators {
        let mut paused_events = 0;
        for k in 0..3000 {
            let features = match k % 3 {
                0 => &px,
                1 => &some_missing,
                _ => &none_visible,
            };
            // At rest: zero or sub-threshold pose changes, with pixel jitter.
            let dr = if k % 2 == 0 {
                Twist::zeros()
            } else {
                Twist::repeat(1e-12)
            };
            let report = e.update(&EstimatorInput {
                features_px: features,
                pose_change: Some(dr),
            });
            paused_events += report
                .events
                .iter()
                .filter(|m| m.contains("paused"))
                .count();
            assert!(
                e.estimate().iter().all(|v| v.is_finite()),
                "{} at step {k}",
                e.kind()
            );
            for (name, v) in &report.scalars {
                assert!(v.is_finite(), "{} {name} = {v} at step {k}", e.kind());
                if *name == "covariance_trace" {
                    assert!(
                        *v <= 1e6 * 6.0 * 8.0 * (1.0 + 1e-12),
                        "{}: P trace {v}",
                        e.kind()
                    );
                }
            }
        }
        // One event when updates pause, not one per idle step.
        assert_eq!(paused_events, 1, "{}", e.kind());
    }
}

#[test]
fn pose_change_is_the_body_frame_displacement() {
    let prev = Iso3::new(
        nalgebra::Vector3::new(0.1, -0.2, 0.3),
        nalgebra::Vector3::new(0.2, 0.1, -0.4),
    );
    let body = Twist::new(0.01, -0.02, 0.005, 0.003, -0.001, 0.002);
    let next = prev * servoscope::math::exp_se3(&body);
    let dr = pose_change(&prev, &next);
    // Rotation exactly; translation to first order in the rotation.
    for i in 3..6 {
        assert!((dr[i] - body[i]).abs() < 1e-12);
    }
    for i in 0..3 {
        assert!(
            (dr[i] - body[i]).abs() < 1e-4,
            "{i}: {} vs {}",
            dr[i],
            body[i]
        );
    }
}

/// The truth the estimators are scored against predicts the measured pixel changes from the
/// believed-frame pose change (to first order), on the real arm with a mount error.
#[test]
fn true_jacobian_maps_believed_pose_changes_to_pixel_changes() {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    assert_ne!(
        scene.belief.ee_from_camera, scene.camera.ee_from_camera,
        "the scene should have a mount error for this test to mean something"
    );
    let kinematics = Kinematics::new(scene.robot.clone());
    let mut plant = Plant::new(&scene, 1);
    plant.q = DVec::zeros(2);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let normal = Normal::new(0.0, 2f64.sqrt()).unwrap();
    let mut prev: Option<(DVec, Iso3, DMat)> = None;
    let (mut residual, mut total) = (0.0, 0.0);
    for _ in 0..80 {
        let sensed = plant.sense();
        let z = DVec::from_iterator(
            8,
            sensed
                .true_px
                .iter()
                .flat_map(|p| p.map(|p| [p.x, p.y]).unwrap()),
        );
        let pose = kinematics.fk(&plant.q) * scene.belief.ee_from_camera;
        let l = sensed.true_interaction_matrix(&scene).unwrap();
        if let Some((z0, pose0, l0)) = &prev {
            let dr = pose_change(pose0, &pose);
            let dz = &z - z0;
            let predicted = (l0 + &l) * 0.5 * DVec::from_column_slice(dr.as_slice());
            residual += (&dz - predicted).norm_squared();
            total += dz.norm_squared();
        }
        prev = Some((z, pose, l));
        let tau = DVec::from_iterator(2, (0..2).map(|_| normal.sample(&mut rng)));
        plant.actuate(
            &Command::Torque(tau),
            scene.task.dt_secs,
            scene.task.substeps,
        );
    }
    assert!(total > 1.0, "the arm moved");
    let rel = (residual / total).sqrt();
    assert!(rel < 0.01, "relative residual {rel}");
}

mod experiment {
    use servoscope::experiment::jacobian_rmsd::{self as exp, JacobianRmsdSettings};
    use servoscope::experiment::Context;
    use servoscope::record::{read_rrd, SinkOptions};
    use std::sync::atomic::AtomicBool;

    fn small() -> JacobianRmsdSettings {
        JacobianRmsdSettings {
            runs: 3,
            duration_secs: 1.0,
            ..JacobianRmsdSettings::default()
        }
    }

    #[test]
    fn results_do_not_depend_on_threads_and_every_run_is_reported() {
        let scene = servoscope::scene::load("han2024_2dof").unwrap();
        let stop = AtomicBool::new(false);
        let ctx = Context::quiet(&stop);
        let one = exp::run(
            &ctx,
            &scene,
            &JacobianRmsdSettings {
                threads: Some(1),
                ..small()
            },
        )
        .unwrap();
        let two = exp::run(
            &ctx,
            &scene,
            &JacobianRmsdSettings {
                threads: Some(2),
                ..small()
            },
        )
        .unwrap();
        assert_eq!(one.runs, two.runs);
        assert_eq!(one.runs.len(), 3);
        let names = exp::estimator_names();
        assert_eq!(one.rows.len(), names.len());
        for (row, name) in one.rows.iter().zip(&names) {
            assert_eq!(&row.estimator, name);
            assert!(
                row.rmsd_min <= row.rmsd_mean && row.rmsd_mean <= row.rmsd_max,
                "{row:?}"
            );
            assert!(row.rmsd_mean.is_finite() && row.rmsd_mean > 0.0, "{row:?}");
        }
        // Different seeds give different runs.
        let other = exp::run(&ctx, &scene, &JacobianRmsdSettings { seed: 2, ..small() }).unwrap();
        assert_ne!(one.runs[0].rmsd, other.runs[0].rmsd);
        // The learning estimators beat the rough model on what the motion can identify.
        let row = |n: &str| one.rows.iter().find(|r| r.estimator == n).unwrap();
        assert!(row("kf").rmsd_joint_mean < row("analytic").rmsd_joint_mean);
        assert!(row("broyden").rmsd_joint_mean < row("analytic").rmsd_joint_mean);
    }

    #[test]
    fn a_scene_without_dynamics_is_refused() {
        let scene = servoscope::scene::load("free_camera_square").unwrap();
        let stop = AtomicBool::new(false);
        let err = exp::run(&Context::quiet(&stop), &scene, &small()).expect_err("refused");
        assert!(err.to_string().contains("torque-controlled"), "{err}");
    }

    #[test]
    fn the_recording_holds_every_estimator_with_its_internals() {
        let scene = servoscope::scene::load("han2024_2dof").unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.rrd");
        let sinks = SinkOptions {
            save: Some(path.clone()),
            ..SinkOptions::default()
        };
        let settings = JacobianRmsdSettings {
            runs: 1,
            duration_secs: 0.5,
            ..small()
        };
        let stop = AtomicBool::new(false);
        let ctx = Context {
            recording: Some(&sinks),
            ..Context::quiet(&stop)
        };
        let mut out = exp::run(&ctx, &scene, &settings).unwrap();
        servoscope::experiment::close_recordings(&mut out);
        let rrd = read_rrd(&path).unwrap();
        assert!(rrd.complete && rrd.has_blueprint);
        assert!(rrd.has(servoscope::record::RESULTS_ENTITY));
        for name in exp::estimator_names() {
            for leaf in ["estimated", "true", "error", "error_fro", "rmsd"] {
                let p = format!("/runs/{name}/jacobian/{leaf}");
                assert!(rrd.entity_paths.contains(&p), "missing {p}");
            }
        }
        for leaf in [
            "alpha",
            "delta_eps",
            "innovation_norm_px",
            "covariance_trace",
        ] {
            let p = format!("/runs/arkf/jacobian/{leaf}");
            assert!(rrd.entity_paths.contains(&p), "missing {p}");
        }
        assert_eq!(rrd.max_step, Some(49));
    }
}

mod cli {
    use crate::cli::servoscope;

    #[test]
    fn experiment_json_has_one_row_per_estimator_with_the_contract_fields() {
        let dir = tempfile::tempdir().unwrap();
        let o = servoscope(
            &[
                "experiment",
                "jacobian-rmsd",
                "--runs",
                "2",
                "--duration",
                "0.5",
                "--json",
                "j.json",
            ],
            dir.path(),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(
            stdout.contains("1.3716e3") && stdout.contains("1.1995e3"),
            "{stdout}"
        );
        assert!(
            stdout.contains("lost a feature") || stdout.contains("no run lost a feature"),
            "{stdout}"
        );
        let json: serde_json::Value = crate::cli::read_json(dir.path(), "j.json");
        let table = json["table"].as_array().unwrap();
        let names: Vec<&str> = table
            .iter()
            .map(|r| r["estimator"].as_str().unwrap())
            .collect();
        assert!(
            names.contains(&"kf") && names.contains(&"arkf"),
            "{names:?}"
        );
        for row in table {
            for key in ["estimator", "rmsd_mean", "rmsd_std", "rmsd_min", "rmsd_max"] {
                assert!(row.get(key).is_some(), "missing {key}: {row}");
            }
        }
        assert_eq!(json["details"]["runs"].as_array().unwrap().len(), 2);
        // No sink given: nothing recorded.
        assert!(!dir.path().read_dir().unwrap().any(|e| e
            .unwrap()
            .path()
            .extension()
            .is_some_and(|x| x == "rrd")));
    }

    #[test]
    fn run_with_an_estimator_records_its_internals() {
        let dir = tempfile::tempdir().unwrap();
        let o = servoscope(
            &[
                "run",
                "han2024_2dof",
                "--controller",
                "ibvs",
                "--estimator",
                "arkf",
                "--duration",
                "1",
                "--save",
                "r.rrd",
                "--json",
                "r.json",
            ],
            dir.path(),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json: serde_json::Value = crate::cli::read_json(dir.path(), "r.json");
        let run = &json["runs"][0];
        assert_eq!(run["controller"], "ibvs_arkf");
        assert!(run["jacobian_rmsd"].as_f64().unwrap() > 0.0);
        let rrd = servoscope::record::read_rrd(&dir.path().join("r.rrd")).unwrap();
        for leaf in [
            "alpha",
            "delta_eps",
            "innovation_norm_px",
            "estimated",
            "true",
            "error",
        ] {
            let p = format!("/runs/ibvs_arkf/jacobian/{leaf}");
            assert!(rrd.entity_paths.contains(&p), "missing {p}");
        }
    }

    #[test]
    fn bad_estimator_names_are_input_errors() {
        let dir = tempfile::tempdir().unwrap();
        let o = servoscope(
            &["run", "--controller", "ibvs", "--estimator", "ekf"],
            dir.path(),
        );
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("ekf") && err.contains("arkf") && err.contains("broyden"),
            "{err}"
        );
        let o = servoscope(
            &["run", "--controller", "none", "--estimator", "kf"],
            dir.path(),
        );
        assert_eq!(o.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&o.stderr).contains("takes no estimator"));
        // Nothing was written.
        assert!(dir.path().read_dir().unwrap().next().is_none());
    }
}
