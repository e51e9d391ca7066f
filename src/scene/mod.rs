//! Scene files: a TOML file (or a bundled scene name) parsed into private raw serde structs,
//! then validated into a [`Scene`] with nalgebra poses, a built robot and checked limits.
//! Errors name the file, line, column and key; invalid physics is rejected here, before a
//! run starts.

mod bundled;
pub mod disturbance;
mod raw;
pub mod solve;
mod validate;

use crate::camera::{Intrinsics, Obstacle, PixelNoise, Sensor};
use crate::math::{DVec, Iso3, Real, Vec2, Vec3};
use crate::robot::Robot;
use crate::vision::{CameraModel, RenderedCamera};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

pub use bundled::{bundled_scene_names, bundled_scene_source, BUNDLED_SCENES};
pub use disturbance::{Disturbance, DisturbanceKind, PlantTruth};

/// The true camera of the plant (ground truth: never given to a controller).
#[derive(Debug, Clone)]
pub struct CameraSetup {
    /// True intrinsics.
    pub intrinsics: Intrinsics,
    /// Image size and clipping planes.
    pub sensor: Sensor,
    /// True mount of the camera on the end effector.
    pub ee_from_camera: Iso3,
    /// Pixel noise added to every measurement of the points camera.
    pub noise: PixelNoise,
    /// The camera model: true projections plus `noise`, or a rendered image and a detector.
    pub model: CameraModel,
    /// The rendered camera's settings (used when `model` is rendered; kept for
    /// `--camera rendered` otherwise).
    pub rendered: RenderedCamera,
}

/// What the controller is told about the camera: rough intrinsics, rough mount, assumed depth.
#[derive(Debug, Clone)]
pub struct Belief {
    /// Believed intrinsics.
    pub intrinsics: Intrinsics,
    /// Believed mount of the camera on the end effector.
    pub ee_from_camera: Iso3,
    /// Assumed depth of every feature, metres.
    pub depth_m: Real,
}

/// The servoing task.
#[derive(Debug, Clone)]
pub struct Task {
    /// Initial joint positions (free camera: position and rotation vector of the camera).
    pub q_init: DVec,
    /// Desired pixels, one per target point.
    pub desired_px: Vec<Vec2>,
    /// Simulated duration, seconds.
    pub duration_secs: Real,
    /// Control period, seconds.
    pub dt_secs: Real,
    /// RK4 plant substeps per control period.
    pub substeps: u32,
    /// Convergence tolerance on ‖e‖₂, pixels.
    pub tolerance_px: Real,
    /// Default seed of every random draw.
    pub seed: u64,
}

/// A validated scene: everything a run needs.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Scene name (from the file, or the file stem).
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Where it came from: a path or `bundled:<name>`.
    pub source: String,
    /// The robot carrying the camera.
    pub robot: Arc<dyn Robot>,
    /// Gain of the joint-velocity servo of torque-controlled arms, 1/s.
    pub velocity_servo_gain_per_s: Real,
    /// The true camera.
    pub camera: CameraSetup,
    /// What controllers believe about the camera.
    pub belief: Belief,
    /// Target points in the world frame, metres.
    pub target_points_world: Vec<Vec3>,
    /// Obstacles that can occlude features.
    pub obstacles: Vec<Obstacle>,
    /// The task.
    pub task: Task,
    /// Controller used when none is named.
    pub default_controller: String,
    /// Named controller presets: name → table holding `kind` and the settings.
    pub controller_presets: BTreeMap<String, toml::Table>,
    /// Scripted disturbances of the plant's truth and measurements (`[[disturbances]]`,
    /// [`disturbance`]); empty: the scene is stationary.
    pub disturbances: Vec<Disturbance>,
}

impl Scene {
    /// Adds disturbances given outside the file (`--disturb`, an experiment's), after
    /// checking what depends on this scene ([`Disturbance::check_scene`]).
    pub fn add_disturbances(&mut self, disturbances: &[Disturbance]) -> Result<(), SceneError> {
        for d in disturbances {
            d.check_scene(self.robot.as_ref(), self.target_points_world.len())?;
            self.disturbances.push(d.clone());
        }
        Ok(())
    }

    /// Checks that every disturbance happens before the run's end, `end_secs`
    /// ([`disturbance::check_run_end`]); every command that runs a disturbed scene calls it
    /// with its duration before anything is written.
    pub fn check_disturbances_end(&self, end_secs: Real) -> Result<(), SceneError> {
        disturbance::check_run_end(self, end_secs)
    }
}

/// Why a scene could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read.
    #[error("cannot read scene file {path}: {source}")]
    Io {
        /// File path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The TOML is malformed or a key has the wrong type.
    #[error("{path}:{line}:{column}: {message} (key `{key}`)")]
    Parse {
        /// File path.
        path: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// Dotted key path, `.` for the document root.
        key: String,
        /// What went wrong.
        message: String,
    },
    /// Neither a file nor a bundled scene of that name exists.
    #[error("no scene file or bundled scene named `{name}`; bundled scenes: {available}")]
    UnknownScene {
        /// What was asked for.
        name: String,
        /// Comma-separated bundled names.
        available: String,
    },
    /// The scene parses but describes something invalid (physics, dimensions, geometry).
    #[error("{path}{}: invalid scene: `{key}`: {message}", location(*.line, *.column))]
    Invalid {
        /// File path.
        path: String,
        /// 1-based line of the value (or of the nearest enclosing table written in the
        /// file); `None` when the key is not in the file (a default).
        line: Option<usize>,
        /// 1-based column, with `line`.
        column: Option<usize>,
        /// Dotted key path of the offending value.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// A command-line flag's value (`--disturb`) is malformed or invalid.
    #[error("{flag}{}{}: {message}", quoted(spec), keyed(key, message))]
    Flag {
        /// The flag, e.g. `--disturb`.
        flag: String,
        /// Its value as given.
        spec: String,
        /// The key inside the value (empty when the value does not parse).
        key: String,
        /// What is wrong with it.
        message: String,
    },
}

/// ` \`spec\`` unless the spec is empty.
fn quoted(spec: &str) -> String {
    if spec.is_empty() {
        String::new()
    } else {
        format!(" `{spec}`")
    }
}

/// `: \`key\`` unless the key is empty or the message already leads with it.
fn keyed(key: &str, message: &str) -> String {
    if key.is_empty() || message.starts_with(&format!("`{key}`")) {
        String::new()
    } else {
        format!(": `{key}`")
    }
}

fn location(line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(":{l}:{c}"),
        _ => String::new(),
    }
}

/// Loads a scene from a path, or from the bundled scenes when `name_or_path` is not a file.
pub fn load(name_or_path: &str) -> Result<Scene, SceneError> {
    let path = Path::new(name_or_path);
    if path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: name_or_path.to_string(),
            source,
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| name_or_path.to_string());
        return parse(&text, name_or_path, &stem);
    }
    match bundled_scene_source(name_or_path) {
        Some(text) => parse(text, &format!("bundled:{name_or_path}"), name_or_path),
        None => Err(SceneError::UnknownScene {
            name: name_or_path.to_string(),
            available: bundled_scene_names().join(", "),
        }),
    }
}

/// Parses and validates scene text; `path` is used in messages, `default_name` when the file
/// has no `name`.
pub fn parse(text: &str, path: &str, default_name: &str) -> Result<Scene, SceneError> {
    let raw = parse_raw(text, path)?;
    let mut scene = validate::validate(raw, path, default_name).map_err(|e| match e {
        SceneError::Invalid {
            path, key, message, ..
        } => {
            let (line, column) = locate(text, &key).unzip();
            SceneError::Invalid {
                path,
                line,
                column,
                key,
                message,
            }
        }
        e => e,
    })?;
    // The run's end is known only when a run starts: keep where the times are written.
    for d in &mut scene.disturbances {
        if let disturbance::Origin::Scene {
            index, locations, ..
        } = &mut d.origin
        {
            for field in ["at_secs", "over_secs", "from_secs", "to_secs"] {
                let key = format!("disturbances[{index}].{field}");
                if let Some((line, column)) = locate(text, &key) {
                    locations.push((key, line, column));
                }
            }
        }
    }
    Ok(scene)
}

/// One step of a dotted key path: a table key or an array index.
enum Step<'a> {
    Key(&'a str),
    Index(usize),
}

/// `robot.links[2].a_m` → Key(robot), Key(links), Index(2), Key(a_m).
fn key_steps(key: &str) -> Vec<Step<'_>> {
    let mut steps = Vec::new();
    for part in key.split('.') {
        let (name, mut rest) = part.split_once('[').map_or((part, ""), |(n, r)| (n, r));
        if !name.is_empty() {
            steps.push(Step::Key(name));
        }
        while let Some((index, tail)) = rest.split_once(']') {
            if let Ok(i) = index.parse() {
                steps.push(Step::Index(i));
            }
            rest = tail.strip_prefix('[').unwrap_or(tail);
        }
    }
    steps
}

/// Line and column of the value at `key` in the TOML text, or of the deepest enclosing
/// value that is written there (a defaulted key points at its table).
fn locate(text: &str, key: &str) -> Option<(usize, usize)> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut span: Option<std::ops::Range<usize>> = None;
    let mut table = Some(doc.get_ref());
    let mut value: Option<&toml::Spanned<DeValue>> = None;
    for step in key_steps(key) {
        let next = match (step, table, value.map(|v| v.get_ref())) {
            (Step::Key(k), Some(t), _) => t.get(k),
            (Step::Key(k), None, Some(DeValue::Table(t))) => t.get(k),
            (Step::Index(i), None, Some(DeValue::Array(a))) => a.get(i),
            _ => None,
        };
        let Some(next) = next else { break };
        span = Some(next.span());
        value = Some(next);
        table = None;
    }
    let offset = span?.start.min(text.len());
    Some(line_column(text, offset))
}

/// 1-based line and column (in characters) of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
    (line, text[line_start..offset].chars().count() + 1)
}

fn parse_raw(text: &str, path: &str) -> Result<raw::RawScene, SceneError> {
    let de = toml::de::Deserializer::parse(text).map_err(|e| toml_error(text, path, e, None))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        toml_error(text, path, e.into_inner(), Some(key))
    })
}

fn toml_error(text: &str, path: &str, err: toml::de::Error, key: Option<String>) -> SceneError {
    let offset = err.span().map(|s| s.start).unwrap_or(0).min(text.len());
    let (line, column) = line_column(text, offset);
    let line_start = text[..offset].rfind('\n').map(|i| i + 1).unwrap_or(0);
    // A missing field is named by its full key (serde's path ends at its table).
    let missing = err
        .message()
        .strip_prefix("missing field `")
        .and_then(|m| m.split('`').next())
        .map(str::to_string);
    let key = match (key, missing) {
        (Some(k), Some(field)) if k == "." => Some(field),
        (Some(k), Some(field)) => Some(format!("{k}.{field}")),
        (key, _) => key,
    };
    // Without a serde path (a syntax error), name the key written on the offending line.
    let key = key.filter(|k| k != ".").unwrap_or_else(|| {
        let line_text = text[line_start..].lines().next().unwrap_or("");
        line_text
            .split_once('=')
            .map(|(k, _)| k.trim().to_string())
            .filter(|k| !k.is_empty())
            .unwrap_or_else(|| line_text.trim().to_string())
    });
    SceneError::Parse {
        path: path.to_string(),
        line,
        column,
        key,
        message: err.message().trim().to_string(),
    }
}
