//! `depth`: the image Jacobian in the depth-independent parametrisation, with each feature's
//! inverse depth ρ = 1/Z estimated online (used by `vsc_dij`). The image motion of a point is
//! Δy = ρ L_v(y) Δp + L_ω(y) Δθ (L_v, L_ω: the translational and rotational columns of the
//! interaction matrix at unit depth, from the believed intrinsics), so ρ enters linearly and
//! is the only unknown of the row pair; L̂ = L(y, 1/ρ̂) at the measured pixels.
//!
//! Two updates of ρ̂ from the measured Δy and the believed camera's pose change Δr (the
//! known kinematics and the believed mount, as for every estimator):
//!
//! - **As printed** (`robust = false`): a normalised gradient step on the prediction error,
//!   ρ̂ ← ρ̂ + γ φᵀε / (10⁻⁶ + ‖φ‖²) with φ = L_v Δp and ε = Δy − L_ω Δθ − φ ρ̂ (Cheah et
//!   al.'s depth-only adaptation, He 2022's [27]). Each step fits a share γ of the noise of Δy
//!   divided by ‖φ‖: with pixel noise, ρ̂ follows the noise as the motion slows down.
//! - **Noise-aware** (default): one scalar Kalman filter per feature (Matthies, Kanade &
//!   Szeliski 1989, "Kalman filter-based algorithms for estimating depth from image
//!   sequences"). The prediction is the inverse depth's own kinematics,
//!   ρ(k|k−1) = ρ̂ + ρ̂² Δp_z + ρ̂ (Δθ_x y − Δθ_y x) with (x, y) the believed normalised
//!   coordinates (`model_prediction`); the process noise follows the motion,
//!   q = (κ ρ̂ (ρ̂‖Δp‖ + ‖Δθ‖))² (`motion_process_noise`, κ = `process_noise_factor`); the
//!   measurement noise R̂ per coordinate of Δy is estimated from the pixels' third
//!   differences (`estimate_noise`); the prior is ρ̂₀ = 1/Ẑ with a relative standard deviation
//!   `prior_relative_error` (default 0.5: the assumed depth can be off by half); the variance
//!   is bounded by `covariance_bound` · P₀. The gain P φᵀ / (R̂ + P‖φ‖²) goes to zero as
//!   the motion does, so no gating is needed (`gate` is not used).

use super::robust::{self, RobustSettings, RobustState};
use super::{EstimatorInput, EstimatorReport, JacobianEstimator, PixelHistory, RoughModel};
use crate::math::{DMat, Real, Vec2};
use crate::settings::range;
use serde::Deserialize;

/// `prior_relative_error` of the inverse depths when the settings do not give it.
pub const DEFAULT_DEPTH_PRIOR_RELATIVE_ERROR: Real = 0.5;

/// Inverse depths are kept between 1/20 m⁻¹ and 1/0.02 m⁻¹ (depths 2 cm to 20 m).
const INVERSE_DEPTH_RANGE: (Real, Real) = (1.0 / 20.0, 1.0 / 0.02);

/// R̂ before any measurement, px².
const INITIAL_NOISE_PX2: Real = 0.1;

/// Settings of [`DepthEstimator`] (`vsc_dij`'s `depth` table).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthSettings {
    /// Step γ ∈ (0, 2) of the normalised gradient update as printed. Default 0.5.
    pub rate: Real,
    /// Noise-aware estimation (see the module docs): `false` is the update as printed.
    /// Default on.
    #[serde(deserialize_with = "robust::deserialize")]
    pub robust: RobustSettings,
}

impl Default for DepthSettings {
    fn default() -> Self {
        Self {
            rate: 0.5,
            robust: RobustSettings::default(),
        }
    }
}

impl DepthSettings {
    /// Checks the rate and the noise-aware settings.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate > 0.0 && self.rate < 2.0) {
            return Err(format!(
                "`rate` = {}: must be in (0, 2)",
                range::num(self.rate)
            ));
        }
        self.robust.validate()
    }
}

/// Per-feature inverse depths and the L̂ they give.
pub struct DepthEstimator {
    settings: DepthSettings,
    model: RoughModel,
    /// ρ̂ per feature, 1/m.
    inverse_depth: Vec<Real>,
    /// Variance of ρ̂ per feature, 1/m² (the noise-aware filter).
    variance: Vec<Real>,
    /// The prior variance per feature.
    prior_variance: Vec<Real>,
    history: PixelHistory,
    robust: RobustState,
    l: DMat,
}

impl DepthEstimator {
    /// Every feature at the assumed depth.
    pub fn new(settings: DepthSettings, model: RoughModel) -> Self {
        let m = model.desired_px.len();
        let rho = 1.0 / model.depth_m;
        let relative = settings
            .robust
            .prior_relative_error
            .unwrap_or(DEFAULT_DEPTH_PRIOR_RELATIVE_ERROR);
        let p0 = (relative * rho).powi(2);
        let mut out = Self {
            inverse_depth: vec![rho; m],
            variance: vec![p0; m],
            prior_variance: vec![p0; m],
            history: PixelHistory::default(),
            robust: RobustState::new(INITIAL_NOISE_PX2),
            l: DMat::zeros(2 * m, 6),
            settings,
            model,
        };
        out.rebuild(&vec![None; m]);
        out
    }

    /// The depth estimates Ẑ = 1/ρ̂ per feature, metres.
    pub fn depths_m(&self) -> impl Iterator<Item = Real> + '_ {
        self.inverse_depth.iter().map(|r| 1.0 / r)
    }

    /// L̂ = L(y, 1/ρ̂) at `px` (the desired pixels for features not seen).
    fn rebuild(&mut self, px: &[Option<Vec2>]) {
        for i in 0..self.inverse_depth.len() {
            let p = px
                .get(i)
                .copied()
                .flatten()
                .unwrap_or(self.model.desired_px[i]);
            let rows = self
                .model
                .intrinsics
                .interaction_matrix_point(&p, 1.0 / self.inverse_depth[i]);
            self.l.fixed_view_mut::<2, 6>(2 * i, 0).copy_from(&rows);
        }
    }
}

impl JacobianEstimator for DepthEstimator {
    fn kind(&self) -> &'static str {
        "depth"
    }

    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport {
        let mut report = EstimatorReport::default();
        let px = input.features_px;
        let s = &self.settings;
        self.robust.observe(&s.robust, px, &mut report);
        let changes = self.history.advance(px);
        if let (Some(changes), Some(dr)) = (changes, input.pose_change) {
            let dp = dr.fixed_rows::<3>(0).into_owned();
            let dth = dr.fixed_rows::<3>(3).into_owned();
            let k = &self.model.intrinsics;
            let r_px2 = self.robust.r_px2(&s.robust, INITIAL_NOISE_PX2);
            let (lo, hi) = INVERSE_DEPTH_RANGE;
            let mut innovation_sq = 0.0;
            for (i, dy) in changes {
                // s(k−1): the history pairs only features seen at both steps.
                let Some(now) = px[i] else { continue };
                let a = now - dy;
                let l1 = k.interaction_matrix_point(&a, 1.0);
                let phi = l1.fixed_columns::<3>(0) * dp; // ∂Δy/∂ρ
                let rot = l1.fixed_columns::<3>(3) * dth;
                let rho = &mut self.inverse_depth[i];
                if !s.robust.enabled {
                    let eps = dy - rot - phi * *rho;
                    innovation_sq += eps.norm_squared();
                    *rho =
                        (*rho + s.rate * phi.dot(&eps) / (1e-6 + phi.norm_squared())).clamp(lo, hi);
                    continue;
                }
                let p = &mut self.variance[i];
                let before = *rho;
                if s.robust.predicts_with_model() {
                    let x = (a.x - k.cx_px) / k.fx_px;
                    let y = (a.y - k.cy_px) / k.fy_px;
                    *rho += before * before * dp.z + before * (dth.x * y - dth.y * x);
                }
                if s.robust.motion_process_noise {
                    let motion = before * dp.norm() + dth.norm();
                    *p += (s.robust.process_noise_factor * before * motion).powi(2);
                }
                let eps = dy - rot - phi * *rho;
                innovation_sq += eps.norm_squared();
                let phi_sq = phi.norm_squared();
                let gain = *p / (r_px2 + *p * phi_sq);
                *rho = (*rho + gain * phi.dot(&eps)).clamp(lo, hi);
                *p *= r_px2 / (r_px2 + *p * phi_sq);
                if let Some(bound) = s.robust.bound(self.prior_variance[i]) {
                    *p = p.min(bound);
                }
            }
            report
                .scalars
                .push(("innovation_norm_px", innovation_sq.sqrt()));
            if s.robust.enabled {
                report
                    .scalars
                    .push(("covariance_trace", self.variance.iter().sum()));
            }
        }
        self.rebuild(px);
        report
    }

    fn estimate(&self) -> &DMat {
        &self.l
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::math::{Twist, Vec3};

    /// One point 0.3 m in front of a camera that translates sideways and forwards, noise-free
    /// pixels from the true projection: both updates learn ρ = 1/0.3 from the assumed 0.5 m.
    #[test]
    fn both_updates_learn_the_inverse_depth() {
        let k = Intrinsics {
            fx_px: 800.0,
            fy_px: 800.0,
            cx_px: 320.0,
            cy_px: 240.0,
        };
        let model = RoughModel {
            intrinsics: k,
            depth_m: 0.5,
            desired_px: vec![Vec2::new(320.0, 240.0)],
        };
        for robust in [RobustSettings::default(), RobustSettings::off()] {
            let settings = DepthSettings {
                robust,
                ..DepthSettings::default()
            };
            let mut est = DepthEstimator::new(settings, model.clone());
            // The point in the camera frame; the camera moves by dp each step.
            let mut point = Vec3::new(0.02, -0.01, 0.3);
            let dp = Vec3::new(0.002, 0.0, 0.0005);
            let mut dr = None;
            for _ in 0..200 {
                let px = k.project(&point).unwrap();
                est.update(&EstimatorInput {
                    features_px: &[Some(px)],
                    pose_change: dr,
                });
                point -= dp;
                dr = Some(Twist::new(dp.x, dp.y, dp.z, 0.0, 0.0, 0.0));
            }
            let z = est.depths_m().next().unwrap();
            assert!((z - point.z).abs() < 0.01, "{z} vs {}", point.z);
        }
    }
}
