//! He 2022 controllers' step time (goal: `vsc_im` ≤ 20 µs per step including the J_r⁺
//! mapping; paper: at most 2.18 ms per cycle): whole 8 s runs of `he2022_task1`
//! (200 steps each), the per-step median and max printed from the run's own timing.

mod common;

use criterion::{criterion_group, criterion_main, Criterion};

fn vsc(c: &mut Criterion) {
    let scene = servoscope::scene::load("he2022_task1").unwrap();
    let kinds = ["vsc", "vsc_im", "vsc_qn", "vsc_dij"];
    let duration = scene.task.duration_secs;
    // Warm the caches once, then report the steps of a fresh run.
    common::closed_loop_runs(
        c,
        "he2022_task1_8s",
        &scene,
        &kinds,
        duration,
        (20, 5),
        true,
    );
}

criterion_group!(benches, vsc);
criterion_main!(benches);
