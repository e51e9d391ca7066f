//! `experiment koopman-rmsd` — Han 2024 Table 2: open-loop prediction RMSD (eq. 42) of the
//! Koopman model for N_lift ∈ {65, 66, 69, 77, 80, 86, 102} at horizons 0.15 s, 0.5 s and
//! 2 s, over 1000 held-out random initial conditions and input sequences, plus a state-only
//! linear model (DMDc, N_lift = n) fitted on the same data for reference.
//!
//! One training set (Algorithm 2: 1000 trajectories × 100 snapshots) serves every N_lift;
//! the RBF centres are drawn from one seeded stream, so a larger N_lift adds centres to a
//! smaller one's. The RMSD of one test trajectory is sqrt(1/H Σ_{k=1..H} ‖x(k) − x̂(k)‖²) over
//! the horizon's H steps (x = (q, q̇), rad and rad/s); the table holds its mean over the test
//! trajectories (their median too).

use super::shard::{self, IndexedRun, Partial, Shard};
use super::{Context, ExperimentError, Meta, Outcome};
use crate::koopman::{
    fit, generate_until, test_set_until, Basis, DataSettings, Dataset, FitReport, FitSettings,
    Fitted, KoopmanModel, Stepper, TestSet,
};
use crate::math::Real;
use crate::record::{run_color, Layout, RecordError, Recorder};
use crate::report::{self, Column, Results};
use crate::scene::Scene;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// The experiment's name: its subcommand, and `experiment` in its results and partial documents.
pub const NAME: &str = "koopman-rmsd";

/// Han 2024 Table 2: (N_lift, RMSD at 0.15 s, 0.5 s, 2.0 s).
pub const PAPER_TABLE_2: [(usize, [Real; 3]); 7] = [
    (65, [0.1901, 0.4390, 1.6361]),
    (66, [0.1884, 0.3753, 0.9543]),
    (69, [0.1862, 0.3754, 2.5227]),
    (77, [0.1927, 0.5617, 1.8364]),
    (80, [0.1948, 0.5410, 2.5043]),
    (86, [0.1862, 0.3814, 2.0103]),
    (102, [0.1862, 0.4226, 1.9516]),
];

/// The horizons of Table 2, seconds.
pub const HORIZONS_SECS: [Real; 3] = [0.15, 0.5, 2.0];

/// Settings of the experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct KoopmanRmsdSettings {
    /// Training data. Default: the paper's (1000 × 100, N(0, 2I), U[−1, 1]⁴, seed 1).
    pub data: DataSettings,
    /// N_lift values. Default: the paper's seven.
    pub n_lifts: Vec<usize>,
    /// Held-out test trajectories. Default 1000.
    pub tests: usize,
    /// The fit.
    pub fit: FitSettings,
    /// Score only this shard's test trajectories (trajectory `j`, `j mod N = K`; every
    /// shard generates the data and fits the models) and produce a partial document
    /// ([`super::shard`]); `None`: all. Default `None`. With a recording, only shard 0
    /// records (its Fig. 3 comparison is test trajectory 0, shard 0's).
    pub shard: Option<Shard>,
}

/// What identifies the experiment in a shard's partial document (the threads and the shard
/// do not change the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KoopmanRmsdPlan {
    /// Scene name.
    pub scene: String,
    /// Training trajectories.
    pub trajectories: usize,
    /// Snapshot pairs per trajectory.
    pub snapshots: usize,
    /// Standard deviation of the random torques, N·m.
    pub input_std_nm: Real,
    /// Range of the initial states.
    pub state_range: Real,
    /// Seed of the data and the RBF centres.
    pub seed: u64,
    /// N_lift values.
    pub n_lifts: Vec<usize>,
    /// Test trajectories.
    pub tests: usize,
    /// The fit's rank tolerance.
    pub rank_tolerance: Real,
}

impl KoopmanRmsdPlan {
    fn of(scene: &str, s: &KoopmanRmsdSettings) -> Self {
        Self {
            scene: scene.to_string(),
            trajectories: s.data.trajectories,
            snapshots: s.data.snapshots,
            input_std_nm: s.data.input_std_nm,
            state_range: s.data.state_range,
            seed: s.data.seed,
            n_lifts: s.n_lifts.clone(),
            tests: s.tests,
            rank_tolerance: s.fit.rank_tolerance,
        }
    }
}

/// One fitted model: everything of its row but the scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KoopmanFitted {
    /// N_lift (the state dimension for DMDc).
    pub n_lift: usize,
    /// `koopman` or `dmdc`.
    pub model: String,
    /// How the fit went.
    pub fit: FitReport,
    /// Wall time of the fit, seconds.
    pub fit_secs: Real,
}

/// What one test trajectory contributes: its RMSD at the three horizons under each model,
/// in row order (a shard's partial document holds one per trajectory).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KoopmanJob {
    /// RMSD at 0.15 s, 0.5 s and 2.0 s, one triple per model.
    pub rmsd: Vec<[Real; 3]>,
}

impl Default for KoopmanRmsdSettings {
    fn default() -> Self {
        Self {
            data: DataSettings::default(),
            n_lifts: PAPER_TABLE_2.iter().map(|(n, _)| *n).collect(),
            tests: 1000,
            fit: FitSettings::default(),
            shard: None,
        }
    }
}

/// One row of the table.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct KoopmanRow {
    /// N_lift (the state dimension for the DMDc row).
    pub n_lift: usize,
    /// `koopman` or `dmdc`.
    pub model: String,
    /// Mean RMSD at 0.15 s.
    pub rmsd_0_15: Real,
    /// Mean RMSD at 0.5 s.
    pub rmsd_0_5: Real,
    /// Mean RMSD at 2.0 s.
    pub rmsd_2_0: Real,
    /// Median RMSD at the three horizons.
    pub median: [Real; 3],
    /// The paper's values at the three horizons, where it has this N_lift.
    pub paper: Option<[Real; 3]>,
    /// How the fit went (rank, condition, residual, spectral radius).
    pub fit: FitReport,
    /// Wall time of the fit, seconds.
    pub fit_secs: Real,
}

/// The experiment's result.
#[derive(Debug)]
pub struct KoopmanRmsdOutcome {
    /// Scene name.
    pub scene: String,
    /// The settings it ran with.
    pub settings: KoopmanRmsdSettings,
    /// Notes, interruption (the fits not done are missing), recording.
    pub meta: Meta,
    /// Koopman rows in N_lift order, then the DMDc row.
    pub rows: Vec<KoopmanRow>,
    /// Horizons in steps.
    pub horizon_steps: [usize; 3],
    /// Wall time generating the training data, seconds.
    pub data_secs: Real,
    /// Wall time of the whole experiment, seconds.
    pub total_secs: Real,
    /// Threads.
    pub threads: usize,
    /// With `settings.shard`: this shard's partial document, with the fits as its shared
    /// part (the rows then hold the fits with this shard's scores only).
    pub partial: Option<Partial<KoopmanRmsdPlan, KoopmanJob>>,
}

/// The RMSD at each horizon of the test trajectories `j` with `owns(j)`, in order.
fn per_trajectory(
    model: &KoopmanModel,
    tests: &TestSet,
    horizons: &[usize; 3],
    owns: impl Fn(usize) -> bool,
) -> Vec<[Real; 3]> {
    let n = model.state_dim();
    let m = model.input_dim();
    let h_max = tests.horizon;
    let count = tests.x0.len() / n;
    let mut out = Vec::new();
    for t in (0..count).filter(|&t| owns(t)) {
        let x0 = &tests.x0[t * n..(t + 1) * n];
        let u = &tests.u[t * h_max * m..(t + 1) * h_max * m];
        let truth = &tests.x[t * (h_max + 1) * n..(t + 1) * (h_max + 1) * n];
        let pred = model.predict(x0, u);
        let mut sq = 0.0;
        let mut k_done = 0;
        let mut rmsd = [0.0; 3];
        for (hi, &h) in horizons.iter().enumerate() {
            for k in k_done + 1..=h {
                sq += (0..n)
                    .map(|i| (truth[k * n + i] - pred[k * n + i]).powi(2))
                    .sum::<Real>();
            }
            k_done = h;
            rmsd[hi] = (sq / h as Real).sqrt();
        }
        out.push(rmsd);
    }
    out
}

/// Mean and median over the trajectories (in trajectory order) at each horizon.
fn stats(per: &[[Real; 3]]) -> ([Real; 3], [Real; 3]) {
    let mut mean = [0.0; 3];
    let mut median = [0.0; 3];
    for i in 0..3 {
        let mut v: Vec<Real> = per.iter().map(|r| r[i]).collect();
        mean[i] = v.iter().sum::<Real>() / v.len().max(1) as Real;
        v.sort_by(|a, b| a.total_cmp(b));
        median[i] = v.get(v.len() / 2).copied().unwrap_or(Real::NAN);
    }
    (mean, median)
}

/// The table row of a fitted model scored `per` trajectory.
fn row(fitted: &KoopmanFitted, per: &[[Real; 3]]) -> KoopmanRow {
    let (mean, median) = stats(per);
    let nl = fitted.n_lift;
    KoopmanRow {
        n_lift: nl,
        model: fitted.model.clone(),
        rmsd_0_15: mean[0],
        rmsd_0_5: mean[1],
        rmsd_2_0: mean[2],
        median,
        paper: (fitted.model == "koopman")
            .then(|| {
                PAPER_TABLE_2
                    .iter()
                    .find(|(p, _)| *p == nl)
                    .map(|(_, v)| *v)
            })
            .flatten(),
        fit: fitted.fit.clone(),
        fit_secs: fitted.fit_secs,
    }
}

/// Runs the experiment; with `recorder`, logs a Fig. 3-style comparison: the true q and q̇ of
/// test trajectory 0 over 2 s against each model's open-loop prediction.
pub fn run(
    ctx: &Context,
    scene: &Scene,
    settings: &KoopmanRmsdSettings,
) -> Result<KoopmanRmsdOutcome, ExperimentError> {
    let started = Instant::now();
    let stepper = checked_stepper(scene, settings)?;
    let n = stepper.state_dim();
    let dt = scene.task.dt_secs;
    let horizons = HORIZONS_SECS.map(|h| ((h / dt).round() as usize).max(1));
    let mut meta = Meta::default();
    let recorder = if settings.shard.is_none_or(|s| s.index == 0) {
        ctx.open_recorder(&format!("{} · {NAME}", scene.name), None, &mut meta)?
    } else {
        None
    };
    let (data, tests, data_secs) = generate(ctx, &stepper, settings, horizons[2]);
    let (Some(data), Some(tests)) = (data, tests) else {
        // Interrupted before any model: nothing to score; the recording (if any) is closed
        // empty and valid.
        if let Some(rec) = recorder {
            match rec.finish() {
                Ok(notes) => meta.notes.extend(notes),
                Err(e) => meta.record_failed(Some(e)),
            }
        }
        meta.interrupted = true;
        return Ok(KoopmanRmsdOutcome {
            scene: scene.name.clone(),
            settings: settings.clone(),
            meta,
            rows: Vec::new(),
            horizon_steps: horizons,
            data_secs,
            total_secs: started.elapsed().as_secs_f64(),
            threads: super::worker_threads(settings.data.threads),
            partial: None,
        });
    };
    let fitted = fit_and_score(ctx, scene, settings, &data, &tests, &horizons, n)?;
    if let Some(mut rec) = recorder {
        let h = horizons[2];
        let x = &tests.x[..(h + 1) * n];
        let u = &tests.u[..h * stepper.input_dim()];
        meta.record_failed(record_comparison(&mut rec, &fitted.models, x, u, h, dt).err());
        meta.keep_open(Some(rec));
    }
    if let Some(r) = fitted.rows.iter().find(|r| r.fit.spectral_radius > 1.0) {
        meta.notes.push(format!(
            "some models are unstable (e.g. N_lift = {}: spectral radius {:.5} > 1); long-horizon predictions grow",
            r.n_lift, r.fit.spectral_radius
        ));
    }
    meta.interrupted = ctx.stopped();

    let threads = settings
        .data
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let partial = settings.shard.map(|shard| {
        let shared = KoopmanShared {
            fits: fitted.fits,
            horizon_steps: horizons,
            data_secs,
        };
        partial_of(scene, settings, shard, &fitted.scores, shared, started)
    });
    Ok(KoopmanRmsdOutcome {
        scene: scene.name.clone(),
        settings: settings.clone(),
        meta,
        rows: fitted.rows,
        horizon_steps: horizons,
        data_secs,
        total_secs: started.elapsed().as_secs_f64(),
        threads,
        partial,
    })
}

/// Checks the settings against the scene (the data settings, ≥ 1 test and N_lift, every
/// N_lift at least the state dimension) and builds the scene's plant stepper.
fn checked_stepper<'s>(
    scene: &'s Scene,
    settings: &KoopmanRmsdSettings,
) -> Result<Stepper<'s>, ExperimentError> {
    let invalid = ExperimentError::Invalid;
    settings.data.validate().map_err(invalid)?;
    if settings.tests == 0 || settings.n_lifts.is_empty() {
        return Err(invalid("need ≥ 1 test trajectory and ≥ 1 N_lift".into()));
    }
    let stepper = Stepper::new(
        scene.robot.as_ref(),
        scene.task.dt_secs,
        scene.task.substeps,
    )
    .map_err(|e| invalid(format!("scene `{}`: {e}", scene.name)))?;
    let n = stepper.state_dim();
    if let Some(bad) = settings.n_lifts.iter().find(|&&nl| nl < n) {
        return Err(invalid(format!(
            "N_lift {bad} is below the state dimension {n}"
        )));
    }
    Ok(stepper)
}

/// The training data and the test set of `horizon_steps` steps (`None` where interrupted),
/// and the wall time of the training data, seconds.
fn generate(
    ctx: &Context,
    stepper: &Stepper,
    settings: &KoopmanRmsdSettings,
    horizon_steps: usize,
) -> (Option<Dataset>, Option<TestSet>, Real) {
    let bar = |len: usize, what: &str| ctx.progress_bar(len as u64, what);
    let b = bar(settings.data.trajectories, "training trajectories");
    let t0 = Instant::now();
    let data = generate_until(stepper, &settings.data, b.as_ref(), Some(ctx.stop));
    let data_secs = t0.elapsed().as_secs_f64();
    if let Some(b) = b {
        b.finish_and_clear();
    }
    let b = bar(settings.tests, "test trajectories");
    let tests = match &data {
        Some(_) => test_set_until(
            stepper,
            &settings.data,
            settings.tests,
            horizon_steps,
            b.as_ref(),
            Some(ctx.stop),
        ),
        None => None,
    };
    if let Some(b) = b {
        b.finish_and_clear();
    }
    (data, tests, data_secs)
}

/// Every model fitted and scored, in row order (the Koopman models by N_lift, then DMDc).
struct FittedModels {
    /// (recording label, model).
    models: Vec<(String, KoopmanModel)>,
    /// The table rows.
    rows: Vec<KoopmanRow>,
    /// The fits without their scores.
    fits: Vec<KoopmanFitted>,
    /// scores[model][k]: the k-th owned test trajectory's RMSDs.
    scores: Vec<Vec<[Real; 3]>>,
}

/// Fits a model per N_lift and the DMDc model on `data` (until stopped) and scores each on
/// the test trajectories `t` with `owns(t)`.
fn fit_and_score(
    ctx: &Context,
    scene: &Scene,
    settings: &KoopmanRmsdSettings,
    data: &Dataset,
    tests: &TestSet,
    horizons: &[usize; 3],
    n: usize,
) -> Result<FittedModels, ExperimentError> {
    let owns = |t: usize| settings.shard.is_none_or(|s| s.owns(t));
    let mut out = FittedModels {
        models: Vec::new(),
        rows: Vec::new(),
        fits: Vec::new(),
        scores: Vec::new(),
    };
    let mut bases: Vec<(usize, &str, Basis)> = settings
        .n_lifts
        .iter()
        .map(|&nl| {
            Basis::thin_plate_seeded(n, nl, 1.0, settings.data.seed)
                .map(|b| (nl, "koopman", b))
                .map_err(ExperimentError::Invalid)
        })
        .collect::<Result<_, _>>()?;
    bases.push((n, "dmdc", Basis::StateOnly { state_dim: n }));
    let b = ctx.progress_bar(bases.len() as u64, "fits");
    for (nl, kind, basis) in bases {
        if ctx.stopped() {
            break;
        }
        let t = Instant::now();
        let fitted = fit(data, &basis, &settings.fit);
        let fit_secs = t.elapsed().as_secs_f64();
        let done = KoopmanFitted {
            n_lift: nl,
            model: kind.to_string(),
            fit: fitted.report.clone(),
            fit_secs,
        };
        let model = model_of(scene, settings, fitted, basis);
        let per = per_trajectory(&model, tests, horizons, owns);
        out.rows.push(row(&done, &per));
        out.fits.push(done);
        out.scores.push(per);
        out.models.push((
            if kind == "dmdc" {
                "dmdc".to_string()
            } else {
                format!("nlift_{nl}")
            },
            model,
        ));
        if let Some(b) = &b {
            b.inc(1);
        }
    }
    if let Some(b) = b {
        b.finish_and_clear();
    }
    Ok(out)
}

/// The model of a fit on `basis`, with the provenance of the scene and the data settings.
fn model_of(
    scene: &Scene,
    settings: &KoopmanRmsdSettings,
    fitted: Fitted,
    basis: Basis,
) -> KoopmanModel {
    crate::koopman::model_from_fit(scene, &settings.data, fitted, basis)
}

/// Logs the Fig. 3-style comparison: the true state `x` (rad, rad/s) of one test trajectory
/// over `h` steps of `dt_secs` under inputs `u`, against each model's open-loop prediction.
fn record_comparison(
    rec: &mut Recorder,
    models: &[(String, KoopmanModel)],
    x: &[Real],
    u: &[Real],
    h: usize,
    dt_secs: Real,
) -> Result<(), RecordError> {
    let n = x.len() / (h + 1);
    let names = state_names(n);
    let labels: Vec<String> = models.iter().map(|(l, _)| l.clone()).collect();
    rec.send_blueprint(&Layout::koopman(&names, &labels))?;
    for (i, name) in names.iter().enumerate() {
        let truth: Vec<Real> = (0..=h).map(|k| x[k * n + i]).collect();
        rec.log_series(
            &format!("/koopman/{name}/truth"),
            &format!("{name} true"),
            [230, 230, 230],
            dt_secs,
            &truth,
        )?;
        for (j, (label, model)) in models.iter().enumerate() {
            let pred = model.predict(&x[..n], u);
            let series: Vec<Real> = (0..=h).map(|k| pred[k * n + i]).collect();
            rec.log_series(
                &format!("/koopman/{name}/{label}"),
                &format!("{name} {label}"),
                run_color(j),
                dt_secs,
                &series,
            )?;
        }
    }
    Ok(())
}

/// This shard's partial document: its test trajectories' `scores` (per model) with the fits
/// as the shared part.
fn partial_of(
    scene: &Scene,
    settings: &KoopmanRmsdSettings,
    shard: Shard,
    scores: &[Vec<[Real; 3]>],
    shared: KoopmanShared,
    started: Instant,
) -> Partial<KoopmanRmsdPlan, KoopmanJob> {
    let owned: Vec<usize> = (0..settings.tests).filter(|&t| shard.owns(t)).collect();
    let runs = owned
        .iter()
        .enumerate()
        .map(|(k, &index)| IndexedRun {
            index,
            result: KoopmanJob {
                rmsd: scores.iter().map(|per| per[k]).collect(),
            },
        })
        .collect();
    let wall_secs = started.elapsed().as_secs_f64();
    Partial::new(
        NAME,
        KoopmanRmsdPlan::of(&scene.name, settings),
        shard,
        settings.tests,
        wall_secs,
        runs,
        Vec::new(),
    )
    .with_shared(serde_json::to_value(shared).unwrap_or_default())
}

/// Merges the partial documents of every shard of one `koopman-rmsd` experiment into the
/// outcome the unsharded experiment gives (the fits, their times and the data time are
/// shard 0's; the wall time is the sum of the shards').
pub fn merge(
    parts: &[(PathBuf, serde_json::Value)],
) -> Result<KoopmanRmsdOutcome, ExperimentError> {
    let c = shard::collect::<KoopmanRmsdPlan, KoopmanJob>(parts)?;
    let shared: KoopmanShared = serde_json::from_value(c.shared).map_err(|e| {
        ExperimentError::Invalid(format!("shard 0's document has no valid fits: {e}"))
    })?;
    if c.runs.iter().any(|r| r.rmsd.len() != shared.fits.len()) {
        return Err(ExperimentError::Invalid(format!(
            "the shards' runs do not have one score per fitted model ({})",
            shared.fits.len()
        )));
    }
    let rows = shared
        .fits
        .iter()
        .enumerate()
        .map(|(m, fitted)| {
            let per: Vec<[Real; 3]> = c.runs.iter().map(|r| r.rmsd[m]).collect();
            row(fitted, &per)
        })
        .collect();
    let p = c.settings;
    Ok(KoopmanRmsdOutcome {
        settings: KoopmanRmsdSettings {
            data: crate::koopman::DataSettings {
                trajectories: p.trajectories,
                snapshots: p.snapshots,
                input_std_nm: p.input_std_nm,
                state_range: p.state_range,
                seed: p.seed,
                threads: None,
            },
            n_lifts: p.n_lifts,
            tests: p.tests,
            fit: FitSettings {
                rank_tolerance: p.rank_tolerance,
                ..FitSettings::default()
            },
            shard: None,
        },
        scene: p.scene,
        meta: c.meta,
        rows,
        horizon_steps: shared.horizon_steps,
        data_secs: shared.data_secs,
        total_secs: c.wall_secs,
        threads: 0,
        partial: None,
    })
}

/// What a `koopman-rmsd` shard shares in its partial document ([`Partial::shared`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct KoopmanShared {
    /// The fits, in row order.
    fits: Vec<KoopmanFitted>,
    /// Horizons in steps.
    horizon_steps: [usize; 3],
    /// Wall time generating the training data, seconds.
    data_secs: Real,
}

/// `q0, q1, …, qd0, qd1, …` for a state (q, q̇) of dimension n.
fn state_names(n: usize) -> Vec<String> {
    let dof = n / 2;
    (0..dof)
        .map(|i| format!("q{i}"))
        .chain((0..dof).map(|i| format!("qd{i}")))
        .collect()
}

impl Outcome for KoopmanRmsdOutcome {
    fn results(&self) -> Results {
        let s = &self.settings;
        Results::experiment(
            &self.scene,
            s.data.seed,
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "horizon_steps": self.horizon_steps,
                "trajectories": s.data.trajectories,
                "snapshots": s.data.snapshots,
                "tests": s.tests,
                "data_secs": self.data_secs,
                "total_secs": self.total_secs,
                "threads": self.threads,
            }),
        )
    }

    fn render_results(&self) -> String {
        let s = &self.settings;
        let paper = |r: &KoopmanRow, i: usize| {
            r.paper.map_or("—".to_string(), |p| format!("{:.4}", p[i]))
        };
        let table: &[Column<KoopmanRow>] = &[
            ("model", &|r| r.model.clone()),
            ("N_lift", &|r| r.n_lift.to_string()),
            ("0.15 s", &|r| format!("{:.4}", r.rmsd_0_15)),
            ("paper", &|r| paper(r, 0)),
            ("0.5 s", &|r| format!("{:.4}", r.rmsd_0_5)),
            ("paper", &|r| paper(r, 1)),
            ("2.0 s", &|r| format!("{:.4}", r.rmsd_2_0)),
            ("paper", &|r| paper(r, 2)),
            ("rank", &|r| {
                format!("{} / {}", r.fit.rank, r.fit.regressors)
            }),
            ("ρ(A)", &|r| format!("{:.5}", r.fit.spectral_radius)),
            ("fit s", &|r| format!("{:.2}", r.fit_secs)),
        ];
        format!(
            "koopman-rmsd on {}: {} × {} training pairs, {} test trajectories, horizons {:?} steps, seed {} ({:.1} s wall, data {:.2} s)\n{}RMSD per test trajectory = sqrt(mean over the horizon of ‖x − x̂‖²), x = (q, q̇) in rad and rad/s; mean over the test trajectories (medians in the JSON)\n",
            self.scene,
            s.data.trajectories,
            s.data.snapshots,
            s.tests,
            self.horizon_steps,
            s.data.seed,
            self.total_secs,
            self.data_secs,
            report::render_columns(table, &self.rows)
        )
    }

    outcome_fields!(meta, partial);
}
