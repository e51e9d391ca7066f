//! He, Xu, Li, Xi 2022: visual servoing control (VSC) on camera velocities and its input
//! mapping improvement, with a quasi-Newton baseline. Kinds:
//! - `vsc`: the base law (8), V_c = −F e with F = λ L_e*⁺, L_e* the interaction matrix of the
//!   desired features at the assumed depth (0.5 m) with the believed intrinsics
//!   (Chaumette & Hutchinson 2006);
//! - `vsc_im`: Algorithm 1. A moving window of the last l error increments and camera
//!   velocities, Δe⃗(k) = [Δe(k−1) … Δe(k−l)], V⃗_c(k) = [V_c(k−1) … V_c(k−l)];
//!   λ(k) = −η (Δe⃗ᵀ Q Δe⃗)⁺ Δe⃗ᵀ Q e(k) (22), set to 0 when ρ_max(Δe⃗ᵀ Q Δe⃗) < ε or the
//!   window is not full; V_c(k) = −F [e(k) + Δe⃗ λ(k)] + V⃗_c λ(k) (23). With η = 0 it is `vsc`.
//! - `vsc_qn`: V_c = −λ L̂⁺ e with L̂ estimated online by Broyden's (quasi-Newton) update from
//!   the measured pixels and the believed camera motion, starting from L_e* (the dynamic
//!   quasi-Newton idea of Piepmeier et al. 2004 for a static target).
//! - `vsc_dij`: adaptive law in the depth-independent parametrisation — a reduced form of the
//!   paper's VSC-DIJ baseline. The image motion of a point is ẏ = ρ L_v(y) v + L_ω(y) ω with
//!   ρ = 1/Z the only unknown entering linearly (L_v, L_ω from the believed intrinsics); each
//!   point's ρ̂ is estimated from the measured Δy and the believed camera's pose change
//!   ([`crate::estimation::DepthEstimator`]: as printed, Cheah et al.'s normalised gradient
//!   step, the paper's [27]; by default a noise-aware Kalman filter per point), and
//!   V_c = −λ L(y, ρ̂)⁺ e. The full DIJ of Liu et al. 2006 / Wang et al. 2018 also adapts the
//!   camera's intrinsic and extrinsic parameters; this one keeps the rough calibration.
//!
//! On arms the camera velocity is realised as q̇ = J_r⁺ V_c (the known kinematics and the
//! believed mount), scaled down uniformly if a joint would exceed its speed cap; the free
//! camera takes V_c directly.

use super::{
    joint_velocity_for_twist, Command, ControlError, ControlOutput, Controller, JacobianFeed,
    Observation, Prior, VisibleFeatures,
};
use crate::estimation::{
    self, BroydenSettings, DepthEstimator, DepthSettings, EstimatorKind, EstimatorSettings,
    InteractionChoice,
};
use crate::math::{pinv, DMat, DVec, Real, Twist};
use crate::settings::{keys, range};
use serde::Deserialize;
use std::collections::VecDeque;

/// Settings of the VSC kinds (He 2022 §V-A defaults).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct VscSettings {
    /// Scale factor λ of the base law F = λ L_e*⁺, 1/s. Default 1 (not given in the paper).
    pub gain: Real,
    /// Window length l (`vsc_im`). Default 2.
    pub window: usize,
    /// Learning rate η (`vsc_im`). Default 0.01.
    pub learning_rate: Real,
    /// Threshold ε on ρ_max(Δe⃗ᵀ Q Δe⃗) below which λ(k) = 0 (`vsc_im`). Default 5.
    pub min_excitation: Real,
    /// Q = q·I (`vsc_im`). Default 0.1.
    pub q_weight: Real,
    /// Broyden settings (`vsc_qn`).
    pub broyden: BroydenSettings,
    /// The inverse-depth estimate (`vsc_dij`): `rate` γ of the update as printed (default
    /// 0.5) and its noise-aware `robust` settings (see [`DepthSettings`]).
    pub depth: DepthSettings,
    /// Cap on every joint speed, rad/s. Default: the robot's limits.
    pub max_joint_speed_rad_s: Option<Real>,
}

keys::deserialize_naming_keys!(VscSettings);

impl Default for VscSettings {
    fn default() -> Self {
        Self {
            gain: 1.0,
            window: 2,
            learning_rate: 0.01,
            min_excitation: 5.0,
            q_weight: 0.1,
            broyden: BroydenSettings::default(),
            depth: DepthSettings::default(),
            max_joint_speed_rad_s: None,
        }
    }
}

impl VscSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        range::positive("gain", self.gain, range::MAX_GAIN_PER_S)?;
        range::count("window", self.window, 1, 1000)?;
        range::non_negative("learning_rate", self.learning_rate, range::MAX_GAIN_PER_S)?;
        range::non_negative("min_excitation", self.min_excitation, range::MAX_WEIGHT)?;
        self.depth
            .validate()
            .map_err(|e| keys::nested("depth", e))?;
        range::positive("q_weight", self.q_weight, range::MAX_WEIGHT)?;
        if let Some(c) = self.max_joint_speed_rad_s {
            range::positive("max_joint_speed_rad_s", c, range::MAX_SPEED)?;
        }
        EstimatorSettings {
            broyden: self.broyden.clone(),
            ..EstimatorSettings::default()
        }
        .validate()
    }
}

/// Which VSC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VscVariant {
    /// The base law.
    Base,
    /// With input mapping (Algorithm 1).
    InputMapping,
    /// Broyden-estimated L̂.
    QuasiNewton,
    /// Adaptive inverse depths in the depth-independent parametrisation.
    DepthAdaptive,
}

/// λ(k) of eq. (22) from the window Δe⃗ (2N×l), Q = q·I and e(k); `None` when
/// ρ_max(Δe⃗ᵀ Q Δe⃗) < ε. Also returns ρ_max.
pub fn input_mapping_lambda(
    delta_e: &DMat,
    e: &DVec,
    q_weight: Real,
    learning_rate: Real,
    min_excitation: Real,
) -> (Option<DVec>, Real) {
    let m = delta_e.transpose() * delta_e * q_weight;
    let rho = m.clone().symmetric_eigenvalues().max();
    if rho.is_nan() || rho < min_excitation {
        return (None, rho);
    }
    let lambda = -(pinv(&m) * (delta_e.transpose() * e * q_weight)) * learning_rate;
    (Some(lambda), rho)
}

/// The VSC controllers.
pub struct Vsc {
    variant: VscVariant,
    settings: VscSettings,
    prior: Prior,
    /// L_e* (2N×6) of the desired features.
    l_desired: DMat,
    /// The Broyden feed (`vsc_qn`).
    feed: Option<JacobianFeed>,
    /// The inverse-depth feed (`vsc_dij`).
    depth: Option<JacobianFeed<DepthEstimator>>,
    /// (Δe(k−i), V_c(k−i)), newest first.
    window: VecDeque<(DVec, DVec)>,
    /// e(k−1) and V_c(k−1), when the previous step had every feature.
    previous: Option<(DVec, DVec)>,
}

impl Vsc {
    /// Builds it.
    pub fn new(
        name: &str,
        variant: VscVariant,
        settings: VscSettings,
        prior: Prior,
    ) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        super::ibvs::check_discrete_gain("gain", settings.gain, prior.dt_secs).map_err(invalid)?;
        let model = prior.rough_model();
        let est = EstimatorSettings {
            interaction: InteractionChoice::Desired,
            broyden: settings.broyden.clone(),
            ..EstimatorSettings::default()
        };
        let l_desired = estimation::build(EstimatorKind::Analytic, &est, &model)
            .estimate()
            .clone();
        let feed = (variant == VscVariant::QuasiNewton)
            .then(|| JacobianFeed::new(estimation::build(EstimatorKind::Broyden, &est, &model)));
        let depth = (variant == VscVariant::DepthAdaptive).then(|| {
            JacobianFeed::new(Box::new(DepthEstimator::new(
                settings.depth.clone(),
                model.clone(),
            )))
        });
        Ok(Self {
            variant,
            settings,
            l_desired,
            feed,
            depth,
            window: VecDeque::new(),
            previous: None,
            prior,
        })
    }
}

/// The matrix whose columns are `pick` of the window's entries, newest first.
fn window_columns(window: &VecDeque<(DVec, DVec)>, pick: fn(&(DVec, DVec)) -> &DVec) -> DMat {
    DMat::from_columns(&window.iter().map(|w| pick(w).clone()).collect::<Vec<_>>())
}

impl Vsc {
    /// Algorithm 1 on the step's error `e` and base law `f`: updates the window (only steps
    /// with every feature), and when it is full and excited replaces `v` by (23); pushes
    /// λ(k) and the window's excitation and size to `scalars` (Fig. 9).
    fn input_mapping(
        &mut self,
        e: &DVec,
        f: &DMat,
        all_visible: bool,
        v: &mut DVec,
        scalars: &mut Vec<(String, Real)>,
    ) {
        let s = &self.settings;
        // The window holds only steps with every feature (fixed 2N rows).
        match (&self.previous, all_visible) {
            (Some((e_prev, v_prev)), true) => {
                self.window.push_front((e - e_prev, v_prev.clone()));
                self.window.truncate(s.window);
            }
            _ => self.window.clear(),
        }
        let mut lambda_used = DVec::zeros(s.window);
        let mut rho = 0.0;
        if self.window.len() == s.window {
            let de = window_columns(&self.window, |(d, _)| d);
            let vs = window_columns(&self.window, |(_, v)| v);
            let (lambda, r) =
                input_mapping_lambda(&de, e, s.q_weight, s.learning_rate, s.min_excitation);
            rho = r;
            if let Some(lambda) = lambda {
                *v = -(f * (e + &de * &lambda)) + &vs * &lambda;
                lambda_used = lambda;
            }
        }
        // Fig. 9: λ(k); the window's excitation and size.
        for (i, l) in lambda_used.iter().enumerate() {
            scalars.push((format!("im_lambda_{i}"), *l));
        }
        scalars.push(("im_rho_max".into(), rho));
        scalars.push(("im_window".into(), self.window.len() as Real));
        for (i, (d, _)) in self.window.iter().enumerate() {
            scalars.push((format!("im_delta_e_norm_{i}"), d.norm()));
        }
    }
}

impl Controller for Vsc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let n = self.prior.kinematics.dof();
        let free = self.prior.kinematics.is_free_camera();
        let report = match (self.feed.as_mut(), self.depth.as_mut()) {
            (Some(feed), _) => Some(feed.update(&self.prior, obs)),
            (None, Some(depth)) => Some(depth.update(&self.prior, obs)),
            (None, None) => None,
        };
        let own = match (&self.feed, &self.depth) {
            (Some(feed), _) => feed.estimate(),
            (None, Some(depth)) => depth.estimate(),
            (None, None) => &self.l_desired,
        };
        let (l_hat, estimate_error) = super::feed::jacobian_in_use(obs, own);
        let visible = VisibleFeatures::of(&self.prior, obs);
        let all_visible = visible.indices.len() == self.prior.desired_px.len();
        let mut out;
        if visible.is_empty() {
            out = ControlOutput::command(if free {
                Command::CameraTwist(Twist::zeros())
            } else {
                Command::JointVelocity(DVec::zeros(n))
            });
            out.events.push("no feature visible: holding still".into());
            self.previous = None;
            self.window.clear();
        } else {
            let e = &visible.measured_px - &visible.desired_px;
            let f = pinv(&visible.rows_of(&l_hat)) * self.settings.gain; // F = λ L⁺ (6×2N)
            let mut v = -(&f * &e);
            let mut scalars: Vec<(String, Real)> = Vec::new();
            if self.variant == VscVariant::InputMapping {
                self.input_mapping(&e, &f, all_visible, &mut v, &mut scalars);
            }
            let mut twist = Twist::from_column_slice(v.as_slice());
            let command = if free {
                Command::CameraTwist(twist)
            } else {
                let cap = self.settings.max_joint_speed_rad_s;
                let (qd, realised) = joint_velocity_for_twist(&self.prior, obs.q, &twist, cap);
                twist = realised;
                Command::JointVelocity(qd)
            };
            out = ControlOutput::command(command);
            out.camera_twist = Some(twist);
            out.scalars.push(("error_sq_px2".into(), e.norm_squared()));
            out.scalars.extend(scalars);
            self.previous = all_visible.then(|| (e, DVec::from_column_slice(twist.as_slice())));
            if let Some(depth) = &self.depth {
                for (i, z) in depth.estimator().depths_m().enumerate() {
                    out.scalars.push((format!("depth_estimate_m_{i}"), z));
                }
            }
        }
        out.jacobian_used = Some(l_hat);
        out.scalars.extend(estimate_error);
        if let Some(report) = report {
            out.events.extend(report.events);
            out.estimator = report.scalars;
        }
        out
    }
}
