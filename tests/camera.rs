//! Camera module: interaction matrix against finite differences, frustum membership against
//! projection, occlusion by obstacles and links, pixel noise statistics, validation errors.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servoscope::camera::{
    interaction_matrix, visibility, CameraError, Frustum, Intrinsics, LinkCapsule, Obstacle,
    ObstacleShape, PixelNoise, Sensor, Visibility,
};
use servoscope::math::{exp_se3, iso_from_xyz_rpy, Iso3, Real, Rot3, Twist, Vec2, Vec3};

/// fx ≠ fy and an off-centre principal point, so that swapped focal lengths or a missing
/// principal-point offset show up in the checks.
fn intrinsics() -> Intrinsics {
    Intrinsics {
        fx_px: 820.0,
        fy_px: 690.0,
        cx_px: 341.5,
        cy_px: 228.0,
    }
}

fn sensor() -> Sensor {
    Sensor {
        width_px: 640,
        height_px: 480,
        near_m: 0.1,
        far_m: 5.0,
    }
}

fn random_pose(rng: &mut ChaCha8Rng) -> Iso3 {
    let t = Vec3::new(
        rng.random_range(-2.0..2.0),
        rng.random_range(-2.0..2.0),
        rng.random_range(-2.0..2.0),
    );
    let axis_angle = Vec3::new(
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
    );
    Iso3::from_parts(t.into(), Rot3::from_scaled_axis(axis_angle))
}

fn to_world(world_from_camera: &Iso3, point_in_camera: Vec3) -> Vec3 {
    world_from_camera
        .transform_point(&point_in_camera.into())
        .coords
}

fn project_world(k: &Intrinsics, world_from_camera: &Iso3, point_world: &Vec3) -> Vec2 {
    let p = world_from_camera
        .inverse_transform_point(&(*point_world).into())
        .coords;
    k.project(&p).expect("point in front of the camera")
}

#[test]
fn interaction_matrix_matches_central_differences_of_projection() {
    let k = intrinsics();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let h = 1e-5;
    for _ in 0..20 {
        let world_from_camera = random_pose(&mut rng);
        let pixel = Vec2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0));
        let depth_m = rng.random_range(0.3..4.0);
        let point_world = to_world(&world_from_camera, k.back_project(&pixel, depth_m));
        let l = k.interaction_matrix_point(&pixel, depth_m);

        let mut l_fd = nalgebra::Matrix2x6::<Real>::zeros();
        for j in 0..6 {
            let mut xi = Twist::zeros();
            xi[j] = h;
            let plus = project_world(&k, &(world_from_camera * exp_se3(&xi)), &point_world);
            let minus = project_world(&k, &(world_from_camera * exp_se3(&-xi)), &point_world);
            l_fd.set_column(j, &((plus - minus) / (2.0 * h)));
        }
        let rel = (l - l_fd).norm() / l.norm();
        assert!(rel < 1e-5, "relative error {rel:e}\nL = {l}\nL_fd = {l_fd}");
    }
}

#[test]
fn stacked_interaction_matrix_holds_each_point_in_two_rows() {
    let k = intrinsics();
    let pixels = [
        Vec2::new(10.0, 20.0),
        Vec2::new(500.0, 400.0),
        Vec2::new(341.5, 228.0),
    ];
    let depths_m = [0.5, 1.5, 3.0];
    let l = interaction_matrix(&k, &pixels, &depths_m);
    assert_eq!(l.shape(), (6, 6));
    for i in 0..3 {
        let li = k.interaction_matrix_point(&pixels[i], depths_m[i]);
        assert_eq!(l.fixed_view::<2, 6>(2 * i, 0).clone_owned(), li);
    }
}

#[test]
fn project_rejects_points_not_in_front() {
    let k = intrinsics();
    assert_eq!(k.project(&Vec3::new(0.1, 0.2, 0.0)), None);
    assert_eq!(k.project(&Vec3::new(0.1, 0.2, -1.0)), None);
    let p = k.project(&Vec3::new(0.1, -0.2, 2.0)).unwrap();
    assert!((p - Vec2::new(820.0 * 0.05 + 341.5, -690.0 * 0.1 + 228.0)).norm() < 1e-12);
}

/// Signed distances of a camera-frame point to the 6 frustum planes (positive inside).
fn plane_distances(k: &Intrinsics, s: &Sensor, p: &Vec3) -> [Real; 6] {
    let (w, h) = (s.width_px as Real, s.height_px as Real);
    // Side planes through the camera centre, from the rays of the image edges at depth 1.
    let ray = |u: Real, v: Real| k.back_project(&Vec2::new(u, v), 1.0);
    let (tl, tr, br, bl) = (ray(0.0, 0.0), ray(w, 0.0), ray(w, h), ray(0.0, h));
    let inside = Vec3::new(0.0, 0.0, 1.0) + k.back_project(&Vec2::new(w / 2.0, h / 2.0), 1.0);
    let side = |a: Vec3, b: Vec3| {
        let mut n = a.cross(&b).normalize();
        if n.dot(&inside) < 0.0 {
            n = -n;
        }
        n.dot(p)
    };
    [
        side(tl, tr),
        side(tr, br),
        side(br, bl),
        side(bl, tl),
        p.z - s.near_m,
        s.far_m - p.z,
    ]
}

#[test]
fn frustum_membership_agrees_with_projection_and_clipping() {
    let (k, s) = (intrinsics(), sensor());
    let frustum = Frustum::new(&k, &s);
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let world_from_camera = random_pose(&mut rng);
    let (mut checked, mut inside) = (0usize, 0usize);
    for i in 0..4000 {
        let point_in_camera = if i % 2 == 0 {
            // Around the image, at depths around the clipping range.
            let pixel = Vec2::new(
                rng.random_range(-100.0..740.0),
                rng.random_range(-80.0..560.0),
            );
            k.back_project(&pixel, rng.random_range(0.0..5.5))
        } else {
            Vec3::new(
                rng.random_range(-4.0..4.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.0..6.0),
            )
        };
        if plane_distances(&k, &s, &point_in_camera)
            .iter()
            .any(|d| d.abs() < 1e-3)
        {
            continue;
        }
        let expected = (s.near_m..=s.far_m).contains(&point_in_camera.z)
            && k.project(&point_in_camera)
                .is_some_and(|px| s.contains_pixel(&px));
        let point_world = to_world(&world_from_camera, point_in_camera);
        assert_eq!(
            frustum.contains(&world_from_camera, &point_world),
            expected,
            "point in camera {point_in_camera:?}"
        );
        checked += 1;
        inside += usize::from(expected);
    }
    assert!(checked >= 2000, "only {checked} points checked");
    assert!(
        inside >= checked / 5 && inside <= checked * 4 / 5,
        "unbalanced sample: {inside} of {checked} inside"
    );
}

#[test]
fn frustum_corners_back_project_image_corners_on_clipping_planes() {
    let (k, s) = (intrinsics(), sensor());
    let corners = Frustum::new(&k, &s).corners_in_camera();
    let image = [(0.0, 0.0), (640.0, 0.0), (640.0, 480.0), (0.0, 480.0)];
    for (i, c) in corners.iter().enumerate() {
        let z = if i < 4 { s.near_m } else { s.far_m };
        assert!((c.z - z).abs() < 1e-12);
        let px = k.project(c).unwrap();
        let (u, v) = image[i % 4];
        assert!((px - Vec2::new(u, v)).norm() < 1e-9, "corner {i}: {px:?}");
    }
}

#[test]
fn frustum_try_new_rejects_bad_sensor_and_intrinsics() {
    let k = intrinsics();
    let mut s = sensor();
    s.far_m = s.near_m;
    assert!(matches!(
        Frustum::try_new(&k, &s),
        Err(CameraError::InvalidSensor(_))
    ));
    let mut k_bad = k;
    k_bad.fy_px = 0.0;
    assert!(matches!(
        Frustum::try_new(&k_bad, &sensor()),
        Err(CameraError::InvalidIntrinsics(_))
    ));
}

/// A posed camera, two points 2 m ahead (on the axis and 0.3 m to the right) and the frustum.
struct Setup {
    frustum: Frustum,
    world_from_camera: Iso3,
    points_world: Vec<Vec3>,
}

fn setup() -> Setup {
    let world_from_camera = iso_from_xyz_rpy([0.3, -0.2, 1.0], [0.1, 0.2, -0.3]);
    let points_world = vec![
        to_world(&world_from_camera, Vec3::new(0.0, 0.0, 2.0)),
        to_world(&world_from_camera, Vec3::new(0.3, 0.0, 2.0)),
    ];
    Setup {
        frustum: Frustum::new(&intrinsics(), &sensor()),
        world_from_camera,
        points_world,
    }
}

fn obstacle(name: &str, shape: ObstacleShape, centre_in_camera: Vec3, s: &Setup) -> Obstacle {
    // Obstacle frame aligned with the (rotated) camera frame, so the ray is transformed into
    // a non-trivial obstacle frame.
    let world_from_obstacle = s.world_from_camera
        * Iso3::translation(centre_in_camera.x, centre_in_camera.y, centre_in_camera.z);
    Obstacle {
        name: name.to_string(),
        shape,
        world_from_obstacle,
    }
}

fn link(
    name: &str,
    a_in_camera: Vec3,
    b_in_camera: Vec3,
    radius_m: Real,
    s: &Setup,
) -> LinkCapsule {
    LinkCapsule {
        name: name.to_string(),
        a_world: to_world(&s.world_from_camera, a_in_camera),
        b_world: to_world(&s.world_from_camera, b_in_camera),
        radius_m,
    }
}

fn occluded(by: &str) -> Visibility {
    Visibility::Occluded { by: by.to_string() }
}

#[test]
fn ball_between_camera_and_one_point_hides_exactly_that_point() {
    let s = setup();
    let ball = obstacle(
        "ball",
        ObstacleShape::Ball { radius_m: 0.1 },
        Vec3::new(0.0, 0.0, 1.0),
        &s,
    );
    let vis = visibility(
        &s.frustum,
        &s.world_from_camera,
        &s.points_world,
        &[ball],
        &[],
    );
    assert_eq!(vis, vec![occluded("ball"), Visibility::Visible]);
    assert!(!vis[0].is_visible() && vis[1].is_visible());
}

#[test]
fn cuboid_behind_the_point_or_touching_it_does_not_hide_it() {
    let s = setup();
    let behind = obstacle(
        "behind",
        ObstacleShape::Cuboid {
            half_extents_m: Vec3::new(0.5, 0.5, 0.5),
        },
        Vec3::new(0.0, 0.0, 3.0),
        &s,
    );
    // Front face exactly at the point's depth: the tolerance keeps the point visible.
    let touching = obstacle(
        "touching",
        ObstacleShape::Cuboid {
            half_extents_m: Vec3::new(0.1, 0.1, 0.5),
        },
        Vec3::new(0.0, 0.0, 2.5),
        &s,
    );
    let vis = visibility(
        &s.frustum,
        &s.world_from_camera,
        &s.points_world,
        &[behind, touching],
        &[],
    );
    assert_eq!(vis, vec![Visibility::Visible, Visibility::Visible]);
}

#[test]
fn capsule_obstacle_axis_is_its_local_z() {
    let s = setup();
    // The obstacle frame is aligned with the camera, so local z is the optical axis.
    let capsule = ObstacleShape::Capsule {
        half_height_m: 0.5,
        radius_m: 0.05,
    };
    // Axis along camera z through (0.15, 0, 1): the right point's ray crosses it, the left
    // one passes 0.15 m away (an axis along local x would hide both).
    let along_z = obstacle("along_z", capsule.clone(), Vec3::new(0.15, 0.0, 1.0), &s);
    let vis = visibility(
        &s.frustum,
        &s.world_from_camera,
        &s.points_world,
        &[along_z],
        &[],
    );
    assert_eq!(vis, vec![Visibility::Visible, occluded("along_z")]);
    // Same capsule 0.3 m below the ray: it would hide the ray if its axis were local y.
    let below = obstacle("below", capsule, Vec3::new(0.15, 0.3, 1.0), &s);
    let vis = visibility(
        &s.frustum,
        &s.world_from_camera,
        &s.points_world,
        &[below],
        &[],
    );
    assert_eq!(vis, vec![Visibility::Visible, Visibility::Visible]);
}

#[test]
fn link_capsule_crossing_the_line_of_sight_hides_and_nearest_is_reported() {
    let s = setup();
    let crossing = link(
        "link2",
        Vec3::new(-1.0, 0.0, 1.5),
        Vec3::new(1.0, 0.0, 1.5),
        0.05,
        &s,
    );
    let ball = obstacle(
        "ball",
        ObstacleShape::Ball { radius_m: 0.1 },
        Vec3::new(0.0, 0.0, 1.0),
        &s,
    );
    let vis = visibility(
        &s.frustum,
        &s.world_from_camera,
        &s.points_world,
        &[ball],
        &[crossing],
    );
    assert_eq!(vis, vec![occluded("ball"), occluded("link2")]);
}

#[test]
fn link_capsule_containing_the_camera_centre_is_ignored() {
    let s = setup();
    // The last link: its axis runs through the camera and 0.2 m along the optical axis.
    let last = link(
        "link3",
        Vec3::new(0.0, 0.0, -0.5),
        Vec3::new(0.0, 0.0, 0.2),
        0.1,
        &s,
    );
    assert!(last.contains_point(&s.world_from_camera.translation.vector));
    let vis = visibility(
        &s.frustum,
        &s.world_from_camera,
        &s.points_world,
        &[],
        &[last],
    );
    assert_eq!(vis, vec![Visibility::Visible, Visibility::Visible]);
}

#[test]
fn points_outside_the_frustum_are_out_of_view_before_occlusion() {
    let s = setup();
    let points = vec![
        to_world(&s.world_from_camera, Vec3::new(0.0, 0.0, -1.0)),
        to_world(&s.world_from_camera, Vec3::new(0.0, 0.0, 6.0)),
        to_world(&s.world_from_camera, Vec3::new(3.0, 0.0, 1.0)),
    ];
    let ball = obstacle(
        "ball",
        ObstacleShape::Ball { radius_m: 0.1 },
        Vec3::new(0.0, 0.0, 1.0),
        &s,
    );
    let vis = visibility(&s.frustum, &s.world_from_camera, &points, &[ball], &[]);
    assert_eq!(vis, vec![Visibility::OutOfView; 3]);
}

#[test]
fn obstacle_shape_validate_rejects_non_positive_sizes() {
    assert!(ObstacleShape::Ball { radius_m: 0.0 }.validate().is_err());
    assert!(ObstacleShape::Cuboid {
        half_extents_m: Vec3::new(1.0, -1.0, 1.0)
    }
    .validate()
    .is_err());
    assert!(ObstacleShape::Capsule {
        half_height_m: 0.0,
        radius_m: 0.1
    }
    .validate()
    .is_ok());
}

#[test]
fn uniform_noise_stays_within_bound() {
    let noise = PixelNoise::Uniform { bound_px: 1.5 };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut max_abs: Real = 0.0;
    for _ in 0..20000 {
        let d = noise.sample(&mut rng);
        max_abs = max_abs.max(d.x.abs()).max(d.y.abs());
    }
    assert!(max_abs <= 1.5, "max |δ| = {max_abs}");
    // It does spread over the interval (not, e.g., always zero).
    assert!(max_abs > 1.4, "max |δ| = {max_abs}");
}

#[test]
fn gaussian_noise_std_matches_sigma() {
    let sigma_px = 2.0;
    let noise = PixelNoise::Gaussian { sigma_px };
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let n = 20000;
    let samples: Vec<Vec2> = (0..n).map(|_| noise.sample(&mut rng)).collect();
    for axis in 0..2 {
        let mean = samples.iter().map(|s| s[axis]).sum::<Real>() / n as Real;
        let var = samples
            .iter()
            .map(|s| (s[axis] - mean).powi(2))
            .sum::<Real>()
            / (n - 1) as Real;
        let std = var.sqrt();
        assert!(
            (std - sigma_px).abs() < 0.05 * sigma_px,
            "axis {axis}: std {std}"
        );
        assert!(mean.abs() < 0.1, "axis {axis}: mean {mean}");
    }
}

#[test]
fn same_seed_gives_same_noise_samples() {
    for noise in [
        PixelNoise::Gaussian { sigma_px: 1.0 },
        PixelNoise::Uniform { bound_px: 1.0 },
    ] {
        let draw = |seed: u64| -> Vec<Vec2> {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..100).map(|_| noise.sample(&mut rng)).collect()
        };
        assert_eq!(draw(11), draw(11));
        assert_ne!(draw(11), draw(12));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert_eq!(PixelNoise::None.sample(&mut rng), Vec2::zeros());
}

#[test]
fn noise_validate_rejects_negative_or_non_finite_parameters() {
    assert!(PixelNoise::Gaussian { sigma_px: -0.1 }.validate().is_err());
    assert!(PixelNoise::Uniform { bound_px: -1.0 }.validate().is_err());
    assert!(PixelNoise::Gaussian {
        sigma_px: Real::NAN
    }
    .validate()
    .is_err());
    assert!(PixelNoise::Gaussian { sigma_px: 0.5 }.validate().is_ok());
    assert!(PixelNoise::None.validate().is_ok());
}

#[test]
fn intrinsics_validate_rejects_non_positive_focal_length() {
    assert!(intrinsics().validate().is_ok());
    for (fx, fy) in [
        (0.0, 500.0),
        (-1.0, 500.0),
        (500.0, 0.0),
        (Real::NAN, 500.0),
    ] {
        let k = Intrinsics {
            fx_px: fx,
            fy_px: fy,
            ..intrinsics()
        };
        assert!(k.validate().is_err(), "fx = {fx}, fy = {fy}");
    }
}

#[test]
fn sensor_contains_pixel_includes_the_border() {
    let s = sensor();
    assert!(s.contains_pixel(&Vec2::new(0.0, 0.0)));
    assert!(s.contains_pixel(&Vec2::new(640.0, 480.0)));
    assert!(!s.contains_pixel(&Vec2::new(-0.01, 10.0)));
    assert!(!s.contains_pixel(&Vec2::new(10.0, 480.01)));
}
