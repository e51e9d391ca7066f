//! An external controller in Rust: IBVS, v = −λ L̂⁺ e with L̂ from the believed intrinsics
//! and the assumed depth at the current pixels (the law of the bundled `ibvs` preset of
//! `free_camera_square`), spoken over servoscope's line protocol
//! (docs/external-controllers.md). On an arm it commands q̇ = −λ (L̂ J_c)⁺ e, slowed down
//! uniformly to the joint speed limits (a torque arm's joint servo tracks it).
//!
//! ```sh
//! cargo build --release --example external_ibvs
//! servoscope run free_camera_square --controller external \
//!     --external-cmd target/release/examples/external_ibvs
//! ```
//!
//! Options (for the tests of servoscope's failure handling): `--gain G` (default 1),
//! `--exit-at STEP` (exit without a reply), `--garbage-at STEP` (a line that is not JSON),
//! `--sleep-at STEP:MS` (reply late), `--wrong-size-at STEP`, `--stuck-at STEP` (from that
//! observation on, never read or write again, keeping the pipes open, like a client stuck
//! in a long computation), `--long-line-at STEP:BYTES` (first a line of BYTES bytes, written
//! in pieces, then the reply).

use serde_json::{json, Value};
use servoscope::camera::Intrinsics;
use servoscope::math::{pinv, DMat, DVec, Vec2};
use std::io::{BufRead, Write};

/// What the prior told us.
struct Known {
    intrinsics: Intrinsics,
    depth_m: f64,
    desired: Vec<Vec2>,
    actuation: String,
    qd_max: Vec<f64>,
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| {
            a.iter()
                .map(|x| x.as_f64().unwrap_or(f64::INFINITY))
                .collect()
        })
        .unwrap_or_default()
}

fn known(prior: &Value) -> Known {
    let k = &prior["intrinsics"];
    let f = |key: &str| k[key].as_f64().expect("intrinsics");
    Known {
        intrinsics: Intrinsics {
            fx_px: f("fx_px"),
            fy_px: f("fy_px"),
            cx_px: f("cx_px"),
            cy_px: f("cy_px"),
        },
        depth_m: prior["depth_m"].as_f64().expect("depth_m"),
        desired: prior["desired_px"]
            .as_array()
            .expect("desired_px")
            .iter()
            .map(|p| Vec2::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
            .collect(),
        actuation: prior["actuation"].as_str().expect("actuation").to_string(),
        // `null` (no limit) reads as infinity.
        qd_max: numbers(&prior["joint_limits"]["qd_max_rad_s"]),
    }
}

/// The IBVS command for one observation: (field, values).
fn ibvs(k: &Known, obs: &Value, gain: f64) -> (&'static str, Vec<f64>) {
    let features = obs["features_px"].as_array().expect("features_px");
    let visible: Vec<(usize, Vec2)> = features
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            p.as_array()
                .map(|p| (i, Vec2::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap())))
        })
        .collect();
    let twist_size = if k.actuation == "camera_twist" { 6 } else { 0 };
    // Arms take joint velocities (torque arms track them with their joint servo).
    let key = if k.actuation == "camera_twist" {
        "twist"
    } else {
        "qd"
    };
    let jc_rows: Vec<Vec<f64>> = obs["camera_jacobian"]
        .as_array()
        .expect("camera_jacobian")
        .iter()
        .map(numbers)
        .collect();
    let dof = jc_rows.first().map_or(0, Vec::len);
    if visible.is_empty() {
        return (key, vec![0.0; twist_size.max(dof)]);
    }
    let mut l = DMat::zeros(2 * visible.len(), 6);
    let mut e = DVec::zeros(2 * visible.len());
    for (r, (i, s)) in visible.iter().enumerate() {
        let li = k.intrinsics.interaction_matrix_point(s, k.depth_m);
        l.fixed_view_mut::<2, 6>(2 * r, 0).copy_from(&li);
        let d = k.desired[*i];
        e[2 * r] = s.x - d.x;
        e[2 * r + 1] = s.y - d.y;
    }
    if k.actuation == "camera_twist" {
        let v = -(pinv(&l) * &e) * gain;
        return (key, v.iter().copied().collect());
    }
    let jc = DMat::from_fn(6, dof, |r, c| jc_rows[r][c]);
    let mut qd = -(pinv(&(&l * &jc)) * &e) * gain;
    let mut scale: f64 = 1.0;
    for j in 0..dof {
        let cap = k.qd_max.get(j).copied().unwrap_or(f64::INFINITY);
        if qd[j].abs() * scale > cap {
            scale = cap / qd[j].abs();
        }
    }
    qd *= scale;
    (key, qd.iter().copied().collect())
}

/// `--flag VALUE` from the arguments.
fn option(args: &[String], flag: &str) -> Option<String> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let gain: f64 = option(&args, "--gain").map_or(1.0, |g| g.parse().expect("--gain"));
    let at = |flag: &str| option(&args, flag).map(|s| s.parse::<u64>().expect(flag));
    let (exit_at, garbage_at, wrong_size_at) =
        (at("--exit-at"), at("--garbage-at"), at("--wrong-size-at"));
    let pair = |flag: &str| -> Option<(u64, u64)> {
        option(&args, flag).map(|s| {
            let (a, b) = s.split_once(':').expect("STEP:N");
            (a.parse().expect("step"), b.parse().expect("number"))
        })
    };
    let sleep_at = pair("--sleep-at");
    let long_line_at = pair("--long-line-at");
    let stuck_at = at("--stuck-at");

    let stdin = std::io::stdin();
    let mut out = std::io::stdout().lock();
    let mut known_prior: Option<Known> = None;
    for line in stdin.lock().lines() {
        let Ok(line) = line else { break };
        let msg: Value = serde_json::from_str(&line).expect("servoscope sends JSON");
        let reply = match msg["type"].as_str() {
            Some("prior") => {
                assert_eq!(msg["protocol"], 1, "this client speaks protocol 1");
                known_prior = Some(known(&msg));
                json!({"type": "ready"})
            }
            Some("observation") => {
                let k = known_prior.as_ref().expect("the prior comes first");
                let step = msg["step"].as_u64().expect("step");
                if exit_at == Some(step) {
                    std::process::exit(3);
                }
                if stuck_at == Some(step) {
                    loop {
                        std::thread::sleep(std::time::Duration::from_secs(3600));
                    }
                }
                if let Some((s, bytes)) = long_line_at {
                    if s == step {
                        let piece = vec![b'x'; 1 << 20];
                        let mut left = bytes;
                        while left > 0 {
                            let n = left.min(piece.len() as u64) as usize;
                            if out.write_all(&piece[..n]).is_err() {
                                return;
                            }
                            left -= n as u64;
                        }
                        writeln!(out).unwrap();
                    }
                }
                if garbage_at == Some(step) {
                    writeln!(out, "this is not JSON").unwrap();
                    out.flush().unwrap();
                    continue;
                }
                if let Some((s, ms)) = sleep_at {
                    if s == step {
                        std::thread::sleep(std::time::Duration::from_millis(ms));
                    }
                }
                let (key, mut values) = ibvs(k, &msg, gain);
                if wrong_size_at == Some(step) {
                    values.push(0.0);
                }
                let e: f64 = msg["features_px"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .zip(&k.desired)
                    .filter_map(|(p, d)| {
                        p.as_array().map(|p| {
                            (p[0].as_f64().unwrap() - d.x).powi(2)
                                + (p[1].as_f64().unwrap() - d.y).powi(2)
                        })
                    })
                    .sum::<f64>()
                    .sqrt();
                json!({"type": "command", "step": step, key: values, "scalars": {"error_norm_px": e}})
            }
            Some("end") => break,
            _ => continue,
        };
        writeln!(out, "{reply}").unwrap();
        out.flush().unwrap();
    }
}
