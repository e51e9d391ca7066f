//! `experiment disturbance` — how each controller recovers from one kind of disturbance. For
//! every scene × controller × magnitude, Monte Carlo over seeds (common random numbers: seed
//! index i is the same pixel-noise stream for every controller and magnitude): the share of
//! runs that recover (‖e‖ back within the scene's tolerance and staying there), the median
//! recovery time, and the median ‖Ĵ − J‖_F RMSD over the second after the disturbance
//! (`report::disturbance`). A second table sets each ARKF controller beside its KF twin
//! (`ibvs_arkf`/`ibvs_kf`, `arkf_kmpc`/`kf_kmpc`): Han 2024's claim is that the adaptive
//! factor re-learns the Jacobian faster when the camera's model is contradicted.
//!
//! A magnitude m means, per kind (the controllers are told of none of them):
//!
//! | kind | m | the disturbance at `at_secs` |
//! |---|---|---|
//! | `camera_bump` | degrees | the true mount rotates by m about the camera's x axis (a tilt: it shifts the image; a roll about the optical axis cannot be undone by a planar arm) |
//! | `zoom` | percent | the true focal lengths scale by 1 + m/100 |
//! | `target_move` | mm | the target moves by m along the world's x axis (a step) |
//! | `payload` | kg | a point mass of m at the end effector |
//! | `outliers` | px | for one second, 5 % of the measurements are off by m in a random direction |
//! | `dropout` | seconds | feature 0 is not measured for m seconds |
//!
//! With a recording (`--save X.rrd`), the base seed at every magnitude is run first, side by
//! side, one recording per scene and controller (`X-<scene>-<controller>.rrd`, runs named
//! `<controller>_<kind><m>`). Runs go in parallel on all cores and do not depend on the
//! number of threads; `--shard K/N` and `experiment merge` split them as for `noise`.

use super::shard::{self, Partial, Shard};
use super::{Context, ExperimentError, Meta, Outcome};
use crate::control;
use crate::math::Real;
use crate::report::{self, summarize, Column, DisturbanceRecovery, Results, RunSummary};
use crate::scene::disturbance::{Disturbance, Origin, RawDisturbance};
use crate::scene::Scene;
use crate::sim::{self, RunIo, RunSpec};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The experiment's name: its subcommand, and `experiment` in its results and partial documents.
pub const NAME: &str = "disturbance";

/// The controllers tried on every scene by default (those the scene has): the estimating
/// controllers of the three papers and their analytic references.
pub const DEFAULT_CONTROLLERS: &[&str] = &[
    "ibvs",
    "ibvs_kf",
    "ibvs_arkf",
    "ibvs_broyden",
    "kf_kmpc",
    "arkf_kmpc",
    "vsc",
    "vsc_qn",
    "vsc_dij",
];

/// The ARKF controllers and the KF controller each is compared with.
pub const ARKF_PAIRS: &[(&str, &str)] = &[("ibvs_arkf", "ibvs_kf"), ("arkf_kmpc", "kf_kmpc")];

/// The kinds the experiment sweeps, with their default magnitudes.
pub const KINDS: &[(&str, &[Real])] = &[
    ("camera_bump", &[1.0, 2.0, 5.0, 10.0]),
    ("zoom", &[1.0, 2.0, 5.0, 10.0]),
    ("target_move", &[5.0, 10.0, 20.0, 50.0]),
    ("payload", &[0.5, 1.0, 2.0, 5.0]),
    ("outliers", &[5.0, 10.0, 20.0, 50.0]),
    ("dropout", &[0.1, 0.5, 1.0, 2.0]),
];

/// The share of measurements an `outliers` disturbance hits, and its window, s.
const OUTLIER_RATE: Real = 0.05;
const OUTLIER_WINDOW_SECS: Real = 1.0;

/// Settings of the experiment. What identifies the experiment serialises into a shard's
/// partial document (the threads and the shard do not: they do not change the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceSettings {
    /// Scenes (paths or bundled names). Default han2024_2dof, he2022_task1, he2022_task2.
    pub scenes: Vec<String>,
    /// Controllers or presets; `None`: [`DEFAULT_CONTROLLERS`] that each scene has.
    pub controllers: Option<Vec<String>>,
    /// The kind (one of [`KINDS`]). Default `camera_bump`.
    pub kind: String,
    /// Magnitudes (units per kind, see the module's table); `None`: the kind's defaults.
    pub magnitudes: Option<Vec<Real>>,
    /// When the disturbance happens, s. Default 3.
    pub at_secs: Real,
    /// Seeds per scene, controller and magnitude. Default 5.
    pub seeds: usize,
    /// Base seed: seed index i uses base + i. Default 1.
    pub seed: u64,
    /// Run length, seconds. Default: each scene's.
    pub duration_secs: Option<Real>,
    /// Worker threads. Default: the available cores.
    #[serde(skip)]
    pub threads: Option<usize>,
    /// Run only this shard's runs and produce a partial document ([`super::shard`]);
    /// `None`: every run. Default `None`. With a recording, only shard 0 records.
    #[serde(skip)]
    pub shard: Option<Shard>,
}

impl Default for DisturbanceSettings {
    fn default() -> Self {
        Self {
            scenes: vec![
                "han2024_2dof".into(),
                "he2022_task1".into(),
                "he2022_task2".into(),
            ],
            controllers: None,
            kind: "camera_bump".into(),
            magnitudes: None,
            at_secs: 3.0,
            seeds: 5,
            seed: 1,
            duration_secs: None,
            threads: None,
            shard: None,
        }
    }
}

impl DisturbanceSettings {
    /// The magnitudes swept: the given ones or the kind's defaults.
    pub fn magnitudes(&self) -> Vec<Real> {
        self.magnitudes.clone().unwrap_or_else(|| {
            KINDS
                .iter()
                .find(|(k, _)| *k == self.kind)
                .map_or_else(Vec::new, |(_, m)| m.to_vec())
        })
    }
}

/// The disturbance of `kind` with magnitude `m` at `at_secs` (see the module's table);
/// out-of-range values are errors naming `--magnitudes` or `--at`.
pub fn disturbance_of(kind: &str, m: Real, at_secs: Real) -> Result<Disturbance, ExperimentError> {
    let mut raw = RawDisturbance {
        kind: kind.to_string(),
        ..RawDisturbance::default()
    };
    match kind {
        "camera_bump" => {
            raw.at_secs = Some(at_secs);
            raw.rotation_deg = Some([m, 0.0, 0.0]);
        }
        "zoom" => {
            raw.at_secs = Some(at_secs);
            raw.focal_scale = Some(1.0 + m / 100.0);
        }
        "target_move" => {
            raw.at_secs = Some(at_secs);
            raw.translation_m = Some([m * 1e-3, 0.0, 0.0]);
        }
        "payload" => {
            raw.at_secs = Some(at_secs);
            raw.mass_kg = Some(m);
        }
        "outliers" => {
            raw.from_secs = Some(at_secs);
            raw.to_secs = Some(at_secs + OUTLIER_WINDOW_SECS);
            raw.rate = Some(OUTLIER_RATE);
            raw.magnitude_px = Some(m);
        }
        "dropout" => {
            raw.from_secs = Some(at_secs);
            raw.to_secs = Some(at_secs + m);
            raw.features = Some(vec![0]);
        }
        _ => {
            let known: Vec<&str> = KINDS.iter().map(|(k, _)| *k).collect();
            return Err(ExperimentError::Invalid(format!(
                "--kind {kind}: unknown; one of {}",
                known.join(", ")
            )));
        }
    }
    let origin = Origin::Flag {
        flag: "--magnitudes".into(),
        spec: format!("{kind} {m} at {at_secs} s"),
    };
    Ok(Disturbance::from_raw(&raw, origin)?)
}

/// One row per scene, controller and magnitude.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DisturbanceRow {
    /// Scene name.
    pub scene: String,
    /// Controller or preset.
    pub controller: String,
    /// The disturbance's kind.
    pub kind: String,
    /// Its magnitude (units per kind).
    pub magnitude: Real,
    /// Runs (seeds).
    pub runs: usize,
    /// Share of runs that recovered.
    pub recovered_fraction: Real,
    /// Median recovery time of the runs that recovered, s (`None`: none did).
    pub recovery_secs_median: Option<Real>,
    /// Median peak ‖e‖ after the disturbance, px.
    pub peak_error_px_median: Option<Real>,
    /// Median ‖Ĵ − J‖_F RMSD over the second after it (`None`: no Jacobian).
    pub jacobian_rmsd_after_median: Option<Real>,
    /// Median true final error, px.
    pub final_error_px_median: Real,
}

/// An ARKF controller beside its KF twin on one scene and magnitude.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ArkfVsKf {
    /// Scene name.
    pub scene: String,
    /// The ARKF controller.
    pub arkf: String,
    /// The KF controller.
    pub kf: String,
    /// The magnitude.
    pub magnitude: Real,
    /// ARKF's median Jacobian RMSD after the disturbance over KF's, minus 1 (−0.1: 10 %
    /// below KF's).
    pub jacobian_rmsd_after_change: Option<Real>,
    /// ARKF's and KF's recovered shares.
    pub recovered_fraction: (Real, Real),
    /// ARKF's and KF's median recovery times, s.
    pub recovery_secs_median: (Option<Real>, Option<Real>),
}

/// What one run contributes to the tables (a shard's partial document holds one per run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceJob {
    /// True final error, px.
    pub final_error_px: Real,
    /// The run's recovery from the disturbance.
    pub recovery: Option<DisturbanceRecovery>,
}

impl DisturbanceJob {
    fn of(s: &RunSummary) -> Self {
        Self {
            final_error_px: s.final_error_px,
            recovery: s.disturbances.first().cloned(),
        }
    }
}

/// The run list's identity: the settings and the scenes and controllers they resolved to
/// (run `j` is scene × controller × magnitude × seed index in this order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisturbancePlan {
    /// The settings.
    pub settings: DisturbanceSettings,
    /// Scene names with their controllers' names.
    pub scenes: Vec<(String, Vec<String>)>,
}

/// The experiment's result.
#[derive(Debug)]
pub struct DisturbanceOutcome {
    /// The settings it ran with.
    pub settings: DisturbanceSettings,
    /// One row per scene, controller and magnitude (in that order).
    pub rows: Vec<DisturbanceRow>,
    /// The ARKF controllers beside their KF twins.
    pub arkf_vs_kf: Vec<ArkfVsKf>,
    /// Wall time, seconds (merged shards: the sum of theirs).
    pub wall_secs: Real,
    /// Notes, interruption.
    pub meta: Meta,
    /// The run list's identity.
    pub plan: DisturbancePlan,
    /// With `settings.shard`: this shard's runs, and the tables above are empty.
    pub partial: Option<Partial<DisturbancePlan, DisturbanceJob>>,
}

fn validate(settings: &DisturbanceSettings) -> Result<(), ExperimentError> {
    let bad = |m: String| Err(ExperimentError::Invalid(m));
    if settings.scenes.is_empty() {
        return bad("--scene: at least one scene".into());
    }
    if !(settings.at_secs.is_finite() && settings.at_secs >= 0.0) {
        return bad(format!(
            "--at {}: at_secs must be a time ≥ 0 s",
            settings.at_secs
        ));
    }
    if settings.magnitudes().is_empty() {
        return bad("--magnitudes needs at least one value".into());
    }
    for &m in &settings.magnitudes() {
        disturbance_of(&settings.kind, m, settings.at_secs)?;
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

/// `scene` with the disturbance of magnitude `m` added.
fn disturbed(
    scene: &Scene,
    settings: &DisturbanceSettings,
    m: Real,
) -> Result<Scene, ExperimentError> {
    let mut scene = scene.clone();
    scene.add_disturbances(&[disturbance_of(&settings.kind, m, settings.at_secs)?])?;
    let duration_secs = settings.duration_secs.unwrap_or(scene.task.duration_secs);
    scene.check_disturbances_end(duration_secs)?;
    Ok(scene)
}

/// The controllers of a scene: the named ones (each must resolve and build), or the
/// defaults the scene has.
fn controllers_of(
    scene: &Scene,
    settings: &DisturbanceSettings,
) -> Result<Vec<control::ResolvedController>, ExperimentError> {
    super::scene_controllers(
        scene,
        settings.controllers.as_deref(),
        DEFAULT_CONTROLLERS,
        settings.seed,
        settings.duration_secs.unwrap_or(scene.task.duration_secs),
    )
}

/// The name of the recorded run of controller `name` at magnitude `m`.
pub fn recorded_run_name(name: &str, kind: &str, m: Real) -> String {
    format!("{name}_{kind}{m}")
}

/// With a recording: per scene and controller, the base seed at every magnitude side by side.
fn record(
    ctx: &Context,
    settings: &DisturbanceSettings,
    planned: &[(Scene, Vec<control::ResolvedController>)],
    meta: &mut Meta,
) -> Result<(), ExperimentError> {
    let variants = |scene: &Scene, c: &control::ResolvedController| {
        settings
            .magnitudes()
            .into_iter()
            .map(|m| {
                let mut controller = c.clone();
                controller.name = recorded_run_name(&c.name, &settings.kind, m);
                Ok((disturbed(scene, settings, m)?, controller))
            })
            .collect()
    };
    let run = (settings.seed, settings.duration_secs);
    super::record_variants(ctx, planned, &settings.kind, run, variants, meta)
}

/// Runs the experiment (with `settings.shard`, that shard's runs only: the outcome is a
/// partial document to [`merge`]).
pub fn run(
    ctx: &Context,
    settings: &DisturbanceSettings,
) -> Result<DisturbanceOutcome, ExperimentError> {
    validate(settings)?;
    let started = std::time::Instant::now();
    let mut meta = Meta::of(ctx);
    let magnitudes = settings.magnitudes();
    // Every scene, controller and disturbance is checked before the first run.
    let mut planned = Vec::new();
    for name in &settings.scenes {
        let scene = ctx.load_scene(name)?;
        for &m in &magnitudes {
            disturbed(&scene, settings, m)?;
        }
        let controllers = controllers_of(&scene, settings)?;
        planned.push((scene, controllers));
    }
    let plan = DisturbancePlan {
        settings: settings.clone(),
        scenes: planned
            .iter()
            .map(|(s, cs)| (s.name.clone(), cs.iter().map(|c| c.name.clone()).collect()))
            .collect(),
    };
    let mut jobs = Vec::new();
    for (s, (_, controllers)) in planned.iter().enumerate() {
        for c in 0..controllers.len() {
            for g in 0..magnitudes.len() {
                for i in 0..settings.seeds {
                    jobs.push((s, c, g, i));
                }
            }
        }
    }
    let owned: Vec<usize> = (0..jobs.len())
        .filter(|&j| settings.shard.is_none_or(|s| s.owns(j)))
        .collect();
    if settings.shard.is_none_or(|s| s.index == 0) {
        record(ctx, settings, &planned, &mut meta)?;
    }
    let bar = ctx.progress_bar(owned.len() as u64, "runs");
    let threads = super::worker_threads(settings.threads);
    let results = super::run_parallel(&owned, threads, ctx.stop, bar.as_ref(), |j| {
        let (s, c, g, i) = jobs[j];
        let (scene, controllers) = &planned[s];
        let scene = disturbed(scene, settings, magnitudes[g])?;
        let spec = RunSpec {
            controller: controllers[c].clone(),
            seed: settings.seed.wrapping_add(i as u64),
            duration_secs: settings.duration_secs.unwrap_or(scene.task.duration_secs),
        };
        let controller = sim::build_controller(&scene, &spec)?;
        let io = RunIo {
            telemetry: None,
            stop: ctx.stop,
            steps_done: None,
        };
        Ok::<_, ExperimentError>(DisturbanceJob::of(&summarize(&sim::run(
            &scene, &spec, controller, io,
        ))))
    });
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut done: Vec<Option<DisturbanceJob>> = vec![None; jobs.len()];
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

/// Merges the partial documents of every shard of one `disturbance` experiment into the
/// outcome the unsharded experiment gives.
pub fn merge(
    parts: &[(PathBuf, serde_json::Value)],
) -> Result<DisturbanceOutcome, ExperimentError> {
    let c = shard::collect::<DisturbancePlan, DisturbanceJob>(parts)?;
    let done: Vec<Option<DisturbanceJob>> = c.runs.into_iter().map(Some).collect();
    Ok(aggregate(c.settings, &done, c.wall_secs, c.meta))
}

/// The median (nearest rank, [`super::quantile`]) of `v`, `None` when empty.
fn median(mut v: Vec<Real>) -> Option<Real> {
    v.sort_by(|a, b| a.total_cmp(b));
    (!v.is_empty()).then(|| super::quantile(&v, 0.5))
}

/// The row of the runs of one scene, controller and magnitude.
fn row_of(
    scene: &str,
    controller: &str,
    kind: &str,
    m: Real,
    runs: &[&DisturbanceJob],
) -> DisturbanceRow {
    let recoveries: Vec<&DisturbanceRecovery> =
        runs.iter().filter_map(|r| r.recovery.as_ref()).collect();
    let recovered: Vec<Real> = recoveries.iter().filter_map(|r| r.recovery_secs).collect();
    DisturbanceRow {
        scene: scene.to_string(),
        controller: controller.to_string(),
        kind: kind.to_string(),
        magnitude: m,
        runs: runs.len(),
        recovered_fraction: recovered.len() as Real / runs.len().max(1) as Real,
        recovery_secs_median: median(recovered),
        peak_error_px_median: median(recoveries.iter().filter_map(|r| r.peak_error_px).collect()),
        jacobian_rmsd_after_median: median(
            recoveries
                .iter()
                .filter_map(|r| r.jacobian_rmsd_after)
                .collect(),
        ),
        final_error_px_median: median(runs.iter().map(|r| r.final_error_px).collect())
            .unwrap_or(Real::NAN),
    }
}

/// The ARKF controllers beside their KF twins, where a scene has both.
fn arkf_vs_kf(rows: &[DisturbanceRow]) -> Vec<ArkfVsKf> {
    let mut out = Vec::new();
    for a in rows {
        let Some((_, kf)) = ARKF_PAIRS.iter().find(|(arkf, _)| *arkf == a.controller) else {
            continue;
        };
        let Some(k) = rows
            .iter()
            .find(|k| k.scene == a.scene && k.controller == *kf && k.magnitude == a.magnitude)
        else {
            continue;
        };
        let change = match (a.jacobian_rmsd_after_median, k.jacobian_rmsd_after_median) {
            (Some(a), Some(k)) if k > 0.0 => Some(a / k - 1.0),
            _ => None,
        };
        out.push(ArkfVsKf {
            scene: a.scene.clone(),
            arkf: a.controller.clone(),
            kf: k.controller.clone(),
            magnitude: a.magnitude,
            jacobian_rmsd_after_change: change,
            recovered_fraction: (a.recovered_fraction, k.recovered_fraction),
            recovery_secs_median: (a.recovery_secs_median, k.recovery_secs_median),
        });
    }
    out
}

/// The tables from the runs of `plan` (`done[j]`: run `j`, `None` when it did not run).
fn aggregate(
    plan: DisturbancePlan,
    done: &[Option<DisturbanceJob>],
    wall_secs: Real,
    mut meta: Meta,
) -> DisturbanceOutcome {
    let settings = &plan.settings;
    let magnitudes = settings.magnitudes();
    let mut rows = Vec::new();
    let mut j = 0;
    for (scene, controllers) in &plan.scenes {
        if controllers.is_empty() {
            meta.notes.push(format!(
                "scene `{scene}` has none of the default controllers; skipped"
            ));
        }
        for controller in controllers {
            for &m in &magnitudes {
                let runs: Vec<&DisturbanceJob> = done
                    .get(j..j + settings.seeds)
                    .unwrap_or_default()
                    .iter()
                    .flatten()
                    .collect();
                j += settings.seeds;
                if !runs.is_empty() {
                    rows.push(row_of(scene, controller, &settings.kind, m, &runs));
                }
            }
        }
    }
    DisturbanceOutcome {
        settings: settings.clone(),
        arkf_vs_kf: arkf_vs_kf(&rows),
        rows,
        wall_secs,
        meta,
        plan,
        partial: None,
    }
}

/// `v` with `digits` decimals, `-` for `None`.
fn or_dash(v: Option<Real>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}

impl Outcome for DisturbanceOutcome {
    fn results(&self) -> Results {
        let s = &self.settings;
        Results::experiment(
            &s.scenes.join(","),
            s.seed,
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "kind": s.kind,
                "magnitudes": s.magnitudes(),
                "at_secs": s.at_secs,
                "seeds": s.seeds,
                "arkf_vs_kf": self.arkf_vs_kf,
                "wall_secs": self.wall_secs,
            }),
        )
    }

    fn render_results(&self) -> String {
        let s = &self.settings;
        let table: &[Column<DisturbanceRow>] = &[
            ("scene", &|r| r.scene.clone()),
            ("controller", &|r| r.controller.clone()),
            ("magnitude", &|r| format!("{}", r.magnitude)),
            ("recovered", &|r| {
                format!("{:.0}%", 100.0 * r.recovered_fraction)
            }),
            ("recovery s", &|r| or_dash(r.recovery_secs_median, 2)),
            ("peak px", &|r| or_dash(r.peak_error_px_median, 1)),
            ("‖Ĵ−J‖ RMSD 1 s", &|r| {
                or_dash(r.jacobian_rmsd_after_median, 1)
            }),
            ("final px", &|r| format!("{:.3}", r.final_error_px_median)),
        ];
        let pairs: &[Column<ArkfVsKf>] = &[
            ("scene", &|p| p.scene.clone()),
            ("ARKF vs KF", &|p| format!("{} vs {}", p.arkf, p.kf)),
            ("magnitude", &|p| format!("{}", p.magnitude)),
            ("‖Ĵ−J‖ RMSD 1 s", &|p| {
                p.jacobian_rmsd_after_change
                    .map_or("-".into(), |c| format!("{:+.1}%", 100.0 * c))
            }),
            ("recovered", &|p| {
                format!(
                    "{:.0}% vs {:.0}%",
                    100.0 * p.recovered_fraction.0,
                    100.0 * p.recovered_fraction.1
                )
            }),
            ("recovery s", &|p| {
                format!(
                    "{} vs {}",
                    or_dash(p.recovery_secs_median.0, 2),
                    or_dash(p.recovery_secs_median.1, 2)
                )
            }),
        ];
        let mut text = format!(
            "disturbance: {} at {} s, {} seeds each (common random numbers), base seed {} ({:.1} s wall)\n{}",
            s.kind,
            s.at_secs,
            s.seeds,
            s.seed,
            self.wall_secs,
            report::render_columns(table, &self.rows),
        );
        if !self.arkf_vs_kf.is_empty() {
            text.push_str(&format!(
                "ARKF beside KF (Han 2024's claim: ARKF re-learns the Jacobian faster after a contradiction; −10 % or better in the RMSD column supports it)\n{}",
                report::render_columns(pairs, &self.arkf_vs_kf)
            ));
        }
        text
    }

    outcome_fields!(meta, partial);
}
