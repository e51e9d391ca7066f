//! Reporting: run metrics, terminal tables, the results JSON, and the session that runs one
//! or more controllers on a scene in parallel threads feeding one recorder. The
//! experiments built on them are in [`crate::experiment`].

mod detection;
mod disturbance;
mod json;
mod metrics;
mod moments;
mod runner;
mod table;

pub use detection::{DetectionSummary, OUTLIER_PX};
pub use disturbance::{recoveries, render_recoveries, DisturbanceRecovery, JACOBIAN_WINDOW_SECS};
pub use json::{write_json, JsonError, Results};
pub use metrics::{summarize, RunSummary, SolverSummary, StepTimeUs};
pub use moments::{moments, render_moments, DIVERGENCE_FACTOR};
pub use runner::{run_session, run_session_laid_out, run_session_of_scenes, SessionOutcome};
pub use table::{render, render_columns, summary_table, Column};
