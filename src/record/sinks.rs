//! Where a recording goes: a `.rrd` file, a spawned viewer, a running viewer, or a file and a
//! viewer at once (one multi-sink, so both receive every message).

use super::RecordError;
use rerun::external::re_uri::ProxyUri;
use rerun::sink::{FileSink, GrpcSink};
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::time::Duration;

/// URL of a viewer started with plain `rerun` (used for `--connect` without a URL).
pub const DEFAULT_CONNECT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// How to install the Rerun viewer matching the SDK this crate links.
pub const VIEWER_INSTALL_HINT: &str =
    "install it with `pip install rerun-sdk==0.36.3` or `cargo install rerun-cli --version 0.36.3 --locked`";

/// How long `--connect` keeps trying to reach the viewer before giving up.
const CONNECT_PROBE_TOTAL: Duration = Duration::from_millis(1500);

/// Where a recording goes. `connect: Some("")` means the default URL
/// ([`DEFAULT_CONNECT_URL`]).
#[derive(Debug, Clone, Default)]
pub struct SinkOptions {
    /// Save to this `.rrd` file.
    pub save: Option<PathBuf>,
    /// Start the `rerun` viewer from `PATH` and stream to it (on the port of `connect` when
    /// both are given, else 9876).
    pub spawn: bool,
    /// Stream to a running viewer at this URL (`""` = default URL).
    pub connect: Option<String>,
}

impl SinkOptions {
    /// The viewer URL asked for, if any live sink is wanted.
    fn live_url(&self) -> Option<String> {
        match self.connect.as_deref().map(str::trim) {
            Some(url) if !url.is_empty() => Some(url.to_string()),
            Some(_) => Some(DEFAULT_CONNECT_URL.to_string()),
            None if self.spawn => Some(DEFAULT_CONNECT_URL.to_string()),
            None => None,
        }
    }
}

/// An opened stream and what the caller should know about it.
pub(crate) struct OpenedStream {
    pub rec: RecordingStream,
    /// Notes for the user (a live sink that could not be set up while saving, ...).
    pub notes: Vec<String>,
    /// The file being written, if any.
    pub save: Option<PathBuf>,
    /// The live viewer URL streamed to, if any.
    pub live: Option<String>,
}

/// Opens the sinks of `opts`. A live sink that cannot be set up is an error without a file
/// to save to, and a note with it.
pub(crate) fn open_stream(
    app_id: &str,
    recording_name: &str,
    opts: &SinkOptions,
) -> Result<OpenedStream, RecordError> {
    let mut notes = Vec::new();
    let live = match opts.live_url() {
        None => None,
        Some(url) => match live_uri(&url, opts.spawn) {
            Ok(uri) => Some(uri),
            Err(e) => match &opts.save {
                Some(path) => {
                    notes.push(fallback_note(&e, path));
                    None
                }
                None => return Err(e),
            },
        },
    };
    let app_id = rerun::ApplicationId::try_new(app_id).map_err(|_| RecordError::BadAppId)?;
    let builder = RecordingStreamBuilder::new(app_id).recording_name(recording_name);
    let file_sink = |path: &PathBuf| {
        FileSink::new(path).map_err(|e| RecordError::CreateFile {
            path: path.clone(),
            reason: e.to_string(),
        })
    };
    let live_url = live.as_ref().map(|u| u.to_string());
    let rec = match (&opts.save, live) {
        (Some(path), Some(uri)) => builder.set_sinks((file_sink(path)?, GrpcSink::new(uri))),
        (Some(path), None) => builder.set_sinks((file_sink(path)?,)),
        (None, Some(uri)) => builder.set_sinks((GrpcSink::new(uri),)),
        (None, None) => return Err(RecordError::NoSink),
    }
    .map_err(RecordError::Stream)?;
    Ok(OpenedStream {
        rec,
        notes,
        save: opts.save.clone(),
        live: live_url,
    })
}

/// Parses the URL, spawns the viewer when asked (on the URL's port), otherwise checks that
/// something listens there.
fn live_uri(url: &str, spawn: bool) -> Result<ProxyUri, RecordError> {
    let mut uri: ProxyUri =
        url.parse()
            .map_err(|e: rerun::external::re_uri::Error| RecordError::BadUrl {
                url: url.to_string(),
                reason: e.to_string(),
            })?;
    if spawn {
        let options = rerun::SpawnOptions {
            port: uri.origin.port,
            ..Default::default()
        };
        match rerun::spawn(&options) {
            Ok(info) => uri.origin.port = info.port,
            Err(rerun::SpawnError::ExecutableNotFoundInPath { .. }) => {
                return Err(RecordError::ViewerNotFound)
            }
            Err(e) => return Err(RecordError::Spawn(first_line(&e.to_string()))),
        }
    } else if !listening(&uri.origin.host.to_string(), uri.origin.port) {
        return Err(RecordError::ViewerUnreachable {
            url: uri.to_string(),
        });
    }
    Ok(uri)
}

/// Whether a TCP connection to `host:port` succeeds within [`CONNECT_PROBE_TOTAL`] (retried,
/// so a viewer started just before still counts).
fn listening(host: &str, port: u16) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let Ok(addrs) = (host, port).to_socket_addrs() else {
        return false;
    };
    let addrs: Vec<_> = addrs.collect();
    let started = std::time::Instant::now();
    loop {
        if addrs
            .iter()
            .any(|a| TcpStream::connect_timeout(a, Duration::from_millis(300)).is_ok())
        {
            return true;
        }
        if started.elapsed() >= CONNECT_PROBE_TOTAL {
            return false;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// What to tell the user when the live sink is dropped and only the file is written.
fn fallback_note(e: &RecordError, path: &std::path::Path) -> String {
    let path = path.display();
    match e {
        RecordError::ViewerNotFound => format!(
            "cannot spawn the Rerun viewer: no `rerun` executable on PATH ({VIEWER_INSTALL_HINT}); recording to {path} only"
        ),
        RecordError::ViewerUnreachable { url } => format!(
            "no Rerun viewer is listening at {url} (start one with `rerun`; {VIEWER_INSTALL_HINT}); recording to {path} only"
        ),
        e => format!("{e}; recording to {path} only"),
    }
}

fn first_line(s: &str) -> String {
    s.lines().next().unwrap_or_default().trim().to_string()
}
