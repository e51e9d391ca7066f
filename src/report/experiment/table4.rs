//! `experiment table4` — Han 2024 Table 4: the controllers of §5.3 on `han2024_2dof`, run
//! side by side (one session, one recording with the comparison layout), each row beside
//! the paper's final error and computation time per step. Method (c) and the NMPC on the
//! true model are oracle baselines (they know the true dynamics; the NMPC also the camera).

use serde::Serialize;

/// The paper's (final error px, ms per step) for a row, when it reports one.
pub type PaperValues = Option<(f64, f64)>;

/// The controllers of the table: kind, the paper's values, what it is.
pub const ROWS: [(&str, PaperValues, &str); 7] = [
    ("kin_mpc", Some((7.37, 0.5)), "(a) kinematic MPC"),
    ("kin_mpc_pid", Some((8.95, 1.4)), "(b) kinematic MPC + PID"),
    (
        "kin_mpc_nmpc",
        Some((18.36, 1578.0)),
        "(c) kinematic MPC + dynamic NMPC",
    ),
    (
        "arkf_kmpc",
        Some((3.78, 0.9)),
        "ARKF-KMPC (the paper's method)",
    ),
    ("arkf_kmpc_of", None, "ARKF-KMPC, offset-free (ours)"),
    ("kf_kmpc", None, "KF-KMPC (ours: the estimator's effect)"),
    (
        "nmpc_true_model",
        Some((2.72, 5420.0)),
        "NMPC on the true model (oracle)",
    ),
];

/// One row of the results JSON table.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Table4Row {
    /// Controller.
    pub controller: String,
    /// What it is.
    pub method: String,
    /// ‖e‖ after the run, px (null when not run).
    pub final_error_px: Option<f64>,
    /// Median controller step time, µs.
    pub step_time_us_median: Option<f64>,
    /// 99th percentile step time, µs.
    pub step_time_us_p99: Option<f64>,
    /// Steps with a hard-constraint violation.
    pub constraint_violations: Option<u32>,
    /// Within the 4 px tolerance at the end.
    pub converged: Option<bool>,
    /// The paper's final error, px.
    pub paper_final_error_px: Option<f64>,
    /// The paper's time per step, ms (MATLAB, 2.6 GHz i5).
    pub paper_step_ms: Option<f64>,
}
