//! `servoscope run` and `servoscope compare`: arguments → [`SessionSettings`].

use super::args::{DisturbArgs, NoiseArgs, OutputArgs, SinkArgs};
use super::{context, finish, Failure, DEFAULT_SCENE};
use clap::Args;
use servoscope::experiment::compare::{self, Selection, SessionSettings};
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
    /// The program of an external controller, started without a shell and driven over its
    /// stdin/stdout (docs/external-controllers.md): `"python3 my_controller.py"` for the
    /// run `external`, `"mine=python3 my_controller.py"` for the run `external:mine`
    /// (repeat once per external run).
    #[arg(long, value_name = "[NAME=]COMMAND")]
    pub external_cmd: Vec<String>,
    #[command(flatten)]
    pub noise: NoiseArgs,
    #[command(flatten)]
    pub disturb: DisturbArgs,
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
    let disturbances = a.disturb.disturbances()?;
    let mut scene = scene::load(scene_arg).map_err(Failure::input)?;
    let selection = with_external_runs(&mut scene, selection, &a.external_cmd)?;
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
        let names = compare::run_names(&scene, &settings)?;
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
    let mut ctx = context(a.output.quiet, Some(&sinks), a.noise.noise()?);
    ctx.camera_model = a.noise.camera_model();
    ctx.disturbances = &disturbances;
    let mut outcome = compare::run(&ctx, &scene, &settings)?;
    finish(&mut outcome, &a.output)
}

/// Adds a preset for every `--external-cmd` (`external`, or `NAME` from `NAME=COMMAND`) and
/// maps the run names `external:NAME` to it. An external run without a command, or a command
/// without its run, is an input error before anything runs.
fn with_external_runs(
    scene: &mut scene::Scene,
    selection: Selection,
    commands: &[String],
) -> Result<Selection, Failure> {
    let bad = |m: String| Failure::input(anyhow::anyhow!(m));
    let mut given: Vec<String> = Vec::new();
    for spec in commands {
        let (name, command) = match spec.split_once('=') {
            Some((n, c))
                if !n.is_empty()
                    && n.chars()
                        .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-') =>
            {
                (n.to_string(), c)
            }
            _ => ("external".to_string(), spec.as_str()),
        };
        let words = servoscope::control::split_command(command)
            .map_err(|e| bad(format!("--external-cmd `{spec}`: {e}")))?;
        if given.contains(&name) {
            return Err(bad(format!("--external-cmd: `{name}` is given twice")));
        }
        let mut table = toml::Table::new();
        table.insert("kind".into(), toml::Value::String("external".into()));
        table.insert(
            "command".into(),
            toml::Value::Array(words.into_iter().map(toml::Value::String).collect()),
        );
        scene.controller_presets.insert(name.clone(), table);
        given.push(name);
    }
    let Selection::Named(names) = selection else {
        if let Some(name) = given.first() {
            return Err(bad(format!(
                "--external-cmd for `{name}`, but no run names it: add `--controller {}` (`--controllers ...,{}` in compare)",
                run_name_of(name),
                run_name_of(name)
            )));
        }
        return Ok(selection);
    };
    let mut out = Vec::with_capacity(names.len());
    for n in names {
        match n.strip_prefix("external:") {
            Some(name) if given.iter().any(|g| g == name) => out.push(name.to_string()),
            Some(name) if scene.controller_presets.contains_key(name) => {
                out.push(name.to_string())
            }
            Some(name) => {
                return Err(bad(format!(
                    "the external run `{n}` has no command: add --external-cmd \"{name}=python3 my_controller.py\""
                )))
            }
            None => out.push(n),
        }
    }
    if let Some(unused) = given.iter().find(|g| !out.iter().any(|n| n == *g)) {
        return Err(bad(format!(
            "--external-cmd for `{unused}`, but no run names it: add `{}` to the controllers",
            run_name_of(unused)
        )));
    }
    Ok(Selection::Named(out))
}

/// The name a user writes for the external run `name`.
fn run_name_of(name: &str) -> String {
    if name == "external" {
        "external".into()
    } else {
        format!("external:{name}")
    }
}
