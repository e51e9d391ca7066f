//! `run` and `compare`: one or several controllers on one scene, the same seed and noise,
//! each in its own simulation thread, side by side in one recording. `run` is a comparison
//! of one.

use super::{check_duration, Context, ExperimentError, Meta, Outcome};
use crate::control;
use crate::report::{self, Results, RunSummary};
use crate::scene::Scene;
use crate::sim::{self, RunSpec};
use crate::telemetry::{Moment, RunTrace};

/// Which controllers a session runs.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Selection {
    /// The scene's `default_controller`.
    #[default]
    Default,
    /// Every preset of the scene and every applicable kind (except `none` and the oracle
    /// baselines).
    Applicable,
    /// These controller or preset names.
    Named(Vec<String>),
}

/// Settings of a session.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionSettings {
    /// The controllers. Default: the scene's default controller.
    pub selection: Selection,
    /// Seed of the image noise. Default: the scene's `task.seed`.
    pub seed: Option<u64>,
    /// Simulated seconds. Default: the scene's `task.duration_secs`.
    pub duration_secs: Option<f64>,
    /// Image-Jacobian estimator for every controller that takes one (`analytic`, `kf`,
    /// `arkf`, `broyden`); the run is then named `<controller>_<estimator>`. Default: each
    /// controller's own.
    pub estimator: Option<String>,
}

/// What a session produced.
#[derive(Debug)]
pub struct SessionReport {
    /// Scene name.
    pub scene: String,
    /// The scene's tolerance, px.
    pub tolerance_px: f64,
    /// Seed used.
    pub seed: u64,
    /// One summary per run, in the order asked.
    pub summaries: Vec<RunSummary>,
    /// One trace per run.
    pub traces: Vec<RunTrace>,
    /// The moments that matter in each run ("what went wrong"), in run order.
    pub moments: Vec<(String, Vec<Moment>)>,
    /// Notes, interruption, recordings.
    pub meta: Meta,
}

/// The run specs of a session: names resolved, duplicates rejected, the estimator applied.
pub fn plan(scene: &Scene, settings: &SessionSettings) -> Result<Vec<RunSpec>, ExperimentError> {
    let names = match &settings.selection {
        Selection::Default => vec![scene.default_controller.clone()],
        Selection::Applicable => control::applicable(
            &scene.controller_presets,
            &control::Kinematics::new(scene.robot.clone()),
        ),
        Selection::Named(names) => names.clone(),
    };
    if names.is_empty() {
        return Err(ExperimentError::Invalid(
            "no controller to run (name one with --controller/--controllers)".into(),
        ));
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(dup) = names.iter().find(|n| !seen.insert(n.as_str())) {
        return Err(ExperimentError::Invalid(format!(
            "controller `{dup}` is named twice; each run needs its own name (declare a preset)"
        )));
    }
    let seed = settings.seed.unwrap_or(scene.task.seed);
    let duration_secs = settings.duration_secs.unwrap_or(scene.task.duration_secs);
    check_duration("--duration", duration_secs)?;
    scene.check_disturbances_end(duration_secs)?;
    names
        .iter()
        .map(|name| -> Result<RunSpec, ExperimentError> {
            let mut resolved = control::resolve(name, &scene.controller_presets)?;
            if let Some(estimator) = &settings.estimator {
                resolved = resolved.with_estimator(estimator)?;
            }
            Ok(RunSpec {
                controller: resolved,
                seed,
                duration_secs,
            })
        })
        .collect()
}

/// The run names `settings` gives on `scene` (for naming the default recording file before
/// the run).
pub fn run_names(
    scene: &Scene,
    settings: &SessionSettings,
) -> Result<Vec<String>, ExperimentError> {
    Ok(plan(scene, settings)?
        .into_iter()
        .map(|s| s.controller.name)
        .collect())
}

/// Builds every controller (all input errors surface here, before the recording is opened),
/// then runs them in parallel into one recording.
pub fn run(
    ctx: &Context,
    scene: &Scene,
    settings: &SessionSettings,
) -> Result<SessionReport, ExperimentError> {
    let scene = &ctx.scene(scene)?;
    let specs = plan(scene, settings)?;
    let mut meta = Meta::of(ctx);
    let seed = specs.first().map_or(scene.task.seed, |s| s.seed);
    let mut runs = Vec::with_capacity(specs.len());
    for spec in specs {
        let (controller, notes) = sim::prepare_controller(scene, &spec)?;
        meta.notes.extend(notes);
        runs.push((spec, controller));
    }
    let names: Vec<String> = runs
        .iter()
        .map(|(s, _)| s.controller.name.clone())
        .collect();
    let recorder = ctx.open_recorder(
        &format!("{} · {}", scene.name, names.join(" vs ")),
        None,
        &mut meta,
    )?;
    let mut outcome = report::run_session(scene, runs, recorder, ctx.stop, ctx.progress);
    meta.absorb(&mut outcome);
    meta.interrupted = ctx.stopped();
    Ok(SessionReport {
        scene: scene.name.clone(),
        tolerance_px: scene.task.tolerance_px,
        seed,
        summaries: outcome.traces.iter().map(report::summarize).collect(),
        moments: outcome
            .traces
            .iter()
            .map(|t| t.run_name.clone())
            .zip(std::mem::take(&mut outcome.moments))
            .collect(),
        traces: outcome.traces,
        meta,
    })
}

impl Outcome for SessionReport {
    fn results(&self) -> Results {
        Results {
            scene: self.scene.clone(),
            seed: self.seed,
            runs: self.summaries.clone(),
            table: Vec::new(),
            details: None,
        }
    }

    fn render_results(&self) -> String {
        let mut out = format!(
            "scene {} (seed {}, tolerance {} px)\n",
            self.scene, self.seed, self.tolerance_px
        );
        out.push_str(&report::summary_table(&self.summaries));
        out.push_str(&report::render_moments(&self.moments));
        let recoveries: Vec<(String, Vec<report::DisturbanceRecovery>)> = self
            .summaries
            .iter()
            .map(|s| (s.controller.clone(), s.disturbances.clone()))
            .collect();
        out.push_str(&report::render_recoveries(&recoveries));
        for t in &self.traces {
            let sim_secs = t.rows.len() as f64 * t.dt_secs;
            out.push_str(&format!(
                "{}: {:.1} s simulated in {:.2} s wall ({:.0}× real time)\n",
                t.run_name,
                sim_secs,
                t.wall_time_secs,
                sim_secs / t.wall_time_secs.max(1e-9)
            ));
        }
        out
    }

    outcome_fields!(meta);
}
