//! Koopman identification: exact recovery on linear data, C = [I 0], better than DMDc on the
//! arm, model files (round trip, corrupt and mismatched files), data determinism, the
//! shipped model, the .npz export and the CLI.

use crate::cli::servoscope;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servoscope::koopman::{
    self, fit, generate, Basis, DataSettings, Dataset, Expected, FitSettings, KoopmanModel,
    ModelFileError, NpzArray, Observables, Stepper,
};
use servoscope::math::{DMat, Real};
use std::path::Path;

/// Pairs from x⁺ = A x + B u with random states and inputs.
fn linear_data(a: &DMat, b: &DMat, pairs: usize, seed: u64) -> Dataset {
    let (n, m) = (a.nrows(), b.ncols());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset {
        state_dim: n,
        input_dim: m,
        x: Vec::new(),
        u: Vec::new(),
        x_next: Vec::new(),
    };
    for _ in 0..pairs {
        let x = servoscope::math::DVec::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
        let u = servoscope::math::DVec::from_fn(m, |_, _| rng.random_range(-1.0..1.0));
        let next = a * &x + b * &u;
        d.x.extend(x.iter());
        d.u.extend(u.iter());
        d.x_next.extend(next.iter());
    }
    d
}

fn random_system(seed: u64) -> (DMat, DMat) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a = DMat::from_fn(4, 4, |i, j| {
        (if i == j { 0.9 } else { 0.0 }) + rng.random_range(-0.1..0.1)
    });
    let b = DMat::from_fn(4, 2, |_, _| rng.random_range(-1.0..1.0));
    (a, b)
}

#[test]
fn the_fit_recovers_a_linear_system() {
    let (a, b) = random_system(3);
    let data = linear_data(&a, &b, 5000, 4);
    // State only: plain DMDc.
    let f = fit(
        &data,
        &Basis::StateOnly { state_dim: 4 },
        &FitSettings::default(),
    );
    assert!(
        (&f.a - &a).amax() < 1e-8,
        "A off by {:e}",
        (&f.a - &a).amax()
    );
    assert!(
        (&f.b - &b).amax() < 1e-8,
        "B off by {:e}",
        (&f.b - &b).amax()
    );
    assert_eq!(f.report.rank, 6);
    assert!(f.report.residual_rms_state < 1e-10);
    // With thin-plate observables the state rows are still exactly [A 0 | B].
    let basis = Basis::thin_plate_seeded(4, 24, 1.0, 9).unwrap();
    let f = fit(&data, &basis, &FitSettings::default());
    let state_rows = f.a.rows(0, 4);
    let err_a = (state_rows.columns(0, 4) - &a).amax();
    let err_rbf = state_rows.columns(4, 20).amax();
    let err_b = (f.b.rows(0, 4) - &b).amax();
    assert!(
        err_a < 1e-8 && err_rbf < 1e-8 && err_b < 1e-8,
        "{err_a:e} {err_rbf:e} {err_b:e}"
    );
    // The test can fail: a perturbed system is not recovered.
    let f = fit(
        &linear_data(&(&a * 1.01), &b, 5000, 4),
        &Basis::StateOnly { state_dim: 4 },
        &FitSettings::default(),
    );
    assert!((&f.a - &a).amax() > 1e-3);
}

#[test]
fn the_lifted_state_contains_the_state() {
    let basis = Basis::thin_plate_seeded(4, 66, 1.0, 1).unwrap();
    assert_eq!(basis.lifted_dim(), 66);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..100 {
        let x: Vec<Real> = (0..4).map(|_| rng.random_range(-3.0..3.0)).collect();
        let z = basis.lift(&x);
        assert_eq!(&z[..4], &x[..], "C = [I 0] reads the state back exactly");
        assert!(z.iter().all(|v| v.is_finite()));
    }
    // A centre hit exactly gives ψ(0) = 0, not NaN.
    if let Basis::ThinPlate { centres, .. } = &basis {
        let z = basis.lift(&centres[0]);
        assert_eq!(z[4], 0.0);
    }
    assert!(Basis::thin_plate_seeded(4, 3, 1.0, 1).is_err());
    // Prediction reads x̂ = C z: with A = I, B = 0 the state never moves.
    let model = KoopmanModel {
        a: DMat::identity(66, 66),
        b: DMat::zeros(66, 2),
        basis,
        provenance: provenance("han2024_2dof", 2, 66),
    };
    let x0 = [0.1, -0.2, 0.3, 0.4];
    let pred = model.predict(&x0, &[1.0; 10]);
    assert_eq!(pred.len(), 6 * 4);
    assert!(pred.chunks(4).all(|c| c == x0));
}

fn provenance(scene: &str, dof: usize, n_lift: usize) -> koopman::Provenance {
    koopman::Provenance {
        scene: scene.to_string(),
        robot_kind: "planar2r".into(),
        dof,
        dt_secs: 0.01,
        substeps: 10,
        seed: 1,
        basis_seed: 1,
        trajectories: 1,
        snapshots: 1,
        input_std_nm: 1.0,
        state_range: 1.0,
        fit: koopman::FitReport {
            regressors: n_lift + dof,
            rank: n_lift + dof,
            rank_tolerance: 1e-7,
            condition_number: 1.0,
            residual_rms_state: 0.0,
            residual_relative_state: 0.0,
            spectral_radius: 1.0,
        },
        servoscope_version: "test".into(),
    }
}

#[test]
fn koopman_predicts_the_arm_better_than_dmdc_at_0_15_s() {
    use servoscope::experiment::koopman_rmsd::{self as exp, KoopmanRmsdSettings};
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let settings = KoopmanRmsdSettings {
        data: DataSettings {
            trajectories: 150,
            ..DataSettings::default()
        },
        n_lifts: vec![66],
        tests: 100,
        ..KoopmanRmsdSettings::default()
    };
    let stop = std::sync::atomic::AtomicBool::new(false);
    let ctx = servoscope::experiment::Context::quiet(&stop);
    let out = exp::run(&ctx, &scene, &settings).unwrap();
    let koop = out.rows.iter().find(|r| r.model == "koopman").unwrap();
    let dmdc = out.rows.iter().find(|r| r.model == "dmdc").unwrap();
    assert_eq!(out.horizon_steps, [15, 50, 200]);
    assert!(
        koop.rmsd_0_15 < dmdc.rmsd_0_15,
        "koopman {} vs dmdc {}",
        koop.rmsd_0_15,
        dmdc.rmsd_0_15
    );
    assert!(koop.rmsd_0_15 < koop.rmsd_0_5 && koop.rmsd_0_5 < koop.rmsd_2_0);
    assert_eq!(koop.paper, Some([0.1884, 0.3753, 0.9543]));
}

#[test]
fn data_do_not_depend_on_the_thread_count_and_follow_the_seed() {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let stepper = Stepper::new(scene.robot.as_ref(), 0.01, 10).unwrap();
    let settings = |threads, seed| DataSettings {
        trajectories: 7,
        snapshots: 5,
        seed,
        threads: Some(threads),
        ..DataSettings::default()
    };
    let one = generate(&stepper, &settings(1, 1), None);
    let two = generate(&stepper, &settings(2, 1), None);
    assert_eq!(one, two);
    assert_eq!(one.len(), 35);
    // Consecutive pairs of a trajectory chain: x_next(j) = x(j+1).
    assert_eq!(&one.x_next[..4], &one.x[4..8]);
    assert!(one.x[..4].iter().all(|v| v.abs() <= 1.0));
    assert_ne!(one, generate(&stepper, &settings(2, 2), None));
    let free = servoscope::scene::load("free_camera_square").unwrap();
    let err = Stepper::new(free.robot.as_ref(), 0.01, 1).err().unwrap();
    assert!(err.contains("no dynamics"), "{err}");
}

fn small_model() -> KoopmanModel {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    koopman::identify(
        &scene,
        12,
        &DataSettings {
            trajectories: 20,
            snapshots: 20,
            ..DataSettings::default()
        },
        &FitSettings::default(),
        None,
    )
    .unwrap()
}

#[test]
fn model_files_round_trip_and_bad_ones_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.json");
    let model = small_model();
    model.save(&path).unwrap();
    let expected = Expected {
        scene: "han2024_2dof".into(),
        dof: 2,
        dt_secs: 0.01,
        n_lift: Some(12),
    };
    let back = KoopmanModel::load(&path, Some(&expected)).unwrap();
    assert_eq!(back, model, "the round trip is exact");

    let text = std::fs::read_to_string(&path).unwrap();
    let refuse = |text: &str, expected: Option<&Expected>| -> ModelFileError {
        KoopmanModel::from_json(text, Path::new("m.json"), expected).unwrap_err()
    };
    let e = refuse(&text[..text.len() / 2], None);
    assert!(
        matches!(e, ModelFileError::Corrupt { .. }) && e.to_string().contains("line"),
        "{e}"
    );
    let e = refuse(&text.replace("servoscope-koopman", "something-else"), None);
    assert!(e.to_string().contains("format"), "{e}");
    let e = refuse(&text.replace("\"version\":1", "\"version\":2"), None);
    assert!(e.to_string().contains("version 2"), "{e}");
    // Drop one entry of the first row of A.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["a"][0].as_array_mut().unwrap().pop();
    let e = refuse(&v.to_string(), None);
    assert!(e.to_string().contains("A row 0"), "{e}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["b"].as_array_mut().unwrap().pop();
    let e = refuse(&v.to_string(), None);
    assert!(e.to_string().contains("B has 11 rows"), "{e}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["provenance"]["dof"] = 3.into();
    let e = refuse(&v.to_string(), None);
    assert!(e.to_string().contains("3 joints"), "{e}");
    // Valid, but for another scene, period or size.
    let other = Expected {
        scene: "another".into(),
        ..expected.clone()
    };
    let e = refuse(&text, Some(&other));
    assert!(matches!(e, ModelFileError::Mismatch { .. }), "{e}");
    assert!(
        e.to_string()
            .contains("fitted for scene `han2024_2dof`, not `another`"),
        "{e}"
    );
    let e = refuse(
        &text,
        Some(&Expected {
            dt_secs: 0.02,
            ..expected.clone()
        }),
    );
    assert!(e.to_string().contains("period"), "{e}");
    let e = refuse(
        &text,
        Some(&Expected {
            n_lift: Some(66),
            ..expected
        }),
    );
    assert!(e.to_string().contains("N_lift 12, 66 wanted"), "{e}");
    let e = KoopmanModel::load(&dir.path().join("missing.json"), None).unwrap_err();
    assert!(matches!(e, ModelFileError::Io { .. }));
}

#[test]
fn the_2dof_scene_ships_its_model() {
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let (model, note) = koopman::model_for_scene(&scene, koopman::DEFAULT_N_LIFT).unwrap();
    assert!(note.is_none(), "{note:?}");
    assert_eq!(model.n_lift(), 66);
    assert_eq!(
        model.provenance.trajectories * model.provenance.snapshots,
        100_000
    );
    assert_eq!(model.provenance.fit.rank, 68);
}

/// Reads back the arrays of an .npz written by `write_npz` (stored entries only).
fn read_npz(bytes: &[u8]) -> Vec<(String, Vec<usize>, Vec<Real>)> {
    let mut out = Vec::new();
    let mut at = 0;
    let u16_at = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]) as usize;
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap()) as usize;
    while u32_at(at) == 0x0403_4b50 {
        assert_eq!(u16_at(at + 8), 0, "stored");
        let size = u32_at(at + 18);
        let name_len = u16_at(at + 26);
        let name = String::from_utf8(bytes[at + 30..at + 30 + name_len].to_vec()).unwrap();
        let data = &bytes[at + 30 + name_len..at + 30 + name_len + size];
        assert_eq!(&data[..8], b"\x93NUMPY\x01\x00");
        let header_len = u16::from_le_bytes([data[8], data[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0, "aligned header");
        let header = std::str::from_utf8(&data[10..10 + header_len]).unwrap();
        assert!(header.contains("'descr': '<f8'") && header.contains("'fortran_order': False"));
        let shape_text = header
            .split("'shape': (")
            .nth(1)
            .unwrap()
            .split(')')
            .next()
            .unwrap();
        let shape: Vec<usize> = shape_text
            .split(',')
            .filter(|s| !s.trim().is_empty())
            .map(|s| s.trim().parse().unwrap())
            .collect();
        let values = data[10 + header_len..]
            .chunks(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        out.push((name, shape, values));
        at += 30 + name_len + size;
    }
    // The central directory lists every entry at its offset, and the end record points at it.
    let cd_start = at;
    let mut offsets = Vec::new();
    while u32_at(at) == 0x0201_4b50 {
        let name_len = u16_at(at + 28);
        let extra = u16_at(at + 30);
        let comment = u16_at(at + 32);
        offsets.push(u32_at(at + 42));
        at += 46 + name_len + extra + comment;
    }
    assert_eq!(offsets.len(), out.len(), "one central entry per array");
    assert!(offsets.iter().all(|&o| u32_at(o) == 0x0403_4b50));
    assert_eq!(u32_at(at), 0x0605_4b50, "end of central directory");
    assert_eq!(u16_at(at + 10), out.len());
    assert_eq!(u32_at(at + 12), at - cd_start);
    assert_eq!(u32_at(at + 16), cd_start);
    assert_eq!(at + 22, bytes.len());
    out
}

#[test]
fn npz_files_hold_the_arrays() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.npz");
    let arrays = vec![
        NpzArray {
            name: "m".into(),
            shape: vec![2, 3],
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5],
        },
        NpzArray {
            name: "v".into(),
            shape: vec![1],
            data: vec![0.01],
        },
    ];
    koopman::write_npz(&path, &arrays).unwrap();
    let back = read_npz(&std::fs::read(&path).unwrap());
    assert_eq!(back.len(), 2);
    assert_eq!(
        back[0],
        ("m.npy".to_string(), vec![2, 3], arrays[0].data.clone())
    );
    assert_eq!(back[1], ("v.npy".to_string(), vec![1], vec![0.01]));
    let bad = [NpzArray {
        name: "x".into(),
        shape: vec![2, 2],
        data: vec![1.0],
    }];
    assert!(koopman::write_npz(&dir.path().join("b.npz"), &bad).is_err());
    assert!(!dir.path().join("b.npz").exists());
}

/// `--out` in a folder that does not exist yet (say `assets/koopman/…` outside the
/// repository): the folders are created; a file in the way of one is bad input.
#[test]
fn cli_fit_and_dataset_create_the_folders_of_out() {
    let dir = tempfile::tempdir().unwrap();
    let small = ["--trajectories", "5", "--snapshots", "5"];
    let args = |cmd: &str, out: &str| -> Vec<String> {
        let mut a = vec!["koopman".to_string(), cmd.to_string()];
        a.extend(small.iter().map(|s| s.to_string()));
        if cmd == "fit" {
            a.extend(["--nlift".to_string(), "8".to_string()]);
        } else {
            a.extend(["--tests", "2", "--horizon", "3"].map(String::from));
        }
        a.extend(["--out".to_string(), out.to_string()]);
        a
    };
    let run = |a: &[String]| {
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        servoscope(&a, dir.path())
    };
    let o = run(&args("fit", "assets/koopman/m.json"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = KoopmanModel::load(&dir.path().join("assets/koopman/m.json"), None).unwrap();
    assert_eq!(m.n_lift(), 8);
    let o = run(&args("dataset", "data/sets/d.npz"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(dir.path().join("data/sets/d.npz").is_file());

    std::fs::write(dir.path().join("file"), "x").unwrap();
    let o = run(&args("fit", "file/sub/m.json"));
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot create the folder"));
    // An unusable scene still fails before any folder is made.
    let o = servoscope(
        &[
            "koopman",
            "fit",
            "free_camera_square",
            "--out",
            "new/f.json",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(!dir.path().join("new").exists());
}

#[test]
fn cli_fit_dataset_and_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let ok = |o: &std::process::Output| {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let o = servoscope(
        &[
            "koopman",
            "fit",
            "--trajectories",
            "20",
            "--snapshots",
            "20",
            "--nlift",
            "10",
            "--out",
            "m.json",
        ],
        dir.path(),
    );
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("rank") && stdout.contains("spectral radius"),
        "{stdout}"
    );
    let m = KoopmanModel::load(&dir.path().join("m.json"), None).unwrap();
    assert_eq!(m.n_lift(), 10);
    assert_eq!(m.provenance.scene, "han2024_2dof");

    let o = servoscope(
        &["koopman", "fit", "free_camera_square", "--out", "f.json"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no dynamics"));
    assert!(!dir.path().join("f.json").exists());

    let o = servoscope(
        &[
            "koopman",
            "dataset",
            "--trajectories",
            "5",
            "--snapshots",
            "4",
            "--tests",
            "3",
            "--horizon",
            "6",
            "--out",
            "d.npz",
        ],
        dir.path(),
    );
    ok(&o);
    let arrays = read_npz(&std::fs::read(dir.path().join("d.npz")).unwrap());
    let shapes: Vec<(String, Vec<usize>)> = arrays
        .iter()
        .map(|(n, s, _)| (n.clone(), s.clone()))
        .collect();
    assert_eq!(
        shapes,
        [
            ("x.npy".to_string(), vec![20, 4]),
            ("x_next.npy".to_string(), vec![20, 4]),
            ("u.npy".to_string(), vec![20, 2]),
            ("test_x0.npy".to_string(), vec![3, 4]),
            ("test_u.npy".to_string(), vec![3, 6, 2]),
            ("test_x.npy".to_string(), vec![3, 7, 4]),
            ("dt_secs.npy".to_string(), vec![1]),
        ]
    );
    // test_x starts at test_x0.
    assert_eq!(&arrays[5].2[..4], &arrays[3].2[..4]);

    let o = servoscope(
        &[
            "experiment",
            "koopman-rmsd",
            "--trajectories",
            "30",
            "--snapshots",
            "50",
            "--tests",
            "20",
            "--nlift",
            "10,20",
            "--json",
            "k.json",
            "--save",
            "k.rrd",
        ],
        dir.path(),
    );
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("0.1884") || stdout.contains("—"),
        "{stdout}"
    );
    let json: serde_json::Value = crate::cli::read_json(dir.path(), "k.json");
    let table = json["table"].as_array().unwrap();
    assert_eq!(table.len(), 3, "two N_lift and DMDc");
    for row in table {
        for key in ["n_lift", "rmsd_0_15", "rmsd_0_5", "rmsd_2_0"] {
            assert!(row[key].is_number(), "missing {key}: {row}");
        }
    }
    let rrd = servoscope::record::read_rrd(&dir.path().join("k.rrd")).unwrap();
    for p in [
        "/koopman/q0/truth",
        "/koopman/qd1/nlift_20",
        "/koopman/q1/dmdc",
    ] {
        assert!(
            rrd.entity_paths.contains(p),
            "missing {p}: {:?}",
            rrd.entity_paths
        );
    }
}

/// Regression for issue 14: the model was looked up by scene name, so a copy of
/// `han2024_2dof` under another name (with pixel noise, say) re-fitted and printed a path
/// into the source tree. The lookup is keyed on what the model depends on.
#[test]
fn the_shipped_model_is_found_by_the_arm_not_the_scene_name() {
    let text = include_str!("../scenes/han2024_2dof.toml");
    let renamed = text.replace("name = \"han2024_2dof\"", "name = \"my_noisy_copy\"");
    assert_ne!(renamed, text);
    let copy = servoscope::scene::parse(&renamed, "copy.toml", "copy").unwrap();
    assert_eq!(copy.name, "my_noisy_copy");
    let (model, note) = koopman::model_for_scene(&copy, koopman::DEFAULT_N_LIFT).unwrap();
    assert!(note.is_none(), "{note:?}");
    assert_eq!(model.provenance.scene, "han2024_2dof");
    // What the model depends on changes the key: a dynamic parameter, the period.
    let key = koopman::model_key(&copy, 66).unwrap();
    let heavier = text.replace("m2_kg = 3.880", "m2_kg = 3.9");
    let heavier = servoscope::scene::parse(&heavier, "h.toml", "h").unwrap();
    assert_ne!(koopman::model_key(&heavier, 66).unwrap(), key);
    let faster = text.replace("dt_secs = 0.01", "dt_secs = 0.02");
    let faster = servoscope::scene::parse(&faster, "f.toml", "f").unwrap();
    assert_ne!(koopman::model_key(&faster, 66).unwrap(), key);
    assert_ne!(koopman::model_key(&copy, 69).unwrap(), key);
}
