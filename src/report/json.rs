//! The results JSON of every `run`, `compare` and `experiment` (`--json PATH`). Field names
//! are a contract used by external checks: `scene`, `seed`, `runs[]` with the fields of
//! [`RunSummary`], and an experiment-specific `table`.

use super::metrics::RunSummary;
use serde::Serialize;
use std::path::Path;

/// The whole results document.
#[derive(Debug, Clone, Serialize)]
pub struct Results {
    /// Scene name.
    pub scene: String,
    /// Seed of the runs.
    pub seed: u64,
    /// One entry per run.
    pub runs: Vec<RunSummary>,
    /// Experiment rows (empty for `run` and `compare`).
    pub table: Vec<serde_json::Value>,
    /// Experiment-specific details beyond the table (e.g. every Monte Carlo run); absent for
    /// `run` and `compare`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub details: Option<serde_json::Value>,
}

/// Error writing the results file.
#[derive(Debug, thiserror::Error)]
#[error("cannot write results JSON {path}: {source}")]
pub struct JsonError {
    path: String,
    source: std::io::Error,
}

impl Results {
    /// The document of an experiment: no simulation runs, one table row per serialisable
    /// row, and the experiment's details.
    pub fn experiment<R: Serialize>(
        scene: &str,
        seed: u64,
        rows: &[R],
        details: serde_json::Value,
    ) -> Self {
        Self::experiment_with_runs(scene, seed, Vec::new(), rows, details)
    }

    /// The document of an experiment with the summaries of its simulation `runs`, one table
    /// row per serialisable row, and the experiment's details.
    pub fn experiment_with_runs<R: Serialize>(
        scene: &str,
        seed: u64,
        runs: Vec<RunSummary>,
        rows: &[R],
        details: serde_json::Value,
    ) -> Self {
        Self {
            scene: scene.to_string(),
            seed,
            runs,
            table: rows
                .iter()
                .map(|r| serde_json::to_value(r).unwrap_or_default())
                .collect(),
            details: Some(details),
        }
    }

    /// Pretty JSON text (non-finite numbers become `null`).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".to_string())
    }

    /// Writes the document to `path` (atomically, see [`write_json`]).
    pub fn write(&self, path: &Path) -> Result<(), JsonError> {
        write_text(path, &self.to_json())
    }
}

/// Writes `value` as pretty JSON to `path` through a temporary file in the same directory,
/// renamed into place: a failure or an interruption leaves no partial output. Every JSON
/// output of servoscope goes through here.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), JsonError> {
    write_text(
        path,
        &serde_json::to_string_pretty(value).unwrap_or_else(|_| "{}".to_string()),
    )
}

fn write_text(path: &Path, text: &str) -> Result<(), JsonError> {
    let err = |source| JsonError {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, format!("{text}\n")).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        err(e)
    })
}
