//! `experiment noise` — how much pixel noise each controller survives. For every scene ×
//! controller × Gaussian σ, Monte Carlo over seeds with common random numbers (seed index i
//! is the same noise stream for every controller and σ of a scene); the table gives the
//! convergence rate, the median and 90th percentile of the true final error, the runs with
//! constraint violations and the visibility losses, and each controller's breakdown σ: the
//! largest σ up to which (every σ at or below it) at least 90 % of the runs converge.
//!
//! With a recording (`--save X.rrd`), the base seed of every σ is run first, recorded side
//! by side (so that an interrupted study keeps the recordings made so far, each valid), one recording per scene and controller (`X-<scene>-<controller>.rrd`, runs named
//! `<controller>_σ<σ>`): the same trajectory at each noise level, to see where it breaks.
//!
//! The controllers default to the estimator-driven ones of the three papers plus the
//! analytic baselines (`ibvs`, `vsc`), each where the scene has it (a preset or a kind that
//! applies to its robot); runs go in parallel on all cores and do not depend on the number
//! of threads.

use super::shard::{self, Partial, Shard};
use super::{quantile, Context, ExperimentError, Meta, Outcome};
use crate::camera::PixelNoise;
use crate::control;
use crate::math::Real;
use crate::report::{self, summarize, Column, Results, RunSummary};
use crate::scene::Scene;
use crate::sim::{self, RunIo, RunSpec};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The experiment's name: its subcommand, and `experiment` in its results and partial documents.
pub const NAME: &str = "noise";

/// The controllers tried on every scene by default (those the scene has).
pub const DEFAULT_CONTROLLERS: &[&str] = &[
    "ibvs",
    "ibvs_kf",
    "ibvs_arkf",
    "ibvs_broyden",
    "kf_kmpc",
    "arkf_kmpc",
    "kin_mpc",
    "kin_mpc_pid",
    "vsc",
    "vsc_qn",
    "vsc_dij",
];

/// The share of converged runs that defines the breakdown σ.
pub const BREAKDOWN_CONVERGED: Real = 0.9;

/// Settings of the experiment. What identifies the experiment serialises into a shard's
/// partial document (the threads and the shard do not: they do not change the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseSettings {
    /// Scenes (paths or bundled names). Default han2024_2dof, he2022_task1, he2022_task2.
    pub scenes: Vec<String>,
    /// Controllers or presets; `None`: [`DEFAULT_CONTROLLERS`] that each scene has.
    pub controllers: Option<Vec<String>>,
    /// Gaussian σ per axis, px. Default 0, 0.1, 0.25, 0.5, 1, 2.
    pub sigmas_px: Vec<Real>,
    /// Seeds per scene, controller and σ. Default 5.
    pub seeds: usize,
    /// Base seed: seed index i uses base + i. Default 1.
    pub seed: u64,
    /// Run length, seconds. Default: each scene's.
    pub duration_secs: Option<Real>,
    /// Worker threads. Default: the available cores.
    #[serde(skip)]
    pub threads: Option<usize>,
    /// Also run, for every controller with an online estimator, one variant per noise-aware
    /// technique switched off (`<name>-no_<technique>`) and the estimator as printed
    /// (`<name>-printed`). Default false.
    pub ablation: bool,
    /// Run only this shard's runs and produce a partial document ([`super::shard`]);
    /// `None`: every run. Default `None`. With a recording, only shard 0 records.
    #[serde(skip)]
    pub shard: Option<Shard>,
}

impl Default for NoiseSettings {
    fn default() -> Self {
        Self {
            scenes: vec![
                "han2024_2dof".into(),
                "he2022_task1".into(),
                "he2022_task2".into(),
            ],
            controllers: None,
            sigmas_px: vec![0.0, 0.1, 0.25, 0.5, 1.0, 2.0],
            seeds: 5,
            seed: 1,
            duration_secs: None,
            threads: None,
            ablation: false,
            shard: None,
        }
    }
}

/// One row per scene, controller and σ.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NoiseRow {
    /// Scene name.
    pub scene: String,
    /// Controller or preset.
    pub controller: String,
    /// Gaussian σ per axis, px.
    pub sigma_px: Real,
    /// Runs (seeds).
    pub runs: usize,
    /// Share of runs within the scene's tolerance at the end.
    pub converged_fraction: Real,
    /// Median true final error, px.
    pub final_error_px_median: Real,
    /// 90th percentile of the true final error, px.
    pub final_error_px_p90: Real,
    /// Median settle time of the converged runs, s (`None` when none converged).
    pub settle_time_secs_median: Option<Real>,
    /// Runs with at least one constraint violation.
    pub runs_with_violations: usize,
    /// Visibility losses over all runs.
    pub visibility_losses: u32,
}

/// The breakdown σ of a controller on a scene.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Breakdown {
    /// Scene name.
    pub scene: String,
    /// Controller or preset.
    pub controller: String,
    /// Largest σ (px) such that at every σ up to it ≥ 90 % of the runs converge; `None`
    /// when even the smallest σ tried fails.
    pub breakdown_sigma_px: Option<Real>,
}

/// One Monte Carlo run, for the JSON details.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NoiseRun {
    /// Scene name.
    pub scene: String,
    /// Controller or preset.
    pub controller: String,
    /// σ, px.
    pub sigma_px: Real,
    /// Seed of the noise stream.
    pub seed: u64,
    /// True final error, px.
    pub final_error_px: Real,
    /// Converged.
    pub converged: bool,
}

/// What one run contributes to the tables (a shard's partial document holds one per run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseJob {
    /// True final error, px.
    pub final_error_px: Real,
    /// Within the scene's tolerance at the end.
    pub converged: bool,
    /// Settle time, s (`None`: did not settle).
    pub settle_time_secs: Option<Real>,
    /// At least one constraint violation.
    pub violated: bool,
    /// Visibility losses.
    pub visibility_losses: u32,
}

impl NoiseJob {
    fn of(s: &RunSummary) -> Self {
        Self {
            final_error_px: s.final_error_px,
            converged: s.converged,
            settle_time_secs: s.settle_time_secs,
            violated: s.constraint_violations > 0,
            visibility_losses: s.visibility_losses,
        }
    }
}

/// The run list's identity: the settings and the scenes and controllers they resolved to
/// (run `j` is scene × controller × σ × seed index in this order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoisePlan {
    /// The settings.
    pub settings: NoiseSettings,
    /// Scene names with their controllers' names.
    pub scenes: Vec<(String, Vec<String>)>,
}

/// The experiment's result.
#[derive(Debug)]
pub struct NoiseOutcome {
    /// The settings it ran with.
    pub settings: NoiseSettings,
    /// One row per scene, controller and σ (in that order).
    pub rows: Vec<NoiseRow>,
    /// One breakdown σ per scene and controller.
    pub breakdowns: Vec<Breakdown>,
    /// Every run.
    pub runs: Vec<NoiseRun>,
    /// Wall time, seconds (merged shards: the sum of theirs).
    pub wall_secs: Real,
    /// Notes, interruption.
    pub meta: Meta,
    /// The run list's identity.
    pub plan: NoisePlan,
    /// With `settings.shard`: this shard's runs, and the tables above are empty.
    pub partial: Option<Partial<NoisePlan, NoiseJob>>,
}

fn validate(settings: &NoiseSettings) -> Result<(), ExperimentError> {
    let bad = |m: String| Err(ExperimentError::Invalid(m));
    if settings.scenes.is_empty() {
        return bad("--scene: at least one scene".into());
    }
    if settings.sigmas_px.is_empty() {
        return bad("--sigmas needs at least one value".into());
    }
    for &s in &settings.sigmas_px {
        if !(s.is_finite() && (0.0..=crate::settings::range::MAX_NOISE_PX).contains(&s)) {
            return bad(format!(
                "--sigmas {s}: every σ must be a number of pixels in [0, {}]",
                crate::settings::range::MAX_NOISE_PX
            ));
        }
    }
    if settings.seeds == 0 || settings.seeds > 1_000_000 {
        return bad(format!(
            "--seeds {}: must be in [1, 1000000]",
            settings.seeds
        ));
    }
    if let Some(d) = settings.duration_secs {
        super::check_duration("--duration", d)?;
    }
    if matches!(&settings.controllers, Some(c) if c.is_empty()) {
        return bad("--controllers needs at least one name".into());
    }
    Ok(())
}

/// The controllers of a scene: the named ones (each must resolve and build), or the
/// defaults the scene has; with the ablation, each followed by its variants.
fn controllers_of(
    scene: &Scene,
    settings: &NoiseSettings,
) -> Result<Vec<control::ResolvedController>, ExperimentError> {
    let duration_secs = settings.duration_secs.unwrap_or(scene.task.duration_secs);
    let base = super::scene_controllers(
        scene,
        settings.controllers.as_deref(),
        DEFAULT_CONTROLLERS,
        settings.seed,
        duration_secs,
    )?;
    if !settings.ablation {
        return Ok(base);
    }
    let mut out = Vec::new();
    for c in base {
        let variants = ablation_variants(scene, &c, duration_secs);
        out.push(c);
        out.extend(variants);
    }
    Ok(out)
}

/// The ablation variants: a suffix and the `robust` value that switches one technique off
/// (see [`crate::estimation::robust`]).
pub const ABLATION: &[(&str, &str)] = &[
    ("printed", "false"),
    ("no_prior", "{ prior_relative_error = 0.0 }"),
    ("model_prior", "{ prior_relative_error = 0.3 }"),
    ("no_structure", "{ rotation_prior_relative_error = 0.0 }"),
    ("no_prediction", "{ model_prediction = false }"),
    ("no_motion_q", "{ motion_process_noise = false }"),
    ("no_noise_estimate", "{ estimate_noise = false }"),
    ("no_gate", "{ gate = 0.0 }"),
    ("no_bound", "{ covariance_bound = inf }"),
];

/// The ablation variants of `c`: for each of [`ABLATION`], `robust` set in every estimator
/// table (`kf`, `arkf`, `broyden`, `depth`) the controller's settings accept; none when it accepts
/// none (no online estimator).
fn ablation_variants(
    scene: &Scene,
    c: &control::ResolvedController,
    duration_secs: Real,
) -> Vec<control::ResolvedController> {
    let builds = |r: &control::ResolvedController| {
        sim::prepare_controller(
            scene,
            &RunSpec {
                controller: r.clone(),
                seed: 1,
                duration_secs,
            },
        )
        .is_ok()
    };
    let with = |tables: &[&str], robust: &str| {
        let value: toml::Value = toml::from_str::<toml::Table>(&format!("robust = {robust}"))
            .ok()
            .and_then(|t| t.get("robust").cloned())
            .unwrap_or(toml::Value::Boolean(false));
        let mut r = c.clone();
        for t in tables {
            let entry = r
                .settings
                .entry(t.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let toml::Value::Table(table) = entry {
                table.insert("robust".into(), value.clone());
            }
        }
        r
    };
    // The estimator tables this controller accepts.
    let tables: Vec<&str> = ["kf", "arkf", "broyden", "depth"]
        .into_iter()
        .filter(|t| builds(&with(&[t], "false")))
        .collect();
    if tables.is_empty() {
        return Vec::new();
    }
    ABLATION
        .iter()
        .map(|(suffix, robust)| {
            let mut r = with(&tables, robust);
            r.name = format!("{}-{suffix}", c.name);
            r
        })
        .filter(|r| builds(r))
        .collect()
}

/// `scene` with Gaussian pixel noise σ (none at 0).
fn with_sigma(scene: &Scene, sigma_px: Real) -> Scene {
    let mut scene = scene.clone();
    scene.camera.noise = if sigma_px > 0.0 {
        PixelNoise::Gaussian { sigma_px }
    } else {
        PixelNoise::None
    };
    scene
}

/// The name of the recorded run of controller `name` at σ.
pub fn recorded_run_name(name: &str, sigma_px: Real) -> String {
    format!("{name}_σ{sigma_px}")
}

/// With a recording: per scene and controller, the base seed at every σ side by side.
fn record(
    ctx: &Context,
    settings: &NoiseSettings,
    planned: &[(Scene, Vec<control::ResolvedController>)],
    meta: &mut Meta,
) -> Result<(), ExperimentError> {
    let variants = |scene: &Scene, c: &control::ResolvedController| {
        Ok(settings
            .sigmas_px
            .iter()
            .map(|&sigma_px| {
                let mut controller = c.clone();
                controller.name = recorded_run_name(&c.name, sigma_px);
                (with_sigma(scene, sigma_px), controller)
            })
            .collect())
    };
    let run = (settings.seed, settings.duration_secs);
    super::record_variants(ctx, planned, "pixel noise", run, variants, meta)
}

/// Runs the experiment (with `settings.shard`, that shard's runs only: the outcome is a
/// partial document to [`merge`]).
pub fn run(ctx: &Context, settings: &NoiseSettings) -> Result<NoiseOutcome, ExperimentError> {
    validate(settings)?;
    let started = std::time::Instant::now();
    let mut meta = Meta::of(ctx);
    // Every scene and controller is checked before the first run.
    let mut planned = Vec::new();
    for name in &settings.scenes {
        let scene = ctx.load_scene(name)?;
        let controllers = controllers_of(&scene, settings)?;
        planned.push((scene, controllers));
    }
    let plan = NoisePlan {
        settings: settings.clone(),
        scenes: planned
            .iter()
            .map(|(s, cs)| (s.name.clone(), cs.iter().map(|c| c.name.clone()).collect()))
            .collect(),
    };
    // The job list: (scene, controller, σ, seed index); a shard runs its own.
    let mut jobs = Vec::new();
    for (s, (_, controllers)) in planned.iter().enumerate() {
        for c in 0..controllers.len() {
            for g in 0..settings.sigmas_px.len() {
                for i in 0..settings.seeds {
                    jobs.push((s, c, g, i));
                }
            }
        }
    }
    let owned: Vec<usize> = (0..jobs.len())
        .filter(|&j| settings.shard.is_none_or(|s| s.owns(j)))
        .collect();
    // The recorded runs come first, so that an interruption of the (long) Monte Carlo keeps
    // them complete, and one during them keeps each file valid up to it.
    if settings.shard.is_none_or(|s| s.index == 0) {
        record(ctx, settings, &planned, &mut meta)?;
    }
    let bar = ctx.progress_bar(owned.len() as u64, "runs");
    let threads = super::worker_threads(settings.threads);
    let results = super::run_parallel(&owned, threads, ctx.stop, bar.as_ref(), |j| {
        let (s, c, g, i) = jobs[j];
        let (scene, controllers) = &planned[s];
        let scene = with_sigma(scene, settings.sigmas_px[g]);
        let spec = RunSpec {
            controller: controllers[c].clone(),
            seed: settings.seed.wrapping_add(i as u64),
            duration_secs: settings.duration_secs.unwrap_or(scene.task.duration_secs),
        };
        sim::build_controller(&scene, &spec).map(|controller| {
            let io = RunIo {
                telemetry: None,
                stop: ctx.stop,
                steps_done: None,
            };
            NoiseJob::of(&summarize(&sim::run(&scene, &spec, controller, io)))
        })
    });
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut done: Vec<Option<NoiseJob>> = vec![None; jobs.len()];
    for (j, r) in results {
        done[j] = Some(r?);
    }
    meta.interrupted = ctx.stopped();
    let wall_secs = started.elapsed().as_secs_f64();
    let (done, partial) =
        shard::take_runs(NAME, &plan, settings.shard, jobs.len(), wall_secs, done);
    let mut outcome = aggregate(plan, &done, wall_secs, meta);
    outcome.partial = partial;
    Ok(outcome)
}

/// Merges the partial documents of every shard of one `noise` experiment into the outcome
/// the unsharded experiment gives (the same tables and runs; the wall time is the sum of
/// the shards').
pub fn merge(parts: &[(PathBuf, serde_json::Value)]) -> Result<NoiseOutcome, ExperimentError> {
    let c = shard::collect::<NoisePlan, NoiseJob>(parts)?;
    let done: Vec<Option<NoiseJob>> = c.runs.into_iter().map(Some).collect();
    Ok(aggregate(c.settings, &done, c.wall_secs, c.meta))
}

/// The tables from the runs of `plan` (`done[j]`: run `j`, `None` when it did not run).
fn aggregate(
    plan: NoisePlan,
    done: &[Option<NoiseJob>],
    wall_secs: Real,
    mut meta: Meta,
) -> NoiseOutcome {
    let settings = &plan.settings;
    for (scene, controllers) in &plan.scenes {
        if controllers.is_empty() {
            meta.notes.push(format!(
                "scene `{scene}` has none of the default controllers; skipped"
            ));
        }
    }
    let mut rows = Vec::new();
    let mut breakdowns = Vec::new();
    let mut runs = Vec::new();
    let mut j = 0;
    for (scene, controllers) in &plan.scenes {
        for controller in controllers {
            let mut breakdown = None;
            let mut holding = true;
            for &sigma_px in &settings.sigmas_px {
                let mut errors = Vec::new();
                let mut settles = Vec::new();
                let (mut converged, mut violations, mut losses) = (0, 0, 0);
                for i in 0..settings.seeds {
                    let run = done.get(j).and_then(Option::as_ref);
                    j += 1;
                    let Some(s) = run else {
                        continue;
                    };
                    errors.push(s.final_error_px);
                    settles.extend(s.settle_time_secs);
                    converged += usize::from(s.converged);
                    violations += usize::from(s.violated);
                    losses += s.visibility_losses;
                    runs.push(NoiseRun {
                        scene: scene.clone(),
                        controller: controller.clone(),
                        sigma_px,
                        seed: settings.seed.wrapping_add(i as u64),
                        final_error_px: s.final_error_px,
                        converged: s.converged,
                    });
                }
                if errors.is_empty() {
                    continue;
                }
                errors.sort_by(|a, b| a.total_cmp(b));
                settles.sort_by(|a, b| a.total_cmp(b));
                let fraction = converged as Real / errors.len() as Real;
                holding &= fraction >= BREAKDOWN_CONVERGED;
                if holding {
                    breakdown = Some(sigma_px);
                }
                rows.push(NoiseRow {
                    scene: scene.clone(),
                    controller: controller.clone(),
                    sigma_px,
                    runs: errors.len(),
                    converged_fraction: fraction,
                    final_error_px_median: quantile(&errors, 0.5),
                    final_error_px_p90: quantile(&errors, 0.9),
                    settle_time_secs_median: (!settles.is_empty()).then(|| quantile(&settles, 0.5)),
                    runs_with_violations: violations,
                    visibility_losses: losses,
                });
            }
            breakdowns.push(Breakdown {
                scene: scene.clone(),
                controller: controller.clone(),
                breakdown_sigma_px: breakdown,
            });
        }
    }
    NoiseOutcome {
        settings: settings.clone(),
        rows,
        breakdowns,
        runs,
        wall_secs,
        meta,
        plan,
        partial: None,
    }
}

impl Outcome for NoiseOutcome {
    fn results(&self) -> Results {
        let s = &self.settings;
        Results::experiment(
            &s.scenes.join(","),
            s.seed,
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "sigmas_px": s.sigmas_px,
                "seeds": s.seeds,
                "breakdown_converged_fraction": BREAKDOWN_CONVERGED,
                "breakdowns": self.breakdowns,
                "runs": self.runs,
                "wall_secs": self.wall_secs,
            }),
        )
    }

    fn render_results(&self) -> String {
        let s = &self.settings;
        let table: &[Column<NoiseRow>] = &[
            ("scene", &|r| r.scene.clone()),
            ("controller", &|r| r.controller.clone()),
            ("σ px", &|r| format!("{}", r.sigma_px)),
            ("converged", &|r| {
                format!("{:.0}%", 100.0 * r.converged_fraction)
            }),
            ("median px", &|r| format!("{:.3}", r.final_error_px_median)),
            ("p90 px", &|r| format!("{:.3}", r.final_error_px_p90)),
            ("settle s", &|r| {
                r.settle_time_secs_median
                    .map_or("-".into(), |t| format!("{t:.2}"))
            }),
            ("runs w/ violations", &|r| {
                r.runs_with_violations.to_string()
            }),
            ("vis. losses", &|r| r.visibility_losses.to_string()),
        ];
        let breakdown: &[Column<Breakdown>] = &[
            ("scene", &|b| b.scene.clone()),
            ("controller", &|b| b.controller.clone()),
            ("breakdown σ px", &|b| {
                b.breakdown_sigma_px
                    .map_or("< smallest σ".into(), |v| format!("{v}"))
            }),
        ];
        format!(
            "noise: Gaussian σ per axis, {} seeds each (common random numbers), base seed {} ({:.1} s wall)\n{}\nbreakdown σ (largest σ with ≥ {:.0} % converged at it and every smaller σ)\n{}",
            s.seeds,
            s.seed,
            self.wall_secs,
            report::render_columns(table, &self.rows),
            100.0 * BREAKDOWN_CONVERGED,
            report::render_columns(breakdown, &self.breakdowns)
        )
    }

    outcome_fields!(meta, partial);
}
