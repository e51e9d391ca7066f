//! `experiment table4` — Han 2024 Table 4: the controllers of §5.3 on `han2024_2dof`, run
//! side by side (one session, one recording with the comparison layout), each row beside
//! the paper's final error and computation time per step. Method (c) and the NMPC on the
//! true model are oracle baselines (they know the true dynamics; the NMPC also the camera).

use super::{Context, ExperimentError, Meta, Outcome};
use crate::control;
use crate::report::{self, Column, Results, RunSummary};
use crate::sim::{self, RunSpec};
use serde::Serialize;

/// The experiment's name: its subcommand, and `experiment` in its results.
pub const NAME: &str = "table4";

/// The paper's (final error px, ms per step) for a row, when it reports one.
pub type PaperValues = Option<(f64, f64)>;

/// The controllers of the table: kind, the paper's values, what it is.
pub const ROWS: [(&str, PaperValues, &str); 7] = [
    ("kin_mpc", Some((7.37, 0.5)), "(a) kinematic MPC"),
    ("kin_mpc_pid", Some((8.95, 1.4)), "(b) kinematic MPC + PID"),
    (
        "kin_mpc_nmpc",
        Some((18.36, 1578.0)),
        "(c) kinematic MPC + dynamic NMPC",
    ),
    (
        "arkf_kmpc",
        Some((3.78, 0.9)),
        "ARKF-KMPC (the paper's method)",
    ),
    ("arkf_kmpc_of", None, "ARKF-KMPC, offset-free (ours)"),
    ("kf_kmpc", None, "KF-KMPC (ours: the estimator's effect)"),
    (
        "nmpc_true_model",
        Some((2.72, 5420.0)),
        "NMPC on the true model (oracle)",
    ),
];

/// One row of the results JSON table.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Table4Row {
    /// Controller.
    pub controller: String,
    /// What it is.
    pub method: String,
    /// ‖e‖ after the run, px (null when not run).
    pub final_error_px: Option<f64>,
    /// Median controller step time, µs.
    pub step_time_us_median: Option<f64>,
    /// 99th percentile step time, µs.
    pub step_time_us_p99: Option<f64>,
    /// Steps with a hard-constraint violation.
    pub constraint_violations: Option<u32>,
    /// Within the 4 px tolerance at the end.
    pub converged: Option<bool>,
    /// The paper's final error, px.
    pub paper_final_error_px: Option<f64>,
    /// The paper's time per step, ms (MATLAB, 2.6 GHz i5).
    pub paper_step_ms: Option<f64>,
}

/// Settings of the experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Table4Settings {
    /// Seed of the pixel noise. Default 1.
    pub seed: u64,
    /// Simulated seconds per run. Default: the scene's (6 s, the paper's).
    pub duration_secs: Option<f64>,
}

impl Default for Table4Settings {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_secs: None,
        }
    }
}

/// The experiment's result.
#[derive(Debug)]
pub struct Table4Outcome {
    /// Scene name.
    pub scene: String,
    /// Seed used.
    pub seed: u64,
    /// The scene's tolerance, px.
    pub tolerance_px: f64,
    /// One row per controller of [`ROWS`].
    pub rows: Vec<Table4Row>,
    /// The run summaries.
    pub summaries: Vec<RunSummary>,
    /// Notes, interruption, recording.
    pub meta: Meta,
}

/// Runs the controllers of [`ROWS`] on `han2024_2dof` side by side (one recording).
pub fn run(ctx: &Context, settings: &Table4Settings) -> Result<Table4Outcome, ExperimentError> {
    let scene = ctx.load_scene("han2024_2dof")?;
    let duration_secs = settings.duration_secs.unwrap_or(scene.task.duration_secs);
    super::check_duration("duration", duration_secs)?;
    let mut meta = Meta::of(ctx);
    let mut runs = Vec::new();
    for (kind, _, _) in ROWS {
        let spec = RunSpec {
            controller: control::resolve(kind, &scene.controller_presets)?,
            seed: settings.seed,
            duration_secs,
        };
        let (controller, notes) = sim::prepare_controller(&scene, &spec)?;
        meta.notes.extend(notes);
        runs.push((spec, controller));
    }
    let recorder = ctx.open_recorder(&format!("{} · Table 4", scene.name), None, &mut meta)?;
    let mut outcome = report::run_session(&scene, runs, recorder, ctx.stop, ctx.progress);
    meta.absorb(&mut outcome);
    meta.interrupted = ctx.stopped();
    let summaries: Vec<RunSummary> = outcome.traces.iter().map(report::summarize).collect();
    let rows = ROWS
        .iter()
        .map(|(kind, paper, method)| {
            let s = summaries.iter().find(|s| s.controller == *kind);
            Table4Row {
                controller: kind.to_string(),
                method: method.to_string(),
                final_error_px: s.map(|s| s.final_error_px),
                step_time_us_median: s.map(|s| s.step_time_us.median),
                step_time_us_p99: s.map(|s| s.step_time_us.p99),
                constraint_violations: s.map(|s| s.constraint_violations),
                converged: s.map(|s| s.converged),
                paper_final_error_px: paper.map(|p| p.0),
                paper_step_ms: paper.map(|p| p.1),
            }
        })
        .collect();
    Ok(Table4Outcome {
        scene: scene.name.clone(),
        seed: settings.seed,
        tolerance_px: scene.task.tolerance_px,
        rows,
        summaries,
        meta,
    })
}

impl Outcome for Table4Outcome {
    fn results(&self) -> Results {
        Results::experiment_with_runs(
            &self.scene.clone(),
            self.seed,
            self.summaries.clone(),
            &self.rows,
            serde_json::json!({ "experiment": NAME }),
        )
    }

    fn render_results(&self) -> String {
        let opt = |v: Option<f64>, digits: usize| {
            v.map_or("—".to_string(), |v| format!("{v:.digits$}"))
        };
        let table: &[Column<Table4Row>] = &[
            ("controller", &|r| r.controller.clone()),
            ("method", &|r| r.method.clone()),
            ("final px", &|r| opt(r.final_error_px, 3)),
            ("paper px", &|r| opt(r.paper_final_error_px, 2)),
            ("step µs med", &|r| opt(r.step_time_us_median, 0)),
            ("p99", &|r| opt(r.step_time_us_p99, 0)),
            ("paper µs", &|r| opt(r.paper_step_ms.map(|ms| ms * 1e3), 0)),
            ("violations", &|r| {
                r.constraint_violations
                    .map_or("—".into(), |v| v.to_string())
            }),
            ("converged", &|r| {
                r.converged.map_or(
                    "not run".into(),
                    |c| {
                        if c {
                            "yes".into()
                        } else {
                            "no".into()
                        }
                    },
                )
            }),
        ];
        format!(
            "Table 4 on {} (seed {}, tolerance {} px)\n{}",
            self.scene,
            self.seed,
            self.tolerance_px,
            report::render_columns(table, &self.rows)
        )
    }

    outcome_fields!(meta);
}
