//! `experiment he2022` — He 2022 Figs. 8 and 10–12: `vsc`, `vsc_im` and `vsc_qn` on both
//! tasks, and sweeps of `vsc_im`'s window length l and learning rate η. Each row carries the
//! time until ‖e‖ < ε (ε = 5 px, the paper's), the final error, the largest commanded camera
//! speed and the slowest controller step.

use super::shard::{self, IndexedRun, Partial, Shard};
use super::{render_statements, Context, ExperimentError, Meta, Outcome};
use crate::camera::PixelNoise;
use crate::control::{self, ResolvedController};
use crate::math::Real;
use crate::report::{self, Column, Results, RunSummary};
use crate::scene::Scene;
use crate::sim::{self, RunSpec};
use crate::telemetry::RunTrace;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The experiment's name: its subcommand, and `experiment` in its results and partial documents.
pub const NAME: &str = "he2022";

/// The two tasks, in the paper's order.
pub const TASKS: [&str; 2] = ["he2022_task1", "he2022_task2"];

/// The controllers of Fig. 8 (`vsc_dij` in our reduced form, see `control::vsc`).
pub const CONTROLLERS: [&str; 4] = ["vsc", "vsc_im", "vsc_qn", "vsc_dij"];

/// ε of the paper: the error norm counted as "reached", px.
pub const EPS_PX: Real = 5.0;

/// A swept `vsc_im` setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sweep {
    /// Window length l.
    Window(Vec<usize>),
    /// Learning rate η.
    LearningRate(Vec<Real>),
}

impl Sweep {
    /// Parses `l=2,6,8` or `eta=0.01,0.02`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (key, values) = text
            .split_once('=')
            .ok_or_else(|| format!("`{text}`: expected KEY=V1,V2,... with KEY l or eta"))?;
        let parts: Vec<&str> = values.split(',').map(str::trim).collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(format!("`{text}`: empty value"));
        }
        match key.trim() {
            "l" => parts
                .iter()
                .map(|p| match p.parse::<usize>() {
                    Ok(v) if v >= 1 => Ok(v),
                    _ => Err(format!("`{text}`: l must be an integer ≥ 1, got `{p}`")),
                })
                .collect::<Result<_, _>>()
                .map(Sweep::Window),
            "eta" => parts
                .iter()
                .map(|p| match p.parse::<Real>() {
                    Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
                    _ => Err(format!("`{text}`: eta must be a number ≥ 0, got `{p}`")),
                })
                .collect::<Result<_, _>>()
                .map(Sweep::LearningRate),
            other => Err(format!(
                "`{text}`: unknown sweep key `{other}` (valid: l, eta)"
            )),
        }
    }

    /// (run name suffix, label like `l=8`, settings key, value) per swept value.
    fn points(&self) -> Vec<(String, String, &'static str, toml::Value)> {
        match self {
            Sweep::Window(ls) => ls
                .iter()
                .map(|l| {
                    (
                        format!("l{l}"),
                        format!("l={l}"),
                        "window",
                        toml::Value::Integer(*l as i64),
                    )
                })
                .collect(),
            Sweep::LearningRate(etas) => etas
                .iter()
                .map(|e| {
                    (
                        format!("eta{e}"),
                        format!("eta={e}"),
                        "learning_rate",
                        toml::Value::Float(*e),
                    )
                })
                .collect(),
        }
    }
}

/// One run of the experiment: the resolved controller and the sweep label (None for the
/// Fig. 8 comparison at the paper's settings).
pub fn runs(
    scene: &Scene,
    sweeps: &[Sweep],
) -> Result<Vec<(ResolvedController, Option<String>)>, control::ControlError> {
    let mut out = Vec::new();
    for kind in CONTROLLERS {
        out.push((control::resolve(kind, &scene.controller_presets)?, None));
    }
    for sweep in sweeps {
        for (suffix, label, key, value) in sweep.points() {
            let mut c = control::resolve("vsc_im", &scene.controller_presets)?;
            c.name = format!("vsc_im_{suffix}");
            c.settings.insert(key.to_string(), value);
            if out
                .iter()
                .all(|(o, _): &(ResolvedController, _)| o.name != c.name)
            {
                out.push((c, Some(label)));
            }
        }
    }
    Ok(out)
}

/// One row of the results JSON table.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct He2022Row {
    /// Scene (`he2022_task1` or `he2022_task2`).
    pub task: String,
    /// Controller kind.
    pub controller: String,
    /// The swept setting (`l=8`, `eta=0.02`), null for the comparison at the paper's
    /// settings.
    pub sweep: Option<String>,
    /// First time ‖e‖ < ε (5 px), s; null if never.
    pub time_to_eps_secs: Option<Real>,
    /// ‖e‖ at the end, px.
    pub final_error_px: Real,
    /// Largest commanded camera linear speed ‖v‖, m/s.
    pub max_camera_speed: Real,
    /// Largest commanded camera angular speed ‖ω‖, rad/s.
    pub max_camera_angular_speed: Real,
    /// Slowest controller step, µs.
    pub step_time_us_max: Real,
    /// Within the scene's tolerance at the end.
    pub converged: bool,
}

/// The row of a finished run.
pub fn row(task: &str, kind: &str, sweep: Option<String>, trace: &RunTrace) -> He2022Row {
    let time_to_eps_secs = trace
        .rows
        .iter()
        .find(|r| r.error_norm_px < EPS_PX)
        .map(|r| r.sim_time_secs);
    let norm3 = |t: &[Real]| (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    let (mut v_max, mut w_max): (Real, Real) = (0.0, 0.0);
    for t in trace.rows.iter().filter_map(|r| r.camera_twist) {
        v_max = v_max.max(norm3(&t[0..3]));
        w_max = w_max.max(norm3(&t[3..6]));
    }
    He2022Row {
        task: task.to_string(),
        controller: kind.to_string(),
        sweep,
        time_to_eps_secs,
        final_error_px: trace.final_error_px,
        max_camera_speed: v_max,
        max_camera_angular_speed: w_max,
        step_time_us_max: trace
            .rows
            .iter()
            .map(|r| r.step_time_us)
            .fold(0.0, Real::max),
        converged: trace.final_error_px <= trace.tolerance_px,
    }
}

/// The paper's statements checked against our rows: (statement, ours).
pub fn statements(rows: &[He2022Row]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let t = |task: &str, c: &str, sweep: Option<&str>| {
        rows.iter()
            .find(|r| r.task == task && r.controller == c && r.sweep.as_deref() == sweep)
            .and_then(|r| r.time_to_eps_secs)
    };
    let tasks: Vec<String> = {
        let mut v: Vec<String> = rows.iter().map(|r| r.task.clone()).collect();
        v.dedup();
        v
    };
    for task in &tasks {
        let times: Vec<(String, Option<Real>)> = CONTROLLERS
            .iter()
            .map(|c| (c.to_string(), t(task, c, None)))
            .collect();
        let fastest = times
            .iter()
            .filter_map(|(c, t)| t.map(|t| (c.clone(), t)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        out.push((
            format!("{task}: VSC-IM reaches ε first (Fig. 8)"),
            match fastest {
                Some((c, secs)) => format!(
                    "fastest {c} at {secs:.2} s ({})",
                    times
                        .iter()
                        .map(|(c, t)| format!(
                            "{c} {}",
                            t.map_or("never".into(), |t| format!("{t:.2} s"))
                        ))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                None => "no controller reached ε".into(),
            },
        ));
        let swept = |prefix: &str| -> Vec<(String, Real, Real)> {
            rows.iter()
                .filter(|r| &r.task == task)
                .filter_map(|r| {
                    let s = r.sweep.as_ref()?;
                    s.starts_with(prefix).then(|| {
                        (
                            s.clone(),
                            r.time_to_eps_secs.unwrap_or(Real::INFINITY),
                            r.max_camera_speed,
                        )
                    })
                })
                .collect()
        };
        let ls = swept("l=");
        if let Some(best) = ls.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
            out.push((
                format!("{task}: the best window length is near l = 8 (Fig. 10)"),
                format!(
                    "best {} ({:.2} s); {}",
                    best.0,
                    best.1,
                    ls.iter()
                        .map(|(s, t, _)| format!("{s}: {t:.2} s"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        let etas = swept("eta=");
        if etas.len() > 1 {
            out.push((
                format!("{task}: larger η converges faster with a larger V_c (Figs. 11–12)"),
                etas.iter()
                    .map(|(s, t, v)| format!("{s}: {t:.2} s, max ‖v‖ {v:.3} m/s"))
                    .collect::<Vec<_>>()
                    .join("; "),
            ));
        }
    }
    out
}

/// Settings of the experiment (what identifies it serialises into a shard's partial
/// document; the shard does not change the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct He2022Settings {
    /// The `vsc_im` sweeps. Default: none (the Fig. 8 comparison only).
    pub sweeps: Vec<Sweep>,
    /// Seed of the pixel noise. Default 1.
    pub seed: u64,
    /// Simulated seconds per run. Default: each task's `task.duration_secs`.
    pub duration_secs: Option<Real>,
    /// Only these tasks. Default: both ([`TASKS`]).
    pub tasks: Vec<String>,
    /// Run only this shard's runs (run `j` counts through the tasks in order, each task's
    /// runs in [`runs`] order) and produce a partial document ([`super::shard`]); `None`:
    /// every run. Default `None`. With a recording, only shard 0 records (its own runs).
    #[serde(skip)]
    pub shard: Option<Shard>,
}

/// What identifies the experiment in a shard's partial document (the shard does not change
/// the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct He2022Plan {
    /// The settings (their fields at the top level of the document).
    #[serde(flatten)]
    pub settings: He2022Settings,
    /// The `--pixel-noise` override, when given.
    pub pixel_noise_override: Option<PixelNoise>,
}

/// What one run contributes (a shard's partial document holds one per run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct He2022Job {
    /// Its row of the table.
    pub row: He2022Row,
    /// Its summary (the results JSON's `runs`).
    pub summary: RunSummary,
}

impl Default for He2022Settings {
    fn default() -> Self {
        Self {
            sweeps: Vec::new(),
            seed: 1,
            duration_secs: None,
            tasks: TASKS.iter().map(|t| t.to_string()).collect(),
            shard: None,
        }
    }
}

/// The experiment's result.
#[derive(Debug)]
pub struct He2022Outcome {
    /// One row per run, task by task.
    pub rows: Vec<He2022Row>,
    /// The paper's statements beside ours.
    pub statements: Vec<(String, String)>,
    /// Every run's summary.
    pub summaries: Vec<RunSummary>,
    /// Seed used.
    pub seed: u64,
    /// The tasks run.
    pub tasks: Vec<String>,
    /// Notes, interruption, recordings (one per task: `X.rrd` → `X-task1.rrd`, ...).
    pub meta: Meta,
    /// With `settings.shard`: this shard's partial document (the rows are then empty).
    pub partial: Option<Partial<He2022Plan, He2022Job>>,
    /// Wall time, seconds (merged shards: the sum of theirs).
    pub wall_secs: Real,
}

/// Runs every controller of [`CONTROLLERS`] and the sweeps on each task, one session (and
/// one recording) per task.
pub fn run(ctx: &Context, settings: &He2022Settings) -> Result<He2022Outcome, ExperimentError> {
    if let Some(d) = settings.duration_secs {
        super::check_duration("duration", d)?;
    }
    if settings.tasks.is_empty() {
        return Err(ExperimentError::Invalid("no task to run".into()));
    }
    let started = std::time::Instant::now();
    // Every scene and controller is checked before the first run. Run j counts through
    // the tasks in order; a shard builds only its own.
    let owns = |j: usize| settings.shard.is_none_or(|s| s.owns(j));
    let mut planned = Vec::new();
    let mut total = 0;
    for name in &settings.tasks {
        let scene = ctx.load_scene(name)?;
        let mut specs = Vec::new();
        let mut built = Vec::new();
        let mut notes = Vec::new();
        for (resolved, sweep) in runs(&scene, &settings.sweeps)? {
            let j = total;
            total += 1;
            if !owns(j) {
                continue;
            }
            let spec = RunSpec {
                controller: resolved.clone(),
                seed: settings.seed,
                duration_secs: settings.duration_secs.unwrap_or(scene.task.duration_secs),
            };
            let (controller, n) = sim::prepare_controller(&scene, &spec)?;
            notes.extend(n);
            built.push((spec, controller));
            specs.push((j, resolved, sweep));
        }
        planned.push((scene, specs, built, notes));
    }
    let records = settings.shard.is_none_or(|s| s.index == 0);
    let mut meta = Meta::of(ctx);
    let mut done: Vec<IndexedRun<He2022Job>> = Vec::new();
    for (t, (scene, specs, built, notes)) in planned.into_iter().enumerate() {
        if ctx.stopped() {
            break;
        }
        meta.notes.extend(notes);
        if built.is_empty() {
            continue;
        }
        let recorder = if records {
            let part = ctx.part_file(&format!("task{}", t + 1));
            ctx.open_recorder(&format!("{} · He 2022", scene.name), part, &mut meta)?
        } else {
            None
        };
        let mut outcome = report::run_session(&scene, built, recorder, ctx.stop, ctx.progress);
        for (trace, (j, resolved, sweep)) in outcome.traces.iter().zip(specs) {
            done.push(IndexedRun {
                index: j,
                result: He2022Job {
                    row: row(&scene.name, resolved.kind.as_str(), sweep, trace),
                    summary: report::summarize(trace),
                },
            });
        }
        meta.absorb(&mut outcome);
    }
    meta.interrupted = ctx.stopped();
    let plan = He2022Plan {
        settings: settings.clone(),
        pixel_noise_override: ctx.pixel_noise,
    };
    let wall_secs = started.elapsed().as_secs_f64();
    if let Some(shard) = settings.shard {
        let mut outcome = aggregate(&plan, Vec::new(), wall_secs, meta);
        outcome.partial = Some(Partial::new(
            NAME,
            plan,
            shard,
            total,
            wall_secs,
            done,
            Vec::new(),
        ));
        return Ok(outcome);
    }
    let jobs = done.into_iter().map(|r| r.result).collect();
    Ok(aggregate(&plan, jobs, wall_secs, meta))
}

/// Merges the partial documents of every shard of one `he2022` experiment into the outcome
/// the unsharded experiment gives.
pub fn merge(parts: &[(PathBuf, serde_json::Value)]) -> Result<He2022Outcome, ExperimentError> {
    let mut c = shard::collect::<He2022Plan, He2022Job>(parts)?;
    c.meta.pixel_noise = c.settings.pixel_noise_override;
    Ok(aggregate(&c.settings, c.runs, c.wall_secs, c.meta))
}

/// The outcome from the runs of `plan`, in run order.
fn aggregate(
    plan: &He2022Plan,
    jobs: Vec<He2022Job>,
    wall_secs: Real,
    meta: Meta,
) -> He2022Outcome {
    let (rows, summaries): (Vec<He2022Row>, Vec<RunSummary>) =
        jobs.into_iter().map(|j| (j.row, j.summary)).unzip();
    He2022Outcome {
        statements: statements(&rows),
        rows,
        summaries,
        seed: plan.settings.seed,
        tasks: plan.settings.tasks.clone(),
        meta,
        partial: None,
        wall_secs,
    }
}

impl Outcome for He2022Outcome {
    fn results(&self) -> Results {
        Results::experiment_with_runs(
            &self.tasks.join("+"),
            self.seed,
            self.summaries.clone(),
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "eps_px": EPS_PX,
                "statements": super::statements_json(&self.statements),
            }),
        )
    }

    fn render_results(&self) -> String {
        let opt = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.2}"));
        let table: &[Column<He2022Row>] = &[
            ("task", &|r| r.task.clone()),
            ("controller", &|r| r.controller.clone()),
            ("sweep", &|r| r.sweep.clone().unwrap_or_default()),
            ("t(‖e‖<5px) s", &|r| opt(r.time_to_eps_secs)),
            ("final px", &|r| format!("{:.3}", r.final_error_px)),
            ("max ‖v‖ m/s", &|r| format!("{:.3}", r.max_camera_speed)),
            ("step µs max", &|r| format!("{:.0}", r.step_time_us_max)),
        ];
        format!(
            "{}\n{}",
            report::render_columns(table, &self.rows),
            render_statements(&self.statements)
        )
    }

    outcome_fields!(meta, partial);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweeps_parse_and_reject_bad_input() {
        assert_eq!(
            Sweep::parse("l=2,6, 8").unwrap(),
            Sweep::Window(vec![2, 6, 8])
        );
        assert_eq!(
            Sweep::parse("eta=0.01,0.03").unwrap(),
            Sweep::LearningRate(vec![0.01, 0.03])
        );
        for bad in ["l=0", "l=2,,3", "eta=-1", "x=1", "l", "eta=abc"] {
            assert!(Sweep::parse(bad).is_err(), "{bad}");
        }
    }
}
