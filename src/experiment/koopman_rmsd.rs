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

use super::{Context, ExperimentError, Meta, Outcome};
use crate::koopman::{
    fit, generate_until, test_set_until, Basis, DataSettings, FitReport, FitSettings, KoopmanModel,
    Provenance, Stepper, TestSet,
};
use crate::math::Real;
use crate::record::{run_color, Layout, RecordError};
use crate::report::{self, Results};
use crate::scene::Scene;
use serde::Serialize;
use std::time::Instant;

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
}

impl Default for KoopmanRmsdSettings {
    fn default() -> Self {
        Self {
            data: DataSettings::default(),
            n_lifts: PAPER_TABLE_2.iter().map(|(n, _)| *n).collect(),
            tests: 1000,
            fit: FitSettings::default(),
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
}

/// Mean and median of the per-trajectory RMSD at each horizon.
fn score(model: &KoopmanModel, tests: &TestSet, horizons: &[usize; 3]) -> ([Real; 3], [Real; 3]) {
    let n = model.state_dim();
    let m = model.input_dim();
    let h_max = tests.horizon;
    let count = tests.x0.len() / n;
    let mut per: [Vec<Real>; 3] = Default::default();
    for t in 0..count {
        let x0 = &tests.x0[t * n..(t + 1) * n];
        let u = &tests.u[t * h_max * m..(t + 1) * h_max * m];
        let truth = &tests.x[t * (h_max + 1) * n..(t + 1) * (h_max + 1) * n];
        let pred = model.predict(x0, u);
        let mut sq = 0.0;
        let mut k_done = 0;
        for (hi, &h) in horizons.iter().enumerate() {
            for k in k_done + 1..=h {
                sq += (0..n)
                    .map(|i| (truth[k * n + i] - pred[k * n + i]).powi(2))
                    .sum::<Real>();
            }
            k_done = h;
            per[hi].push((sq / h as Real).sqrt());
        }
    }
    let stats = |v: &mut Vec<Real>| {
        let mean = v.iter().sum::<Real>() / v.len().max(1) as Real;
        v.sort_by(|a, b| a.total_cmp(b));
        (mean, v.get(v.len() / 2).copied().unwrap_or(Real::NAN))
    };
    let mut mean = [0.0; 3];
    let mut median = [0.0; 3];
    for i in 0..3 {
        (mean[i], median[i]) = stats(&mut per[i]);
    }
    (mean, median)
}

/// Runs the experiment; with `recorder`, logs a Fig. 3-style comparison: the true q and q̇ of
/// test trajectory 0 over 2 s against each model's open-loop prediction.
pub fn run(
    ctx: &Context,
    scene: &Scene,
    settings: &KoopmanRmsdSettings,
) -> Result<KoopmanRmsdOutcome, ExperimentError> {
    let invalid = ExperimentError::Invalid;
    settings.data.validate().map_err(invalid)?;
    if settings.tests == 0 || settings.n_lifts.is_empty() {
        return Err(invalid("need ≥ 1 test trajectory and ≥ 1 N_lift".into()));
    }
    let started = Instant::now();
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
    let dt = scene.task.dt_secs;
    let horizons = HORIZONS_SECS.map(|h| ((h / dt).round() as usize).max(1));
    let mut meta = Meta::default();
    let recorder = ctx.open_recorder(&format!("{} · koopman-rmsd", scene.name), None, &mut meta)?;
    let bar = |len: usize, what: &str| ctx.progress_bar(len as u64, what);
    let b = bar(settings.data.trajectories, "training trajectories");
    let t0 = Instant::now();
    let data = generate_until(&stepper, &settings.data, b.as_ref(), Some(ctx.stop));
    let data_secs = t0.elapsed().as_secs_f64();
    if let Some(b) = b {
        b.finish_and_clear();
    }
    let b = bar(settings.tests, "test trajectories");
    let tests = match &data {
        Some(_) => test_set_until(
            &stepper,
            &settings.data,
            settings.tests,
            horizons[2],
            b.as_ref(),
            Some(ctx.stop),
        ),
        None => None,
    };
    if let Some(b) = b {
        b.finish_and_clear();
    }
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
        });
    };

    let mut models: Vec<(String, KoopmanModel)> = Vec::new();
    let mut rows = Vec::new();
    let mut bases: Vec<(usize, &str, Basis)> = settings
        .n_lifts
        .iter()
        .map(|&nl| {
            Basis::thin_plate_seeded(n, nl, 1.0, settings.data.seed)
                .map(|b| (nl, "koopman", b))
                .map_err(invalid)
        })
        .collect::<Result<_, _>>()?;
    bases.push((n, "dmdc", Basis::StateOnly { state_dim: n }));
    let b = bar(bases.len(), "fits");
    for (nl, kind, basis) in bases {
        if ctx.stopped() {
            break;
        }
        let t = Instant::now();
        let fitted = fit(&data, &basis, &settings.fit);
        let fit_secs = t.elapsed().as_secs_f64();
        let model = KoopmanModel {
            provenance: Provenance {
                scene: scene.name.clone(),
                robot_kind: scene.robot.kind().to_string(),
                dof: scene.robot.dof(),
                dt_secs: dt,
                substeps: scene.task.substeps,
                seed: settings.data.seed,
                basis_seed: settings.data.seed,
                trajectories: settings.data.trajectories,
                snapshots: settings.data.snapshots,
                input_std_nm: settings.data.input_std_nm,
                state_range: settings.data.state_range,
                fit: fitted.report.clone(),
                servoscope_version: env!("CARGO_PKG_VERSION").to_string(),
            },
            basis,
            a: fitted.a,
            b: fitted.b,
        };
        let (mean, median) = score(&model, &tests, &horizons);
        rows.push(KoopmanRow {
            n_lift: nl,
            model: kind.to_string(),
            rmsd_0_15: mean[0],
            rmsd_0_5: mean[1],
            rmsd_2_0: mean[2],
            median,
            paper: (kind == "koopman")
                .then(|| {
                    PAPER_TABLE_2
                        .iter()
                        .find(|(p, _)| *p == nl)
                        .map(|(_, v)| *v)
                })
                .flatten(),
            fit: fitted.report,
            fit_secs,
        });
        models.push((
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

    if let Some(mut rec) = recorder {
        let h = horizons[2];
        let x = &tests.x[..(h + 1) * n];
        let u = &tests.u[..h * stepper.input_dim()];
        let names = state_names(n);
        let labels: Vec<String> = models.iter().map(|(l, _)| l.clone()).collect();
        let result = (|| -> Result<(), RecordError> {
            rec.send_blueprint(&Layout::koopman(&names, &labels))?;
            for (i, name) in names.iter().enumerate() {
                let truth: Vec<Real> = (0..=h).map(|k| x[k * n + i]).collect();
                rec.log_series(
                    &format!("/koopman/{name}/truth"),
                    &format!("{name} true"),
                    [230, 230, 230],
                    dt,
                    &truth,
                )?;
                for (j, (label, model)) in models.iter().enumerate() {
                    let pred = model.predict(&x[..n], u);
                    let series: Vec<Real> = (0..=h).map(|k| pred[k * n + i]).collect();
                    rec.log_series(
                        &format!("/koopman/{name}/{label}"),
                        &format!("{name} {label}"),
                        run_color(j),
                        dt,
                        &series,
                    )?;
                }
            }
            Ok(())
        })();
        meta.record_failed(result.err());
        meta.keep_open(Some(rec));
    }
    if let Some(r) = rows.iter().find(|r| r.fit.spectral_radius > 1.0) {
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
    Ok(KoopmanRmsdOutcome {
        scene: scene.name.clone(),
        settings: settings.clone(),
        meta,
        rows,
        horizon_steps: horizons,
        data_secs,
        total_secs: started.elapsed().as_secs_f64(),
        threads,
    })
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
                "experiment": "koopman-rmsd",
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

    fn render(&self) -> String {
        let s = &self.settings;
        let paper = |r: &KoopmanRow, i: usize| {
            r.paper.map_or("—".to_string(), |p| format!("{:.4}", p[i]))
        };
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| {
                vec![
                    r.model.clone(),
                    r.n_lift.to_string(),
                    format!("{:.4}", r.rmsd_0_15),
                    paper(r, 0),
                    format!("{:.4}", r.rmsd_0_5),
                    paper(r, 1),
                    format!("{:.4}", r.rmsd_2_0),
                    paper(r, 2),
                    format!("{} / {}", r.fit.rank, r.fit.regressors),
                    format!("{:.5}", r.fit.spectral_radius),
                    format!("{:.2}", r.fit_secs),
                ]
            })
            .collect();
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
            report::render(
                &[
                    "model", "N_lift", "0.15 s", "paper", "0.5 s", "paper", "2.0 s", "paper",
                    "rank", "ρ(A)", "fit s"
                ],
                &rows
            )
        )
    }

    fn meta(&self) -> &Meta {
        &self.meta
    }

    fn meta_mut(&mut self) -> &mut Meta {
        &mut self.meta
    }
}
