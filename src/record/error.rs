//! Errors of the recording module: opening sinks, logging, closing, reading `.rrd` files.

use std::path::PathBuf;

/// What can go wrong while recording or reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// [`crate::record::SinkOptions`] named no destination.
    #[error("no recording destination: give --save PATH, --spawn or --connect [URL]")]
    NoSink,
    /// The application id given to [`crate::record::Recorder::open`] is empty.
    #[error("the recording's application id must not be empty")]
    BadAppId,
    /// The `.rrd` file could not be created.
    #[error("cannot create the recording file {}: {reason}", path.display())]
    CreateFile {
        /// The file.
        path: PathBuf,
        /// Why (from the Rerun file sink).
        reason: String,
    },
    /// `--spawn`: the `rerun` executable is not on `PATH`.
    #[error(
        "cannot spawn the Rerun viewer: no `rerun` executable on PATH; {}, or save to a file with --save PATH",
        crate::record::VIEWER_INSTALL_HINT
    )]
    ViewerNotFound,
    /// `--spawn`: the viewer process could not be started for another reason.
    #[error("cannot spawn the Rerun viewer: {0}")]
    Spawn(String),
    /// `--connect URL`: the URL is not a Rerun proxy URL.
    #[error(
        "invalid viewer URL `{url}` (expected e.g. rerun+http://127.0.0.1:9876/proxy): {reason}"
    )]
    BadUrl {
        /// The URL as given.
        url: String,
        /// Why it was rejected.
        reason: String,
    },
    /// `--connect`: nothing listens at the viewer's address.
    #[error(
        "no Rerun viewer is listening at {url}: start one with `rerun` ({}), use --spawn, or save to a file with --save PATH",
        crate::record::VIEWER_INSTALL_HINT
    )]
    ViewerUnreachable {
        /// The URL tried.
        url: String,
    },
    /// The recording stream could not be created.
    #[error("cannot start the recording: {0}")]
    Stream(rerun::RecordingStreamError),
    /// Logging one entity failed (serialisation or a closed stream).
    #[error("cannot log `{entity}`: {reason}")]
    Log {
        /// Entity path of the failed log call.
        entity: String,
        /// The Rerun error.
        reason: rerun::RecordingStreamError,
    },
    /// The blueprint could not be sent.
    #[error("cannot send the viewer blueprint: {0}")]
    Blueprint(String),
    /// A camera frame could not be encoded for the recording.
    #[error("cannot encode a camera frame: {0}")]
    Encode(String),
    /// A step or end message arrived for a run whose `Begin` was never seen.
    #[error("telemetry for run `{0}` arrived before its Begin message")]
    UnknownRun(String),
    /// Flushing failed with no file sink to fall back on (the live viewer went away).
    #[error("the live viewer did not receive the whole recording: {0}")]
    LiveFlush(String),
    /// Flushing the file sink failed.
    #[error("cannot write the recording file: {0}")]
    Flush(String),
    /// A `.rrd` file could not be read or decoded.
    #[error("cannot read recording {}: {reason}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}
