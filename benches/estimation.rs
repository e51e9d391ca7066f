//! Image-Jacobian estimation speed (goals in docs/PERFORMANCE.md): one ARKF update on the fast block path
//! (goal ≤ 5 µs) and in the full 48-state form (goal ≤ 100 µs), the KF and Broyden updates
//! for reference, and the whole 100-run `jacobian-rmsd` experiment (goal ≤ 5 s on 2 cores).
//! The data: the 2-DOF arm of `han2024_2dof` under random torques, 8 image rows.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use servoscope::control::{Command, Kinematics};
use servoscope::estimation::{
    pose_change, Arkf, ArkfForm, ArkfSettings, Broyden, BroydenSettings, EstimatorInput,
    JacobianEstimator, Kf, KfSettings, RoughModel,
};
use servoscope::experiment::jacobian_rmsd::{self, JacobianRmsdSettings};
use servoscope::math::{DVec, Twist, Vec2};
use servoscope::sim::Plant;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// One step of estimator input: measured pixels and the believed pose change.
type Step = (Vec<Option<Vec2>>, Option<Twist>);

/// 600 steps of measured pixels and believed pose changes.
fn arm_data() -> (RoughModel, Vec<Step>) {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let kinematics = Kinematics::new(scene.robot.clone());
    let mut plant = Plant::new(&scene, 1);
    plant.q = DVec::zeros(2);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let normal = Normal::new(0.0, 2f64.sqrt()).unwrap();
    let mut prev = None;
    let mut data = Vec::new();
    for _ in 0..600 {
        let sensed = plant.sense();
        let pose = kinematics.fk(&plant.q) * scene.belief.ee_from_camera;
        let dr = prev.replace(pose).map(|p| pose_change(&p, &pose));
        data.push((sensed.measured_px, dr));
        let tau = DVec::from_iterator(2, (0..2).map(|_| normal.sample(&mut rng)));
        plant.actuate(
            &Command::Torque(tau),
            scene.task.dt_secs,
            scene.task.substeps,
        );
    }
    let model = RoughModel {
        intrinsics: scene.belief.intrinsics,
        depth_m: scene.belief.depth_m,
        desired_px: scene.task.desired_px.clone(),
    };
    (model, data)
}

/// One iteration = a fresh estimator fed the 600 steps; the time per update is the
/// iteration time / 600 (docs/PERFORMANCE.md).
fn updates(c: &mut Criterion) {
    let (model, data) = arm_data();
    let mut g = c.benchmark_group("jacobian_update_600_steps");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    type Build = Box<dyn Fn() -> Box<dyn JacobianEstimator>>;
    let m = model.clone();
    let cases: Vec<(&str, Build)> = vec![
        ("arkf_blocks", {
            let m = m.clone();
            Box::new(move || Box::new(Arkf::new(ArkfSettings::default(), m.clone())))
        }),
        ("arkf_full", {
            let m = m.clone();
            Box::new(move || {
                Box::new(Arkf::new(
                    ArkfSettings {
                        form: ArkfForm::Full,
                        ..ArkfSettings::default()
                    },
                    m.clone(),
                ))
            })
        }),
        ("kf", {
            let m = m.clone();
            Box::new(move || Box::new(Kf::new(KfSettings::default(), m.clone())))
        }),
        ("broyden", {
            let m = m.clone();
            Box::new(move || Box::new(Broyden::new(BroydenSettings::default(), m.clone())))
        }),
    ];
    for (name, build) in &cases {
        g.bench_function(*name, |b| {
            b.iter_batched(
                build,
                |mut e| {
                    for (px, dr) in &data {
                        e.update(&EstimatorInput {
                            features_px: px,
                            pose_change: *dr,
                        });
                    }
                    e
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn experiment(c: &mut Criterion) {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let mut g = c.benchmark_group("jacobian_rmsd");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.bench_function("100_runs_6s", |b| {
        b.iter(|| {
            let stop = AtomicBool::new(false);
            let ctx = servoscope::experiment::Context::quiet(&stop);
            jacobian_rmsd::run(&ctx, &scene, &JacobianRmsdSettings::default()).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, updates, experiment);
criterion_main!(benches);
