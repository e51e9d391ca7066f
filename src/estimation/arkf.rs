//! `arkf`: the adaptive robust Kalman filter of Han, Zhu, Yu 2024, Algorithm 1 (eqs. 8–20).
//! A Kalman filter on the rows of L (as `kf`) whose prior weight is scaled by an adaptive
//! factor α(k) ∈ [0, 1] computed from the prediction residual:
//!
//! - ε(k) = Z(k) − H(k)Φ̂(k|k−1) (16); C_ε = H P(k|k−1) Hᵀ (17, as printed; optionally + R);
//!   Ĉ_ε = mean of ε εᵀ over the last N steps (18); Δε = (tr Ĉ_ε / tr C_ε)^½ (19);
//! - α(k) from Δε by eq. (20) with breakpoints c0 < c1;
//! - K = (1/α) P Hᵀ [(1/α) H P Hᵀ + R]⁻¹ (14), Φ̂ += K ε (13), P = (I − KH) P / α (15).
//!
//! α(k) → 0 (Δε beyond c1) is the limit the adaptively robust filter means (Yang, He & Xu
//! 2001): the prediction is contradicted, so trust the measurement. (13)–(15) have a finite
//! limit there, K = P Hᵀ (H P Hᵀ)⁻¹ (the update that fits the measurement exactly), with P
//! growing as 1/α in the directions H does not see. It is computed with α floored at
//! `alpha_floor` (default 10⁻³ as printed) and P bounded (`covariance_cap`, and the robust
//! settings' eigenvalue bound). With `robust` on the floor is 0.1: at the limit the gain
//! ignores R, K = P Hᵀ (H P Hᵀ)⁻¹, so under pixel noise it fits the noise exactly; at
//! α = 0.1 the gain is P Hᵀ (H P Hᵀ + 0.1 R̂)⁻¹, the prediction discounted tenfold but the
//! measured noise still weighed (measured on han2024_2dof at σ = 1 px, 20 seeds: `ibvs_arkf`
//! converges in 95 % instead of 75 %; `kin_mpc` and `arkf_kmpc` unchanged).
//! `alpha_zero = "reject"` instead keeps state and covariance at their prediction (outlier
//! rejection: a measurement that contradicts the prediction is discarded), with an event.
//!
//! With the noise-aware techniques on (`robust`, see [`super::robust`]), R is estimated and
//! C_ε always includes it (H P Hᵀ + R̂): under pixel noise H P Hᵀ alone is far below the
//! residual's variance and α would drop for noise rather than for a contradicted model. For
//! the same reason the breakpoints are then scaled by the 95 % point of Δε under pure noise,
//! √(χ²_{n,0.95}/n) for the n = window × measured rows in (18): Δε² of a consistent filter
//! is χ²_n/n, which exceeds 1 (the paper's c0) in about half of the steps.
//!
//! Two forms compute the same thing: [`ArkfForm::Blocks`] keeps one 6×6 covariance block per
//! row of L (exact because P₀, Q and R are multiples of the identity and every row sees the
//! same Δr) and is the one to use; [`ArkfForm::Full`] is the 48-state textbook form, kept as
//! the reference the fast one is tested against.

use super::kf::{check_filter_settings, check_pose_unit};
use super::robust::{self, RobustSettings, RobustState, RowPrior};
use super::{
    cap_block, initial_matrix, row6, EstimatorInput, EstimatorReport, InitialEstimate,
    JacobianEstimator, PixelHistory, RestTracker, RoughModel,
};
use crate::math::{DMat, DVec, Real, Twist};
use crate::settings::range;
use nalgebra as na;
use serde::Deserialize;
use std::collections::VecDeque;

/// Shape of α(Δε) between the breakpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AlphaShape {
    /// Eq. (20) as printed: (c0/Δε)·((c0 − Δε)/(c1 − c0))². It drops from 1 to 0 at c0 and
    /// rises to c0/c1 at c1 before dropping to 0 again. Default.
    #[default]
    Printed,
    /// Yang, He, Xu 2001's three-segment function, (c0/Δε)·((c1 − Δε)/(c1 − c0))²: continuous,
    /// 1 at c0 and 0 at c1 (the printed formula with c0 and c1 swapped in the numerator).
    Continuous,
}

/// What Δε compares the residual with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InnovationCovariance {
    /// Eq. (17) as printed: H P(k|k−1) Hᵀ. Default.
    #[default]
    Printed,
    /// H P(k|k−1) Hᵀ + R: the residual's full predicted covariance (as in Yang et al.).
    WithR,
}

/// What happens when α(k) = 0 (Δε beyond c1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AlphaZero {
    /// The limit α → 0 of (13)–(15), computed at α = `alpha_floor`. Default.
    #[default]
    Limit,
    /// Reject the measurement: state and covariance keep their prediction.
    Reject,
}

/// Which implementation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ArkfForm {
    /// One 6×6 covariance block per row of L. Default.
    #[default]
    Blocks,
    /// The dense 2m·6-state form (reference; 10–100× slower).
    Full,
}

/// Settings of [`Arkf`] (scene table `arkf = { ... }` of a controller).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArkfSettings {
    /// Initial covariance P₀ = p0·I. Default 10 (Han 2024).
    pub p0: Real,
    /// Process noise Q = q·I per step. Default 0.1.
    pub q: Real,
    /// Measurement noise R = r·I, px². Default 0.1.
    pub r: Real,
    /// Lower breakpoint c0 of eq. (20). Default 1.0.
    pub c0: Real,
    /// Upper breakpoint c1. Default 3.0.
    pub c1: Real,
    /// Residual window N of eq. (18), steps. Default 1.
    pub window: usize,
    /// α between the breakpoints. Default: `continuous` with the noise-aware techniques on
    /// (the printed α drops to ≈ 0 just above c0, so under pixel noise, where Δε scatters
    /// around 1, it discards the prediction at random), `printed` with `robust = false`.
    pub alpha_shape: Option<AlphaShape>,
    /// C_ε of eq. (17). Default `printed`.
    pub innovation_covariance: InnovationCovariance,
    /// When set, α(k) is this constant instead of eq. (20) (1.0 gives the plain KF).
    /// Default none.
    pub alpha_override: Option<Real>,
    /// Implementation. Default `blocks`.
    pub form: ArkfForm,
    /// Starting estimate. Default `analytic`.
    pub initial: InitialEstimate,
    /// Below this ‖Δr‖ (m and rad together) the update is skipped. Default 1e-9.
    pub min_pose_change: Real,
    /// Unit of the pose change the filter works in, metres (translation) and radians
    /// (rotation): P₀, Q and R are in (px per unit)². Default 1e-3 (mm and mrad), in which
    /// the paper's P₀ = 10, Q = 0.1, R = 0.1 are a weak prior on entries of a few px/mm; in
    /// SI units (1.0) the same numbers claim to know entries of ~3000 px/m to ±3.
    pub pose_unit: Real,
    /// Largest variance any covariance block may reach (scaled down beyond). Default 1e6.
    pub covariance_cap: Real,
    /// At α(k) = 0: the limit of (13)–(15) or rejection. Default `limit`.
    pub alpha_zero: AlphaZero,
    /// Smallest α used in (13)–(15) (the limit α → 0 is computed here). Default 1e-3 as
    /// printed, [`ROBUST_ALPHA_FLOOR`] with `robust` on.
    pub alpha_floor: Option<Real>,
    /// Noise-aware estimation (see [`RobustSettings`]): `false` is Algorithm 1 as printed.
    /// Default on.
    #[serde(deserialize_with = "robust::deserialize")]
    pub robust: RobustSettings,
}

impl Default for ArkfSettings {
    fn default() -> Self {
        Self {
            p0: 10.0,
            q: 0.1,
            r: 0.1,
            c0: 1.0,
            c1: 3.0,
            window: 1,
            alpha_shape: None,
            innovation_covariance: InnovationCovariance::Printed,
            alpha_override: None,
            form: ArkfForm::Blocks,
            initial: InitialEstimate::Analytic,
            min_pose_change: 1e-9,
            pose_unit: 1e-3,
            covariance_cap: 1e6,
            alpha_zero: AlphaZero::Limit,
            alpha_floor: None,
            robust: RobustSettings::default(),
        }
    }
}

/// `alpha_floor` with `robust` on (see the module docs).
pub const ROBUST_ALPHA_FLOOR: Real = 0.1;

impl ArkfSettings {
    /// The α floor in use: `alpha_floor`, else 10⁻³ as printed or [`ROBUST_ALPHA_FLOOR`]
    /// with `robust` on.
    pub fn floor(&self) -> Real {
        self.alpha_floor.unwrap_or(if self.robust.enabled {
            ROBUST_ALPHA_FLOOR
        } else {
            1e-3
        })
    }

    /// The α shape in use (see `alpha_shape`).
    pub fn shape(&self) -> AlphaShape {
        self.alpha_shape.unwrap_or(if self.robust.enabled {
            AlphaShape::Continuous
        } else {
            AlphaShape::Printed
        })
    }

    /// Checks covariances, breakpoints (0 < c0 < c1), the window and the override.
    pub fn validate(&self) -> Result<(), String> {
        check_filter_settings(
            self.p0,
            self.q,
            self.r,
            self.min_pose_change,
            self.covariance_cap,
        )?;
        check_pose_unit(self.pose_unit)?;
        range::positive("c0", self.c0, 1e6)?;
        range::positive("c1", self.c1, 1e6)?;
        if self.c1 <= self.c0 {
            return Err(format!(
                "`c1` = {}: must exceed c0 = {}",
                range::num(self.c1),
                range::num(self.c0)
            ));
        }
        range::count("window", self.window, 1, 10_000)?;
        if let Some(a) = self.alpha_override {
            range::positive("alpha_override", a, 1.0)?;
        }
        if let Some(f) = self.alpha_floor {
            range::within("alpha_floor", f, 1e-12, 1.0)?;
        }
        self.robust.validate()
    }
}

/// Eq. (20): the adaptive factor for the statistic Δε with breakpoints c0 < c1.
pub fn adaptive_factor(delta_eps: Real, c0: Real, c1: Real, shape: AlphaShape) -> Real {
    let d = delta_eps.abs();
    if d.is_nan() {
        return 0.0;
    }
    if d <= c0 {
        1.0
    } else if d <= c1 {
        let numerator = match shape {
            AlphaShape::Printed => c0 - d,
            AlphaShape::Continuous => c1 - d,
        };
        (c0 / d) * (numerator / (c1 - c0)).powi(2)
    } else {
        0.0
    }
}

/// The covariance, in one of the two forms.
enum Covariance {
    Blocks(Vec<na::Matrix6<Real>>),
    Full(DMat),
}

/// The ARKF estimator.
pub struct Arkf {
    settings: ArkfSettings,
    model: RoughModel,
    l: DMat,
    p: Covariance,
    history: PixelHistory,
    /// ‖ε‖² of the last `window` updates.
    residuals_sq: VecDeque<Real>,
    rest: RestTracker,
    rejected: u64,
    robust: RobustState,
    /// P₀ per row, pose units (the bound of the robust settings is relative to it).
    p0_rows: Vec<RowPrior>,
}

/// One measured row of Z: (row of L, Z value).
type MeasuredRow = (usize, Real);

impl Arkf {
    /// A filter for `model.desired_px.len()` features; it starts at the first update.
    pub fn new(settings: ArkfSettings, model: RoughModel) -> Self {
        let rows = 2 * model.desired_px.len();
        let p = match settings.form {
            ArkfForm::Blocks => {
                Covariance::Blocks(vec![na::Matrix6::identity() * settings.p0; rows])
            }
            ArkfForm::Full => Covariance::Full(DMat::identity(6 * rows, 6 * rows) * settings.p0),
        };
        Self {
            l: DMat::zeros(rows, 6),
            p,
            robust: RobustState::new(settings.r),
            p0_rows: vec![RowPrior::flat(settings.p0); rows],
            settings,
            model,
            history: PixelHistory::default(),
            residuals_sq: VecDeque::new(),
            rest: RestTracker::default(),
            rejected: 0,
        }
    }

    /// Measurements rejected so far (α(k) = 0 with `alpha_zero = "reject"`).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Trace of the covariance.
    pub fn covariance_trace(&self) -> Real {
        match &self.p {
            Covariance::Blocks(b) => b.iter().map(|b| b.trace()).sum(),
            Covariance::Full(p) => p.trace(),
        }
    }

    /// Step 1 of Algorithm 1: P(k|k−1) = P(k−1) + Q (the state prediction is the identity);
    /// Q per row of L is the constant q or, robust, the motion-scaled one for `dr` (SI).
    fn predict(&mut self, dr: &Twist) {
        let s = &self.settings;
        let q: Vec<Real> = (0..self.l.nrows())
            .map(|r| {
                s.robust
                    .process_noise(&row6(&self.l, r), dr, self.model.depth_m, s.pose_unit)
                    .unwrap_or(s.q)
            })
            .collect();
        match &mut self.p {
            Covariance::Blocks(blocks) => {
                for ((b, q), prior) in blocks.iter_mut().zip(&q).zip(&self.p0_rows) {
                    *b += prior.spread(*q);
                }
            }
            Covariance::Full(p) => {
                for i in 0..p.nrows() {
                    p[(i, i)] += self.p0_rows[i / 6].spread(q[i / 6])[(i % 6, i % 6)];
                }
            }
        }
    }

    /// ε (16) and tr(H P Hᵀ) (17) for the measured rows (`dr` in pose units).
    fn residual(&self, rows: &[MeasuredRow], dr: &Twist) -> (DVec, Real) {
        let unit = self.settings.pose_unit;
        let eps = DVec::from_iterator(
            rows.len(),
            rows.iter()
                .map(|&(r, z)| z - row6(&self.l, r).dot(dr) * unit),
        );
        let tr_hph = match &self.p {
            Covariance::Blocks(b) => rows.iter().map(|&(r, _)| dr.dot(&(b[r] * dr))).sum(),
            Covariance::Full(p) => rows
                .iter()
                .map(|&(r, _)| {
                    let blk = p.fixed_view::<6, 6>(6 * r, 6 * r);
                    dr.dot(&(blk * dr))
                })
                .sum(),
        };
        (eps, tr_hph)
    }

    /// Step 3: (13)–(15) with the adaptive factor `alpha` > 0 (`dr` in pose units; L̂ stays
    /// in px per metre and radian).
    fn correct(
        &mut self,
        rows: &[MeasuredRow],
        dr: &Twist,
        eps: &DVec,
        alpha: Real,
        r_noise: Real,
    ) {
        let unit = self.settings.pose_unit;
        match &mut self.p {
            Covariance::Blocks(blocks) => {
                for (j, &(r, _)) in rows.iter().enumerate() {
                    let p = &mut blocks[r];
                    let pd = *p * dr;
                    let s = dr.dot(&pd) / alpha + r_noise;
                    let gain = pd / (alpha * s);
                    for c in 0..6 {
                        self.l[(r, c)] += gain[c] * eps[j] / unit;
                    }
                    *p -= gain * pd.transpose();
                }
                for b in blocks.iter_mut() {
                    *b /= alpha;
                    *b = (*b + b.transpose()) * 0.5;
                }
            }
            Covariance::Full(p) => {
                let n = p.nrows();
                let mut h = DMat::zeros(rows.len(), n);
                for (j, &(r, _)) in rows.iter().enumerate() {
                    for c in 0..6 {
                        h[(j, 6 * r + c)] = dr[c];
                    }
                }
                let pht = &*p * h.transpose();
                let s = (&h * &pht) / alpha + DMat::identity(rows.len(), rows.len()) * r_noise;
                let s_inv = s
                    .cholesky()
                    .map(|c| c.inverse())
                    .unwrap_or_else(|| DMat::zeros(rows.len(), rows.len()));
                let k = (&pht * s_inv) / alpha;
                let dphi = &k * eps;
                for (i, d) in dphi.iter().enumerate() {
                    self.l[(i / 6, i % 6)] += d / unit;
                }
                let ikh = DMat::identity(n, n) - &k * &h;
                let next = (ikh * &*p) / alpha;
                *p = (&next + next.transpose()) * 0.5;
            }
        }
    }

    /// Clips the covariance's eigenvalues at the robust bound and scales blocks whose
    /// variance passed the cap.
    fn cap(&mut self) {
        let cap = self.settings.covariance_cap;
        let robust = &self.settings.robust;
        match &mut self.p {
            Covariance::Blocks(blocks) => {
                for (b, prior) in blocks.iter_mut().zip(&self.p0_rows) {
                    prior.bound(robust, b);
                    cap_block(b, cap)
                }
            }
            Covariance::Full(p) => {
                // The reference form: one bound for the whole matrix (the largest row's).
                let p0 = self.p0_rows.iter().map(|r| r.variance).fold(0.0, Real::max);
                if let Some(clipped) = robust
                    .bound(p0)
                    .and_then(|b| robust::clip_eigenvalues(p, b))
                {
                    *p = clipped;
                }
                for blk in 0..p.nrows() / 6 {
                    let max = (0..6)
                        .map(|i| p[(6 * blk + i, 6 * blk + i)])
                        .fold(Real::MIN, Real::max);
                    if max > cap {
                        let f = (cap / max).sqrt();
                        p.rows_mut(6 * blk, 6).scale_mut(f);
                        p.columns_mut(6 * blk, 6).scale_mut(f);
                    }
                }
            }
        }
    }
}

impl JacobianEstimator for Arkf {
    fn kind(&self) -> &'static str {
        "arkf"
    }

    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport {
        let mut report = EstimatorReport::default();
        let px = input.features_px;
        self.robust.observe(&self.settings.robust, px, &mut report);
        let Some(changes) = self.history.advance(px) else {
            let s = &self.settings;
            self.l = initial_matrix(&self.model, s.initial, px);
            self.p0_rows = self
                .robust
                .start(&s.robust, &self.model, px, s.p0, s.pose_unit);
            match &mut self.p {
                Covariance::Blocks(blocks) => {
                    for (b, prior) in blocks.iter_mut().zip(&self.p0_rows) {
                        *b = prior.block();
                    }
                }
                Covariance::Full(p) => {
                    p.fill(0.0);
                    for i in 0..p.nrows() {
                        p[(i, i)] = self.p0_rows[i / 6].block()[(i % 6, i % 6)];
                    }
                }
            }
            return report;
        };
        self.robust
            .predict(&self.settings.robust, &self.model, px, &mut self.l);
        let dr = input.pose_change.unwrap_or_default();
        self.predict(&dr);
        let rows: Vec<MeasuredRow> = changes
            .into_iter()
            .flat_map(|(i, dz)| [(2 * i, dz.x), (2 * i + 1, dz.y)])
            .collect();
        let s = self.settings.clone();
        if dr.norm() < s.min_pose_change || rows.is_empty() {
            report
                .events
                .extend(self.rest.idle(dr.norm(), s.min_pose_change));
        } else {
            report.events.extend(self.rest.active());
            let dr = dr / s.pose_unit;
            let (eps, tr_hph) = self.residual(&rows, &dr);
            let r_noise = self.robust.r_px2(&s.robust, s.r);
            let tr_c = match (s.innovation_covariance, s.robust.enabled) {
                (InnovationCovariance::Printed, false) => tr_hph,
                _ => tr_hph + r_noise * rows.len() as Real,
            };
            // The expected signal ‖L̂Δr‖² (px²) = ‖Z − ε‖².
            let signal_sq: Real = rows
                .iter()
                .zip(eps.iter())
                .map(|(&(_, z), e)| (z - e).powi(2))
                .sum();
            let open = self
                .robust
                .gate(&s.robust, signal_sq, rows.len(), r_noise, &mut report);
            self.residuals_sq.push_back(eps.norm_squared());
            while self.residuals_sq.len() > s.window {
                self.residuals_sq.pop_front();
            }
            let tr_c_hat = self.residuals_sq.iter().sum::<Real>() / self.residuals_sq.len() as Real;
            let delta_eps = (tr_c_hat / tr_c).sqrt();
            // Robust: the breakpoints in units of Δε's spread under pure noise (see
            // `robust::noise_quantile`), so that noise alone leaves α = 1 in 95 % of steps.
            let k = if s.robust.enabled {
                robust::noise_quantile(rows.len() * self.residuals_sq.len())
            } else {
                1.0
            };
            let alpha = s
                .alpha_override
                .unwrap_or_else(|| adaptive_factor(delta_eps, k * s.c0, k * s.c1, s.shape()));
            report.scalars.extend([
                ("alpha", alpha),
                ("delta_eps", delta_eps),
                ("innovation_norm_px", eps.norm()),
            ]);
            if !open {
                // Gated: the prediction stands (Z is mostly noise).
            } else if alpha > 0.0 && alpha.is_finite() {
                self.correct(&rows, &dr, &eps, alpha.max(s.floor()), r_noise);
            } else if s.alpha_zero == AlphaZero::Limit && !delta_eps.is_nan() {
                self.correct(&rows, &dr, &eps, s.floor(), r_noise);
            } else {
                self.rejected += 1;
                report.events.push(format!(
                    "ARKF rejected the measurement: Δε = {delta_eps:.3} > c1 = {} gives α = 0 (‖ε‖ = {:.3} px)",
                    s.c1,
                    eps.norm()
                ));
            }
        }
        self.cap();
        report
            .scalars
            .push(("covariance_trace", self.covariance_trace()));
        report
    }

    fn estimate(&self) -> &DMat {
        &self.l
    }
}
