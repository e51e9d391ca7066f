//! Metrics of a finished run, computed from its [`RunTrace`]: convergence, settle time,
//! torque peaks, saturations, constraint violations, visibility losses and step timing.

use crate::math::Real;
use crate::telemetry::RunTrace;
use serde::{Deserialize, Serialize};

/// Median, 99th percentile and maximum of the controller's step time, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepTimeUs {
    /// Median.
    pub median: Real,
    /// 99th percentile (nearest rank).
    pub p99: Real,
    /// Maximum.
    pub max: Real,
}

/// One row of the results JSON's `runs` (field names are a contract; see docs/ARCHITECTURE.md, "The results JSON").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Run name (controller or preset).
    pub controller: String,
    /// Controller kind behind the name.
    pub controller_kind: String,
    /// ‖e‖₂ after the last step, noise-free, pixels.
    pub final_error_px: Real,
    /// Final error within the scene's tolerance.
    pub converged: bool,
    /// Time from which ‖e‖ stays within tolerance to the end, seconds; null if never.
    pub settle_time_secs: Option<Real>,
    /// Largest |τ| applied per joint, N·m (zeros on kinematic robots).
    pub max_abs_torque: Vec<Real>,
    /// Joint-steps clipped by the actuation layer (torque or velocity limits).
    pub saturation_count: u32,
    /// Steps in which a hard constraint was violated: a feature outside the image or
    /// behind the camera, or a joint at its position limit.
    pub constraint_violations: u32,
    /// Times a feature went from visible to not visible.
    pub visibility_losses: u32,
    /// Controller step time.
    pub step_time_us: StepTimeUs,
    /// Steps executed.
    pub steps: usize,
    /// Simulated time divided by wall time of the loop.
    pub realtime_factor: Real,
    /// `completed`, `interrupted`, `non_finite`, `controller_ended` or
    /// `controller_unresponsive`.
    pub end_reason: String,
    /// What ended the run early, for the user (an external controller's exit status, or how
    /// long it stayed silent); absent when the run completed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_detail: Option<String>,
    /// RMS over the run of ‖L̂ − L‖_F, the controller's image Jacobian against the truth
    /// (px per m and px per rad, for twists in the believed camera frame); null when the
    /// controller has no Jacobian.
    pub jacobian_rmsd: Option<Real>,
    /// The controller's solver over the run, when it solves an optimisation each step.
    pub solver: Option<SolverSummary>,
    /// The detector against the truth (rendered camera only; absent with the points camera).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detection: Option<super::DetectionSummary>,
    /// The recovery from each scripted disturbance, in the scene's order (absent for a
    /// stationary scene).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub disturbances: Vec<super::DisturbanceRecovery>,
}

/// Solver statistics of a run (MPC controllers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverSummary {
    /// Solve time per step (setup and solve, softened retries included), µs.
    pub time_us: StepTimeUs,
    /// Median interior-point iterations per step.
    pub iterations_median: Real,
    /// Steps whose status was not `solved` (reduced accuracy, softened, failed).
    pub not_solved_steps: u32,
    /// Steps whose QP was softened.
    pub softened_steps: u32,
}

/// Percentile by nearest rank of sorted values (`q` in [0, 1]).
pub(super) fn percentile(sorted: &[Real], q: Real) -> Real {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((q * sorted.len() as Real).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// The step from which ‖e‖ stays within tolerance to the end (every later error and the
/// final one); `rows.len()` when only the final error is; `None` when the final error is
/// not.
pub(crate) fn settle_step(trace: &RunTrace) -> Option<usize> {
    let tol = trace.tolerance_px;
    let converged = trace.final_error_px.is_finite() && trace.final_error_px <= tol;
    converged.then(|| {
        trace
            .rows
            .iter()
            .rposition(|r| r.error_norm_px.is_nan() || r.error_norm_px > tol)
            .map_or(0, |i| i + 1)
    })
}

/// Summarises a run.
pub fn summarize(trace: &RunTrace) -> RunSummary {
    let tol = trace.tolerance_px;
    let converged = trace.final_error_px.is_finite() && trace.final_error_px <= tol;
    let settle_time_secs = settle_step(trace).map(|i| {
        trace
            .rows
            .get(i)
            .map_or(trace.rows.len() as Real * trace.dt_secs, |r| {
                r.sim_time_secs
            })
    });
    let dof = trace.rows.first().map_or(0, |r| r.tau_nm.len());
    let mut max_abs_torque = vec![0.0; dof];
    for r in &trace.rows {
        for (m, t) in max_abs_torque.iter_mut().zip(&r.tau_nm) {
            *m = Real::max(*m, t.abs());
        }
    }
    let mut times: Vec<Real> = trace.rows.iter().map(|r| r.step_time_us).collect();
    times.sort_by(|a, b| a.total_cmp(b));
    let sim_secs = trace.rows.len() as Real * trace.dt_secs;
    let fro: Vec<Real> = trace
        .rows
        .iter()
        .filter_map(|r| r.jacobian_error_fro)
        .filter(|f| f.is_finite())
        .collect();
    let stats: Vec<&crate::telemetry::SolverStats> = trace
        .rows
        .iter()
        .filter_map(|r| r.solver.as_ref())
        .collect();
    let solver = (!stats.is_empty()).then(|| {
        let mut t: Vec<Real> = stats.iter().map(|s| s.time_us).collect();
        t.sort_by(|a, b| a.total_cmp(b));
        let mut it: Vec<Real> = stats.iter().map(|s| Real::from(s.iterations)).collect();
        it.sort_by(|a, b| a.total_cmp(b));
        SolverSummary {
            time_us: StepTimeUs {
                median: percentile(&t, 0.5),
                p99: percentile(&t, 0.99),
                max: t.last().copied().unwrap_or(0.0),
            },
            iterations_median: percentile(&it, 0.5),
            not_solved_steps: stats.iter().filter(|s| s.status != "solved").count() as u32,
            softened_steps: stats
                .iter()
                .filter(|s| s.status.contains("softened"))
                .count() as u32,
        }
    });
    let jacobian_rmsd = (!fro.is_empty())
        .then(|| (fro.iter().map(|f| f * f).sum::<Real>() / fro.len() as Real).sqrt());
    RunSummary {
        controller: trace.run_name.clone(),
        controller_kind: trace.controller_kind.clone(),
        final_error_px: trace.final_error_px,
        converged,
        settle_time_secs,
        max_abs_torque,
        saturation_count: trace.rows.iter().map(|r| r.saturated_joints).sum(),
        constraint_violations: trace
            .rows
            .iter()
            .filter(|r| r.features_out_of_view > 0 || r.joint_limit_hit)
            .count() as u32,
        visibility_losses: trace.visibility_losses,
        step_time_us: StepTimeUs {
            median: percentile(&times, 0.5),
            p99: percentile(&times, 0.99),
            max: times.last().copied().unwrap_or(0.0),
        },
        steps: trace.rows.len(),
        realtime_factor: if trace.wall_time_secs > 0.0 {
            sim_secs / trace.wall_time_secs
        } else {
            Real::INFINITY
        },
        end_reason: trace.end_reason.as_str().to_string(),
        end_detail: trace.end_detail.clone(),
        jacobian_rmsd,
        solver,
        detection: super::detection::summarize(trace),
        disturbances: super::disturbance::recoveries(trace),
    }
}
