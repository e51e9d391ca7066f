//! The one math vocabulary of the crate: `Real = f64`, nalgebra aliases, rigid-body helpers
//! and the only place where nalgebra (f64) values are converted to parry3d's glam (f32) types.
//!
//! Conventions: a twist is `[v; ω]` (linear first, metres per second then radians per second);
//! `a_from_b` maps coordinates in frame `b` to frame `a`.

use nalgebra as na;

/// Scalar type of every computation.
pub type Real = f64;
/// 3-vector (metres unless the name says otherwise).
pub type Vec3 = na::Vector3<Real>;
/// 2-vector, used for pixel coordinates `(u, v)`.
pub type Vec2 = na::Vector2<Real>;
/// Rigid transform `a_from_b`.
pub type Iso3 = na::Isometry3<Real>;
/// Rotation as a unit quaternion.
pub type Rot3 = na::UnitQuaternion<Real>;
/// Dense dynamic matrix.
pub type DMat = na::DMatrix<Real>;
/// Dense dynamic vector.
pub type DVec = na::DVector<Real>;
/// Spatial velocity `[v; ω]`.
pub type Twist = na::Vector6<Real>;
/// 6×n Jacobian mapping joint velocities to a twist.
pub type Jac6 = na::Matrix6xX<Real>;

/// Skew-symmetric matrix `[v]×` such that `[v]× w = v × w`.
pub fn skew(v: &Vec3) -> na::Matrix3<Real> {
    na::Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation from roll-pitch-yaw in radians (`R = Rz(yaw) Ry(pitch) Rx(roll)`).
pub fn rot_from_rpy(rpy_rad: [Real; 3]) -> Rot3 {
    Rot3::from_euler_angles(rpy_rad[0], rpy_rad[1], rpy_rad[2])
}

/// Rigid transform from a translation in metres and roll-pitch-yaw in radians.
pub fn iso_from_xyz_rpy(xyz_m: [Real; 3], rpy_rad: [Real; 3]) -> Iso3 {
    Iso3::from_parts(
        na::Translation3::new(xyz_m[0], xyz_m[1], xyz_m[2]),
        rot_from_rpy(rpy_rad),
    )
}

/// Pose after moving with a constant body-frame twist `[v; ω]` for `dt_secs`
/// (exact exponential map of SE(3)).
pub fn integrate_body_twist(world_from_body: &Iso3, twist_body: &Twist, dt_secs: Real) -> Iso3 {
    world_from_body * exp_se3(&(twist_body * dt_secs))
}

/// Exponential map of SE(3) for a twist `[v; ω]` (already multiplied by the time step).
pub fn exp_se3(xi: &Twist) -> Iso3 {
    let v = Vec3::new(xi[0], xi[1], xi[2]);
    let w = Vec3::new(xi[3], xi[4], xi[5]);
    let theta = w.norm();
    let rot = Rot3::from_scaled_axis(w);
    let wx = skew(&w);
    let v_mat = if theta < 1e-9 {
        na::Matrix3::identity() + 0.5 * wx
    } else {
        let t2 = theta * theta;
        na::Matrix3::identity()
            + (1.0 - theta.cos()) / t2 * wx
            + (theta - theta.sin()) / (t2 * theta) * wx * wx
    };
    Iso3::from_parts(na::Translation3::from(v_mat * v), rot)
}

/// Adjoint of `a_from_b`: maps a twist `[v; ω]` expressed in frame `b` (velocity of `b`'s
/// origin) to the same rigid motion expressed in frame `a` (velocity of `a`'s origin):
/// the 6×6 matrix `[R, [t]×R; 0, R]`.
pub fn twist_transform(a_from_b: &Iso3) -> na::Matrix6<Real> {
    let r = a_from_b.rotation.to_rotation_matrix().into_inner();
    let t = a_from_b.translation.vector;
    let mut m = na::Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(skew(&t) * r));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    m
}

/// Jacobian of the camera twist expressed in the camera frame, from the robot's geometric
/// Jacobian `jac_world` (end-effector twist `[v_e; ω]` in world coordinates, `v_e` the
/// velocity of the end-effector origin) and the mount `ee_from_camera`.
pub fn camera_jacobian(world_from_ee: &Iso3, ee_from_camera: &Iso3, jac_world: &Jac6) -> Jac6 {
    let world_from_camera = world_from_ee * ee_from_camera;
    let r_wc = world_from_camera.rotation.to_rotation_matrix().into_inner();
    let r_cw = r_wc.transpose();
    // Lever arm from the end-effector origin to the camera centre, in world coordinates.
    let lever_world = world_from_camera.translation.vector - world_from_ee.translation.vector;
    let n = jac_world.ncols();
    let mut out = Jac6::zeros(n);
    for j in 0..n {
        let v = Vec3::new(jac_world[(0, j)], jac_world[(1, j)], jac_world[(2, j)]);
        let w = Vec3::new(jac_world[(3, j)], jac_world[(4, j)], jac_world[(5, j)]);
        let v_cam = r_cw * (v + w.cross(&lever_world));
        let w_cam = r_cw * w;
        for i in 0..3 {
            out[(i, j)] = v_cam[i];
            out[(i + 3, j)] = w_cam[i];
        }
    }
    out
}

/// The crate's one SVD and symmetric eigendecomposition (`servoscope-dense`): one-sided
/// Jacobi for the SVD, nalgebra's implicit QR checked by its residuals (Jacobi as the
/// fallback) for the eigenproblem. nalgebra's own `.svd()` and `.pseudo_inverse()` are not
/// used: they return wrong factors for some rank-deficient matrices (dimforge/nalgebra#1172).
pub use servoscope_dense::{svd, symmetric_eigen, DenseError, EigenMethod, Svd, SymmetricEigen};

/// Moore–Penrose pseudo-inverse by SVD ([`svd`]) with a relative singular-value tolerance:
/// singular values at or below `σ_max · max(rows, cols) · 10 ε` (and at least 1e-300) are
/// taken as zero. An empty matrix gives the empty transpose-shaped matrix; a matrix with a
/// NaN or infinite entry gives all NaN (n × m).
pub fn pinv(m: &DMat) -> DMat {
    let (r, c) = m.shape();
    if r == 0 || c == 0 {
        return DMat::zeros(c, r);
    }
    match svd(m) {
        Ok(svd) => {
            let smax = svd.singular_values.max();
            let tol = smax * (r.max(c) as Real) * Real::EPSILON * 10.0;
            svd.pseudo_inverse(tol.max(1e-300))
        }
        Err(_) => DMat::from_element(c, r, Real::NAN),
    }
}

/// Damped least-squares (Levenberg–Marquardt) pseudo-inverse, `V diag(σᵢ / (σᵢ² + μ²)) Uᵀ`
/// with μ = `damping` · σ_max (Wampler 1986; Nakamura & Hanafusa 1986): directions with
/// σᵢ ≫ μ are inverted as by [`pinv`], those with σᵢ ≲ μ are attenuated instead of amplified
/// by 1/σᵢ. `damping` = 0 is [`pinv`]. Non-finite input gives all NaN, as [`pinv`].
pub fn damped_pinv(m: &DMat, damping: Real) -> DMat {
    if damping <= 0.0 {
        return pinv(m);
    }
    let (r, c) = m.shape();
    if r == 0 || c == 0 {
        return DMat::zeros(c, r);
    }
    match svd(m) {
        Ok(svd) => {
            let mu2 = (damping * svd.singular_values.max()).powi(2);
            let mut vt = svd.v_t.clone();
            for (i, &s) in svd.singular_values.iter().enumerate() {
                let inv = if s > 0.0 { s / (s * s + mu2) } else { 0.0 };
                vt.row_mut(i).scale_mut(inv);
            }
            vt.tr_mul(&svd.u.transpose())
        }
        Err(_) => DMat::from_element(c, r, Real::NAN),
    }
}

/// nalgebra (f64) vector to parry3d's glam (f32) vector.
pub fn to_parry_vec(v: &Vec3) -> parry3d::math::Vector {
    parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// nalgebra (f64) rigid transform to parry3d's glam (f32) pose.
pub fn to_parry_pose(iso: &Iso3) -> parry3d::math::Pose {
    let q = iso.rotation.quaternion();
    let rotation = parry3d::glamx::Quat::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32);
    parry3d::math::Pose::from_parts(to_parry_vec(&iso.translation.vector), rotation)
}
