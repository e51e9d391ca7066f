//! Simulation speed: `han2024_2dof`, 6 s simulated at 100 Hz control with 1 kHz RK4, with
//! and without full recording to a file. Goal: ≥ 25× real time with recording (≤ 240 ms per
//! iteration) on a 2-core machine, recording < 10 MB (printed once).

use criterion::{criterion_group, criterion_main, Criterion};
use servoscope::control;
use servoscope::record::{Recorder, SinkOptions};
use servoscope::report;
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, RunSpec};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

fn session(scene: &Scene, path: Option<&std::path::Path>) {
    let resolved = control::resolve("ibvs", &scene.controller_presets).unwrap();
    let spec = RunSpec {
        controller: resolved,
        seed: 1,
        duration_secs: 6.0,
    };
    let controller = sim::build_controller(scene, &spec).unwrap();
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
    let out = report::run_session(scene, vec![(spec, controller)], recorder, &stop, false);
    assert!(out.record_error.is_none());
}

fn bench(c: &mut Criterion) {
    let scene = scene::load("han2024_2dof").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.rrd");
    session(&scene, Some(&path));
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    eprintln!("han2024_2dof 6 s recording: {:.2} MB", bytes as f64 / 1e6);
    let mut g = c.benchmark_group("han2024_2dof_6s");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("sim_only", |b| b.iter(|| session(&scene, None)));
    g.bench_function("sim_and_record_to_file", |b| {
        b.iter(|| session(&scene, Some(&path)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
