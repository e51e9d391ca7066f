//! `broyden`: rank-one secant updates of L̂ (Jagersand, Fuentes, Nelson 1997):
//! L̂ ← L̂ + γ (Z − L̂Δr) Δrᵀ / (ΔrᵀΔr), which with γ = 1 makes L̂Δr = Z exactly (the secant
//! condition). With a forgetting factor λ < 1 it becomes the exponentially weighted
//! recursive least-squares form of Hosoda & Asada 1994 / Piepmeier et al. 2004:
//! g = PΔr / (λ + ΔrᵀPΔr), L̂ ← L̂ + (Z − L̂Δr) gᵀ, P ← (P − g ΔrᵀP) / λ.

use super::robust::{self, RobustSettings, RobustState, RowPrior};
use super::{
    cap_block, initial_matrix, EstimatorInput, EstimatorReport, InitialEstimate, JacobianEstimator,
    PixelHistory, RestTracker, RoughModel,
};
use crate::math::{DMat, Real};
use crate::settings::range;
use nalgebra as na;
use serde::Deserialize;

/// Settings of [`Broyden`] (scene table `broyden = { ... }` of a controller).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BroydenSettings {
    /// Step γ ∈ (0, 1] of the plain update. Default 1 (secant condition exact).
    pub step: Real,
    /// Forgetting factor λ ∈ (0, 1]: when set, the RLS form is used. Default none.
    pub forgetting: Option<Real>,
    /// Initial RLS covariance P₀ = p0·I. Default 1.
    pub p0: Real,
    /// Starting estimate. Default `analytic`.
    pub initial: InitialEstimate,
    /// Below this ‖Δr‖ (m and rad together) the update is skipped. Default 1e-6: a secant
    /// step through a tiny Δr amplifies pixel noise by 1/‖Δr‖.
    pub min_pose_change: Real,
    /// Largest variance of the RLS covariance (scaled down beyond). Default 1e6.
    pub covariance_cap: Real,
    /// Noise-aware estimation (see [`RobustSettings`]): `false` is the update as printed.
    /// Default on. With it on, the update is always the RLS form in its Kalman reading:
    /// g = PΔr / (R̂ + ΔrᵀPΔr) with R̂ estimated from the innovations (starting at 0.1 px²),
    /// P₀ = w·I from the rough model's prior (`prior_relative_error`), P growing with the
    /// motion (the motion-scaled process noise) and by 1/λ with `forgetting`, bounded. The
    /// plain secant step (γ = 1) fits every Z exactly and so every pixel of noise, divided by
    /// ‖Δr‖; the Kalman form averages over the motion. Gating and the rough model's
    /// prediction of L apply as for `kf`.
    #[serde(deserialize_with = "robust::deserialize")]
    pub robust: RobustSettings,
}

impl Default for BroydenSettings {
    fn default() -> Self {
        Self {
            step: 1.0,
            forgetting: None,
            p0: 1.0,
            initial: InitialEstimate::Analytic,
            min_pose_change: 1e-6,
            covariance_cap: 1e6,
            robust: RobustSettings::default(),
        }
    }
}

impl BroydenSettings {
    /// Checks the step, the forgetting factor and the RLS covariance.
    pub fn validate(&self) -> Result<(), String> {
        range::positive("step", self.step, 1.0)?;
        if let Some(l) = self.forgetting {
            range::positive("forgetting", l, 1.0)?;
        }
        range::positive("p0", self.p0, range::MAX_WEIGHT)?;
        super::kf::check_covariance_cap(self.covariance_cap, self.p0)?;
        range::non_negative("min_pose_change", self.min_pose_change, 1.0)?;
        self.robust.validate()
    }
}

/// R̂ of the noise-aware form before any measurement (Broyden has no `r` setting), px².
const INITIAL_NOISE_PX2: Real = 0.1;

/// The Broyden estimator.
pub struct Broyden {
    settings: BroydenSettings,
    model: RoughModel,
    l: DMat,
    /// RLS covariance (used with a forgetting factor).
    p: na::Matrix6<Real>,
    history: PixelHistory,
    rest: RestTracker,
    robust: RobustState,
    /// The prior of the shared covariance, SI, for the robust step: the largest row's
    /// variance (what the bound is relative to) and the mean of the rows' structured priors.
    prior: RowPrior,
}

impl Broyden {
    /// An estimator for `model.desired_px.len()` features; it starts at the first update.
    pub fn new(settings: BroydenSettings, model: RoughModel) -> Self {
        Self {
            l: DMat::zeros(2 * model.desired_px.len(), 6),
            p: na::Matrix6::identity() * settings.p0,
            prior: RowPrior::flat(settings.p0),
            settings,
            model,
            history: PixelHistory::default(),
            rest: RestTracker::default(),
            robust: RobustState::new(INITIAL_NOISE_PX2),
        }
    }
}

impl JacobianEstimator for Broyden {
    fn kind(&self) -> &'static str {
        "broyden"
    }

    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport {
        let mut report = EstimatorReport::default();
        let px = input.features_px;
        self.robust.observe(&self.settings.robust, px, &mut report);
        let Some(changes) = self.history.advance(px) else {
            let s = &self.settings;
            self.l = initial_matrix(&self.model, s.initial, px);
            let rows = self.robust.start(&s.robust, &self.model, px, s.p0, 1.0);
            let largest = rows.iter().map(|r| r.variance).fold(0.0, Real::max);
            self.prior = RowPrior::flat(if largest > 0.0 { largest } else { s.p0 });
            if s.robust.prior_from_model() {
                let mean =
                    rows.iter().map(|r| r.variance).sum::<Real>() / rows.len().max(1) as Real;
                self.p = na::Matrix6::identity() * mean;
                // The structured prior: the mean of the rows'.
                let diagonals: Vec<_> = rows.iter().filter_map(|r| r.diagonal).collect();
                if !diagonals.is_empty() {
                    let d = diagonals.iter().sum::<na::Vector6<Real>>() / diagonals.len() as Real;
                    self.p = na::Matrix6::from_diagonal(&d);
                    self.prior.diagonal = Some(d);
                }
            }
            return report;
        };
        self.robust
            .predict(&self.settings.robust, &self.model, px, &mut self.l);
        let dr = input.pose_change.unwrap_or_default();
        let s = &self.settings;
        let robust_step = s.robust.enabled;
        if dr.norm() < s.min_pose_change || changes.is_empty() {
            report
                .events
                .extend(self.rest.idle(dr.norm(), s.min_pose_change));
            return report;
        }
        report.events.extend(self.rest.active());
        let rows: Vec<(usize, Real)> = changes
            .iter()
            .flat_map(|&(i, dz)| [(2 * i, dz.x), (2 * i + 1, dz.y)])
            .collect();
        let predicted = |l: &DMat, r: usize| (0..6).map(|c| l[(r, c)] * dr[c]).sum::<Real>();
        let (mut innovation_sq, mut signal_sq) = (0.0, 0.0);
        for &(r, z) in &rows {
            let p = predicted(&self.l, r);
            innovation_sq += (z - p).powi(2);
            signal_sq += p * p;
        }
        let r_noise = self.robust.r_px2(&s.robust, INITIAL_NOISE_PX2);
        let open = self
            .robust
            .gate(&s.robust, signal_sq, rows.len(), r_noise, &mut report);
        report
            .scalars
            .push(("innovation_norm_px", innovation_sq.sqrt()));
        if !open {
            return report;
        }
        // The gain row gᵀ shared by every row of L̂ (the robust plain step has one per row).
        let shared: Option<na::Vector6<Real>> = match (s.forgetting, robust_step) {
            (None, false) => Some(dr * (s.step / dr.norm_squared())),
            (forgetting, _) => {
                let lambda = forgetting.unwrap_or(1.0);
                if robust_step {
                    // The Kalman reading of the secant update: P grows with the motion (the
                    // motion-scaled process noise of the mean row), not with time.
                    let mean_row = (0..self.l.nrows())
                        .map(|r| self.l.row(r).norm())
                        .sum::<Real>()
                        / self.l.nrows().max(1) as Real;
                    let q = s
                        .robust
                        .process_noise(
                            &na::Vector6::from_element(mean_row / 6f64.sqrt()),
                            &dr,
                            self.model.depth_m,
                            1.0,
                        )
                        .unwrap_or(0.0);
                    self.p += self.prior.spread(q);
                }
                let pd = self.p * dr;
                let denominator = if robust_step { r_noise } else { lambda };
                let g = pd / (denominator + dr.dot(&pd));
                self.p = (self.p - g * pd.transpose()) / lambda;
                self.p = (self.p + self.p.transpose()) * 0.5;
                self.prior.bound(&s.robust, &mut self.p);
                cap_block(&mut self.p, s.covariance_cap);
                Some(g)
            }
        };
        for &(r, z) in &rows {
            let eps = z - predicted(&self.l, r);
            let gain = shared.unwrap_or_default();
            for c in 0..6 {
                self.l[(r, c)] += eps * gain[c];
            }
        }
        report
    }

    fn estimate(&self) -> &DMat {
        &self.l
    }
}
