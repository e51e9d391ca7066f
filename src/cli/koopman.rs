//! `servoscope koopman fit` and `servoscope koopman dataset`: arguments → the Koopman
//! module's data settings; the identification and the export are library calls.

use super::{show_progress, Failure, DEFAULT_SCENE, STOP};
use clap::{Args, Subcommand};
use servoscope::experiment::{check_writable, Context};
use servoscope::{koopman, scene};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::Ordering;

#[derive(Subcommand, Debug)]
pub enum Koopman {
    /// Generate Algorithm 2's data on the scene's arm, fit an N_lift model (EDMD with
    /// thin-plate splines) and write it with its provenance.
    Fit(KoopmanFitArgs),
    /// Export the training pairs and held-out test trajectories as a NumPy .npz.
    Dataset(KoopmanDatasetArgs),
}

#[derive(Args, Debug, Clone)]
pub struct KoopmanDataArgs {
    /// Scene with a torque-controlled arm (path or bundled name).
    #[arg(default_value = DEFAULT_SCENE)]
    scene: String,
    /// Training trajectories.
    #[arg(long, default_value_t = 1000)]
    trajectories: usize,
    /// Snapshot pairs per trajectory.
    #[arg(long, default_value_t = 100)]
    snapshots: usize,
    /// Seed of the data (initial states, torques) and of the RBF centres.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// No report and no progress on the terminal; errors and warnings still go to stderr.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Args, Debug, Clone)]
pub struct KoopmanFitArgs {
    #[command(flatten)]
    data: KoopmanDataArgs,
    /// N_lift: observables in all, the 2n state components included.
    #[arg(long, default_value_t = 66)]
    nlift: usize,
    /// Write the model (JSON) here; missing parent folders are created.
    #[arg(long, value_name = "PATH")]
    out: PathBuf,
}

#[derive(Args, Debug, Clone)]
pub struct KoopmanDatasetArgs {
    #[command(flatten)]
    data: KoopmanDataArgs,
    /// Held-out test trajectories.
    #[arg(long, default_value_t = 1000)]
    tests: usize,
    /// Steps of each test trajectory.
    #[arg(long, default_value_t = 200)]
    horizon: usize,
    /// Write the .npz here; missing parent folders are created.
    #[arg(long, value_name = "PATH")]
    out: PathBuf,
}

/// Runs a `koopman` subcommand.
pub fn run(k: &Koopman) -> Result<ExitCode, Failure> {
    match k {
        Koopman::Fit(a) => fit(a),
        Koopman::Dataset(a) => dataset(a),
    }
}

fn data_settings(a: &KoopmanDataArgs) -> Result<koopman::DataSettings, Failure> {
    let s = koopman::DataSettings {
        trajectories: a.trajectories,
        snapshots: a.snapshots,
        seed: a.seed,
        ..Default::default()
    };
    s.validate()
        .map_err(|e| Failure::input(anyhow::anyhow!("{e}")))?;
    Ok(s)
}

/// Checks `--out` before the work: writable where its folder exists, and no existing
/// folder in its place (a missing folder is created by `create_parent` once there is
/// something to write).
fn check_out(path: &Path) -> Result<(), Failure> {
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(dir) if !dir.exists() => Ok(()),
        _ => Ok(check_writable(path)?),
    }
}

/// Creates the missing parent folders of `--out`.
fn create_parent(path: &Path) -> Result<(), Failure> {
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(dir) if !dir.is_dir() => std::fs::create_dir_all(dir).map_err(|e| {
            Failure::input(anyhow::anyhow!(
                "cannot write {}: cannot create the folder {}: {e}",
                path.display(),
                dir.display()
            ))
        }),
        _ => Ok(()),
    }
}

/// Exit 130 without writing anything: the output files are never partial.
fn interrupted() -> Result<ExitCode, Failure> {
    eprintln!("interrupted: nothing written");
    Ok(ExitCode::from(130))
}

fn fit(a: &KoopmanFitArgs) -> Result<ExitCode, Failure> {
    let scene = scene::load(&a.data.scene).map_err(Failure::input)?;
    let settings = data_settings(&a.data)?;
    check_out(&a.out)?;
    let ctx = Context {
        stop: &STOP,
        progress: show_progress(a.data.quiet),
        recording: None,
        pixel_noise: None,
        camera_model: None,
        disturbances: &[],
    };
    let bar = ctx.progress_bar(settings.trajectories as u64, "trajectories");
    let started = std::time::Instant::now();
    let model = koopman::identify_until(
        &scene,
        a.nlift,
        &settings,
        &koopman::FitSettings::default(),
        bar.as_ref(),
        Some(&STOP),
    )
    .map_err(Failure::input)?;
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let Some(model) = model else {
        return interrupted();
    };
    if STOP.load(Ordering::SeqCst) {
        return interrupted();
    }
    create_parent(&a.out)?;
    model.save(&a.out).map_err(Failure::runtime)?;
    let f = &model.provenance.fit;
    if !a.data.quiet {
        println!(
            "Koopman model of {} with N_lift = {} from {} × {} pairs (seed {}) in {:.2} s",
            scene.name,
            a.nlift,
            settings.trajectories,
            settings.snapshots,
            settings.seed,
            started.elapsed().as_secs_f64()
        );
        println!(
            "fit: rank {} of {} (tolerance {:.0e}, condition {:.3e}), state residual RMS {:.4e} ({:.3e} relative), spectral radius of A {:.5}",
            f.rank,
            f.regressors,
            f.rank_tolerance,
            f.condition_number,
            f.residual_rms_state,
            f.residual_relative_state,
            f.spectral_radius
        );
        println!("model written to {}", a.out.display());
    }
    if f.spectral_radius > 1.0 {
        eprintln!(
            "warning: A has spectral radius {:.5} > 1: the model is unstable and open-loop predictions grow over long horizons",
            f.spectral_radius
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn dataset(a: &KoopmanDatasetArgs) -> Result<ExitCode, Failure> {
    let scene = scene::load(&a.data.scene).map_err(Failure::input)?;
    let settings = data_settings(&a.data)?;
    if a.tests == 0 || a.horizon == 0 {
        return Err(Failure::input(anyhow::anyhow!(
            "--tests and --horizon must be ≥ 1"
        )));
    }
    check_out(&a.out)?;
    let stepper = koopman::Stepper::new(
        scene.robot.as_ref(),
        scene.task.dt_secs,
        scene.task.substeps,
    )
    .map_err(|e| Failure::input(anyhow::anyhow!("scene `{}`: {e}", scene.name)))?;
    let ctx = Context {
        stop: &STOP,
        progress: show_progress(a.data.quiet),
        recording: None,
        pixel_noise: None,
        camera_model: None,
        disturbances: &[],
    };
    let bar = ctx.progress_bar((settings.trajectories + a.tests) as u64, "trajectories");
    let data = koopman::generate_until(&stepper, &settings, bar.as_ref(), Some(&STOP));
    let tests = koopman::test_set_until(
        &stepper,
        &settings,
        a.tests,
        a.horizon,
        bar.as_ref(),
        Some(&STOP),
    );
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let (Some(data), Some(tests)) = (data, tests) else {
        return interrupted();
    };
    let (n, m, p) = (data.state_dim, data.input_dim, data.len());
    let arr = |name: &str, shape: Vec<usize>, data: Vec<f64>| koopman::NpzArray {
        name: name.to_string(),
        shape,
        data,
    };
    let arrays = vec![
        arr("x", vec![p, n], data.x),
        arr("x_next", vec![p, n], data.x_next),
        arr("u", vec![p, m], data.u),
        arr("test_x0", vec![a.tests, n], tests.x0),
        arr("test_u", vec![a.tests, a.horizon, m], tests.u),
        arr("test_x", vec![a.tests, a.horizon + 1, n], tests.x),
        arr("dt_secs", vec![1], vec![scene.task.dt_secs]),
    ];
    create_parent(&a.out)?;
    koopman::write_npz(&a.out, &arrays)
        .map_err(|e| Failure::runtime(anyhow::anyhow!("cannot write {}: {e}", a.out.display())))?;
    if !a.data.quiet {
        println!(
            "{}: {p} training pairs (x, x_next [{p},{n}], u [{p},{m}]) and {} test trajectories of {} steps written to {}",
            scene.name,
            a.tests,
            a.horizon,
            a.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
