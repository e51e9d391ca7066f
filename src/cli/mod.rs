//! The command line: the top-level arguments, the dispatch to one module per subcommand,
//! and what every command shares — printing an outcome, writing its JSON, the exit code.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 bad input, 130 interrupted (Ctrl-C; what was
//! recorded so far is a valid file).

mod args;
mod catalog;
mod diagnose;
mod experiment;
mod koopman;
mod run_compare;
mod tp;

use clap::{Parser, Subcommand};
use servoscope::experiment::{Context, ExperimentError, Outcome};
use servoscope::record::SinkOptions;
use servoscope::report;
use std::io::IsTerminal;
use std::process::ExitCode;

/// Set by the process's one Ctrl-C handler (installed in `main`); the library's own flag,
/// so that waits inside the library (an external controller's reply) see it too.
pub use servoscope::interrupt::STOP;

/// Scene run when `servoscope` is started without a subcommand.
pub const DEFAULT_SCENE: &str = "han2024_2dof";

#[derive(Parser, Debug)]
#[command(
    name = "servoscope",
    version,
    about = "Visual debugger for uncalibrated image-based visual servoing: simulates an eye-in-hand robot with a controller and records everything to a Rerun .rrd",
    long_about = "Visual debugger for uncalibrated image-based visual servoing.\n\nA simulation thread runs an eye-in-hand robot (camera on the end effector) with the chosen controller; image-plane features, joint states, torques, the interaction matrix used against the true one, solver statistics and visibility stream to a Rerun recording (.rrd) that you open with `rerun FILE` (install: pip install rerun-sdk==0.36.3).\n\nWithout a subcommand, runs the default scene (han2024_2dof) with its default controller and saves the recording in the current directory.\n\nExit codes: 0 success, 1 runtime failure, 2 bad input, 130 interrupted (Ctrl-C: the recording so far is kept and valid). RUST_LOG filters the diagnostics on stderr (default: warn)."
)]
pub struct Args {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one controller on a scene and record it.
    Run(run_compare::RunArgs),
    /// Run several controllers on the same scene, seed and noise, side by side in one recording.
    Compare(run_compare::CompareArgs),
    /// Why a run fails: the controller as given beside variants with one belief replaced by
    /// the truth (the Jacobian, the depth, the camera, …), and a verdict naming the fix.
    Diagnose(diagnose::DiagnoseArgs),
    /// Reproduce a paper's table or figure (see `servoscope experiment --help`).
    #[command(subcommand)]
    Experiment(experiment::Experiment),
    /// Identify the arm's dynamics as a linear Koopman model, or export its training data.
    #[command(subcommand)]
    Koopman(koopman::Koopman),
    /// The tensor-product (polytopic) model of the interaction matrix (13) used by qmm_mpc.
    #[command(subcommand)]
    Tp(tp::Tp),
    /// List the bundled scenes.
    Scenes,
    /// List the controllers (and, with --scene, that scene's presets).
    Controllers(catalog::ControllersArgs),
}

/// An error with its exit code.
pub struct Failure {
    /// 1 runtime failure, 2 bad input.
    pub code: u8,
    /// What went wrong.
    pub error: anyhow::Error,
}

impl Failure {
    /// The user's mistake: exit code 2.
    pub fn input(error: impl Into<anyhow::Error>) -> Self {
        Self {
            code: 2,
            error: error.into(),
        }
    }

    /// A failure at run time: exit code 1.
    pub fn runtime(error: impl Into<anyhow::Error>) -> Self {
        Self {
            code: 1,
            error: error.into(),
        }
    }
}

impl From<ExperimentError> for Failure {
    fn from(e: ExperimentError) -> Self {
        Self {
            code: e.exit_code(),
            error: e.into(),
        }
    }
}

/// Runs the parsed command.
pub fn run(args: &Args) -> Result<ExitCode, Failure> {
    match &args.command {
        None => run_compare::run(&run_compare::RunArgs::default_scene()),
        Some(Command::Run(a)) => run_compare::run(a),
        Some(Command::Compare(a)) => run_compare::compare(a),
        Some(Command::Diagnose(a)) => diagnose::run(a),
        Some(Command::Experiment(e)) => experiment::run(e),
        Some(Command::Koopman(k)) => koopman::run(k),
        Some(Command::Tp(t)) => tp::run(t),
        Some(Command::Scenes) => catalog::scenes(),
        Some(Command::Controllers(a)) => catalog::controllers(a),
    }
}

/// Progress bars only on a terminal, and not with `--quiet`.
pub fn show_progress(quiet: bool) -> bool {
    !quiet && std::io::stderr().is_terminal()
}

/// The experiment context of a command: the process's stop flag, progress, the sinks, the
/// pixel-noise override.
pub fn context<'a>(
    quiet: bool,
    recording: Option<&'a SinkOptions>,
    pixel_noise: Option<servoscope::camera::PixelNoise>,
) -> Context<'a> {
    Context {
        stop: &STOP,
        progress: show_progress(quiet),
        recording,
        pixel_noise,
        camera_model: None,
        disturbances: &[],
    }
}

/// Writes the report into the outcome's recordings and closes them, prints the outcome
/// (notes on stderr; the report and the recordings on stdout unless quiet), writes its JSON,
/// and decides the exit code: 1 when the recording failed, 130 when interrupted, else 0.
pub fn finish(outcome: &mut dyn Outcome, output: &args::OutputArgs) -> Result<ExitCode, Failure> {
    servoscope::experiment::close_recordings(outcome);
    let meta = outcome.meta();
    for note in &meta.notes {
        eprintln!("note: {note}");
    }
    if !output.quiet {
        print!("{}", outcome.render());
        for path in &meta.recordings {
            println!("recording saved to {}", path.display());
            println!("open it with:  rerun {}", path.display());
        }
    }
    if let Some(json) = &output.json {
        report::write_json(json, &outcome.json()).map_err(Failure::runtime)?;
    }
    if let Some(e) = &meta.record_error {
        return Err(Failure::runtime(anyhow::anyhow!("recording failed: {e}")));
    }
    if meta.interrupted {
        eprintln!(
            "{}",
            interrupted_message(&meta.recordings, output.json.as_deref())
        );
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}

/// What an interrupted command kept, exactly: the results written (JSON or none) and each
/// recording file (valid, up to the interruption), or that no recording was written.
fn interrupted_message(
    recordings: &[std::path::PathBuf],
    json: Option<&std::path::Path>,
) -> String {
    let results = match json {
        Some(path) => format!(
            "the results in {} hold the runs that finished before it",
            path.display()
        ),
        None => "the results above hold the runs that finished before it".to_string(),
    };
    let kept = match recordings {
        [] => "no recording was written".to_string(),
        [one] => format!(
            "the recording {} is valid and holds everything up to it",
            one.display()
        ),
        many => format!(
            "{} recordings are valid and hold everything up to it: {}",
            many.len(),
            many.iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    format!("interrupted: {results}; {kept}")
}
