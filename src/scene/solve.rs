//! Building an eye-in-hand scene from the pixels a paper gives: from the desired and the
//! initial pixels of four coplanar points, a desired joint configuration and the true camera,
//! find the target points (world frame) and the initial joint configuration whose
//! projections reproduce those pixels.
//!
//! 1. The points lie on the rays of the desired pixels from the desired camera, at depths
//!    z_k (nominally the paper's depth).
//! 2. The initial camera pose (relative to the desired one) and the four depths are found
//!    together by Levenberg–Marquardt on the initial pixels' reprojection error plus the
//!    coplanarity of the four points (9 equations, 10 unknowns; a weak pull of the depths
//!    towards the nominal one picks the solution). This is planar PnP with the target's
//!    shape left free, since the papers give pixels, not the target.
//! 3. The initial joint configuration reaches that camera pose by damped least squares on
//!    the arm's kinematics (from the desired configuration).
//!
//! The result is checked by projecting the points through the true camera at both
//! configurations; [`SolvedTask::residual_px`] is the worst pixel error.

use crate::camera::Intrinsics;
use crate::math::{DMat, DVec, Iso3, Real, Twist, Vec2, Vec3};
use crate::robot::Robot;

/// What the paper gives, plus our choices (true camera, desired configuration).
pub struct PixelTask<'a> {
    /// The arm carrying the camera.
    pub robot: &'a dyn Robot,
    /// True camera intrinsics.
    pub intrinsics: Intrinsics,
    /// True camera mount.
    pub ee_from_camera: Iso3,
    /// Desired joint configuration (our choice: a pose looking at the target).
    pub q_desired: DVec,
    /// Desired pixels (4 points).
    pub desired_px: &'a [Vec2],
    /// Initial pixels (same points).
    pub initial_px: &'a [Vec2],
    /// Nominal depth of the points at the desired pose, m.
    pub depth_m: Real,
}

/// The solved geometry.
#[derive(Debug, Clone)]
pub struct SolvedTask {
    /// Target points, world frame, m.
    pub target_points_world: Vec<Vec3>,
    /// Initial joint configuration, rad.
    pub q_init: DVec,
    /// Worst pixel error of the projections at q_init and q_desired against the given
    /// pixels.
    pub residual_px: Real,
}

fn back_project(k: &Intrinsics, px: &Vec2, z: Real) -> Vec3 {
    Vec3::new(
        (px.x - k.cx_px) / k.fx_px * z,
        (px.y - k.cy_px) / k.fy_px * z,
        z,
    )
}

fn project(k: &Intrinsics, p: &Vec3) -> Vec2 {
    let z = p.z.max(1e-6);
    Vec2::new(k.fx_px * p.x / z + k.cx_px, k.fy_px * p.y / z + k.cy_px)
}

/// cam_d_from_cam_i from x[0..6] = [translation (m); rotation vector (rad)].
fn relative_pose(x: &DVec) -> Iso3 {
    Iso3::new(Vec3::new(x[0], x[1], x[2]), Vec3::new(x[3], x[4], x[5]))
}

/// Unknowns x = [relative pose (6); depths z (4)] → residuals.
fn residuals(task: &PixelTask, x: &DVec) -> DVec {
    let d_from_i = relative_pose(x);
    let pts: Vec<Vec3> = (0..4)
        .map(|k| back_project(&task.intrinsics, &task.desired_px[k], x[6 + k]))
        .collect();
    let mut r = DVec::zeros(10);
    for k in 0..4 {
        let p_i = d_from_i.inverse_transform_point(&pts[k].into()).coords;
        let px = project(&task.intrinsics, &p_i);
        r[2 * k] = px.x - task.initial_px[k].x;
        r[2 * k + 1] = px.y - task.initial_px[k].y;
    }
    // Coplanarity: the volume spanned by the four points, in px·m² units so it weighs like
    // a pixel residual (scaled by the focal length over the depth squared).
    let vol = (pts[1] - pts[0])
        .cross(&(pts[2] - pts[0]))
        .dot(&(pts[3] - pts[0]));
    r[8] = vol * task.intrinsics.fx_px / task.depth_m.powi(3) * 10.0;
    // Weak pull of the mean depth to the nominal one.
    let mean: Real = (6..10).map(|k| x[k]).sum::<Real>() / 4.0;
    r[9] = (mean - task.depth_m) * 1e-2;
    r
}

/// Iteration cap of the planar PnP's Levenberg–Marquardt (each iteration tries at most
/// [`LM_MAX_DAMPING_TRIES`] dampings).
pub const LM_MAX_ITERATIONS: usize = 500;
/// Damping increases tried per Levenberg–Marquardt iteration before it stops.
pub const LM_MAX_DAMPING_TRIES: usize = 20;
/// Iteration cap of the damped least-squares inverse kinematics.
pub const IK_MAX_ITERATIONS: usize = 5000;

fn levenberg_marquardt(task: &PixelTask, mut x: DVec) -> DVec {
    let mut mu = 1e-3;
    let mut r = residuals(task, &x);
    for _ in 0..LM_MAX_ITERATIONS {
        let n = x.len();
        let mut jac = DMat::zeros(r.len(), n);
        for c in 0..n {
            let mut xp = x.clone();
            let h = 1e-7 * (1.0 + x[c].abs());
            xp[c] += h;
            jac.set_column(c, &((residuals(task, &xp) - &r) / h));
        }
        let g = jac.transpose() * &r;
        let jtj = jac.transpose() * &jac;
        let mut improved = false;
        for _ in 0..LM_MAX_DAMPING_TRIES {
            let a = &jtj + DMat::from_diagonal(&jtj.diagonal().map(|d| d * mu + 1e-12));
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                mu *= 10.0;
                continue;
            };
            let trial = &x + &step;
            let rt = residuals(task, &trial);
            if rt.norm_squared() < r.norm_squared() {
                x = trial;
                r = rt;
                mu = (mu / 3.0).max(1e-12);
                improved = true;
                break;
            }
            mu *= 10.0;
        }
        if !improved || !r.norm().is_finite() || r.norm() < 1e-10 {
            break;
        }
    }
    x
}

/// Pose error [translation; rotation vector] of `current` relative to `target` (world).
fn pose_error(target: &Iso3, current: &Iso3) -> Twist {
    let dt = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Twist::new(dt.x, dt.y, dt.z, dr.x, dr.y, dr.z)
}

/// Damped least-squares inverse kinematics: joints that put a camera mounted at
/// `ee_from_camera` at `world_from_camera`, starting from `q_start`.
pub fn camera_inverse_kinematics(
    robot: &dyn Robot,
    ee_from_camera: &Iso3,
    world_from_camera: &Iso3,
    q_start: &DVec,
) -> Result<DVec, String> {
    let target_ee = world_from_camera * ee_from_camera.inverse();
    let finite = |v: &[Real]| v.iter().all(|x| x.is_finite());
    if !finite(q_start.as_slice())
        || !finite(world_from_camera.translation.vector.as_slice())
        || !finite(world_from_camera.rotation.coords.as_slice())
    {
        return Err(
            "inverse kinematics: the start configuration and the camera pose must be finite".into(),
        );
    }
    let mut q = q_start.clone();
    for _ in 0..IK_MAX_ITERATIONS {
        let e = pose_error(&target_ee, &robot.fk(&q));
        if e.norm() < 1e-12 {
            break;
        }
        if !e.norm().is_finite() {
            return Err("inverse kinematics diverged (non-finite pose error)".into());
        }
        // The world Jacobian's linear part is the velocity of the ee origin.
        let j = DMat::from_column_slice(6, q.len(), robot.jacobian_world(&q).as_slice());
        let jjt = &j * j.transpose() + DMat::identity(6, 6) * 1e-6;
        let mut dq = j.transpose()
            * jjt
                .cholesky()
                .ok_or("singular arm Jacobian in the inverse kinematics")?
                .solve(&DVec::from_column_slice(e.as_slice()));
        // Small steps: the linearisation holds only near q.
        let big = dq.amax();
        if big > 0.1 {
            dq *= 0.1 / big;
        }
        q += dq;
    }
    // Revolute joints: the equivalent angle in (−π, π].
    for v in q.iter_mut() {
        *v = (*v + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
    }
    let e = pose_error(&target_ee, &robot.fk(&q));
    if e.norm().is_nan() || e.norm() > 1e-8 {
        return Err(format!(
            "inverse kinematics did not converge within {IK_MAX_ITERATIONS} iterations (pose error {:.2e})",
            e.norm()
        ));
    }
    Ok(q)
}

/// Solves the task (see the module docs).
pub fn solve(task: &PixelTask) -> Result<SolvedTask, String> {
    if task.desired_px.len() != 4 || task.initial_px.len() != 4 {
        return Err(
            "`desired_px` / `initial_px`: need exactly 4 desired and 4 initial pixels".into(),
        );
    }
    for (key, pixels) in [
        ("desired_px", task.desired_px),
        ("initial_px", task.initial_px),
    ] {
        for (i, p) in pixels.iter().enumerate() {
            crate::settings::range::all_within(&format!("{key}[{i}]"), p.as_slice(), -1e6, 1e6)?;
        }
    }
    crate::settings::range::positive("depth_m", task.depth_m, crate::settings::range::MAX_DEPTH_M)?;
    task.intrinsics
        .validate()
        .map_err(|e| format!("`intrinsics`: {e}"))?;
    if task.q_desired.iter().any(|v| !v.is_finite()) {
        return Err("`q_desired`: must be finite".into());
    }
    let k = &task.intrinsics;
    // Start: the initial camera on the optical axis, closer or farther by the image scale,
    // rotated about its axis by the image rotation; best of a few starts.
    let centre = |px: &[Vec2]| px.iter().fold(Vec2::zeros(), |a, p| a + p) / 4.0;
    let spread = |px: &[Vec2]| {
        let c = centre(px);
        px.iter().map(|p| (p - c).norm()).sum::<Real>() / 4.0
    };
    let angle = |px: &[Vec2]| {
        let d = px[1] - px[0];
        d.y.atan2(d.x)
    };
    let scale = spread(task.initial_px) / spread(task.desired_px);
    let z_i = task.depth_m / scale;
    let mut best: Option<(Real, DVec)> = None;
    for phi in [
        angle(task.desired_px) - angle(task.initial_px),
        angle(task.initial_px) - angle(task.desired_px),
        0.0,
        std::f64::consts::PI,
    ] {
        let rot = nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), phi);
        let c_d = back_project(k, &centre(task.desired_px), task.depth_m);
        let c_i = back_project(k, &centre(task.initial_px), z_i);
        let t = c_d - rot * c_i;
        let d_from_i = Iso3::from_parts(t.into(), rot);
        let rv = d_from_i.rotation.scaled_axis();
        let mut x = DVec::zeros(10);
        x.rows_mut(0, 3).copy_from(&t);
        x.rows_mut(3, 3).copy_from(&rv);
        x.rows_mut(6, 4).fill(task.depth_m);
        let x = levenberg_marquardt(task, x);
        let cost = residuals(task, &x).rows(0, 9).norm();
        if best.as_ref().is_none_or(|(c, _)| cost < *c) {
            best = Some((cost, x));
        }
    }
    let (_, x) = best.expect("four starts");
    if (0..10).any(|i| !x[i].is_finite()) || (6..10).any(|i| x[i] <= 0.0) {
        return Err(format!(
            "`initial_px`: planar PnP ({LM_MAX_ITERATIONS} Levenberg–Marquardt iterations at most) found no solution with the points in front of the camera"
        ));
    }
    let world_from_cam_d = task.robot.fk(&task.q_desired) * task.ee_from_camera;
    let world_from_cam_i = world_from_cam_d * relative_pose(&x);
    let points: Vec<Vec3> = (0..4)
        .map(|i| {
            let p = back_project(k, &task.desired_px[i], x[6 + i]);
            world_from_cam_d.transform_point(&p.into()).coords
        })
        .collect();
    let q_init = camera_inverse_kinematics(
        task.robot,
        &task.ee_from_camera,
        &world_from_cam_i,
        &task.q_desired,
    )?;
    // Check through the arm.
    let mut residual: Real = 0.0;
    for (q, px) in [
        (&q_init, task.initial_px),
        (&task.q_desired, task.desired_px),
    ] {
        let cam = task.robot.fk(q) * task.ee_from_camera;
        for (p, want) in points.iter().zip(px) {
            let pc = cam.inverse_transform_point(&(*p).into()).coords;
            residual = residual.max((project(k, &pc) - want).norm());
        }
    }
    Ok(SolvedTask {
        target_points_world: points,
        q_init,
        residual_px: residual,
    })
}
