//! Argument groups shared by several subcommands, declared once and flattened
//! (`#[command(flatten)]`) into each.

use super::{Failure, DEFAULT_SCENE};
use clap::Args;
use servoscope::camera::PixelNoise;
use servoscope::experiment::shard::Shard;
use servoscope::experiment::{check_writable, ExperimentError};
use servoscope::record::SinkOptions;
use servoscope::scene::{self, disturbance, Disturbance, Scene};
use servoscope::settings::range::MAX_NOISE_PX;
use servoscope::vision::CameraModel;
use std::path::PathBuf;

/// Where the recording goes.
#[derive(Args, Debug, Clone, Default)]
pub struct SinkArgs {
    /// Save the recording to this .rrd file. `run` and `compare` save to
    /// ./servoscope-<scene>-<controller>.rrd (…-compare.rrd for several) when no sink is
    /// given; experiments record nothing without one.
    #[arg(long, value_name = "PATH")]
    pub save: Option<PathBuf>,
    /// Open the Rerun viewer (the `rerun` executable on PATH) and stream to it live.
    #[arg(long)]
    pub spawn: bool,
    /// Stream to a running viewer (default URL rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = "")]
    pub connect: Option<String>,
}

impl SinkArgs {
    /// True when no sink was asked for.
    pub fn is_empty(&self) -> bool {
        self.save.is_none() && !self.spawn && self.connect.is_none()
    }

    /// The sinks as the library takes them.
    pub fn options(&self) -> SinkOptions {
        SinkOptions {
            save: self.save.clone(),
            spawn: self.spawn,
            connect: self.connect.clone(),
        }
    }
}

/// What the command prints and writes besides the recording.
#[derive(Args, Debug, Clone, Default)]
pub struct OutputArgs {
    /// Write the results JSON here (written atomically: never a partial file).
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// No report and no progress on the terminal; errors, warnings and notes still go to
    /// stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

impl OutputArgs {
    /// Fails before any work when the JSON path cannot be written.
    pub fn check(&self) -> Result<(), ExperimentError> {
        match &self.json {
            Some(path) => check_writable(path),
            None => Ok(()),
        }
    }
}

/// One shard of a Monte Carlo experiment.
#[derive(Args, Debug, Clone)]
pub struct ShardArg {
    /// Run only shard K of N (0 ≤ K < N): the runs whose index j has j mod N = K, seeds
    /// unchanged. Needs --json, which then gets a partial document; combine every shard's
    /// with `servoscope experiment merge`. With --save, only shard 0 records.
    #[arg(long, value_name = "K/N", value_parser = Shard::parse)]
    pub shard: Option<Shard>,
}

impl ShardArg {
    /// A shard without `--json` would compute and lose its runs: refused before any run.
    pub fn check(&self, output: &OutputArgs) -> Result<(), ExperimentError> {
        if self.shard.is_some() && output.json.is_none() {
            return Err(ExperimentError::Invalid(
                "--shard needs --json PATH: the shard's partial results go there, to be merged with `servoscope experiment merge`".into(),
            ));
        }
        Ok(())
    }
}

/// The worker threads of a Monte Carlo experiment.
#[derive(Args, Debug, Clone)]
pub struct ThreadsArg {
    /// Worker threads (default: all cores); the results do not depend on it.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(usize))]
    pub threads: Option<usize>,
}

/// The seed of an experiment.
#[derive(Args, Debug, Clone)]
pub struct SeedArg {
    /// Base seed of the experiment's random numbers (pixel noise, Monte Carlo draws).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// What the camera measures in every run, replacing the scene's `camera.noise` and
/// `camera.model` without editing the file.
#[derive(Args, Debug, Clone, Default)]
pub struct NoiseArgs {
    /// Gaussian pixel noise: standard deviation σ per axis, px, in every run (replacing the
    /// scene's `camera.noise`; 0 measures exact pixels).
    #[arg(long, value_name = "SIGMA_PX", conflicts_with = "pixel_noise_uniform")]
    pub pixel_noise: Option<f64>,
    /// Uniform pixel noise in [−B, B) px per axis in every run (replacing the scene's).
    #[arg(long, value_name = "B_PX")]
    pub pixel_noise_uniform: Option<f64>,
    #[command(flatten)]
    pub camera: CameraArg,
}

/// `--camera`: the camera model of every run, replacing the scene's `camera.model`.
#[derive(Args, Debug, Clone, Default)]
pub struct CameraArg {
    /// The camera in every run (replacing the scene's `camera.model`): `points` (true
    /// projections plus the pixel noise) or `rendered` (an image drawn from the true camera,
    /// `[camera.render]`, and a dot detector on it, `[camera.detector]`, whose detections the
    /// pixel noise adds to; docs/camera.md)
    #[arg(long, value_name = "MODEL", value_parser = ["points", "rendered"])]
    pub camera: Option<String>,
}

impl CameraArg {
    /// The camera-model override; `None` when not given.
    pub fn camera_model(&self) -> Option<CameraModel> {
        self.camera.as_deref().and_then(|m| m.parse().ok())
    }
}

impl NoiseArgs {
    /// The camera-model override; `None` when not given.
    pub fn camera_model(&self) -> Option<CameraModel> {
        self.camera.camera_model()
    }

    /// The override, checked (finite, 0 ≤ value ≤ the scene limit); `None` when not given.
    pub fn noise(&self) -> Result<Option<PixelNoise>, ExperimentError> {
        let check = |flag: &str, v: f64| {
            if v.is_finite() && (0.0..=MAX_NOISE_PX).contains(&v) {
                Ok(v)
            } else {
                Err(ExperimentError::Invalid(format!(
                    "{flag} {v}: must be a number of pixels in [0, {MAX_NOISE_PX}]"
                )))
            }
        };
        Ok(match (self.pixel_noise, self.pixel_noise_uniform) {
            (Some(s), _) if check("--pixel-noise", s)? == 0.0 => Some(PixelNoise::None),
            (Some(sigma_px), _) => Some(PixelNoise::Gaussian { sigma_px }),
            (None, Some(b)) if check("--pixel-noise-uniform", b)? == 0.0 => Some(PixelNoise::None),
            (None, Some(bound_px)) => Some(PixelNoise::Uniform { bound_px }),
            (None, None) => None,
        })
    }
}

/// `--disturb SPEC`: disturbances added to every scene a command runs, without editing the
/// file (docs/disturbances.md).
#[derive(Args, Debug, Clone, Default)]
pub struct DisturbArgs {
    /// Add a scripted disturbance (repeatable): the body of one inline TOML table, as a
    /// `[[disturbances]]` table of a scene file, e.g. 'kind = "camera_bump", at_secs = 3,
    /// rotation_deg = [0, 0, 5]'. Kinds: camera_bump, zoom, target_move, payload, outliers,
    /// dropout (docs/disturbances.md). The controllers are not told.
    #[arg(long, value_name = "SPEC")]
    pub disturb: Vec<String>,
}

impl DisturbArgs {
    /// The disturbances, parsed and checked (what depends on a scene is checked when it is
    /// added to one, `Context::scene`); a bad one is the user's mistake (exit code 2).
    pub fn disturbances(&self) -> Result<Vec<Disturbance>, ExperimentError> {
        self.disturb
            .iter()
            .map(|spec| Ok(disturbance::parse_flag("--disturb", spec)?))
            .collect()
    }
}

/// The flags of a Monte Carlo experiment, in this order: `--shard`, `--threads`, `--seed`.
#[derive(Args, Debug, Clone)]
pub struct MonteCarloArgs {
    #[command(flatten)]
    pub shard: ShardArg,
    #[command(flatten)]
    pub threads: ThreadsArg,
    #[command(flatten)]
    pub seed: SeedArg,
}

/// The flags that close an experiment which records and takes the pixel-noise override, in
/// this order: the recording sinks, `--pixel-noise`/`--pixel-noise-uniform`, `--json` and
/// `--quiet`.
#[derive(Args, Debug, Clone)]
pub struct SinksNoiseOutputArgs {
    #[command(flatten)]
    pub sinks: SinkArgs,
    #[command(flatten)]
    pub noise: NoiseArgs,
    #[command(flatten)]
    pub output: OutputArgs,
}

/// The scene of an experiment on a torque-controlled arm.
#[derive(Args, Debug, Clone)]
pub struct ArmSceneArg {
    /// Scene with a torque-controlled arm (path or bundled name).
    #[arg(long, default_value = DEFAULT_SCENE)]
    pub scene: String,
}

impl ArmSceneArg {
    /// The scene, loaded; one that does not load is the user's mistake (exit code 2).
    pub fn load(&self) -> Result<Scene, Failure> {
        scene::load(&self.scene).map_err(Failure::input)
    }
}

/// The lifted dimensions of an experiment over Koopman models.
#[derive(Args, Debug, Clone)]
pub struct NliftArg {
    /// Comma-separated N_lift values (default: the paper's).
    #[arg(long, value_delimiter = ',')]
    pub nlift: Vec<usize>,
}

impl NliftArg {
    /// Replaces the settings' N_lift values with the given ones, if any.
    pub fn apply(&self, n_lifts: &mut Vec<usize>) {
        replace_if_given(n_lifts, &self.nlift);
    }
}

/// Replaces a setting's default list with a repeatable flag's values when it was given.
pub fn replace_if_given<T: Clone>(setting: &mut Vec<T>, given: &[T]) {
    if !given.is_empty() {
        *setting = given.to_vec();
    }
}
