//! The external-controller protocol's cost per step: one `observation` written and one
//! `command` read over the child's pipes, both serialised as JSON (goal ≤ 50 µs). The child
//! is this benchmark binary itself, started with `--client`: it parses each observation and
//! answers a zero twist at once, so the time is the protocol's, not a control law's. The
//! in-process `none` controller's step is measured beside it for scale.

use criterion::Criterion;
use servoscope::control::{self, Controller, ExternalSettings, Observation};
use servoscope::math::DVec;
use std::io::{BufRead, Write};
use std::time::Duration;

/// The minimal client: parses every message, answers `ready` and zero twists.
fn client() {
    let mut out = std::io::stdout().lock();
    for line in std::io::stdin().lock().lines() {
        let Ok(line) = line else { break };
        let msg: serde_json::Value = serde_json::from_str(&line).expect("JSON");
        let reply = match msg["type"].as_str() {
            Some("prior") => serde_json::json!({"type": "ready"}),
            Some("observation") => serde_json::json!({
                "type": "command", "step": msg["step"], "twist": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            }),
            _ => break,
        };
        writeln!(out, "{reply}").unwrap();
        out.flush().unwrap();
    }
}

fn protocol(c: &mut Criterion) {
    let scene = servoscope::scene::load("free_camera_square").unwrap();
    let prior = servoscope::sim::prior_from_scene(&scene);
    let px: Vec<_> = scene.task.desired_px.iter().map(|p| Some(*p)).collect();
    let q = scene.task.q_init.clone();
    let qd = DVec::zeros(q.len());
    let obs = Observation {
        step: 0,
        time_secs: 0.0,
        features_px: &px,
        q: &q,
        qd: &qd,
        true_jacobian: None,
    };
    let exe = std::env::current_exe().unwrap().display().to_string();
    let settings = ExternalSettings {
        command: vec![exe, "--client".into()],
        ..Default::default()
    };
    let mut external = control::External::new("external", settings, prior.clone()).unwrap();
    let none = control::resolve("none", &scene.controller_presets).unwrap();
    let mut in_process = control::build(&none, prior).unwrap();
    let mut g = c.benchmark_group("external_protocol");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    g.bench_function("round_trip_free_camera_square", |b| {
        b.iter(|| {
            let out = external.step(&obs);
            assert!(out.events.is_empty(), "{:?}", out.events);
            out
        })
    });
    g.bench_function("in_process_none", |b| b.iter(|| in_process.step(&obs)));
    g.finish();
}

fn main() {
    if std::env::args().any(|a| a == "--client") {
        client();
        return;
    }
    let mut c = Criterion::default().configure_from_args();
    protocol(&mut c);
    c.final_summary();
}
