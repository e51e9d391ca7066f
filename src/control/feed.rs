//! What the image-Jacobian controllers share each step: an estimator fed with the measured
//! pixels and the believed camera's pose change, and the visible features as stacked
//! coordinates.

use super::{Observation, Prior};
use crate::estimation::{
    self, pose_change, ArkfSettings, EstimatorInput, EstimatorKind, EstimatorReport,
    EstimatorSettings, JacobianEstimator, KfSettings,
};
use crate::math::{DMat, DVec, Iso3, Real};

/// An estimator fed from observations: Δr comes from the known kinematics and the believed
/// mount, never from the true camera. `E` is any estimator (by default a boxed one of the
/// registry; `vsc_dij` keeps its concrete [`crate::estimation::DepthEstimator`] to log the
/// depths).
pub struct JacobianFeed<E: JacobianEstimator + ?Sized = dyn JacobianEstimator> {
    estimator: Box<E>,
    prev_world_from_camera: Option<Iso3>,
}

impl JacobianFeed {
    /// A feed with the estimator `kind` of the catalogue ([`crate::estimation::catalog`])
    /// with these settings, starting from the prior's rough model.
    pub fn of_kind(kind: EstimatorKind, settings: &EstimatorSettings, prior: &Prior) -> Self {
        Self::new(estimation::build(kind, settings, &prior.rough_model()))
    }

    /// A feed with the Kalman-type estimator `kind` (`kf` or `arkf`) of these settings,
    /// starting from the prior's rough model.
    pub fn kalman(
        kind: EstimatorKind,
        kf: &KfSettings,
        arkf: &ArkfSettings,
        prior: &Prior,
    ) -> Self {
        let settings = EstimatorSettings {
            kf: kf.clone(),
            arkf: arkf.clone(),
            ..EstimatorSettings::default()
        };
        Self::of_kind(kind, &settings, prior)
    }
}

impl<E: JacobianEstimator + ?Sized> JacobianFeed<E> {
    /// Wraps an estimator.
    pub fn new(estimator: Box<E>) -> Self {
        Self {
            estimator,
            prev_world_from_camera: None,
        }
    }

    /// Updates L̂ with this step's observation.
    pub fn update(&mut self, prior: &Prior, obs: &Observation) -> EstimatorReport {
        let world_from_camera = prior.kinematics.fk(obs.q) * prior.ee_from_camera;
        self.estimator.update(&EstimatorInput {
            features_px: obs.features_px,
            pose_change: self
                .prev_world_from_camera
                .replace(world_from_camera)
                .map(|prev| pose_change(&prev, &world_from_camera)),
        })
    }

    /// The current L̂ (2m × 6).
    pub fn estimate(&self) -> &DMat {
        self.estimator.estimate()
    }

    /// The estimator.
    pub fn estimator(&self) -> &E {
        &self.estimator
    }
}

/// The image Jacobian a controller uses this step: `own` (its estimate, or its fixed
/// matrix), unless the observation hands it the truth (`diagnose`'s `+true_jacobian`
/// variants only, [`Observation::true_jacobian`]); then the truth, and beside it
/// `("estimate_error_fro", ‖own − L‖_F)`, for the record: the estimator still runs, its
/// output unused.
pub fn jacobian_in_use(obs: &Observation, own: &DMat) -> (DMat, Option<(String, Real)>) {
    match obs.true_jacobian {
        Some(truth) if truth.shape() == own.shape() => (
            truth.clone(),
            Some(("estimate_error_fro".to_string(), (own - truth).norm())),
        ),
        _ => (own.clone(), None),
    }
}

/// The features visible in an observation, stacked as (u, v) pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct VisibleFeatures {
    /// Feature indices.
    pub indices: Vec<usize>,
    /// Their rows in a 2m-row matrix (2i, 2i+1).
    pub rows: Vec<usize>,
    /// Measured pixels, stacked.
    pub measured_px: DVec,
    /// Desired pixels, stacked.
    pub desired_px: DVec,
}

impl VisibleFeatures {
    /// The visible features of `obs`.
    pub fn of(prior: &Prior, obs: &Observation) -> Self {
        let indices: Vec<usize> = (0..prior.desired_px.len())
            .filter(|&i| obs.features_px[i].is_some())
            .collect();
        let rows: Vec<usize> = indices.iter().flat_map(|&i| [2 * i, 2 * i + 1]).collect();
        let stack = |f: &dyn Fn(usize) -> [f64; 2]| {
            DVec::from_iterator(rows.len(), indices.iter().flat_map(|&i| f(i)))
        };
        let measured_px = stack(&|i| {
            let v = obs.features_px[i].expect("visible");
            [v.x, v.y]
        });
        let desired_px = stack(&|i| {
            let d = prior.desired_px[i];
            [d.x, d.y]
        });
        Self {
            indices,
            rows,
            measured_px,
            desired_px,
        }
    }

    /// True when no feature is visible.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The rows of `l` (2m × k) that belong to the visible features.
    pub fn rows_of(&self, l: &DMat) -> DMat {
        DMat::from_fn(self.rows.len(), l.ncols(), |r, c| l[(self.rows[r], c)])
    }
}
