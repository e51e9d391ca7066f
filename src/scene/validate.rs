//! Raw scene → validated [`Scene`]: builds the robot and camera, checks dimensions, physics
//! and geometry, and projects the desired configuration when pixels are not given.

use super::raw::{
    RawBelief, RawCamera, RawLimits, RawNoise, RawObstacle, RawPose, RawRobot, RawScene, RawTask,
};
use super::{Belief, CameraSetup, Scene, SceneError, Task};
use crate::camera::{Frustum, Intrinsics, Obstacle, ObstacleShape, PixelNoise, Sensor};
use crate::math::{iso_from_xyz_rpy, DVec, Iso3, Real, Vec2, Vec3};
use crate::robot::{
    DhConvention, DhLink, DhRobot, FreeCamera, JointLimits, Planar2R, Planar2RParams, Robot,
    RobotKind,
};
use crate::settings::range;
use crate::vision::{CameraModel, RenderedCamera};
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
            line: None,
            column: None,
            key: key.to_string(),
            message: message.into(),
        }
    }

    /// A range check's message ("`key` = v: must be ...") as an error on `key`.
    fn range<T>(&self, key: &str, check: Result<T, String>) -> Result<T, SceneError> {
        check.map_err(|m| self.err(key, m))
    }

    fn within(&self, key: &str, value: Real, lo: Real, hi: Real) -> Result<Real, SceneError> {
        self.range(key, range::within(key, value, lo, hi))
    }

    fn positive(&self, key: &str, value: Real, hi: Real) -> Result<Real, SceneError> {
        self.range(key, range::positive(key, value, hi))
    }

    fn all_within(&self, key: &str, values: &[Real], lo: Real, hi: Real) -> Result<(), SceneError> {
        for (i, &v) in values.iter().enumerate() {
            self.within(&format!("{key}[{i}]"), v, lo, hi)?;
        }
        Ok(())
    }

    fn pose(&self, key: &str, pose: &RawPose) -> Result<Iso3, SceneError> {
        self.all_within(
            &format!("{key}.xyz_m"),
            &pose.xyz_m,
            -range::MAX_POSITION_M,
            range::MAX_POSITION_M,
        )?;
        let rpy = match pose.rpy_deg {
            Some(deg) => {
                if pose.rpy_rad != [0.0; 3] {
                    return Err(self.err(
                        &format!("{key}.rpy_deg"),
                        "give either rpy_rad or rpy_deg, not both",
                    ));
                }
                let max_deg = range::MAX_ANGLE_RAD.to_degrees();
                self.all_within(&format!("{key}.rpy_deg"), &deg, -max_deg, max_deg)?;
                deg.map(Real::to_radians)
            }
            None => {
                self.all_within(
                    &format!("{key}.rpy_rad"),
                    &pose.rpy_rad,
                    -range::MAX_ANGLE_RAD,
                    range::MAX_ANGLE_RAD,
                )?;
                pose.rpy_rad
            }
        };
        Ok(iso_from_xyz_rpy(pose.xyz_m, rpy))
    }

    fn intrinsics(
        &self,
        key: &str,
        k: &Intrinsics,
        width_px: u32,
        height_px: u32,
    ) -> Result<(), SceneError> {
        for (name, f) in [("fx_px", k.fx_px), ("fy_px", k.fy_px)] {
            self.within(
                &format!("{key}.{name}"),
                f,
                range::MIN_FOCAL_PX,
                range::MAX_FOCAL_PX,
            )?;
        }
        let margin = range::PRINCIPAL_POINT_IMAGES;
        for (name, c, size) in [("cx_px", k.cx_px, width_px), ("cy_px", k.cy_px, height_px)] {
            let size = Real::from(size);
            self.within(
                &format!("{key}.{name}"),
                c,
                -margin * size,
                (1.0 + margin) * size,
            )?;
        }
        k.validate().map_err(|m| self.err(key, m))
    }
}

pub(super) fn validate(raw: RawScene, path: &str, default_name: &str) -> Result<Scene, SceneError> {
    let cx = Ctx { path };
    let c = &raw.camera;
    let t = &raw.task;
    // Timing first: the servo gain's stability depends on the integration step.
    let timing = timing(&cx, t)?;
    let (robot, dof) = robot(&cx, &raw.robot)?;
    let robot_keys = robot_keys(raw.robot.kind);
    let velocity_servo_gain_per_s = velocity_servo_gain(&cx, &raw.robot, robot.as_ref(), &timing)?;
    let camera = camera(&cx, c)?;
    let belief = belief(&cx, &raw.belief, c, camera.ee_from_camera)?;
    let target_points_world = target_points(&cx, &raw.target.points_m)?;
    let obstacles = obstacles(&cx, &raw.obstacles)?;

    // Task.
    let (w, h) = (Real::from(c.width_px), Real::from(c.height_px));
    let tolerance_px = cx.positive(
        "task.tolerance_px",
        t.tolerance_px.unwrap_or(1.0),
        (w * w + h * h).sqrt(),
    )?;
    let arm = Arm {
        robot: robot.as_ref(),
        dof,
        keys: robot_keys,
        ee_from_camera: camera.ee_from_camera,
    };
    let (q_init_key, q_init) = initial_config(&cx, t, &arm)?;
    in_front_at_start(&cx, &target_points_world, &q_init_key, &q_init, &arm)?;
    let desired_px = desired_px(&cx, t, c, &target_points_world, &arm)?;

    // The frustum is built here once so a degenerate camera fails before a run.
    Frustum::try_new(&camera.intrinsics, &camera.sensor)
        .map_err(|e| cx.err("camera", e.to_string()))?;

    let name = raw.name.clone().unwrap_or_else(|| default_name.to_string());
    let default_controller = raw
        .default_controller
        .clone()
        .unwrap_or_else(|| "ibvs".to_string());
    controller_kinds(&cx, &raw.controllers)?;
    let disturbances = disturbances(
        path,
        &raw.disturbances,
        robot.as_ref(),
        target_points_world.len(),
    )?;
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
            duration_secs: timing.duration_secs,
            dt_secs: timing.dt_secs,
            substeps: timing.substeps,
            tolerance_px,
            seed: t.seed.unwrap_or(1),
        },
        default_controller,
        controller_presets: raw.controllers,
        disturbances,
    })
}

/// The `[[disturbances]]`: each table's values, then what depends on the scene (the run's
/// end is checked when a run starts, [`Scene::check_disturbances_end`]).
fn disturbances(
    path: &str,
    raw: &[super::disturbance::RawDisturbance],
    robot: &dyn Robot,
    n_points: usize,
) -> Result<Vec<super::Disturbance>, SceneError> {
    raw.iter()
        .enumerate()
        .map(|(index, r)| {
            let origin = super::disturbance::Origin::Scene {
                path: path.to_string(),
                index,
                locations: Vec::new(),
            };
            let d = super::Disturbance::from_raw(r, origin)?;
            d.check_scene(robot, n_points)?;
            Ok(d)
        })
        .collect()
}

/// The task's timing: control period, integration substeps and duration.
struct Timing {
    dt_secs: Real,
    substeps: u32,
    duration_secs: Real,
}

/// Checks `task.dt_secs`, `task.substeps` and `task.duration_secs` (at least one period).
fn timing(cx: &Ctx, t: &RawTask) -> Result<Timing, SceneError> {
    let dt_secs = cx.within(
        "task.dt_secs",
        t.dt_secs.unwrap_or(0.01),
        range::MIN_DT_SECS,
        range::MAX_DT_SECS,
    )?;
    let substeps = cx.range(
        "task.substeps",
        range::count(
            "task.substeps",
            t.substeps.unwrap_or(10),
            1,
            range::MAX_SUBSTEPS,
        ),
    )?;
    let max_duration = range::MAX_STEPS as Real * dt_secs;
    let duration_secs = cx.positive(
        "task.duration_secs",
        t.duration_secs.unwrap_or(10.0),
        max_duration,
    )?;
    if duration_secs < dt_secs {
        return Err(cx.err(
            "task.duration_secs",
            format!(
                "`task.duration_secs` = {}: must be at least one control period (task.dt_secs = {})",
                range::num(duration_secs),
                range::num(dt_secs)
            ),
        ));
    }
    Ok(Timing {
        dt_secs,
        substeps,
        duration_secs,
    })
}

/// Builds the robot from `[robot]` (base pose, link radius, then its kind's own table) and
/// returns it with its number of joints.
fn robot(cx: &Ctx, r: &RawRobot) -> Result<(Arc<dyn Robot>, usize), SceneError> {
    let world_from_base = cx.pose("robot.base", &r.base)?;
    if let Some(radius) = r.link_radius_m {
        cx.within("robot.link_radius_m", radius, 0.0, range::MAX_LINK_RADIUS_M)?;
    }
    Ok(match r.kind {
        RobotKind::Planar2r => (planar2r(cx, r, world_from_base)?, 2),
        RobotKind::Dh => (dh_robot(cx, r, world_from_base)?, r.links.len()),
        RobotKind::FreeCamera => (
            Arc::new(FreeCamera::new(limits(
                cx,
                &r.limits,
                6,
                range::MAX_POSITION_M,
            )?)),
            6,
        ),
    })
}

/// The planar 2R arm: `robot.planar2r` (with `robot.link_radius_m` over it) and its limits.
fn planar2r(cx: &Ctx, r: &RawRobot, world_from_base: Iso3) -> Result<Arc<dyn Robot>, SceneError> {
    let mut params = r.planar2r.clone().unwrap_or_default();
    if let Some(radius) = r.link_radius_m {
        params.link_radius_m = radius;
    }
    planar2r_params(cx, &params)?;
    params.validate().map_err(|m| cx.err("robot.planar2r", m))?;
    let limits = limits(cx, &r.limits, 2, range::MAX_JOINT_RAD)?;
    Ok(Arc::new(Planar2R::new(params, limits, world_from_base)))
}

/// The Denavit–Hartenberg arm: `[[robot.links]]`, limits, gravity and flange-to-EE pose.
fn dh_robot(cx: &Ctx, r: &RawRobot, world_from_base: Iso3) -> Result<Arc<dyn Robot>, SceneError> {
    let n = r.links.len();
    if n == 0 {
        return Err(cx.err(
            "robot.links",
            "a `dh` robot needs at least one [[robot.links]]",
        ));
    }
    cx.range(
        "robot.links",
        range::count("robot.links (number of links)", n, 1, range::MAX_LINKS),
    )?;
    for (i, link) in r.links.iter().enumerate() {
        dh_link(cx, i, link)?;
    }
    let limits = limits(cx, &r.limits, n, range::MAX_JOINT_RAD)?;
    let gravity = r.gravity_m_s2.unwrap_or([0.0, 0.0, -9.81]);
    cx.all_within(
        "robot.gravity_m_s2",
        &gravity,
        -range::MAX_GRAVITY_M_S2,
        range::MAX_GRAVITY_M_S2,
    )?;
    let dh = DhRobot::new(
        r.convention.unwrap_or(DhConvention::Standard),
        r.links.clone(),
        world_from_base,
        cx.pose("robot.flange_from_ee", &r.flange_from_ee)?,
        Vec3::from(gravity),
        r.dynamic.unwrap_or(false),
        r.link_radius_m.unwrap_or(0.03),
        limits,
    )
    .map_err(|m| cx.err("robot.links", m))?;
    Ok(Arc::new(dh))
}

/// The keys that shape the arm's kinematics, for errors about the geometry as a whole.
fn robot_keys(kind: RobotKind) -> &'static str {
    match kind {
        RobotKind::Planar2r => "the arm (robot.base, robot.planar2r)",
        RobotKind::Dh => {
            "the arm (robot.base, robot.convention, robot.links, robot.flange_from_ee)"
        }
        RobotKind::FreeCamera => "the camera pose",
    }
}

/// Checks `robot.velocity_servo_gain_per_s`, 1/s: in range and, on a torque-controlled arm,
/// stable at the integration step.
fn velocity_servo_gain(
    cx: &Ctx,
    r: &RawRobot,
    robot: &dyn Robot,
    timing: &Timing,
) -> Result<Real, SceneError> {
    let gain_key = "robot.velocity_servo_gain_per_s";
    let velocity_servo_gain_per_s = cx.positive(
        gain_key,
        r.velocity_servo_gain_per_s
            .unwrap_or(DEFAULT_VELOCITY_SERVO_GAIN_PER_S),
        range::MAX_GAIN_PER_S * 10.0,
    )?;
    if robot.dynamics().is_some() {
        // The servo is q̈ = k (q̇_cmd − q̇) (computed torque): RK4 on it is stable for
        // k·h < 2.78 with h = dt / substeps.
        let h = timing.dt_secs / Real::from(timing.substeps);
        if velocity_servo_gain_per_s * h > MAX_SERVO_GAIN_STEP {
            return Err(cx.err(
                gain_key,
                format!(
                    "`{gain_key}` = {}: the joint servo is unstable at the integration step task.dt_secs / task.substeps = {} s (gain × step must be ≤ {MAX_SERVO_GAIN_STEP}); lower the gain or raise task.substeps",
                    range::num(velocity_servo_gain_per_s),
                    range::num(h)
                ),
            ));
        }
    }
    Ok(velocity_servo_gain_per_s)
}

/// The true camera from `[camera]`: image size, intrinsics, depth range, mount and noise.
fn camera(cx: &Ctx, c: &RawCamera) -> Result<CameraSetup, SceneError> {
    for (key, size) in [
        ("camera.width_px", c.width_px),
        ("camera.height_px", c.height_px),
    ] {
        cx.range(key, range::count(key, size, 1, range::MAX_IMAGE_PX))?;
    }
    cx.intrinsics("camera.intrinsics", &c.intrinsics, c.width_px, c.height_px)?;
    let near_m = cx.positive(
        "camera.near_m",
        c.near_m.unwrap_or(0.01),
        range::MAX_DEPTH_M,
    )?;
    let far_m = cx.positive("camera.far_m", c.far_m.unwrap_or(20.0), range::MAX_DEPTH_M)?;
    if far_m <= near_m {
        return Err(cx.err(
            "camera.far_m",
            format!(
                "`camera.far_m` = {}: must exceed camera.near_m = {}",
                range::num(far_m),
                range::num(near_m)
            ),
        ));
    }
    let sensor = Sensor {
        width_px: c.width_px,
        height_px: c.height_px,
        near_m,
        far_m,
    };
    let ee_from_camera = cx.pose("camera.mount", &c.mount)?;
    let noise = noise(cx, &c.noise)?;
    let rendered = RenderedCamera {
        render: c.render.clone(),
        detector: c.detector.clone(),
    };
    for (table, check) in [
        ("camera.render", rendered.render.validate()),
        ("camera.detector", rendered.detector.validate()),
    ] {
        check.map_err(|e| cx.err(&key_of(&e, table), e))?;
    }
    if c.model == CameraModel::Rendered {
        RenderedCamera::check_frame_size(c.width_px, c.height_px)
            .map_err(|e| cx.err("camera.width_px", e))?;
    }
    Ok(CameraSetup {
        intrinsics: c.intrinsics,
        sensor,
        ee_from_camera,
        noise,
        model: c.model,
        rendered,
    })
}

/// The key a settings message is about (it leads with it, in backticks), else `table`.
fn key_of(message: &str, table: &str) -> String {
    message
        .strip_prefix('`')
        .and_then(|rest| rest.split_once('`'))
        .map_or_else(|| table.to_string(), |(key, _)| key.to_string())
}

/// The controller's belief from `[belief]` (defaults: the true camera, i.e. a calibrated
/// setup, and 1 m depth).
fn belief(
    cx: &Ctx,
    b: &RawBelief,
    c: &RawCamera,
    ee_from_camera: Iso3,
) -> Result<Belief, SceneError> {
    let belief_intrinsics = b.intrinsics.unwrap_or(c.intrinsics);
    if b.intrinsics.is_some() {
        cx.intrinsics(
            "belief.intrinsics",
            &belief_intrinsics,
            c.width_px,
            c.height_px,
        )?;
    }
    Ok(Belief {
        intrinsics: belief_intrinsics,
        ee_from_camera: match &b.mount {
            Some(p) => cx.pose("belief.mount", p)?,
            None => ee_from_camera,
        },
        depth_m: cx.positive(
            "belief.depth_m",
            b.depth_m.unwrap_or(1.0),
            range::MAX_DEPTH_M,
        )?,
    })
}

/// The target points in the world frame, m: at least one, in range and distinct.
fn target_points(cx: &Ctx, points_m: &[[Real; 3]]) -> Result<Vec<Vec3>, SceneError> {
    if points_m.is_empty() {
        return Err(cx.err("target.points_m", "needs at least one point"));
    }
    cx.range(
        "target.points_m",
        range::count(
            "target.points_m (number of points)",
            points_m.len(),
            1,
            range::MAX_POINTS,
        ),
    )?;
    let mut target_points_world = Vec::new();
    for (i, p) in points_m.iter().enumerate() {
        cx.all_within(
            &format!("target.points_m[{i}]"),
            p,
            -range::MAX_POSITION_M,
            range::MAX_POSITION_M,
        )?;
        let p = Vec3::from(*p);
        // Coincident points are one feature twice (a copy-paste slip): the stacked
        // interaction matrix loses rank and every controller divides by it.
        if let Some(j) = target_points_world
            .iter()
            .position(|q: &Vec3| (q - p).norm() < MIN_POINT_SEPARATION_M)
        {
            return Err(cx.err(
                &format!("target.points_m[{i}]"),
                format!("coincides with target.points_m[{j}]: the target points must be distinct"),
            ));
        }
        target_points_world.push(p);
    }
    Ok(target_points_world)
}

/// The `[[obstacles]]`: not too many, each one checked by [`obstacle`].
fn obstacles(cx: &Ctx, raw: &[RawObstacle]) -> Result<Vec<Obstacle>, SceneError> {
    cx.range(
        "obstacles",
        range::count(
            "obstacles (number of obstacles)",
            raw.len(),
            0,
            range::MAX_OBSTACLES,
        ),
    )?;
    raw.iter()
        .enumerate()
        .map(|(i, o)| obstacle(cx, i, o))
        .collect()
}

/// What the task's configurations are checked against: the validated robot, its number of
/// joints, the keys that shape it (for messages) and the true camera mount.
struct Arm<'a> {
    robot: &'a dyn Robot,
    dof: usize,
    keys: &'static str,
    ee_from_camera: Iso3,
}

impl Arm<'_> {
    /// Whether the robot is the free camera (configurations may be camera poses).
    fn is_free(&self) -> bool {
        self.robot.kind() == RobotKind::FreeCamera
    }
}

/// The initial configuration (`task.q_init` or `task.camera_init`, required) with the key it
/// was given under, inside the joint limits on an arm.
fn initial_config(cx: &Ctx, t: &RawTask, arm: &Arm) -> Result<(String, DVec), SceneError> {
    let is_free = arm.is_free();
    let (q_init_key, q_init) = config(
        cx,
        ("task.q_init", "task.camera_init"),
        t.q_init.as_ref(),
        t.camera_init.as_ref(),
        arm.dof,
        is_free,
    )?
    .ok_or_else(|| {
        cx.err(
            if is_free {
                "task.camera_init"
            } else {
                "task.q_init"
            },
            if is_free {
                "give task.camera_init"
            } else {
                "give task.q_init"
            },
        )
    })?;
    if !is_free {
        // (The free camera's limits are not enforced by the plant.)
        within_limits(cx, &q_init_key, &q_init, arm.robot.limits())?;
    }
    Ok((q_init_key, q_init))
}

/// Every target point must be in front of the camera at the start.
fn in_front_at_start(
    cx: &Ctx,
    target_points_world: &[Vec3],
    q_init_key: &str,
    q_init: &DVec,
    arm: &Arm,
) -> Result<(), SceneError> {
    let robot_keys = arm.keys;
    let world_from_camera_init = arm.robot.fk(q_init) * arm.ee_from_camera;
    for (i, p) in target_points_world.iter().enumerate() {
        let p_cam = world_from_camera_init.inverse_transform_point(&(*p).into());
        if p_cam.z <= 0.0 {
            return Err(cx.err(
                &format!("target.points_m[{i}]"),
                format!(
                    "point is behind the camera at the start (depth {:.3} m); check {q_init_key}, {robot_keys}, camera.mount and target.points_m",
                    p_cam.z
                ),
            ));
        }
    }
    Ok(())
}

/// The desired pixels, px: `task.desired_px` as given, or the target projected at the desired
/// configuration (`task.q_desired` / `task.camera_desired`); exactly one of the two.
fn desired_px(
    cx: &Ctx,
    t: &RawTask,
    c: &RawCamera,
    target_points_world: &[Vec3],
    arm: &Arm,
) -> Result<Vec<Vec2>, SceneError> {
    let desired = config(
        cx,
        ("task.q_desired", "task.camera_desired"),
        t.q_desired.as_ref(),
        t.camera_desired.as_ref(),
        arm.dof,
        arm.is_free(),
    )?;
    match (&t.desired_px, desired) {
        (Some(_), Some((key, _))) => Err(cx.err(
            "task.desired_px",
            format!("give desired pixels or a desired configuration ({key}), not both"),
        )),
        (Some(px), None) => given_desired_px(cx, px, c, target_points_world.len()),
        (None, Some((key, q_desired))) => {
            projected_desired_px(cx, &key, &q_desired, c, target_points_world, arm)
        }
        (None, None) => Err(cx.err(
            "task.desired_px",
            "give task.desired_px or a desired configuration (task.q_desired / task.camera_desired)",
        )),
    }
}

/// `task.desired_px` as given: one pixel per target point, each inside the image.
fn given_desired_px(
    cx: &Ctx,
    px: &[[Real; 2]],
    c: &RawCamera,
    n_points: usize,
) -> Result<Vec<Vec2>, SceneError> {
    let (w, h) = (Real::from(c.width_px), Real::from(c.height_px));
    if px.len() != n_points {
        return Err(cx.err(
            "task.desired_px",
            format!(
                "has {} pixels but target.points_m has {} points",
                px.len(),
                n_points
            ),
        ));
    }
    // Desired pixels inside the image: a goal the camera cannot see is no goal.
    for (i, p) in px.iter().enumerate() {
        cx.within(&format!("task.desired_px[{i}][0]"), p[0], 0.0, w)?;
        cx.within(&format!("task.desired_px[{i}][1]"), p[1], 0.0, h)?;
    }
    Ok(px.iter().map(|p| Vec2::new(p[0], p[1])).collect())
}

/// The target projected by the true camera at the desired configuration `q_desired` (given
/// under `key`), px: inside the joint limits on an arm, every point in front and in the image.
fn projected_desired_px(
    cx: &Ctx,
    key: &str,
    q_desired: &DVec,
    c: &RawCamera,
    target_points_world: &[Vec3],
    arm: &Arm,
) -> Result<Vec<Vec2>, SceneError> {
    let robot_keys = arm.keys;
    let (w, h) = (Real::from(c.width_px), Real::from(c.height_px));
    let inside = |p: &Vec2| (0.0..=w).contains(&p.x) && (0.0..=h).contains(&p.y);
    if !arm.is_free() {
        within_limits(cx, key, q_desired, arm.robot.limits())?;
    }
    let world_from_camera = arm.robot.fk(q_desired) * arm.ee_from_camera;
    let mut px = Vec::new();
    for (i, p) in target_points_world.iter().enumerate() {
        let p_cam = world_from_camera
            .inverse_transform_point(&(*p).into())
            .coords;
        let pixel = c.intrinsics.project(&p_cam).ok_or_else(|| {
            cx.err(
                key,
                format!("target point {i} is behind the camera at the desired configuration; check {key}, {robot_keys}, camera.mount and target.points_m"),
            )
        })?;
        if !inside(&pixel) {
            return Err(cx.err(
                key,
                format!(
                    "target point {i} projects to ({}, {}) px at the desired configuration, outside the {}×{} image; check {key}, {robot_keys}, camera.mount, camera.intrinsics and target.points_m",
                    range::num(pixel.x),
                    range::num(pixel.y),
                    c.width_px,
                    c.height_px
                ),
            ));
        }
        px.push(pixel);
    }
    Ok(px)
}

/// Every `[controllers.<preset>]` table names its controller: `kind = "<controller>"`.
fn controller_kinds(
    cx: &Ctx,
    controllers: &std::collections::BTreeMap<String, toml::Table>,
) -> Result<(), SceneError> {
    for (preset, table) in controllers {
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
    Ok(())
}

/// Target points closer than this are the same point, m.
const MIN_POINT_SEPARATION_M: Real = 1e-6;

/// Largest servo gain × integration step (RK4 on ẋ = −k x is stable below 2.785).
const MAX_SERVO_GAIN_STEP: Real = 2.5;

/// A configuration given as joint values or, for the free camera, as a camera pose; returns
/// the key it was given under with it. `keys` = (joint-values key, camera-pose key).
fn config(
    cx: &Ctx,
    keys: (&str, &str),
    q: Option<&Vec<Real>>,
    camera_pose: Option<&RawPose>,
    dof: usize,
    is_free: bool,
) -> Result<Option<(String, DVec)>, SceneError> {
    let (q_key, pose_key) = keys;
    match (q, camera_pose) {
        (Some(_), Some(_)) => Err(cx.err(
            pose_key,
            format!("give joint values ({q_key}) or a camera pose ({pose_key}), not both"),
        )),
        (Some(q), None) => {
            if q.len() != dof {
                return Err(cx.err(
                    q_key,
                    format!("has {} values but the robot has {dof} joints", q.len()),
                ));
            }
            let bound = if is_free {
                range::MAX_POSITION_M
            } else {
                range::MAX_JOINT_RAD
            };
            cx.all_within(q_key, q, -bound, bound)?;
            Ok(Some((q_key.to_string(), DVec::from_column_slice(q))))
        }
        (None, Some(pose)) => {
            if !is_free {
                return Err(cx.err(
                    pose_key,
                    format!("a camera pose is only valid for robot.kind = \"free_camera\"; give joint values ({q_key})"),
                ));
            }
            let iso = cx.pose(pose_key, pose)?;
            Ok(Some((pose_key.to_string(), FreeCamera::q_from_pose(&iso))))
        }
        (None, None) => Ok(None),
    }
}

/// A configuration inside the joint position limits.
fn within_limits(cx: &Ctx, key: &str, q: &DVec, limits: &JointLimits) -> Result<(), SceneError> {
    for (i, &v) in q.iter().enumerate() {
        let (lo, hi) = (limits.q_min_rad[i], limits.q_max_rad[i]);
        if !(lo..=hi).contains(&v) {
            return Err(cx.err(
                &format!("{key}[{i}]"),
                format!(
                    "`{key}[{i}]` = {}: outside the joint limits [{}, {}] (robot.limits.q_min_rad / q_max_rad)",
                    range::num(v),
                    range::num(lo),
                    range::num(hi)
                ),
            ));
        }
    }
    Ok(())
}

/// `bound`: the largest |finite position limit| (rad on arms, m or rad on the free camera).
fn limits(cx: &Ctx, raw: &RawLimits, n: usize, bound: Real) -> Result<JointLimits, SceneError> {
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
            for (i, &x) in v.iter().enumerate() {
                let k = format!("{key}[{i}]");
                let check = match key {
                    // Position limits: finite and plausible, or infinite in their own
                    // direction (unlimited).
                    "robot.limits.q_min_rad" if x == Real::NEG_INFINITY => Ok(x),
                    "robot.limits.q_max_rad" if x == Real::INFINITY => Ok(x),
                    "robot.limits.q_min_rad" | "robot.limits.q_max_rad" => {
                        range::within(&k, x, -bound, bound).map_err(|m| {
                            format!(
                                "{m} (or {} for no limit)",
                                if key.ends_with("min_rad") {
                                    "-inf"
                                } else {
                                    "inf"
                                }
                            )
                        })
                    }
                    "robot.limits.qd_max_rad_s" => {
                        range::positive_or_unlimited(&k, x, range::MAX_SPEED)
                    }
                    _ => range::positive_or_unlimited(&k, x, range::MAX_TORQUE_NM),
                };
                cx.range(&k, check)?;
            }
            *slot = DVec::from_column_slice(v);
        }
    }
    for i in 0..n {
        if l.q_min_rad[i] >= l.q_max_rad[i] {
            let key = if raw.q_min_rad.is_some() {
                "robot.limits.q_min_rad"
            } else {
                "robot.limits.q_max_rad"
            };
            return Err(cx.err(
                &format!("{key}[{i}]"),
                format!(
                    "joint {i}: q_min_rad = {} must be below q_max_rad = {}",
                    range::num(l.q_min_rad[i]),
                    range::num(l.q_max_rad[i])
                ),
            ));
        }
    }
    l.validate(n).map_err(|m| cx.err("robot.limits", m))?;
    Ok(l)
}

fn planar2r_params(cx: &Ctx, p: &Planar2RParams) -> Result<(), SceneError> {
    let key = |f: &str| format!("robot.planar2r.{f}");
    for (f, v) in [
        ("l1_m", p.l1_m),
        ("l2_m", p.l2_m),
        ("lc1_m", p.lc1_m),
        ("lc2_m", p.lc2_m),
    ] {
        cx.positive(&key(f), v, range::MAX_LINK_M)?;
    }
    for (f, v) in [("m1_kg", p.m1_kg), ("m2_kg", p.m2_kg)] {
        cx.positive(&key(f), v, range::MAX_MASS_KG)?;
    }
    for (f, v) in [("h1_kgm2", p.h1_kgm2), ("h2_kgm2", p.h2_kgm2)] {
        cx.positive(&key(f), v, range::MAX_INERTIA_KGM2)?;
    }
    cx.within(
        &key("gravity_m_s2"),
        p.gravity_m_s2,
        0.0,
        range::MAX_GRAVITY_M_S2,
    )?;
    cx.within(
        &key("link_radius_m"),
        p.link_radius_m,
        0.0,
        range::MAX_LINK_RADIUS_M,
    )?;
    for (c, l, fc) in [(p.lc1_m, p.l1_m, "lc1_m"), (p.lc2_m, p.l2_m, "lc2_m")] {
        if c > l {
            return Err(cx.err(
                &key(fc),
                format!(
                    "`{fc}` = {}: the centre of mass must lie on its link (≤ {})",
                    range::num(c),
                    range::num(l)
                ),
            ));
        }
    }
    Ok(())
}

fn dh_link(cx: &Ctx, i: usize, link: &DhLink) -> Result<(), SceneError> {
    let key = |f: &str| format!("robot.links[{i}].{f}");
    for (f, v) in [("a_m", link.a_m), ("d_m", link.d_m)] {
        cx.within(&key(f), v, -range::MAX_LINK_M, range::MAX_LINK_M)?;
    }
    for (f, v) in [
        ("alpha_rad", link.alpha_rad),
        ("theta_offset_rad", link.theta_offset_rad),
    ] {
        cx.within(&key(f), v, -range::MAX_ANGLE_RAD, range::MAX_ANGLE_RAD)?;
    }
    if link.joint_sign != 1.0 && link.joint_sign != -1.0 {
        return Err(cx.err(
            &key("joint_sign"),
            format!(
                "`joint_sign` = {}: must be 1 or -1",
                range::num(link.joint_sign)
            ),
        ));
    }
    cx.positive(&key("mass_kg"), link.mass_kg, range::MAX_MASS_KG)?;
    cx.all_within(
        &key("com_m"),
        &link.com_m,
        -range::MAX_LINK_M,
        range::MAX_LINK_M,
    )?;
    cx.all_within(
        &key("inertia_kgm2"),
        &link.inertia_kgm2,
        -range::MAX_INERTIA_KGM2,
        range::MAX_INERTIA_KGM2,
    )?;
    // Positive semi-definiteness and the triangle inequality (on bounded, finite values).
    link.validate().map_err(|m| cx.err(&key("inertia_kgm2"), m))
}

fn noise(cx: &Ctx, raw: &RawNoise) -> Result<PixelNoise, SceneError> {
    let n = match raw.kind.as_deref().unwrap_or("none") {
        "none" => PixelNoise::None,
        "gaussian" => PixelNoise::Gaussian {
            sigma_px: noise_level(cx, "gaussian", "sigma_px", raw.sigma_px)?,
        },
        "uniform" => PixelNoise::Uniform {
            bound_px: noise_level(cx, "uniform", "bound_px", raw.bound_px)?,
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

/// The level `camera.noise.<field>` of a `kind` noise: given, and in [0, MAX_NOISE_PX].
fn noise_level(cx: &Ctx, kind: &str, field: &str, value: Option<Real>) -> Result<Real, SceneError> {
    let key = format!("camera.noise.{field}");
    let value = value.ok_or_else(|| cx.err(&key, format!("{kind} noise needs {field}")))?;
    cx.within(&key, value, 0.0, range::MAX_NOISE_PX)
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
        cx.positive(&format!("{key}.{field}"), v, range::MAX_POSITION_M)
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
            for (j, v) in h.iter().enumerate() {
                cx.positive(
                    &format!("{key}.half_extents_m[{j}]"),
                    *v,
                    range::MAX_POSITION_M,
                )?;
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
