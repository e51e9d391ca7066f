//! Reading a saved `.rrd` back: which entities it holds, whether a blueprint is inside, how
//! far the `step` timeline goes. For tests and verification.

use super::RecordError;
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// What a saved `.rrd` holds.
#[derive(Debug, Clone, Default)]
pub struct RrdContents {
    /// Every entity path with data in the recording store (not the blueprint), e.g.
    /// `/runs/ibvs/error/norm_px`.
    pub entity_paths: BTreeSet<String>,
    /// Whether a blueprint store is present.
    pub has_blueprint: bool,
    /// Every entity path with data in the blueprint store, e.g. `/viewport` or
    /// `/view/<id>/PlotLegend`.
    pub blueprint_entity_paths: BTreeSet<String>,
    /// Largest value on the `step` timeline, if any data is on it.
    pub max_step: Option<i64>,
    /// The `step` times at which each entity (recording store) has data, e.g. the steps at
    /// which `/world/target` was logged (every step of every per-step entity: memory grows
    /// with the recording, which suits tests, not hour-long files).
    pub steps: BTreeMap<String, BTreeSet<i64>>,
    /// Number of decoded messages (store infos, chunks, blueprint activations).
    pub messages: usize,
    /// Whether the file ends with the footer the file sink writes when it is closed (false
    /// for a file whose writer was killed).
    pub complete: bool,
}

impl RrdContents {
    /// Whether an entity path is present.
    pub fn has(&self, entity_path: &str) -> bool {
        self.entity_paths.contains(entity_path)
    }
}

/// Decodes a `.rrd` file. Fails on a file that is not an `.rrd` or is corrupt.
pub fn read_rrd(path: &Path) -> Result<RrdContents, RecordError> {
    let fail = |reason: String| RecordError::Read {
        path: path.to_path_buf(),
        reason,
    };
    let file = std::fs::File::open(path).map_err(|e| fail(e.to_string()))?;
    let mut messages = DecoderApp::decode_eager(std::io::BufReader::new(file))
        .map_err(|e| fail(format!("not a Rerun recording: {e}")))?;
    let mut out = RrdContents::default();
    for msg in messages.by_ref() {
        let msg = msg.map_err(|e| fail(format!("corrupt after message {}: {e}", out.messages)))?;
        out.messages += 1;
        if msg.store_id().kind() == rerun::StoreKind::Blueprint {
            out.has_blueprint = true;
        }
        if let LogMsg::ArrowMsg(store_id, arrow_msg) = &msg {
            let chunk =
                Chunk::from_arrow_msg(arrow_msg).map_err(|e| fail(format!("bad chunk: {e}")))?;
            if store_id.kind() != rerun::StoreKind::Recording {
                out.blueprint_entity_paths
                    .insert(chunk.entity_path().to_string());
                continue;
            }
            out.entity_paths.insert(chunk.entity_path().to_string());
            for (timeline, column) in chunk.timelines() {
                if timeline.as_str() == "step" && column.num_rows() > 0 {
                    let max = column.time_range().max().as_i64();
                    out.max_step = Some(out.max_step.map_or(max, |m| m.max(max)));
                    out.steps
                        .entry(chunk.entity_path().to_string())
                        .or_default()
                        .extend(column.times_raw());
                }
            }
        }
    }
    out.complete = messages
        .rrd_manifests()
        .map(|m| !m.is_empty())
        .unwrap_or(false);
    Ok(out)
}
