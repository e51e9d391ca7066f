//! Online image-Jacobian estimation: the [`JacobianEstimator`] trait and one implementation
//! per file — `oracle` (the truth, a reference only), `analytic` (the rough model: believed
//! intrinsics and depth), `kf` (Qian & Su 2002), `arkf` (Han 2024 Algorithm 1, with a fast
//! block path and the full 48-state reference form), `broyden` (Jagersand 1997, optionally
//! with forgetting) and `depth` (the depth-independent parametrisation: one inverse depth per
//! feature, used by `vsc_dij`).
//!
//! Every estimator maps a camera twist expressed in the *believed* camera frame (the frame
//! the controller can compute from the robot's kinematics and the believed mount) to pixel
//! velocities. The pose change Δr(k) it is fed is computed the same way, by [`pose_change`].
//! Estimators see only what an uncalibrated controller measures: pixels (missing when not
//! visible) and that pose change.
//!
//! Where things are: the trait and its input and report in `estimator.rs`; the catalogue
//! of the estimators a scene can name ([`EstimatorKind`], one [`EstimatorInfo`] each,
//! [`EstimatorSettings`], [`build`]) in `registry.rs`; the rough model and its analytic
//! matrix in `rough_model.rs`; Δr and Δs in `increments.rs`; what the filters share (row
//! access, covariance cap, the pause-at-rest events) in `filter.rs`; the noise-aware
//! techniques in [`robust`].

mod analytic;
mod arkf;
mod broyden;
mod depth;
mod estimator;
mod filter;
mod increments;
mod kf;
mod oracle;
mod registry;
pub mod robust;
mod rough_model;

pub use analytic::AnalyticJacobian;
pub use arkf::{
    adaptive_factor, AlphaShape, AlphaZero, Arkf, ArkfForm, ArkfSettings, InnovationCovariance,
    ROBUST_ALPHA_FLOOR,
};
pub use broyden::{Broyden, BroydenSettings};
pub use depth::{DepthEstimator, DepthSettings, DEFAULT_DEPTH_PRIOR_RELATIVE_ERROR};
pub use estimator::{EstimatorInput, EstimatorReport, JacobianEstimator};
pub use increments::pose_change;
pub use kf::{Kf, KfSettings};
pub use oracle::OracleTruth;
pub use registry::{
    build, catalog, BuildFn, EstimatorInfo, EstimatorKind, EstimatorSettings, ValidateFn,
};
pub use robust::RobustSettings;
pub use rough_model::{InitialEstimate, InteractionChoice, RoughModel};

pub(crate) use filter::{cap_block, row6, RestTracker};
pub(crate) use increments::PixelHistory;
pub(crate) use rough_model::{analytic_matrix, initial_matrix};
