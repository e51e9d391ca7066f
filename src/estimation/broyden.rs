//! `broyden`: rank-one secant updates of L̂ (Jagersand, Fuentes, Nelson 1997):
//! L̂ ← L̂ + γ (Z − L̂Δr) Δrᵀ / (ΔrᵀΔr), which with γ = 1 makes L̂Δr = Z exactly (the secant
//! condition). With a forgetting factor λ < 1 it becomes the exponentially weighted
//! recursive least-squares form of Hosoda & Asada 1994 / Piepmeier et al. 2004:
//! g = PΔr / (λ + ΔrᵀPΔr), L̂ ← L̂ + (Z − L̂Δr) gᵀ, P ← (P − g ΔrᵀP) / λ.

use super::robust::{self, NoiseEstimate, RobustSettings};
use super::{
    cap_block, initial_matrix, EstimatorInput, EstimatorReport, GateTracker, InitialEstimate,
    JacobianEstimator, PixelHistory, RestTracker, RoughModel,
};
use crate::math::{DMat, Real};
use crate::scene::range;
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
    /// Noise-aware estimation (see [`RobustSettings`]; Broyden has no R: the noise estimate
    /// only sets the gate, starting at 0.1 px², and the bound applies to the RLS covariance):
    /// `false` is the update as printed. Default on.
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

/// The Broyden estimator.
pub struct Broyden {
    settings: BroydenSettings,
    model: RoughModel,
    l: DMat,
    /// RLS covariance (used with a forgetting factor).
    p: na::Matrix6<Real>,
    history: PixelHistory,
    rest: RestTracker,
    noise: NoiseEstimate,
    gate: GateTracker,
}

impl Broyden {
    /// An estimator for `model.desired_px.len()` features; it starts at the first update.
    pub fn new(settings: BroydenSettings, model: RoughModel) -> Self {
        Self {
            l: DMat::zeros(2 * model.desired_px.len(), 6),
            p: na::Matrix6::identity() * settings.p0,
            settings,
            model,
            history: PixelHistory::default(),
            rest: RestTracker::default(),
            noise: NoiseEstimate::new(0.1),
            gate: GateTracker::default(),
        }
    }
}

impl JacobianEstimator for Broyden {
    fn kind(&self) -> &'static str {
        "broyden"
    }

    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport {
        let mut report = EstimatorReport::default();
        let Some(changes) = self.history.advance(input.features_px) else {
            self.l = initial_matrix(&self.model, self.settings.initial, input.features_px);
            return report;
        };
        let dr = input.pose_change.unwrap_or_default();
        let s = &self.settings;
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
        let r_noise = self.noise.r_px2();
        let open = robust::gate_open(s.robust.gate_factor(), signal_sq, rows.len(), r_noise);
        if s.robust.estimates_noise() {
            self.noise
                .observe(&s.robust, innovation_sq, 0.0, rows.len());
            report.scalars.push(("noise_r_px2", self.noise.r_px2()));
        }
        report
            .events
            .extend(self.gate.step(open, signal_sq, rows.len(), r_noise));
        if s.robust.gate_factor() > 0.0 {
            report.scalars.push(("gated", if open { 0.0 } else { 1.0 }));
        }
        report
            .scalars
            .push(("innovation_norm_px", innovation_sq.sqrt()));
        if !open {
            return report;
        }
        // The gain row gᵀ shared by every row of L̂.
        let gain: na::Vector6<Real> = match s.forgetting {
            None => dr * (s.step / dr.norm_squared()),
            Some(lambda) => {
                let pd = self.p * dr;
                let g = pd / (lambda + dr.dot(&pd));
                self.p = (self.p - g * pd.transpose()) / lambda;
                self.p = (self.p + self.p.transpose()) * 0.5;
                if let Some(bound) = s.robust.bound(s.p0) {
                    robust::bound_block(&mut self.p, bound);
                }
                cap_block(&mut self.p, s.covariance_cap);
                g
            }
        };
        for &(r, z) in &rows {
            let eps = z - predicted(&self.l, r);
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
