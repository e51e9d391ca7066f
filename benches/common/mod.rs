//! What the closed-loop benchmarks share: one criterion function per controller kind, each
//! timing a whole headless run, with the run's own per-step timing printed once.

use criterion::Criterion;
use servoscope::control;
use servoscope::report::summarize;
use servoscope::scene::Scene;
use servoscope::sim::{self, RunSpec};
use std::time::Duration;

/// Benchmarks `kinds` on `scene` for `duration_secs` each in the group `group`; with
/// `warm_up`, one run before the printed one.
pub fn closed_loop_runs(
    c: &mut Criterion,
    group: &str,
    scene: &Scene,
    kinds: &[&str],
    duration_secs: f64,
    (sample_size, measurement_secs): (usize, u64),
    warm_up: bool,
) {
    let mut g = c.benchmark_group(group);
    g.sample_size(sample_size)
        .measurement_time(Duration::from_secs(measurement_secs));
    for kind in kinds {
        let spec = RunSpec {
            controller: control::resolve(kind, &scene.controller_presets).unwrap(),
            seed: 1,
            duration_secs,
        };
        let once = || sim::run_headless(scene, &spec).unwrap();
        if warm_up {
            once();
        }
        let s = summarize(&once());
        println!(
            "{kind}: step time median {:.1} µs, p99 {:.1} µs, max {:.1} µs; final error {:.3} px",
            s.step_time_us.median, s.step_time_us.p99, s.step_time_us.max, s.final_error_px
        );
        g.bench_function(*kind, |b| b.iter(once));
    }
    g.finish();
}
