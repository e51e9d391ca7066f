//! The process's one stop request. The command line's Ctrl-C handler sets [`STOP`]; every
//! run and batch started by the command line polls it (through `Context::stop` and
//! `RunIo::stop`), and so does every wait that could otherwise outlast a Ctrl-C: an
//! external controller's reply and its `ready` (`control::External`).

use std::sync::atomic::{AtomicBool, Ordering};

/// Set once a stop was requested (Ctrl-C).
pub static STOP: AtomicBool = AtomicBool::new(false);

/// True once a stop was requested.
pub fn requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// How often a long wait looks at [`STOP`].
pub const POLL: std::time::Duration = std::time::Duration::from_millis(20);
