//! Model predictive controllers: the dense condensed QP and its clarabel solve (`qp`), and
//! the Koopman MPC of Han 2024 (`kmpc`: kinds `arkf_kmpc`, `arkf_kmpc_of`, `kf_kmpc`), the
//! kinematic MPCs of Table 4 (`kin_mpc`: `kin_mpc`, `kin_mpc_pid`, `kin_mpc_nmpc`), the
//! Gauss–Newton SQP of the nonlinear MPCs (`nmpc`) and the oracle NMPC on the true models
//! (`nmpc_true_model`).

mod cost;
pub mod daqp;
pub mod dual_active_set;
mod kin_mpc;
mod kmpc;
pub mod lmi;
mod nmpc;
mod nmpc_true_model;
pub mod qp;
mod tracking;

pub use kin_mpc::{InnerLoop, InnerNmpcSettings, KinMpc, KinMpcSettings, PidGains};
pub use kmpc::{rebuild_recorded_qp, Kmpc, KmpcSettings, TorqueCost};
pub use nmpc::SqpSettings;
pub use nmpc_true_model::{NmpcSettings, NmpcTrueModel};
pub use tracking::InputCost;
