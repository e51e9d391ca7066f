//! Sharding a Monte Carlo experiment across processes or machines (`--shard K/N`), and
//! merging the partial results back (`experiment merge`).
//!
//! An experiment lists its runs in a fixed order (run index 0, 1, …; the seeds do not depend
//! on the shard). Shard `K/N` runs the indices `j` with `j mod N = K` — round robin, so the
//! slow controllers of a list spread over the shards — and writes a [`Partial`] document
//! instead of the results JSON: what identifies the experiment (its settings), the shard,
//! and each of its runs' result with its index. [`collect`] checks that a set of partials
//! belongs to one experiment and covers every index exactly once, and returns the results
//! in index order; the experiment then computes its tables from them exactly as an
//! unsharded run does.

use super::{ExperimentError, Meta};
use crate::camera::PixelNoise;
use crate::vision::CameraModel;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The format version of a partial document.
pub const PARTIAL_VERSION: u32 = 1;

/// One shard of `count`: the run indices `j` with `j mod count = index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `0 ≤ index < count` (a Slurm array task id or a Kubernetes completion
    /// index, both counted from 0).
    pub index: usize,
    /// How many shards in all.
    pub count: usize,
}

impl Shard {
    /// Parses `K/N` (`0 ≤ K < N`).
    pub fn parse(text: &str) -> Result<Shard, String> {
        let bad = || format!("`{text}`: expected K/N with 0 ≤ K < N, for example 0/3");
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let index: usize = k.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether run `run_index` is this shard's.
    pub fn owns(&self, run_index: usize) -> bool {
        run_index % self.count == self.index
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The terminal line of a shard's outcome.
fn render_partial(
    experiment: &str,
    shard: Shard,
    runs: usize,
    total_runs: usize,
    wall_secs: f64,
) -> String {
    format!(
        "{experiment} shard {shard}: {runs} of {total_runs} runs in {wall_secs:.1} s wall; merge every shard's --json with `servoscope experiment merge PART.json ... --json OUT.json`\n"
    )
}

/// One run's result in a partial document.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IndexedRun<R> {
    /// The run's index in the experiment's run list.
    pub index: usize,
    /// Its result.
    pub result: R,
}

/// The document a shard writes (with `--json`): merge the shards' documents with
/// `servoscope experiment merge PART.json ... --json OUT.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Partial<S, R> {
    /// [`PARTIAL_VERSION`].
    pub partial_version: u32,
    /// The experiment's name (`noise`, …).
    pub experiment: String,
    /// The servoscope version that wrote it (shards of different versions do not merge).
    pub servoscope_version: String,
    /// The experiment's settings (every shard of one experiment has the same).
    pub settings: S,
    /// Which shard.
    pub shard: Shard,
    /// Runs in the whole experiment.
    pub total_runs: usize,
    /// Wall time of this shard, s.
    pub wall_secs: f64,
    /// The shard's runs.
    pub runs: Vec<IndexedRun<R>>,
    /// The shard's notes.
    #[serde(default)]
    pub notes: Vec<String>,
    /// What every shard computes alike for the whole experiment and the merge needs once
    /// (`koopman-rmsd`: the model fits); the merge takes shard 0's. Null for the others.
    #[serde(default)]
    pub shared: serde_json::Value,
    /// The pixel noise that replaced the scenes' own in this shard (`--pixel-noise`); every
    /// shard of one experiment has the same, and the merge writes it to the results JSON.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_noise: Option<PixelNoise>,
    /// The camera model that replaced the scenes' own in this shard (`--camera`); the same
    /// in every shard, written to the merged results JSON.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraModel>,
}

impl<S: Serialize, R: Serialize> Partial<S, R> {
    /// The document of `shard` of `experiment` (this servoscope's version).
    pub fn new(
        experiment: &str,
        settings: S,
        shard: Shard,
        total_runs: usize,
        wall_secs: f64,
        runs: Vec<IndexedRun<R>>,
        notes: Vec<String>,
    ) -> Self {
        Self {
            partial_version: PARTIAL_VERSION,
            experiment: experiment.to_string(),
            servoscope_version: env!("CARGO_PKG_VERSION").to_string(),
            settings,
            shard,
            total_runs,
            wall_secs,
            runs,
            notes,
            shared: serde_json::Value::Null,
            pixel_noise: None,
            camera: None,
        }
    }

    /// With the experiment-wide data `shared` (see [`Partial::shared`]).
    pub fn with_shared(mut self, shared: serde_json::Value) -> Self {
        self.shared = shared;
        self
    }

    /// As JSON.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or_default()
    }
}

/// A partial document of any experiment, as its outcome writes and prints it
/// ([`super::Outcome::partial`]).
pub trait PartialDocument {
    /// What `--json` writes, with the outcome's notes as they stand when it is written.
    fn document(&self, meta: &Meta) -> serde_json::Value;
    /// The terminal line.
    fn render(&self) -> String;
}

impl<S: Serialize, R: Serialize> PartialDocument for Partial<S, R> {
    fn document(&self, meta: &Meta) -> serde_json::Value {
        Partial::document(self, meta)
    }

    fn render(&self) -> String {
        Partial::render(self)
    }
}

impl<S: Serialize, R: Serialize> Partial<S, R> {
    /// What `--json` writes, with the outcome's notes as they stand when it is written
    /// (a recording's notes come last) and its pixel-noise and camera overrides.
    pub fn document(&self, meta: &Meta) -> serde_json::Value {
        let mut doc = self.to_json();
        doc["notes"] = serde_json::json!(meta.notes);
        if let Some(noise) = meta.pixel_noise {
            doc["pixel_noise"] = noise.to_json();
        }
        if let Some(model) = meta.camera_model {
            doc["camera"] = model.as_str().into();
        }
        doc
    }

    /// The terminal line.
    pub fn render(&self) -> String {
        render_partial(
            &self.experiment,
            self.shard,
            self.runs.len(),
            self.total_runs,
            self.wall_secs,
        )
    }
}

/// The end of a Monte Carlo experiment whose outcome aggregates its runs (`noise`,
/// `table3`): with a shard, its runs go into its partial document (the merge aggregates
/// them) and none is left to aggregate; without, every run is. `done[j]`: run `j`, `None`
/// when not run here. Returns the runs to aggregate and the partial document.
pub fn take_runs<S: Serialize + Clone, R: Serialize>(
    experiment: &str,
    plan: &S,
    shard: Option<Shard>,
    total_runs: usize,
    wall_secs: f64,
    done: Vec<Option<R>>,
) -> (Vec<Option<R>>, Option<Partial<S, R>>) {
    let Some(shard) = shard else {
        return (done, None);
    };
    let runs = indexed(done);
    let partial = Partial::new(
        experiment,
        plan.clone(),
        shard,
        total_runs,
        wall_secs,
        runs,
        Vec::new(),
    );
    (Vec::new(), Some(partial))
}

/// The runs that ran, with their indices (`done[j]`: run `j`, `None` when not run here).
pub fn indexed<R>(done: Vec<Option<R>>) -> Vec<IndexedRun<R>> {
    done.into_iter()
        .enumerate()
        .filter_map(|(index, r)| r.map(|result| IndexedRun { index, result }))
        .collect()
}

/// Reads the `experiment` field of a partial document (to pick the experiment that merges
/// it); a clear error for anything else.
pub fn experiment_of(path: &Path, doc: &serde_json::Value) -> Result<String, ExperimentError> {
    let invalid = |why: &str| {
        ExperimentError::Invalid(format!(
            "{}: {why} (expected a partial results document written with --shard K/N --json)",
            path.display()
        ))
    };
    let version = doc
        .get("partial_version")
        .and_then(serde_json::Value::as_u64)
        .ok_or_else(|| invalid("no `partial_version`"))?;
    if version != u64::from(PARTIAL_VERSION) {
        return Err(invalid(&format!(
            "partial_version {version}, this servoscope reads {PARTIAL_VERSION}"
        )));
    }
    doc.get("experiment")
        .and_then(serde_json::Value::as_str)
        .map(str::to_string)
        .ok_or_else(|| invalid("no `experiment`"))
}

/// Reads and parses the partial document at `path`.
pub fn read_document(path: &Path) -> Result<serde_json::Value, ExperimentError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ExperimentError::Invalid(format!("{}: {e}", path.display())))?;
    // serde_json's message ends in "at line L column C".
    serde_json::from_str(&text)
        .map_err(|e| ExperimentError::Invalid(format!("{}: {e}", path.display())))
}

/// What merging a set of partials gives: the settings, every run's result in index order,
/// the summed wall time and the shards' notes.
#[derive(Debug)]
pub struct Collected<S, R> {
    /// The settings (the same in every shard).
    pub settings: S,
    /// The result of run `j` at position `j`.
    pub runs: Vec<R>,
    /// Sum of the shards' wall times, s.
    pub wall_secs: f64,
    /// The merged outcome's meta: the shards' notes, without repeats.
    pub meta: Meta,
    /// Shard 0's [`Partial::shared`].
    pub shared: serde_json::Value,
}

/// Checks that `parts` (path, document) are every shard of one experiment and returns the
/// runs in index order.
pub fn collect<S, R>(
    parts: &[(std::path::PathBuf, serde_json::Value)],
) -> Result<Collected<S, R>, ExperimentError>
where
    S: DeserializeOwned + PartialEq,
    R: DeserializeOwned,
{
    let parsed = parse_parts(parts)?;
    check_one_experiment(&parsed)?;
    check_every_shard_once(&parsed)?;
    let (count, total) = (parsed[0].1.shard.count, parsed[0].1.total_runs);
    let (pixel_noise, camera_model) = (parsed[0].1.pixel_noise, parsed[0].1.camera);
    let mut wall_secs = 0.0;
    let mut notes: Vec<String> = Vec::new();
    let mut slots: Vec<Option<R>> = (0..total).map(|_| None).collect();
    let mut settings = None;
    let mut shared = serde_json::Value::Null;
    for (path, part) in parsed {
        wall_secs += part.wall_secs;
        if part.shard.index == 0 {
            shared = part.shared;
        }
        for n in part.notes {
            if !notes.contains(&n) {
                notes.push(n);
            }
        }
        for run in part.runs {
            if run.index >= total || !part.shard.owns(run.index) {
                return Err(ExperimentError::Invalid(format!(
                    "{}: run {} does not belong to shard {}",
                    path.display(),
                    run.index,
                    part.shard
                )));
            }
            slots[run.index] = Some(run.result);
        }
        settings.get_or_insert(part.settings);
    }
    let absent: Vec<usize> = (0..total).filter(|&j| slots[j].is_none()).collect();
    if let Some(j) = absent.first() {
        return Err(ExperimentError::Invalid(format!(
            "{} run(s) missing, the first is run {j} of shard {}/{count} (was that shard interrupted?)",
            absent.len(),
            j % count
        )));
    }
    Ok(Collected {
        settings: settings.expect("at least one part"),
        runs: slots.into_iter().flatten().collect(),
        wall_secs,
        meta: Meta {
            notes,
            pixel_noise,
            camera_model,
            ..Meta::default()
        },
        shared,
    })
}

/// The shards' partial documents, each with its path.
type Parts<'p, S, R> = Vec<(&'p Path, Partial<S, R>)>;

/// Every document as a partial document, with its path; at least one.
fn parse_parts<S, R>(
    parts: &[(std::path::PathBuf, serde_json::Value)],
) -> Result<Parts<'_, S, R>, ExperimentError>
where
    S: DeserializeOwned,
    R: DeserializeOwned,
{
    let mut parsed: Parts<S, R> = Vec::with_capacity(parts.len());
    for (path, doc) in parts {
        let part = serde_json::from_value(doc.clone()).map_err(|e| {
            ExperimentError::Invalid(format!("{}: not a partial document: {e}", path.display()))
        })?;
        parsed.push((path.as_path(), part));
    }
    if parsed.is_empty() {
        return Err(ExperimentError::Invalid(
            "nothing to merge: give the partial documents of every shard".into(),
        ));
    }
    Ok(parsed)
}

/// Every part has the first one's experiment, servoscope version, settings and shard counts.
fn check_one_experiment<S: PartialEq, R>(
    parsed: &[(&Path, Partial<S, R>)],
) -> Result<(), ExperimentError> {
    let (first_path, first) = &parsed[0];
    for (path, part) in &parsed[1..] {
        let differs = |what: &str| {
            ExperimentError::Invalid(format!(
                "{} and {} are not shards of one experiment: their {what} differ",
                first_path.display(),
                path.display()
            ))
        };
        if part.experiment != first.experiment {
            return Err(differs("experiments"));
        }
        if part.servoscope_version != first.servoscope_version {
            return Err(differs("servoscope versions"));
        }
        if part.settings != first.settings {
            return Err(differs("settings"));
        }
        if part.shard.count != first.shard.count || part.total_runs != first.total_runs {
            return Err(differs("shard counts"));
        }
        if part.pixel_noise != first.pixel_noise {
            return Err(differs("pixel-noise overrides (--pixel-noise)"));
        }
        if part.camera != first.camera {
            return Err(differs("camera overrides (--camera)"));
        }
    }
    Ok(())
}

/// Every shard of the count is given, none twice.
fn check_every_shard_once<S, R>(parsed: &[(&Path, Partial<S, R>)]) -> Result<(), ExperimentError> {
    let count = parsed[0].1.shard.count;
    let mut seen = vec![false; count];
    for (path, part) in parsed {
        if std::mem::replace(&mut seen[part.shard.index], true) {
            return Err(ExperimentError::Invalid(format!(
                "{}: shard {} is given twice",
                path.display(),
                part.shard
            )));
        }
    }
    let missing: Vec<String> = (0..count)
        .filter(|&k| !seen[k])
        .map(|k| format!("{k}/{count}"))
        .collect();
    if !missing.is_empty() {
        return Err(ExperimentError::Invalid(format!(
            "shards missing: {} (every shard's partial document is needed)",
            missing.join(", ")
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_own() {
        let s = Shard::parse("1/3").unwrap();
        assert_eq!(s, Shard { index: 1, count: 3 });
        let owned: Vec<usize> = (0..8).filter(|&j| s.owns(j)).collect();
        assert_eq!(owned, [1, 4, 7]);
        for bad in ["3/3", "1", "a/3", "0/0", "-1/2"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
    }
}
