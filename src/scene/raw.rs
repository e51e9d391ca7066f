//! Raw serde mirror of a scene file. Private to `scene`: every field is optional or defaulted
//! here, and `validate` turns it into a checked [`crate::scene::Scene`].

use serde::Deserialize;
use std::collections::BTreeMap;

/// A pose given as translation (metres) and roll-pitch-yaw (radians, `Rz·Ry·Rx`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawPose {
    pub xyz_m: [f64; 3],
    pub rpy_rad: [f64; 3],
    /// Alternative to `rpy_rad`, degrees.
    pub rpy_deg: Option<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScene {
    pub name: Option<String>,
    #[serde(default)]
    pub description: String,
    pub default_controller: Option<String>,
    pub robot: RawRobot,
    pub camera: RawCamera,
    #[serde(default)]
    pub belief: RawBelief,
    pub target: RawTarget,
    #[serde(default)]
    pub obstacles: Vec<RawObstacle>,
    pub task: RawTask,
    /// Named controller presets: name → table with `kind` and the controller's settings.
    #[serde(default)]
    pub controllers: BTreeMap<String, toml::Table>,
    /// Scripted disturbances, `[[disturbances]]`.
    #[serde(default)]
    pub disturbances: Vec<super::disturbance::RawDisturbance>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawRobot {
    pub kind: crate::robot::RobotKind,
    #[serde(default)]
    pub base: RawPose,
    pub link_radius_m: Option<f64>,
    /// Gain of the joint-velocity servo on torque-controlled arms, 1/s.
    pub velocity_servo_gain_per_s: Option<f64>,
    pub planar2r: Option<crate::robot::Planar2RParams>,
    pub convention: Option<crate::robot::DhConvention>,
    pub dynamic: Option<bool>,
    pub gravity_m_s2: Option<[f64; 3]>,
    #[serde(default)]
    pub flange_from_ee: RawPose,
    #[serde(default)]
    pub links: Vec<crate::robot::DhLink>,
    #[serde(default)]
    pub limits: RawLimits,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawLimits {
    pub q_min_rad: Option<Vec<f64>>,
    pub q_max_rad: Option<Vec<f64>>,
    pub qd_max_rad_s: Option<Vec<f64>>,
    pub tau_max_nm: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCamera {
    pub width_px: u32,
    pub height_px: u32,
    pub intrinsics: crate::camera::Intrinsics,
    #[serde(default)]
    pub mount: RawPose,
    pub near_m: Option<f64>,
    pub far_m: Option<f64>,
    #[serde(default)]
    pub noise: RawNoise,
    #[serde(default)]
    pub model: crate::vision::CameraModel,
    #[serde(default)]
    pub render: crate::vision::render::RenderSettings,
    #[serde(default)]
    pub detector: crate::vision::detect::DetectorSettings,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawNoise {
    pub kind: Option<String>,
    pub sigma_px: Option<f64>,
    pub bound_px: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawBelief {
    pub intrinsics: Option<crate::camera::Intrinsics>,
    pub mount: Option<RawPose>,
    pub depth_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTarget {
    pub points_m: Vec<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawObstacle {
    pub name: String,
    pub shape: String,
    pub radius_m: Option<f64>,
    pub half_extents_m: Option<[f64; 3]>,
    pub half_height_m: Option<f64>,
    #[serde(default)]
    pub pose: RawPose,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTask {
    pub q_init: Option<Vec<f64>>,
    pub camera_init: Option<RawPose>,
    pub desired_px: Option<Vec<[f64; 2]>>,
    pub q_desired: Option<Vec<f64>>,
    pub camera_desired: Option<RawPose>,
    pub duration_secs: Option<f64>,
    pub dt_secs: Option<f64>,
    pub substeps: Option<u32>,
    pub tolerance_px: Option<f64>,
    pub seed: Option<u64>,
}
