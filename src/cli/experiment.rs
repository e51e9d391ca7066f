//! `servoscope experiment ...`: arguments → each experiment's settings; the experiments
//! themselves are library modules ([`servoscope::experiment`]).

use super::args::{
    replace_if_given, ArmSceneArg, CameraArg, MonteCarloArgs, NliftArg, NoiseArgs, OutputArgs,
    SeedArg, ShardArg, SinkArgs, SinksNoiseOutputArgs, ThreadsArg,
};
use super::{context, finish, Failure};
use clap::{Args, Subcommand};
use servoscope::experiment::shard;
use servoscope::experiment::{
    detector, disturbance, he2022, jacobian_rmsd, koopman_rmsd, noise, table3, table4, wang,
    Context, ExperimentError, Outcome,
};
use servoscope::vision::detect::CentroidKind;
use servoscope::{koopman, scene};
use std::process::ExitCode;

#[derive(Subcommand, Debug)]
pub enum Experiment {
    /// Han 2024 Fig. 5: RMSD of the image-Jacobian estimators (analytic, kf, arkf,
    /// arkf_continuous, broyden) against the truth over Monte Carlo runs of the arm driven by
    /// random N(0, 2I) torques; paper: KF 1.3716e3, ARKF 1.1995e3. Every estimator sees the
    /// same motion and pixels in a run.
    #[command(name = jacobian_rmsd::NAME)]
    JacobianRmsd(JacobianRmsdArgs),
    /// Han 2024 Table 2: open-loop prediction RMSD of Koopman models for N_lift in
    /// {65, 66, 69, 77, 80, 86, 102} (and a state-only DMDc model) at 0.15 s, 0.5 s and 2 s,
    /// over 1000 held-out random initial conditions; printed beside the paper's values.
    #[command(name = koopman_rmsd::NAME)]
    KoopmanRmsd(KoopmanRmsdArgs),
    /// Han 2024 Table 4: kin_mpc, kin_mpc_pid, kin_mpc_nmpc, arkf_kmpc, nmpc_true_model (and
    /// our arkf_kmpc_of, kf_kmpc) on han2024_2dof side by side, beside the paper's final
    /// errors and times per step.
    #[command(name = table4::NAME)]
    Table4(Table4Args),
    /// Han 2024 Table 3: arkf_kmpc's final error over Monte Carlo runs (start perturbed by
    /// ±0.02 rad per joint; optional pixel noise) for each N_lift, beside the paper's.
    #[command(name = table3::NAME)]
    Table3(Table3Args),
    /// He 2022 Figs. 8, 10–12: vsc, vsc_im, vsc_qn, vsc_dij on he2022_task1 and he2022_task2 (time
    /// until ‖e‖ < 5 px, final error, largest camera speed, slowest step), and sweeps of
    /// vsc_im's window length l and learning rate η; the paper's statements beside ours.
    #[command(name = he2022::NAME)]
    He2022(He2022Args),
    /// Wang et al. §4: qmm_mpc (TP polytope over the uncertainty, LMIs on clarabel's PSD cone)
    /// against qmm_mpc_nominal (the paper's [14]) on wang_sim and wang_irb120_task1..3 (final
    /// error, violations, step time, oscillation = RMS error over the last second), and the
    /// TP vertex counts (paper: 5 with the uniform design vs 162 classic).
    #[command(name = wang::NAME)]
    Wang(WangArgs),
    /// Convergence against pixel noise: for every scene × controller × Gaussian σ, Monte
    /// Carlo over seeds (common random numbers); convergence rate, median and p90 of the true
    /// final error, violations, visibility losses, and each controller's breakdown σ (the
    /// largest σ with ≥ 90 % of the runs converged at it and every smaller σ).
    #[command(name = noise::NAME)]
    Noise(NoiseExperimentArgs),
    /// The rendered camera's dot detector against the truth, on static frames (256 × 256 px,
    /// f = 1600 px, dots at 0.5 m): the error's bias, RMS, 99th percentile and maximum
    /// against dot radius × blur × centroid kind; the outliers and losses near the image's
    /// border and when two dots approach; the perspective bias of a tilted disc; the bias
    /// of a still dot per sub-pixel phase. Not sharded (the default study takes seconds).
    #[command(name = detector::NAME)]
    Detector(DetectorArgs),
    /// Recovery from a disturbance the controllers are not told of (a camera bump, a zoom,
    /// a target move, a payload, outliers, a dropout): for every scene × controller ×
    /// magnitude, Monte Carlo over seeds; recovered share, median recovery time, ‖Ĵ − J‖_F
    /// RMSD over the second after it, and each ARKF controller beside its KF twin
    /// (docs/disturbances.md).
    #[command(name = disturbance::NAME)]
    Disturbance(DisturbanceExperimentArgs),
    /// Combine the partial results of every shard of one experiment (written with
    /// `--shard K/N --json PART.json`) into the results the unsharded experiment gives:
    /// the same tables and runs (the wall time is the sum of the shards'). Recordings of
    /// shards merge with `rerun rrd merge`.
    Merge(MergeArgs),
}

#[derive(Args, Debug, Clone)]
pub struct MergeArgs {
    /// The shards' partial documents, one per shard, in any order.
    #[arg(required = true, value_name = "PART.json")]
    parts: Vec<std::path::PathBuf>,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct NoiseExperimentArgs {
    /// Scenes (repeatable; default: han2024_2dof, he2022_task1, he2022_task2).
    #[arg(long, value_name = "NAME")]
    scene: Vec<String>,
    /// Comma-separated Gaussian σ per axis, px.
    #[arg(long, value_delimiter = ',', default_value = "0,0.1,0.25,0.5,1,2")]
    sigmas: Vec<f64>,
    /// Seeds per scene, controller and σ (seed index i is the same noise for every
    /// controller and σ).
    #[arg(long, default_value_t = 5)]
    seeds: usize,
    /// Comma-separated controllers or presets (default: ibvs, ibvs_kf, ibvs_arkf,
    /// ibvs_broyden, kf_kmpc, arkf_kmpc, kin_mpc, kin_mpc_pid, vsc, vsc_qn, vsc_dij — those
    /// each scene has).
    #[arg(long, value_delimiter = ',')]
    controllers: Vec<String>,
    /// Simulated seconds per run (default: each scene's `task.duration_secs`).
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Also run every controller with an online estimator with each noise-aware technique
    /// switched off in turn (`<name>-no_<technique>`) and as printed (`<name>-printed`).
    #[arg(long)]
    ablation: bool,
    /// With `rendered`, σ adds to the detector's centroids (σ 0: the detector's own error).
    #[command(flatten)]
    camera: CameraArg,
    #[command(flatten)]
    shard: ShardArg,
    /// Base seed: seed index i uses base + i.
    #[command(flatten)]
    seed: SeedArg,
    /// The recordings: after the Monte Carlo, the base seed at every σ side by side, one
    /// recording per scene and controller; `--save X.rrd` writes `X-<scene>-<controller>.rrd`.
    #[command(flatten)]
    sinks: SinkArgs,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct DisturbanceExperimentArgs {
    /// Scenes (repeatable; default: han2024_2dof, he2022_task1, he2022_task2).
    #[arg(long, value_name = "NAME")]
    scene: Vec<String>,
    /// Comma-separated controllers or presets (default: ibvs, ibvs_kf, ibvs_arkf,
    /// ibvs_broyden, kf_kmpc, arkf_kmpc, vsc, vsc_qn, vsc_dij — those each scene has).
    #[arg(long, value_delimiter = ',')]
    controllers: Vec<String>,
    /// The kind: camera_bump (m = degrees of tilt about the camera's x axis), zoom (m = %
    /// of focal length), target_move (m = mm along world x), payload (m = kg), outliers
    /// (m = px, on 5 % of the measurements for 1 s), dropout (m = seconds without feature 0).
    #[arg(long, default_value = "camera_bump", value_parser = ["camera_bump", "zoom", "target_move", "payload", "outliers", "dropout"])]
    kind: String,
    /// Comma-separated magnitudes, in the kind's unit (default: camera_bump 1,2,5,10; zoom
    /// 1,2,5,10; target_move 5,10,20,50; payload 0.5,1,2,5; outliers 5,10,20,50; dropout
    /// 0.1,0.5,1,2).
    #[arg(long, value_delimiter = ',')]
    magnitudes: Vec<f64>,
    /// When the disturbance happens, s.
    #[arg(long = "at", value_name = "SECS", default_value_t = 3.0)]
    at_secs: f64,
    /// Seeds per scene, controller and magnitude (seed index i is the same pixel noise for
    /// every controller and magnitude).
    #[arg(long, default_value_t = 5)]
    seeds: usize,
    /// Simulated seconds per run (default: each scene's `task.duration_secs`).
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    #[command(flatten)]
    threads: ThreadsArg,
    #[command(flatten)]
    shard: ShardArg,
    /// Base seed: seed index i uses base + i.
    #[command(flatten)]
    seed: SeedArg,
    /// The recordings: after the Monte Carlo, the base seed at every magnitude side by
    /// side, one recording per scene and controller; `--save X.rrd` writes
    /// `X-<scene>-<controller>.rrd`.
    #[command(flatten)]
    closing: SinksNoiseOutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct JacobianRmsdArgs {
    #[command(flatten)]
    scene: ArmSceneArg,
    /// Monte Carlo runs.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Length of each run, seconds.
    #[arg(long, default_value_t = 6.0)]
    duration: f64,
    /// Pose unit of the Kalman filters, metres (and radians): P0 = 10, Q = 0.1, R = 0.1 are
    /// in (px per unit)². 0.001 = mm and mrad; 1 = SI.
    #[arg(long, default_value_t = 1e-3, value_name = "METRES")]
    pose_unit: f64,
    /// Run r uses a seed derived from the base seed and r.
    #[command(flatten)]
    monte_carlo: MonteCarloArgs,
    /// The recording: run 0 with every estimator as its own run (Jacobian estimate, truth,
    /// error, estimator internals); the results JSON: rows per estimator, every run in
    /// `details`.
    #[command(flatten)]
    closing: SinksNoiseOutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct KoopmanRmsdArgs {
    #[command(flatten)]
    scene: ArmSceneArg,
    /// Training trajectories.
    #[arg(long, default_value_t = 1000)]
    trajectories: usize,
    /// Snapshot pairs per trajectory.
    #[arg(long, default_value_t = 100)]
    snapshots: usize,
    /// Held-out test trajectories.
    #[arg(long, default_value_t = 1000)]
    tests: usize,
    #[command(flatten)]
    nlift: NliftArg,
    #[command(flatten)]
    threads: ThreadsArg,
    /// Shards split the test trajectories; every shard generates the data and fits.
    #[command(flatten)]
    shard: ShardArg,
    /// Seed of the data and the RBF centres.
    #[command(flatten)]
    seed: SeedArg,
    /// The recording: a Fig. 3-style comparison (true vs predicted q, q̇ of one test
    /// trajectory over 2 s, every model).
    #[command(flatten)]
    sinks: SinkArgs,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct Table4Args {
    /// Seed of the pixel noise.
    #[command(flatten)]
    seed: SeedArg,
    /// Simulated seconds per run (default: the scene's 6 s).
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// The recording: every controller side by side.
    #[command(flatten)]
    closing: SinksNoiseOutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct Table3Args {
    /// Runs per N_lift.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    #[command(flatten)]
    nlift: NliftArg,
    /// Run length, seconds (default: the scene's 6 s).
    #[arg(long)]
    duration: Option<f64>,
    /// Run r of N_lift n uses a seed derived from the base seed, n and r.
    #[command(flatten)]
    monte_carlo: MonteCarloArgs,
    #[command(flatten)]
    noise: NoiseArgs,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct He2022Args {
    /// A vsc_im sweep: `l=2,6,8,10,14` (window length) or `eta=0.01,0.015,0.02,0.03`
    /// (learning rate). Repeat for both.
    #[arg(long, value_name = "KEY=V1,V2,...")]
    sweep: Vec<String>,
    /// Simulated seconds per run (default: each task's `task.duration_secs`).
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// Seed of the pixel noise.
    #[command(flatten)]
    seed: SeedArg,
    #[command(flatten)]
    shard: ShardArg,
    /// The recordings: one per task, every run side by side; `--save X.rrd` writes
    /// `X-task1.rrd` and `X-task2.rrd`.
    #[command(flatten)]
    closing: SinksNoiseOutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct WangArgs {
    /// Only these scenes (repeatable; default: wang_sim and the three IRB120 tasks).
    #[arg(long, value_name = "NAME")]
    scene: Vec<String>,
    /// Simulated seconds per run (default: each scene's `task.duration_secs`).
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// Seed of the pixel noise.
    #[command(flatten)]
    seed: SeedArg,
    /// The recordings: one per scene, both runs side by side; `--save X.rrd` writes
    /// `X-<scene>.rrd`.
    #[command(flatten)]
    closing: SinksNoiseOutputArgs,
}

#[derive(Args, Debug, Clone)]
pub struct DetectorArgs {
    /// Measured frames per case (a trial measures 4 after its lead-in).
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Accuracy sweep: comma-separated dot radii, px.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    radii: Option<Vec<f64>>,
    /// Accuracy sweep: comma-separated blur σ, px.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    blurs: Option<Vec<f64>>,
    /// Accuracy sweep: comma-separated centroid kinds.
    #[arg(long, value_delimiter = ',', value_parser = ["grey_weighted", "binary"])]
    centroids: Option<Vec<String>>,
    /// Border sweep: comma-separated distances of the dot's centre from the edge, radii.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    border: Option<Vec<f64>>,
    /// Approach sweep: comma-separated separations of the two dots' centres, radii.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    separations: Option<Vec<f64>>,
    /// Tilt sweep: comma-separated tilts of the disc's plane, degrees.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    tilts: Option<Vec<f64>>,
    /// Phase sweep: comma-separated sub-pixel phases of a still dot's centre along u, px.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    phases: Option<Vec<f64>>,
    /// Only these sweeps (comma-separated; default all).
    #[arg(long, value_delimiter = ',', value_parser = ["accuracy", "border", "approach", "tilt", "phase"])]
    sweeps: Option<Vec<String>>,
    /// Dot radius of the border, approach, tilt and phase sweeps, px.
    #[arg(long, default_value_t = 13.0)]
    radius_px: f64,
    #[command(flatten)]
    threads: ThreadsArg,
    /// Seed of the positions, clicks and read noise.
    #[command(flatten)]
    seed: SeedArg,
    #[command(flatten)]
    output: OutputArgs,
}

/// Runs an experiment subcommand.
pub fn run(e: &Experiment) -> Result<ExitCode, Failure> {
    match e {
        Experiment::JacobianRmsd(a) => a.run(),
        Experiment::KoopmanRmsd(a) => a.run(),
        Experiment::Table4(a) => a.run(),
        Experiment::Table3(a) => a.run(),
        Experiment::He2022(a) => a.run(),
        Experiment::Noise(a) => a.run(),
        Experiment::Detector(a) => a.run(),
        Experiment::Disturbance(a) => a.run(),
        Experiment::Merge(a) => merge(a),
        Experiment::Wang(a) => a.run(),
    }
}

impl JacobianRmsdArgs {
    /// `experiment jacobian-rmsd`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let scene = self.scene.load()?;
        let mc = &self.monte_carlo;
        let settings = jacobian_rmsd::JacobianRmsdSettings {
            runs: self.runs,
            seed: mc.seed.seed,
            duration_secs: self.duration,
            pose_unit_m: self.pose_unit,
            threads: mc.threads.threads,
            shard: mc.shard.shard,
            ..Default::default()
        };
        Common::closing(&self.closing)
            .shard(&mc.shard)
            .launch(|ctx| jacobian_rmsd::run(ctx, &scene, &settings))
    }
}

impl KoopmanRmsdArgs {
    /// `experiment koopman-rmsd`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let scene = self.scene.load()?;
        let mut settings = koopman_rmsd::KoopmanRmsdSettings {
            data: koopman::DataSettings {
                trajectories: self.trajectories,
                snapshots: self.snapshots,
                seed: self.seed.seed,
                threads: self.threads.threads,
                ..Default::default()
            },
            tests: self.tests,
            shard: self.shard.shard,
            ..Default::default()
        };
        self.nlift.apply(&mut settings.n_lifts);
        Common::new(&self.output)
            .shard(&self.shard)
            .sinks(&self.sinks)
            .launch(|ctx| koopman_rmsd::run(ctx, &scene, &settings))
    }
}

impl Table4Args {
    /// `experiment table4`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let settings = table4::Table4Settings {
            seed: self.seed.seed,
            duration_secs: self.duration,
        };
        Common::closing(&self.closing).launch(|ctx| table4::run(ctx, &settings))
    }
}

impl Table3Args {
    /// `experiment table3` (on han2024_2dof): the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let scene = scene::load("han2024_2dof").map_err(Failure::input)?;
        let mc = &self.monte_carlo;
        let mut settings = table3::Table3Settings {
            runs: self.runs,
            seed: mc.seed.seed,
            duration_secs: self.duration,
            threads: mc.threads.threads,
            shard: mc.shard.shard,
            ..Default::default()
        };
        self.nlift.apply(&mut settings.n_lifts);
        Common::new(&self.output)
            .shard(&mc.shard)
            .noise(&self.noise)
            .launch(|ctx| table3::run(ctx, &scene, &settings))
    }
}

impl He2022Args {
    /// `experiment he2022`: the sweeps and settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let sweeps = self
            .sweep
            .iter()
            .map(|s| he2022::Sweep::parse(s))
            .collect::<Result<_, _>>()
            .map_err(|m| ExperimentError::Invalid(format!("--sweep {m}")))?;
        let settings = he2022::He2022Settings {
            sweeps,
            seed: self.seed.seed,
            duration_secs: self.duration,
            shard: self.shard.shard,
            ..Default::default()
        };
        Common::closing(&self.closing)
            .shard(&self.shard)
            .launch(|ctx| he2022::run(ctx, &settings))
    }
}

impl DisturbanceExperimentArgs {
    /// `experiment disturbance`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let mut settings = disturbance::DisturbanceSettings {
            kind: self.kind.clone(),
            magnitudes: (!self.magnitudes.is_empty()).then(|| self.magnitudes.clone()),
            at_secs: self.at_secs,
            seeds: self.seeds,
            seed: self.seed.seed,
            duration_secs: self.duration,
            threads: self.threads.threads,
            controllers: (!self.controllers.is_empty()).then(|| self.controllers.clone()),
            shard: self.shard.shard,
            ..Default::default()
        };
        replace_if_given(&mut settings.scenes, &self.scene);
        Common::closing(&self.closing)
            .shard(&self.shard)
            .launch(|ctx| disturbance::run(ctx, &settings))
    }
}

impl NoiseExperimentArgs {
    /// `experiment noise`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let mut settings = noise::NoiseSettings {
            sigmas_px: self.sigmas.clone(),
            seeds: self.seeds,
            seed: self.seed.seed,
            duration_secs: self.duration,
            threads: self.threads,
            ablation: self.ablation,
            controllers: (!self.controllers.is_empty()).then(|| self.controllers.clone()),
            shard: self.shard.shard,
            ..Default::default()
        };
        replace_if_given(&mut settings.scenes, &self.scene);
        Common::new(&self.output)
            .shard(&self.shard)
            .sinks(&self.sinks)
            .camera(&self.camera)
            .launch(|ctx| noise::run(ctx, &settings))
    }
}

impl WangArgs {
    /// `experiment wang`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let mut settings = wang::WangSettings {
            duration_secs: self.duration,
            seed: self.seed.seed,
            ..Default::default()
        };
        replace_if_given(&mut settings.scenes, &self.scene);
        Common::closing(&self.closing).launch(|ctx| wang::run(ctx, &settings))
    }
}

impl DetectorArgs {
    /// `experiment detector`: the settings from the arguments, then the run.
    fn run(&self) -> Result<ExitCode, Failure> {
        let mut s = detector::DetectorStudySettings {
            frames: self.frames,
            dot_radius_px: self.radius_px,
            seed: self.seed.seed,
            threads: self.threads.threads,
            ..Default::default()
        };
        let lists = [
            (&mut s.radii_px, &self.radii),
            (&mut s.blurs_px, &self.blurs),
            (&mut s.border_radii, &self.border),
            (&mut s.separations_radii, &self.separations),
            (&mut s.tilts_deg, &self.tilts),
            (&mut s.phases_px, &self.phases),
        ];
        for (setting, given) in lists {
            if let Some(given) = given {
                *setting = given.clone();
            }
        }
        if let Some(kinds) = &self.centroids {
            s.centroids = kinds
                .iter()
                .map(|k| match k.as_str() {
                    "binary" => CentroidKind::Binary,
                    _ => CentroidKind::GreyWeighted,
                })
                .collect();
        }
        if let Some(sweeps) = &self.sweeps {
            let off = |name: &str| !sweeps.iter().any(|s| s == name);
            if off("accuracy") {
                s.radii_px.clear();
            }
            if off("border") {
                s.border_radii.clear();
            }
            if off("approach") {
                s.separations_radii.clear();
            }
            if off("tilt") {
                s.tilts_deg.clear();
            }
            if off("phase") {
                s.phases_px.clear();
            }
        }
        Common::new(&self.output).launch(|ctx| detector::run(ctx, &s))
    }
}

/// The flags an experiment shares with others (each but `--json`/`--quiet` optional), checked
/// and turned into the experiment's [`Context`] in one place.
struct Common<'a> {
    output: &'a OutputArgs,
    shard: Option<&'a ShardArg>,
    sinks: Option<&'a SinkArgs>,
    noise: Option<&'a NoiseArgs>,
    camera: Option<&'a CameraArg>,
}

impl<'a> Common<'a> {
    /// The recording sinks, the pixel-noise override, `--json` and `--quiet`.
    fn closing(closing: &'a SinksNoiseOutputArgs) -> Self {
        Self::new(&closing.output)
            .sinks(&closing.sinks)
            .noise(&closing.noise)
    }

    /// Only `--json` and `--quiet`.
    fn new(output: &'a OutputArgs) -> Self {
        Self {
            output,
            shard: None,
            sinks: None,
            noise: None,
            camera: None,
        }
    }

    /// With `--shard K/N`.
    fn shard(self, shard: &'a ShardArg) -> Self {
        Self {
            shard: Some(shard),
            ..self
        }
    }

    /// With the recording sinks (`--save`, `--spawn`, `--connect`).
    fn sinks(self, sinks: &'a SinkArgs) -> Self {
        Self {
            sinks: Some(sinks),
            ..self
        }
    }

    /// With the pixel-noise override (`--pixel-noise`, `--pixel-noise-uniform`).
    fn noise(self, noise: &'a NoiseArgs) -> Self {
        Self {
            noise: Some(noise),
            camera: Some(&noise.camera),
            ..self
        }
    }

    /// With the camera-model override (`--camera`) alone.
    fn camera(self, camera: &'a CameraArg) -> Self {
        Self {
            camera: Some(camera),
            ..self
        }
    }

    /// Checks the flags before any work (a shard needs `--json`, the JSON path is writable,
    /// the pixel noise is in range), runs the experiment in their context and finishes it.
    fn launch<O: Outcome>(
        self,
        run: impl FnOnce(&Context) -> Result<O, ExperimentError>,
    ) -> Result<ExitCode, Failure> {
        if let Some(shard) = self.shard {
            shard.check(self.output)?;
        }
        self.output.check()?;
        let sinks = self.sinks.map(SinkArgs::options);
        let pixel_noise = match self.noise {
            Some(noise) => noise.noise()?,
            None => None,
        };
        let mut ctx = context(self.output.quiet, sinks.as_ref(), pixel_noise);
        ctx.camera_model = self.camera.and_then(CameraArg::camera_model);
        finish(&mut run(&ctx)?, self.output)
    }
}

/// `experiment merge`: reads every shard's partial document, checks they are shards of one
/// experiment and merges them with that experiment's `merge`.
fn merge(a: &MergeArgs) -> Result<ExitCode, Failure> {
    a.output.check()?;
    let mut parts = Vec::new();
    for path in &a.parts {
        parts.push((path.clone(), shard::read_document(path)?));
    }
    let (first_path, first) = &parts[0];
    let experiment = shard::experiment_of(first_path, first)?;
    for (path, doc) in &parts[1..] {
        let other = shard::experiment_of(path, doc)?;
        if other != experiment {
            return Err(ExperimentError::Invalid(format!(
                "{} is a `{experiment}` shard, {} a `{other}` shard: merge one experiment at a time",
                first_path.display(),
                path.display()
            ))
            .into());
        }
    }
    match experiment.as_str() {
        noise::NAME => finish(&mut noise::merge(&parts)?, &a.output),
        disturbance::NAME => finish(&mut disturbance::merge(&parts)?, &a.output),
        table3::NAME => finish(&mut table3::merge(&parts)?, &a.output),
        jacobian_rmsd::NAME => finish(&mut jacobian_rmsd::merge(&parts)?, &a.output),
        he2022::NAME => finish(&mut he2022::merge(&parts)?, &a.output),
        koopman_rmsd::NAME => finish(&mut koopman_rmsd::merge(&parts)?, &a.output),
        other => Err(ExperimentError::Invalid(format!(
            "{}: `{other}` shards cannot be merged by this servoscope (it merges: {}, {}, {}, {}, {}, {})",
            first_path.display(),
            noise::NAME,
            disturbance::NAME,
            table3::NAME,
            jacobian_rmsd::NAME,
            he2022::NAME,
            koopman_rmsd::NAME
        ))
        .into()),
    }
}
