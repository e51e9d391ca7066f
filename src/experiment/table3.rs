//! `experiment table3` — Han 2024 Table 3: the final error of `arkf_kmpc` over Monte Carlo
//! runs for each N_lift ∈ {65, 66, 69, 77, 80, 86, 102}.
//!
//! The paper does not say what varies between its runs. Here each run (its own seed)
//! perturbs the start, q_init + U[−0.02, 0.02] rad per joint, and optionally measures the
//! pixels with the scene's pixel noise (han2024_2dof has none, as the paper's simulations
//! show none; `--pixel-noise` adds it, and with σ = 0.5 px the estimators degrade near convergence, where Δr is small and
//! Δs is mostly noise); the Koopman model of each N_lift is identified once (the
//! shipped file for 66, fitted with the paper's data sizes and seed 1 otherwise), as a user
//! would deploy it. Runs go in parallel on all cores; results do not depend on the number
//! of threads.

use super::shard::{self, Partial, Shard};
use super::{Context, ExperimentError, Meta, Outcome};
use crate::camera::PixelNoise;
use crate::control::{self, ControlError};
use crate::koopman::{self, KoopmanModel};
use crate::math::Real;
use crate::report::{self, summarize, Column, Results, RunSummary};
use crate::scene::Scene;
use crate::sim::{self, RunIo, RunSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The experiment's name: its subcommand, and `experiment` in its results and partial documents.
pub const NAME: &str = "table3";

/// Han 2024 Table 3: (N_lift, average final error over 100 runs, px).
pub const PAPER_TABLE_3: [(usize, Real); 7] = [
    (65, 3.7723),
    (66, 3.7641),
    (69, 3.8262),
    (77, 3.2758),
    (80, 3.1437),
    (86, 3.8592),
    (102, 3.7712),
];

/// Settings of the experiment (what identifies it serialises into a shard's partial
/// document; the threads and the shard do not change the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table3Settings {
    /// Runs per N_lift. Default 100.
    pub runs: usize,
    /// Base seed. Default 1.
    pub seed: u64,
    /// N_lift values. Default: the paper's seven.
    pub n_lifts: Vec<usize>,
    /// Run length, seconds. Default: the scene's (6 s).
    pub duration_secs: Option<Real>,
    /// Half-width of the start perturbation per joint, rad. Default 0.02.
    pub q_jitter_rad: Real,
    /// Worker threads. Default: the available cores.
    #[serde(skip)]
    pub threads: Option<usize>,
    /// Run only this shard's runs (run `j` = N_lift index × runs + r) and produce a partial
    /// document ([`super::shard`]); `None`: every run. Default `None`.
    #[serde(skip)]
    pub shard: Option<Shard>,
}

impl Default for Table3Settings {
    fn default() -> Self {
        Self {
            runs: 100,
            seed: 1,
            n_lifts: PAPER_TABLE_3.iter().map(|(n, _)| *n).collect(),
            duration_secs: None,
            q_jitter_rad: 0.02,
            threads: None,
            shard: None,
        }
    }
}

/// One row per N_lift.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Table3Row {
    /// N_lift.
    pub n_lift: usize,
    /// Mean final error, px.
    pub final_error_px_mean: Real,
    /// Its standard deviation, px.
    pub final_error_px_std: Real,
    /// Share of runs within the tolerance at the end.
    pub converged_fraction: Real,
    /// Runs with a constraint violation.
    pub runs_with_violations: usize,
    /// Median controller step time over all runs' medians, µs.
    pub step_time_us_median: Real,
    /// The paper's average final error, px.
    pub paper_final_error_px: Option<Real>,
}

/// What one run contributes to the table (a shard's partial document holds one per run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table3Job {
    /// True final error, px.
    pub final_error_px: Real,
    /// Within the tolerance at the end.
    pub converged: bool,
    /// At least one constraint violation.
    pub violated: bool,
    /// The run's median controller step time, µs (machine-dependent).
    pub step_time_us_median: Real,
}

impl Table3Job {
    fn of(s: &RunSummary) -> Self {
        Self {
            final_error_px: s.final_error_px,
            converged: s.converged,
            violated: s.constraint_violations > 0,
            step_time_us_median: s.step_time_us.median,
        }
    }
}

/// The run list's identity: the settings, the scene and its pixel noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table3Plan {
    /// The settings.
    pub settings: Table3Settings,
    /// Scene name.
    pub scene: String,
    /// The pixel noise of every run.
    pub pixel_noise: PixelNoise,
    /// The `--pixel-noise` override, when given (the results JSON records it).
    pub pixel_noise_override: Option<PixelNoise>,
}

/// One run of `arkf_kmpc` with `model` on a perturbed copy of `scene`.
fn one_run(
    scene: &Scene,
    settings: &Table3Settings,
    model: &Arc<KoopmanModel>,
    n_lift: usize,
    r: usize,
    stop: &AtomicBool,
) -> Result<RunSummary, ControlError> {
    let seed = crate::seed::derive(settings.seed, n_lift as u64, r);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut scene = scene.clone();
    let j = settings.q_jitter_rad;
    for q in scene.task.q_init.iter_mut() {
        *q += if j > 0.0 {
            rng.random_range(-j..=j)
        } else {
            0.0
        };
    }
    let spec = RunSpec {
        controller: control::resolve("arkf_kmpc", &scene.controller_presets)?,
        seed,
        duration_secs: settings.duration_secs.unwrap_or(scene.task.duration_secs),
    };
    let mut prior = sim::prior_from_scene(&scene);
    prior.koopman = Some(model.clone());
    let controller = control::build(&spec.controller, prior)?;
    let io = RunIo {
        telemetry: None,
        stop,
        steps_done: None,
    };
    Ok(summarize(&sim::run(&scene, &spec, controller, io)))
}

/// The experiment's result.
#[derive(Debug)]
pub struct Table3Outcome {
    /// Scene name.
    pub scene: String,
    /// The settings it ran with.
    pub settings: Table3Settings,
    /// The pixel noise of every run (the scene's, or the `--pixel-noise` override).
    pub pixel_noise: PixelNoise,
    /// One row per N_lift.
    pub rows: Vec<Table3Row>,
    /// Wall time, seconds.
    pub wall_secs: Real,
    /// Notes (a line per model that had to be fitted), interruption.
    pub meta: Meta,
    /// With `settings.shard`: this shard's partial document (the rows are then empty).
    pub partial: Option<Partial<Table3Plan, Table3Job>>,
}

fn validate(scene: &Scene, settings: &Table3Settings) -> Result<(), ExperimentError> {
    let bad = |m: String| Err(ExperimentError::Invalid(m));
    if settings.runs == 0 {
        return bad("--runs must be ≥ 1".into());
    }
    if settings.n_lifts.is_empty() {
        return bad("--nlift needs at least one value".into());
    }
    if !(settings.q_jitter_rad.is_finite() && settings.q_jitter_rad >= 0.0) {
        return bad(format!(
            "the start perturbation must be ≥ 0 rad, got {}",
            settings.q_jitter_rad
        ));
    }
    if let Some(d) = settings.duration_secs {
        super::check_duration("--duration", d)?;
    }
    if scene.robot.dynamics().is_none() {
        return bad(format!(
            "scene `{}` has no torque-controlled arm",
            scene.name
        ));
    }
    Ok(())
}

/// Runs the experiment: `settings.runs` runs of `arkf_kmpc` per N_lift on all cores (with
/// `settings.shard`, that shard's runs only: the outcome is a partial document to [`merge`]).
pub fn run(
    ctx: &Context,
    scene: &Scene,
    settings: &Table3Settings,
) -> Result<Table3Outcome, ExperimentError> {
    let scene = &ctx.scene(scene)?;
    validate(scene, settings)?;
    let started = std::time::Instant::now();
    let mut meta = Meta::of(ctx);
    let total = settings.runs * settings.n_lifts.len();
    let owns = |j: usize| settings.shard.is_none_or(|s| s.owns(j));
    let bar = ctx.progress_bar((0..total).filter(|&j| owns(j)).count() as u64, "runs");
    let threads = super::worker_threads(settings.threads);
    let mut done: Vec<Option<Table3Job>> = vec![None; total];
    for (k, &nl) in settings.n_lifts.iter().enumerate() {
        let first = k * settings.runs;
        let owned: Vec<usize> = (first..first + settings.runs)
            .filter(|&j| owns(j))
            .collect();
        if ctx.stopped() || owned.is_empty() {
            continue;
        }
        let (model, note) = koopman::model_for_scene(scene, nl)
            .map_err(|e| ExperimentError::Invalid(e.to_string()))?;
        meta.notes.extend(note);
        let results = super::run_parallel(&owned, threads, ctx.stop, bar.as_ref(), |j| {
            one_run(scene, settings, &model, nl, j - first, ctx.stop)
        });
        for (j, r) in results {
            done[j] = Some(Table3Job::of(&r?));
        }
    }
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    meta.interrupted = ctx.stopped();
    let plan = Table3Plan {
        settings: settings.clone(),
        scene: scene.name.clone(),
        pixel_noise: scene.camera.noise,
        pixel_noise_override: ctx.pixel_noise,
    };
    let wall_secs = started.elapsed().as_secs_f64();
    let (done, partial) = shard::take_runs(NAME, &plan, settings.shard, total, wall_secs, done);
    let mut outcome = aggregate(plan, &done, wall_secs, meta);
    outcome.partial = partial;
    Ok(outcome)
}

/// Merges the partial documents of every shard of one `table3` experiment into the outcome
/// the unsharded experiment gives (the step times are the shards' machines'; the wall time
/// is the sum of the shards').
pub fn merge(parts: &[(PathBuf, serde_json::Value)]) -> Result<Table3Outcome, ExperimentError> {
    let mut c = shard::collect::<Table3Plan, Table3Job>(parts)?;
    c.meta.pixel_noise = c.settings.pixel_noise_override;
    let done: Vec<Option<Table3Job>> = c.runs.into_iter().map(Some).collect();
    Ok(aggregate(c.settings, &done, c.wall_secs, c.meta))
}

/// The table from the runs of `plan` (`done[j]`: run `j`, `None` when it did not run).
fn aggregate(
    plan: Table3Plan,
    done: &[Option<Table3Job>],
    wall_secs: Real,
    meta: Meta,
) -> Table3Outcome {
    let settings = &plan.settings;
    let mut rows = Vec::new();
    for (k, &nl) in settings.n_lifts.iter().enumerate() {
        let first = k * settings.runs;
        let jobs: Vec<&Table3Job> = (first..first + settings.runs)
            .filter_map(|j| done.get(j).and_then(Option::as_ref))
            .collect();
        if jobs.is_empty() {
            continue;
        }
        let n = jobs.len() as Real;
        let errors: Vec<Real> = jobs.iter().map(|s| s.final_error_px).collect();
        let mean = errors.iter().sum::<Real>() / n;
        let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<Real>() / (n - 1.0).max(1.0);
        let mut medians: Vec<Real> = jobs.iter().map(|s| s.step_time_us_median).collect();
        medians.sort_by(|a, b| a.total_cmp(b));
        rows.push(Table3Row {
            n_lift: nl,
            final_error_px_mean: mean,
            final_error_px_std: var.sqrt(),
            converged_fraction: jobs.iter().filter(|s| s.converged).count() as Real / n,
            runs_with_violations: jobs.iter().filter(|s| s.violated).count(),
            step_time_us_median: medians.get(medians.len() / 2).copied().unwrap_or(0.0),
            paper_final_error_px: PAPER_TABLE_3
                .iter()
                .find(|(p, _)| *p == nl)
                .map(|(_, e)| *e),
        });
    }
    Table3Outcome {
        scene: plan.scene.clone(),
        settings: settings.clone(),
        pixel_noise: plan.pixel_noise,
        rows,
        wall_secs,
        meta,
        partial: None,
    }
}

impl Outcome for Table3Outcome {
    fn results(&self) -> Results {
        let s = &self.settings;
        Results::experiment(
            &self.scene,
            s.seed,
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "runs_per_n_lift": s.runs,
                "q_jitter_rad": s.q_jitter_rad,
                "pixel_noise": self.pixel_noise.to_json(),
                "wall_secs": self.wall_secs,
            }),
        )
    }

    fn render_results(&self) -> String {
        let s = &self.settings;
        let table: &[Column<Table3Row>] = &[
            ("N_lift", &|r| r.n_lift.to_string()),
            ("final px mean", &|r| {
                format!("{:.4}", r.final_error_px_mean)
            }),
            ("std", &|r| format!("{:.4}", r.final_error_px_std)),
            ("paper", &|r| {
                r.paper_final_error_px
                    .map_or("—".into(), |p| format!("{p:.4}"))
            }),
            ("converged", &|r| {
                format!("{:.0}%", 100.0 * r.converged_fraction)
            }),
            ("runs w/ violations", &|r| {
                r.runs_with_violations.to_string()
            }),
            ("step µs", &|r| format!("{:.0}", r.step_time_us_median)),
        ];
        format!(
            "Table 3 on {}: arkf_kmpc, {} runs per N_lift (start ± {} rad, pixel noise {}), seed {} ({:.1} s wall)\n{}",
            self.scene,
            s.runs,
            s.q_jitter_rad,
            self.pixel_noise.label(),
            s.seed,
            self.wall_secs,
            report::render_columns(table, &self.rows)
        )
    }

    outcome_fields!(meta, partial);
}
