//! Robot kinematics and dynamics checked two ways: analytic Jacobians against finite
//! differences of forward kinematics, RNEA against Lagrangian quantities computed from
//! finite differences, energy conservation under RK4, and Han 2024's reference geometry.

use std::f64::consts::{FRAC_PI_2, PI};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servoscope::math::{iso_from_xyz_rpy, DMat, DVec, Iso3, Jac6, Real, Vec3};
use servoscope::robot::{
    rk4_step, DhConvention, DhLink, DhRobot, Dynamics, FreeCamera, JointLimits, Planar2R,
    Planar2RParams, Robot, RobotKind,
};

// ---------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------

fn planar2r_at(world_from_base: Iso3) -> Planar2R {
    Planar2R::new(
        Planar2RParams::default(),
        JointLimits::unlimited(2),
        world_from_base,
    )
}

fn link(
    a_m: Real,
    alpha_rad: Real,
    d_m: Real,
    theta_offset_rad: Real,
    mass_kg: Real,
    com_m: [Real; 3],
    inertia_kgm2: [Real; 6],
) -> DhLink {
    DhLink {
        a_m,
        alpha_rad,
        d_m,
        theta_offset_rad,
        joint_sign: 1.0,
        mass_kg,
        com_m,
        inertia_kgm2,
    }
}

/// PUMA 560 kinematics (standard D-H, Corke's parameters) with made-up but physically valid
/// inertias (with products of inertia), a tilted base and an offset tool.
fn puma_standard() -> DhRobot {
    #[rustfmt::skip]
    let links = vec![
        link(0.0, FRAC_PI_2, 0.0, 0.0, 2.0, [0.0, -0.05, 0.02], [0.35, 0.30, 0.20, 0.01, -0.02, 0.005]),
        link(0.4318, 0.0, 0.0, 0.0, 17.4, [-0.3638, 0.006, 0.2275], [0.13, 0.524, 0.539, 0.01, -0.02, 0.005]),
        link(0.0203, -FRAC_PI_2, 0.15005, 0.0, 4.8, [-0.0203, -0.0141, 0.070], [0.066, 0.086, 0.0425, 0.002, 0.001, -0.003]),
        link(0.0, FRAC_PI_2, 0.4318, 0.0, 0.82, [0.0, 0.019, 0.0], [1.8e-3, 1.3e-3, 1.8e-3, 1e-4, 0.0, -1e-4]),
        link(0.0, -FRAC_PI_2, 0.0, 0.0, 0.34, [0.0, 0.0, 0.0], [0.3e-3, 0.4e-3, 0.3e-3, 0.0, 2e-5, 0.0]),
        link(0.0, 0.0, 0.0, 0.0, 0.09, [0.0, 0.0, 0.032], [0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0]),
    ];
    DhRobot::new(
        DhConvention::Standard,
        links,
        iso_from_xyz_rpy([0.1, 0.2, 0.0], [0.2, -0.1, 0.4]),
        iso_from_xyz_rpy([0.01, -0.02, 0.08], [0.1, 0.2, -0.3]),
        Vec3::new(0.0, 0.0, -9.81),
        true,
        0.04,
        JointLimits::unlimited(6),
    )
    .expect("valid PUMA fixture")
}

/// He 2022's arm (modified D-H, Table I, with −θ5) with made-up inertial parameters.
fn he2022_modified() -> DhRobot {
    #[rustfmt::skip]
    let mut links = vec![
        link(0.0, 0.0, 0.242, 0.0, 3.0, [0.0, 0.02, -0.05], [0.02, 0.025, 0.015, 0.001, 0.0, -0.002]),
        link(0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 2.5, [0.11, 0.0, 0.01], [0.004, 0.02, 0.021, 0.0005, -0.001, 0.0]),
        link(0.225, 0.0, 0.0, FRAC_PI_2, 1.5, [0.02, -0.01, 0.0], [0.006, 0.005, 0.004, 0.0, 0.0003, 0.0]),
        link(0.0, FRAC_PI_2, 0.229, 0.0, 1.2, [0.0, 0.0, -0.1], [0.008, 0.008, 0.002, 0.0002, 0.0, 0.0001]),
        link(0.0, FRAC_PI_2, 0.0, 0.0, 0.6, [0.0, 0.01, 0.0], [0.001, 0.0008, 0.001, 0.0, 0.0, 0.0]),
        link(0.0, -FRAC_PI_2, 0.050, 0.0, 0.3, [0.0, 0.0, -0.01], [0.0003, 0.0003, 0.0004, 0.0, 0.0, 0.0]),
    ];
    links[4].joint_sign = -1.0;
    DhRobot::new(
        DhConvention::Modified,
        links,
        iso_from_xyz_rpy([0.0, -0.1, 0.0], [0.0, 0.0, 0.3]),
        iso_from_xyz_rpy([0.0, 0.03, 0.04], [0.0, 0.0, FRAC_PI_2]),
        Vec3::new(0.0, 0.0, -9.81),
        true,
        0.03,
        JointLimits::unlimited(6),
    )
    .expect("valid He 2022 fixture")
}

/// Han's planar arm written as a D-H chain (standard or modified), base at the world origin,
/// gravity along world −y: must agree exactly with [`Planar2R`].
fn planar_as_dh(convention: DhConvention) -> DhRobot {
    let p = Planar2RParams::default();
    let inertia = |h: Real| [h, h, h, 0.0, 0.0, 0.0];
    #[rustfmt::skip]
    let (links, flange_from_ee) = match convention {
        DhConvention::Standard => (
            vec![
                link(p.l1_m, 0.0, 0.0, -FRAC_PI_2, p.m1_kg, [p.lc1_m - p.l1_m, 0.0, 0.0], inertia(p.h1_kgm2)),
                link(p.l2_m, 0.0, 0.0, 0.0, p.m2_kg, [p.lc2_m - p.l2_m, 0.0, 0.0], inertia(p.h2_kgm2)),
            ],
            Iso3::identity(),
        ),
        DhConvention::Modified => (
            vec![
                link(0.0, 0.0, 0.0, -FRAC_PI_2, p.m1_kg, [p.lc1_m, 0.0, 0.0], inertia(p.h1_kgm2)),
                link(p.l1_m, 0.0, 0.0, 0.0, p.m2_kg, [p.lc2_m, 0.0, 0.0], inertia(p.h2_kgm2)),
            ],
            Iso3::translation(p.l2_m, 0.0, 0.0),
        ),
    };
    DhRobot::new(
        convention,
        links,
        Iso3::identity(),
        flange_from_ee,
        Vec3::new(0.0, -p.gravity_m_s2, 0.0),
        true,
        0.02,
        JointLimits::unlimited(2),
    )
    .expect("valid planar D-H fixture")
}

fn random_vec(rng: &mut ChaCha8Rng, n: usize, scale: Real) -> DVec {
    DVec::from_fn(n, |_, _| scale * rng.random_range(-1.0..1.0))
}

fn unit(n: usize, i: usize) -> DVec {
    let mut e = DVec::zeros(n);
    e[i] = 1.0;
    e
}

fn rel_err(a: &DMat, b: &DMat) -> Real {
    (a - b).norm() / b.norm().max(1e-12)
}

fn rel_err_vec(a: &DVec, b: &DVec) -> Real {
    (a - b).norm() / b.norm().max(1e-12)
}

/// World-frame rotation increment `log(R_plus R_minusᵀ)` over `2h`.
fn angular_rate(plus: &Iso3, minus: &Iso3, two_h: Real) -> Vec3 {
    (plus.rotation * minus.rotation.inverse()).scaled_axis() / two_h
}

// ---------------------------------------------------------------------------------------
// Jacobians vs finite differences
// ---------------------------------------------------------------------------------------

/// Central finite differences of fk along each "joint velocity" direction, moving through
/// `integrate_velocity` (so the free camera is perturbed along its body twist).
fn fd_jacobian(robot: &dyn Robot, q: &DVec, h: Real) -> Jac6 {
    let n = robot.dof();
    let mut jac = Jac6::zeros(n);
    for j in 0..n {
        let plus = robot.fk(&robot.integrate_velocity(q, &unit(n, j), h));
        let minus = robot.fk(&robot.integrate_velocity(q, &unit(n, j), -h));
        let v = (plus.translation.vector - minus.translation.vector) / (2.0 * h);
        let w = angular_rate(&plus, &minus, 2.0 * h);
        for i in 0..3 {
            jac[(i, j)] = v[i];
            jac[(i + 3, j)] = w[i];
        }
    }
    jac
}

fn assert_jacobian_matches_fd(robot: &dyn Robot, q_scale: Real, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..10 {
        let q = random_vec(&mut rng, robot.dof(), q_scale);
        let analytic = robot.jacobian_world(&q);
        let numeric = fd_jacobian(robot, &q, 1e-6);
        let err = (&analytic - &numeric).abs().max();
        assert!(
            err < 1e-7,
            "{}: Jacobian differs from finite differences by {err:e} at q = {q}\nanalytic {analytic}\nnumeric {numeric}",
            robot.kind()
        );
    }
}

#[test]
fn jacobian_matches_finite_differences_planar2r() {
    assert_jacobian_matches_fd(&planar2r_at(Iso3::identity()), PI, 1);
    let tilted = planar2r_at(iso_from_xyz_rpy([0.3, -0.2, 0.5], [0.4, -0.7, 1.1]));
    assert_jacobian_matches_fd(&tilted, PI, 2);
}

#[test]
fn jacobian_matches_finite_differences_standard_dh_puma() {
    assert_jacobian_matches_fd(&puma_standard(), PI, 3);
}

#[test]
fn jacobian_matches_finite_differences_modified_dh_with_negative_joint_sign() {
    assert_jacobian_matches_fd(&he2022_modified(), PI, 4);
}

#[test]
fn jacobian_matches_finite_differences_free_camera() {
    // Keep the rotation vector away from angle π where it wraps.
    assert_jacobian_matches_fd(&FreeCamera::default(), 1.5, 5);
}

#[test]
fn frames_run_from_base_to_end_effector() {
    let base = iso_from_xyz_rpy([0.3, -0.2, 0.5], [0.4, -0.7, 1.1]);
    let robots: Vec<Box<dyn Robot>> = vec![
        Box::new(planar2r_at(base)),
        Box::new(puma_standard()),
        Box::new(he2022_modified()),
        Box::new(FreeCamera::default()),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for robot in &robots {
        let q = random_vec(&mut rng, robot.dof(), 1.0);
        let frames = robot.frames(&q);
        let expected_len = if robot.kind() == RobotKind::FreeCamera {
            2
        } else {
            robot.dof() + 1
        };
        assert_eq!(frames.len(), expected_len, "{}", robot.kind());
        let ee = robot.fk(&q);
        let last = frames[frames.len() - 1];
        assert!((last.to_homogeneous() - ee.to_homogeneous()).norm() < 1e-12);
        if robot.kind() == RobotKind::FreeCamera {
            assert!((frames[0].to_homogeneous() - ee.to_homogeneous()).norm() < 1e-12);
            assert_eq!(robot.link_radius_m(), 0.0);
        }
    }
    // Planar2R: base frame is the base, the middle one is the elbow.
    let arm = planar2r_at(base);
    let q = DVec::from_column_slice(&[0.3, -0.8]);
    let frames = arm.frames(&q);
    assert!((frames[0].to_homogeneous() - base.to_homogeneous()).norm() < 1e-12);
    let elbow_in_base = base.inverse_transform_point(&frames[1].translation.vector.into());
    let expected = Vec3::new(0.45 * 0.3_f64.sin(), -0.45 * 0.3_f64.cos(), 0.0);
    assert!((elbow_in_base.coords - expected).norm() < 1e-12);
}

#[test]
fn standard_dh_puma_zero_pose_matches_reference() {
    // Corke's Robotics Toolbox: p560.fkine(qz) = [I, (0.4521, -0.1500, 0.4318)].
    let puma = puma_standard();
    let bare = DhRobot::new(
        DhConvention::Standard,
        puma.links().to_vec(),
        Iso3::identity(),
        Iso3::identity(),
        Vec3::zeros(),
        false,
        0.0,
        JointLimits::unlimited(6),
    )
    .expect("valid");
    let ee = bare.fk(&DVec::zeros(6));
    let expected = Vec3::new(0.4521, -0.15005, 0.4318);
    assert!(
        (ee.translation.vector - expected).norm() < 1e-12,
        "{}",
        ee.translation.vector
    );
    assert!(ee.rotation.angle() < 1e-12);
}

/// The same arm as `arm` (standard D-H) in modified D-H: link `i` keeps `θ, d` and takes
/// `a, α` of link `i−1`; the last link's `Tx(a) Rx(α)` goes into the tool transform; COM and
/// inertia move from standard frame `i` to modified frame `i = standard_i · (Tx(a_i) Rx(α_i))⁻¹`.
fn modified_from_standard(arm: &DhRobot) -> DhRobot {
    let std_links = arm.links();
    let n = std_links.len();
    let mut links = Vec::with_capacity(n);
    for (i, l) in std_links.iter().enumerate() {
        let (a_prev, alpha_prev) = if i == 0 {
            (0.0, 0.0)
        } else {
            (std_links[i - 1].a_m, std_links[i - 1].alpha_rad)
        };
        // modified_i_from_standard_i = Tx(a_i) Rx(α_i).
        let mod_from_std =
            Iso3::translation(l.a_m, 0.0, 0.0) * Iso3::rotation(Vec3::x() * l.alpha_rad);
        let com = mod_from_std.transform_point(&l.com().into()).coords;
        let r = mod_from_std.rotation.to_rotation_matrix().into_inner();
        let inertia = r * l.inertia_matrix() * r.transpose();
        links.push(DhLink {
            a_m: a_prev,
            alpha_rad: alpha_prev,
            com_m: [com.x, com.y, com.z],
            inertia_kgm2: [
                inertia[(0, 0)],
                inertia[(1, 1)],
                inertia[(2, 2)],
                inertia[(0, 1)],
                inertia[(0, 2)],
                inertia[(1, 2)],
            ],
            ..l.clone()
        });
    }
    let last = &std_links[n - 1];
    let flange = Iso3::translation(last.a_m, 0.0, 0.0)
        * Iso3::rotation(Vec3::x() * last.alpha_rad)
        * arm.flange_from_ee();
    DhRobot::new(
        DhConvention::Modified,
        links,
        *arm.world_from_base(),
        flange,
        arm.gravity_world_m_s2(),
        true,
        0.04,
        JointLimits::unlimited(n),
    )
    .expect("valid converted arm")
}

#[test]
fn standard_and_modified_dh_of_the_same_arm_agree() {
    let mut standard = puma_standard().links().to_vec();
    standard[4].joint_sign = -1.0;
    standard[2].theta_offset_rad = 0.3;
    standard[5].a_m = 0.05;
    standard[5].alpha_rad = 0.4;
    let p = puma_standard();
    let standard = DhRobot::new(
        DhConvention::Standard,
        standard,
        *p.world_from_base(),
        *p.flange_from_ee(),
        p.gravity_world_m_s2(),
        true,
        0.04,
        JointLimits::unlimited(6),
    )
    .expect("valid");
    let modified = modified_from_standard(&standard);
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    for _ in 0..10 {
        let q = random_vec(&mut rng, 6, PI);
        let qd = random_vec(&mut rng, 6, 2.0);
        let pose_err = (standard.fk(&q).to_homogeneous() - modified.fk(&q).to_homogeneous()).norm();
        assert!(pose_err < 1e-12, "fk differs by {pose_err:e}");
        assert!((standard.jacobian_world(&q) - modified.jacobian_world(&q)).norm() < 1e-12);
        assert!(rel_err(&modified.mass_matrix(&q), &standard.mass_matrix(&q)) < 1e-12);
        assert!(
            rel_err_vec(
                &modified.coriolis_torque(&q, &qd),
                &standard.coriolis_torque(&q, &qd)
            ) < 1e-12
        );
        assert!(rel_err_vec(&modified.gravity_torque(&q), &standard.gravity_torque(&q)) < 1e-12);
        assert!((modified.energy(&q, &qd) - standard.energy(&q, &qd)).abs() < 1e-10);
    }
}

// ---------------------------------------------------------------------------------------
// Planar2R
// ---------------------------------------------------------------------------------------

#[test]
fn planar2r_reproduces_han_geometry() {
    let a: Real = 0.100759;
    let arm = planar2r_at(Iso3::identity());
    let ee = arm.fk(&DVec::from_column_slice(&[-a, a]));
    let expected = Vec3::new(-0.45 * a.sin(), -0.45 * a.cos() - 0.30, 0.0);
    assert!(
        (ee.translation.vector - expected).norm() < 1e-12,
        "ee at {} instead of {expected}",
        ee.translation.vector
    );
    // q1 + q2 = 0: link 2 hangs straight down, so the ee x axis is world −y and z is world z.
    let x_axis = ee.rotation * Vec3::x();
    let z_axis = ee.rotation * Vec3::z();
    assert!((x_axis - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    assert!((z_axis - Vec3::z()).norm() < 1e-12);
    // The desired configuration (+a, −a) mirrors it in x.
    let ee_d = arm.fk(&DVec::from_column_slice(&[a, -a]));
    let mirrored = Vec3::new(-expected.x, expected.y, 0.0);
    assert!((ee_d.translation.vector - mirrored).norm() < 1e-12);
}

/// Integrates with τ = 0 and returns the largest deviation of the total energy from its
/// initial value, relative to the largest kinetic energy reached (the energy that actually
/// moves between kinetic and potential): stricter than relative to |E0|, which a potential
/// offset could inflate at will.
fn energy_drift(
    dynamics: &dyn Dynamics,
    q0: &DVec,
    qd0: &DVec,
    dt_secs: Real,
    steps: usize,
    label: &str,
) -> Real {
    let n = q0.len();
    let tau = DVec::zeros(n);
    let kinetic =
        |q: &DVec, qd: &DVec| dynamics.energy(q, qd) - dynamics.energy(q, &DVec::zeros(n));
    let e0 = dynamics.energy(q0, qd0);
    let mut max_kinetic = kinetic(q0, qd0);
    let (mut q, mut qd) = (q0.clone(), qd0.clone());
    let mut max_drift: Real = 0.0;
    for _ in 0..steps {
        (q, qd) = rk4_step(dynamics, &q, &qd, &tau, dt_secs);
        max_drift = max_drift.max((dynamics.energy(&q, &qd) - e0).abs());
        max_kinetic = max_kinetic.max(kinetic(&q, &qd));
    }
    // The motion was not trivial: the state moved well away from the start.
    assert!((&q - q0).norm() > 0.1, "{label}: the arm barely moved");
    let rel = max_drift / max_kinetic;
    println!(
        "{label}: E0 = {e0:.4} J, max kinetic {max_kinetic:.4} J, max |E - E0| over {:.1} s = \
         {max_drift:.3e} J = {rel:.3e} of max kinetic = {:.3e} of |E0|",
        dt_secs * steps as Real,
        max_drift / e0.abs()
    );
    rel
}

#[test]
fn planar2r_energy_conserved_with_zero_torque_rk4() {
    let arm = planar2r_at(Iso3::identity());
    let q0 = DVec::from_column_slice(&[0.8, -0.5]);
    let qd0 = DVec::from_column_slice(&[1.5, -2.0]);
    let rel = energy_drift(&arm, &q0, &qd0, 1e-3, 2000, "planar2r");
    assert!(rel < 1e-6, "relative energy drift {rel:e}");
}

#[test]
fn planar2r_mdot_matches_finite_differences_and_mdot_minus_2c_is_skew() {
    let arm = planar2r_at(Iso3::identity());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let h = 1e-6;
    for _ in 0..20 {
        let q = random_vec(&mut rng, 2, PI);
        let qd = random_vec(&mut rng, 2, 3.0);
        let mdot = arm.mass_matrix_derivative(&q, &qd);
        let fd = (arm.mass_matrix(&(&q + &qd * h)) - arm.mass_matrix(&(&q - &qd * h))) / (2.0 * h);
        assert!(
            (&mdot - &fd).abs().max() < 1e-7,
            "Ṁ {mdot} vs finite differences {fd}"
        );
        let n = &mdot - arm.coriolis_matrix(&q, &qd) * 2.0;
        let asym = (&n + n.transpose()).abs().max();
        assert!(asym < 1e-12, "Ṁ − 2C not skew-symmetric: {n}");
        // C q̇ from the trait agrees with the matrix.
        let cqd = arm.coriolis_torque(&q, &qd);
        assert!((cqd - arm.coriolis_matrix(&q, &qd) * &qd).norm() < 1e-12);
    }
}

#[test]
fn planar2r_gravity_matches_potential_gradient() {
    let arm = planar2r_at(Iso3::identity());
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..10 {
        let q = random_vec(&mut rng, 2, PI);
        let g = arm.gravity_torque(&q);
        let fd = potential_gradient(&arm, &q);
        assert!(rel_err_vec(&g, &fd) < 1e-7, "G {g} vs ∇V {fd}");
    }
    // Hanging straight down is an equilibrium.
    assert!(arm.gravity_torque(&DVec::zeros(2)).norm() < 1e-12);
}

// ---------------------------------------------------------------------------------------
// D-H arms: RNEA against Lagrangian quantities
// ---------------------------------------------------------------------------------------

fn potential_gradient(dynamics: &dyn Dynamics, q: &DVec) -> DVec {
    let n = q.len();
    let h = 1e-6;
    let zero = DVec::zeros(n);
    DVec::from_fn(n, |j, _| {
        let e = unit(n, j) * h;
        (dynamics.energy(&(q + &e), &zero) - dynamics.energy(&(q - &e), &zero)) / (2.0 * h)
    })
}

fn dh_arms() -> Vec<DhRobot> {
    vec![puma_standard(), he2022_modified()]
}

#[test]
fn dh_mass_matrix_is_symmetric_positive_definite() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for arm in dh_arms() {
        for _ in 0..10 {
            let q = random_vec(&mut rng, 6, PI);
            let m = arm.mass_matrix(&q);
            // Asymmetry of the raw RNEA columns (before symmetrisation) would show here as
            // disagreement with the COM-Jacobian form below; check symmetry and definiteness.
            assert!((&m - m.transpose()).abs().max() < 1e-12);
            let eig = m.clone().symmetric_eigen().eigenvalues;
            assert!(
                eig.min() > 0.0,
                "{:?}: M not positive definite, eigenvalues {eig}",
                arm.convention()
            );
        }
    }
}

/// `M = Σ m J_vᵀ J_v + J_ωᵀ (R I Rᵀ) J_ω` with the COM Jacobians from finite differences of
/// the COM positions and link orientations.
fn mass_matrix_from_com_jacobians(arm: &DhRobot, q: &DVec) -> DMat {
    let n = arm.dof();
    let h = 1e-6;
    let frames = arm.link_frames(q);
    let plus: Vec<Vec<Iso3>> = (0..n)
        .map(|j| arm.link_frames(&(q + unit(n, j) * h)))
        .collect();
    let minus: Vec<Vec<Iso3>> = (0..n)
        .map(|j| arm.link_frames(&(q - unit(n, j) * h)))
        .collect();
    let mut m = DMat::zeros(n, n);
    for (k, link) in arm.links().iter().enumerate() {
        let com = link.com();
        let mut jv = DMat::zeros(3, n);
        let mut jw = DMat::zeros(3, n);
        for j in 0..n {
            let cp = plus[j][k].transform_point(&com.into()).coords;
            let cm = minus[j][k].transform_point(&com.into()).coords;
            jv.set_column(j, &((cp - cm) / (2.0 * h)));
            jw.set_column(j, &angular_rate(&plus[j][k], &minus[j][k], 2.0 * h));
        }
        let r = frames[k].rotation.to_rotation_matrix().into_inner();
        let inertia_world = r * link.inertia_matrix() * r.transpose();
        let iw = DMat::from_iterator(3, 3, inertia_world.iter().copied());
        m += jv.transpose() * &jv * link.mass_kg + jw.transpose() * iw * &jw;
    }
    m
}

#[test]
fn dh_mass_matrix_matches_com_jacobian_form() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    for arm in dh_arms() {
        for _ in 0..5 {
            let q = random_vec(&mut rng, 6, PI);
            let rnea = arm.mass_matrix(&q);
            let reference = mass_matrix_from_com_jacobians(&arm, &q);
            let err = rel_err(&rnea, &reference);
            assert!(
                err < 1e-6,
                "{:?}: M by RNEA vs COM Jacobians, relative error {err:e}",
                arm.convention()
            );
        }
    }
}

#[test]
fn dh_gravity_matches_potential_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for arm in dh_arms() {
        for _ in 0..10 {
            let q = random_vec(&mut rng, 6, PI);
            let g = arm.gravity_torque(&q);
            let fd = potential_gradient(&arm, &q);
            let err = rel_err_vec(&g, &fd);
            assert!(
                err < 1e-6,
                "{:?}: G {g} vs ∇V {fd}, relative error {err:e}",
                arm.convention()
            );
        }
    }
}

#[test]
fn dh_coriolis_matches_lagrangian() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let h = 1e-6;
    for arm in dh_arms() {
        for _ in 0..10 {
            let q = random_vec(&mut rng, 6, PI);
            let qd = random_vec(&mut rng, 6, 2.0);
            let mdot =
                (arm.mass_matrix(&(&q + &qd * h)) - arm.mass_matrix(&(&q - &qd * h))) / (2.0 * h);
            let quad = |qq: &DVec| qd.dot(&(arm.mass_matrix(qq) * &qd));
            let grad = DVec::from_fn(6, |j, _| {
                let e = unit(6, j) * h;
                (quad(&(&q + &e)) - quad(&(&q - &e))) / (2.0 * h)
            });
            let lagrangian = &mdot * &qd - grad * 0.5;
            let rnea = arm.coriolis_torque(&q, &qd);
            let err = rel_err_vec(&rnea, &lagrangian);
            assert!(
                err < 1e-6,
                "{:?}: C q̇ {rnea} vs Lagrangian {lagrangian}, relative error {err:e}",
                arm.convention()
            );
        }
    }
}

#[test]
fn dh_forward_dynamics_inverts_rnea() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for arm in dh_arms() {
        for _ in 0..5 {
            let q = random_vec(&mut rng, 6, PI);
            let qd = random_vec(&mut rng, 6, 2.0);
            let tau = random_vec(&mut rng, 6, 5.0);
            let qdd = arm.forward_dynamics(&q, &qd, &tau);
            let back = arm.rnea(&q, &qd, &qdd, true);
            assert!(rel_err_vec(&back, &tau) < 1e-9, "{back} vs {tau}");
            // The same through M, C q̇ and G separately.
            let sum =
                arm.mass_matrix(&q) * &qdd + arm.coriolis_torque(&q, &qd) + arm.gravity_torque(&q);
            assert!(rel_err_vec(&sum, &tau) < 1e-9);
        }
    }
}

#[test]
fn dh_energy_conserved_with_zero_torque_rk4() {
    for arm in dh_arms() {
        let q0 = DVec::from_column_slice(&[0.3, -0.6, 0.9, 0.4, -0.7, 0.2]);
        let qd0 = DVec::from_column_slice(&[0.8, -0.5, 1.0, -1.2, 1.5, 2.0]);
        let rel = energy_drift(
            &arm,
            &q0,
            &qd0,
            1e-3,
            1000,
            &format!("{:?} D-H", arm.convention()),
        );
        assert!(
            rel < 1e-5,
            "{:?}: relative energy drift {rel:e}",
            arm.convention()
        );
    }
}

#[test]
fn dh_planar_chain_matches_planar2r_closed_form() {
    let reference = planar2r_at(Iso3::identity());
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    for convention in [DhConvention::Standard, DhConvention::Modified] {
        let arm = planar_as_dh(convention);
        for _ in 0..10 {
            let q = random_vec(&mut rng, 2, PI);
            let qd = random_vec(&mut rng, 2, 3.0);
            let pose_err = (arm.fk(&q).to_homogeneous() - reference.fk(&q).to_homogeneous()).norm();
            assert!(
                pose_err < 1e-12,
                "{convention:?}: fk differs by {pose_err:e}"
            );
            assert!((arm.jacobian_world(&q) - reference.jacobian_world(&q)).norm() < 1e-12);
            assert!(rel_err(&arm.mass_matrix(&q), &reference.mass_matrix(&q)) < 1e-12);
            assert!(
                rel_err_vec(
                    &arm.coriolis_torque(&q, &qd),
                    &reference.coriolis_torque(&q, &qd)
                ) < 1e-12
            );
            assert!(rel_err_vec(&arm.gravity_torque(&q), &reference.gravity_torque(&q)) < 1e-12);
            assert!((arm.energy(&q, &qd) - reference.energy(&q, &qd)).abs() < 1e-10);
        }
    }
}

#[test]
fn dh_kinematic_mode_has_no_dynamics() {
    let dynamic = puma_standard();
    assert!(dynamic.dynamics().is_some());
    let kinematic = DhRobot::new(
        DhConvention::Standard,
        dynamic.links().to_vec(),
        Iso3::identity(),
        Iso3::identity(),
        Vec3::new(0.0, 0.0, -9.81),
        false,
        0.04,
        JointLimits::unlimited(6),
    )
    .expect("valid");
    assert!(kinematic.dynamics().is_none());
    assert_eq!(kinematic.kind(), RobotKind::Dh);
    assert!(FreeCamera::default().dynamics().is_none());
    assert!(planar2r_at(Iso3::identity()).dynamics().is_some());
}

#[test]
fn forward_dynamics_of_a_diverged_state_returns_nan_instead_of_hanging() {
    // Regression: the pseudo-inverse fallback ran an SVD on a NaN mass matrix, which never
    // converges; a diverged simulation must surface as NaN, not a hang.
    let arm = puma_standard();
    let mut q = DVec::zeros(6);
    q[1] = Real::NAN;
    let qdd = arm.forward_dynamics(&q, &DVec::zeros(6), &DVec::zeros(6));
    assert_eq!(qdd.len(), 6);
    assert!(qdd.iter().all(|x| x.is_nan()));
    let planar = planar2r_at(Iso3::identity());
    let qd = DVec::from_column_slice(&[Real::INFINITY, 0.0]);
    let qdd = planar.forward_dynamics(&DVec::zeros(2), &qd, &DVec::zeros(2));
    assert!(qdd.iter().all(|x| x.is_nan()));
}

// ---------------------------------------------------------------------------------------
// Free camera
// ---------------------------------------------------------------------------------------

#[test]
fn free_camera_integrates_a_constant_twist_exactly() {
    let cam = FreeCamera::default();
    let pose = iso_from_xyz_rpy([0.1, -0.2, 0.7], [0.3, -0.4, 0.5]);
    let q = FreeCamera::q_from_pose(&pose);
    let back = cam.fk(&q);
    assert!((back.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);
    let twist = DVec::from_column_slice(&[0.2, -0.1, 0.05, 0.4, 0.3, -0.6]);
    let one = cam.integrate_velocity(&q, &twist, 0.5);
    let mut two = cam.integrate_velocity(&q, &twist, 0.25);
    two = cam.integrate_velocity(&two, &twist, 0.25);
    let err = (cam.fk(&one).to_homogeneous() - cam.fk(&two).to_homogeneous()).norm();
    assert!(
        err < 1e-12,
        "two half steps differ from one step by {err:e}"
    );
    // A pure body-z translation moves along the camera's own z axis.
    let fwd = cam.fk(&cam.integrate_velocity(
        &q,
        &DVec::from_column_slice(&[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        0.1,
    ));
    let expected = pose.translation.vector + pose.rotation * Vec3::new(0.0, 0.0, 0.1);
    assert!((fwd.translation.vector - expected).norm() < 1e-12);
}

// ---------------------------------------------------------------------------------------
// Validation and parsing
// ---------------------------------------------------------------------------------------

#[test]
fn validate_rejects_non_positive_mass() {
    assert!(Planar2RParams::default().validate().is_ok());
    let bad = Planar2RParams {
        m1_kg: 0.0,
        ..Planar2RParams::default()
    };
    let err = bad.validate().expect_err("zero mass must be rejected");
    assert!(err.contains("m1_kg"), "{err}");
    let bad = Planar2RParams {
        m2_kg: -1.0,
        ..Planar2RParams::default()
    };
    assert!(bad.validate().is_err());

    assert!(DhLink::default().validate().is_ok());
    let bad_link = DhLink {
        mass_kg: 0.0,
        ..DhLink::default()
    };
    assert!(bad_link.validate().is_err());
    let mut links = puma_standard().links().to_vec();
    links[2].mass_kg = -2.0;
    let err = DhRobot::new(
        DhConvention::Standard,
        links,
        Iso3::identity(),
        Iso3::identity(),
        Vec3::zeros(),
        true,
        0.0,
        JointLimits::unlimited(6),
    )
    .expect_err("negative mass must be rejected");
    assert!(err.contains("link 3"), "{err}");
}

#[test]
fn validate_rejects_bad_geometry_inertia_and_limits() {
    let p = Planar2RParams::default();
    assert!(Planar2RParams {
        lc1_m: 0.5,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(Planar2RParams {
        h2_kgm2: 0.0,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(Planar2RParams {
        gravity_m_s2: -9.81,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(Planar2RParams {
        l2_m: Real::NAN,
        ..p.clone()
    }
    .validate()
    .is_err());

    // Triangle inequality: 0.01 + 0.01 < 0.05.
    let flat = DhLink {
        inertia_kgm2: [0.01, 0.01, 0.05, 0.0, 0.0, 0.0],
        ..DhLink::default()
    };
    assert!(flat.validate().is_err());
    // Not positive semi-definite.
    let indefinite = DhLink {
        inertia_kgm2: [0.01, 0.01, 0.01, 0.02, 0.0, 0.0],
        ..DhLink::default()
    };
    assert!(indefinite.validate().is_err());
    let half_sign = DhLink {
        joint_sign: 0.5,
        ..DhLink::default()
    };
    assert!(half_sign.validate().is_err());

    let make = |links: Vec<DhLink>, limits: JointLimits| {
        DhRobot::new(
            DhConvention::Modified,
            links,
            Iso3::identity(),
            Iso3::identity(),
            Vec3::zeros(),
            false,
            0.0,
            limits,
        )
    };
    assert!(make(vec![], JointLimits::unlimited(0)).is_err());
    assert!(make(vec![DhLink::default(); 2], JointLimits::unlimited(3)).is_err());
    let mut inverted = JointLimits::unlimited(2);
    inverted.q_min_rad[1] = 1.0;
    inverted.q_max_rad[1] = -1.0;
    assert!(make(vec![DhLink::default(); 2], inverted).is_err());
    assert!(make(vec![DhLink::default(); 2], JointLimits::unlimited(2)).is_ok());
}

#[test]
fn params_parse_partially_and_reject_unknown_fields() {
    let p: Planar2RParams = toml::from_str("m1_kg = 2.0\nl2_m = 0.25").expect("partial table");
    assert_eq!(p.m1_kg, 2.0);
    assert_eq!(p.l2_m, 0.25);
    assert_eq!(p.h1_kgm2, Planar2RParams::default().h1_kgm2);
    assert!(toml::from_str::<Planar2RParams>("mass = 2.0").is_err());

    let l: DhLink = toml::from_str("a_m = 0.225\njoint_sign = -1.0").expect("partial link");
    assert_eq!(l.a_m, 0.225);
    assert_eq!(l.joint_sign, -1.0);
    assert_eq!(l.mass_kg, 1.0);
    assert!(toml::from_str::<DhLink>("alpha_deg = 90.0").is_err());

    #[derive(serde::Deserialize)]
    struct Wrapper {
        convention: DhConvention,
    }
    let w: Wrapper = toml::from_str("convention = \"modified\"").expect("lowercase");
    assert_eq!(w.convention, DhConvention::Modified);
    assert!(toml::from_str::<Wrapper>("convention = \"Modified\"").is_err());
}

#[test]
fn robot_kinds_parse_and_print_as_in_scene_files() {
    #[derive(serde::Deserialize)]
    struct Doc {
        kind: RobotKind,
    }
    for (kind, name) in [
        (RobotKind::Planar2r, "planar2r"),
        (RobotKind::Dh, "dh"),
        (RobotKind::FreeCamera, "free_camera"),
    ] {
        assert_eq!(kind.as_str(), name);
        assert_eq!(kind.to_string(), name);
        let doc: Doc = toml::from_str(&format!("kind = \"{name}\"")).unwrap();
        assert_eq!(doc.kind, kind);
    }
    assert_eq!(RobotKind::ALL.len(), 3);
    let err = toml::from_str::<Doc>("kind = \"scara\"").err().unwrap();
    assert!(err.to_string().contains("unknown variant"), "{err}");
    assert_eq!(FreeCamera::default().kind(), RobotKind::FreeCamera);
}

#[test]
fn the_planar_arms_stack_dynamics_give_the_dense_bits() {
    // The dense path as it was: M, C(q, q̇)·q̇ as a dense product, G, then Cholesky.
    let arm = planar2r_at(Iso3::identity());
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..10_000 {
        let v = |rng: &mut ChaCha8Rng, s: f64| DVec::from_fn(2, |_, _| rng.random_range(-s..s));
        let (q, qd, tau) = (v(&mut rng, 4.0), v(&mut rng, 20.0), v(&mut rng, 50.0));
        let coriolis = arm.coriolis_matrix(&q, &qd) * &qd;
        assert_eq!(arm.coriolis_torque(&q, &qd), coriolis);
        let rhs = &tau - &coriolis - arm.gravity_torque(&q);
        let dense = arm.mass_matrix(&q).cholesky().unwrap().solve(&rhs);
        let stack = arm.forward_dynamics(&q, &qd, &tau);
        assert_eq!(
            stack
                .as_slice()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            dense
                .as_slice()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            "q {q} q̇ {qd} τ {tau}"
        );
        assert_eq!(
            stack,
            servoscope::robot::forward_dynamics_dense(&arm, &q, &qd, &tau)
        );
    }
    // A diverged state gives NaN, not a panic.
    let nan = DVec::from_element(2, f64::NAN);
    assert!(arm
        .forward_dynamics(&nan, &nan, &nan)
        .iter()
        .all(|x| x.is_nan()));
}
