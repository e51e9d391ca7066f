//! `experiment wang` — Wang et al. §4: `qmm_mpc` (TP polytope over the uncertainty) against
//! `qmm_mpc_nominal` (the paper's \[14\], no uncertainty) on the simulation and on the three
//! IRB120 tasks, and the vertex counts of the efficient (uniform design) and the classic TP
//! transformations (paper: 5 vs 162).

use super::{render_statements, Context, ExperimentError, Meta, Outcome};
use crate::control::{self, QmmMpc, QmmSettings};
use crate::math::Real;
use crate::report::{self, Column, Results, RunSummary};
use crate::scene::Scene;
use crate::sim::RunSpec;
use crate::telemetry::RunTrace;
use crate::tp::model::{classic_tp, efficient_tp, TpSettings};
use crate::tp::TransformationSpace;
use serde::Serialize;

/// The experiment's name: its subcommand, and `experiment` in its results.
pub const NAME: &str = "wang";

/// The scenes, in the paper's order.
pub const SCENES: [&str; 4] = [
    "wang_sim",
    "wang_irb120_task1",
    "wang_irb120_task2",
    "wang_irb120_task3",
];

/// The two controllers compared.
pub const CONTROLLERS: [&str; 2] = ["qmm_mpc", "qmm_mpc_nominal"];

/// The window of the oscillation figure: the last second, s.
pub const OSCILLATION_WINDOW_SECS: Real = 1.0;

/// One row of the results JSON table.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WangRow {
    /// Scene.
    pub scene: String,
    /// Controller (preset or kind name).
    pub controller: String,
    /// TP vertices the controller's LMIs use (one LMI (17) each).
    pub vertices: usize,
    /// ‖e‖ at the end, px.
    pub final_error_px: Real,
    /// Within the scene's tolerance at the end.
    pub converged: bool,
    /// Steps with a constraint violated (as in the run summary).
    pub constraint_violations: u32,
    /// Median controller step time, µs.
    pub step_time_us_median: Real,
    /// RMS of ‖e‖ over the last second, px.
    pub oscillation_px: Real,
}

/// RMS of ‖e‖ over the last `OSCILLATION_WINDOW_SECS` of a run, px.
pub fn oscillation_px(trace: &RunTrace) -> Real {
    let Some(end) = trace.rows.last().map(|r| r.sim_time_secs) else {
        return Real::NAN;
    };
    let tail: Vec<Real> = trace
        .rows
        .iter()
        .filter(|r| r.sim_time_secs > end - OSCILLATION_WINDOW_SECS)
        .map(|r| r.error_norm_px)
        .collect();
    (tail.iter().map(|e| e * e).sum::<Real>() / tail.len() as Real).sqrt()
}

/// The settings of the `qmm_mpc*` controller `resolved` names, and whether it is the nominal.
fn settings_of(resolved: &control::ResolvedController) -> Result<(QmmSettings, bool), String> {
    use control::ControllerKind;
    if !matches!(
        resolved.kind,
        ControllerKind::QmmMpc | ControllerKind::QmmMpcNominal
    ) {
        return Err(format!(
            "`{}` is a `{}`, not a qmm_mpc controller",
            resolved.name, resolved.kind
        ));
    }
    let settings: QmmSettings = resolved
        .settings
        .clone()
        .try_into()
        .map_err(|e: toml::de::Error| e.message().trim().to_string())?;
    Ok((settings, resolved.kind == ControllerKind::QmmMpcNominal))
}

/// The transformation space Ω that `resolved` uses on `scene` (defaults filled in).
pub fn omega(
    scene: &Scene,
    resolved: &control::ResolvedController,
) -> Result<TransformationSpace, String> {
    let (settings, nominal) = settings_of(resolved)?;
    settings.validate()?;
    let prior = crate::sim::prior_from_scene(scene);
    settings.validate_for_image(prior.image_size_px)?;
    Ok(settings.omega(&prior, nominal))
}

/// The `qmm_mpc*` controller `resolved` names, built for `scene` (its TP model included).
pub fn controller(scene: &Scene, resolved: &control::ResolvedController) -> Result<QmmMpc, String> {
    let (settings, nominal) = settings_of(resolved)?;
    let prior = crate::sim::prior_from_scene(scene);
    QmmMpc::new(&resolved.name, settings, nominal, prior).map_err(|e| e.to_string())
}

/// Number of TP vertices a `qmm_mpc*` run on `scene` uses (builds its model).
pub fn vertices(scene: &Scene, resolved: &control::ResolvedController) -> Result<usize, String> {
    controller(scene, resolved).map(|c| c.model().vertices.len())
}

/// The row of a finished run.
pub fn row(scene: &str, vertices: usize, trace: &RunTrace, summary: &RunSummary) -> WangRow {
    WangRow {
        scene: scene.to_string(),
        controller: trace.run_name.clone(),
        vertices,
        final_error_px: trace.final_error_px,
        converged: summary.converged,
        constraint_violations: summary.constraint_violations,
        step_time_us_median: summary.step_time_us.median,
        oscillation_px: oscillation_px(trace),
    }
}

/// The paper's claims against our rows: (statement, ours).
pub fn statements(
    rows: &[WangRow],
    tp_vertices: usize,
    classic_vertices: usize,
) -> Vec<(String, String)> {
    let find = |scene: &str, c: &str| rows.iter().find(|r| r.scene == scene && r.controller == c);
    let mut out = vec![(
        "U_200(200^5) gives 5 vertices; the classic TP gives 3·3·2·3·3 = 162".to_string(),
        format!("{tp_vertices} vertices (uniform design), {classic_vertices} (classic full grid)"),
    )];
    if let (Some(q), Some(n)) = (
        find("wang_sim", "qmm_mpc"),
        find("wang_sim", "qmm_mpc_nominal"),
    ) {
        out.push((
            "wang_sim: the robust MPC converges despite Â at the uncertainty bound, with less oscillation near the goal than [14]".to_string(),
            format!(
                "qmm_mpc final {:.2} px, oscillation {:.2} px; qmm_mpc_nominal final {:.2} px, oscillation {:.2} px ({})",
                q.final_error_px,
                q.oscillation_px,
                n.final_error_px,
                n.oscillation_px,
                if q.oscillation_px < n.oscillation_px { "less: reproduced" } else { "not less: not reproduced" }
            ),
        ));
    }
    let irb: Vec<&WangRow> = rows
        .iter()
        .filter(|r| r.scene.starts_with("wang_irb120") && r.controller == "qmm_mpc")
        .collect();
    if !irb.is_empty() {
        out.push((
            "IRB120 tasks 1-3: every task completes".to_string(),
            irb.iter()
                .map(|r| {
                    format!(
                        "{}: {} at {:.2} px, {} violations",
                        r.scene,
                        if r.converged {
                            "converged"
                        } else {
                            "NOT converged"
                        },
                        r.final_error_px,
                        r.constraint_violations
                    )
                })
                .collect::<Vec<_>>()
                .join("; "),
        ));
    }
    out
}

/// Settings of the experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct WangSettings {
    /// Scenes (bundled names or paths). Default: [`SCENES`].
    pub scenes: Vec<String>,
    /// Simulated seconds per run. Default: each scene's `task.duration_secs`.
    pub duration_secs: Option<Real>,
    /// Seed of the pixel noise. Default 1.
    pub seed: u64,
}

impl Default for WangSettings {
    fn default() -> Self {
        Self {
            scenes: SCENES.iter().map(|s| s.to_string()).collect(),
            duration_secs: None,
            seed: 1,
        }
    }
}

/// The experiment's result.
#[derive(Debug)]
pub struct WangOutcome {
    /// One row per scene and controller.
    pub rows: Vec<WangRow>,
    /// The paper's claims beside ours.
    pub statements: Vec<(String, String)>,
    /// Vertices of the efficient TP model on the paper's Ω (paper: 5).
    pub tp_vertices: usize,
    /// Vertices of the classic full-grid TP model (paper: 162).
    pub classic_vertices: usize,
    /// Every run's summary.
    pub summaries: Vec<RunSummary>,
    /// The scenes run.
    pub scenes: Vec<String>,
    /// Seed used.
    pub seed: u64,
    /// Notes, interruption, recordings (one per scene: `X.rrd` → `X-<scene>.rrd`).
    pub meta: Meta,
}

/// Runs [`CONTROLLERS`] on each scene (one session and recording per scene) and counts the
/// TP vertices of both transformations.
pub fn run(ctx: &Context, settings: &WangSettings) -> Result<WangOutcome, ExperimentError> {
    if let Some(d) = settings.duration_secs {
        super::check_duration("duration", d)?;
    }
    if settings.scenes.is_empty() {
        return Err(ExperimentError::Invalid("no scene to run".into()));
    }
    // Every scene and controller is checked (and built: the TP model gives the row's
    // vertex count) before the first run.
    let mut planned = Vec::new();
    for name in &settings.scenes {
        let scene = ctx.load_scene(name)?;
        let mut runs = Vec::new();
        let mut vertex_counts = Vec::new();
        for kind in CONTROLLERS {
            let resolved = control::resolve(kind, &scene.controller_presets)?;
            let controller = controller(&scene, &resolved)
                .map_err(|m| ExperimentError::Invalid(format!("{kind}: {m}")))?;
            vertex_counts.push(controller.model().vertices.len());
            let spec = RunSpec {
                controller: resolved,
                seed: settings.seed,
                duration_secs: settings.duration_secs.unwrap_or(scene.task.duration_secs),
            };
            let controller: Box<dyn control::Controller> = Box::new(controller);
            runs.push((spec, controller));
        }
        planned.push((scene, runs, vertex_counts));
    }
    let omega = TransformationSpace::wang_simulation();
    let tp_vertices = efficient_tp(&omega, &TpSettings::default())
        .map_err(ExperimentError::Runtime)?
        .vertices
        .len();
    let classic_vertices = classic_tp(&omega, 7).vertex_count;
    let mut meta = Meta::of(ctx);
    let mut rows = Vec::new();
    let mut summaries = Vec::new();
    for (scene, runs, vertex_counts) in planned {
        if ctx.stopped() {
            break;
        }
        let part = ctx.part_file(&scene.name);
        let recorder =
            ctx.open_recorder(&format!("{} · Wang et al.", scene.name), part, &mut meta)?;
        let mut outcome = report::run_session(&scene, runs, recorder, ctx.stop, ctx.progress);
        for (trace, vertices) in outcome.traces.iter().zip(&vertex_counts) {
            let summary = report::summarize(trace);
            rows.push(row(&scene.name, *vertices, trace, &summary));
            summaries.push(summary);
        }
        meta.absorb(&mut outcome);
    }
    meta.interrupted = ctx.stopped();
    Ok(WangOutcome {
        statements: statements(&rows, tp_vertices, classic_vertices),
        rows,
        tp_vertices,
        classic_vertices,
        summaries,
        scenes: settings.scenes.clone(),
        seed: settings.seed,
        meta,
    })
}

impl Outcome for WangOutcome {
    fn results(&self) -> Results {
        Results::experiment_with_runs(
            &self.scenes.join("+"),
            self.seed,
            self.summaries.clone(),
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "tp_vertices": {"uniform_design": self.tp_vertices, "classic": self.classic_vertices,
                                "paper_uniform_design": 5, "paper_classic": 162},
                "oscillation_window_secs": OSCILLATION_WINDOW_SECS,
                "statements": super::statements_json(&self.statements),
            }),
        )
    }

    fn render_results(&self) -> String {
        let table: &[Column<WangRow>] = &[
            ("scene", &|r| r.scene.clone()),
            ("controller", &|r| r.controller.clone()),
            ("vertices", &|r| r.vertices.to_string()),
            ("final px", &|r| format!("{:.2}", r.final_error_px)),
            ("converged", &|r| {
                if r.converged { "yes" } else { "no" }.to_string()
            }),
            ("violations", &|r| r.constraint_violations.to_string()),
            ("step µs med", &|r| format!("{:.0}", r.step_time_us_median)),
            ("oscillation px", &|r| format!("{:.2}", r.oscillation_px)),
        ];
        format!(
            "{}\n{}",
            report::render_columns(table, &self.rows),
            render_statements(&self.statements)
        )
    }

    outcome_fields!(meta);
}
