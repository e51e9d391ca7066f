//! `servoscope diagnose`: arguments → [`DiagnoseSettings`].

use super::args::{DisturbArgs, NoiseArgs, OutputArgs, SinkArgs, ThreadsArg};
use super::{context, finish, Failure, DEFAULT_SCENE};
use clap::Args;
use servoscope::experiment::diagnose::{self, DiagnoseSettings};
use servoscope::scene;
use std::path::PathBuf;
use std::process::ExitCode;

/// `diagnose`.
#[derive(Args, Debug, Clone)]
#[command(
    long_about = "Why a run fails, found by experiment: the controller runs as given and, side by side in one recording with the same seed and noise, once per substitution that applies to it — one belief replaced by the truth or one source of trouble removed:\n\n  true_jacobian       the image Jacobian it uses is the true one (its estimator still runs, unused)\n  true_depth          the assumed depth is the features' true mean depth at the start\n  true_camera         the believed intrinsics and mount are the true ones\n  no_noise            noise-free pixels\n  ideal_detector      the true projections instead of the rendered camera's detections\n  unlimited_torque    torque limits raised 1000-fold\n  unlimited_velocity  joint-speed limits raised 1000-fold\n  true_dynamics       (no controller has a model that can be swapped; listed as skipped, with why)\n\nWhen no single substitution fixes a failing run, the pairs of the three with the smallest final errors are tried. The verdict names what fixes the run (`fixed_by`), what helps (cuts the final error by ≥ 50 %), and says it in one sentence; the variants are ordinary runs named `<controller>+<substitution>`. With --seeds K, the diagnosis runs on K seeds and reports the share of failing seeds each substitution fixes.\n\nExample: servoscope diagnose han2024_2dof -c ibvs_arkf --pixel-noise 2 --seed 1"
)]
pub struct DiagnoseArgs {
    /// Scene: a TOML file path or a bundled scene name (see `servoscope scenes`).
    #[arg(default_value = DEFAULT_SCENE)]
    pub scene: String,
    /// The controller or preset to diagnose.
    #[arg(long, short)]
    pub controller: String,
    /// Seed of the image noise (default: the scene's `task.seed`); the first seed with --seeds.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Diagnose on this many seeds: --seed, --seed + 1, … (the recording holds the first).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub seeds: usize,
    /// Simulated duration in seconds (default: the scene's `task.duration_secs`).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub threads: ThreadsArg,
    #[command(flatten)]
    pub noise: NoiseArgs,
    #[command(flatten)]
    pub disturb: DisturbArgs,
    #[command(flatten)]
    pub sinks: SinkArgs,
    #[command(flatten)]
    pub output: OutputArgs,
}

/// `diagnose`.
pub fn run(a: &DiagnoseArgs) -> Result<ExitCode, Failure> {
    let disturbances = a.disturb.disturbances()?;
    let scene = scene::load(&a.scene).map_err(Failure::input)?;
    a.output.check()?;
    let settings = DiagnoseSettings {
        seed: a.seed,
        seeds: a.seeds,
        duration_secs: a.duration,
        threads: a.threads.threads,
        ..DiagnoseSettings::new(&a.controller)
    };
    // No sink given: a file in the current directory named after the scene and controller.
    let mut sinks = a.sinks.options();
    if a.sinks.is_empty() {
        sinks.save = Some(PathBuf::from(format!(
            "servoscope-{}-{}-{}.rrd",
            scene.name,
            a.controller,
            diagnose::NAME
        )));
    }
    let mut ctx = context(a.output.quiet, Some(&sinks), a.noise.noise()?);
    ctx.camera_model = a.noise.camera_model();
    ctx.disturbances = &disturbances;
    let mut outcome = diagnose::run(&ctx, &scene, &settings)?;
    finish(&mut outcome, &a.output)
}
