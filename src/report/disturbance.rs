//! Recovery from scripted disturbances, per run and per disturbance (`runs[].disturbances[]`
//! in the results JSON), with the terminal lines and the "what went wrong" moments it gives.
//! Computed from the run's trace: the error norm is the one the rest of the report uses,
//! ‖s − s*‖₂ over every point of the noise-free projection (`TraceRow::error_norm_px`, and
//! the final error after the last step); the Jacobian error is ‖Ĵ − J‖_F of the controller's
//! image Jacobian against the true one of that instant (`TraceRow::jacobian_error_fro`, as
//! `jacobian_rmsd`).

use crate::math::Real;
use crate::telemetry::{DisturbanceMark, Level, RunTrace};
use serde::{Deserialize, Serialize};

/// The window after a disturbance over which `jacobian_rmsd_after` is taken, s.
pub const JACOBIAN_WINDOW_SECS: Real = 1.0;

/// How a run recovered from one disturbance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceRecovery {
    /// The disturbance's kind.
    pub kind: String,
    /// When it started, s (`from_secs` for a window).
    pub at_secs: Real,
    /// The largest ‖e‖ over the disturbance's window (from `at_secs` to the next
    /// disturbance's start; for the last one, to the end with the final error), px; null
    /// when the run ended before it.
    pub peak_error_px: Option<Real>,
    /// From the disturbance until ‖e‖ is within the scene's tolerance and stays there to the
    /// window's end (0 when it never leaves it), s; null if never.
    pub recovery_secs: Option<Real>,
    /// The largest ‖Ĵ − J‖_F over the window; null without a Jacobian.
    pub jacobian_error_peak: Option<Real>,
    /// sqrt(mean ‖Ĵ − J‖_F²) over the rows in [at_secs, at_secs + 1 s); null without a
    /// Jacobian.
    pub jacobian_rmsd_after: Option<Real>,
}

/// Rows at most this many control periods before a time count as at it (k·dt rounding).
const DUE_PERIODS: Real = 1e-6;

/// The recovery of `trace` from each of its disturbances, in the scene's order (empty for a
/// stationary scene).
pub fn recoveries(trace: &RunTrace) -> Vec<DisturbanceRecovery> {
    trace
        .disturbances
        .iter()
        .map(|d| recovery(trace, d))
        .collect()
}

/// The first row at or after `at_secs`.
fn first_row_at(trace: &RunTrace, at_secs: Real) -> usize {
    let eps = DUE_PERIODS * trace.dt_secs;
    trace
        .rows
        .iter()
        .position(|r| r.sim_time_secs + eps >= at_secs)
        .unwrap_or(trace.rows.len())
}

/// The start of the first disturbance of `trace` after `d`, s (`None`: `d` is the last).
/// `d`'s window ends there: its peak and recovery are those of its own part of the run.
fn next_start_secs(trace: &RunTrace, d: &DisturbanceMark) -> Option<Real> {
    let eps = DUE_PERIODS * trace.dt_secs;
    trace
        .disturbances
        .iter()
        .map(|o| o.at_secs)
        .filter(|&t| t > d.at_secs + eps)
        .min_by(|a, b| a.total_cmp(b))
}

/// The recovery of `trace` from `d`, over `d`'s window: from it to the next disturbance's
/// start, or to the end (with the final error) when it is the last.
fn recovery(trace: &RunTrace, d: &DisturbanceMark) -> DisturbanceRecovery {
    let rows = &trace.rows;
    let k0 = first_row_at(trace, d.at_secs);
    let next = next_start_secs(trace, d);
    let k_end = next.map_or(rows.len(), |t| first_row_at(trace, t)).max(k0);
    let after = &rows[k0..k_end];
    let tol = trace.tolerance_px;
    let reached = !after.is_empty();
    // The error the window ends with: the final error for the last disturbance, else the
    // last step before the next one.
    let end_error_px = match next {
        None => trace.final_error_px,
        Some(_) => after.last().map_or(Real::NAN, |r| r.error_norm_px),
    };
    let peak_error_px = reached.then(|| {
        after
            .iter()
            .map(|r| r.error_norm_px)
            .chain([end_error_px])
            .fold(Real::NEG_INFINITY, nan_max)
    });
    let final_ok = end_error_px.is_finite() && end_error_px <= tol;
    let recovery_secs = (reached && final_ok).then(|| {
        let back = after
            .iter()
            .rposition(|r| r.error_norm_px.is_nan() || r.error_norm_px > tol)
            .map_or(k0, |i| k0 + i + 1);
        let t = rows
            .get(back)
            .map_or(rows.len() as Real * trace.dt_secs, |r| r.sim_time_secs);
        (t - d.at_secs).max(0.0)
    });
    let fro: Vec<(Real, Real)> = after
        .iter()
        .filter_map(|r| r.jacobian_error_fro.map(|f| (r.sim_time_secs, f)))
        .collect();
    let jacobian_error_peak =
        (!fro.is_empty()).then(|| fro.iter().map(|p| p.1).fold(Real::NEG_INFINITY, nan_max));
    let eps = DUE_PERIODS * trace.dt_secs;
    let window: Vec<Real> = fro
        .iter()
        .filter(|(t, _)| *t + eps < d.at_secs + JACOBIAN_WINDOW_SECS)
        .map(|p| p.1)
        .collect();
    let jacobian_rmsd_after = (!window.is_empty())
        .then(|| (window.iter().map(|f| f * f).sum::<Real>() / window.len() as Real).sqrt());
    DisturbanceRecovery {
        kind: d.kind.clone(),
        at_secs: d.at_secs,
        peak_error_px,
        recovery_secs,
        jacobian_error_peak,
        jacobian_rmsd_after,
    }
}

/// The larger of two values, NaN winning (an error behind the camera is no recovery).
fn nan_max(a: Real, b: Real) -> Real {
    if a.is_nan() || b.is_nan() {
        Real::NAN
    } else {
        a.max(b)
    }
}

/// The moments of "what went wrong" a disturbance gives: the disturbance itself (at its
/// step), and its recovery (at the step ‖e‖ is back within tolerance for the rest of its
/// window) or its absence (at the window's last step: the end, or the step before the next
/// disturbance).
pub(super) fn moments(trace: &RunTrace) -> Vec<(usize, Level, String)> {
    let mut out = Vec::new();
    let last = trace.rows.len().saturating_sub(1);
    for (d, r) in trace.disturbances.iter().zip(recoveries(trace)) {
        let k0 = first_row_at(trace, d.at_secs);
        if k0 >= trace.rows.len() {
            continue;
        }
        out.push((k0, Level::Warn, format!("disturbance: {}", d.label)));
        let peak = r.peak_error_px.unwrap_or(Real::NAN);
        match r.recovery_secs {
            Some(secs) => {
                let k = first_row_at(trace, d.at_secs + secs).min(last);
                out.push((
                    k,
                    Level::Info,
                    format!(
                        "recovered from the {} at {} s in {secs:.2} s (peak ‖e‖ {peak:.2} px)",
                        d.kind, d.at_secs
                    ),
                ));
            }
            None => match next_start_secs(trace, d) {
                None => out.push((
                    last,
                    Level::Error,
                    format!(
                        "not recovered from the {} at {} s: final ‖e‖ = {:.3} px, tolerance {} px (peak {peak:.2} px)",
                        d.kind, d.at_secs, trace.final_error_px, trace.tolerance_px
                    ),
                )),
                Some(next_secs) => {
                    let k = first_row_at(trace, next_secs).saturating_sub(1).max(k0);
                    let e = trace.rows[k].error_norm_px;
                    out.push((
                        k,
                        Level::Error,
                        format!(
                            "not recovered from the {} at {} s before the next disturbance at {next_secs} s: ‖e‖ = {e:.3} px, tolerance {} px (peak {peak:.2} px)",
                            d.kind, d.at_secs, trace.tolerance_px
                        ),
                    ));
                }
            },
        }
    }
    out
}

/// One terminal line per run and disturbance: recovered in X s, or not recovered; empty when
/// no run has a disturbance.
pub fn render_recoveries(runs: &[(String, Vec<DisturbanceRecovery>)]) -> String {
    if runs.iter().all(|(_, r)| r.is_empty()) {
        return String::new();
    }
    let width = runs
        .iter()
        .map(|(n, _)| n.chars().count())
        .max()
        .unwrap_or(0);
    let num = |x: Option<Real>, digits: usize| {
        x.filter(|v| v.is_finite())
            .map_or("-".to_string(), |v| format!("{v:.digits$}"))
    };
    let mut out = String::from(
        "disturbances (recovery: ‖e‖ back within tolerance for good; the controllers are not told):\n",
    );
    for (name, recoveries) in runs {
        for r in recoveries {
            let verdict = match r.recovery_secs {
                Some(s) => format!("recovered in {s:.2} s"),
                None => "not recovered".to_string(),
            };
            out.push_str(&format!(
                "  {name:<width$}  {} at {} s: {verdict} (peak ‖e‖ {} px; ‖Ĵ − J‖_F peak {}, RMSD over 1 s after {})\n",
                r.kind,
                r.at_secs,
                num(r.peak_error_px, 2),
                num(r.jacobian_error_peak, 1),
                num(r.jacobian_rmsd_after, 1),
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::{EndReason, TraceRow};

    fn row(t: Real, e: Real, fro: Option<Real>) -> TraceRow {
        TraceRow {
            sim_time_secs: t,
            error_norm_px: e,
            tau_nm: vec![0.0],
            step_time_us: 1.0,
            jacobian_error_fro: fro,
            ..TraceRow::default()
        }
    }

    /// dt = 0.5 s, tolerance 1 px, a bump at 1.0 s. Errors by row (t = 0, 0.5, …, 4.5):
    /// 5, 0.5 | 8, 3, 0.8, 1.5, 0.9, 0.4, 0.2, 0.3, then the final error. Jacobian errors:
    /// 1, 1 | 10, 6, 2, 2, …
    fn trace(final_error_px: Real) -> RunTrace {
        let errors = [5.0, 0.5, 8.0, 3.0, 0.8, 1.5, 0.9, 0.4, 0.2, 0.3];
        let fro = [1.0, 1.0, 10.0, 6.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0];
        RunTrace {
            run_name: "r".into(),
            controller_kind: "ibvs".into(),
            dt_secs: 0.5,
            tolerance_px: 1.0,
            rows: (0..10)
                .map(|k| row(0.5 * k as Real, errors[k], Some(fro[k])))
                .collect(),
            final_error_px,
            visibility_losses: 0,
            end_reason: EndReason::Completed,
            end_detail: None,
            wall_time_secs: 1.0,
            disturbances: vec![DisturbanceMark {
                kind: "camera_bump".into(),
                at_secs: 1.0,
                label: "camera_bump at 1 s".into(),
            }],
        }
    }

    #[test]
    fn a_hand_checked_recovery() {
        let r = &recoveries(&trace(0.1))[0];
        // The rows from t = 1.0 on: 8, 3, 0.8, 1.5, 0.9, 0.4, 0.2, 0.3 and the final 0.1:
        // the last above 1 px is 1.5 at t = 2.5, so back for good at t = 3.0: 2.0 s after.
        assert_eq!(r.peak_error_px, Some(8.0));
        assert_eq!(r.recovery_secs, Some(2.0));
        assert_eq!(r.jacobian_error_peak, Some(10.0));
        // [1.0, 2.0): the rows at 1.0 and 1.5, errors 10 and 6: sqrt((100 + 36) / 2).
        assert_eq!(r.jacobian_rmsd_after, Some(68.0_f64.sqrt()));
        let m = moments(&trace(0.1));
        assert_eq!(m.len(), 2);
        assert_eq!((m[0].0, m[0].1), (2, Level::Warn));
        assert_eq!((m[1].0, m[1].1), (6, Level::Info));
        assert!(m[1].2.contains("in 2.00 s"), "{}", m[1].2);
    }

    #[test]
    fn each_disturbance_is_judged_until_the_next_one() {
        // A second bump at 3.5 s (rows 7, 8, 9: 0.4, 0.2, 0.3) that is never recovered from
        // (final error 1.2 px). The first one's window is [1.0, 3.5): 8, 3, 0.8, 1.5, 0.9
        // — back within 1 px at t = 3.0 (row 6) and there until the next bump: 2.0 s.
        let mut t = trace(1.2);
        t.disturbances.push(DisturbanceMark {
            kind: "zoom".into(),
            at_secs: 3.5,
            label: "zoom at 3.5 s".into(),
        });
        let r = recoveries(&t);
        assert_eq!(r[0].peak_error_px, Some(8.0));
        assert_eq!(r[0].recovery_secs, Some(2.0));
        assert_eq!(r[0].jacobian_error_peak, Some(10.0));
        // The second: rows 7–9 and the final error: peak 1.2, not recovered.
        assert_eq!(r[1].peak_error_px, Some(1.2));
        assert_eq!(r[1].recovery_secs, None);
        assert_eq!(r[1].jacobian_error_peak, Some(2.0));
        // Moments: both disturbances, the first's recovery at row 6, the second's absence
        // at the end.
        let m = moments(&t);
        let levels: Vec<(usize, Level)> = m.iter().map(|x| (x.0, x.1)).collect();
        assert_eq!(
            levels,
            [
                (2, Level::Warn),
                (6, Level::Info),
                (7, Level::Warn),
                (9, Level::Error)
            ]
        );
        // A first bump still out of tolerance when the next comes is not recovered, and
        // says so at the step before the next.
        let mut t = trace(0.1);
        t.disturbances.push(DisturbanceMark {
            kind: "zoom".into(),
            at_secs: 3.0,
            label: "zoom at 3 s".into(),
        });
        let r = recoveries(&t);
        assert_eq!(
            r[0].recovery_secs, None,
            "1.5 px at 2.5 s, the window's last step"
        );
        assert_eq!(r[1].recovery_secs, Some(0.0));
        let m = moments(&t);
        assert_eq!((m[1].0, m[1].1), (5, Level::Error));
        assert!(
            m[1].2.contains("before the next disturbance at 3 s"),
            "{}",
            m[1].2
        );
    }

    #[test]
    fn a_final_error_above_tolerance_is_no_recovery_and_no_jacobian_is_null() {
        let r = &recoveries(&trace(1.2))[0];
        assert_eq!(r.recovery_secs, None);
        assert_eq!(r.peak_error_px, Some(8.0));
        let m = moments(&trace(1.2));
        assert_eq!((m[1].0, m[1].1), (9, Level::Error));
        assert!(m[1].2.starts_with("not recovered"), "{}", m[1].2);
        let mut t = trace(0.1);
        for r in &mut t.rows {
            r.jacobian_error_fro = None;
        }
        let r = &recoveries(&t)[0];
        assert_eq!((r.jacobian_error_peak, r.jacobian_rmsd_after), (None, None));
        // Never out of tolerance after it: recovered at once.
        let mut t = trace(0.1);
        for r in &mut t.rows[2..] {
            r.error_norm_px = 0.5;
        }
        assert_eq!(recoveries(&t)[0].recovery_secs, Some(0.0));
        let text = render_recoveries(&[("r".into(), recoveries(&t))]);
        assert!(
            text.contains("camera_bump at 1 s: recovered in 0.00 s"),
            "{text}"
        );
        assert!(render_recoveries(&[("r".into(), Vec::new())]).is_empty());
    }
}
