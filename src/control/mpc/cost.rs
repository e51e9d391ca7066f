//! The feature-tracking cost settings the three MPCs share (`kmpc`, `kin_mpc`,
//! `nmpc_true_model`): their defaults and their checks, written once.
//!
//! The keys themselves stay fields of each controller's settings struct. Flattening one
//! shared struct into them (`#[serde(flatten)]`) is not compatible with
//! `deny_unknown_fields`: an unknown key would be reported without the list of valid keys,
//! and only after every other key was read, which changes the scene-key error messages.

use crate::math::Real;
use crate::settings::range;

/// Default stage feature weight F* (per px²).
pub(super) const FEATURE_WEIGHT: Real = 1.0;
/// Default terminal feature weight R*.
pub(super) const TERMINAL_WEIGHT: Real = 100.0;
/// Default torque weight G* of the torque MPCs (per (N·m)²).
pub(super) const TORQUE_WEIGHT: Real = 0.1;
/// Default largest torque change per step |Δτ|, N·m.
pub(super) const TAU_RATE_MAX_NM: Real = 0.5;
/// Default penalty on the visibility slack (per px).
pub(super) const SLACK_WEIGHT: Real = 1e4;
/// Default: keep the predicted features inside the image.
pub(super) const VISIBILITY: bool = true;
/// Default distance from the image border the visibility constraint keeps, px.
pub(super) const VISIBILITY_MARGIN_PX: Real = 0.0;

/// Checks `horizon_steps` (at least `min_horizon`) and the non-negative weights
/// `feature_weight`, `terminal_weight` and `slack_weight`, in that order.
pub(super) fn check_horizon_and_weights(
    horizon_steps: usize,
    min_horizon: usize,
    [feature_weight, terminal_weight, slack_weight]: [Real; 3],
) -> Result<(), String> {
    range::count(
        "horizon_steps",
        horizon_steps,
        min_horizon,
        range::MAX_HORIZON_STEPS,
    )?;
    for (name, v) in [
        ("feature_weight", feature_weight),
        ("terminal_weight", terminal_weight),
        ("slack_weight", slack_weight),
    ] {
        range::non_negative(name, v, range::MAX_WEIGHT)?;
    }
    Ok(())
}

/// Checks `torque_weight` (positive: the QP needs a positive definite Hessian).
pub(super) fn check_torque_weight(torque_weight: Real) -> Result<(), String> {
    range::positive("torque_weight", torque_weight, range::MAX_WEIGHT)?;
    Ok(())
}

/// Checks `tau_rate_max_nm`.
pub(super) fn check_tau_rate(tau_rate_max_nm: Real) -> Result<(), String> {
    range::positive("tau_rate_max_nm", tau_rate_max_nm, range::MAX_TORQUE_NM)?;
    Ok(())
}

/// Checks `visibility_margin_px`.
pub(super) fn check_visibility_margin(visibility_margin_px: Real) -> Result<(), String> {
    range::non_negative(
        "visibility_margin_px",
        visibility_margin_px,
        Real::from(range::MAX_IMAGE_PX),
    )?;
    Ok(())
}
