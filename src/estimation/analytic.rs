//! `analytic`: the rough model. L̂ from the believed intrinsics and the assumed depth at the
//! current pixels, the desired pixels, or their mean (Chaumette & Hutchinson 2006). It does
//! not learn; its error is what calibration error costs.

use super::{
    analytic_matrix, EstimatorInput, EstimatorReport, InteractionChoice, JacobianEstimator,
    RoughModel,
};
use crate::math::DMat;

/// The analytic interaction matrix of the believed camera.
pub struct AnalyticJacobian {
    model: RoughModel,
    choice: InteractionChoice,
    l: DMat,
}

impl AnalyticJacobian {
    /// Starts at the desired pixels' matrix (no measurement yet).
    pub fn new(model: RoughModel, choice: InteractionChoice) -> Self {
        let l = analytic_matrix(&model, InteractionChoice::Desired, &[]);
        Self { model, choice, l }
    }
}

impl JacobianEstimator for AnalyticJacobian {
    fn kind(&self) -> &'static str {
        "analytic"
    }

    fn update(&mut self, input: &EstimatorInput) -> EstimatorReport {
        self.l = analytic_matrix(&self.model, self.choice, input.features_px);
        EstimatorReport::default()
    }

    fn estimate(&self) -> &DMat {
        &self.l
    }
}
