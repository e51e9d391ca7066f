//! The rendered camera's cost per control step on `han2024_2dof` (1024 × 1024 px, four dots
//! of ≈ 13 px radius): `Plant::sense` with the rendered camera (render the detector's
//! windows, detect, plus the geometric visibility both cameras compute) against the points
//! camera (goal: rendering + detection ≤ 300 µs median per step). The arm moves a little
//! between steps, as in a run, so the detector tracks.

use criterion::{criterion_group, criterion_main, Criterion};
use servoscope::scene;
use servoscope::sim::Plant;
use servoscope::vision::CameraModel;
use std::time::Duration;

fn sense(c: &mut Criterion) {
    let mut group = c.benchmark_group("camera");
    group.measurement_time(Duration::from_secs(5));
    for model in CameraModel::ALL {
        let mut scene = scene::load("han2024_2dof").unwrap();
        scene.camera.model = model;
        let mut plant = Plant::new(&scene, 1);
        let mut step = 0u64;
        group.bench_function(format!("sense_{}", model.as_str()), |b| {
            b.iter(|| {
                // A slow sweep back and forth (≈ 1 px per step at the dots).
                let phase = (step % 400) as f64;
                let delta = if phase < 200.0 { 2e-4 } else { -2e-4 };
                plant.q[0] += delta;
                step += 1;
                std::hint::black_box(plant.sense())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, sense);
criterion_main!(benches);
