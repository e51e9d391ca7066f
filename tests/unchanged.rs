//! Speed work must not change a result: the printed tables of a comparison, a small
//! Table 3 and a small noise study (every column but the timings) are compared with
//! `tests/golden/results.txt`, written by the code before the KMPC and QP speed-ups of
//! issue 17.
//!
//! To re-bless after a change that is *meant* to change results (say why in the commit):
//! `SERVOSCOPE_BLESS=1 cargo test --release --locked unchanged`.

use crate::cli::{read_json, servoscope};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::Path;

/// Runs servoscope in `dir`; it must succeed.
fn ok(dir: &Path, args: &[&str]) {
    let o = servoscope(args, dir);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `x` with `digits` decimals, or `-` when absent or not finite (the terminal's format).
fn num(x: &Value, digits: usize) -> String {
    match x.as_f64() {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        _ => "-".into(),
    }
}

/// The run summary table of `run`/`compare` without its timing columns.
fn session_table(doc: &Value) -> String {
    let mut out = String::new();
    for r in doc["runs"].as_array().expect("runs") {
        let tau = r["max_abs_torque"]
            .as_array()
            .map(|t| t.iter().filter_map(Value::as_f64).fold(0.0, f64::max))
            .unwrap_or(0.0);
        writeln!(
            out,
            "{} converged={} final_px={} settle_s={} max_tau={tau:.2} saturations={} violations={} vis_losses={}",
            r["controller"].as_str().unwrap_or("?"),
            r["converged"],
            num(&r["final_error_px"], 3),
            num(&r["settle_time_secs"], 2),
            r["saturation_count"],
            r["constraint_violations"],
            r["visibility_losses"],
        )
        .unwrap();
    }
    out
}

/// Table 3's rows without the step time.
fn table3_table(doc: &Value) -> String {
    let mut out = String::new();
    for r in doc["table"].as_array().expect("table") {
        writeln!(
            out,
            "n_lift={} mean_px={} std_px={} converged={:.0}% runs_with_violations={}",
            r["n_lift"],
            num(&r["final_error_px_mean"], 4),
            num(&r["final_error_px_std"], 4),
            100.0 * r["converged_fraction"].as_f64().unwrap_or(f64::NAN),
            r["runs_with_violations"],
        )
        .unwrap();
    }
    out
}

/// The noise table (it has no timing column).
fn noise_table(doc: &Value) -> String {
    let mut out = String::new();
    for r in doc["table"].as_array().expect("table") {
        writeln!(
            out,
            "{} {} sigma={} converged={:.0}% median_px={} p90_px={} settle_s={} runs_with_violations={} vis_losses={}",
            r["scene"].as_str().unwrap_or("?"),
            r["controller"].as_str().unwrap_or("?"),
            r["sigma_px"],
            100.0 * r["converged_fraction"].as_f64().unwrap_or(f64::NAN),
            num(&r["final_error_px_median"], 3),
            num(&r["final_error_px_p90"], 3),
            num(&r["settle_time_secs_median"], 2),
            r["runs_with_violations"],
            r["visibility_losses"],
        )
        .unwrap();
    }
    out
}

#[test]
fn speed_work_leaves_the_printed_tables_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut text = String::new();
    // Every controller of the Han 2024 scene (the MPCs share the QP code), 6 s.
    ok(
        d,
        &[
            "compare",
            "han2024_2dof",
            "--json",
            "compare.json",
            "--quiet",
        ],
    );
    text.push_str("# compare han2024_2dof\n");
    text.push_str(&session_table(&read_json(d, "compare.json")));
    // The KMPC on Table 3's random starts, with the shipped model and a fitted one: at
    // 6 s every run ends at the same steady-state offset, at 3 s mid-transient (where a
    // change shows most).
    for duration in ["6", "3"] {
        ok(
            d,
            &[
                "experiment",
                "table3",
                "--runs",
                "4",
                "--nlift",
                "66,20",
                "--duration",
                duration,
                "--json",
                "table3.json",
                "--quiet",
            ],
        );
        writeln!(
            text,
            "# experiment table3 --runs 4 --nlift 66,20 --duration {duration}"
        )
        .unwrap();
        text.push_str(&table3_table(&read_json(d, "table3.json")));
    }
    // The KMPC kinds under pixel noise.
    ok(
        d,
        &[
            "experiment",
            "noise",
            "--scene",
            "han2024_2dof",
            "--controllers",
            "arkf_kmpc,arkf_kmpc_of,kf_kmpc",
            "--sigmas",
            "0,0.5",
            "--seeds",
            "2",
            "--json",
            "noise.json",
            "--quiet",
        ],
    );
    text.push_str("# experiment noise han2024_2dof arkf_kmpc,arkf_kmpc_of,kf_kmpc 0,0.5 px\n");
    text.push_str(&noise_table(&read_json(d, "noise.json")));

    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/results.txt");
    if std::env::var_os("SERVOSCOPE_BLESS").is_some() {
        std::fs::create_dir_all(golden.parent().unwrap()).unwrap();
        std::fs::write(&golden, &text).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&golden)
        .unwrap_or_else(|e| panic!("{}: {e} (bless it first)", golden.display()));
    let differing: Vec<String> = expected
        .lines()
        .zip(text.lines())
        .filter(|(a, b)| a != b)
        .map(|(a, b)| format!("  was: {a}\n  now: {b}"))
        .collect();
    assert!(
        differing.is_empty() && expected.lines().count() == text.lines().count(),
        "results changed ({} lines differ):\n{}\nnow:\n{text}",
        differing.len(),
        differing.join("\n")
    );
}
