//! `ibvs`: classic image-based visual servoing (Chaumette & Hutchinson 2006),
//! `v = −λ L̂⁺ e`. L̂ comes from a [`JacobianEstimator`]: by default the analytic matrix of the
//! *believed* intrinsics and the assumed depth; with `estimator = "kf" | "arkf" | "broyden"`
//! an online estimate from measured pixels and the camera's pose change (uncalibrated
//! IBVS). On arms the law is applied in joint space, `q̇ = −λ (L̂ Ĵ_c)⁺ e`, with the camera
//! Jacobian from the known kinematics and the believed mount.

use super::{
    Command, ControlError, ControlOutput, Controller, JacobianFeed, Observation, Prior,
    VisibleFeatures,
};
use crate::estimation::{
    ArkfSettings, BroydenSettings, EstimatorKind, EstimatorSettings, InteractionChoice, KfSettings,
};
use crate::math::{damped_pinv, DMat, DVec, Real, Twist};
use crate::settings::{keys, range};
use serde::Deserialize;

/// Adaptive gain as ViSP's `vpAdaptiveGain`: `λ(x) = a·exp(−b·x) + c` with `x = ‖e‖` in
/// pixels, `λ(0) = gain_at_zero`, `λ(∞) = gain_at_infinity`, `λ'(0) = −slope_at_zero`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveGain {
    /// λ at zero error, 1/s.
    pub gain_at_zero: Real,
    /// λ for very large errors, 1/s.
    pub gain_at_infinity: Real,
    /// Magnitude of the slope of λ at zero error, 1/(s·px).
    pub slope_at_zero: Real,
}

impl AdaptiveGain {
    /// λ at error norm `x_px`.
    pub fn gain(&self, x_px: Real) -> Real {
        let a = self.gain_at_zero - self.gain_at_infinity;
        if a.abs() < 1e-12 {
            return self.gain_at_infinity;
        }
        let b = self.slope_at_zero / a;
        a * (-b * x_px).exp() + self.gain_at_infinity
    }
}

/// Settings of [`Ibvs`] (scene table `[controllers.<name>]` with `kind = "ibvs"`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct IbvsSettings {
    /// Constant gain λ, 1/s. Default 1.0. Ignored when `adaptive_gain` is set.
    pub gain: Real,
    /// Analytic interaction matrix approximation (`estimator = "analytic"`). Default
    /// `current`.
    pub interaction: InteractionChoice,
    /// Where L̂ comes from: `analytic`, `kf`, `arkf` or `broyden`. Default `analytic`.
    pub estimator: EstimatorKind,
    /// Settings of the `kf` estimator. Defaults: see [`KfSettings`].
    pub kf: KfSettings,
    /// Settings of the `arkf` estimator. Defaults: see [`ArkfSettings`].
    pub arkf: ArkfSettings,
    /// Settings of the `broyden` estimator. Defaults: see [`BroydenSettings`].
    pub broyden: BroydenSettings,
    /// Optional adaptive gain λ(‖e‖). Default none.
    pub adaptive_gain: Option<AdaptiveGain>,
    /// Cap on the commanded camera linear speed, m/s (the whole command is scaled). Default ∞.
    pub max_linear_speed_m_s: Real,
    /// Cap on the commanded camera angular speed, rad/s. Default ∞.
    pub max_angular_speed_rad_s: Real,
    /// Cap on every commanded joint speed, rad/s (arms). Default: the robot's velocity limits.
    pub max_joint_speed_rad_s: Option<Real>,
    /// Damping of the pseudo-inverse in the law, relative to the largest singular value
    /// (Levenberg–Marquardt, [`crate::math::damped_pinv`]); 0 is the plain L̂⁺. Default 0.
    pub damping: Real,
}

keys::deserialize_naming_keys!(IbvsSettings);

impl Default for IbvsSettings {
    fn default() -> Self {
        Self {
            gain: 1.0,
            interaction: InteractionChoice::Current,
            estimator: EstimatorKind::Analytic,
            kf: KfSettings::default(),
            arkf: ArkfSettings::default(),
            broyden: BroydenSettings::default(),
            adaptive_gain: None,
            max_linear_speed_m_s: Real::INFINITY,
            max_angular_speed_rad_s: Real::INFINITY,
            max_joint_speed_rad_s: None,
            damping: 0.0,
        }
    }
}

impl IbvsSettings {
    /// Checks gains and caps (finite, positive and within [`range`]'s bounds; the speed
    /// caps may be `inf`, their default).
    pub fn validate(&self) -> Result<(), String> {
        range::positive("gain", self.gain, range::MAX_GAIN_PER_S)?;
        if let Some(a) = &self.adaptive_gain {
            range::positive(
                "adaptive_gain.gain_at_zero",
                a.gain_at_zero,
                range::MAX_GAIN_PER_S,
            )?;
            range::positive(
                "adaptive_gain.gain_at_infinity",
                a.gain_at_infinity,
                range::MAX_GAIN_PER_S,
            )?;
            range::non_negative(
                "adaptive_gain.slope_at_zero",
                a.slope_at_zero,
                range::MAX_GAIN_PER_S,
            )?;
        }
        range::positive_or_unlimited(
            "max_linear_speed_m_s",
            self.max_linear_speed_m_s,
            range::MAX_SPEED,
        )?;
        range::positive_or_unlimited(
            "max_angular_speed_rad_s",
            self.max_angular_speed_rad_s,
            range::MAX_SPEED,
        )?;
        range::non_negative("damping", self.damping, 10.0)?;
        if let Some(c) = self.max_joint_speed_rad_s {
            range::positive("max_joint_speed_rad_s", c, range::MAX_SPEED)?;
        }
        self.estimator_settings().validate()
    }

    /// The largest gain λ the settings can apply (the constant gain, or the adaptive gain's
    /// larger end).
    fn peak_gain(&self) -> Real {
        match &self.adaptive_gain {
            Some(a) => a.gain_at_zero.max(a.gain_at_infinity),
            None => self.gain,
        }
    }

    /// The estimator settings carried by these settings.
    pub fn estimator_settings(&self) -> EstimatorSettings {
        EstimatorSettings {
            interaction: self.interaction,
            kf: self.kf.clone(),
            arkf: self.arkf.clone(),
            broyden: self.broyden.clone(),
        }
    }
}

/// Classic IBVS.
pub struct Ibvs {
    settings: IbvsSettings,
    prior: Prior,
    /// L̂ from the estimator, fed with pixels and the believed pose change.
    feed: JacobianFeed,
}

impl Ibvs {
    /// Builds the controller; fails when the settings are invalid. On torque-controlled arms
    /// its joint velocities are tracked by the plant's joint servo.
    pub fn new(name: &str, settings: IbvsSettings, prior: Prior) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        let key = match &settings.adaptive_gain {
            Some(a) if a.gain_at_zero >= a.gain_at_infinity => "adaptive_gain.gain_at_zero",
            Some(_) => "adaptive_gain.gain_at_infinity",
            None => "gain",
        };
        check_discrete_gain(key, settings.peak_gain(), prior.dt_secs).map_err(invalid)?;
        let feed =
            JacobianFeed::of_kind(settings.estimator, &settings.estimator_settings(), &prior);
        Ok(Self {
            settings,
            prior,
            feed,
        })
    }

    fn gain(&self, error_norm_px: Real) -> Real {
        match &self.settings.adaptive_gain {
            Some(a) => a.gain(error_norm_px),
            None => self.settings.gain,
        }
    }

    /// Scales a camera twist uniformly so it respects the linear and angular caps.
    fn twist_scale(&self, twist: &Twist) -> Real {
        let lin = twist.fixed_rows::<3>(0).norm();
        let ang = twist.fixed_rows::<3>(3).norm();
        let mut s: Real = 1.0;
        if lin > self.settings.max_linear_speed_m_s {
            s = s.min(self.settings.max_linear_speed_m_s / lin);
        }
        if ang > self.settings.max_angular_speed_rad_s {
            s = s.min(self.settings.max_angular_speed_rad_s / ang);
        }
        s
    }
}

impl Controller for Ibvs {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let n = self.prior.kinematics.dof();
        // Estimate L̂(k) from what was measured: pixels and the believed camera pose change.
        let report = self.feed.update(&self.prior, obs);
        let (l_hat, estimate_error) = super::feed::jacobian_in_use(obs, self.feed.estimate());
        let visible = VisibleFeatures::of(&self.prior, obs);
        let zero = if self.prior.kinematics.is_free_camera() {
            Command::CameraTwist(Twist::zeros())
        } else {
            Command::JointVelocity(DVec::zeros(n))
        };
        if visible.is_empty() {
            let mut out = ControlOutput::command(zero);
            out.events
                .push("no feature visible: holding still".to_string());
            out.events.extend(report.events);
            out.estimator = report.scalars;
            return out;
        }

        // The stacked error and matrix of the visible features for the law.
        let l_vis = visible.rows_of(&l_hat);
        let e_vis = &visible.measured_px - &visible.desired_px;
        let lambda = self.gain(e_vis.norm());
        let mut out;
        if self.prior.kinematics.is_free_camera() {
            let v = -(damped_pinv(&l_vis, self.settings.damping) * &e_vis) * lambda;
            let mut twist = Twist::from_column_slice(v.as_slice());
            twist *= self.twist_scale(&twist);
            out = ControlOutput::command(Command::CameraTwist(twist));
            out.camera_twist = Some(twist);
        } else {
            let j_cam = self.prior.camera_jacobian(obs.q);
            let j_cam = DMat::from_column_slice(6, n, j_cam.as_slice());
            let j_feat = &l_vis * &j_cam;
            let mut qd = -(damped_pinv(&j_feat, self.settings.damping) * &e_vis) * lambda;
            let twist_vec = &j_cam * &qd;
            let twist = Twist::from_column_slice(twist_vec.as_slice());
            let mut scale = self.twist_scale(&twist);
            let limits = &self.prior.kinematics.limits().qd_max_rad_s;
            for j in 0..n {
                let cap = self.settings.max_joint_speed_rad_s.unwrap_or(limits[j]);
                if qd[j].abs() * scale > cap {
                    scale = cap / qd[j].abs();
                }
            }
            qd *= scale;
            out = ControlOutput::command(Command::JointVelocity(qd));
            out.camera_twist = Some(twist * scale);
        }
        out.jacobian_used = Some(l_hat);
        out.events.extend(report.events);
        out.estimator = report.scalars;
        out.scalars.extend(estimate_error);
        out.scalars.push(("gain".to_string(), lambda));
        out.scalars.push((
            "visible_features".to_string(),
            visible.indices.len() as Real,
        ));
        out
    }
}

/// A proportional law λ on the image error, applied for one control period T, moves the
/// error by e(k+1) ≈ (1 − λT) e(k): beyond λT = 2 the discrete loop diverges.
pub(crate) fn check_discrete_gain(key: &str, gain: Real, dt_secs: Real) -> Result<(), String> {
    if gain * dt_secs > 2.0 {
        return Err(format!(
            "`{key}` = {}: with the control period task.dt_secs = {} s the discrete loop diverges (gain × dt = {} > 2)",
            range::num(gain),
            range::num(dt_secs),
            range::num(gain * dt_secs)
        ));
    }
    Ok(())
}
