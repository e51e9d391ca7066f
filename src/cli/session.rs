//! `servoscope run` and `servoscope compare`: arguments → [`SessionSettings`].

use super::args::{NoiseArgs, OutputArgs, SinkArgs};
use super::{context, finish, Failure, DEFAULT_SCENE};
use clap::Args;
use servoscope::experiment::session::{self, Selection, SessionSettings};
use servoscope::scene;
use std::path::PathBuf;
use std::process::ExitCode;

/// `run`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Scene: a TOML file path or a bundled scene name (see `servoscope scenes`).
    #[arg(default_value = DEFAULT_SCENE)]
    pub scene: String,
    /// Controller or preset name (default: the scene's `default_controller`).
    #[arg(long, short)]
    pub controller: Option<String>,
    #[command(flatten)]
    pub common: SessionArgs,
}

impl RunArgs {
    /// `servoscope` without a subcommand.
    pub fn default_scene() -> Self {
        Self {
            scene: DEFAULT_SCENE.into(),
            controller: None,
            common: SessionArgs::default(),
        }
    }
}

/// `compare`.
#[derive(Args, Debug, Clone)]
pub struct CompareArgs {
    /// Scene: a TOML file path or a bundled scene name (see `servoscope scenes`).
    #[arg(default_value = DEFAULT_SCENE)]
    pub scene: String,
    /// Comma-separated controller or preset names (default: every preset of the scene and
    /// every controller kind that applies to its robot, except `none` and the oracle baselines).
    #[arg(long, value_delimiter = ',')]
    pub controllers: Vec<String>,
    #[command(flatten)]
    pub common: SessionArgs,
}

/// What `run` and `compare` share.
#[derive(Args, Debug, Clone, Default)]
pub struct SessionArgs {
    /// Seed of the image noise (default: the scene's `task.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Simulated duration in seconds (default: the scene's `task.duration_secs`).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Image-Jacobian estimator for every controller that takes one: analytic, kf, arkf,
    /// broyden (the run is then named `<controller>_<estimator>`).
    #[arg(long, value_name = "NAME")]
    pub estimator: Option<String>,
    #[command(flatten)]
    pub noise: NoiseArgs,
    #[command(flatten)]
    pub sinks: SinkArgs,
    #[command(flatten)]
    pub output: OutputArgs,
}

/// `run`.
pub fn run(a: &RunArgs) -> Result<ExitCode, Failure> {
    let selection = match &a.controller {
        Some(c) => Selection::Named(vec![c.clone()]),
        None => Selection::Default,
    };
    session_command(&a.scene, selection, &a.common)
}

/// `compare`.
pub fn compare(a: &CompareArgs) -> Result<ExitCode, Failure> {
    let selection = if a.controllers.is_empty() {
        Selection::Applicable
    } else {
        Selection::Named(a.controllers.clone())
    };
    session_command(&a.scene, selection, &a.common)
}

fn session_command(
    scene_arg: &str,
    selection: Selection,
    a: &SessionArgs,
) -> Result<ExitCode, Failure> {
    let scene = scene::load(scene_arg).map_err(Failure::input)?;
    let settings = SessionSettings {
        selection,
        seed: a.seed,
        duration_secs: a.duration,
        estimator: a.estimator.clone(),
    };
    a.output.check()?;
    // No sink given: a file in the current directory named after the scene and the runs.
    let mut sinks = a.sinks.options();
    if a.sinks.is_empty() {
        let names = session::run_names(&scene, &settings)?;
        let label = if names.len() == 1 {
            names[0].as_str()
        } else {
            "compare"
        };
        sinks.save = Some(PathBuf::from(format!(
            "servoscope-{}-{label}.rrd",
            scene.name
        )));
    }
    let mut outcome = session::run(
        &context(a.output.quiet, Some(&sinks), a.noise.noise()?),
        &scene,
        &settings,
    )?;
    finish(&mut outcome, &a.output)
}
