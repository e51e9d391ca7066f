//! "What went wrong, at a glance": the few moments of a finished run that explain it, found
//! in its trace. The same list goes into the recording (a text log the user clicks through
//! on the timeline) and into the terminal summary.

use super::metrics::settle_step;
use crate::math::Real;
use crate::telemetry::{EndReason, Level, Moment, RunTrace};

/// The estimator is reported as diverging when ‖Ĵ − J‖_F exceeds this multiple of its first
/// value.
pub const DIVERGENCE_FACTOR: Real = 10.0;

/// The moments of `trace`, in time order: the first feature loss, the first saturation, the
/// first joint-limit hit, the estimator diverging (‖Ĵ − J‖_F up [`DIVERGENCE_FACTOR`]-fold
/// from its first value, or not finite), the first step the solver did not solve, the
/// settle time (or that the run never settled), an early stop, with the rendered camera
/// the detector's first loss, first outlier and first swap of two features, and each
/// scripted disturbance with its recovery or its absence.
pub fn moments(trace: &RunTrace) -> Vec<Moment> {
    let mut out = Vec::new();
    out.extend(first_feature_loss(trace));
    out.extend(first_saturation(trace));
    out.extend(first_joint_limit_hit(trace));
    out.extend(estimator_diverging(trace));
    out.extend(first_not_solved(trace));
    out.push(settling(trace));
    out.extend(early_stop(trace));
    for (i, text) in [
        super::detection::first_loss(trace),
        super::detection::first_outlier(trace),
        super::detection::first_swap(trace),
    ]
    .into_iter()
    .flatten()
    {
        out.push(at(trace, i, Level::Warn, text));
    }
    for (i, level, text) in super::disturbance::moments(trace) {
        out.push(at(trace, i, level, text));
    }
    out.sort_by_key(|m| m.step);
    out
}

/// A moment at step `i` of `trace` (past the end: the time just after its last row).
fn at(trace: &RunTrace, i: usize, level: Level, text: String) -> Moment {
    let rows = &trace.rows;
    Moment {
        step: i as u64,
        time_secs: rows
            .get(i)
            .map_or(rows.len() as Real * trace.dt_secs, |r| r.sim_time_secs),
        level,
        text,
    }
}

/// The index of the last row (0 for an empty trace).
fn last(trace: &RunTrace) -> usize {
    trace.rows.len().saturating_sub(1)
}

/// The first step with a feature not visible.
fn first_feature_loss(trace: &RunTrace) -> Option<Moment> {
    let rows = &trace.rows;
    let i = rows.iter().position(|r| r.features_missing > 0)?;
    Some(at(
        trace,
        i,
        Level::Warn,
        format!(
            "first feature loss: {} feature(s) not visible ({} loss(es) in the run)",
            rows[i].features_missing, trace.visibility_losses
        ),
    ))
}

/// The first step with a joint command clipped.
fn first_saturation(trace: &RunTrace) -> Option<Moment> {
    let rows = &trace.rows;
    let i = rows.iter().position(|r| r.saturated_joints > 0)?;
    let total: u32 = rows.iter().map(|r| r.saturated_joints).sum();
    Some(at(
        trace,
        i,
        Level::Warn,
        format!(
            "first saturation: {} joint(s) clipped ({total} joint-steps in the run)",
            rows[i].saturated_joints
        ),
    ))
}

/// The first step at a joint limit.
fn first_joint_limit_hit(trace: &RunTrace) -> Option<Moment> {
    let i = trace.rows.iter().position(|r| r.joint_limit_hit)?;
    Some(at(trace, i, Level::Warn, "first joint-limit hit".into()))
}

/// The first step where ‖Ĵ − J‖_F is not finite or [`DIVERGENCE_FACTOR`] times its first
/// finite value.
fn estimator_diverging(trace: &RunTrace) -> Option<Moment> {
    let rows = &trace.rows;
    let first = rows
        .iter()
        .find_map(|r| r.jacobian_error_fro.filter(|f| f.is_finite()))?;
    let i = rows.iter().position(|r| {
        r.jacobian_error_fro
            .is_some_and(|f| !f.is_finite() || (first > 0.0 && f > DIVERGENCE_FACTOR * first))
    })?;
    let f = rows[i].jacobian_error_fro.unwrap_or(Real::NAN);
    Some(at(
        trace,
        i,
        Level::Error,
        format!(
            "estimator diverging: ‖Ĵ − J‖_F = {f:.4}, {:.0}× its first value {first:.4}",
            f / first
        ),
    ))
}

/// The first step whose solver status is not "solved".
fn first_not_solved(trace: &RunTrace) -> Option<Moment> {
    let rows = &trace.rows;
    let not_solved = |r: &&crate::telemetry::TraceRow| {
        r.solver
            .as_ref()
            .is_some_and(|s| !s.status.eq_ignore_ascii_case("solved"))
    };
    let i = rows.iter().position(|r| not_solved(&r))?;
    let count = rows.iter().filter(not_solved).count();
    let status = rows[i].solver.as_ref().map_or("", |s| s.status.as_str());
    Some(at(
        trace,
        i,
        Level::Warn,
        format!("first solver step not solved: {status} ({count} such steps in the run)"),
    ))
}

/// When ‖e‖ settled within the tolerance for good, or that it never did.
fn settling(trace: &RunTrace) -> Moment {
    match settle_step(trace) {
        Some(i) => at(
            trace,
            i,
            Level::Info,
            format!(
                "settled: ‖e‖ within {} px from here to the end",
                trace.tolerance_px
            ),
        ),
        None => at(
            trace,
            last(trace),
            Level::Error,
            format!(
                "never settled: final ‖e‖ = {:.3} px, tolerance {} px",
                trace.final_error_px, trace.tolerance_px
            ),
        ),
    }
}

/// Why the run ended before its duration, if it did.
fn early_stop(trace: &RunTrace) -> Option<Moment> {
    let last = last(trace);
    match trace.end_reason {
        EndReason::Completed => None,
        EndReason::Interrupted => Some(at(trace, last, Level::Warn, "interrupted".into())),
        EndReason::NonFinite => Some(at(
            trace,
            last,
            Level::Error,
            "stopped: the state or the command became non-finite".into(),
        )),
        EndReason::ControllerEnded | EndReason::ControllerUnresponsive => {
            let what = match trace.end_reason {
                EndReason::ControllerEnded => "the controller could not go on",
                _ => "the controller stopped answering",
            };
            let detail = trace
                .end_detail
                .as_deref()
                .map_or(String::new(), |d| format!(": {d}"));
            Some(at(
                trace,
                last,
                Level::Error,
                format!("stopped: {what}{detail}"),
            ))
        }
    }
}

/// The moments of every run as terminal lines, under a heading.
pub fn render_moments(runs: &[(String, Vec<Moment>)]) -> String {
    let mut out = String::from(
        "what went wrong (click through them in the recording's \"what went wrong\" panel):\n",
    );
    let width = runs
        .iter()
        .map(|(n, _)| n.chars().count())
        .max()
        .unwrap_or(0);
    for (name, moments) in runs {
        for m in moments {
            out.push_str(&format!(
                "  {name:<width$}  t = {:>6.2} s  {:<5}  {}\n",
                m.time_secs,
                m.level.as_str(),
                m.text
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::{SolverStats, TraceRow};

    fn row(t: Real, e: Real) -> TraceRow {
        TraceRow {
            sim_time_secs: t,
            error_norm_px: e,
            tau_nm: vec![0.0],
            step_time_us: 1.0,
            jacobian_error_fro: Some(1.0),
            ..TraceRow::default()
        }
    }

    fn trace(rows: Vec<TraceRow>) -> RunTrace {
        RunTrace {
            run_name: "r".into(),
            controller_kind: "ibvs".into(),
            dt_secs: 0.1,
            tolerance_px: 1.0,
            final_error_px: rows.last().map_or(0.0, |r| r.error_norm_px),
            rows,
            visibility_losses: 1,
            end_reason: EndReason::Completed,
            end_detail: None,
            wall_time_secs: 1.0,
            disturbances: Vec::new(),
        }
    }

    #[test]
    fn the_detectors_loss_outlier_and_swap_are_moments_and_summarised() {
        use crate::vision::detect::DetectionStatus::{Lost, Redetected, Tracked};
        let mut rows: Vec<TraceRow> = (0..5).map(|i| row(0.1 * i as Real, 10.0)).collect();
        let statuses = [
            [Tracked, Tracked],
            [Tracked, Tracked],
            [Lost, Tracked],
            [Redetected, Tracked],
            [Tracked, Tracked],
        ];
        let errors = [
            [0.1, 0.2],
            [0.1, 3.5],
            [Real::NAN, 0.2],
            [0.3, 0.2],
            [0.1, 0.2],
        ];
        for (i, r) in rows.iter_mut().enumerate() {
            r.detection_status = statuses[i].to_vec();
            r.detection_error_px = errors[i].to_vec();
        }
        rows[4].detection_swaps = vec![(0, 1)];
        let t = trace(rows);
        let found: Vec<(u64, String)> = moments(&t)
            .into_iter()
            .filter(|m| m.text.starts_with("detector"))
            .map(|m| (m.step, m.text))
            .collect();
        assert_eq!(found.len(), 3, "{found:?}");
        assert_eq!(found[0].0, 1);
        assert!(found[0].1.contains("feature 1 is 3.5 px"), "{found:?}");
        assert_eq!(found[1].0, 2);
        assert!(found[1].1.contains("feature 0 lost"), "{found:?}");
        assert_eq!(found[2].0, 4);
        assert!(found[2].1.contains("swapped"), "{found:?}");
        let d = super::super::detection::summarize(&t).expect("a rendered run");
        assert_eq!((d.outliers, d.lost_steps, d.redetections), (1, 1, 1));
        assert_eq!(d.error_px_max, 3.5);
        let sq: Real = [0.1, 0.2, 0.1, 3.5, 0.2, 0.3, 0.2, 0.1, 0.2]
            .iter()
            .map(|e| e * e)
            .sum();
        assert!((d.error_px_rms - (sq / 9.0).sqrt()).abs() < 1e-12);
        // The points camera: no detector, no block.
        assert!(super::super::detection::summarize(&trace(vec![row(0.0, 1.0)])).is_none());
    }

    #[test]
    fn each_moment_is_found_at_its_step() {
        let mut rows: Vec<TraceRow> = (0..10)
            .map(|k| row(k as Real * 0.1, 10.0 - k as Real))
            .collect();
        rows[3].features_missing = 2;
        rows[4].saturated_joints = 1;
        rows[6].saturated_joints = 2;
        rows[5].jacobian_error_fro = Some(11.0);
        rows[7].solver = Some(SolverStats {
            status: "MaxIterations".into(),
            iterations: 50,
            time_us: 1.0,
            active_constraints: 0,
        });
        let m = moments(&trace(rows));
        let steps: Vec<(u64, Level)> = m.iter().map(|m| (m.step, m.level)).collect();
        // Error 10 − k: within 1 px from k = 9 on.
        assert_eq!(
            steps,
            vec![
                (3, Level::Warn),
                (4, Level::Warn),
                (5, Level::Error),
                (7, Level::Warn),
                (9, Level::Info)
            ],
            "{m:#?}"
        );
        assert!(m[1].text.contains("3 joint-steps"), "{}", m[1].text);
    }

    #[test]
    fn a_run_that_never_settles_says_so_at_its_end() {
        let rows: Vec<TraceRow> = (0..5).map(|k| row(k as Real * 0.1, 5.0)).collect();
        let m = moments(&trace(rows));
        assert_eq!(m.len(), 1);
        assert_eq!((m[0].step, m[0].level), (4, Level::Error));
        assert!(m[0].text.starts_with("never settled"));
    }
}
