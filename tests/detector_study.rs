//! `experiment detector`: the detector study measures what the detector does, at small sizes
//! — small dots are measured worse than large ones, overlapping dots merge and distant ones
//! do not, a dot cut by the border is biased towards the inside, a tilted disc's bias follows
//! the geometry; the same seed gives the same rows whatever the threads; bad flags exit 2
//! before anything is written.

use crate::cli::{assert_exit, read_json, servoscope};
use servoscope::experiment::detector::{self, DetectorRow, DetectorStudySettings, Sweep};
use servoscope::experiment::Context;
use servoscope::vision::detect::CentroidKind;
use std::sync::atomic::AtomicBool;

/// Settings with every sweep empty, `frames` frames a case and 2 threads.
fn nothing(frames: usize) -> DetectorStudySettings {
    DetectorStudySettings {
        radii_px: Vec::new(),
        border_radii: Vec::new(),
        separations_radii: Vec::new(),
        tilts_deg: Vec::new(),
        phases_px: Vec::new(),
        frames,
        threads: Some(2),
        ..DetectorStudySettings::default()
    }
}

/// The rows of a run of `settings`.
fn rows(settings: &DetectorStudySettings) -> Vec<DetectorRow> {
    let stop = AtomicBool::new(false);
    detector::run(&Context::quiet(&stop), settings)
        .expect("the study runs")
        .rows
}

#[test]
fn small_dots_are_measured_worse_than_large_ones() {
    let settings = DetectorStudySettings {
        radii_px: vec![2.0, 13.0],
        blurs_px: vec![0.7],
        centroids: vec![CentroidKind::GreyWeighted, CentroidKind::Binary],
        ..nothing(40)
    };
    let rows = rows(&settings);
    assert_eq!(rows.len(), 4);
    let rms = |radius: f64, kind: CentroidKind| {
        let r = rows
            .iter()
            .find(|r| r.radius_px == radius && r.centroid == kind)
            .expect("row");
        assert_eq!(r.sweep, Sweep::Accuracy);
        assert_eq!(r.feature_frames, 40);
        r.error_px_rms
    };
    for kind in [CentroidKind::GreyWeighted, CentroidKind::Binary] {
        let (small, large) = (rms(2.0, kind), rms(13.0, kind));
        assert!(
            small > 1.5 * large,
            "{kind:?}: r 2 px {small}, r 13 px {large}"
        );
    }
    // The default dot is measured well within the 0.25 px target, and the grey-weighted
    // centroid beats the binary one on it.
    let grey = rms(13.0, CentroidKind::GreyWeighted);
    assert!(grey < 0.25, "{grey}");
    assert!(grey < rms(13.0, CentroidKind::Binary));
}

#[test]
fn overlapping_dots_merge_and_swap_when_they_pass_each_other() {
    let settings = DetectorStudySettings {
        separations_radii: vec![4.0, 1.8, 1.0],
        ..nothing(16)
    };
    let rows = rows(&settings);
    let [apart, touching, overlapping] = &rows[..] else {
        panic!("three rows: {rows:?}")
    };
    assert_eq!(apart.separation_radii, Some(4.0));
    assert_eq!(apart.merged_share, 0.0);
    assert_eq!(apart.detections, 32, "two dots × 16 frames: {apart:?}");
    assert!(apart.error_px_rms < 0.25, "{apart:?}");
    for r in [touching, overlapping] {
        assert_eq!(r.merged_share, 1.0, "{r:?}");
        assert_eq!(r.detections, 0);
    }
    // 4 trials: 2 return, 2 pass (2 features each).
    let own = |a: &Option<detector::AfterwardsRow>| a.expect("approach rows have it").own_share;
    for r in [apart, touching, overlapping] {
        assert_eq!(r.returned.unwrap().features, 4);
        assert_eq!(own(&r.returned), 1.0, "{r:?}");
    }
    assert_eq!(own(&apart.passed), 1.0);
    // Merged trackers keep their last position; two dots that overlapped by a radius and
    // passed each other are each nearer the other's tracker when they come apart.
    let passed = overlapping.passed.unwrap();
    assert_eq!(passed.other_share, 1.0, "{overlapping:?}");
}

#[test]
fn a_dot_cut_by_the_border_is_biased_towards_the_inside() {
    let settings = DetectorStudySettings {
        border_radii: vec![2.0, 0.0],
        ..nothing(16)
    };
    let rows = rows(&settings);
    let [inside, cut] = &rows[..] else {
        panic!("two rows: {rows:?}")
    };
    assert_eq!(inside.border_distance_radii, Some(2.0));
    assert!(inside.bias_u_px.abs() < 0.1, "{inside:?}");
    // Half the dot is outside the image (the left edge): its centroid moves right.
    assert!(cut.bias_u_px > 2.0, "{cut:?}");
    assert!(cut.error_px_rms > 10.0 * inside.error_px_rms, "{cut:?}");
}

#[test]
fn a_tilted_discs_bias_follows_the_geometry() {
    // The offset of a tilted disc's image from the projection of its centre: 0 when
    // fronto-parallel, and to first order f (r/z)² sin θ cos θ = (13 px)²/f sin θ cos θ
    // (towards the side of the disc that is nearer the camera).
    assert!(detector::perspective_offset_px(13.0, 0.0).norm() < 1e-12);
    let first_order = |tilt_deg: f64| {
        let t = tilt_deg.to_radians();
        13.0 * 13.0 / detector::FOCAL_PX * t.sin() * t.cos()
    };
    for tilt in [30.0, 60.0] {
        let exact = detector::perspective_offset_px(13.0, tilt);
        let approx = first_order(tilt);
        assert!(
            (exact.x - approx).abs() < 0.05 * approx.abs(),
            "{tilt}: {exact} vs {approx}"
        );
        assert!(exact.y.abs() < 1e-9);
    }
    let settings = DetectorStudySettings {
        tilts_deg: vec![0.0, 60.0],
        ..nothing(80)
    };
    let rows = rows(&settings);
    for r in &rows {
        let predicted = r.perspective_offset_u_px.expect("tilt rows have it");
        assert!(
            (r.bias_u_px - predicted).abs() < 0.03,
            "{r:?}: bias {} vs geometry {predicted}",
            r.bias_u_px
        );
    }
}

#[test]
fn a_still_dots_bias_is_mirror_symmetric_in_its_phase() {
    let settings = DetectorStudySettings {
        phases_px: vec![0.0, 0.1, 0.5, 0.9],
        ..nothing(40)
    };
    let rows = rows(&settings);
    let bias = |phase: f64| {
        rows.iter()
            .find(|r| r.phase_u_px == Some(phase))
            .expect("row")
            .bias_u_px
    };
    // A dot centred on a pixel's edge or centre is symmetric: no bias along u; at phases p
    // and 1 − p the image is mirrored, and so is the bias.
    for phase in [0.0, 0.5] {
        assert!(bias(phase).abs() < 0.01, "{phase}: {}", bias(phase));
    }
    assert!((bias(0.1) + bias(0.9)).abs() < 0.01, "{rows:?}");
    for r in &rows {
        assert!(r.bias_v_px.abs() < 0.01, "{r:?}");
    }
}

#[test]
fn the_same_seed_gives_the_same_rows_whatever_the_threads() {
    let settings = DetectorStudySettings {
        radii_px: vec![5.0],
        blurs_px: vec![0.0, 1.5],
        centroids: vec![CentroidKind::GreyWeighted],
        separations_radii: vec![2.2],
        ..nothing(8)
    };
    let two = rows(&settings);
    let one = rows(&DetectorStudySettings {
        threads: Some(1),
        ..settings.clone()
    });
    assert_eq!(one, two);
    let other = rows(&DetectorStudySettings {
        seed: 2,
        ..settings
    });
    assert_ne!(
        one.iter().map(|r| r.error_px_rms).collect::<Vec<_>>(),
        other.iter().map(|r| r.error_px_rms).collect::<Vec<_>>()
    );
}

#[test]
fn the_command_writes_its_rows_and_refuses_bad_flags() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "experiment",
            "detector",
            "--frames",
            "4",
            "--sweeps",
            "accuracy,approach",
            "--radii",
            "8",
            "--blurs",
            "0.7",
            "--separations",
            "3",
            "--json",
            "d.json",
            "-q",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let doc = read_json(dir.path(), "d.json");
    let table = doc["table"].as_array().expect("table");
    let sweeps: Vec<&str> = table.iter().map(|r| r["sweep"].as_str().unwrap()).collect();
    assert_eq!(sweeps, ["accuracy", "accuracy", "approach"], "{doc}");
    assert_eq!(table[0]["centroid"], "grey_weighted");
    assert_eq!(table[1]["centroid"], "binary");
    assert!(table[0]["error_px_rms"].as_f64().is_some_and(|e| e < 0.5));
    assert_eq!(table[2]["separation_radii"], 3.0);
    assert_eq!(doc["details"]["settings"]["frames"], 4);
    for (flags, names) in [
        (&["--frames", "0"][..], "--frames"),
        (&["--radii", "0.1"][..], "--radii"),
        (&["--blurs", "-1"][..], "--blurs"),
        (
            &["--separations", "2", "--radius-px", "40"][..],
            "--separations",
        ),
    ] {
        let args: Vec<&str> = ["experiment", "detector", "--json", "bad.json"]
            .iter()
            .chain(flags)
            .copied()
            .collect();
        let o = servoscope(&args, dir.path());
        assert_exit(&o, 2);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(names), "{flags:?}: {err}");
        assert!(!dir.path().join("bad.json").exists(), "{flags:?}");
    }
}
