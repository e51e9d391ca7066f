//! Raw scene → validated [`Scene`]: builds the robot and camera, checks dimensions, physics
//! and geometry, and projects the desired configuration when pixels are not given.

use super::raw::{RawLimits, RawNoise, RawObstacle, RawPose, RawScene};
use super::{Belief, CameraSetup, Scene, SceneError, Task};
use crate::camera::{Frustum, Obstacle, ObstacleShape, PixelNoise, Sensor};
use crate::math::{iso_from_xyz_rpy, DVec, Iso3, Real, Vec2, Vec3};
use crate::robot::{DhConvention, DhRobot, FreeCamera, JointLimits, Planar2R, Robot};
use std::sync::Arc;

/// Default joint-velocity servo gain on torque-controlled arms, 1/s.
pub const DEFAULT_VELOCITY_SERVO_GAIN_PER_S: Real = 50.0;

struct Ctx<'a> {
    path: &'a str,
}

impl Ctx<'_> {
    fn err(&self, key: &str, message: impl Into<String>) -> SceneError {
        SceneError::Invalid {
            path: self.path.to_string(),
            key: key.to_string(),
            message: message.into(),
        }
    }

    fn positive(&self, key: &str, value: Real) -> Result<Real, SceneError> {
        if value.is_finite() && value > 0.0 {
            Ok(value)
        } else {
            Err(self.err(key, format!("must be a finite number > 0, got {value}")))
        }
    }

    fn finite_all(&self, key: &str, values: &[Real]) -> Result<(), SceneError> {
        match values.iter().find(|v| !v.is_finite()) {
            Some(v) => Err(self.err(key, format!("must be finite, got {v}"))),
            None => Ok(()),
        }
    }

    fn pose(&self, key: &str, pose: &RawPose) -> Result<Iso3, SceneError> {
        self.finite_all(&format!("{key}.xyz_m"), &pose.xyz_m)?;
        let rpy = match pose.rpy_deg {
            Some(deg) => {
                if pose.rpy_rad != [0.0; 3] {
                    return Err(self.err(key, "give either rpy_rad or rpy_deg, not both"));
                }
                deg.map(Real::to_radians)
            }
            None => pose.rpy_rad,
        };
        self.finite_all(&format!("{key}.rpy"), &rpy)?;
        Ok(iso_from_xyz_rpy(pose.xyz_m, rpy))
    }
}

pub(super) fn validate(raw: RawScene, path: &str, default_name: &str) -> Result<Scene, SceneError> {
    let cx = Ctx { path };

    // Robot.
    let r = &raw.robot;
    let world_from_base = cx.pose("robot.base", &r.base)?;
    let (robot, dof): (Arc<dyn Robot>, usize) = match r.kind.as_str() {
        "planar2r" => {
            let mut params = r.planar2r.clone().unwrap_or_default();
            if let Some(radius) = r.link_radius_m {
                params.link_radius_m = radius;
            }
            params.validate().map_err(|m| cx.err("robot.planar2r", m))?;
            let limits = limits(&cx, &r.limits, 2)?;
            (Arc::new(Planar2R::new(params, limits, world_from_base)), 2)
        }
        "dh" => {
            let n = r.links.len();
            if n == 0 {
                return Err(cx.err(
                    "robot.links",
                    "a `dh` robot needs at least one [[robot.links]]",
                ));
            }
            let limits = limits(&cx, &r.limits, n)?;
            let gravity = Vec3::from(r.gravity_m_s2.unwrap_or([0.0, 0.0, -9.81]));
            let dh = DhRobot::new(
                r.convention.unwrap_or(DhConvention::Standard),
                r.links.clone(),
                world_from_base,
                cx.pose("robot.flange_from_ee", &r.flange_from_ee)?,
                gravity,
                r.dynamic.unwrap_or(false),
                r.link_radius_m.unwrap_or(0.03),
                limits,
            )
            .map_err(|m| cx.err("robot.links", m))?;
            (Arc::new(dh), n)
        }
        "free_camera" => (Arc::new(FreeCamera::new(limits(&cx, &r.limits, 6)?)), 6),
        other => {
            return Err(cx.err(
                "robot.kind",
                format!("unknown robot kind `{other}`; valid: planar2r, dh, free_camera"),
            ))
        }
    };
    let velocity_servo_gain_per_s = cx.positive(
        "robot.velocity_servo_gain_per_s",
        r.velocity_servo_gain_per_s
            .unwrap_or(DEFAULT_VELOCITY_SERVO_GAIN_PER_S),
    )?;

    // Camera.
    let c = &raw.camera;
    c.intrinsics
        .validate()
        .map_err(|m| cx.err("camera.intrinsics", m))?;
    if c.width_px == 0 || c.height_px == 0 {
        return Err(cx.err("camera.width_px", "image size must be at least 1×1 px"));
    }
    let near_m = cx.positive("camera.near_m", c.near_m.unwrap_or(0.01))?;
    let far_m = cx.positive("camera.far_m", c.far_m.unwrap_or(20.0))?;
    if far_m <= near_m {
        return Err(cx.err("camera.far_m", format!("must exceed near_m = {near_m}")));
    }
    let sensor = Sensor {
        width_px: c.width_px,
        height_px: c.height_px,
        near_m,
        far_m,
    };
    let ee_from_camera = cx.pose("camera.mount", &c.mount)?;
    let noise = noise(&cx, &c.noise)?;
    let camera = CameraSetup {
        intrinsics: c.intrinsics,
        sensor,
        ee_from_camera,
        noise,
    };

    // Belief (defaults: the true camera, i.e. a calibrated setup, and 1 m depth).
    let b = &raw.belief;
    let belief_intrinsics = b.intrinsics.unwrap_or(c.intrinsics);
    belief_intrinsics
        .validate()
        .map_err(|m| cx.err("belief.intrinsics", m))?;
    let belief = Belief {
        intrinsics: belief_intrinsics,
        ee_from_camera: match &b.mount {
            Some(p) => cx.pose("belief.mount", p)?,
            None => ee_from_camera,
        },
        depth_m: cx.positive("belief.depth_m", b.depth_m.unwrap_or(1.0))?,
    };

    // Target and obstacles.
    if raw.target.points_m.is_empty() {
        return Err(cx.err("target.points_m", "needs at least one point"));
    }
    let mut target_points_world = Vec::new();
    for (i, p) in raw.target.points_m.iter().enumerate() {
        cx.finite_all(&format!("target.points_m[{i}]"), p)?;
        target_points_world.push(Vec3::from(*p));
    }
    let obstacles = raw
        .obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| obstacle(&cx, i, o))
        .collect::<Result<Vec<_>, _>>()?;

    // Task.
    let t = &raw.task;
    let dt_secs = cx.positive("task.dt_secs", t.dt_secs.unwrap_or(0.01))?;
    let duration_secs = cx.positive("task.duration_secs", t.duration_secs.unwrap_or(10.0))?;
    if duration_secs < dt_secs {
        return Err(cx.err("task.duration_secs", "must be at least one control period"));
    }
    let substeps = t.substeps.unwrap_or(10);
    if substeps == 0 {
        return Err(cx.err("task.substeps", "must be at least 1"));
    }
    let tolerance_px = cx.positive("task.tolerance_px", t.tolerance_px.unwrap_or(1.0))?;
    let is_free = robot.kind() == "free_camera";
    let q_init = config(
        &cx,
        "task",
        t.q_init.as_ref(),
        t.camera_init.as_ref(),
        dof,
        is_free,
    )?
    .ok_or_else(|| {
        cx.err(
            "task.q_init",
            if is_free {
                "give task.camera_init"
            } else {
                "give task.q_init"
            },
        )
    })?;

    // Every target point must be in front of the camera at the start.
    let world_from_camera_init = robot.fk(&q_init) * ee_from_camera;
    for (i, p) in target_points_world.iter().enumerate() {
        let p_cam = world_from_camera_init.inverse_transform_point(&(*p).into());
        if p_cam.z <= 0.0 {
            return Err(cx.err(
                &format!("target.points_m[{i}]"),
                format!(
                    "point is behind the camera at the start (depth {:.3} m); check task.q_init, camera.mount and the target",
                    p_cam.z
                ),
            ));
        }
    }

    let desired_px = match (&t.desired_px, config(&cx, "task", t.q_desired.as_ref(), t.camera_desired.as_ref(), dof, is_free)?) {
        (Some(_), Some(_)) => {
            return Err(cx.err("task.desired_px", "give desired pixels or a desired configuration, not both"))
        }
        (Some(px), None) => {
            if px.len() != target_points_world.len() {
                return Err(cx.err(
                    "task.desired_px",
                    format!("has {} pixels but the target has {} points", px.len(), target_points_world.len()),
                ));
            }
            for (i, p) in px.iter().enumerate() {
                cx.finite_all(&format!("task.desired_px[{i}]"), p)?;
            }
            px.iter().map(|p| Vec2::new(p[0], p[1])).collect()
        }
        (None, Some(q_desired)) => {
            let world_from_camera = robot.fk(&q_desired) * ee_from_camera;
            let mut px = Vec::new();
            for (i, p) in target_points_world.iter().enumerate() {
                let p_cam = world_from_camera.inverse_transform_point(&(*p).into()).coords;
                px.push(c.intrinsics.project(&p_cam).ok_or_else(|| {
                    cx.err(&format!("target.points_m[{i}]"), "point is behind the camera at the desired configuration")
                })?);
            }
            px
        }
        (None, None) => {
            return Err(cx.err("task.desired_px", "give task.desired_px or a desired configuration (task.q_desired / task.camera_desired)"))
        }
    };

    // The frustum is built here once so a degenerate camera fails before a run.
    Frustum::try_new(&camera.intrinsics, &camera.sensor)
        .map_err(|e| cx.err("camera", e.to_string()))?;

    let name = raw.name.clone().unwrap_or_else(|| default_name.to_string());
    let default_controller = raw
        .default_controller
        .clone()
        .unwrap_or_else(|| "ibvs".to_string());
    for (preset, table) in &raw.controllers {
        match table.get("kind") {
            Some(toml::Value::String(_)) => {}
            _ => {
                return Err(cx.err(
                    &format!("controllers.{preset}.kind"),
                    "every controller preset needs `kind = \"<controller>\"`",
                ))
            }
        }
    }
    Ok(Scene {
        name,
        description: raw.description.clone(),
        source: path.to_string(),
        robot,
        velocity_servo_gain_per_s,
        camera,
        belief,
        target_points_world,
        obstacles,
        task: Task {
            q_init,
            desired_px,
            duration_secs,
            dt_secs,
            substeps,
            tolerance_px,
            seed: t.seed.unwrap_or(1),
        },
        default_controller,
        controller_presets: raw.controllers,
    })
}

/// A configuration given as joint values or, for the free camera, as a camera pose.
fn config(
    cx: &Ctx,
    section: &str,
    q: Option<&Vec<Real>>,
    camera_pose: Option<&RawPose>,
    dof: usize,
    is_free: bool,
) -> Result<Option<DVec>, SceneError> {
    match (q, camera_pose) {
        (Some(_), Some(_)) => Err(cx.err(section, "give joint values or a camera pose, not both")),
        (Some(q), None) => {
            let key = format!("{section}.q");
            if q.len() != dof {
                return Err(cx.err(
                    &key,
                    format!("has {} values but the robot has {dof} joints", q.len()),
                ));
            }
            cx.finite_all(&key, q)?;
            Ok(Some(DVec::from_column_slice(q)))
        }
        (None, Some(pose)) => {
            if !is_free {
                return Err(cx.err(section, "a camera pose is only valid for robot.kind = \"free_camera\"; give joint values"));
            }
            let iso = cx.pose(&format!("{section}.camera"), pose)?;
            Ok(Some(FreeCamera::q_from_pose(&iso)))
        }
        (None, None) => Ok(None),
    }
}

fn limits(cx: &Ctx, raw: &RawLimits, n: usize) -> Result<JointLimits, SceneError> {
    let mut l = JointLimits::unlimited(n);
    let fields: [(&str, &Option<Vec<Real>>, &mut DVec); 4] = [
        ("robot.limits.q_min_rad", &raw.q_min_rad, &mut l.q_min_rad),
        ("robot.limits.q_max_rad", &raw.q_max_rad, &mut l.q_max_rad),
        (
            "robot.limits.qd_max_rad_s",
            &raw.qd_max_rad_s,
            &mut l.qd_max_rad_s,
        ),
        (
            "robot.limits.tau_max_nm",
            &raw.tau_max_nm,
            &mut l.tau_max_nm,
        ),
    ];
    for (key, given, slot) in fields {
        if let Some(v) = given {
            if v.len() != n {
                return Err(cx.err(
                    key,
                    format!("has {} values but the robot has {n} joints", v.len()),
                ));
            }
            if v.iter().any(|x| x.is_nan()) {
                return Err(cx.err(key, "must not be NaN"));
            }
            *slot = DVec::from_column_slice(v);
        }
    }
    for i in 0..n {
        if l.q_min_rad[i] >= l.q_max_rad[i] {
            return Err(cx.err(
                "robot.limits.q_min_rad",
                format!("joint {i}: q_min must be below q_max"),
            ));
        }
        if l.qd_max_rad_s[i] <= 0.0 || l.tau_max_nm[i] <= 0.0 {
            return Err(cx.err(
                "robot.limits",
                format!("joint {i}: velocity and torque limits must be > 0"),
            ));
        }
    }
    Ok(l)
}

fn noise(cx: &Ctx, raw: &RawNoise) -> Result<PixelNoise, SceneError> {
    let n = match raw.kind.as_deref().unwrap_or("none") {
        "none" => PixelNoise::None,
        "gaussian" => PixelNoise::Gaussian {
            sigma_px: raw
                .sigma_px
                .ok_or_else(|| cx.err("camera.noise.sigma_px", "gaussian noise needs sigma_px"))?,
        },
        "uniform" => PixelNoise::Uniform {
            bound_px: raw
                .bound_px
                .ok_or_else(|| cx.err("camera.noise.bound_px", "uniform noise needs bound_px"))?,
        },
        other => {
            return Err(cx.err(
                "camera.noise.kind",
                format!("unknown noise kind `{other}`; valid: none, gaussian, uniform"),
            ))
        }
    };
    n.validate().map_err(|m| cx.err("camera.noise", m))?;
    Ok(n)
}

fn obstacle(cx: &Ctx, i: usize, o: &RawObstacle) -> Result<Obstacle, SceneError> {
    let key = format!("obstacles[{i}]");
    let need = |field: &str, v: Option<Real>| -> Result<Real, SceneError> {
        let v = v.ok_or_else(|| {
            cx.err(
                &format!("{key}.{field}"),
                format!("a {} needs {field}", o.shape),
            )
        })?;
        cx.positive(&format!("{key}.{field}"), v)
    };
    let shape = match o.shape.as_str() {
        "ball" => ObstacleShape::Ball {
            radius_m: need("radius_m", o.radius_m)?,
        },
        "capsule" => ObstacleShape::Capsule {
            half_height_m: need("half_height_m", o.half_height_m)?,
            radius_m: need("radius_m", o.radius_m)?,
        },
        "cuboid" => {
            let h = o.half_extents_m.ok_or_else(|| {
                cx.err(
                    &format!("{key}.half_extents_m"),
                    "a cuboid needs half_extents_m",
                )
            })?;
            for v in h {
                cx.positive(&format!("{key}.half_extents_m"), v)?;
            }
            ObstacleShape::Cuboid {
                half_extents_m: Vec3::from(h),
            }
        }
        other => {
            return Err(cx.err(
                &format!("{key}.shape"),
                format!("unknown obstacle shape `{other}`; valid: ball, capsule, cuboid"),
            ))
        }
    };
    Ok(Obstacle {
        name: o.name.clone(),
        shape,
        world_from_obstacle: cx.pose(&format!("{key}.pose"), &o.pose)?,
    })
}
