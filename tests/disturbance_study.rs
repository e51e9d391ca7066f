//! `experiment disturbance`: its table, the ARKF-beside-KF table, sharding, and bad input.

use crate::cli::{assert_exit, read_json, servoscope};
use std::path::Path;

/// Two magnitudes × three controllers on han2024_2dof, one seed, 4 s runs bumped at 3 s.
const SMALL: &[&str] = &[
    "experiment",
    "disturbance",
    "--scene",
    "han2024_2dof",
    "--controllers",
    "ibvs,ibvs_kf,ibvs_arkf",
    "--magnitudes",
    "0,5",
    "--seeds",
    "1",
    "--duration",
    "4",
    "-q",
];

fn small(dir: &Path, extra: &[&str]) -> std::process::Output {
    let args: Vec<&str> = SMALL.iter().chain(extra).copied().collect();
    servoscope(&args, dir)
}

#[test]
fn a_null_bump_is_recovered_at_once_and_a_5_degree_tilt_is_not() {
    let dir = tempfile::tempdir().unwrap();
    assert_exit(&small(dir.path(), &["--json", "d.json"]), 0);
    let doc = read_json(dir.path(), "d.json");
    let rows = doc["table"].as_array().unwrap();
    assert_eq!(rows.len(), 6, "{rows:?}");
    for row in rows {
        assert_eq!(row["kind"], "camera_bump");
        assert_eq!(row["runs"], 1);
        let m = row["magnitude"].as_f64().unwrap();
        if m == 0.0 {
            // Every controller has settled by 3 s; nothing happens at the bump.
            assert_eq!(row["recovered_fraction"], 1.0, "{row}");
            assert_eq!(row["recovery_secs_median"], 0.0, "{row}");
        } else {
            // A tilt of 5° moves the image by ≈ f·tan 5° = 140 px: the peak error shows it,
            // and the 2-DOF arm cannot bring all four points back within 4 px.
            let peak = row["peak_error_px_median"].as_f64().unwrap();
            assert!(peak > 100.0, "{row}");
            assert_eq!(row["recovered_fraction"], 0.0, "{row}");
        }
        let jacobian = row["jacobian_rmsd_after_median"].as_f64();
        assert!(jacobian.is_some_and(|j| j > 0.0), "{row}");
    }
    let pairs = doc["details"]["arkf_vs_kf"].as_array().unwrap();
    assert_eq!(pairs.len(), 2, "one per magnitude: {pairs:?}");
    assert_eq!(pairs[0]["arkf"], "ibvs_arkf");
    assert_eq!(pairs[0]["kf"], "ibvs_kf");
}

#[test]
fn two_disturbance_shards_merged_equal_the_unsharded_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let noisy = ["--kind", "zoom", "--pixel-noise", "0.5", "--seeds", "2"];
    // SMALL's arguments without its `--seeds 1`.
    let base: Vec<&str> = SMALL
        .iter()
        .copied()
        .filter(|a| *a != "--seeds" && *a != "1")
        .chain(noisy)
        .collect();
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().copied().chain(extra.iter().copied()).collect();
        let o = servoscope(&args, d);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    run(&["--json", "whole.json"]);
    run(&["--shard", "0/2", "--json", "p0.json"]);
    run(&["--shard", "1/2", "--json", "p1.json"]);
    let o = servoscope(
        &[
            "experiment",
            "merge",
            "p0.json",
            "p1.json",
            "--json",
            "m.json",
        ],
        d,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let strip = |mut doc: serde_json::Value| {
        doc["details"]
            .as_object_mut()
            .map(|m| m.remove("wall_secs"));
        doc
    };
    let (whole, merged) = (read_json(d, "whole.json"), read_json(d, "m.json"));
    assert_eq!(whole["pixel_noise"]["sigma_px"], 0.5);
    assert_eq!(strip(merged), strip(whole));
}

#[test]
fn bad_disturbance_experiments_exit_2_before_any_run() {
    let dir = tempfile::tempdir().unwrap();
    for (extra, expect) in [
        (&["--kind", "zoom", "--magnitudes=-150"][..], "focal_scale"),
        (&["--at", "9"][..], "at_secs"),
        (&["--at=-1"][..], "at_secs"),
        (
            &["--kind", "payload", "--scene", "free_camera_square"][..],
            "payload",
        ),
    ] {
        let args: Vec<&str> = [
            "experiment",
            "disturbance",
            "--seeds",
            "1",
            "--duration",
            "4",
            "-q",
            "--json",
            "x.json",
        ]
        .into_iter()
        .chain(extra.iter().copied())
        .collect();
        let o = servoscope(&args, dir.path());
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(stderr.contains(expect), "{extra:?}: {stderr}");
        assert!(
            !dir.path().join("x.json").exists(),
            "{extra:?}: nothing written"
        );
    }
}
