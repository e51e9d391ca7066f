//! Controllers: the [`Controller`] trait, what a controller may know ([`Prior`],
//! [`Observation`]) and what it returns ([`ControlOutput`]). One file per controller; the
//! registry builds one from its name and a TOML table of settings.
//!
//! The honesty boundary lives here: a controller is built from a [`Prior`] (believed camera,
//! assumed depth, desired pixels, the robot's kinematics — never its dynamics) and each step
//! receives an [`Observation`] (noisy pixels, missing when not visible, and joint
//! readings). Neither carries a reference to the plant or to any ground truth.
//!
//! Where things are: [`Prior`], [`Kinematics`] and [`Oracle`] in `prior.rs`; the trait,
//! [`Observation`], [`Command`] and [`ControlOutput`] in `step.rs`; [`ControlError`] in
//! `error.rs`; the catalogue of kinds and their construction in `registry.rs`; what the
//! image-Jacobian controllers share (an estimator fed each step, the visible features) in
//! `feed.rs`.

mod error;
mod external;
mod feed;
mod ibvs;
pub mod mpc;
mod none;
mod prior;
mod qmm_mpc;
mod registry;
mod step;
mod vsc;

pub use crate::estimation::InteractionChoice;
pub use error::ControlError;
pub use external::{
    observation_message, prior_message, split_command, External, ExternalSettings, INBOX_CAPACITY,
    MAX_LINE_BYTES_LIMIT, PROTOCOL_VERSION,
};
pub use feed::{jacobian_in_use, JacobianFeed, VisibleFeatures};
pub use ibvs::{AdaptiveGain, Ibvs, IbvsSettings};
pub use none::NoControl;
pub(crate) use prior::joint_velocity_for_twist;
pub use prior::{Kinematics, Oracle, Prior};
pub use qmm_mpc::{QmmMpc, QmmSettings};
pub use registry::{
    applicable, build, catalog, resolve, BuildFn, ControllerInfo, ControllerKind,
    ResolvedController, SettingDefault,
};
pub use step::{Command, ControlOutput, Controller, Observation, RunEnd};
pub use vsc::{input_mapping_lambda, Vsc, VscSettings, VscVariant};
