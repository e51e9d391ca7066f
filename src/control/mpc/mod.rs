//! Model predictive controllers: the dense condensed QP and its clarabel solve (`qp`), and
//! the Koopman MPC of Han 2024 (`kmpc`: kinds `arkf_kmpc`, `arkf_kmpc_of`, `kf_kmpc`).

mod kin_mpc;
mod kmpc;
pub mod qp;
mod tracking;

pub use kin_mpc::{InnerLoop, KinMpc, KinMpcSettings, PidGains};
pub use kmpc::{Kmpc, KmpcSettings, TorqueCost};
pub use tracking::InputCost;
