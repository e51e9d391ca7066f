//! The rendered camera end to end: a rendered run converges with a small detector error and
//! reports it; bad `[camera.render]` / `[camera.detector]` values exit 2 naming their key
//! before anything is written; the detector's centroids agree with plain moments computed
//! separately over whole rendered frames.

use crate::cli::{assert_exit, read_json, servoscope};
use servoscope::math::{Real, Vec2};
use servoscope::scene;
use servoscope::vision::detect::{DetectionStatus, Detector, DetectorSettings, DotLevels};
use servoscope::vision::render::{self, Disc, RenderSettings, View};
use servoscope::vision::{Frame, GreyImage, Rect};

/// The bundled han2024_2dof scene with `[camera]` lines added after its `[camera]` header.
fn han2024_with(camera_lines: &str) -> String {
    let text = scene::bundled_scene_source("han2024_2dof").expect("bundled");
    text.replacen("[camera]\n", &format!("[camera]\n{camera_lines}\n"), 1)
}

#[test]
fn ibvs_on_the_rendered_camera_converges_and_reports_its_detector() {
    let dir = tempfile::tempdir().unwrap();
    let o = servoscope(
        &[
            "run",
            "han2024_2dof",
            "-c",
            "ibvs",
            "--camera",
            "rendered",
            "--json",
            "r.json",
            "-q",
        ],
        dir.path(),
    );
    assert_exit(&o, 0);
    let doc = read_json(dir.path(), "r.json");
    assert_eq!(doc["camera"], "rendered");
    let run = &doc["runs"][0];
    assert_eq!(run["converged"], true, "{run}");
    let rms = run["detection"]["error_px_rms"].as_f64().unwrap();
    assert!(rms <= 0.25, "detector RMS {rms} px");
    assert!(run["detection"]["outliers"].as_u64().is_some());
}

#[test]
fn the_points_camera_has_no_detection_block_and_the_same_result_with_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let base = ["run", "han2024_2dof", "-c", "ibvs", "--duration", "1", "-q"];
    let plain = [&base[..], &["--json", "a.json"]].concat();
    let flagged = [&base[..], &["--camera", "points", "--json", "b.json"]].concat();
    assert_exit(&servoscope(&plain, dir.path()), 0);
    assert_exit(&servoscope(&flagged, dir.path()), 0);
    let (a, b) = (
        read_json(dir.path(), "a.json"),
        read_json(dir.path(), "b.json"),
    );
    assert!(a["runs"][0].get("detection").is_none());
    assert_eq!(b["camera"], "points");
    assert_eq!(
        a["runs"][0]["final_error_px"],
        b["runs"][0]["final_error_px"]
    );
}

#[test]
fn bad_rendered_camera_settings_exit_2_naming_their_key() {
    for (lines, key) in [
        (
            "render = { dot_radius_m = -0.001 }",
            "camera.render.dot_radius_m",
        ),
        (
            "render = { blur_sigma_px = 1e300 }",
            "camera.render.blur_sigma_px",
        ),
        (
            "render = { dot_grey = 200.0, background_grey = 200.0 }",
            "camera.render",
        ),
        (
            "render = { supersampling = 0 }",
            "camera.render.supersampling",
        ),
        ("detector = { gate_px = -1.0 }", "camera.detector.gate_px"),
        (
            "detector = { threshold_fraction = 1.5 }",
            "camera.detector.threshold_fraction",
        ),
        ("model = \"photographic\"", "model"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("s.toml"), han2024_with(lines)).unwrap();
        let o = servoscope(
            &["run", "s.toml", "--duration", "0.1", "--save", "x.rrd"],
            dir.path(),
        );
        assert_exit(&o, 2);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(key), "{lines}: {err}");
        assert!(
            !dir.path().join("x.rrd").exists(),
            "{lines}: wrote a recording"
        );
    }
}

#[test]
fn a_frame_too_large_to_render_is_refused_before_the_run() {
    let text = han2024_with("model = \"rendered\"")
        .replace("width_px = 1024", "width_px = 60000")
        .replace("height_px = 1024", "height_px = 60000");
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("big.toml"), text).unwrap();
    let o = servoscope(&["run", "big.toml", "--save", "x.rrd"], dir.path());
    assert_exit(&o, 2);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("at most"), "{err}");
    assert!(!dir.path().join("x.rrd").exists());
}

/// The detector's definition of a centroid computed a second way, sharing nothing with it
/// but the frame and the learnt levels: the grey-weighted mean (weights background − grey,
/// clipped at 0) of every pixel darker than the threshold within `half_px` of `around` in
/// the whole frame (one dot per box, so the same pixels as its connected region).
fn plain_moments(image: &GreyImage, around: Vec2, half_px: Real, levels: DotLevels) -> Vec2 {
    let (background, below) = (levels.background_grey, levels.threshold_grey.ceil());
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    for y in 0..image.height {
        for x in 0..image.width {
            let (u, v) = (Real::from(x) + 0.5, Real::from(y) + 0.5);
            if (u - around.x).abs() > half_px || (v - around.y).abs() > half_px {
                continue;
            }
            let grey = Real::from(image.get(x, y));
            if grey >= below {
                continue;
            }
            let w = (background - grey).max(0.0);
            sw += w;
            su += w * u;
            sv += w * v;
        }
    }
    Vec2::new(su / sw, sv / sw)
}

#[test]
fn detector_centroids_agree_with_plain_moments_over_whole_rendered_frames() {
    let settings = RenderSettings {
        read_noise_grey: 0.0,
        ..RenderSettings::default()
    };
    let intrinsics = servoscope::camera::Intrinsics {
        fx_px: 800.0,
        fy_px: 800.0,
        cx_px: 160.0,
        cy_px: 120.0,
    };
    let dots = [(-0.05, -0.03), (0.04, -0.02), (0.03, 0.04), (-0.04, 0.035)];
    let view_at = |shift_m: Real| View {
        intrinsics,
        width_px: 320,
        height_px: 240,
        world_from_camera: servoscope::math::Iso3::identity(),
        near_m: 0.01,
        discs: dots
            .iter()
            .map(|&(x, y)| Disc {
                centre_camera_m: servoscope::math::Vec3::new(x + shift_m, y, 0.5),
                normal_camera: servoscope::math::Vec3::new(0.1, 0.0, 1.0).normalize(),
                radius_m: 0.006,
            })
            .collect(),
        obstacles: &[],
        links: Vec::new(),
    };
    let project = |x: Real, y: Real| Vec2::new(800.0 * x / 0.5 + 160.0, 800.0 * y / 0.5 + 120.0);
    let clicks: Vec<Option<Vec2>> = dots.iter().map(|&(x, y)| Some(project(x, y))).collect();
    let mut detector = Detector::new(DetectorSettings::default(), &clicks);
    for (frame_index, shift_m) in [0.0, 0.0007, 0.0013, 0.002].into_iter().enumerate() {
        let frame = render::render(&settings, view_at(shift_m), frame_index as u64);
        let image = GreyImage::from_frame(&frame);
        // A window read is the whole frame's pixels.
        let rect = Rect::around(100.0, 80.0, 20.0, 320, 240);
        let mut window = Vec::new();
        frame.read(rect, &mut window);
        let mut whole = Vec::new();
        image.read(rect, &mut whole);
        assert_eq!(window, whole);
        let detections = detector.detect(&frame).to_vec();
        for (i, d) in detections.iter().enumerate() {
            assert_eq!(
                d.status,
                DetectionStatus::Tracked,
                "frame {frame_index} dot {i}"
            );
            let px = d.px.unwrap();
            let levels = detector.levels(i).expect("learnt levels");
            let plain = plain_moments(&image, px, 18.0, levels);
            assert!(
                (px - plain).norm() <= 0.01,
                "frame {frame_index} dot {i}: detector {px:?}, plain moments {plain:?}"
            );
        }
    }
}

#[test]
fn pixel_noise_adds_to_the_detections_and_not_to_the_detectors_error() {
    let dir = tempfile::tempdir().unwrap();
    let base = [
        "run",
        "han2024_2dof",
        "-c",
        "ibvs",
        "--camera",
        "rendered",
        "--duration",
        "1",
        "-q",
    ];
    let plain = [&base[..], &["--json", "a.json"]].concat();
    let noisy = [&base[..], &["--pixel-noise", "1", "--json", "b.json"]].concat();
    assert_exit(&servoscope(&plain, dir.path()), 0);
    assert_exit(&servoscope(&noisy, dir.path()), 0);
    let (a, b) = (
        read_json(dir.path(), "a.json"),
        read_json(dir.path(), "b.json"),
    );
    let (a, b) = (&a["runs"][0], &b["runs"][0]);
    assert_ne!(
        a["final_error_px"], b["final_error_px"],
        "the noise reached the controller"
    );
    for run in [a, b] {
        let rms = run["detection"]["error_px_rms"].as_f64().unwrap();
        assert!(rms <= 0.25, "the detector's own error: {rms} px");
    }
}
