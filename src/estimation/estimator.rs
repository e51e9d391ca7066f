//! What every estimator implements: the [`JacobianEstimator`] trait, the step of data it is
//! fed ([`EstimatorInput`]) and what an update reports ([`EstimatorReport`]).

use crate::math::{DMat, Real, Twist, Vec2};

/// One step of data, as an uncalibrated controller measures it.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorInput<'a> {
    /// s(k): measured pixels per feature; `None` when the feature is not visible.
    pub features_px: &'a [Option<Vec2>],
    /// Δr(k): the camera's pose change since the previous step, `[Δp (m); Δθ (rad)]` in the
    /// believed camera frame at k−1 (see [`super::pose_change`]); `None` at the first step.
    pub pose_change: Option<Twist>,
}

/// What one update did, for the recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EstimatorReport {
    /// Named internals, e.g. `alpha`, `delta_eps`, `innovation_norm_px`, `covariance_trace`.
    pub scalars: Vec<(&'static str, Real)>,
    /// Messages for the event log: a rejected measurement, updates paused at rest.
    pub events: Vec<String>,
}

/// An online estimate of the image Jacobian: one measurement in, the current L̂ out.
pub trait JacobianEstimator: Send {
    /// Kind name (`oracle_truth`, `analytic`, `kf`, `arkf`, `broyden`).
    fn kind(&self) -> &'static str;
    /// Takes step k's measurement; afterwards [`JacobianEstimator::estimate`] is L̂(k).
    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport;
    /// The current estimate L̂ (2m×6: px per metre and px per radian of a twist in the
    /// believed camera frame).
    fn estimate(&self) -> &DMat;
}
