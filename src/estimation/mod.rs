//! Online image-Jacobian estimation: the [`JacobianEstimator`] trait and one implementation
//! per file — `oracle` (the truth, a reference only), `analytic` (the rough model: believed
//! intrinsics and depth), `kf` (Qian & Su 2002), `arkf` (Han 2024 Algorithm 1, with a fast
//! block path and the full 48-state reference form), `broyden` (Jagersand 1997, optionally
//! with forgetting) and `depth` (the depth-independent parametrisation: one inverse depth per
//! feature, used by `vsc_dij`).
//!
//! Every estimator maps a camera twist expressed in the *believed* camera frame (the frame
//! the controller can compute from the robot's kinematics and the believed mount) to pixel
//! velocities. The pose change Δr(k) it is fed is computed the same way, by [`pose_change`].
//! Estimators see only what an uncalibrated controller measures: pixels (missing when not
//! visible) and that pose change.

mod analytic;
mod arkf;
mod broyden;
mod depth;
mod kf;
mod oracle;
pub mod robust;

pub use analytic::AnalyticJacobian;
pub use arkf::{
    adaptive_factor, AlphaShape, AlphaZero, Arkf, ArkfForm, ArkfSettings, InnovationCovariance,
    ROBUST_ALPHA_FLOOR,
};
pub use broyden::{Broyden, BroydenSettings};
pub use depth::{DepthEstimator, DepthSettings, DEFAULT_DEPTH_PRIOR_RELATIVE_ERROR};
pub use kf::{Kf, KfSettings};
pub use oracle::OracleTruth;
pub use robust::RobustSettings;

use crate::camera::Intrinsics;
use crate::math::{DMat, Iso3, Real, Twist, Vec2};
use crate::scene::range;
use nalgebra as na;
use serde::Deserialize;

/// One step of data, as an uncalibrated controller measures it.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorInput<'a> {
    /// s(k): measured pixels per feature; `None` when the feature is not visible.
    pub features_px: &'a [Option<Vec2>],
    /// Δr(k): the camera's pose change since the previous step, `[Δp (m); Δθ (rad)]` in the
    /// believed camera frame at k−1 (see [`pose_change`]); `None` at the first step.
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

/// Which estimator a controller uses (scene key `estimator`, CLI `--estimator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// The rough analytic model (believed intrinsics, assumed depth).
    Analytic,
    /// Kalman filter on the rows of L (Qian & Su 2002).
    Kf,
    /// Adaptive robust Kalman filter (Han 2024 Algorithm 1).
    Arkf,
    /// Broyden rank-one secant updates (Jagersand 1997).
    Broyden,
}

impl EstimatorKind {
    /// Every kind with its scene/CLI name.
    pub const ALL: [(EstimatorKind, &'static str); 4] = [
        (EstimatorKind::Analytic, "analytic"),
        (EstimatorKind::Kf, "kf"),
        (EstimatorKind::Arkf, "arkf"),
        (EstimatorKind::Broyden, "broyden"),
    ];

    /// The scene/CLI name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(k, _)| *k == self)
            .map(|(_, n)| *n)
            .unwrap_or("analytic")
    }

    /// Parses a scene/CLI name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.iter().find(|(_, n)| *n == name).map(|(k, _)| *k)
    }
}

/// Which analytic approximation (also the starting estimate of the data-driven ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InteractionChoice {
    /// L̂(s, Ẑ): current measured pixels, assumed depth.
    #[default]
    Current,
    /// L̂(s*, Ẑ): desired pixels, assumed depth (constant).
    Desired,
    /// ½ (L̂(s, Ẑ) + L̂(s*, Ẑ)).
    Mean,
}

/// Where a data-driven estimator starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InitialEstimate {
    /// The rough analytic model at the first measured pixels (believed intrinsics, assumed
    /// depth, believed mount). Default.
    #[default]
    Analytic,
    /// All zeros: nothing known.
    Zero,
}

/// What the estimators may know before the run (believed values, never the truth).
#[derive(Debug, Clone)]
pub struct RoughModel {
    /// Believed intrinsics.
    pub intrinsics: Intrinsics,
    /// Assumed depth of every feature, metres.
    pub depth_m: Real,
    /// Desired pixels (used by the `desired` and `mean` analytic choices).
    pub desired_px: Vec<Vec2>,
}

/// Builds an estimator of `kind` with its settings.
pub fn build(
    kind: EstimatorKind,
    settings: &EstimatorSettings,
    model: &RoughModel,
) -> Box<dyn JacobianEstimator> {
    match kind {
        EstimatorKind::Analytic => {
            Box::new(AnalyticJacobian::new(model.clone(), settings.interaction))
        }
        EstimatorKind::Kf => Box::new(Kf::new(settings.kf.clone(), model.clone())),
        EstimatorKind::Arkf => Box::new(Arkf::new(settings.arkf.clone(), model.clone())),
        EstimatorKind::Broyden => Box::new(Broyden::new(settings.broyden.clone(), model.clone())),
    }
}

/// The settings of every estimator, as a controller carries them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EstimatorSettings {
    /// Analytic choice.
    pub interaction: InteractionChoice,
    /// `kf` settings.
    pub kf: KfSettings,
    /// `arkf` settings.
    pub arkf: ArkfSettings,
    /// `broyden` settings.
    pub broyden: BroydenSettings,
}

impl EstimatorSettings {
    /// Checks every estimator's settings.
    pub fn validate(&self) -> Result<(), String> {
        self.kf.validate().map_err(|e| range::nested("kf", e))?;
        self.arkf.validate().map_err(|e| range::nested("arkf", e))?;
        self.broyden
            .validate()
            .map_err(|e| range::nested("broyden", e))
    }
}

/// Δr between two camera poses (world_from_camera at k−1 and at k), in the camera frame at
/// k−1: `[R₀ᵀ(p₁ − p₀); θ]` with θ the rotation vector of `R₀ᵀR₁`. To first order this is the
/// body twist times the period, which is what L multiplies.
pub fn pose_change(world_from_camera_prev: &Iso3, world_from_camera: &Iso3) -> Twist {
    let rel = world_from_camera_prev.inverse() * world_from_camera;
    let dp = rel.translation.vector;
    let dth = rel.rotation.scaled_axis();
    Twist::new(dp.x, dp.y, dp.z, dth.x, dth.y, dth.z)
}

/// The previous step's pixels of a data-driven estimator.
#[derive(Debug, Clone, Default)]
pub(crate) struct PixelHistory {
    prev_px: Option<Vec<Option<Vec2>>>,
}

impl PixelHistory {
    /// Stores s(k) and returns Z(k) = s(k) − s(k−1) as `(feature, Δs)` for the features
    /// visible at both steps; `None` at the first step (the estimator initialises then).
    pub fn advance(&mut self, px: &[Option<Vec2>]) -> Option<Vec<(usize, Vec2)>> {
        let prev = self.prev_px.replace(px.to_vec())?;
        Some(
            prev.iter()
                .zip(px)
                .enumerate()
                .filter_map(|(i, (p, c))| match (p, c) {
                    (Some(p), Some(c)) => Some((i, c - p)),
                    _ => None,
                })
                .collect(),
        )
    }
}

/// The rough analytic L at `pixels` (rows of missing features: the desired pixels' rows).
pub(crate) fn analytic_matrix(
    model: &RoughModel,
    choice: InteractionChoice,
    pixels: &[Option<Vec2>],
) -> DMat {
    let m = model.desired_px.len();
    let mut l = DMat::zeros(2 * m, 6);
    for i in 0..m {
        let s_star = model.desired_px[i];
        let s = pixels.get(i).copied().flatten().unwrap_or(s_star);
        let k = &model.intrinsics;
        let li = match choice {
            InteractionChoice::Current => k.interaction_matrix_point(&s, model.depth_m),
            InteractionChoice::Desired => k.interaction_matrix_point(&s_star, model.depth_m),
            InteractionChoice::Mean => {
                (k.interaction_matrix_point(&s, model.depth_m)
                    + k.interaction_matrix_point(&s_star, model.depth_m))
                    * 0.5
            }
        };
        l.fixed_view_mut::<2, 6>(2 * i, 0).copy_from(&li);
    }
    l
}

/// The starting estimate for a data-driven estimator.
pub(crate) fn initial_matrix(
    model: &RoughModel,
    initial: InitialEstimate,
    pixels: &[Option<Vec2>],
) -> DMat {
    match initial {
        InitialEstimate::Analytic => analytic_matrix(model, InteractionChoice::Current, pixels),
        InitialEstimate::Zero => DMat::zeros(2 * model.desired_px.len(), 6),
    }
}

/// Row `r` of L̂ as a 6-vector.
pub(crate) fn row6(l: &DMat, r: usize) -> na::Vector6<Real> {
    na::Vector6::from_iterator(l.row(r).iter().copied())
}

/// Tracks whether updates are paused because the pose change is too small, so that an event
/// is emitted when they pause and when they resume (not once per idle step).
#[derive(Debug, Clone, Default)]
pub(crate) struct RestTracker {
    idle_steps: u64,
}

impl RestTracker {
    /// Notes an idle step; returns the event text when this starts a pause.
    pub fn idle(&mut self, norm: Real, threshold: Real) -> Option<String> {
        self.idle_steps += 1;
        (self.idle_steps == 1).then(|| {
            format!("Jacobian updates paused: pose change {norm:.3e} below {threshold:.1e}")
        })
    }

    /// Notes an active step; returns the event text when this ends a pause.
    pub fn active(&mut self) -> Option<String> {
        let idle = std::mem::take(&mut self.idle_steps);
        (idle > 0).then(|| format!("Jacobian updates resumed after {idle} idle steps"))
    }
}

/// Scales a symmetric 6×6 covariance block down so that its largest diagonal entry is at
/// most `cap` (an unexcited direction otherwise grows without bound, by Q every step, or
/// geometrically under an adaptive factor or a forgetting factor < 1).
pub(crate) fn cap_block(p: &mut na::Matrix6<Real>, cap: Real) {
    let max = p.diagonal().max();
    if max > cap {
        *p *= cap / max;
    }
}
