//! What the estimators may know before the run ([`RoughModel`]: believed intrinsics,
//! assumed depth, desired pixels) and the analytic interaction matrix it gives: the
//! `analytic` estimator's L̂ and the data-driven estimators' starting estimate.

use crate::camera::Intrinsics;
use crate::math::{DMat, Real, Vec2};
use serde::Deserialize;

/// Which analytic approximation (also the starting estimate of the data-driven ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InteractionChoice {
    /// L̂(s, Ẑ): current measured pixels, assumed depth.
    #[default]
    Current,
    /// L̂(s*, Ẑ): desired pixels, assumed depth (constant).
    Desired,
    /// ½ (L̂(s, Ẑ) + L̂(s*, Ẑ)).
    Mean,
}

/// Where a data-driven estimator starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InitialEstimate {
    /// The rough analytic model at the first measured pixels (believed intrinsics, assumed
    /// depth, believed mount). Default.
    #[default]
    Analytic,
    /// All zeros: nothing known.
    Zero,
}

/// What the estimators may know before the run (believed values, never the truth).
#[derive(Debug, Clone)]
pub struct RoughModel {
    /// Believed intrinsics.
    pub intrinsics: Intrinsics,
    /// Assumed depth of every feature, metres.
    pub depth_m: Real,
    /// Desired pixels (used by the `desired` and `mean` analytic choices).
    pub desired_px: Vec<Vec2>,
}

/// The rough analytic L at `pixels` (rows of missing features: the desired pixels' rows).
pub(crate) fn analytic_matrix(
    model: &RoughModel,
    choice: InteractionChoice,
    pixels: &[Option<Vec2>],
) -> DMat {
    let m = model.desired_px.len();
    let mut l = DMat::zeros(2 * m, 6);
    for i in 0..m {
        let s_star = model.desired_px[i];
        let s = pixels.get(i).copied().flatten().unwrap_or(s_star);
        let k = &model.intrinsics;
        let li = match choice {
            InteractionChoice::Current => k.interaction_matrix_point(&s, model.depth_m),
            InteractionChoice::Desired => k.interaction_matrix_point(&s_star, model.depth_m),
            InteractionChoice::Mean => {
                (k.interaction_matrix_point(&s, model.depth_m)
                    + k.interaction_matrix_point(&s_star, model.depth_m))
                    * 0.5
            }
        };
        l.fixed_view_mut::<2, 6>(2 * i, 0).copy_from(&li);
    }
    l
}

/// The starting estimate for a data-driven estimator.
pub(crate) fn initial_matrix(
    model: &RoughModel,
    initial: InitialEstimate,
    pixels: &[Option<Vec2>],
) -> DMat {
    match initial {
        InitialEstimate::Analytic => analytic_matrix(model, InteractionChoice::Current, pixels),
        InitialEstimate::Zero => DMat::zeros(2 * model.desired_px.len(), 6),
    }
}
