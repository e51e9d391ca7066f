//! Noise-aware estimation, shared by `kf`, `arkf` and `broyden` (scene key `robust` in each
//! estimator's table). A camera measures pixels with noise of σ px per axis; the estimators
//! learn from Z(k) = s(k) − s(k−1), whose noise has covariance 2σ²I, against an expected
//! signal L̂Δr that shrinks to nothing as the controller converges. Three techniques, each
//! switchable so that the estimators as printed in their papers stay reproducible
//! (`robust = false`):
//!
//! - **A prior from the rough model** (`prior_relative_error`). The paper's P₀ = p0·I claims
//!   nothing about how good the starting estimate is; the starting estimate is the rough
//!   analytic model, whose error is what the calibration error makes it (tens of percent).
//!   With this set to ρ₀, the prior of each row l_a of the rough model is
//!   P₀ = (ρ₀ · ‖l_a‖)² / 6 · I in pose units: a KF/ARKF that starts from a prior as uncertain
//!   as p0 = 10 lets the first few noisy Z (Δs of a pixel or two against 0.7 px of noise)
//!   rewrite the directions they barely excite, and on a 2-DOF arm whose two joints rotate
//!   the camera about parallel axes that flips the small joint's column of L̂Ĵc (measured:
//!   `ibvs_kf` on han2024_2dof at σ = 0.5 px moved joint 2 the wrong way and stopped at
//!   76 px; with ρ₀ = 0.3, 0.05 px).
//! - **A structured prior** (`rotation_prior_relative_error`). A row of L has translational
//!   entries that scale with 1/Z (the unknown depth: tens of percent off) and rotational
//!   entries that do not depend on the depth at all (only the intrinsics and the mount err,
//!   a few percent). One variance for all six entries tells the filter the rotational
//!   entries are as uncertain as the translational ones, so the error of a depth guess is
//!   spread over the rotational columns too; measured on the 6-DOF arm of he2022_task1, the
//!   estimate's ω_z column went from 3 % to 57 % off while the arm moved. With it, each
//!   row's prior is (ρ₀‖l_t‖)²/3 on the translational and (ρ_r‖l_r‖)²/3 on the rotational
//!   entries, the process noise is spread in the same proportion and the bound is taken in
//!   the prior's metric (P ≤ bound · P₀).
//! - **Process noise that follows the motion** (`motion_process_noise`). The paper's random
//!   walk adds Q = q·I every step, so the filter's memory is a few steps whatever the
//!   noise: each estimate then averages only a few noisy Z. But L changes with the pose,
//!   not with time: to first order a row l of the interaction matrix changes by
//!   ‖l‖·(‖Δp‖/Ẑ + ‖Δθ‖) over a pose change (Δp, Δθ) at depth Ẑ (its translational
//!   entries scale as f/Z, its rotational ones with the pixel position, which moves by
//!   about f·Δθ). With this on, Q(k) = (`process_noise_factor` · ‖l̂‖ · (‖Δp‖/Ẑ + ‖Δθ‖))² / 6
//!   per entry, with the assumed depth Ẑ of the rough model: no growth at rest, and a memory
//!   as long as the Jacobian stays the same.
//! - **The rough model's prediction of L** (`model_prediction`, `kf` and `arkf`). The paper's
//!   state model is a random walk, L(k|k−1) = L(k−1): when the measurements carry little
//!   information (noise, a direction the motion does not excite) the estimate stays where it
//!   was learnt while the true L moves with the features. With this on, the prediction adds
//!   the change the rough analytic model expects, L̂(k|k−1) = L̂(k−1) + L_a(s(k)) − L_a(s(k−1))
//!   (believed intrinsics, assumed depth, each feature's last and current pixels): the filter
//!   then estimates the rough model's error, which varies far more slowly than L itself (a
//!   grey-box state model: the known structure in the prediction, the unknown in the
//!   state).
//! - **Measurement noise from the pixels** (`estimate_noise`). The controller is not told
//!   σ. The third difference of each pixel coordinate, s(k) − 3s(k−1) + 3s(k−2) − s(k−3),
//!   cancels any motion of constant acceleration and leaves 20σ² of noise variance (the
//!   variate-difference method of Tintner 1940; von Neumann 1941 for first differences): at
//!   these control rates the motion's third difference is far below a tenth of a pixel
//!   (he2022_task1 at its fastest, e₀T³ ≈ 0.05 px). So R̂ = 2σ̂² (the variance of Z) is the
//!   fading-memory mean of the squared third differences / 20 · 2 over the features seen at
//!   four steps in a row, weighted max(1/(k+1), 1/`noise_window`) with the configured `r` as
//!   the first sample, and floored. Unlike innovation-based estimates (Mehra 1972; Sage &
//!   Husa 1969) it needs no Jacobian and no honest P: those collapse to 0 when P is
//!   pessimistic (measured on he2022_task1: R̂ = 0.005 px² against the true 0.5 px²) and grow
//!   with the model error when the estimate is off.
//! - **Excitation gating** (`gate`). An update is made only when the expected signal clearly
//!   exceeds the noise: ‖L̂Δr‖² ≥ `gate`² · m · R̂ over the m measured rows. Below it, Z is
//!   mostly noise and an update fits the noise (by 1/‖Δr‖: the Jacobian estimate then
//!   diverges exactly when the controller converges).
//! - **Bounded covariance** (`covariance_bound`). The random walk adds Q every step in every
//!   direction, and a 2-DOF arm (or a converged one) excites few of them: without a bound the
//!   unexcited variances wind up, and the first small motion in such a direction moves L̂ by
//!   noise/‖Δr‖. The eigenvalues of every covariance block are clipped at
//!   `covariance_bound` · P₀ (the filter is never less certain than its prior), as in the
//!   exponential forgetting and resetting algorithm of Salgado, Goodwin & Middleton 1988.
//!
//! The fourth technique of the noise-robust controllers, a damped (Levenberg–Marquardt)
//! pseudo-inverse of L̂ in the control laws, is in [`crate::math::damped_pinv`] and the laws'
//! `damping` settings.

use crate::math::{DMat, Real, Vec2};
use crate::settings::{keys, range};
use nalgebra as na;
use serde::{Deserialize, Deserializer};

/// `prior_relative_error` when neither the scene nor the controller sets it.
pub const DEFAULT_PRIOR_RELATIVE_ERROR: Real = 0.3;

/// `rotation_prior_relative_error` by default: the rotational columns of the rough model
/// depend only on the intrinsics and the mount, which a rough calibration knows to a few
/// percent (He 2022's (39)–(40): focal lengths 3 %, the mount 1–1.5°).
pub const DEFAULT_ROTATION_PRIOR_RELATIVE_ERROR: Real = 0.1;

/// Settings of the noise-aware techniques (scene key `robust` of `kf`, `arkf`, `broyden`:
/// `robust = false`, or a table of the fields below).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobustSettings {
    /// Master switch: `false` is the estimator as printed in its paper. Default true.
    pub enabled: bool,
    /// Relative accuracy ρ₀ of the rough model that sets each row's prior P₀ (`kf`, `arkf`,
    /// `broyden`); 0: the constant p0. Default 0.3, except 0 (p0) for the Koopman MPCs
    /// (`arkf_kmpc`, `kf_kmpc`, `arkf_kmpc_of`), whose faster motion needs the looser prior
    /// (measured in docs/noise.md).
    pub prior_relative_error: Option<Real>,
    /// Relative accuracy ρ_r of the rough model's rotational columns (`kf`, `arkf`,
    /// `broyden`, with the prior from the rough model): the prior and the process noise are
    /// per column block, the translational entries of a row at `prior_relative_error` of
    /// their norm (the depth error scales them) and the rotational ones at ρ_r (they do not
    /// depend on the depth: only the intrinsics and the mount err), and the covariance is
    /// bounded in the prior's metric. 0: one variance for every entry of a row, (ρ₀‖l‖)²/6.
    /// Default 0.1.
    pub rotation_prior_relative_error: Real,
    /// Predict L̂ with the rough model's change (`kf`, `arkf`). Default true.
    pub model_prediction: bool,
    /// Correlation length ρ_c of the rough model's error along the motion (`kf`): when > 0,
    /// the estimate reverts towards the rough model as a first-order Gauss–Markov process in
    /// the pose, and this replaces the motion-scaled Q. Default 0 (off).
    pub prior_reversion: Real,
    /// Replace the constant Q by the motion-scaled one (`kf`, `arkf`). Default true.
    pub motion_process_noise: bool,
    /// Safety factor κ of the motion-scaled Q (1: the first-order change of L). Default 1.
    pub process_noise_factor: Real,
    /// Estimate R online from the innovations (else the setting `r`). Default true.
    pub estimate_noise: bool,
    /// Memory of the noise estimate, steps. Default 50.
    pub noise_window: usize,
    /// Gating factor: update only when ‖L̂Δr‖² ≥ gate² · m · R̂; 0 turns gating off.
    /// Default 1.
    pub gate: Real,
    /// Largest covariance eigenvalue, as a multiple of P₀; `inf` turns the bound off (the
    /// estimator's `covariance_cap` still applies). Default 1.
    pub covariance_bound: Real,
    /// Smallest R̂, px². Default 1e-4 (σ ≈ 0.007 px).
    pub noise_floor_px2: Real,
}

impl Default for RobustSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            prior_relative_error: None,
            rotation_prior_relative_error: DEFAULT_ROTATION_PRIOR_RELATIVE_ERROR,
            model_prediction: true,
            prior_reversion: 0.0,
            motion_process_noise: true,
            process_noise_factor: 1.0,
            estimate_noise: true,
            noise_window: 50,
            gate: 1.0,
            covariance_bound: 1.0,
            noise_floor_px2: 1e-4,
        }
    }
}

impl RobustSettings {
    /// These settings with `prior_relative_error` set to `rho` unless it was given.
    pub fn with_prior_default(mut self, rho: Real) -> Self {
        self.prior_relative_error.get_or_insert(rho);
        self
    }

    /// True when the prior comes from the rough model.
    pub fn prior_from_model(&self) -> bool {
        self.enabled
            && self
                .prior_relative_error
                .unwrap_or(DEFAULT_PRIOR_RELATIVE_ERROR)
                > 0.0
    }

    /// Everything off: the estimator as printed.
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }

    /// Checks the window, the gate, the bound and the floor.
    pub fn validate(&self) -> Result<(), String> {
        let n = |e: String| keys::nested("robust", e);
        if let Some(rho) = self.prior_relative_error {
            range::non_negative("prior_relative_error", rho, 100.0).map_err(n)?;
        }
        range::non_negative(
            "rotation_prior_relative_error",
            self.rotation_prior_relative_error,
            100.0,
        )
        .map_err(n)?;
        range::non_negative("prior_reversion", self.prior_reversion, 1e3).map_err(n)?;
        range::positive("process_noise_factor", self.process_noise_factor, 1e6).map_err(n)?;
        range::count("noise_window", self.noise_window, 1, 1_000_000).map_err(n)?;
        range::non_negative("gate", self.gate, 1e3).map_err(n)?;
        range::positive_or_unlimited("covariance_bound", self.covariance_bound, 1e12).map_err(n)?;
        range::positive("noise_floor_px2", self.noise_floor_px2, 1e6).map_err(n)?;
        Ok(())
    }

    /// The motion-scaled process noise of a row `l` (px per metre and radian) for the pose
    /// change `dr` and assumed depth `depth_m`, in (px per `pose_unit`)² per entry; `None`
    /// when the constant Q applies.
    pub fn process_noise(
        &self,
        l: &na::Vector6<Real>,
        dr: &crate::math::Twist,
        depth_m: Real,
        pose_unit: Real,
    ) -> Option<Real> {
        (self.enabled && self.motion_process_noise && self.prior_reversion <= 0.0).then(|| {
            let rho = dr.fixed_rows::<3>(0).norm() / depth_m + dr.fixed_rows::<3>(3).norm();
            (self.process_noise_factor * l.norm() * pose_unit * rho).powi(2) / 6.0
        })
    }

    /// The prior variance per entry of each row of `l` (px per metre and radian; the rough
    /// model's starting estimate), in (px per `pose_unit`)²: `p0` for every row unless the
    /// prior comes from the rough model. A row of zeros (nothing known) gets `p0`.
    pub fn prior_variances(&self, l: &DMat, p0: Real, pose_unit: Real) -> Vec<Real> {
        (0..l.nrows())
            .map(|r| {
                match self
                    .prior_relative_error
                    .unwrap_or(DEFAULT_PRIOR_RELATIVE_ERROR)
                {
                    rho if self.enabled && rho > 0.0 => {
                        let v = (rho * l.row(r).norm() * pose_unit).powi(2) / 6.0;
                        if v > 0.0 && v.is_finite() {
                            v
                        } else {
                            p0
                        }
                    }
                    _ => p0,
                }
            })
            .collect()
    }

    /// The structured prior of a row `l` of the rough model (px per metre and radian), per
    /// entry in (px per `pose_unit`)²: (ρ_t‖l_t‖)²/3 on the three translational entries and
    /// (ρ_r‖l_r‖)²/3 on the rotational ones (ρ_t = `prior_relative_error`, ρ_r =
    /// `rotation_prior_relative_error`). `None` without it (or for a row of zeros).
    pub fn prior_diagonal(
        &self,
        l: &na::Vector6<Real>,
        pose_unit: Real,
    ) -> Option<na::Vector6<Real>> {
        let rho_r = self.rotation_prior_relative_error;
        if rho_r <= 0.0 || !self.prior_from_model() {
            return None;
        }
        let rho_t = self
            .prior_relative_error
            .unwrap_or(DEFAULT_PRIOR_RELATIVE_ERROR);
        let t = (rho_t * l.fixed_rows::<3>(0).norm() * pose_unit).powi(2) / 3.0;
        let r = (rho_r * l.fixed_rows::<3>(3).norm() * pose_unit).powi(2) / 3.0;
        (t > 0.0 && r > 0.0 && t.is_finite() && r.is_finite())
            .then(|| na::Vector6::new(t, t, t, r, r, r))
    }

    /// The Gauss–Markov factor a = exp(−ρ/ρ_c) of the pose change `dr` (SI) at depth
    /// `depth_m`; `None` without prior reversion.
    pub fn reversion(&self, dr: &crate::math::Twist, depth_m: Real) -> Option<Real> {
        let rho_c = self.prior_reversion;
        if !self.enabled || rho_c <= 0.0 {
            return None;
        }
        let rho = dr.fixed_rows::<3>(0).norm() / depth_m + dr.fixed_rows::<3>(3).norm();
        Some((-rho / rho_c).exp())
    }

    /// True when L̂ is predicted with the rough model's change.
    pub fn predicts_with_model(&self) -> bool {
        self.enabled && self.model_prediction
    }

    /// True when R is estimated.
    pub fn estimates_noise(&self) -> bool {
        self.enabled && self.estimate_noise
    }

    /// The gate factor in use (0: no gating).
    pub fn gate_factor(&self) -> Real {
        if self.enabled {
            self.gate
        } else {
            0.0
        }
    }

    /// The covariance eigenvalue bound for prior `p0` (`None`: unbounded).
    pub fn bound(&self, p0: Real) -> Option<Real> {
        (self.enabled && self.covariance_bound.is_finite()).then_some(self.covariance_bound * p0)
    }
}

/// `robust = false` / `true`, or a table.
pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<RobustSettings, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Form {
        Switch(bool),
        Table(RobustSettings),
    }
    Ok(match Form::deserialize(d)? {
        Form::Switch(true) => RobustSettings::default(),
        Form::Switch(false) => RobustSettings::off(),
        Form::Table(t) => t,
    })
}

/// The rough model's change of L between steps (see the module docs), per feature.
#[derive(Debug, Clone, Default)]
struct ModelPrediction {
    /// Each feature's rows of L_a at its last visible pixels.
    last: Vec<Option<na::Matrix2x6<Real>>>,
}

impl ModelPrediction {
    /// L_a at feature `i`'s last visible pixels.
    pub fn analytic_rows(&self, i: usize) -> Option<na::Matrix2x6<Real>> {
        self.last.get(i).copied().flatten()
    }

    /// Adds L_a(s(k)) − L_a(s_last) to the rows of `l` of every feature visible now and
    /// before, and remembers L_a(s(k)) of the visible ones.
    pub fn predict(&mut self, model: &super::RoughModel, px: &[Option<Vec2>], l: &mut DMat) {
        self.advance(model, px, Some(l));
    }

    /// Remembers L_a(s(k)) of the visible features (the first step).
    pub fn remember(&mut self, model: &super::RoughModel, px: &[Option<Vec2>]) {
        self.advance(model, px, None);
    }

    fn advance(
        &mut self,
        model: &super::RoughModel,
        px: &[Option<Vec2>],
        mut l: Option<&mut DMat>,
    ) {
        self.last.resize(px.len(), None);
        for (i, p) in px.iter().enumerate() {
            let Some(p) = p else { continue };
            let now = model.intrinsics.interaction_matrix_point(p, model.depth_m);
            if let (Some(last), Some(l)) = (self.last[i], l.as_deref_mut()) {
                let mut rows = l.fixed_view_mut::<2, 6>(2 * i, 0);
                rows += now - last;
            }
            self.last[i] = Some(now);
        }
    }
}

/// What an estimator keeps for the noise-aware techniques: R̂, the gate's event tracker and
/// the rough model's last rows. Each method does nothing its setting leaves off.
#[derive(Debug, Clone)]
pub(crate) struct RobustState {
    noise: NoiseEstimate,
    gate: GateTracker,
    prediction: ModelPrediction,
}

impl RobustState {
    /// R̂ starts at the configured `r_px2`.
    pub fn new(r_px2: Real) -> Self {
        Self {
            noise: NoiseEstimate::new(r_px2),
            gate: GateTracker::default(),
            prediction: ModelPrediction::default(),
        }
    }

    /// Step k's pixels: updates R̂ (reported as `noise_r_px2`).
    pub fn observe(
        &mut self,
        settings: &RobustSettings,
        px: &[Option<Vec2>],
        report: &mut super::EstimatorReport,
    ) {
        if settings.estimates_noise() {
            self.noise.observe(settings, px);
            report.scalars.push(("noise_r_px2", self.noise.r_px2()));
        }
    }

    /// The first step: remembers the rough model's rows at `px` and returns the prior of
    /// each row of L there ([`RobustSettings::prior_variances`] and
    /// [`RobustSettings::prior_diagonal`]).
    pub fn start(
        &mut self,
        settings: &RobustSettings,
        model: &super::RoughModel,
        px: &[Option<Vec2>],
        p0: Real,
        pose_unit: Real,
    ) -> Vec<RowPrior> {
        let prior = super::analytic_matrix(model, super::InteractionChoice::Current, px);
        if settings.predicts_with_model() {
            self.prediction.remember(model, px);
        }
        settings
            .prior_variances(&prior, p0, pose_unit)
            .into_iter()
            .enumerate()
            .map(|(r, variance)| RowPrior {
                variance,
                diagonal: settings.prior_diagonal(&super::row6(&prior, r), pose_unit),
            })
            .collect()
    }

    /// Later steps: adds the rough model's change of L since the last step to `l`.
    pub fn predict(
        &mut self,
        settings: &RobustSettings,
        model: &super::RoughModel,
        px: &[Option<Vec2>],
        l: &mut DMat,
    ) {
        if settings.predicts_with_model() {
            self.prediction.predict(model, px, l);
        }
    }

    /// L_a at feature `i`'s last visible pixels.
    pub fn analytic_rows(&self, i: usize) -> Option<na::Matrix2x6<Real>> {
        self.prediction.analytic_rows(i)
    }

    /// The R in use, px²: R̂, or `configured` when it is not estimated.
    pub fn r_px2(&self, settings: &RobustSettings, configured: Real) -> Real {
        if settings.estimates_noise() {
            self.noise.r_px2()
        } else {
            configured
        }
    }

    /// Whether this step updates: the gate for the expected signal ‖L̂Δr‖² over `rows`
    /// rows against `r_px2`. The event at a change and the `gated` scalar go to `report`.
    pub fn gate(
        &mut self,
        settings: &RobustSettings,
        signal_sq: Real,
        rows: usize,
        r_px2: Real,
        report: &mut super::EstimatorReport,
    ) -> bool {
        let open = gate_open(settings.gate_factor(), signal_sq, rows, r_px2);
        report
            .events
            .extend(self.gate.step(open, signal_sq, rows, r_px2));
        if settings.gate_factor() > 0.0 {
            report.scalars.push(("gated", if open { 0.0 } else { 1.0 }));
        }
        open
    }
}

/// Tracks whether updates are gated (expected signal below the noise), so that an event is
/// emitted when gating starts and when it ends.
#[derive(Debug, Clone, Default)]
struct GateTracker {
    gated_steps: u64,
}

impl GateTracker {
    /// Notes a step with the gate `open` or closed; returns the event text at a change.
    pub fn step(
        &mut self,
        open: bool,
        signal_sq: Real,
        rows: usize,
        r_px2: Real,
    ) -> Option<String> {
        if open {
            let gated = std::mem::take(&mut self.gated_steps);
            (gated > 0).then(|| format!("Jacobian updates resumed after {gated} gated steps"))
        } else {
            self.gated_steps += 1;
            (self.gated_steps == 1).then(|| {
                format!(
                    "Jacobian updates gated: expected signal {:.3} px RMS below the noise {:.3} px",
                    (signal_sq / rows.max(1) as Real).sqrt(),
                    r_px2.sqrt()
                )
            })
        }
    }
}

/// The online estimate of R (px² per row of Z) from the pixels' third differences.
#[derive(Debug, Clone)]
struct NoiseEstimate {
    r_px2: Real,
    samples: u64,
    /// s(k−1), s(k−2), s(k−3).
    history: std::collections::VecDeque<Vec<Option<Vec2>>>,
}

impl NoiseEstimate {
    /// Starts at the configured `r`.
    pub fn new(r_px2: Real) -> Self {
        Self {
            r_px2,
            samples: 0,
            history: std::collections::VecDeque::with_capacity(3),
        }
    }

    /// R̂.
    pub fn r_px2(&self) -> Real {
        self.r_px2
    }

    /// This step's pixels s(k).
    pub fn observe(&mut self, settings: &RobustSettings, px: &[Option<Vec2>]) {
        if self.history.len() == 3 {
            let (mut sum, mut count) = (0.0, 0usize);
            for (i, p0) in px.iter().enumerate() {
                let get = |h: &Vec<Option<Vec2>>| h.get(i).copied().flatten();
                if let (Some(p0), Some(p1), Some(p2), Some(p3)) = (
                    *p0,
                    get(&self.history[0]),
                    get(&self.history[1]),
                    get(&self.history[2]),
                ) {
                    let d3 = p0 - p1 * 3.0 + p2 * 3.0 - p3;
                    sum += d3.norm_squared();
                    count += 2;
                }
            }
            if count > 0 && sum.is_finite() {
                self.samples += 1;
                let weight =
                    (1.0 / (self.samples + 1) as Real).max(1.0 / settings.noise_window as Real);
                let sample = 2.0 * sum / (20.0 * count as Real);
                self.r_px2 =
                    ((1.0 - weight) * self.r_px2 + weight * sample).max(settings.noise_floor_px2);
            }
            self.history.pop_back();
        }
        self.history.push_front(px.to_vec());
    }
}

/// √(χ²_{n,0.95}/n): the 95 % point of Δε = (mean of n squared standardised residuals)^½
/// under pure noise (Wilson & Hilferty 1931's approximation of the χ² quantile; 1.39 for
/// n = 8, 1.10 for n = 100). 1 for n = 0.
pub fn noise_quantile(n: usize) -> Real {
    if n == 0 {
        return 1.0;
    }
    let n = n as Real;
    let a = 2.0 / (9.0 * n);
    (1.0 - a + 1.644_853_6 * a.sqrt()).powi(3).sqrt()
}

/// Whether the expected signal ‖L̂Δr‖² over `rows` rows passes the gate for noise `r_px2`.
fn gate_open(gate: Real, signal_sq: Real, rows: usize, r_px2: Real) -> bool {
    gate <= 0.0 || signal_sq >= gate * gate * rows as Real * r_px2
}

/// Clips the eigenvalues of a symmetric 6×6 covariance block at `bound` (directions below it
/// are untouched). The fixed-size eigensolver runs on the stack (this is called for every
/// row of L at every step); its result is checked (‖VΛVᵀ − P‖ relative to ‖P‖, as the crate's
/// eigensolver does) and the checked dense solver takes over if it is off.
pub(crate) fn bound_block(p: &mut na::Matrix6<Real>, bound: Real) {
    // λ_max ≤ the largest Gershgorin disc's edge: nothing to clip below it.
    let disc = (0..6)
        .map(|i| (0..6).map(|j| p[(i, j)].abs()).sum::<Real>())
        .fold(0.0, Real::max);
    if disc <= bound || !disc.is_finite() {
        return;
    }
    let scale = p.norm();
    if let Some(e) = na::SymmetricEigen::try_new(*p, Real::EPSILON, 200) {
        let v = &e.eigenvectors;
        let rebuilt = scaled_columns(v, &e.eigenvalues) * v.transpose();
        if (rebuilt - *p).norm() <= 1e-10 * scale {
            if e.eigenvalues.iter().all(|&l| l <= bound) {
                return;
            }
            let clipped = e.eigenvalues.map(|l| l.min(bound));
            let out = scaled_columns(v, &clipped) * v.transpose();
            *p = (out + out.transpose()) * 0.5;
            return;
        }
    }
    let dense = DMat::from_fn(6, 6, |i, j| p[(i, j)]);
    if let Some(clipped) = clip_eigenvalues(&dense, bound) {
        *p = na::Matrix6::from_fn(|i, j| clipped[(i, j)]);
    }
}

/// V diag(λ), column j of V times λ_j: the entries of the product with the diagonal matrix
/// (each v_ij λ_j plus exact zeros) without its 216 multiply-adds.
fn scaled_columns(v: &na::Matrix6<Real>, lambda: &na::Vector6<Real>) -> na::Matrix6<Real> {
    let mut out = *v;
    for (mut column, l) in out.column_iter_mut().zip(lambda.iter()) {
        column *= *l;
    }
    out
}

/// The prior of one row of L: its variance per entry P₀ = `variance` · I, or the structured
/// `diagonal` when there is one (`rotation_prior_relative_error`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RowPrior {
    /// Variance per entry (the unstructured prior, and what the bound is relative to
    /// without the structure).
    pub variance: Real,
    /// The structured prior per entry.
    pub diagonal: Option<na::Vector6<Real>>,
}

impl RowPrior {
    /// The unstructured prior `variance` · I.
    pub fn flat(variance: Real) -> Self {
        Self {
            variance,
            diagonal: None,
        }
    }

    /// P₀ as a 6×6 block.
    pub fn block(&self) -> na::Matrix6<Real> {
        match &self.diagonal {
            Some(d) => na::Matrix6::from_diagonal(d),
            None => na::Matrix6::identity() * self.variance,
        }
    }

    /// The process noise `q` per entry spread like the prior (the same relative change in
    /// every entry): q · d / mean(d); q·I without the structure.
    pub fn spread(&self, q: Real) -> na::Matrix6<Real> {
        match &self.diagonal {
            Some(d) => na::Matrix6::from_diagonal(&(d * (q * 6.0 / d.sum()))),
            None => na::Matrix6::identity() * q,
        }
    }

    /// The robust bound of a covariance block with this prior: its eigenvalues clipped at
    /// `covariance_bound` · `variance`, or with the structure in the prior's metric
    /// (P ≤ bound · P₀).
    pub fn bound(&self, settings: &RobustSettings, p: &mut na::Matrix6<Real>) {
        match &self.diagonal {
            Some(d) => {
                if let Some(bound) = settings.bound(1.0) {
                    bound_block_scaled(p, d, bound);
                }
            }
            None => {
                if let Some(bound) = settings.bound(self.variance) {
                    bound_block(p, bound);
                }
            }
        }
    }
}

/// [`bound_block`] in the metric of a diagonal prior `d` (variances): the eigenvalues of
/// D^{-1/2} P D^{-1/2} are clipped at `bound`, so P ≤ bound · D.
pub(crate) fn bound_block_scaled(p: &mut na::Matrix6<Real>, d: &na::Vector6<Real>, bound: Real) {
    let s = d.map(|v| v.max(Real::MIN_POSITIVE).sqrt());
    let mut w = na::Matrix6::from_fn(|i, j| p[(i, j)] / (s[i] * s[j]));
    bound_block(&mut w, bound);
    *p = na::Matrix6::from_fn(|i, j| w[(i, j)] * s[i] * s[j]);
}

/// `V min(Λ, bound) Vᵀ` of a symmetric matrix; `None` when the eigensolver fails (non-finite
/// entries), leaving the caller's matrix as it is.
pub(crate) fn clip_eigenvalues(p: &DMat, bound: Real) -> Option<DMat> {
    let e = crate::math::symmetric_eigen(p).ok()?;
    if e.eigenvalues.iter().all(|&l| l <= bound) {
        return None;
    }
    let clipped = e.eigenvalues.map(|l| l.min(bound));
    let v = &e.eigenvectors;
    let out = v * DMat::from_diagonal(&clipped) * v.transpose();
    Some((&out + out.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_noise_estimate_finds_the_pixel_noise_under_motion() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let s = RobustSettings::default();
        let mut est = NoiseEstimate::new(0.1);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = Normal::new(0.0, 0.5).unwrap();
        let mut mean = 0.0;
        for k in 0..4000 {
            // Four features on an exponentially converging path (the IBVS shape), σ = 0.5 px:
            // R = 2σ² = 0.5 px².
            let t = k as f64 * 0.04;
            let px: Vec<Option<Vec2>> = (0..4)
                .map(|i| {
                    let exact = Vec2::new(300.0 + 100.0 * i as f64, 200.0) * (-t).exp();
                    Some(exact + Vec2::new(n.sample(&mut rng), n.sample(&mut rng)))
                })
                .collect();
            est.observe(&s, &px);
            if k >= 2000 {
                mean += est.r_px2() / 2000.0;
            }
        }
        assert!((mean - 0.5).abs() < 0.05, "mean R̂ {mean}");
    }

    #[test]
    fn the_noise_quantile_matches_the_chi_square_table() {
        // χ²_{8,0.95} = 15.507, χ²_{100,0.95} = 124.342.
        assert!((noise_quantile(8) - (15.507f64 / 8.0).sqrt()).abs() < 2e-3);
        assert!((noise_quantile(100) - (124.342f64 / 100.0).sqrt()).abs() < 1e-3);
        assert_eq!(noise_quantile(0), 1.0);
    }

    #[test]
    fn the_gate_compares_signal_with_noise() {
        assert!(gate_open(0.0, 0.0, 8, 1.0));
        assert!(!gate_open(1.0, 7.9, 8, 1.0));
        assert!(gate_open(1.0, 8.0, 8, 1.0));
        assert!(!gate_open(2.0, 8.0, 8, 1.0));
    }

    #[test]
    fn bounding_clips_only_the_large_directions() {
        let v = na::Matrix6::<f64>::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 - 2.0);
        let q = v.qr().q();
        let lambda = na::Vector6::new(100.0, 50.0, 5.0, 1.0, 0.5, 0.1);
        let mut p = q * na::Matrix6::from_diagonal(&lambda) * q.transpose();
        bound_block(&mut p, 10.0);
        let mut got: Vec<f64> = p.symmetric_eigenvalues().iter().copied().collect();
        got.sort_by(|a, b| b.total_cmp(a));
        for (g, w) in got.iter().zip([10.0, 10.0, 5.0, 1.0, 0.5, 0.1]) {
            assert!((g - w).abs() < 1e-9, "{got:?}");
        }
        // Below the bound: untouched.
        let mut small = na::Matrix6::<f64>::identity() * 0.5;
        bound_block(&mut small, 10.0);
        assert_eq!(small, na::Matrix6::identity() * 0.5);
    }

    /// In the prior's metric: each direction is clipped at bound × its own prior, so a
    /// rotational entry with a small prior is bounded far below a translational one.
    #[test]
    fn the_structured_bound_is_relative_to_the_prior() {
        let d = na::Vector6::new(1.0, 1.0, 1.0, 0.01, 0.01, 0.01);
        let mut p = na::Matrix6::from_diagonal(&na::Vector6::new(2.0, 0.5, 1.0, 0.05, 0.001, 0.01));
        bound_block_scaled(&mut p, &d, 1.0);
        let want = [1.0, 0.5, 1.0, 0.01, 0.001, 0.01];
        for (i, w) in want.iter().enumerate() {
            assert!((p[(i, i)] - w).abs() < 1e-12, "{p}");
        }
        // The structured prior of a row: ρ₀ on the translational block, ρ_r on the rest.
        let s = RobustSettings::default();
        let l = na::Vector6::new(-1000.0, 0.0, 200.0, 50.0, -900.0, 100.0);
        let prior = s.prior_diagonal(&l, 1.0).unwrap();
        let t = (0.3 * (1000.0f64.powi(2) + 200.0f64.powi(2)).sqrt()).powi(2) / 3.0;
        let r =
            (0.1 * (50.0f64.powi(2) + 900.0f64.powi(2) + 100.0f64.powi(2)).sqrt()).powi(2) / 3.0;
        for i in 0..3 {
            assert!((prior[i] - t).abs() < 1e-9 * t && (prior[3 + i] - r).abs() < 1e-9 * r);
        }
        let flat = RobustSettings {
            rotation_prior_relative_error: 0.0,
            ..RobustSettings::default()
        };
        assert!(flat.prior_diagonal(&l, 1.0).is_none());
    }

    #[test]
    fn robust_is_a_switch_or_a_table() {
        #[derive(Deserialize)]
        struct T {
            #[serde(deserialize_with = "deserialize")]
            robust: RobustSettings,
        }
        let t: T = toml::from_str("robust = false").unwrap();
        assert!(!t.robust.enabled);
        let t: T = toml::from_str("robust = { gate = 2.0 }").unwrap();
        assert!(t.robust.enabled && t.robust.gate == 2.0);
        assert!(toml::from_str::<T>("robust = { gat = 2.0 }").is_err());
    }
}
