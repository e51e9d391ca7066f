//! servoscope: a visual debugger for uncalibrated image-based visual servoing.
//!
//! Data flow (one module per box): `scene` (TOML → validated [`scene::Scene`]) →
//! `sim` (plant + controller loop, one thread per run) → `telemetry` (plain data over a
//! crossbeam channel) → `record` (Rerun `.rrd` / live viewer) and `report` (metrics, tables,
//! results JSON); `experiment` runs them in one shape for every command (run, compare, the
//! papers' tables). Controllers (`control`) see only an [`control::Observation`] and their
//! [`control::Prior`]; ground truth stays in the plant and in telemetry.
#![warn(missing_docs)]

pub mod camera;
pub mod control;
pub mod estimation;
pub mod experiment;
pub mod interrupt;
pub mod koopman;
pub mod math;
pub mod record;
pub mod report;
pub mod robot;
pub mod scene;
pub mod seed;
pub mod settings;
pub mod sim;
pub mod telemetry;
pub mod tp;
pub mod vision;
