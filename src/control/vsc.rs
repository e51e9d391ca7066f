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
//!   point's ρ̂ is updated by a normalised gradient step on the prediction error of the
//!   measured Δy (Cheah et al.'s depth-only adaptation, the paper's [27]), and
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
    self, BroydenSettings, EstimatorKind, EstimatorSettings, InteractionChoice,
};
use crate::math::{pinv, DMat, DVec, Real, Twist};
use crate::scene::range;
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
    /// Step γ ∈ (0, 2) of the normalised inverse-depth update (`vsc_dij`). Default 0.5.
    pub depth_rate: Real,
    /// Cap on every joint speed, rad/s. Default: the robot's limits.
    pub max_joint_speed_rad_s: Option<Real>,
}

range::deserialize_naming_keys!(VscSettings);

impl Default for VscSettings {
    fn default() -> Self {
        Self {
            gain: 1.0,
            window: 2,
            learning_rate: 0.01,
            min_excitation: 5.0,
            q_weight: 0.1,
            broyden: BroydenSettings::default(),
            depth_rate: 0.5,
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
        if !(self.depth_rate > 0.0 && self.depth_rate < 2.0) {
            return Err(format!(
                "`depth_rate` = {}: must be in (0, 2)",
                range::num(self.depth_rate)
            ));
        }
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
    /// (Δe(k−i), V_c(k−i)), newest first.
    window: VecDeque<(DVec, DVec)>,
    /// e(k−1) and V_c(k−1), when the previous step had every feature.
    previous: Option<(DVec, DVec)>,
    /// ρ̂ = 1/Ẑ per point (`vsc_dij`).
    inverse_depth: Vec<Real>,
    /// Measured pixels and the camera velocity of the previous step (`vsc_dij`).
    last_motion: Option<(Vec<Option<crate::math::Vec2>>, Twist)>,
}

impl Vsc {
    /// Builds it.
    pub fn new(
        name: &str,
        variant: VscVariant,
        settings: VscSettings,
        prior: Prior,
    ) -> Result<Self, ControlError> {
        let invalid = |message: String| ControlError::Invalid {
            name: name.to_string(),
            message,
        };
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
        Ok(Self {
            variant,
            settings,
            l_desired,
            feed,
            window: VecDeque::new(),
            previous: None,
            inverse_depth: vec![1.0 / prior.depth_m; prior.desired_px.len()],
            last_motion: None,
            prior,
        })
    }
}

impl Vsc {
    /// `vsc_dij`: updates ρ̂ from the last step's motion, and returns L(y, ρ̂) (2N×6) at the
    /// measured pixels (the desired pixels for points not seen).
    fn depth_adaptive_jacobian(&mut self, obs: &Observation) -> DMat {
        let k = &self.prior.intrinsics;
        let (lo, hi) = (1.0 / 20.0, 1.0 / 0.02); // depths between 2 cm and 20 m
        if let Some((prev_px, v_prev)) = &self.last_motion {
            let v = v_prev.fixed_rows::<3>(0).into_owned();
            let w = v_prev.fixed_rows::<3>(3).into_owned();
            let t = self.prior.dt_secs;
            for (i, (a, b)) in prev_px.iter().zip(obs.features_px).enumerate() {
                let (Some(a), Some(b)) = (a, b) else { continue };
                let l1 = k.interaction_matrix_point(a, 1.0);
                let phi = l1.fixed_columns::<3>(0) * v * t; // ∂Δy/∂ρ
                let rot = l1.fixed_columns::<3>(3) * w * t;
                let resid = (b - a) - rot - phi * self.inverse_depth[i];
                let step = self.settings.depth_rate * phi.dot(&resid) / (1e-6 + phi.norm_squared());
                self.inverse_depth[i] = (self.inverse_depth[i] + step).clamp(lo, hi);
            }
        }
        let m = self.prior.desired_px.len();
        let mut l = DMat::zeros(2 * m, 6);
        for i in 0..m {
            let px = obs.features_px[i].unwrap_or(self.prior.desired_px[i]);
            let li = k.interaction_matrix_point(&px, 1.0 / self.inverse_depth[i]);
            l.view_mut((2 * i, 0), (2, 6)).copy_from(&li);
        }
        l
    }
}

impl Controller for Vsc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let n = self.prior.kinematics.dof();
        let free = self.prior.kinematics.is_free_camera();
        let (report, l_hat) = match self.feed.as_mut() {
            Some(feed) => {
                let r = feed.update(&self.prior, obs);
                (Some(r), feed.estimate().clone())
            }
            None if self.variant == VscVariant::DepthAdaptive => {
                (None, self.depth_adaptive_jacobian(obs))
            }
            None => (None, self.l_desired.clone()),
        };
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
            let s = &self.settings;
            let f = pinv(&visible.rows_of(&l_hat)) * s.gain; // F = λ L⁺ (6×2N)
            let mut v = -(&f * &e);
            let mut scalars: Vec<(String, Real)> = Vec::new();
            if self.variant == VscVariant::InputMapping {
                // The window holds only steps with every feature (fixed 2N rows).
                match (&self.previous, all_visible) {
                    (Some((e_prev, v_prev)), true) => {
                        self.window.push_front((&e - e_prev, v_prev.clone()));
                        self.window.truncate(s.window);
                    }
                    _ => self.window.clear(),
                }
                let mut lambda_used = DVec::zeros(s.window);
                let mut rho = 0.0;
                if self.window.len() == s.window {
                    let de = DMat::from_columns(
                        &self
                            .window
                            .iter()
                            .map(|(d, _)| d.clone())
                            .collect::<Vec<_>>(),
                    );
                    let vs = DMat::from_columns(
                        &self
                            .window
                            .iter()
                            .map(|(_, v)| v.clone())
                            .collect::<Vec<_>>(),
                    );
                    let (lambda, r) = input_mapping_lambda(
                        &de,
                        &e,
                        s.q_weight,
                        s.learning_rate,
                        s.min_excitation,
                    );
                    rho = r;
                    if let Some(lambda) = lambda {
                        v = -(&f * (&e + &de * &lambda)) + &vs * &lambda;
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
            let mut twist = Twist::from_column_slice(v.as_slice());
            let command = if free {
                Command::CameraTwist(twist)
            } else {
                let (qd, realised) =
                    joint_velocity_for_twist(&self.prior, obs.q, &twist, s.max_joint_speed_rad_s);
                twist = realised;
                Command::JointVelocity(qd)
            };
            out = ControlOutput::command(command);
            out.camera_twist = Some(twist);
            out.scalars.push(("error_sq_px2".into(), e.norm_squared()));
            out.scalars.extend(scalars);
            self.previous = all_visible.then(|| (e, DVec::from_column_slice(twist.as_slice())));
            if self.variant == VscVariant::DepthAdaptive {
                self.last_motion = Some((obs.features_px.to_vec(), twist));
                for (i, rho) in self.inverse_depth.iter().enumerate() {
                    out.scalars
                        .push((format!("depth_estimate_m_{i}"), 1.0 / rho));
                }
            }
        }
        out.jacobian_used = Some(l_hat);
        if let Some(report) = report {
            out.events.extend(report.events);
            out.estimator = report.scalars;
        }
        out
    }
}
