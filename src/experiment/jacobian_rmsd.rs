//! `experiment jacobian-rmsd` — Han 2024 Fig. 5: Monte Carlo runs of a torque-controlled arm
//! driven by random torques τ ~ N(0, σ²I) (the paper: σ² = 2) held over each control period;
//! every estimator sees the same motion and the same measurements in a run (common random
//! numbers) and is scored by the RMSD of eq. (42) with Ψ = vec(L):
//! `sqrt(mean_k ‖L̂(k) − L(k)‖_F²)` over the steps where the truth exists (every point in
//! front of the camera), with L in px per metre and px per radian for twists in the believed
//! camera frame.
//!
//! `kf`, `arkf`, `arkf_continuous` and `broyden` are the estimators as printed
//! (`robust = false`), the paper's reproduction; `kf_robust`, `arkf_robust` and
//! `broyden_robust` are the same with the noise-aware techniques of
//! [`crate::estimation::robust`] (the defaults of the controllers).
//!
//! The arm starts at rest where gravity holds it (hanging, q = 0 for the 2-DOF scene), which
//! keeps the features in view; runs in which a feature leaves the view anyway are reported
//! with the step and feature, never dropped.

use super::shard::{self, IndexedRun, Partial, Shard};
use super::{Context, ExperimentError, Meta, Outcome};
use crate::camera::PixelNoise;
use crate::control::{
    Command, ControlOutput, Controller, ControllerKind, Kinematics, Observation, ResolvedController,
};
use crate::estimation::AnalyticJacobian;
use crate::estimation::{
    pose_change, AlphaShape, Arkf, ArkfSettings, Broyden, BroydenSettings, EstimatorInput,
    InnovationCovariance, InteractionChoice, JacobianEstimator, Kf, KfSettings, RobustSettings,
    RoughModel,
};
use crate::math::{DMat, DVec, Real};
use crate::record::{Layout, Recorder, RunPanel};
use crate::report::{self, Column, Results};
use crate::scene::Scene;
use crate::sim::{run_header_for, run_observed, RunIo, RunSpec, StepObserver, StepView};
use crate::telemetry::{EndReason, Event, EventKind, Telemetry};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// The experiment's name (subcommand, results and partial documents).
pub const NAME: &str = "jacobian-rmsd";

/// Han 2024 Fig. 5 / §5.1: KF RMSD over 100 runs.
pub const PAPER_KF_RMSD: Real = 1.3716e3;
/// Han 2024 Fig. 5 / §5.1: ARKF RMSD over 100 runs.
pub const PAPER_ARKF_RMSD: Real = 1.1995e3;

/// Settings of the experiment (CLI flags). What identifies the experiment serialises into a
/// shard's partial document (the threads and the shard do not change the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JacobianRmsdSettings {
    /// Monte Carlo runs. Default 100 (the paper).
    pub runs: usize,
    /// Base seed; run r uses a seed derived from (seed, r). Default 1.
    pub seed: u64,
    /// Length of each run, seconds. Default 6 (the paper).
    pub duration_secs: Real,
    /// Standard deviation of each joint's random torque, N·m. Default √2 (N(0, 2I)).
    pub torque_std_nm: Real,
    /// Joint positions at the start (at rest). Default: all zeros (hanging under gravity).
    pub q_start: Option<DVec>,
    /// Pose unit of the Kalman filters (`kf`, `arkf`, `arkf_continuous`), metres and
    /// radians: their P₀, Q, R are in (px per unit)². Default 1e-3 (see
    /// [`crate::estimation::KfSettings::pose_unit`]).
    pub pose_unit_m: Real,
    /// Worker threads. Default: the available cores.
    #[serde(skip)]
    pub threads: Option<usize>,
    /// Run only this shard's runs and produce a partial document ([`super::shard`]); `None`:
    /// every run. Default `None`. With a recording, only shard 0 records.
    #[serde(skip)]
    pub shard: Option<Shard>,
}

impl Default for JacobianRmsdSettings {
    fn default() -> Self {
        Self {
            runs: 100,
            seed: 1,
            duration_secs: 6.0,
            torque_std_nm: std::f64::consts::SQRT_2,
            q_start: None,
            pose_unit_m: 1e-3,
            threads: None,
            shard: None,
        }
    }
}

/// One estimator of the comparison.
struct Contender {
    name: &'static str,
    paper_rmsd: Option<Real>,
    /// Builds it from the rough model and the filters' pose unit (metres).
    build: fn(&RoughModel, Real) -> Box<dyn JacobianEstimator>,
}

/// A `kf` in pose units `unit` with these noise-aware settings.
fn kf(m: &RoughModel, unit: Real, robust: RobustSettings) -> Box<dyn JacobianEstimator> {
    let settings = KfSettings {
        pose_unit: unit,
        robust,
        ..KfSettings::default()
    };
    Box::new(Kf::new(settings, m.clone()))
}

/// An `arkf` with these settings.
fn arkf(m: &RoughModel, settings: ArkfSettings) -> Box<dyn JacobianEstimator> {
    Box::new(Arkf::new(settings, m.clone()))
}

/// A `broyden` with these noise-aware settings.
fn broyden(m: &RoughModel, robust: RobustSettings) -> Box<dyn JacobianEstimator> {
    let settings = BroydenSettings {
        robust,
        ..BroydenSettings::default()
    };
    Box::new(Broyden::new(settings, m.clone()))
}

/// The estimators compared, in table order.
fn contenders() -> Vec<Contender> {
    vec![
        Contender {
            name: "analytic",
            paper_rmsd: None,
            build: |m, _| Box::new(AnalyticJacobian::new(m.clone(), InteractionChoice::Current)),
        },
        Contender {
            name: "kf",
            paper_rmsd: Some(PAPER_KF_RMSD),
            build: |m, unit| kf(m, unit, RobustSettings::off()),
        },
        Contender {
            name: "arkf",
            paper_rmsd: Some(PAPER_ARKF_RMSD),
            build: |m, unit| {
                arkf(
                    m,
                    ArkfSettings {
                        pose_unit: unit,
                        robust: RobustSettings::off(),
                        ..ArkfSettings::default()
                    },
                )
            },
        },
        Contender {
            name: "arkf_continuous",
            paper_rmsd: None,
            build: |m, unit| {
                arkf(
                    m,
                    ArkfSettings {
                        pose_unit: unit,
                        alpha_shape: Some(AlphaShape::Continuous),
                        innovation_covariance: InnovationCovariance::WithR,
                        robust: RobustSettings::off(),
                        ..ArkfSettings::default()
                    },
                )
            },
        },
        Contender {
            name: "broyden",
            paper_rmsd: None,
            build: |m, _| broyden(m, RobustSettings::off()),
        },
        Contender {
            name: "kf_robust",
            paper_rmsd: None,
            build: |m, unit| kf(m, unit, RobustSettings::default()),
        },
        Contender {
            name: "arkf_robust",
            paper_rmsd: None,
            build: |m, unit| {
                arkf(
                    m,
                    ArkfSettings {
                        pose_unit: unit,
                        ..ArkfSettings::default()
                    },
                )
            },
        },
        Contender {
            name: "broyden_robust",
            paper_rmsd: None,
            build: |m, _| broyden(m, RobustSettings::default()),
        },
    ]
}

/// The names of the compared estimators, in table order.
pub fn estimator_names() -> Vec<&'static str> {
    contenders().iter().map(|c| c.name).collect()
}

/// One Monte Carlo run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MonteCarloRun {
    /// Run index.
    pub run: usize,
    /// Seed of this run (torques and pixel noise).
    pub seed: u64,
    /// RMSD of vec(L̂ − L) per estimator (eq. 42), in [`estimator_names`] order.
    pub rmsd: Vec<Real>,
    /// RMSD of vec((L̂ − L)·Ĵ_c(q)) per estimator: the error of the feature-to-joint
    /// Jacobian, the part of L the arm's motion can identify (px per rad).
    pub rmsd_joint: Vec<Real>,
    /// First step at which a feature was not visible, with that feature; none if never.
    pub first_feature_loss: Option<(u64, usize)>,
    /// Steps scored (truth available).
    pub steps_scored: u64,
    /// Per estimator: updates that reported an adaptive factor α, those with α < 1, and
    /// those with α = 0 (rejected measurements).
    pub alpha_counts: Vec<[u64; 3]>,
}

/// One table row per estimator.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RmsdRow {
    /// Estimator name.
    pub estimator: String,
    /// Mean RMSD over the runs.
    pub rmsd_mean: Real,
    /// Standard deviation of the RMSD over the runs.
    pub rmsd_std: Real,
    /// Smallest RMSD.
    pub rmsd_min: Real,
    /// Largest RMSD.
    pub rmsd_max: Real,
    /// (mean_kf − mean) / mean_kf: the reduction relative to the KF.
    pub reduction_vs_kf: Real,
    /// The paper's value, where it reports one.
    pub paper_rmsd: Option<Real>,
    /// Mean over the runs of the joint-space RMSD (see [`MonteCarloRun::rmsd_joint`]).
    pub rmsd_joint_mean: Real,
    /// Its standard deviation.
    pub rmsd_joint_std: Real,
    /// The same reduction relative to the KF, for the joint-space RMSD.
    pub joint_reduction_vs_kf: Real,
    /// Share of the updates with an adaptive factor α < 1 (ARKF only; 0 otherwise).
    pub alpha_below_one_share: Real,
    /// Share of the updates rejected (α = 0; ARKF only).
    pub rejected_share: Real,
    /// Mean wall time of one update, microseconds.
    pub update_us_mean: Real,
}

/// The experiment's result.
#[derive(Debug)]
pub struct JacobianRmsdOutcome {
    /// Scene name.
    pub scene: String,
    /// The settings it ran with.
    pub settings: JacobianRmsdSettings,
    /// Notes, interruption (the runs done are reported), recording.
    pub meta: Meta,
    /// One row per estimator.
    pub rows: Vec<RmsdRow>,
    /// Every run.
    pub runs: Vec<MonteCarloRun>,
    /// Wall time of the Monte Carlo batch, seconds.
    pub wall_secs: Real,
    /// Threads used (0: merged from shards).
    pub threads: usize,
    /// With `settings.shard`: this shard's partial document, its runs with their update
    /// timings (the rows are then empty).
    pub partial: Option<Partial<JacobianRmsdPlan, JacobianJob>>,
}

/// One run's result as a shard's partial document holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JacobianJob {
    /// The run.
    pub run: MonteCarloRun,
    /// Per estimator: (Σ update µs, updates) — machine-dependent.
    pub update_us: Vec<(Real, u64)>,
}

/// The run list's identity: the settings, the scene and the pixel-noise override.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JacobianRmsdPlan {
    /// The settings.
    pub settings: JacobianRmsdSettings,
    /// Scene name.
    pub scene: String,
    /// The `--pixel-noise` override, when given.
    pub pixel_noise_override: Option<PixelNoise>,
}

/// The seed of run `r` (SplitMix64 of the base seed and the index).
pub fn run_seed(seed: u64, r: usize) -> u64 {
    crate::seed::derive(seed, 0, r)
}

/// Runs run 0 again with every estimator recorded as its own run into `recorder`, kept open
/// in `meta` for the report (its error, if any, in `meta` too).
fn record_run_0(
    scene: &Scene,
    settings: &JacobianRmsdSettings,
    mut recorder: Recorder,
    meta: &mut Meta,
) {
    let panels: Vec<RunPanel> = estimator_names()
        .iter()
        .map(|n| RunPanel {
            name: n.to_string(),
            image_size_px: (scene.camera.sensor.width_px, scene.camera.sensor.height_px),
            rendered: scene.camera.model == crate::vision::CameraModel::Rendered,
        })
        .collect();
    let mut sink_error = recorder.send_blueprint(&Layout::jacobian(&panels)).err();
    {
        let mut sink = |msg: Telemetry| {
            if sink_error.is_none() {
                sink_error = recorder.log(&msg).err();
            }
        };
        monte_carlo_run(scene, settings, 0, Some(&mut sink));
    }
    meta.record_failed(sink_error);
    meta.keep_open(Some(recorder));
}

/// Runs the experiment: `settings.runs` runs on all worker threads, then (with a recording
/// sink in `ctx`) run 0 again with every estimator recorded as its own run. A stop request
/// ends it early (the runs done so far are reported).
pub fn run(
    ctx: &Context,
    scene: &Scene,
    settings: &JacobianRmsdSettings,
) -> Result<JacobianRmsdOutcome, ExperimentError> {
    let scene = &ctx.scene(scene)?;
    validate(scene, settings)?;
    let mut meta = Meta::of(ctx);
    let recorder = if settings.shard.is_none_or(|s| s.index == 0) {
        ctx.open_recorder(
            &format!("{} · jacobian-rmsd run 0", scene.name),
            None,
            &mut meta,
        )?
    } else {
        None
    };
    let threads = super::worker_threads(settings.threads).min(settings.runs.max(1));
    let owned: Vec<usize> = (0..settings.runs)
        .filter(|&r| settings.shard.is_none_or(|s| s.owns(r)))
        .collect();
    let bar = ctx.progress_bar(owned.len() as u64, "jacobian-rmsd runs");
    let started = Instant::now();
    let results: Vec<(MonteCarloRun, Timing)> =
        super::run_parallel(&owned, threads, ctx.stop, bar.as_ref(), |r| {
            monte_carlo_run(scene, settings, r, None)
        })
        .into_iter()
        .map(|(_, out)| out)
        .collect();
    let wall_secs = started.elapsed().as_secs_f64();
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }

    if let Some(recorder) = recorder {
        record_run_0(scene, settings, recorder, &mut meta);
    }
    meta.interrupted = ctx.stopped();
    if let Some(shard) = settings.shard {
        let runs = results
            .into_iter()
            .map(|(run, update_us)| IndexedRun {
                index: run.run,
                result: JacobianJob { run, update_us },
            })
            .collect();
        let plan = JacobianRmsdPlan {
            settings: settings.clone(),
            scene: scene.name.clone(),
            pixel_noise_override: ctx.pixel_noise,
        };
        let partial = Partial::new(
            NAME,
            plan,
            shard,
            settings.runs,
            wall_secs,
            runs,
            Vec::new(),
        );
        return Ok(JacobianRmsdOutcome {
            scene: scene.name.clone(),
            settings: settings.clone(),
            meta,
            rows: Vec::new(),
            runs: Vec::new(),
            wall_secs,
            threads,
            partial: Some(partial),
        });
    }
    let rows = table(&results);
    Ok(JacobianRmsdOutcome {
        scene: scene.name.clone(),
        settings: settings.clone(),
        meta,
        rows,
        runs: results.into_iter().map(|(r, _)| r).collect(),
        wall_secs,
        threads,
        partial: None,
    })
}

/// Merges the partial documents of every shard of one `jacobian-rmsd` experiment into the
/// outcome the unsharded experiment gives (update times are the shards' machines'; the wall
/// time is the sum of the shards').
pub fn merge(
    parts: &[(PathBuf, serde_json::Value)],
) -> Result<JacobianRmsdOutcome, ExperimentError> {
    let collected = shard::collect::<JacobianRmsdPlan, JacobianJob>(parts)?;
    let plan = collected.settings;
    let mut meta = collected.meta;
    meta.pixel_noise = plan.pixel_noise_override;
    let results: Vec<(MonteCarloRun, Timing)> = collected
        .runs
        .into_iter()
        .map(|j| (j.run, j.update_us))
        .collect();
    Ok(JacobianRmsdOutcome {
        scene: plan.scene,
        settings: plan.settings,
        meta,
        rows: table(&results),
        runs: results.into_iter().map(|(r, _)| r).collect(),
        wall_secs: collected.wall_secs,
        threads: 0,
        partial: None,
    })
}

fn validate(scene: &Scene, settings: &JacobianRmsdSettings) -> Result<(), ExperimentError> {
    let bad = |m: String| {
        Err(ExperimentError::Invalid(format!(
            "experiment jacobian-rmsd: {m}"
        )))
    };
    if scene.robot.dynamics().is_none() {
        return bad(format!(
            "scene `{}` has a {} robot without dynamics; random torques need a torque-controlled arm (e.g. han2024_2dof)",
            scene.name,
            scene.robot.kind()
        ));
    }
    if settings.runs == 0 {
        return bad("--runs must be ≥ 1".into());
    }
    if !(settings.duration_secs.is_finite() && settings.duration_secs > 0.0) {
        return bad(format!(
            "duration must be > 0 s, got {}",
            settings.duration_secs
        ));
    }
    if !(settings.torque_std_nm.is_finite() && settings.torque_std_nm >= 0.0) {
        return bad(format!(
            "torque std must be ≥ 0, got {}",
            settings.torque_std_nm
        ));
    }
    if !(settings.pose_unit_m.is_finite() && settings.pose_unit_m > 0.0) {
        return bad(format!(
            "pose unit must be > 0 m, got {}",
            settings.pose_unit_m
        ));
    }
    if let Some(q) = &settings.q_start {
        if q.len() != scene.robot.dof() {
            return bad(format!(
                "q_start has {} values, the robot has {} joints",
                q.len(),
                scene.robot.dof()
            ));
        }
    }
    Ok(())
}

/// Sums per estimator: (Σ update µs, updates).
type Timing = Vec<(Real, u64)>;

/// The input source of the experiment in place of a controller: a random torque
/// τ ~ N(0, σ²I) per joint, held over each control period (seeded; its own stream, apart
/// from the plant's pixel noise).
struct RandomTorques {
    rng: ChaCha8Rng,
    normal: Normal<Real>,
    dof: usize,
}

impl Controller for RandomTorques {
    fn step(&mut self, _: &Observation) -> ControlOutput {
        let tau = DVec::from_iterator(
            self.dof,
            (0..self.dof).map(|_| self.normal.sample(&mut self.rng)),
        );
        ControlOutput::command(Command::Torque(tau))
    }
}

/// The estimators of one run, fed each step what a controller would see (measured pixels,
/// the believed camera pose change from the known kinematics) and scored against the
/// plant's truth; with a sink, each estimator's view is sent as telemetry of its own run.
struct Scorer<'a, 's> {
    scene: &'s Scene,
    kinematics: Kinematics,
    list: Vec<Contender>,
    estimators: Vec<Box<dyn JacobianEstimator>>,
    sq_sums: Vec<Real>,
    sq_sums_joint: Vec<Real>,
    timing: Timing,
    steps_scored: u64,
    alpha_counts: Vec<[u64; 3]>,
    first_loss: Option<(u64, usize)>,
    prev_pose: Option<crate::math::Iso3>,
    sink: Option<&'a mut dyn FnMut(Telemetry)>,
}

impl StepObserver for Scorer<'_, '_> {
    fn observe(&mut self, view: &StepView<'_>) {
        let (scene, sensed, obs) = (self.scene, view.sensed, view.observation);
        let dof = scene.robot.dof();
        if self.first_loss.is_none() {
            self.first_loss = obs
                .features_px
                .iter()
                .position(|p| p.is_none())
                .map(|i| (view.step, i));
        }
        let pose = self.kinematics.fk(obs.q) * scene.belief.ee_from_camera;
        let input = EstimatorInput {
            features_px: obs.features_px,
            pose_change: self.prev_pose.replace(pose).map(|p| pose_change(&p, &pose)),
        };
        // Plant side: the truth the estimates are scored against.
        let truth = sensed.true_interaction_matrix(scene);
        let mut reports = Vec::with_capacity(self.estimators.len());
        for (e, time) in self.estimators.iter_mut().zip(&mut self.timing) {
            let t0 = Instant::now();
            let report = e.update(&input);
            time.0 += t0.elapsed().as_secs_f64() * 1e6;
            time.1 += 1;
            reports.push(report);
        }
        for (report, counts) in reports.iter().zip(&mut self.alpha_counts) {
            if let Some((_, a)) = report.scalars.iter().find(|(n, _)| *n == "alpha") {
                counts[0] += 1;
                counts[1] += u64::from(*a < 1.0);
                counts[2] += u64::from(*a == 0.0);
            }
        }
        if let Some(truth) = &truth {
            self.steps_scored += 1;
            let jc = crate::math::camera_jacobian(
                &self.kinematics.fk(obs.q),
                &scene.belief.ee_from_camera,
                &self.kinematics.jacobian_world(obs.q),
            );
            let jc = DMat::from_column_slice(6, dof, jc.as_slice());
            for ((e, sq), sqj) in self
                .estimators
                .iter()
                .zip(&mut self.sq_sums)
                .zip(&mut self.sq_sums_joint)
            {
                let err = e.estimate() - truth;
                *sq += err.norm_squared();
                *sqj += (&err * &jc).norm_squared();
            }
        }
        let Some(sink) = self.sink.as_mut() else {
            return;
        };
        // What the plant did, once; each estimator's run adds what it estimated.
        let plant = crate::sim::step_telemetry(scene, view, truth);
        for ((c, e), report) in self.list.iter().zip(&self.estimators).zip(reports) {
            let mut data = plant.clone();
            data.jacobian_used = Some(e.estimate().clone());
            data.estimator_scalars = report
                .scalars
                .into_iter()
                .map(|(n, v)| (n.to_string(), v))
                .collect();
            data.events = report
                .events
                .into_iter()
                .map(|message| Event {
                    kind: EventKind::Controller,
                    message,
                })
                .collect();
            sink(Telemetry::Step {
                run_name: c.name.to_string(),
                data: Box::new(data),
            });
        }
    }
}

/// One run: the simulation loop of [`crate::sim`] with [`RandomTorques`] as the input
/// source and the estimators as its [`StepObserver`]. With `sink`, each estimator's view
/// of the run is sent as telemetry of a run named after it.
fn monte_carlo_run(
    scene: &Scene,
    settings: &JacobianRmsdSettings,
    r: usize,
    mut sink: Option<&mut dyn FnMut(Telemetry)>,
) -> (MonteCarloRun, Timing) {
    let seed = run_seed(settings.seed, r);
    let dof = scene.robot.dof();
    // The arm starts at rest at q_start (hanging under gravity by default).
    let mut scene_at_start = scene.clone();
    scene_at_start.task.q_init = settings.q_start.clone().unwrap_or_else(|| DVec::zeros(dof));
    let scene = &scene_at_start;
    let prior = crate::sim::prior_from_scene(scene);
    let list = contenders();
    let model = prior.rough_model();
    let estimators: Vec<Box<dyn JacobianEstimator>> = list
        .iter()
        .map(|c| (c.build)(&model, settings.pose_unit_m))
        .collect();
    if let Some(sink) = sink.as_mut() {
        for c in &list {
            sink(Telemetry::Begin(Box::new(run_header_for(
                scene,
                c.name,
                "jacobian estimator",
                seed,
                settings.duration_secs,
            ))));
        }
    }
    let n = estimators.len();
    let mut scorer = Scorer {
        scene,
        kinematics: prior.kinematics.clone(),
        list,
        estimators,
        sq_sums: vec![0.0; n],
        sq_sums_joint: vec![0.0; n],
        timing: vec![(0.0, 0); n],
        steps_scored: 0,
        alpha_counts: vec![[0; 3]; n],
        first_loss: None,
        prev_pose: None,
        sink: sink.as_mut().map(|s| &mut **s as &mut dyn FnMut(Telemetry)),
    };
    let input = RandomTorques {
        rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7a5c_0e11_d00d_f00d),
        normal: Normal::new(0.0, settings.torque_std_nm.max(1e-300))
            .expect("validated standard deviation"),
        dof,
    };
    let spec = RunSpec {
        controller: ResolvedController::of_kind(ControllerKind::None),
        seed,
        duration_secs: settings.duration_secs,
    };
    let never = AtomicBool::new(false);
    let io = RunIo {
        telemetry: None,
        stop: &never,
        steps_done: None,
    };
    let trace = run_observed(scene, &spec, Box::new(input), io, Some(&mut scorer));
    let Scorer {
        list,
        sq_sums,
        sq_sums_joint,
        timing,
        steps_scored,
        alpha_counts,
        first_loss,
        ..
    } = scorer;
    if let Some(sink) = sink.as_mut() {
        let reason = match trace.end_reason {
            EndReason::NonFinite => EndReason::NonFinite,
            _ => EndReason::Completed,
        };
        for c in &list {
            sink(Telemetry::End {
                run_name: c.name.to_string(),
                reason,
            });
        }
    }
    let n = steps_scored.max(1) as Real;
    let run = MonteCarloRun {
        run: r,
        seed,
        rmsd: sq_sums.iter().map(|s| (s / n).sqrt()).collect(),
        rmsd_joint: sq_sums_joint.iter().map(|s| (s / n).sqrt()).collect(),
        first_feature_loss: first_loss,
        steps_scored,
        alpha_counts,
    };
    (run, timing)
}

/// Share of estimator `i`'s α-reporting updates counted in slot `slot` over all runs.
fn share(results: &[(MonteCarloRun, Timing)], i: usize, slot: usize) -> Real {
    let (hit, all) = results.iter().fold((0, 0), |(h, a), (r, _)| {
        (h + r.alpha_counts[i][slot], a + r.alpha_counts[i][0])
    });
    if all == 0 {
        0.0
    } else {
        hit as Real / all as Real
    }
}

/// The per-estimator rows from the runs.
fn table(results: &[(MonteCarloRun, Timing)]) -> Vec<RmsdRow> {
    let list = contenders();
    let describe = |v: Vec<Real>| {
        let n = v.len().max(1) as Real;
        let mean = v.iter().sum::<Real>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<Real>() / (n - 1.0).max(1.0);
        let min = v.iter().copied().fold(Real::INFINITY, Real::min);
        let max = v.iter().copied().fold(Real::NEG_INFINITY, Real::max);
        (mean, var.sqrt(), min, max)
    };
    let stats: Vec<_> = (0..list.len())
        .map(|i| describe(results.iter().map(|(r, _)| r.rmsd[i]).collect()))
        .collect();
    let joint: Vec<_> = (0..list.len())
        .map(|i| describe(results.iter().map(|(r, _)| r.rmsd_joint[i]).collect()))
        .collect();
    let kf = list.iter().position(|c| c.name == "kf");
    let kf_mean = kf.map_or(Real::NAN, |i| stats[i].0);
    let kf_joint = kf.map_or(Real::NAN, |i| joint[i].0);
    list.iter()
        .enumerate()
        .map(|(i, c)| {
            let (us, count) = results
                .iter()
                .fold((0.0, 0u64), |acc, (_, t)| (acc.0 + t[i].0, acc.1 + t[i].1));
            RmsdRow {
                estimator: c.name.to_string(),
                rmsd_mean: stats[i].0,
                rmsd_std: stats[i].1,
                rmsd_min: stats[i].2,
                rmsd_max: stats[i].3,
                reduction_vs_kf: (kf_mean - stats[i].0) / kf_mean,
                paper_rmsd: c.paper_rmsd,
                rmsd_joint_mean: joint[i].0,
                rmsd_joint_std: joint[i].1,
                joint_reduction_vs_kf: (kf_joint - joint[i].0) / kf_joint,
                alpha_below_one_share: share(results, i, 1),
                rejected_share: share(results, i, 2),
                update_us_mean: us / count.max(1) as Real,
            }
        })
        .collect()
}

impl Outcome for JacobianRmsdOutcome {
    fn results(&self) -> Results {
        let s = &self.settings;
        Results::experiment(
            &self.scene,
            s.seed,
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "runs": self.runs,
                "duration_secs": s.duration_secs,
                "torque_std_nm": s.torque_std_nm,
                "pose_unit_m": s.pose_unit_m,
                "wall_secs": self.wall_secs,
                "threads": self.threads,
                "runs_with_feature_loss": self.runs.iter().filter(|r| r.first_feature_loss.is_some()).count(),
            }),
        )
    }

    fn render_results(&self) -> String {
        let s = &self.settings;
        let done = self.runs.len();
        let mut out = format!(
            "jacobian-rmsd on {}: {done} runs × {} s, random torques N(0, {:.1}·I) N·m, seed {}, filter pose unit {} m ({:.2} s wall {})\n",
            self.scene,
            s.duration_secs,
            s.torque_std_nm.powi(2),
            s.seed,
            s.pose_unit_m,
            self.wall_secs,
            if self.threads == 0 {
                "summed over the shards".to_string()
            } else {
                format!("on {} threads", self.threads)
            }
        );
        let table: &[Column<RmsdRow>] = &[
            ("estimator", &|r| r.estimator.clone()),
            ("RMSD mean", &|r| format!("{:.4e}", r.rmsd_mean)),
            ("std", &|r| format!("{:.3e}", r.rmsd_std)),
            ("min", &|r| format!("{:.4e}", r.rmsd_min)),
            ("max", &|r| format!("{:.4e}", r.rmsd_max)),
            ("vs kf", &|r| format!("{:+.1}%", -100.0 * r.reduction_vs_kf)),
            ("paper", &|r| {
                r.paper_rmsd.map_or("—".into(), |p| format!("{p:.4e}"))
            }),
            ("joint RMSD", &|r| format!("{:.1}", r.rmsd_joint_mean)),
            ("vs kf", &|r| {
                format!("{:+.1}%", -100.0 * r.joint_reduction_vs_kf)
            }),
            ("α<1 / α=0", &|r| {
                if r.estimator.starts_with("arkf") {
                    format!(
                        "{:.1}% / {:.1}%",
                        100.0 * r.alpha_below_one_share,
                        100.0 * r.rejected_share
                    )
                } else {
                    "—".into()
                }
            }),
            ("update µs", &|r| format!("{:.2}", r.update_us_mean)),
        ];
        out += &report::render_columns(table, &self.rows);
        let mut lost: Vec<(u64, usize, usize)> = self
            .runs
            .iter()
            .filter_map(|r| r.first_feature_loss.map(|(step, f)| (step, f, r.run)))
            .collect();
        if lost.is_empty() {
            out += "no run lost a feature\n";
        } else {
            let listed: Vec<String> = lost
                .iter()
                .map(|(step, f, run)| format!("run {run}: feature {f} from step {step}"))
                .collect();
            lost.sort();
            out += &format!(
                "{} of {done} runs lost a feature (first loss at step {} earliest, {} median; scored throughout, see docs/han2024.md): {}\n",
                lost.len(),
                lost[0].0,
                lost[lost.len() / 2].0,
                listed.join(", ")
            );
        }
        out += "RMSD = sqrt(mean over steps of ‖L̂ − L‖_F²), L in px/m and px/rad for twists in the believed camera frame; joint RMSD = the same for (L̂ − L)·Ĵc(q) in px/rad, the part the arm's motion identifies (docs/han2024.md: Jacobian estimation)\n";
        out
    }

    outcome_fields!(meta, partial);
}
