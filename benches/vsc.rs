//! He 2022 controllers' step time (goal: `vsc_im` ≤ 20 µs per step including the J_r⁺
//! mapping; paper: at most 2.18 ms per cycle): whole 8 s runs of `he2022_task1`
//! (200 steps each), the per-step median and max printed from the run's own timing.

use criterion::{criterion_group, criterion_main, Criterion};
use servoscope::control;
use servoscope::report::summarize;
use servoscope::sim::{self, RunSpec};
use std::time::Duration;

fn vsc(c: &mut Criterion) {
    let scene = servoscope::scene::load("he2022_task1").unwrap();
    let mut g = c.benchmark_group("he2022_task1_8s");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    for kind in ["vsc", "vsc_im", "vsc_qn", "vsc_dij"] {
        let spec = RunSpec {
            controller: control::resolve(kind, &scene.controller_presets).unwrap(),
            seed: 1,
            duration_secs: scene.task.duration_secs,
        };
        let once = || sim::run_headless(&scene, &spec).unwrap();
        // Warm the caches once, then report the steps of a fresh run.
        once();
        let s = summarize(&once());
        println!(
            "{kind}: step time median {:.1} µs, p99 {:.1} µs, max {:.1} µs; final error {:.3} px",
            s.step_time_us.median, s.step_time_us.p99, s.step_time_us.max, s.final_error_px
        );
        g.bench_function(kind, |b| b.iter(once));
    }
    g.finish();
}

criterion_group!(benches, vsc);
criterion_main!(benches);
