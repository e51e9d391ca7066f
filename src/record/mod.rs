//! Rerun recording of a session: sinks (file, spawned viewer, running viewer), the entity
//! layout of docs/ARCHITECTURE.md (`/world/...`, `/runs/<run>/...`), per-run styling, the viewer
//! layouts (one per purpose) and their blueprint, and a reader of saved `.rrd` files for tests and verification.
//!
//! The recorder knows a run only through [`crate::telemetry`]: it never imports `sim`.

mod blueprint;
mod columns;
mod error;
mod layout;
mod paths;
mod read;
mod recorder;
mod signals;
mod sinks;
mod style;

pub use error::RecordError;
pub use layout::{
    ContainerKind, Layout, LegendCorner, Node, Purpose, RunPanel, ViewKind, ViewSpec,
    IMAGE_PLANES_PER_PAGE, RESULTS_ENTITY,
};
pub use read::{read_rrd, RrdContents};
pub use recorder::{
    Recorder, RunLogger, FLUSH_EVERY_STEPS, FRUSTUM_DRAW_FAR_M, JACOBIAN_NUMBERS_EVERY_STEPS,
    TRAIL_EVERY_STEPS, TRAIL_MAX_POINTS,
};
pub use sinks::{SinkOptions, DEFAULT_CONNECT_URL, VIEWER_INSTALL_HINT};
pub use style::run_color;
