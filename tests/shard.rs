//! Sharded Monte Carlo: `--shard K/N` partial documents merged by `experiment merge` give
//! exactly the unsharded results (each shard a separate process, as on a cluster).

use crate::cli::{read_json, servoscope};
use std::path::Path;

/// A small noise experiment: 2 controllers × 2 σ × 2 seeds = 8 runs of 1 s.
const NOISE: &[&str] = &[
    "experiment",
    "noise",
    "--scene",
    "han2024_2dof",
    "--controllers",
    "ibvs,ibvs_kf",
    "--sigmas",
    "0,0.5",
    "--seeds",
    "2",
    "--duration",
    "1",
    "--quiet",
];

fn noise(dir: &Path, extra: &[&str]) -> std::process::Output {
    let args: Vec<&str> = NOISE.iter().chain(extra).copied().collect();
    servoscope(&args, dir)
}

/// Runs servoscope with `base` then `extra` in `dir`; it must succeed.
fn ok(dir: &Path, base: &[&str], extra: &[&str]) {
    let args: Vec<&str> = base.iter().chain(extra).copied().collect();
    let o = servoscope(&args, dir);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `experiment merge PARTS --json merged.json` in `dir`; it must succeed.
fn merge(dir: &Path, parts: &[&str]) -> serde_json::Value {
    let mut args = vec!["experiment", "merge"];
    args.extend_from_slice(parts);
    ok(dir, &args, &["--json", "merged.json"]);
    read_json(dir, "merged.json")
}

/// The document without its wall times (the only fields that depend on the machine).
fn without_wall_time(mut doc: serde_json::Value) -> serde_json::Value {
    if let Some(details) = doc.get_mut("details").and_then(|d| d.as_object_mut()) {
        details.remove("wall_secs");
    }
    doc
}

#[test]
fn three_shards_merged_equal_the_unsharded_noise_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let whole = noise(d, &["--json", "whole.json"]);
    assert!(
        whole.status.success(),
        "{}",
        String::from_utf8_lossy(&whole.stderr)
    );
    for k in 0..3 {
        let shard = format!("{k}/3");
        let json = format!("part{k}.json");
        let o = noise(d, &["--shard", &shard, "--json", &json, "--threads", "1"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let part = read_json(d, &json);
        assert_eq!(part["experiment"], "noise");
        assert_eq!(part["shard"]["index"], k);
        // Round robin: run j is shard j mod 3's.
        let indices: Vec<u64> = part["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["index"].as_u64().unwrap())
            .collect();
        let expected: Vec<u64> = (0..8).filter(|j| j % 3 == k).collect();
        assert_eq!(indices, expected);
    }
    // Any order of the parts.
    let merged = servoscope(
        &[
            "experiment",
            "merge",
            "part2.json",
            "part0.json",
            "part1.json",
            "--json",
            "merged.json",
        ],
        d,
    );
    assert!(
        merged.status.success(),
        "{}",
        String::from_utf8_lossy(&merged.stderr)
    );
    let stdout = String::from_utf8_lossy(&merged.stdout);
    assert!(stdout.contains("breakdown σ"), "{stdout}");
    let whole = without_wall_time(read_json(d, "whole.json"));
    let merged = without_wall_time(read_json(d, "merged.json"));
    assert_eq!(whole["details"]["runs"].as_array().unwrap().len(), 8);
    assert_eq!(merged, whole);
}

#[test]
fn merging_incomplete_or_foreign_shards_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for k in 0..2 {
        let o = noise(
            d,
            &[
                "--shard",
                &format!("{k}/2"),
                "--json",
                &format!("p{k}.json"),
            ],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = noise(
        d,
        &["--shard", "1/2", "--json", "other.json", "--seed", "7"],
    );
    assert!(o.status.success());
    let fails = |args: &[&str], expect: &str| {
        let mut all = vec!["experiment", "merge"];
        all.extend_from_slice(args);
        all.extend(["--json", "out.json"]);
        let o = servoscope(&all, d);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
        assert!(!d.join("out.json").exists(), "no output on bad input");
    };
    fails(&["p0.json"], "shards missing: 1/2");
    fails(&["p0.json", "p0.json"], "given twice");
    fails(&["p0.json", "other.json"], "settings differ");
    std::fs::write(d.join("bad.json"), "{\"table\": []}").unwrap();
    fails(&["bad.json"], "partial_version");

    // A shard without --json would compute and lose its runs: refused before any run.
    let o = noise(d, &["--shard", "0/2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shard needs --json"));
    let o = noise(d, &["--shard", "2/2", "--json", "x.json"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("0 ≤ K < N"));
}

#[test]
fn two_table3_shards_merged_equal_the_unsharded_table() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let table3 = [
        "experiment",
        "table3",
        "--runs",
        "3",
        "--nlift",
        "66",
        "--duration",
        "1",
        "--pixel-noise",
        "0.5",
        "--quiet",
    ];
    ok(d, &table3, &["--json", "whole.json"]);
    ok(d, &table3, &["--shard", "0/2", "--json", "t0.json"]);
    ok(d, &table3, &["--shard", "1/2", "--json", "t1.json"]);
    let merged = merge(d, &["t0.json", "t1.json"]);
    // Step times are the machine's, in a whole run as in shards.
    let strip = |doc: serde_json::Value| {
        let mut doc = without_wall_time(doc);
        for row in doc["table"].as_array_mut().unwrap() {
            row.as_object_mut().unwrap().remove("step_time_us_median");
        }
        doc
    };
    let whole = strip(read_json(d, "whole.json"));
    assert_eq!(whole["table"].as_array().unwrap().len(), 1);
    assert_eq!(
        whole["pixel_noise"]["sigma_px"], 0.5,
        "the override is recorded"
    );
    assert_eq!(strip(merged), whole);
}

#[test]
fn two_jacobian_rmsd_shards_merged_equal_the_unsharded_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let jacobian = [
        "experiment",
        "jacobian-rmsd",
        "--runs",
        "3",
        "--duration",
        "0.5",
        "--pixel-noise",
        "0.5",
        "--quiet",
    ];
    ok(d, &jacobian, &["--json", "whole.json"]);
    ok(d, &jacobian, &["--shard", "1/2", "--json", "j1.json"]);
    ok(d, &jacobian, &["--shard", "0/2", "--json", "j0.json"]);
    let merged = merge(d, &["j0.json", "j1.json"]);
    // Update times and threads are the machine's.
    let strip = |doc: serde_json::Value| {
        let mut doc = without_wall_time(doc);
        doc["details"].as_object_mut().unwrap().remove("threads");
        for row in doc["table"].as_array_mut().unwrap() {
            row.as_object_mut().unwrap().remove("update_us_mean");
        }
        doc
    };
    let whole = strip(read_json(d, "whole.json"));
    assert_eq!(whole["details"]["runs"].as_array().unwrap().len(), 3);
    assert_eq!(strip(merged), whole);
}

/// `doc` without the fields that measure the machine (times, threads), at any depth.
fn without_timings(mut doc: serde_json::Value) -> serde_json::Value {
    const MACHINE: [&str; 10] = [
        "wall_secs",
        "total_secs",
        "data_secs",
        "fit_secs",
        "threads",
        "step_time_us",
        "step_time_us_max",
        "time_us",
        "realtime_factor",
        "update_us_mean",
    ];
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(map) => {
                map.retain(|k, _| !MACHINE.contains(&k.as_str()));
                map.values_mut().for_each(strip);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut doc);
    doc
}

#[test]
fn two_he2022_shards_merged_equal_the_unsharded_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 2 tasks × (4 controllers + 2 window lengths) = 12 runs of 0.5 s.
    let he = [
        "experiment",
        "he2022",
        "--duration",
        "0.5",
        "--sweep",
        "l=2,6",
        "--quiet",
    ];
    ok(d, &he, &["--json", "whole.json"]);
    ok(d, &he, &["--shard", "1/2", "--json", "h1.json"]);
    ok(d, &he, &["--shard", "0/2", "--json", "h0.json"]);
    let part = read_json(d, "h1.json");
    assert_eq!(part["total_runs"], 12);
    assert_eq!(part["runs"].as_array().unwrap().len(), 6);
    let merged = merge(d, &["h0.json", "h1.json"]);
    let whole = without_timings(read_json(d, "whole.json"));
    assert_eq!(whole["table"].as_array().unwrap().len(), 12);
    assert_eq!(without_timings(merged), whole);
}

#[test]
fn three_koopman_rmsd_shards_merged_equal_the_unsharded_table() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let koopman = [
        "experiment",
        "koopman-rmsd",
        "--trajectories",
        "40",
        "--snapshots",
        "30",
        "--tests",
        "20",
        "--nlift",
        "8,12",
        "--quiet",
    ];
    ok(d, &koopman, &["--json", "whole.json"]);
    for k in 0..3 {
        let shard = format!("{k}/3");
        let json = format!("k{k}.json");
        ok(d, &koopman, &["--shard", &shard, "--json", &json]);
    }
    let merged = merge(d, &["k2.json", "k0.json", "k1.json"]);
    let whole = without_timings(read_json(d, "whole.json"));
    // Two Koopman rows and the DMDc row.
    assert_eq!(whole["table"].as_array().unwrap().len(), 3);
    assert_eq!(without_timings(merged), whole);
}

#[test]
fn a_rendered_noise_study_merges_with_its_camera_and_refuses_mixed_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rendered = ["--controllers", "ibvs", "--camera", "rendered"];
    let whole = [&rendered[..], &["--json", "whole.json"]].concat();
    assert!(noise(d, &whole).status.success());
    for k in 0..2 {
        let (shard, json) = (format!("{k}/2"), format!("r{k}.json"));
        let args = [&rendered[..], &["--shard", &shard, "--json", &json]].concat();
        let o = noise(d, &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(read_json(d, &json)["camera"], "rendered");
    }
    let whole = read_json(d, "whole.json");
    assert_eq!(whole["camera"], "rendered");
    let merged = merge(d, &["r0.json", "r1.json"]);
    assert_eq!(without_wall_time(merged), without_wall_time(whole.clone()));
    // The runs saw the rendered camera: at σ 0 the detector's own error moves the final
    // error away from the points camera's.
    let points = noise(d, &["--controllers", "ibvs", "--json", "points.json"]);
    assert!(points.status.success());
    let points = read_json(d, "points.json");
    let final_px = |doc: &serde_json::Value| doc["table"][0]["final_error_px_median"].clone();
    assert_eq!(whole["table"][0]["sigma_px"], 0.0);
    assert_ne!(final_px(&whole), final_px(&points));

    // A points-camera shard does not merge with a rendered one.
    let o = noise(
        d,
        &[
            "--controllers",
            "ibvs",
            "--shard",
            "1/2",
            "--json",
            "p1.json",
        ],
    );
    assert!(o.status.success());
    let o = servoscope(
        &[
            "experiment",
            "merge",
            "r0.json",
            "p1.json",
            "--json",
            "out.json",
        ],
        d,
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("camera overrides"), "{stderr}");
}
