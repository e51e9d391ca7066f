//! Reporting: run metrics, terminal tables, the results JSON, and the session that runs one
//! or more controllers on a scene in parallel threads feeding one recorder, and the
//! experiments that reproduce the papers' tables.

pub mod experiment;
mod json;
mod metrics;
mod session;
mod table;

pub use json::{JsonError, Results};
pub use metrics::{summarize, RunSummary, SolverSummary, StepTimeUs};
pub use session::{run_session, SessionOutcome};
pub use table::{render, summary_table};
