//! `experiment jacobian-rmsd` — Han 2024 Fig. 5: Monte Carlo runs of a torque-controlled arm
//! driven by random torques τ ~ N(0, σ²I) (the paper: σ² = 2) held over each control period;
//! every estimator sees the same motion and the same measurements in a run (common random
//! numbers) and is scored by the RMSD of eq. (42) with Ψ = vec(L):
//! `sqrt(mean_k ‖L̂(k) − L(k)‖_F²)` over the steps where the truth exists (every point in
//! front of the camera), with L in px per metre and px per radian for twists in the believed
//! camera frame.
//!
//! The arm starts at rest where gravity holds it (hanging, q = 0 for the 2-DOF scene), which
//! keeps the features in view; runs in which a feature leaves the view anyway are reported
//! with the step and feature, never dropped.

use crate::control::{Command, Kinematics};
use crate::estimation::AnalyticJacobian;
use crate::estimation::{
    pose_change, AlphaShape, Arkf, ArkfSettings, Broyden, BroydenSettings, EstimatorInput,
    InnovationCovariance, InteractionChoice, JacobianEstimator, Kf, KfSettings, RoughModel,
};
use crate::math::{DMat, DVec, Real};
use crate::record::{RecordError, Recorder};
use crate::scene::Scene;
use crate::sim::{run_header_for, step_count, Plant};
use crate::telemetry::{EndReason, Event, EventKind, StepTelemetry, Telemetry};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Han 2024 Fig. 5 / §5.1: KF RMSD over 100 runs.
pub const PAPER_KF_RMSD: Real = 1.3716e3;
/// Han 2024 Fig. 5 / §5.1: ARKF RMSD over 100 runs.
pub const PAPER_ARKF_RMSD: Real = 1.1995e3;

/// Settings of the experiment (CLI flags).
#[derive(Debug, Clone, PartialEq)]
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
    pub threads: Option<usize>,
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
        }
    }
}

/// Why the experiment cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The settings or the scene do not fit the experiment.
    #[error("experiment jacobian-rmsd: {0}")]
    Invalid(String),
    /// Writing the recording failed.
    #[error("experiment jacobian-rmsd: recording failed: {0}")]
    Record(#[from] RecordError),
}

/// One estimator of the comparison.
struct Contender {
    name: &'static str,
    paper_rmsd: Option<Real>,
    /// Builds it from the rough model and the filters' pose unit (metres).
    build: fn(&RoughModel, Real) -> Box<dyn JacobianEstimator>,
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
            build: |m, unit| {
                let settings = KfSettings {
                    pose_unit: unit,
                    ..KfSettings::default()
                };
                Box::new(Kf::new(settings, m.clone()))
            },
        },
        Contender {
            name: "arkf",
            paper_rmsd: Some(PAPER_ARKF_RMSD),
            build: |m, unit| {
                let settings = ArkfSettings {
                    pose_unit: unit,
                    ..ArkfSettings::default()
                };
                Box::new(Arkf::new(settings, m.clone()))
            },
        },
        Contender {
            name: "arkf_continuous",
            paper_rmsd: None,
            build: |m, unit| {
                let settings = ArkfSettings {
                    pose_unit: unit,
                    alpha_shape: AlphaShape::Continuous,
                    innovation_covariance: InnovationCovariance::WithR,
                    ..ArkfSettings::default()
                };
                Box::new(Arkf::new(settings, m.clone()))
            },
        },
        Contender {
            name: "broyden",
            paper_rmsd: None,
            build: |m, _| Box::new(Broyden::new(BroydenSettings::default(), m.clone())),
        },
    ]
}

/// The names of the compared estimators, in table order.
pub fn estimator_names() -> Vec<&'static str> {
    contenders().iter().map(|c| c.name).collect()
}

/// One Monte Carlo run.
#[derive(Debug, Clone, Serialize, PartialEq)]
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
#[derive(Debug, Clone, Serialize)]
pub struct JacobianRmsdOutcome {
    /// One row per estimator.
    pub rows: Vec<RmsdRow>,
    /// Every run.
    pub runs: Vec<MonteCarloRun>,
    /// Wall time of the Monte Carlo batch, seconds.
    pub wall_secs: Real,
    /// Threads used.
    pub threads: usize,
}

/// The seed of run `r` (SplitMix64 of the base seed and the index).
pub fn run_seed(seed: u64, r: usize) -> u64 {
    let mut z = seed.wrapping_add((r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Runs the experiment: `settings.runs` runs on all worker threads, then (with `recorder`)
/// run 0 again with every estimator recorded as its own run. `stop` ends it early (the runs
/// done so far are reported).
pub fn run(
    scene: &Scene,
    settings: &JacobianRmsdSettings,
    recorder: Option<Recorder>,
    stop: &AtomicBool,
    progress: bool,
) -> Result<JacobianRmsdOutcome, ExperimentError> {
    validate(scene, settings)?;
    let threads = settings
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, settings.runs.max(1));
    let bar = progress.then(|| {
        let bar = ProgressBar::new(settings.runs as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} jacobian-rmsd [{bar:40}] {pos}/{len} runs ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar
    });
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(MonteCarloRun, Timing)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let r = next.fetch_add(1, Ordering::Relaxed);
                if r >= settings.runs || stop.load(Ordering::Relaxed) {
                    break;
                }
                let out = monte_carlo_run(scene, settings, r, None);
                results
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .push(out);
                if let Some(bar) = &bar {
                    bar.inc(1);
                }
            });
        }
    });
    let wall_secs = started.elapsed().as_secs_f64();
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut results = results
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    results.sort_by_key(|(r, _)| r.run);

    if let Some(mut recorder) = recorder {
        let names: Vec<String> = estimator_names().iter().map(|n| n.to_string()).collect();
        let blueprint = recorder.send_blueprint(&names);
        let mut sink_error = blueprint.err();
        let mut sink = |msg: Telemetry| {
            if sink_error.is_none() {
                sink_error = recorder.log(&msg).err();
            }
        };
        monte_carlo_run(scene, settings, 0, Some(&mut sink));
        if let Some(e) = sink_error {
            // Close what was written, then report.
            let _ = recorder.finish();
            return Err(e.into());
        }
        recorder.finish()?;
    }

    let rows = table(&results);
    Ok(JacobianRmsdOutcome {
        rows,
        runs: results.into_iter().map(|(r, _)| r).collect(),
        wall_secs,
        threads,
    })
}

fn validate(scene: &Scene, settings: &JacobianRmsdSettings) -> Result<(), ExperimentError> {
    let bad = |m: String| Err(ExperimentError::Invalid(m));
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

/// One run: the arm under random torques, every estimator fed the same data. With `sink`,
/// each estimator's view of the run is sent as telemetry of a run named after it.
fn monte_carlo_run(
    scene: &Scene,
    settings: &JacobianRmsdSettings,
    r: usize,
    mut sink: Option<&mut dyn FnMut(Telemetry)>,
) -> (MonteCarloRun, Timing) {
    let seed = run_seed(settings.seed, r);
    let dt = scene.task.dt_secs;
    let steps = step_count(settings.duration_secs, dt);
    let dof = scene.robot.dof();
    let mut plant = Plant::new(scene, seed);
    plant.q = settings.q_start.clone().unwrap_or_else(|| DVec::zeros(dof));
    plant.qd = DVec::zeros(dof);
    let kinematics = Kinematics::new(scene.robot.clone());
    let model = RoughModel {
        intrinsics: scene.belief.intrinsics,
        depth_m: scene.belief.depth_m,
        desired_px: scene.task.desired_px.clone(),
    };
    let list = contenders();
    let mut estimators: Vec<Box<dyn JacobianEstimator>> = list
        .iter()
        .map(|c| (c.build)(&model, settings.pose_unit_m))
        .collect();
    let mut sq_sums = vec![0.0; estimators.len()];
    let mut sq_sums_joint = vec![0.0; estimators.len()];
    let mut timing: Timing = vec![(0.0, 0); estimators.len()];
    let mut steps_scored = 0u64;
    let mut alpha_counts = vec![[0u64; 3]; estimators.len()];
    let mut first_loss = None;
    let mut torque_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7a5c_0e11_d00d_f00d);
    let normal =
        Normal::new(0.0, settings.torque_std_nm.max(1e-300)).expect("validated standard deviation");
    let mut prev_pose = None;
    let mut end = EndReason::Completed;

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
    for step in 0..steps {
        let t = step as Real * dt;
        let sensed = plant.sense();
        if first_loss.is_none() {
            first_loss = sensed
                .measured_px
                .iter()
                .position(|p| p.is_none())
                .map(|i| (step, i));
        }
        let pose = kinematics.fk(&plant.q) * scene.belief.ee_from_camera;
        let input = EstimatorInput {
            features_px: &sensed.measured_px,
            pose_change: prev_pose.replace(pose).map(|p| pose_change(&p, &pose)),
        };
        let truth = sensed.true_interaction_matrix(scene);
        let mut reports = Vec::with_capacity(estimators.len());
        for (e, time) in estimators.iter_mut().zip(&mut timing) {
            let t0 = Instant::now();
            let report = e.update(&input);
            time.0 += t0.elapsed().as_secs_f64() * 1e6;
            time.1 += 1;
            reports.push(report);
        }
        for (report, counts) in reports.iter().zip(&mut alpha_counts) {
            if let Some((_, a)) = report.scalars.iter().find(|(n, _)| *n == "alpha") {
                counts[0] += 1;
                counts[1] += u64::from(*a < 1.0);
                counts[2] += u64::from(*a == 0.0);
            }
        }
        if let Some(truth) = &truth {
            steps_scored += 1;
            let jc = crate::math::camera_jacobian(
                &kinematics.fk(&plant.q),
                &scene.belief.ee_from_camera,
                &kinematics.jacobian_world(&plant.q),
            );
            let jc = DMat::from_column_slice(6, dof, jc.as_slice());
            for ((e, sq), sqj) in estimators.iter().zip(&mut sq_sums).zip(&mut sq_sums_joint) {
                let err = e.estimate() - truth;
                *sq += err.norm_squared();
                *sqj += (&err * &jc).norm_squared();
            }
        }
        let tau = DVec::from_iterator(dof, (0..dof).map(|_| normal.sample(&mut torque_rng)));
        let actuated = plant.actuate(&Command::Torque(tau), dt, scene.task.substeps);
        if let Some(sink) = sink.as_mut() {
            let error_per_point_px: Vec<Real> = sensed
                .true_px
                .iter()
                .zip(&scene.task.desired_px)
                .map(|(p, d)| p.map_or(Real::NAN, |p| (p - d).norm()))
                .collect();
            let error_norm_px = error_per_point_px
                .iter()
                .map(|e| e * e)
                .sum::<Real>()
                .sqrt();
            for ((c, e), report) in list.iter().zip(&estimators).zip(reports) {
                let data = StepTelemetry {
                    step,
                    sim_time_secs: t,
                    q: plant.q.iter().copied().collect(),
                    qd: plant.qd.iter().copied().collect(),
                    tau_nm: actuated.tau_nm.iter().copied().collect(),
                    jacobian_true: truth.clone(),
                    frames_world: sensed.frames_world.clone(),
                    world_from_camera: sensed.world_from_camera,
                    features_true_px: sensed.true_px.clone(),
                    features_measured_px: sensed.measured_px.clone(),
                    visibility: sensed.visibility.clone(),
                    error_per_point_px: error_per_point_px.clone(),
                    error_norm_px,
                    jacobian_used: Some(e.estimate().clone()),
                    camera_twist_cmd: None,
                    controller_scalars: Vec::new(),
                    estimator_scalars: report
                        .scalars
                        .into_iter()
                        .map(|(n, v)| (n.to_string(), v))
                        .collect(),
                    solver: None,
                    saturated_joints: actuated.saturated_joints,
                    step_time_us: 0.0,
                    events: report
                        .events
                        .into_iter()
                        .map(|message| Event {
                            kind: EventKind::Controller,
                            message,
                        })
                        .collect(),
                };
                sink(Telemetry::Step {
                    run_name: c.name.to_string(),
                    data: Box::new(data),
                });
            }
        }
        if !plant.is_finite() {
            end = EndReason::NonFinite;
            break;
        }
    }
    if let Some(sink) = sink.as_mut() {
        for c in &list {
            sink(Telemetry::End {
                run_name: c.name.to_string(),
                reason: end,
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
