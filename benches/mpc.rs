//! MPC speed on `han2024_2dof` (single thread): a whole 6 s closed-loop run per iteration;
//! the controller's step time (estimator + prediction + QP build + solve) is taken from the
//! run's own timing (`step_time_us`, median and p99), printed once per kind.
//! Goals: `arkf_kmpc` step median ≤ 100 µs, and its 6 s run ≤ 3× the wall time of the
//! `ibvs` run of the same scene, measured in the same group. The oracle NMPCs (goal ≤ 50 ms
//! per step) on 2 s runs. Also `experiment table3` (700 runs, goal ≤ 30 s on 2 cores), timed
//! once and printed, and one of its runs measured.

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

criterion_group!(benches, closed_loop, nonlinear, table_3);
criterion_main!(benches);
