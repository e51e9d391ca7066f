//! Simulation speed on `han2024_2dof` (6 s simulated, 100 Hz control, 1 kHz RK4):
//! - one run with and without full recording to a file, for `ibvs` and `arkf_kmpc` (goals:
//!   ≥ 25× real time with recording, i.e. ≤ 240 ms per iteration; a recorded run ≤ 1.5× the
//!   same run unrecorded; a recording < 10 MB, printed once);
//! - a 4-controller comparison against each of its single runs (goal: the comparison takes
//!   at most 1.5× the wall time of its slowest single run on a 2-core machine).

use criterion::{criterion_group, criterion_main, Criterion};
use servoscope::control;
use servoscope::record::{Recorder, SinkOptions};
use servoscope::report;
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, RunSpec};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

const PRESETS: [&str; 4] = ["ibvs", "ibvs_desired", "ibvs_mean", "ibvs_adaptive"];

fn session(scene: &Scene, names: &[&str], path: Option<&std::path::Path>) {
    let runs = names
        .iter()
        .map(|name| {
            let spec = RunSpec {
                controller: control::resolve(name, &scene.controller_presets).unwrap(),
                seed: 1,
                duration_secs: 6.0,
            };
            let controller = sim::build_controller(scene, &spec).unwrap();
            (spec, controller)
        })
        .collect();
    let recorder = path.map(|p| {
        Recorder::open(
            "servoscope-bench",
            "bench",
            &SinkOptions {
                save: Some(p.to_path_buf()),
                ..SinkOptions::default()
            },
        )
        .unwrap()
    });
    let stop = AtomicBool::new(false);
    let out = report::run_session(scene, runs, recorder, &stop, false);
    assert!(out.record_error.is_none());
}

fn single_run(c: &mut Criterion) {
    let scene = scene::load("han2024_2dof").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.rrd");
    session(&scene, &["ibvs"], Some(&path));
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    eprintln!("han2024_2dof 6 s recording: {:.2} MB", bytes as f64 / 1e6);
    let mut g = c.benchmark_group("han2024_2dof_6s");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    // The recording's cost against a cheap controller and against the KMPC (goal: a
    // recorded run ≤ 1.5× the same run unrecorded).
    for name in ["ibvs", "arkf_kmpc"] {
        g.bench_function(format!("{name}_sim_only"), |b| {
            b.iter(|| session(&scene, &[name], None))
        });
        g.bench_function(format!("{name}_sim_and_record_to_file"), |b| {
            b.iter(|| session(&scene, &[name], Some(&path)))
        });
    }
    g.finish();
}

fn comparison(c: &mut Criterion) {
    let scene = scene::load("han2024_2dof").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("compare.rrd");
    let mut g = c.benchmark_group("han2024_2dof_compare");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    for name in PRESETS {
        g.bench_function(format!("single_{name}_recorded"), |b| {
            b.iter(|| session(&scene, &[name], Some(&path)))
        });
    }
    g.bench_function("compare_4_unrecorded", |b| {
        b.iter(|| session(&scene, &PRESETS, None))
    });
    g.bench_function("compare_4_recorded", |b| {
        b.iter(|| session(&scene, &PRESETS, Some(&path)))
    });
    g.finish();
}

criterion_group!(benches, single_run, comparison);
criterion_main!(benches);
