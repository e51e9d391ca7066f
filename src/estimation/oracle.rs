//! `oracle_truth`: the true Jacobian, handed over by whoever holds the ground truth (an
//! experiment harness). A reference only — never a controller's estimator: it cannot be
//! built from a scene or the CLI, and its name says what it is.

use super::{EstimatorInput, EstimatorReport, JacobianEstimator};
use crate::math::DMat;

/// Returns whatever truth it was last given with [`OracleTruth::set_truth`].
pub struct OracleTruth {
    l: DMat,
}

impl OracleTruth {
    /// Starts at zeros (2m×6) until the first truth arrives.
    pub fn new(features: usize) -> Self {
        Self {
            l: DMat::zeros(2 * features, 6),
        }
    }

    /// Sets the true matrix for this step (same shape as the estimate).
    pub fn set_truth(&mut self, truth: &DMat) {
        self.l.copy_from(truth);
    }
}

impl JacobianEstimator for OracleTruth {
    fn kind(&self) -> &'static str {
        "oracle_truth"
    }

    fn update(&mut self, _input: &EstimatorInput) -> EstimatorReport {
        EstimatorReport::default()
    }

    fn estimate(&self) -> &DMat {
        &self.l
    }
}
