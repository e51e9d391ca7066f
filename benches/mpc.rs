//! MPC speed on `han2024_2dof` (single thread): a whole 6 s closed-loop run per iteration;
//! the controller's step time (estimator + prediction + QP build + solve) is taken from the
//! run's own timing (`step_time_us`, median and p99), printed once per kind.
//! Goals (issue 31, docs/PERFORMANCE.md): `arkf_kmpc` step median ≤ 40 µs (earlier
//! ≤ 100 µs, and its 6 s run ≤ 3× the wall time of the `ibvs` run of the same scene,
//! measured in the same group). The oracle NMPCs (goal ≤ 50 ms per step) on 2 s runs. Also
//! `experiment table3` (700 runs, goal ≤ 15 s on 2 cores), timed once and printed, and one
//! of its runs measured. The QP solvers on their own (group
//! `qp`): the QPs of a 2 s `arkf_kmpc` run (recorded through `qp::record_qps`), solved along
//! the run by `QpSolver` with `qp_algorithm` `daqp` and `chain`, and one by one, cold, by the
//! DAQP-class dual active set (`control::mpc::daqp`); the time per QP is the printed time
//! over the number of QPs.

mod common;

use criterion::{criterion_group, criterion_main, Criterion};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

fn closed_loop(c: &mut Criterion) {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    // `ibvs` first: the reference for the 3× goal.
    let kinds = ["ibvs", "arkf_kmpc", "arkf_kmpc_of", "kf_kmpc"];
    common::closed_loop_runs(c, "mpc_6s", &scene, &kinds, 6.0, (10, 10), false);
}

/// Table 3 once (100 runs × 7 N_lift, fitting the six models not shipped), timed, then the
/// cost of one of its runs measured.
fn table_3(c: &mut Criterion) {
    use servoscope::experiment::{
        table3::{self, Table3Settings},
        Context, Outcome,
    };
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let stop = AtomicBool::new(false);
    let started = std::time::Instant::now();
    let ctx = Context::quiet(&stop);
    let out = table3::run(&ctx, &scene, &Table3Settings::default()).unwrap();
    println!(
        "table3: {} rows in {:.1} s wall ({} models fitted on the way)",
        out.rows.len(),
        started.elapsed().as_secs_f64(),
        out.meta().notes.len()
    );
    let mut g = c.benchmark_group("table3");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    let one = Table3Settings {
        runs: 1,
        n_lifts: vec![66],
        threads: Some(1),
        ..Table3Settings::default()
    };
    g.bench_function("one_run_nlift_66", |b| {
        b.iter(|| table3::run(&ctx, &scene, &one).unwrap())
    });
    g.finish();
}

/// The oracle NMPCs (goal ≤ 50 ms per step): 2 s runs (both settle within 1.2 s).
fn nonlinear(c: &mut Criterion) {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let kinds = ["nmpc_true_model", "kin_mpc_nmpc"];
    common::closed_loop_runs(c, "nmpc_2s", &scene, &kinds, 2.0, (10, 20), false);
}

/// The QP solvers on the QPs of one `arkf_kmpc` run on `han2024_2dof` (group `qp`, module
/// docs).
fn qp_solvers(c: &mut Criterion) {
    use servoscope::control::mpc::daqp::{Daqp, DaqpSettings};
    use servoscope::control::mpc::qp::{self, QpAlgorithm, QpSettings, QpSolver};
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let spec = servoscope::sim::RunSpec {
        controller: servoscope::control::resolve("arkf_kmpc", &scene.controller_presets).unwrap(),
        seed: 1,
        duration_secs: 2.0,
    };
    let (_, recorded) = qp::record_qps(|| servoscope::sim::run_headless(&scene, &spec).unwrap());
    let qps: Vec<qp::DenseQp> = recorded.into_iter().map(|r| r.qp).collect();
    println!("qp: {} QPs of a 2 s arkf_kmpc run", qps.len());
    let mut g = c.benchmark_group("qp");
    g.sample_size(20).measurement_time(Duration::from_secs(10));
    for (name, algorithm) in [
        ("daqp_along_the_run", QpAlgorithm::Daqp),
        ("chain_along_the_run", QpAlgorithm::Chain),
    ] {
        let settings = QpSettings {
            algorithm,
            ..QpSettings::default()
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut solver = QpSolver::default();
                for q in &qps {
                    std::hint::black_box(solver.solve(q, &settings));
                }
            })
        });
    }
    let settings = DaqpSettings::default();
    let mut solver = Daqp::default();
    g.bench_function("daqp_cold_each", |b| {
        b.iter(|| {
            for q in &qps {
                std::hint::black_box(solver.solve(
                    &q.hessian,
                    &q.gradient,
                    &q.a,
                    &q.b,
                    &[],
                    &settings,
                ));
            }
        })
    });
    g.finish();
}

criterion_group!(benches, closed_loop, nonlinear, table_3, qp_solvers);
criterion_main!(benches);
