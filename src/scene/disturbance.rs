//! Scripted disturbances: the `[[disturbances]]` tables of a scene (and `--disturb` flags)
//! that change the plant's truth during a run — the camera knocked on its mount, a zoom, the
//! target moved, a payload picked up — or corrupt what the camera measures (gross outliers,
//! features dropped).
//!
//! **What controllers are told: nothing.** Their prior is built from the scene at the start
//! and never changes; only the plant's [`PlantTruth`] does, and it never leaves the plant.
//! The oracle baselines (`Prior.oracle`, whose names say so) keep the truth of the start: they
//! are references for the undisturbed task, not clairvoyants.
//!
//! Parse, then validate: a [`RawDisturbance`] (a table as written) → [`Disturbance`] (each
//! value range-checked with its key named, [`Disturbance::from_raw`]) → checked against the
//! scene ([`Disturbance::check_scene`]: feature indices, whether a payload applies to the
//! robot) → checked against the run's end ([`check_run_end`], once the run's duration is
//! known: the scene's `task.duration_secs` or `--duration`). [`Schedule`] applies them to
//! the plant's truth step by step ([`Schedule::advance`]) and to the measurements
//! ([`Schedule::corrupt`]).
//!
//! | kind | keys (units, range; default) | what changes |
//! |---|---|---|
//! | `camera_bump` | `at_secs` (s, ≥ 0), `rotation_deg` (3 values, roll-pitch-yaw about the camera's own axes, each in [−180, 180]; 0), `translation_m` (3 values, along the camera's own axes, each within ±1000; 0) | the true `ee_from_camera` (mount ∘ bump) |
//! | `zoom` | `at_secs`, `focal_scale` ((0, 100]) | the true fx, fy (× scale; the principal point stays) |
//! | `target_move` | `at_secs`, `translation_m` (3 values, world axes; 0), `rotation_deg` (3 values, roll-pitch-yaw in world axes about the points' centroid; 0), `over_secs` (s, > 0; none: a step) | the true target points (a linear ramp over `over_secs`) |
//! | `payload` | `at_secs`, `mass_kg` ((0, 10⁴]) | a point mass at the end effector in the arm's true dynamics (torque-controlled arms only) |
//! | `outliers` | `from_secs`, `to_secs` (s, from ≤ to), `rate` ([0, 1]), `magnitude_px` ([0, 10⁴]) | each visible measurement, with probability `rate` per step in the window, off by `magnitude_px` in a random direction |
//! | `dropout` | `features` (indices into `target.points_m`), `from_secs`, `to_secs` | those features are not measured in the window |

use super::{Scene, SceneError};
use crate::camera::Intrinsics;
use crate::math::{rot_from_rpy, Iso3, Real, Rot3, Vec2, Vec3};
use crate::robot::Robot;
use crate::settings::range;
use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Every kind, in the order the docs list them.
pub const KINDS: [&str; 6] = [
    "camera_bump",
    "zoom",
    "target_move",
    "payload",
    "outliers",
    "dropout",
];

/// Largest time of a disturbance, s (the longest run: `MAX_STEPS` periods of `MAX_DT_SECS`).
const MAX_TIME_SECS: Real = range::MAX_STEPS as Real * range::MAX_DT_SECS;
/// Largest |angle| of a bump or a target rotation, degrees.
const MAX_ROTATION_DEG: Real = 180.0;
/// Largest zoom factor (and its inverse is the smallest).
const MAX_FOCAL_SCALE: Real = 100.0;
/// Largest outlier magnitude, px.
const MAX_MAGNITUDE_PX: Real = 1e4;

/// One disturbance table as written: `[[disturbances]]` in a scene file, or the body of a
/// `--disturb` flag. Which keys a kind takes is checked in [`Disturbance::from_raw`]; unknown
/// keys are rejected here.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDisturbance {
    /// One of [`KINDS`].
    pub kind: String,
    /// When it happens (steps and ramps), s.
    pub at_secs: Option<Real>,
    /// Roll-pitch-yaw, degrees (`camera_bump`: about the camera's axes; `target_move`:
    /// world axes about the points' centroid).
    pub rotation_deg: Option<[Real; 3]>,
    /// Translation, m (`camera_bump`: camera axes; `target_move`: world axes).
    pub translation_m: Option<[Real; 3]>,
    /// `zoom`: factor of the true fx and fy.
    pub focal_scale: Option<Real>,
    /// `target_move`: duration of the linear ramp, s (none: a step).
    pub over_secs: Option<Real>,
    /// `payload`: the point mass at the end effector, kg.
    pub mass_kg: Option<Real>,
    /// Start of a window (`outliers`, `dropout`), s.
    pub from_secs: Option<Real>,
    /// End of a window (inclusive), s.
    pub to_secs: Option<Real>,
    /// `outliers`: probability per measurement and step.
    pub rate: Option<Real>,
    /// `outliers`: size of the gross error, px.
    pub magnitude_px: Option<Real>,
    /// `dropout`: indices of the features not measured.
    pub features: Option<Vec<usize>>,
}

/// A validated disturbance: what happens ([`DisturbanceKind`], serialised with its `kind`
/// as in the scene file) and where it was given ([`Origin`], for messages).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Disturbance {
    /// What happens, with its values.
    #[serde(flatten)]
    pub kind: DisturbanceKind,
    /// Where it was given.
    #[serde(skip)]
    pub origin: Origin,
}

/// What a disturbance does, with its checked values (units in the names; see the module's
/// table for the ranges).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DisturbanceKind {
    /// The true mount becomes `ee_from_camera ∘ bump` at `at_secs`.
    CameraBump {
        /// When, s.
        at_secs: Real,
        /// Roll-pitch-yaw about the camera's own axes, degrees.
        rotation_deg: [Real; 3],
        /// Along the camera's own axes, m.
        translation_m: [Real; 3],
    },
    /// The true fx and fy are multiplied by `focal_scale` at `at_secs`.
    Zoom {
        /// When, s.
        at_secs: Real,
        /// Factor of the focal lengths.
        focal_scale: Real,
    },
    /// The true target points move rigidly: rotated about their centroid (world axes), then
    /// translated; at once, or linearly over `over_secs`.
    TargetMove {
        /// When it starts, s.
        at_secs: Real,
        /// Translation in world axes, m.
        translation_m: [Real; 3],
        /// Roll-pitch-yaw in world axes about the centroid, degrees.
        rotation_deg: [Real; 3],
        /// Duration of the ramp, s; `None`: a step.
        #[serde(skip_serializing_if = "Option::is_none")]
        over_secs: Option<Real>,
    },
    /// A point mass at the end effector joins the arm's true dynamics at `at_secs`.
    Payload {
        /// When, s.
        at_secs: Real,
        /// Mass, kg.
        mass_kg: Real,
    },
    /// Gross errors on a share of the measurements in a window.
    Outliers {
        /// Start of the window, s.
        from_secs: Real,
        /// End of the window (inclusive), s.
        to_secs: Real,
        /// Probability per visible measurement and step.
        rate: Real,
        /// Size of the error, px, in a uniformly random direction.
        magnitude_px: Real,
    },
    /// Features not measured in a window.
    Dropout {
        /// Indices into `target.points_m`.
        features: Vec<usize>,
        /// Start of the window, s.
        from_secs: Real,
        /// End of the window (inclusive), s.
        to_secs: Real,
    },
}

/// Where a disturbance was given, for the messages of the checks made after parsing.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Origin {
    /// Table `index` of the `[[disturbances]]` of the scene file `path`; `locations` holds
    /// the line and column of its time keys as written (filled by `scene::parse`).
    Scene {
        /// The scene file (or `bundled:<name>`).
        path: String,
        /// Index in `disturbances`.
        index: usize,
        /// `(key, line, column)` of `at_secs`, `over_secs`, `from_secs`, `to_secs`.
        locations: Vec<(String, usize, usize)>,
    },
    /// A command-line flag (`--disturb`) with its text.
    Flag {
        /// The flag, `--disturb`.
        flag: String,
        /// Its value, the body of an inline table.
        spec: String,
    },
    /// Built in code (tests, experiments).
    #[default]
    Code,
}

impl Origin {
    /// The key of `field` as a user reads it: `disturbances[2].at_secs` in a file, plain
    /// `at_secs` in a flag.
    pub fn key(&self, field: &str) -> String {
        match self {
            Origin::Scene { index, .. } => join_key(&format!("disturbances[{index}]"), field),
            Origin::Flag { .. } | Origin::Code => field.to_string(),
        }
    }

    /// An error about `field` (relative to the table) with `message`.
    pub fn error(&self, field: &str, message: String) -> SceneError {
        let key = self.key(field);
        match self {
            Origin::Scene {
                path, locations, ..
            } => {
                let at = locations.iter().find(|(k, _, _)| *k == key);
                SceneError::Invalid {
                    path: path.clone(),
                    line: at.map(|l| l.1),
                    column: at.map(|l| l.2),
                    key,
                    message,
                }
            }
            Origin::Flag { flag, spec } => SceneError::Flag {
                flag: flag.clone(),
                spec: spec.clone(),
                key,
                message,
            },
            Origin::Code => SceneError::Flag {
                flag: "a disturbance built in code".into(),
                spec: String::new(),
                key,
                message,
            },
        }
    }
}

fn join_key(prefix: &str, field: &str) -> String {
    match (prefix.is_empty(), field.is_empty()) {
        (true, _) => field.to_string(),
        (_, true) => prefix.to_string(),
        _ => format!("{prefix}.{field}"),
    }
}

/// A message and the key (relative to the disturbance's table) it is about.
type Fault = (String, String);

/// The keys each kind takes, besides `kind`.
fn keys_of(kind: &str) -> &'static [&'static str] {
    match kind {
        "camera_bump" => &["at_secs", "rotation_deg", "translation_m"],
        "zoom" => &["at_secs", "focal_scale"],
        "target_move" => &["at_secs", "translation_m", "rotation_deg", "over_secs"],
        "payload" => &["at_secs", "mass_kg"],
        "outliers" => &["from_secs", "to_secs", "rate", "magnitude_px"],
        "dropout" => &["features", "from_secs", "to_secs"],
        _ => &[],
    }
}

impl RawDisturbance {
    /// The keys written in the table, besides `kind`.
    fn given(&self) -> Vec<&'static str> {
        let present = [
            ("at_secs", self.at_secs.is_some()),
            ("rotation_deg", self.rotation_deg.is_some()),
            ("translation_m", self.translation_m.is_some()),
            ("focal_scale", self.focal_scale.is_some()),
            ("over_secs", self.over_secs.is_some()),
            ("mass_kg", self.mass_kg.is_some()),
            ("from_secs", self.from_secs.is_some()),
            ("to_secs", self.to_secs.is_some()),
            ("rate", self.rate.is_some()),
            ("magnitude_px", self.magnitude_px.is_some()),
            ("features", self.features.is_some()),
        ];
        present
            .iter()
            .filter(|(_, p)| *p)
            .map(|(k, _)| *k)
            .collect()
    }
}

/// A required value, or the error naming it.
fn need<T: Clone>(kind: &str, key: &str, value: &Option<T>) -> Result<T, Fault> {
    value.clone().ok_or_else(|| {
        (
            key.to_string(),
            format!("a `{kind}` disturbance needs `{key}`"),
        )
    })
}

/// A time in [0, MAX_TIME_SECS], s.
fn time(key: &str, value: Real) -> Result<Real, Fault> {
    range::within(key, value, 0.0, MAX_TIME_SECS).map_err(|m| (key.to_string(), m))
}

/// Three values each in [−bound, bound].
fn triple(key: &str, value: Option<[Real; 3]>, bound: Real) -> Result<[Real; 3], Fault> {
    let value = value.unwrap_or([0.0; 3]);
    for (i, &v) in value.iter().enumerate() {
        let k = format!("{key}[{i}]");
        range::within(&k, v, -bound, bound).map_err(|m| (k, m))?;
    }
    Ok(value)
}

/// A window `from_secs ≤ to_secs`.
fn window(kind: &str, raw: &RawDisturbance) -> Result<(Real, Real), Fault> {
    let from_secs = time("from_secs", need(kind, "from_secs", &raw.from_secs)?)?;
    let to_secs = time("to_secs", need(kind, "to_secs", &raw.to_secs)?)?;
    if from_secs > to_secs {
        return Err((
            "from_secs".into(),
            format!(
                "`from_secs` = {}: must not be after to_secs = {}",
                range::num(from_secs),
                range::num(to_secs)
            ),
        ));
    }
    Ok((from_secs, to_secs))
}

impl Disturbance {
    /// Checks a table's values (scene-independent: kinds, keys, ranges, windows); errors
    /// name the key through `origin` ([`Origin::key`]).
    pub fn from_raw(raw: &RawDisturbance, origin: Origin) -> Result<Self, SceneError> {
        match kind_from_raw(raw) {
            Ok(kind) => Ok(Self { kind, origin }),
            Err((key, message)) => {
                let message =
                    message.replace(&format!("`{key}`"), &format!("`{}`", origin.key(&key)));
                Err(origin.error(&key, message))
            }
        }
    }

    /// A disturbance built in code (an experiment's, e.g. bumps of several magnitudes),
    /// checked by the same code as a table: `kind`'s values go through [`Self::from_raw`].
    pub fn from_kind(kind: DisturbanceKind) -> Result<Self, SceneError> {
        let raw: RawDisturbance = serde_json::to_value(&kind)
            .and_then(serde_json::from_value)
            .map_err(|e| Origin::Code.error("", e.to_string()))?;
        Self::from_raw(&raw, Origin::Code)
    }

    /// The kind's name, as in the scene file.
    pub fn kind_name(&self) -> &'static str {
        match self.kind {
            DisturbanceKind::CameraBump { .. } => "camera_bump",
            DisturbanceKind::Zoom { .. } => "zoom",
            DisturbanceKind::TargetMove { .. } => "target_move",
            DisturbanceKind::Payload { .. } => "payload",
            DisturbanceKind::Outliers { .. } => "outliers",
            DisturbanceKind::Dropout { .. } => "dropout",
        }
    }

    /// When it starts, s: `at_secs`, or `from_secs` for the windowed kinds.
    pub fn start_secs(&self) -> Real {
        match &self.kind {
            DisturbanceKind::CameraBump { at_secs, .. }
            | DisturbanceKind::Zoom { at_secs, .. }
            | DisturbanceKind::TargetMove { at_secs, .. }
            | DisturbanceKind::Payload { at_secs, .. } => *at_secs,
            DisturbanceKind::Outliers { from_secs, .. }
            | DisturbanceKind::Dropout { from_secs, .. } => *from_secs,
        }
    }

    /// When it has fully acted, s, with the key that says so: the end of a ramp or window,
    /// else the start.
    fn end_secs(&self) -> (Real, &'static str) {
        match &self.kind {
            DisturbanceKind::TargetMove {
                at_secs,
                over_secs: Some(over),
                ..
            } => (at_secs + over, "over_secs"),
            DisturbanceKind::Outliers { to_secs, .. }
            | DisturbanceKind::Dropout { to_secs, .. } => (*to_secs, "to_secs"),
            _ => (self.start_secs(), "at_secs"),
        }
    }

    /// One line for the terminal and the recording: `camera_bump at 3 s (rotation_deg [0, 0, 5])`.
    pub fn label(&self) -> String {
        let v3 = |v: &[Real; 3]| {
            format!(
                "[{}]",
                v.iter()
                    .map(|x| range::num(*x))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        let what = match &self.kind {
            DisturbanceKind::CameraBump {
                rotation_deg,
                translation_m,
                ..
            } => format!(
                "the true mount moves by rotation_deg {}, translation_m {}",
                v3(rotation_deg),
                v3(translation_m)
            ),
            DisturbanceKind::Zoom { focal_scale, .. } => {
                format!("the true focal lengths × {}", range::num(*focal_scale))
            }
            DisturbanceKind::TargetMove {
                translation_m,
                rotation_deg,
                over_secs,
                ..
            } => format!(
                "the target moves by translation_m {}, rotation_deg {}{}",
                v3(translation_m),
                v3(rotation_deg),
                over_secs.map_or(String::new(), |o| format!(" over {} s", range::num(o)))
            ),
            DisturbanceKind::Payload { mass_kg, .. } => {
                format!("a {} kg payload at the end effector", range::num(*mass_kg))
            }
            DisturbanceKind::Outliers {
                to_secs,
                rate,
                magnitude_px,
                ..
            } => format!(
                "until {} s, {} % of the measurements off by {} px",
                range::num(*to_secs),
                range::num(rate * 100.0),
                range::num(*magnitude_px)
            ),
            DisturbanceKind::Dropout {
                features, to_secs, ..
            } => format!(
                "features {features:?} not measured until {} s",
                range::num(*to_secs)
            ),
        };
        format!(
            "{} at {} s: {what}",
            self.kind_name(),
            range::num(self.start_secs())
        )
    }

    /// Checks what depends on the scene: feature indices exist; a payload needs a
    /// torque-controlled arm (an error naming the robot kind, not a silent no-op).
    pub fn check_scene(&self, robot: &dyn Robot, n_points: usize) -> Result<(), SceneError> {
        match &self.kind {
            DisturbanceKind::Payload { .. } if robot.dynamics().is_none() => {
                Err(self.origin.error(
                    "kind",
                    format!(
                        "a `payload` does not apply to robot.kind = \"{}\": it has no dynamics (payloads need a torque-controlled arm: planar2r, or dh with dynamic = true)",
                        robot.kind()
                    ),
                ))
            }
            DisturbanceKind::Dropout { features, .. } => {
                if features.is_empty() {
                    return Err(self
                        .origin
                        .error("features", "lists no feature".to_string()));
                }
                for (i, &f) in features.iter().enumerate() {
                    if f >= n_points {
                        let key = self.origin.key(&format!("features[{i}]"));
                        return Err(self.origin.error(
                            &format!("features[{i}]"),
                            format!(
                                "`{key}` = {f}: no such feature; the scene has {n_points} target points (0 to {})",
                                n_points.saturating_sub(1)
                            ),
                        ));
                    }
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// The kind and values of a raw table, or the fault with its key.
fn kind_from_raw(raw: &RawDisturbance) -> Result<DisturbanceKind, Fault> {
    let kind = raw.kind.as_str();
    if !KINDS.contains(&kind) {
        return Err((
            "kind".into(),
            format!(
                "unknown disturbance kind `{kind}`; known: {}",
                KINDS.join(", ")
            ),
        ));
    }
    let allowed = keys_of(kind);
    if let Some(extra) = raw.given().into_iter().find(|k| !allowed.contains(k)) {
        return Err((
            extra.into(),
            format!(
                "`{extra}` is not a key of a `{kind}` disturbance (its keys: kind, {})",
                allowed.join(", ")
            ),
        ));
    }
    let at = || -> Result<Real, Fault> { time("at_secs", need(kind, "at_secs", &raw.at_secs)?) };
    Ok(match kind {
        "camera_bump" => DisturbanceKind::CameraBump {
            at_secs: at()?,
            rotation_deg: triple("rotation_deg", raw.rotation_deg, MAX_ROTATION_DEG)?,
            translation_m: triple("translation_m", raw.translation_m, range::MAX_POSITION_M)?,
        },
        "zoom" => {
            let at_secs = at()?;
            let scale = need(kind, "focal_scale", &raw.focal_scale)?;
            range::within("focal_scale", scale, 1.0 / MAX_FOCAL_SCALE, MAX_FOCAL_SCALE)
                .map_err(|m| ("focal_scale".to_string(), m))?;
            DisturbanceKind::Zoom {
                at_secs,
                focal_scale: scale,
            }
        }
        "target_move" => DisturbanceKind::TargetMove {
            at_secs: at()?,
            translation_m: triple("translation_m", raw.translation_m, range::MAX_POSITION_M)?,
            rotation_deg: triple("rotation_deg", raw.rotation_deg, MAX_ROTATION_DEG)?,
            over_secs: raw
                .over_secs
                .map(|o| range::positive("over_secs", o, MAX_TIME_SECS))
                .transpose()
                .map_err(|m| ("over_secs".to_string(), m))?,
        },
        "payload" => DisturbanceKind::Payload {
            at_secs: at()?,
            mass_kg: range::positive(
                "mass_kg",
                need(kind, "mass_kg", &raw.mass_kg)?,
                range::MAX_MASS_KG,
            )
            .map_err(|m| ("mass_kg".to_string(), m))?,
        },
        "outliers" => {
            let (from_secs, to_secs) = window(kind, raw)?;
            let rate = range::within("rate", need(kind, "rate", &raw.rate)?, 0.0, 1.0)
                .map_err(|m| ("rate".to_string(), m))?;
            let magnitude_px = range::within(
                "magnitude_px",
                need(kind, "magnitude_px", &raw.magnitude_px)?,
                0.0,
                MAX_MAGNITUDE_PX,
            )
            .map_err(|m| ("magnitude_px".to_string(), m))?;
            DisturbanceKind::Outliers {
                from_secs,
                to_secs,
                rate,
                magnitude_px,
            }
        }
        _ => {
            let features = need(kind, "features", &raw.features)?;
            let (from_secs, to_secs) = window(kind, raw)?;
            DisturbanceKind::Dropout {
                features,
                from_secs,
                to_secs,
            }
        }
    })
}

/// Parses and checks the value of a flag (`--disturb`): the body of one inline TOML table,
/// e.g. `kind = "camera_bump", at_secs = 3, rotation_deg = [0, 0, 5]`. Errors name the flag
/// and the key. What depends on a scene is checked when it is added to one
/// ([`Scene::add_disturbances`]).
pub fn parse_flag(flag: &str, spec: &str) -> Result<Disturbance, SceneError> {
    #[derive(Deserialize)]
    struct Wrapper {
        disturb: RawDisturbance,
    }
    let origin = Origin::Flag {
        flag: flag.to_string(),
        spec: spec.to_string(),
    };
    let text = format!("disturb = {{ {spec} }}");
    let fail = |key: String, message: String| origin.error(&key, message);
    let de = toml::de::Deserializer::parse(&text)
        .map_err(|e| fail(String::new(), e.message().trim().to_string()))?;
    let wrapper: Wrapper = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let message = e.into_inner().message().trim().to_string();
        let key = path
            .strip_prefix("disturb")
            .map(|k| k.trim_start_matches('.').to_string())
            .unwrap_or_default();
        // A missing field is named by its own key (serde's path ends at its table).
        let key = match message
            .strip_prefix("missing field `")
            .and_then(|m| m.split('`').next())
        {
            Some(field) if key.is_empty() => field.to_string(),
            _ => key,
        };
        fail(key, message)
    })?;
    Disturbance::from_raw(&wrapper.disturb, origin.clone())
}

/// Checks that every disturbance of `scene` happens before the run's end, `end_secs` (the
/// scene's `task.duration_secs`, or `--duration`): a start at or after it, or a ramp or
/// window that ends after it, is an error naming its key.
pub fn check_run_end(scene: &Scene, end_secs: Real) -> Result<(), SceneError> {
    for d in &scene.disturbances {
        let start = d.start_secs();
        let start_key = match d.kind {
            DisturbanceKind::Outliers { .. } | DisturbanceKind::Dropout { .. } => "from_secs",
            _ => "at_secs",
        };
        let (end, end_key) = d.end_secs();
        let (bad, key, value) = if start >= end_secs {
            (true, start_key, start)
        } else if end > end_secs + 1e-9 {
            (true, end_key, end)
        } else {
            (false, "", 0.0)
        };
        if bad {
            let ramp = if key == "over_secs" {
                format!(" (the ramp ends at {} s)", range::num(value))
            } else {
                String::new()
            };
            let shown = if key == "over_secs" {
                end - start
            } else {
                value
            };
            return Err(d.origin.error(
                key,
                format!(
                    "`{}` = {}{ramp}: past the run's end at {} s (task.duration_secs, or --duration)",
                    d.origin.key(key),
                    range::num(shown),
                    range::num(end_secs)
                ),
            ));
        }
    }
    Ok(())
}

/// The plant's truth that disturbances change: the camera's intrinsics and mount, the
/// target points and the arm's dynamics (with any payload). It starts as the scene's and is
/// owned by the plant; no controller ever sees it.
#[derive(Debug, Clone)]
pub struct PlantTruth {
    /// True intrinsics.
    pub intrinsics: Intrinsics,
    /// True mount of the camera on the end effector.
    pub ee_from_camera: Iso3,
    /// True target points in the world, m.
    pub target_points_world: Vec<Vec3>,
    /// Total payload at the end effector, kg.
    pub payload_kg: Real,
    /// The true arm: the scene's, with the payload in its dynamics.
    pub robot: Arc<dyn Robot>,
}

impl PlantTruth {
    /// The truth at the start of a run: the scene's.
    pub fn of_scene(scene: &Scene) -> Self {
        Self {
            intrinsics: scene.camera.intrinsics,
            ee_from_camera: scene.camera.ee_from_camera,
            target_points_world: scene.target_points_world.clone(),
            payload_kg: 0.0,
            robot: scene.robot.clone(),
        }
    }
}

/// The stream of [`crate::seed::derive`] the outliers are drawn from (ASCII "OUTL"; no other
/// stream uses it): a run without outliers draws nothing from it, so its pixel-noise
/// sequence is that of an undisturbed run (common random numbers).
const OUTLIER_STREAM: u64 = 0x4F55_544C;

/// How long before its time a disturbance still counts as due, in control periods (so that
/// `at_secs = 3` acts at the step whose time is 3 s, whatever the rounding of k·dt).
const DUE_PERIODS: Real = 1e-6;

/// A run's disturbances, applied to the plant's truth as time goes on.
#[derive(Debug)]
pub struct Schedule {
    start: PlantTruth,
    /// In order of their start (stable), each with its outlier stream.
    disturbances: Vec<(Disturbance, Option<ChaCha8Rng>)>,
    /// How far each has acted at the last [`Schedule::advance`] (0 before, 1 after).
    fractions: Vec<Real>,
    /// Whether each has started by the last [`Schedule::advance`].
    begun: Vec<bool>,
    epsilon_secs: Real,
}

impl Schedule {
    /// The schedule of `scene`'s disturbances for a run seeded `seed`: each `outliers`
    /// disturbance draws from its own stream, derived from the seed and its index in the
    /// scene's list.
    pub fn new(scene: &Scene, seed: u64) -> Self {
        let mut disturbances: Vec<(Disturbance, Option<ChaCha8Rng>)> = scene
            .disturbances
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let rng = matches!(d.kind, DisturbanceKind::Outliers { .. }).then(|| {
                    ChaCha8Rng::seed_from_u64(crate::seed::derive(seed, OUTLIER_STREAM, i))
                });
                (d.clone(), rng)
            })
            .collect();
        disturbances.sort_by(|a, b| a.0.start_secs().total_cmp(&b.0.start_secs()));
        Self {
            start: PlantTruth::of_scene(scene),
            fractions: vec![0.0; disturbances.len()],
            begun: vec![false; disturbances.len()],
            disturbances,
            epsilon_secs: DUE_PERIODS * scene.task.dt_secs,
        }
    }

    /// True when there is nothing to apply.
    pub fn is_empty(&self) -> bool {
        self.disturbances.is_empty()
    }

    /// How far `d` has acted at `t_secs`: 0 before its start, 1 once done (a step at once,
    /// a ramp linearly); the windowed kinds 1 inside their window, 0 outside.
    fn fraction(&self, d: &Disturbance, t_secs: Real) -> Real {
        let t = t_secs + self.epsilon_secs;
        match &d.kind {
            DisturbanceKind::TargetMove {
                at_secs,
                over_secs: Some(over),
                ..
            } if t >= at_secs + over => 1.0,
            DisturbanceKind::TargetMove {
                at_secs,
                over_secs: Some(over),
                ..
            } => ((t_secs - at_secs) / over).clamp(0.0, 1.0),
            DisturbanceKind::Outliers {
                from_secs, to_secs, ..
            }
            | DisturbanceKind::Dropout {
                from_secs, to_secs, ..
            } => Real::from(u8::from(
                t >= *from_secs && t_secs - self.epsilon_secs <= *to_secs,
            )),
            _ => Real::from(u8::from(t >= d.start_secs())),
        }
    }

    /// Brings `truth` to time `t_secs` (call once per step, in time order, before sensing)
    /// and returns the disturbances that start at this step. The truth is rebuilt from the
    /// start only when a fraction changed, so an undisturbed step costs nothing.
    pub fn advance(&mut self, truth: &mut PlantTruth, t_secs: Real) -> Vec<&Disturbance> {
        let fractions: Vec<Real> = self
            .disturbances
            .iter()
            .map(|(d, _)| self.fraction(d, t_secs))
            .collect();
        let started: Vec<usize> = (0..fractions.len())
            .filter(|&i| {
                !self.begun[i] && self.disturbances[i].0.start_secs() <= t_secs + self.epsilon_secs
            })
            .collect();
        for &i in &started {
            self.begun[i] = true;
        }
        if fractions != self.fractions {
            self.rebuild(truth, &fractions);
            self.fractions = fractions;
        }
        started
            .into_iter()
            .map(|i| &self.disturbances[i].0)
            .collect()
    }

    /// The truth with each disturbance acted to its fraction, from the start.
    fn rebuild(&self, truth: &mut PlantTruth, fractions: &[Real]) {
        let start = &self.start;
        let mut ee_from_camera = start.ee_from_camera;
        let mut intrinsics = start.intrinsics;
        let mut points = start.target_points_world.clone();
        let mut payload_kg = 0.0;
        for ((d, _), &f) in self.disturbances.iter().zip(fractions) {
            if f == 0.0 {
                continue;
            }
            match &d.kind {
                DisturbanceKind::CameraBump {
                    rotation_deg,
                    translation_m,
                    ..
                } => ee_from_camera *= pose(translation_m, rotation_deg, 1.0),
                DisturbanceKind::Zoom { focal_scale, .. } => {
                    intrinsics.fx_px *= focal_scale;
                    intrinsics.fy_px *= focal_scale;
                }
                DisturbanceKind::TargetMove {
                    translation_m,
                    rotation_deg,
                    ..
                } => move_points(&mut points, translation_m, rotation_deg, f),
                DisturbanceKind::Payload { mass_kg, .. } => payload_kg += mass_kg,
                DisturbanceKind::Outliers { .. } | DisturbanceKind::Dropout { .. } => {}
            }
        }
        truth.ee_from_camera = ee_from_camera;
        truth.intrinsics = intrinsics;
        truth.target_points_world = points;
        if payload_kg != truth.payload_kg {
            truth.payload_kg = payload_kg;
            truth.robot = if payload_kg > 0.0 {
                start
                    .robot
                    .with_payload(payload_kg)
                    .unwrap_or_else(|| start.robot.clone())
            } else {
                start.robot.clone()
            };
        }
    }

    /// Corrupts the measurements of the step at `t_secs`: outliers (each measurement of
    /// the window draws its own chance and direction, visible or not, so the draws do not
    /// depend on the controller) and then dropouts.
    pub fn corrupt(&mut self, measured_px: &mut [Option<Vec2>], t_secs: Real) {
        let eps = self.epsilon_secs;
        for (d, rng) in &mut self.disturbances {
            match (&d.kind, rng) {
                (
                    DisturbanceKind::Outliers {
                        from_secs,
                        to_secs,
                        rate,
                        magnitude_px,
                    },
                    Some(rng),
                ) if t_secs + eps >= *from_secs && t_secs - eps <= *to_secs => {
                    for px in measured_px.iter_mut() {
                        let chance: Real = rng.random();
                        let angle = rng.random::<Real>() * std::f64::consts::TAU;
                        if let Some(px) = px.as_mut().filter(|_| chance < *rate) {
                            *px += Vec2::new(angle.cos(), angle.sin()) * *magnitude_px;
                        }
                    }
                }
                _ => {}
            }
        }
        for (d, _) in &self.disturbances {
            if let DisturbanceKind::Dropout {
                features,
                from_secs,
                to_secs,
            } = &d.kind
            {
                if t_secs + eps >= *from_secs && t_secs - eps <= *to_secs {
                    for &f in features {
                        if let Some(px) = measured_px.get_mut(f) {
                            *px = None;
                        }
                    }
                }
            }
        }
    }
}

/// A rigid transform from a translation (m) and roll-pitch-yaw (degrees), its rotation
/// scaled to `fraction` of its angle and its translation to `fraction` of its length.
fn pose(translation_m: &[Real; 3], rotation_deg: &[Real; 3], fraction: Real) -> Iso3 {
    let rotation = rot_from_rpy(rotation_deg.map(Real::to_radians));
    let rotation = Rot3::from_scaled_axis(rotation.scaled_axis() * fraction);
    Iso3::from_parts((Vec3::from(*translation_m) * fraction).into(), rotation)
}

/// Moves `points` rigidly by `fraction` of a target move: rotated about their centroid, then
/// translated.
fn move_points(
    points: &mut [Vec3],
    translation_m: &[Real; 3],
    rotation_deg: &[Real; 3],
    fraction: Real,
) {
    if points.is_empty() {
        return;
    }
    let centroid = points.iter().sum::<Vec3>() / points.len() as Real;
    let motion = pose(translation_m, rotation_deg, fraction);
    for p in points.iter_mut() {
        *p = centroid + motion.rotation * (*p - centroid) + motion.translation.vector;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(text: &str) -> Result<Disturbance, SceneError> {
        parse_flag("--disturb", text)
    }

    #[test]
    fn each_kind_parses_and_keys_of_other_kinds_are_refused() {
        let d = raw(r#"kind = "camera_bump", at_secs = 3, rotation_deg = [0, 0, 5]"#).unwrap();
        assert_eq!(d.kind_name(), "camera_bump");
        assert_eq!(d.start_secs(), 3.0);
        let e = raw(r#"kind = "camera_bump", at_secs = 3, focal_scale = 2"#).unwrap_err();
        assert!(e.to_string().contains("`focal_scale`"), "{e}");
        let e = raw(r#"kind = "wobble", at_secs = 3"#).unwrap_err();
        assert!(e.to_string().contains("known: camera_bump, zoom"), "{e}");
        let e = raw(r#"kind = "zoom", at_secs = 3, focal_scale = 0"#).unwrap_err();
        assert!(e.to_string().contains("`focal_scale` = 0"), "{e}");
        let e =
            raw(r#"kind = "outliers", from_secs = 1, to_secs = 2, rate = 1.5, magnitude_px = 3"#)
                .unwrap_err();
        assert!(e.to_string().contains("`rate` = 1.5"), "{e}");
        let e = raw(r#"kind = "dropout", features = [0], from_secs = 2, to_secs = 1"#).unwrap_err();
        assert!(e.to_string().contains("`from_secs` = 2"), "{e}");
        let e = raw(r#"kind = "payload", at_secs = -1, mass_kg = 1"#).unwrap_err();
        assert!(e.to_string().contains("`at_secs` = -1"), "{e}");
        let e = raw(r#"kind = "payload", at_secs = 1"#).unwrap_err();
        assert!(e.to_string().contains("needs `mass_kg`"), "{e}");
        let e = raw(r#"kind = "payload", at_secs = 1, mass = 2"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `mass`"), "{e}");
        let e = raw(r#"kind = "payload", at_secs = "x", mass_kg = 2"#).unwrap_err();
        assert!(e.to_string().contains("`at_secs`"), "{e}");
    }

    #[test]
    fn a_disturbance_built_in_code_is_checked_like_a_table() {
        let bump = DisturbanceKind::CameraBump {
            at_secs: 3.0,
            rotation_deg: [0.0, 0.0, 10.0],
            translation_m: [0.0; 3],
        };
        let d = Disturbance::from_kind(bump.clone()).unwrap();
        assert_eq!(d.kind, bump);
        let e = Disturbance::from_kind(DisturbanceKind::Zoom {
            at_secs: 1.0,
            focal_scale: -2.0,
        })
        .unwrap_err();
        assert!(e.to_string().contains("`focal_scale` = -2"), "{e}");
    }

    #[test]
    fn a_ramp_moves_linearly_and_a_bump_composes_on_the_mount() {
        let mut points = vec![Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
        move_points(&mut points, &[0.0, 2.0, 0.0], &[0.0, 0.0, 90.0], 0.5);
        // Half of 90° about z through the centroid (0, 0, 0), then half of 2 m along y.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (points[0] - Vec3::new(s, s + 1.0, 0.0)).norm() < 1e-12,
            "{points:?}"
        );
        assert!((points[1] - Vec3::new(-s, -s + 1.0, 0.0)).norm() < 1e-12);
        let bump = pose(&[0.0, 0.0, 0.1], &[0.0, 0.0, 90.0], 1.0);
        let moved = bump.transform_point(&nalgebra::Point3::new(1.0, 0.0, 0.0));
        assert!((moved.coords - Vec3::new(0.0, 1.0, 0.1)).norm() < 1e-12);
    }
}
