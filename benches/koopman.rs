//! Koopman identification speed (goals in docs/PERFORMANCE.md, 2 cores): generating 1000 × 100 snapshots
//! (≤ 1 s), fitting N_lift = 66 on them (≤ 0.5 s), and the whole Table 2 experiment (≤ 30 s).
//! Before measuring, prints Table 2 once (the same numbers as `experiment koopman-rmsd`).

use criterion::{criterion_group, criterion_main, Criterion};
use servoscope::experiment::koopman_rmsd::{self, KoopmanRmsdSettings};
use servoscope::koopman::{fit, generate, Basis, DataSettings, FitSettings, Stepper};
use std::time::Duration;

fn identification(c: &mut Criterion) {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let stepper = Stepper::new(
        scene.robot.as_ref(),
        scene.task.dt_secs,
        scene.task.substeps,
    )
    .unwrap();
    let settings = DataSettings::default();
    let mut g = c.benchmark_group("koopman");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("generate_1000x100", |b| {
        b.iter(|| generate(&stepper, &settings, None))
    });
    let data = generate(&stepper, &settings, None);
    let basis = Basis::thin_plate_seeded(4, 66, 1.0, 1).unwrap();
    g.bench_function("fit_nlift_66", |b| {
        b.iter(|| fit(&data, &basis, &FitSettings::default()))
    });
    g.finish();
}

fn table_2(c: &mut Criterion) {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let ctx = servoscope::experiment::Context::quiet(&stop);
    let out = koopman_rmsd::run(&ctx, &scene, &KoopmanRmsdSettings::default()).unwrap();
    for r in &out.rows {
        println!(
            "table2 {} N_lift {}: {:.4} {:.4} {:.4} (median {:.4} {:.4} {:.4}) paper {:?} rank {}/{} cond {:.3e} rho {:.5} fit {:.3} s",
            r.model,
            r.n_lift,
            r.rmsd_0_15,
            r.rmsd_0_5,
            r.rmsd_2_0,
            r.median[0],
            r.median[1],
            r.median[2],
            r.paper,
            r.fit.rank,
            r.fit.regressors,
            r.fit.condition_number,
            r.fit.spectral_radius,
            r.fit_secs
        );
    }
    println!(
        "table2 data {:.3} s total {:.3} s",
        out.data_secs, out.total_secs
    );
    let mut g = c.benchmark_group("koopman_rmsd");
    g.sample_size(10).measurement_time(Duration::from_secs(30));
    g.bench_function("table_2", |b| {
        b.iter(|| koopman_rmsd::run(&ctx, &scene, &KoopmanRmsdSettings::default()).unwrap())
    });
    g.finish();
}

criterion_group!(benches, identification, table_2);
criterion_main!(benches);
