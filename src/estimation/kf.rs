//! `kf`: Kalman-filter estimation of the image Jacobian (Qian & Su 2002). The state is the
//! rows of L (random walk, covariance Q), the measurement Z(k) = s(k) − s(k−1) = H(k)Φ + v
//! with H = blockdiag(Δrᵀ) (covariance R). With P₀, Q and R multiples of the identity the
//! covariance stays block-diagonal, one 6×6 block per row of L; this filter keeps one block
//! per row (rows of features that are not seen only predict), which is exact.

use super::robust::{self, RobustSettings, RobustState, RowPrior};
use super::{
    cap_block, initial_matrix, row6, EstimatorInput, EstimatorReport, InitialEstimate,
    JacobianEstimator, PixelHistory, RestTracker, RoughModel,
};
use crate::math::{DMat, Real};
use crate::settings::range;
use nalgebra as na;
use serde::Deserialize;

/// Settings of [`Kf`] (scene table `kf = { ... }` of a controller).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KfSettings {
    /// Initial state covariance P₀ = p0·I. Default 10 (Han 2024).
    pub p0: Real,
    /// Process noise Q = q·I per step. Default 0.1.
    pub q: Real,
    /// Measurement noise R = r·I, px². Default 0.1.
    pub r: Real,
    /// Starting estimate. Default `analytic`.
    pub initial: InitialEstimate,
    /// Below this ‖Δr‖ (m and rad together) the update is skipped. Default 1e-9.
    pub min_pose_change: Real,
    /// Unit of the pose change the filter works in, metres (translation) and radians
    /// (rotation): P₀, Q and R are in (px per unit)². Default 1e-3 (mm and mrad), in which
    /// the paper's P₀ = 10, Q = 0.1, R = 0.1 are a weak prior on entries of a few px/mm; in
    /// SI units (1.0) the same numbers claim to know entries of ~3000 px/m to ±3.
    pub pose_unit: Real,
    /// Largest variance any covariance block may reach (it is scaled down beyond).
    /// Default 1e6.
    pub covariance_cap: Real,
    /// Noise-aware estimation (R from the innovations, excitation gating, bounded
    /// covariance; see [`RobustSettings`]): `false` is the filter as printed. Default on.
    #[serde(deserialize_with = "robust::deserialize")]
    pub robust: RobustSettings,
}

impl Default for KfSettings {
    fn default() -> Self {
        Self {
            p0: 10.0,
            q: 0.1,
            r: 0.1,
            initial: InitialEstimate::Analytic,
            min_pose_change: 1e-9,
            pose_unit: 1e-3,
            covariance_cap: 1e6,
            robust: RobustSettings::default(),
        }
    }
}

impl KfSettings {
    /// Checks that the covariances are positive.
    pub fn validate(&self) -> Result<(), String> {
        check_filter_settings(
            self.p0,
            self.q,
            self.r,
            self.min_pose_change,
            self.covariance_cap,
        )?;
        check_pose_unit(self.pose_unit)?;
        self.robust.validate()
    }
}

/// The pose unit must be a plausible positive length: 1 nm to 1 km.
pub(crate) fn check_pose_unit(unit: Real) -> Result<(), String> {
    range::within("pose_unit", unit, 1e-9, 1e3).map(|_| ())
}

/// Shared by the Kalman-type settings: p0 > 0, q ≥ 0, r > 0 (all bounded by
/// [`range::MAX_WEIGHT`]), 0 ≤ min_pose_change ≤ 1, p0 < covariance_cap (finite or inf).
pub(crate) fn check_filter_settings(
    p0: Real,
    q: Real,
    r: Real,
    min_pose_change: Real,
    covariance_cap: Real,
) -> Result<(), String> {
    range::positive("p0", p0, range::MAX_WEIGHT)?;
    range::non_negative("q", q, range::MAX_WEIGHT)?;
    range::positive("r", r, range::MAX_WEIGHT)?;
    range::non_negative("min_pose_change", min_pose_change, 1.0)?;
    check_covariance_cap(covariance_cap, p0)
}

/// The covariance cap: above p0, finite up to 1e30 or inf (no cap).
pub(crate) fn check_covariance_cap(covariance_cap: Real, p0: Real) -> Result<(), String> {
    range::positive_or_unlimited("covariance_cap", covariance_cap, 1e30)?;
    if covariance_cap <= p0 {
        return Err(format!(
            "`covariance_cap` = {}: must exceed p0 = {}",
            range::num(covariance_cap),
            range::num(p0)
        ));
    }
    Ok(())
}

/// The Kalman-filter estimator.
pub struct Kf {
    settings: KfSettings,
    model: RoughModel,
    l: DMat,
    /// One covariance block per row of L.
    p: Vec<na::Matrix6<Real>>,
    history: PixelHistory,
    rest: RestTracker,
    robust: RobustState,
    /// P₀ per row, pose units (the bound of the robust settings is relative to it).
    p0_rows: Vec<RowPrior>,
}

impl Kf {
    /// A filter for `model.desired_px.len()` features; it starts at the first update.
    pub fn new(settings: KfSettings, model: RoughModel) -> Self {
        let rows = 2 * model.desired_px.len();
        Self {
            l: DMat::zeros(rows, 6),
            p: vec![na::Matrix6::identity() * settings.p0; rows],
            robust: RobustState::new(settings.r),
            p0_rows: vec![RowPrior::flat(settings.p0); rows],
            settings,
            model,
            history: PixelHistory::default(),
            rest: RestTracker::default(),
        }
    }

    /// Trace of the covariance (all blocks).
    pub fn covariance_trace(&self) -> Real {
        self.p.iter().map(|b| b.trace()).sum()
    }
}

impl JacobianEstimator for Kf {
    fn kind(&self) -> &'static str {
        "kf"
    }

    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport {
        let mut report = EstimatorReport::default();
        let s = &self.settings;
        let px = input.features_px;
        self.robust.observe(&s.robust, px, &mut report);
        let Some(changes) = self.history.advance(px) else {
            self.l = initial_matrix(&self.model, s.initial, px);
            self.p0_rows = self
                .robust
                .start(&s.robust, &self.model, px, s.p0, s.pose_unit);
            for (b, prior) in self.p.iter_mut().zip(&self.p0_rows) {
                *b = prior.block();
            }
            return report;
        };
        self.robust.predict(&s.robust, &self.model, px, &mut self.l);
        let dr = input.pose_change.unwrap_or_default();
        if let Some(a) = s.robust.reversion(&dr, self.model.depth_m) {
            // Towards the rough model, as a Gauss–Markov process with stationary variance P₀.
            for (r, b) in self.p.iter_mut().enumerate() {
                if let Some(la) = self.robust.analytic_rows(r / 2) {
                    for c in 0..6 {
                        let prior = la[(r % 2, c)];
                        self.l[(r, c)] = prior + a * (self.l[(r, c)] - prior);
                    }
                    *b = *b * (a * a) + self.p0_rows[r].block() * (1.0 - a * a);
                }
            }
        }
        for (r, b) in self.p.iter_mut().enumerate() {
            let q = s
                .robust
                .process_noise(&row6(&self.l, r), &dr, self.model.depth_m, s.pose_unit)
                .unwrap_or(s.q);
            *b += self.p0_rows[r].spread(q);
        }
        if dr.norm() < s.min_pose_change || changes.is_empty() {
            report
                .events
                .extend(self.rest.idle(dr.norm(), s.min_pose_change));
        } else {
            report.events.extend(self.rest.active());
            // Work in pose units: L̂Δr is unit-free, the gain is per unit.
            let dr_si = dr;
            let dr = dr / s.pose_unit;
            let rows: Vec<(usize, Real)> = changes
                .iter()
                .flat_map(|&(i, dz)| [(2 * i, dz.x), (2 * i + 1, dz.y)])
                .collect();
            // The innovations and the expected signal at the prediction.
            let (mut innovation_sq, mut signal_sq) = (0.0, 0.0);
            for &(r, z) in &rows {
                let predicted = row6(&self.l, r).dot(&dr_si);
                innovation_sq += (z - predicted).powi(2);
                signal_sq += predicted * predicted;
            }
            let r_noise = self.robust.r_px2(&s.robust, s.r);
            let open = self
                .robust
                .gate(&s.robust, signal_sq, rows.len(), r_noise, &mut report);
            if open {
                for &(r, z) in &rows {
                    let p = &mut self.p[r];
                    let pd = *p * dr;
                    let gain = pd / (dr.dot(&pd) + r_noise);
                    let eps = z - row6(&self.l, r).dot(&dr_si);
                    for c in 0..6 {
                        self.l[(r, c)] += gain[c] * eps / s.pose_unit;
                    }
                    *p -= gain * pd.transpose();
                    *p = (*p + p.transpose()) * 0.5;
                }
            }
            report
                .scalars
                .push(("innovation_norm_px", innovation_sq.sqrt()));
        }
        for (b, prior) in self.p.iter_mut().zip(&self.p0_rows) {
            prior.bound(&s.robust, b);
            cap_block(b, s.covariance_cap);
        }
        report
            .scalars
            .push(("covariance_trace", self.covariance_trace()));
        report
    }

    fn estimate(&self) -> &DMat {
        &self.l
    }
}
