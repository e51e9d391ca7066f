//! The rendered camera's detector against the truth over a run: its error, outliers, losses
//! and re-detections (`runs[].detection` in the results JSON), and the moments of "what went
//! wrong" it gives (the first loss, the first outlier, a swap of two features).

use crate::math::Real;
use crate::telemetry::RunTrace;
use crate::vision::detect::DetectionStatus;
use serde::{Deserialize, Serialize};

/// A detection further than this from the true projection is an outlier, px.
pub const OUTLIER_PX: Real = 3.0;

/// The detector over a run (rendered camera only). Counts are feature-steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionSummary {
    /// RMS of ‖detection − true projection‖ over every detection, px.
    pub error_px_rms: Real,
    /// Its 99th percentile, px.
    pub error_px_p99: Real,
    /// Its largest value, px.
    pub error_px_max: Real,
    /// Detections further than [`OUTLIER_PX`] from the truth.
    pub outliers: u32,
    /// Feature-steps without a detection (lost, merged or rejected).
    pub lost_steps: u32,
    /// Times a lost feature was found again.
    pub redetections: u32,
}

/// The detector's summary of a run; `None` with the points camera.
pub fn summarize(trace: &RunTrace) -> Option<DetectionSummary> {
    if trace.rows.iter().all(|r| r.detection_status.is_empty()) {
        return None;
    }
    let mut errors: Vec<Real> = trace
        .rows
        .iter()
        .flat_map(|r| r.detection_error_px.iter().copied())
        .filter(|e| e.is_finite())
        .collect();
    errors.sort_by(|a, b| a.total_cmp(b));
    let statuses = || trace.rows.iter().flat_map(|r| r.detection_status.iter());
    let count = |f: fn(&DetectionStatus) -> bool| statuses().filter(|s| f(s)).count() as u32;
    let rms = if errors.is_empty() {
        Real::NAN
    } else {
        (errors.iter().map(|e| e * e).sum::<Real>() / errors.len() as Real).sqrt()
    };
    Some(DetectionSummary {
        error_px_rms: rms,
        error_px_p99: super::metrics::percentile(&errors, 0.99),
        error_px_max: errors.last().copied().unwrap_or(Real::NAN),
        outliers: errors.iter().filter(|&&e| e > OUTLIER_PX).count() as u32,
        lost_steps: count(|s| !s.has_position()),
        redetections: count(|s| *s == DetectionStatus::Redetected),
    })
}

/// The first step at which a feature that was detected is not, with its text.
pub(super) fn first_loss(trace: &RunTrace) -> Option<(usize, String)> {
    trace.rows.iter().enumerate().find_map(|(i, r)| {
        r.detection_status
            .iter()
            .position(|s| !s.has_position())
            .map(|f| {
                let status = r.detection_status[f].as_str();
                (i, format!("detector: feature {f} {status} (first loss)"))
            })
    })
}

/// The first detection further than [`OUTLIER_PX`] from the truth, with its text.
pub(super) fn first_outlier(trace: &RunTrace) -> Option<(usize, String)> {
    trace.rows.iter().enumerate().find_map(|(i, r)| {
        r.detection_error_px
            .iter()
            .position(|&e| e > OUTLIER_PX)
            .map(|f| {
                let e = r.detection_error_px[f];
                (i, format!("detector: feature {f} is {e:.1} px from its true projection (first outlier > {OUTLIER_PX} px)"))
            })
    })
}

/// The first step at which a feature's detection lies on another feature, with its text.
pub(super) fn first_swap(trace: &RunTrace) -> Option<(usize, String)> {
    trace.rows.iter().enumerate().find_map(|(i, r)| {
        r.detection_swaps.first().map(|&(f, other)| {
            (
                i,
                format!("detector: feature {f} was detected on feature {other} (swapped)"),
            )
        })
    })
}
