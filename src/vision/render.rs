//! The rendered camera: the grey-level image of the target's dots, and of the obstacles and
//! arm links in front of them, seen from the *true* camera pose with the *true* intrinsics.
//!
//! # Image model
//!
//! - **Pixels.** Pixel `(x, y)` covers `[x, x + 1) × [y, y + 1)` in the image coordinates of
//!   [`Intrinsics::project`] (`u = fx x/z + cx`), so its centre is at `(x + 0.5, y + 0.5)`
//!   and a dot centred on the projection `u` has its blob centroid at `u`.
//! - **Ideal irradiance.** The ray through an image point `(u, v)` has the camera-frame
//!   direction `d = ((u − cx)/fx, (v − cy)/fy, 1)`, so its time `t` along `d` is the depth
//!   `z` of what it meets. The nearest surface hit (`t > 0`) decides the grey: an occluder
//!   (an obstacle when [`RenderSettings::draw_obstacles`], an arm-link capsule when
//!   [`RenderSettings::draw_links`]) gives [`RenderSettings::occluder_grey`], a disc whose
//!   plane the ray meets inside its radius gives [`RenderSettings::dot_grey`], nothing gives
//!   [`RenderSettings::background_grey`]. A disc's outline is thus exactly its perspective
//!   projection (an ellipse). There is no target plane as a surface: an occluder behind the
//!   target's plane is drawn too. Obstacles are solid (a camera inside one sees only it);
//!   a link capsule that contains the camera centre is skipped, as in
//!   [`crate::camera::visibility`].
//! - **Anti-aliased coverage.** Each pixel evaluates the surface at its 4 corners (shared
//!   with its neighbours) and its centre; when all five agree, the pixel takes that grey,
//!   otherwise the mean over `supersampling × supersampling` sub-sample rays at
//!   `(x + (i + ½)/n, y + (j + ½)/n)`. A sub-pixel move therefore changes the image.
//! - **Optics.** A separable Gaussian blur of σ = [`RenderSettings::blur_sigma_px`] with a
//!   kernel of radius `ceil(3σ)` (normalised taps). The ideal image is defined everywhere,
//!   outside the image bounds too, so a window is blurred from the ideal image on the window
//!   grown by the kernel radius, and its pixels equal the whole frame's exactly.
//! - **Sensor.** Read noise `N(0, σ²)` (σ = [`RenderSettings::read_noise_grey`]) from a
//!   counter-based hash of `(frame_seed, x, y)` (splitmix64), so a pixel's noise does not
//!   depend on which window is read. The hash is a uniform `p` turned into `Φ⁻¹(p)` by a
//!   16 KB table of 2¹² equiprobable bins (linear within a bin, exact in the two outer bins,
//!   so the tails are whole): a lookup instead of a Box–Muller draw, which cost most of a
//!   window's time. Then clipping to
//!   `[0, saturation_grey]` and rounding to 8 bits (half up).
//!
//! # Evaluation
//!
//! A [`RenderedFrame`] is lazy: [`Frame::read`] renders only the window asked for, tile by
//! tile (at most [`TILE_PX`] pixels a side). Each disc and occluder carries a conservative
//! bounding box of its projection; a tile's ray tests involve only those that overlap it
//! (grown by the kernel radius), and a tile with none is the blurred background plus noise
//! without any ray cast. The buffers live in the frame and are reused from read to read.
//!
//! Inside a tile, every shortcut gives the same bits as the direct computation:
//! - **Rows.** A row whose only geometry is one bounded disc is labelled by spans: the
//!   points whose ray slope lies in the disc's chord form one run, found with the same
//!   comparisons as the ray test. Other rows are tested point by point.
//! - **Blur.** Each row of the ideal image keeps the span of columns that differ from the
//!   background. Outside the spans the blur is the blurred background's, computed with the
//!   same sums in the same order; only the outputs whose taps reach a span are convolved.
//! - **Sensor.** The 8-bit level does not decrease with the draw, so a noise bin whose two
//!   extreme draws give one level gives it for every draw. A pixel at the blurred
//!   background's irradiance takes its level from a 4096-entry table per bin (cached per
//!   thread for the settings); a mixed bin (about 12 for σ = 1.5) takes the full path.

use super::{Frame, Rect};
use crate::camera::{Intrinsics, LinkCapsule, Obstacle, ObstacleShape};
use crate::math::{Iso3, Vec3};
use std::cell::RefCell;
use std::sync::Arc;

/// Side of the square tiles a window is rendered in, pixels.
pub const TILE_PX: u32 = 128;

/// Largest [`RenderSettings::blur_sigma_px`].
const MAX_BLUR_SIGMA_PX: f64 = 20.0;
/// Largest [`RenderSettings::read_noise_grey`].
const MAX_READ_NOISE_GREY: f64 = 50.0;
/// Largest [`RenderSettings::supersampling`].
const MAX_SUPERSAMPLING: u32 = 16;
/// Margin added on every side of a projected bounding box, pixels (covers the f32 ray casts).
const BOX_MARGIN_PX: f64 = 1.0;
/// Depth under which a bounding box is taken to reach the camera plane (then it covers the
/// whole image), metres.
const NEAR_DEPTH_M: f64 = 1e-9;

/// `[camera.render]`: how the rendered camera draws what it sees.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderSettings {
    /// Radius of each target point's dark disc, metres (> 0). Default 0.004 (≈ 13 px on
    /// `han2024_2dof`: f = 1600 px, depth ≈ 0.5 m).
    pub dot_radius_m: f64,
    /// Grey level of the backdrop (the target plane and beyond), 0–255. Default 200.
    pub background_grey: f64,
    /// Grey level of a dot, 0–255, at least 1 away from the background. Default 40.
    pub dot_grey: f64,
    /// Grey level of obstacles and arm links, 0–255. Default 110.
    pub occluder_grey: f64,
    /// Gaussian blur σ of the optics, pixels, 0–20 (0: none). Default 0.7.
    pub blur_sigma_px: f64,
    /// Read-noise σ, grey levels, 0–50 (0: none). Default 1.5.
    pub read_noise_grey: f64,
    /// Level the sensor clips above (it clips below 0 too) before quantising to 8 bits,
    /// 1–255. Default 255.
    pub saturation_grey: f64,
    /// Sub-samples per pixel side where a pixel straddles an edge, 1–16. Default 4.
    pub supersampling: u32,
    /// Whether obstacles are drawn. Default true.
    pub draw_obstacles: bool,
    /// Whether arm links are drawn. Default true.
    pub draw_links: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            dot_radius_m: 0.004,
            background_grey: 200.0,
            dot_grey: 40.0,
            occluder_grey: 110.0,
            blur_sigma_px: 0.7,
            read_noise_grey: 1.5,
            saturation_grey: 255.0,
            supersampling: 4,
            draw_obstacles: true,
            draw_links: true,
        }
    }
}

/// `Err` naming `camera.render.<key>` unless `value` is finite and in `[min, max]`.
fn check_range(key: &str, value: f64, min: f64, max: f64) -> Result<(), String> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(format!(
            "`camera.render.{key}` must be finite and in [{min}, {max}], got {value}"
        ))
    }
}

impl RenderSettings {
    /// Checks every value's range; the message names the key as `camera.render.<key>`.
    pub fn validate(&self) -> Result<(), String> {
        let r = self.dot_radius_m;
        if !(r.is_finite() && r > 0.0) {
            return Err(format!(
                "`camera.render.dot_radius_m` must be finite and > 0, got {r}"
            ));
        }
        check_range("background_grey", self.background_grey, 0.0, 255.0)?;
        check_range("dot_grey", self.dot_grey, 0.0, 255.0)?;
        check_range("occluder_grey", self.occluder_grey, 0.0, 255.0)?;
        let contrast = self.background_grey - self.dot_grey;
        if contrast.abs() < 1.0 {
            return Err(format!(
                "`camera.render.dot_grey` ({}) must differ from `camera.render.background_grey` \
                 ({}) by at least 1 grey level (the dots would not show)",
                self.dot_grey, self.background_grey
            ));
        }
        check_range("blur_sigma_px", self.blur_sigma_px, 0.0, MAX_BLUR_SIGMA_PX)?;
        check_range(
            "read_noise_grey",
            self.read_noise_grey,
            0.0,
            MAX_READ_NOISE_GREY,
        )?;
        check_range("saturation_grey", self.saturation_grey, 1.0, 255.0)?;
        if !(1..=MAX_SUPERSAMPLING).contains(&self.supersampling) {
            return Err(format!(
                "`camera.render.supersampling` must be in [1, {MAX_SUPERSAMPLING}], got {}",
                self.supersampling
            ));
        }
        Ok(())
    }

    /// Radius of the blur kernel, pixels: `ceil(3σ)` (0 without blur).
    pub fn blur_radius_px(&self) -> u32 {
        (3.0 * self.blur_sigma_px.max(0.0)).ceil() as u32
    }

    /// The normalised Gaussian taps `w[−R..=R]` (`[1]` without blur).
    fn blur_kernel(&self) -> Vec<f64> {
        let radius = self.blur_radius_px() as i64;
        if radius == 0 {
            return vec![1.0];
        }
        let two_var = 2.0 * self.blur_sigma_px * self.blur_sigma_px;
        let taps: Vec<f64> = (-radius..=radius)
            .map(|k| (-((k * k) as f64) / two_var).exp())
            .collect();
        let sum: f64 = taps.iter().sum();
        taps.iter().map(|w| w / sum).collect()
    }
}

/// A disc on the target, in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    /// Centre, camera frame, metres.
    pub centre_camera_m: Vec3,
    /// Unit normal of the disc's plane, camera frame (either side).
    pub normal_camera: Vec3,
    /// Radius, metres.
    pub radius_m: f64,
}

/// What one frame shows: everything seen by the TRUE camera with the true intrinsics.
#[derive(Debug, Clone)]
pub struct View<'a> {
    /// True intrinsics.
    pub intrinsics: Intrinsics,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// True pose of the camera in the world.
    pub world_from_camera: Iso3,
    /// The camera's near clipping distance, metres (> 0): the parts of obstacles and links
    /// closer than it along the optical axis are not drawn (a solid cut by it shows its
    /// cut), as in every rasteriser; so a link beside the camera does not cover the frame.
    pub near_m: f64,
    /// The target's dots, camera frame.
    pub discs: Vec<Disc>,
    /// Obstacles, world frame (drawn when [`RenderSettings::draw_obstacles`]).
    pub obstacles: &'a [Obstacle],
    /// Arm-link capsules, world frame (drawn when [`RenderSettings::draw_links`]; one that
    /// contains the camera centre is skipped).
    pub links: Vec<LinkCapsule>,
}

/// A conservative bounding box of a projection, image coordinates.
#[derive(Debug, Clone, Copy)]
struct PixelBox {
    u_min: f64,
    u_max: f64,
    v_min: f64,
    v_max: f64,
}

impl PixelBox {
    const EVERYWHERE: PixelBox = PixelBox {
        u_min: f64::NEG_INFINITY,
        u_max: f64::INFINITY,
        v_min: f64::NEG_INFINITY,
        v_max: f64::INFINITY,
    };

    /// The box of the projection of the camera-frame box `[lo, hi]`; `None` when it lies
    /// behind the camera (no ray with `t > 0` meets it).
    fn of_camera_box(intrinsics: &Intrinsics, lo: &Vec3, hi: &Vec3) -> Option<Self> {
        if hi.z.is_nan() || hi.z <= 0.0 {
            return None;
        }
        if lo.z <= NEAR_DEPTH_M || !(lo.iter().chain(hi.iter())).all(|c| c.is_finite()) {
            return Some(Self::EVERYWHERE);
        }
        // On a box with z > 0, x/z is extreme at the corners.
        let ratio_range = |l: f64, h: f64| ((l / lo.z).min(l / hi.z), (h / lo.z).max(h / hi.z));
        let (x_min, x_max) = ratio_range(lo.x, hi.x);
        let (y_min, y_max) = ratio_range(lo.y, hi.y);
        Some(Self {
            u_min: intrinsics.fx_px * x_min + intrinsics.cx_px - BOX_MARGIN_PX,
            u_max: intrinsics.fx_px * x_max + intrinsics.cx_px + BOX_MARGIN_PX,
            v_min: intrinsics.fy_px * y_min + intrinsics.cy_px - BOX_MARGIN_PX,
            v_max: intrinsics.fy_px * y_max + intrinsics.cy_px + BOX_MARGIN_PX,
        })
    }

    /// Whether the box overlaps `[u0, u1] × [v0, v1]`.
    fn overlaps(&self, (u0, u1): (f64, f64), (v0, v1): (f64, f64)) -> bool {
        self.u_max >= u0 && self.u_min <= u1 && self.v_max >= v0 && self.v_min <= v1
    }

    fn contains(&self, u: f64, v: f64) -> bool {
        u >= self.u_min && u <= self.u_max && v >= self.v_min && v <= self.v_max
    }
}

/// A disc ready for ray tests.
#[derive(Debug, Clone)]
struct DiscGeometry {
    normal_camera: Vec3,
    /// `n · c`.
    normal_dot_centre_m: f64,
    /// The cone of the rays through the disc, `[m00, 2m01, m11, 2m02, 2m12, m22]`.
    cone: [f64; 6],
    /// Whether the image is an ellipse, so that each row meets it in one chord
    /// ([`DiscGeometry::chord`]); otherwise rays are tested one by one.
    bounded: bool,
    bounds: PixelBox,
}

/// The cone of the rays `t d` that meet the disc of centre `c`, unit normal `n` and radius
/// `r`: with `t = (n·c)/(n·d)`, `|t d − c|² ≤ r²` times `(n·d)²` is `dᵀ M d ≤ 0` with
/// `A = (n·c) I − c nᵀ` and `M = AᵀA − r² n nᵀ`; returned as `[m00, 2m01, m11, 2m02, 2m12,
/// m22]` (symmetric `M`, `d.z = 1`).
fn disc_cone(centre: &Vec3, normal: &Vec3, radius_m: f64) -> [f64; 6] {
    let a = nalgebra::Matrix3::identity() * normal.dot(centre) - centre * normal.transpose();
    let m = a.transpose() * a - normal * normal.transpose() * (radius_m * radius_m);
    [
        m[(0, 0)],
        2.0 * m[(0, 1)],
        m[(1, 1)],
        2.0 * m[(0, 2)],
        2.0 * m[(1, 2)],
        m[(2, 2)],
    ]
}

impl DiscGeometry {
    /// `None` for a degenerate disc or one behind the camera.
    fn new(disc: &Disc, intrinsics: &Intrinsics) -> Option<Self> {
        let norm = disc.normal_camera.norm();
        let r = disc.radius_m;
        if !(norm > 0.0 && norm.is_finite() && r > 0.0 && r.is_finite()) {
            return None;
        }
        let normal_camera = disc.normal_camera / norm;
        let c = disc.centre_camera_m;
        // Half extents of the disc's axis-aligned box: r √(1 − n_i²).
        let half = normal_camera.map(|n| r * (1.0 - n * n).max(0.0).sqrt());
        let bounds = PixelBox::of_camera_box(intrinsics, &(c - half), &(c + half))?;
        let cone = disc_cone(&c, &normal_camera, r);
        // An ellipse: the disc wholly in front of the camera (then a ray in the cone meets
        // the disc, not its mirror behind the camera) and a row's chord an interval.
        let bounded = bounds.u_min.is_finite() && cone[0] > 0.0;
        Some(Self {
            normal_camera,
            bounded,
            normal_dot_centre_m: normal_camera.dot(&c),
            cone,
            bounds,
        })
    }

    /// `(n·c, n·d)` when the ray `t d` (`d.z = 1`) meets the disc, at `t = (n·c)/(n·d)`:
    /// on the disc's side of the camera (`(n·c)(n·d) > 0`) and inside the cone
    /// `dᵀ M d ≤ 0` (see [`disc_cone`]).
    fn hit_fraction(&self, dir: &Vec3) -> Option<(f64, f64)> {
        let n_dot_d = self.normal_camera.dot(dir);
        let n_dot_c = self.normal_dot_centre_m;
        let same_side = n_dot_c * n_dot_d;
        if same_side.is_nan() || same_side <= 0.0 {
            return None;
        }
        let [m00, m01_2, m11, m02_2, m12_2, m22] = self.cone;
        let (x, y) = (dir.x, dir.y);
        let q = x * (m00 * x + m01_2 * y + m02_2) + y * (m11 * y + m12_2) + m22;
        (q <= 0.0).then_some((n_dot_c, n_dot_d))
    }

    /// For a bounded disc, the chord `[x_min, x_max]` of ray slopes `x = d.x` whose rays
    /// meet it on the row of slope `y = d.y` (the roots of `dᵀ M d = 0` in `x`); `None`
    /// when the row misses it.
    fn chord(&self, y: f64) -> Option<(f64, f64)> {
        let [m00, m01_2, m11, m02_2, m12_2, m22] = self.cone;
        let b = m01_2 * y + m02_2;
        let c = y * (m11 * y + m12_2) + m22;
        let discriminant = b * b - 4.0 * m00 * c;
        if discriminant.is_nan() || discriminant < 0.0 {
            return None;
        }
        let root = discriminant.sqrt();
        Some(((-b - root) / (2.0 * m00), (-b + root) / (2.0 * m00)))
    }

    /// Depth of the hit of the ray of slopes `(x, y)`.
    fn depth(&self, x: f64, y: f64) -> f64 {
        let n = &self.normal_camera;
        self.normal_dot_centre_m / (n.x * x + n.y * y + n.z)
    }
}

/// What an occluder is.
#[derive(Debug, Clone)]
enum OccluderShape<'a> {
    /// An obstacle, with the camera's pose in its frame.
    Obstacle {
        shape: &'a ObstacleShape,
        obstacle_from_camera: Iso3,
    },
    /// An arm link, world frame.
    Link(LinkCapsule),
}

/// An occluder ready for ray tests.
#[derive(Debug, Clone)]
struct Occluder<'a> {
    shape: OccluderShape<'a>,
    bounds: PixelBox,
}

impl Occluder<'_> {
    /// First hit time (depth) of the ray `t d` (camera frame), `near ≤ t ≤ max_t`: the
    /// ray starts at the near plane (solid shapes: a ray starting inside hits at once).
    fn hit(&self, frame: &RenderedFrame, dir_camera: &Vec3, max_t: f64) -> Option<f64> {
        let near = frame.near_m;
        if max_t < near {
            return None;
        }
        let start_camera = dir_camera * near;
        let t = match &self.shape {
            OccluderShape::Obstacle {
                shape,
                obstacle_from_camera,
            } => shape.time_of_impact_local(
                &(obstacle_from_camera * nalgebra::Point3::from(start_camera)).coords,
                &(obstacle_from_camera.rotation * dir_camera),
                max_t - near,
            ),
            OccluderShape::Link(link) => link.time_of_impact(
                &(frame.world_from_camera * nalgebra::Point3::from(start_camera)).coords,
                &(frame.world_from_camera.rotation * dir_camera),
                max_t - near,
            ),
        };
        t.map(|t| t + near)
    }
}

/// The label of the ray of slope `x` on a row whose only geometry is the chord
/// `[x_min, x_max]` of one disc (what [`RenderedFrame::surface_at`] finds there).
#[inline(always)]
fn chord_label(x: f64, (x_min, x_max): (f64, f64)) -> u8 {
    if x >= x_min && x <= x_max {
        DOT
    } else {
        BACKGROUND
    }
}

/// Surface labels of an evaluated point (index into the grey levels).
const BACKGROUND: u8 = 0;
const DOT: u8 = 1;
const OCCLUDER: u8 = 2;

/// Indices of the discs and occluders a ray test involves.
#[derive(Debug, Default)]
struct Active {
    discs: Vec<usize>,
    occluders: Vec<usize>,
}

impl Active {
    fn is_empty(&self) -> bool {
        self.discs.is_empty() && self.occluders.is_empty()
    }
}

/// A disc on a row: its chord there (bounded discs), or `None` to test rays one by one.
#[derive(Debug, Clone, Copy)]
struct RowDisc {
    index: usize,
    chord: Option<(f64, f64)>,
}

/// The geometry that may show on one row `v` of image points.
#[derive(Debug, Default)]
struct Row {
    /// The row, image coordinates.
    v: f64,
    /// The row's ray slope `d.y`.
    slope_y: f64,
    discs: Vec<RowDisc>,
    occluders: Vec<usize>,
    /// The chord, slopes `[x_min, x_max]`, when it is all the row holds: no occluder and
    /// one bounded disc, so a point is a dot exactly when its slope lies in the chord (see
    /// [`RenderedFrame::surface_at`]).
    lone_chord: Option<(f64, f64)>,
    /// Whether the row holds nothing.
    empty: bool,
}

impl Row {
    fn is_empty(&self) -> bool {
        self.empty
    }

    /// Whether a point's label follows from its slope alone: the row holds nothing, or one
    /// chord and nothing else.
    fn is_simple(&self) -> bool {
        self.empty || self.lone_chord.is_some()
    }

    /// The part of `from` that may show on the row `v`, with the bounded discs' chords
    /// (the discs the row misses dropped).
    fn fill(&mut self, from: &Active, frame: &RenderedFrame, v: f64) {
        let on_row = |b: &PixelBox| b.v_min <= v && v <= b.v_max;
        self.v = v;
        self.slope_y = (v - frame.intrinsics.cy_px) * frame.inv_focal_px.1;
        self.discs.clear();
        for &index in &from.discs {
            let disc = &frame.discs[index];
            if !on_row(&disc.bounds) {
                continue;
            }
            if !disc.bounded {
                self.discs.push(RowDisc { index, chord: None });
            } else if let Some(chord) = disc.chord(self.slope_y) {
                let chord = Some(chord);
                self.discs.push(RowDisc { index, chord });
            }
        }
        self.occluders.clear();
        let occluders = from.occluders.iter().copied();
        self.occluders
            .extend(occluders.filter(|&i| on_row(&frame.occluders[i].bounds)));
        self.empty = self.discs.is_empty() && self.occluders.is_empty();
        self.lone_chord = match self.discs[..] {
            [RowDisc { chord, .. }] if self.occluders.is_empty() => chord,
            _ => None,
        };
    }
}

/// Columns `[start, end)` of a row (empty when `start ≥ end`).
type Span = (usize, usize);

/// The empty span, the neutral element of [`span_hull`].
const EMPTY_SPAN: Span = (usize::MAX, 0);

/// Grows `buffer` to at least `len` values (its old values stay: each use writes what it
/// reads).
fn ensure_len(buffer: &mut Vec<f64>, len: usize) {
    if buffer.len() < len {
        buffer.resize(len, 0.0);
    }
}

/// The smallest span holding `a` and `b`.
fn span_hull(a: Span, b: Span) -> Span {
    (a.0.min(b.0), a.1.max(b.1))
}

/// The buffers of one tile, reused.
#[derive(Debug, Default)]
struct Scratch {
    /// The geometry that may show in the tile.
    active: Active,
    /// Of which, the geometry that may show on the row being evaluated.
    row: Row,
    /// The sub-sample rows of the pixel row being evaluated (filled on its first pixel
    /// that needs them).
    sub_rows: Vec<Row>,
    /// Corner labels of the grown tile: a row of background labels, then the rows that
    /// meet geometry, `gw + 1` each.
    corner_labels: Vec<u8>,
    /// Per corner row of the grown tile, `gh + 1`: where its labels start in
    /// `corner_labels` (0, the background row, for a row that meets no geometry).
    corner_rows: Vec<usize>,
    /// Centre labels of the pixel row being evaluated, `gw` (rows with chords only).
    centre_labels: Vec<u8>,
    /// Per row of the ideal image, the columns that may differ from the background, `gh`
    /// (outside them the blur is the blurred background's, computed with the same sums:
    /// skipped, the result is the same).
    ideal_spans: Vec<Span>,
    /// Ideal image of the grown tile, `gw × gh` (at least; a row with an empty span is not
    /// written and not read).
    ideal: Vec<f64>,
    /// Per row of `horizontal`, the columns that may differ from the horizontally blurred
    /// background, `gh`.
    horizontal_spans: Vec<Span>,
    /// Horizontally blurred, `tw × gh` (at least; written where the vertical pass reads).
    horizontal: Vec<f64>,
    /// Per row of `blurred`, the columns that may differ from the blurred background, `th`.
    blurred_spans: Vec<Span>,
    /// Blurred, `tw × th` (at least; only the spans are written and read).
    blurred: Vec<f64>,
}

/// A frame, evaluated lazily window by window: see the module documentation.
#[derive(Debug)]
pub struct RenderedFrame<'a> {
    settings: &'a RenderSettings,
    intrinsics: Intrinsics,
    /// `(1/fx, 1/fy)`, 1/px.
    inv_focal_px: (f64, f64),
    width_px: u32,
    height_px: u32,
    world_from_camera: Iso3,
    /// Near clipping distance of the occluders, metres.
    near_m: f64,
    discs: Vec<DiscGeometry>,
    occluders: Vec<Occluder<'a>>,
    /// splitmix64 of the frame's seed, the base of its pixels' noise hashes.
    seed_hash: u64,
    /// Grey level per surface label.
    greys: [f64; 3],
    blur_kernel: Vec<f64>,
    /// What the blur makes of a background-only neighbourhood (same sums, same order).
    blurred_background: f64,
    /// What the horizontal blur makes of a background-only row (same sums, same order).
    horizontal_background: f64,
    /// The sensor's levels of [`RenderedFrame::blurred_background`] per noise bin (`None`
    /// without read noise).
    background_levels: Option<Arc<ExposedLevels>>,
    scratch: RefCell<Scratch>,
}

/// The frame that `view` shows, drawn with `settings` (which [`RenderSettings::validate`]
/// accepts) and read noise seeded by `frame_seed`. Cheap: pixels are computed when read.
pub fn render<'a>(
    settings: &'a RenderSettings,
    view: View<'a>,
    frame_seed: u64,
) -> RenderedFrame<'a> {
    let intrinsics = view.intrinsics;
    let discs = view
        .discs
        .iter()
        .filter_map(|disc| DiscGeometry::new(disc, &intrinsics))
        .collect();
    let occluders = prepare_occluders(settings, &view);
    let blur_kernel = settings.blur_kernel();
    let blurred_background = blur_constant(&blur_kernel, settings.background_grey);
    let horizontal_background = blur_kernel
        .iter()
        .fold(0.0, |sum, w| sum + w * settings.background_grey);
    let background_levels = (settings.read_noise_grey > 0.0).then(|| {
        ExposedLevels::cached(
            blurred_background,
            settings.read_noise_grey,
            settings.saturation_grey,
        )
    });
    RenderedFrame {
        settings,
        intrinsics,
        inv_focal_px: (1.0 / intrinsics.fx_px, 1.0 / intrinsics.fy_px),
        width_px: view.width_px,
        height_px: view.height_px,
        world_from_camera: view.world_from_camera,
        near_m: view.near_m,
        discs,
        occluders,
        seed_hash: splitmix64(frame_seed),
        greys: [
            settings.background_grey,
            settings.dot_grey,
            settings.occluder_grey,
        ],
        blur_kernel,
        blurred_background,
        horizontal_background,
        background_levels,
        scratch: RefCell::new(Scratch::default()),
    }
}

/// The drawn obstacles and links of `view`, with their projected bounds.
fn prepare_occluders<'a>(settings: &RenderSettings, view: &View<'a>) -> Vec<Occluder<'a>> {
    let camera_from_world = view.world_from_camera.inverse();
    let centre_world = view.world_from_camera.translation.vector;
    let mut occluders = Vec::new();
    if settings.draw_obstacles {
        for obstacle in view.obstacles {
            let camera_from_obstacle = camera_from_world * obstacle.world_from_obstacle;
            let centre = camera_from_obstacle.translation.vector;
            let half = obstacle_half_extents_camera(&obstacle.shape, &camera_from_obstacle);
            let (lo, hi) = (centre - half, centre + half);
            if let Some(bounds) = occluder_box(view, lo, hi) {
                occluders.push(Occluder {
                    shape: OccluderShape::Obstacle {
                        shape: &obstacle.shape,
                        obstacle_from_camera: camera_from_obstacle.inverse(),
                    },
                    bounds,
                });
            }
        }
    }
    if settings.draw_links {
        for link in &view.links {
            if link.contains_point(&centre_world) {
                continue;
            }
            let a = camera_from_world * nalgebra::Point3::from(link.a_world);
            let b = camera_from_world * nalgebra::Point3::from(link.b_world);
            let r = Vec3::repeat(link.radius_m);
            let lo = a.coords.inf(&b.coords) - r;
            let hi = a.coords.sup(&b.coords) + r;
            if let Some(bounds) = occluder_box(view, lo, hi) {
                occluders.push(Occluder {
                    shape: OccluderShape::Link(link.clone()),
                    bounds,
                });
            }
        }
    }
    occluders
}

/// The pixels an occluder inside the camera-frame box `lo..hi` may cover once clipped at the
/// near plane; `None` when it lies wholly before it.
fn occluder_box(view: &View, mut lo: Vec3, hi: Vec3) -> Option<PixelBox> {
    if hi.z.is_nan() || hi.z < view.near_m {
        return None;
    }
    lo.z = lo.z.max(view.near_m);
    PixelBox::of_camera_box(&view.intrinsics, &lo, &hi)
}

/// Half extents of a camera-frame axis-aligned box around an obstacle, metres.
fn obstacle_half_extents_camera(shape: &ObstacleShape, camera_from_obstacle: &Iso3) -> Vec3 {
    let rotation = camera_from_obstacle.rotation.to_rotation_matrix();
    let abs_rotation = rotation.matrix().abs();
    match shape {
        ObstacleShape::Cuboid { half_extents_m } => abs_rotation * half_extents_m,
        ObstacleShape::Capsule {
            half_height_m,
            radius_m,
        } => abs_rotation.column(2) * *half_height_m + Vec3::repeat(*radius_m),
        ObstacleShape::Ball { .. } => Vec3::repeat(shape.bounding_radius_m()),
    }
}

/// The separable blur of a constant image of level `level`, with the blur's own sums.
fn blur_constant(kernel: &[f64], level: f64) -> f64 {
    let horizontal = kernel.iter().fold(0.0, |sum, w| sum + w * level);
    kernel.iter().fold(0.0, |sum, w| sum + w * horizontal)
}

/// `out[i] = Σ_k kernel[k] · input(k, i)`, summed from 0 in tap order for every pixel (as
/// [`blur_constant`]), four pixels at a time in registers.
#[inline(always)]
fn convolve_row(kernel: &[f64], input: impl Fn(usize, usize) -> f64, out: &mut [f64]) {
    const LANES: usize = 4;
    let mut chunks = out.chunks_exact_mut(LANES);
    let mut i0 = 0;
    for chunk in &mut chunks {
        let mut sums = [0.0; LANES];
        for (k, w) in kernel.iter().enumerate() {
            for (l, sum) in sums.iter_mut().enumerate() {
                *sum += w * input(k, i0 + l);
            }
        }
        chunk.copy_from_slice(&sums);
        i0 += LANES;
    }
    for (l, out) in chunks.into_remainder().iter_mut().enumerate() {
        *out = kernel
            .iter()
            .enumerate()
            .fold(0.0, |sum, (k, w)| sum + w * input(k, i0 + l));
    }
}

/// splitmix64's finaliser.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// log2 of the number of equiprobable bins of the read-noise table.
const NOISE_TABLE_BITS: u32 = 12;

/// `Φ⁻¹(k/N)` for `k = 1..N − 1`, `N = 2^12` (entries 0 and `N`, ±∞, unused): 16 KB, so
/// it stays in the L1 cache.
fn noise_table() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1usize << NOISE_TABLE_BITS;
        (0..=n)
            .map(|k| match k {
                0 => f32::NEG_INFINITY,
                k if k == n => f32::INFINITY,
                k => inverse_normal_cdf(k as f64 / n as f64) as f32,
            })
            .collect()
    })
}

/// Φ⁻¹(p) for `p ∈ (0, 1)`, Acklam's rational approximation (absolute error < 2e-5 over the
/// table's quantiles: negligible against a grey level).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.5496710102437,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - P_LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// The hash of pixel `(x, y)` in the frame whose seed hashes to `seed_hash`: its noise's
/// source (see [`noise_of_hash`]).
#[inline(always)]
fn pixel_hash(seed_hash: u64, x: u32, y: u32) -> u64 {
    let key = (u64::from(y) << 32) | u64::from(x);
    splitmix64(seed_hash ^ key)
}

/// Bits of a pixel hash that place the draw within its bin.
const FRACTION_BITS: u32 = 40;

/// The noise table's bin of a pixel hash (its top [`NOISE_TABLE_BITS`] bits).
#[inline(always)]
fn noise_bin(hash: u64) -> usize {
    (hash >> (64 - NOISE_TABLE_BITS)) as usize
}

/// The standard normal draw of bin `bin` at the fraction bits `fraction_bits` (the low
/// [`FRACTION_BITS`] bits of a pixel hash): `Φ⁻¹(p)` of the uniform `p`, linear within the
/// bin, exact in the two outer bins. For a fixed inner bin it does not decrease as
/// `fraction_bits` grows (every step is a monotone floating-point operation).
#[inline(always)]
fn bin_noise(table: &[f32], bin: usize, fraction_bits: u64) -> f64 {
    let fraction = (fraction_bits as f64 + 0.5) * (1.0 / (1u64 << FRACTION_BITS) as f64);
    if bin == 0 || bin + 1 == 1 << NOISE_TABLE_BITS {
        let p = (bin as f64 + fraction) / f64::from(1u32 << NOISE_TABLE_BITS);
        return inverse_normal_cdf(p);
    }
    let (lo, hi) = (f64::from(table[bin]), f64::from(table[bin + 1]));
    lo + fraction * (hi - lo)
}

/// The standard normal draw of a pixel hash (see [`bin_noise`]).
#[inline(always)]
fn noise_of_hash(table: &[f32], hash: u64) -> f64 {
    bin_noise(table, noise_bin(hash), hash & ((1 << FRACTION_BITS) - 1))
}

/// The standard normal read-noise draw of pixel `(x, y)` in the frame whose seed hashes to
/// `seed_hash`: `Φ⁻¹(p)` of a uniform `p` from the pixel's hash (the inverse CDF linear
/// within each of the table's 2¹² equiprobable bins, exact in the two outer bins, so the
/// tails are whole).
#[cfg(test)]
fn pixel_noise(table: &[f32], seed_hash: u64, x: u32, y: u32) -> f64 {
    noise_of_hash(table, pixel_hash(seed_hash, x, y))
}

/// The sensor's 8-bit level of `irradiance_grey` plus `noise_grey`: clipped to
/// `[0, saturation_grey]`, rounded half up. Does not decrease as either input grows.
#[inline(always)]
fn quantise(irradiance_grey: f64, noise_grey: f64, saturation_grey: f64) -> u8 {
    // ≥ 0, so truncating after + ½ rounds (half up); cheaper than `round`.
    ((irradiance_grey + noise_grey).clamp(0.0, saturation_grey) + 0.5) as u8
}

/// Marks a bin of [`ExposedLevels`] whose draws give more than one level.
const MIXED_BIN: u16 = u16::MAX;

/// The sensor's level, per noise bin, of one irradiance: what [`quantise`] makes of it plus
/// `σ ·` each draw of the bin, when every draw of the bin gives the same level (the bin's
/// two extreme draws agree, and the level does not decrease with the draw); otherwise
/// [`MIXED_BIN`]. The two outer bins are always mixed. For σ = 1.5 about 12 of the 4096
/// bins are mixed, so a pixel at that irradiance takes its level from its hash's bin.
#[derive(Debug)]
struct ExposedLevels {
    /// `(irradiance, σ, saturation)` as bits: what the levels were computed for.
    key: [u64; 3],
    levels: Box<[u16; 1 << NOISE_TABLE_BITS]>,
}

impl ExposedLevels {
    fn new(irradiance_grey: f64, sigma_grey: f64, saturation_grey: f64) -> Self {
        let table = noise_table();
        let bins = 1usize << NOISE_TABLE_BITS;
        let levels = (0..bins)
            .map(|bin| {
                if bin == 0 || bin + 1 == bins {
                    return MIXED_BIN;
                }
                let level = |fraction_bits| {
                    let noise = sigma_grey * bin_noise(table, bin, fraction_bits);
                    quantise(irradiance_grey, noise, saturation_grey)
                };
                let (lo, hi) = (level(0), level((1 << FRACTION_BITS) - 1));
                if lo == hi {
                    u16::from(lo)
                } else {
                    MIXED_BIN
                }
            })
            .collect::<Box<[u16]>>()
            .try_into()
            .expect("one level per bin");
        Self {
            key: [
                irradiance_grey.to_bits(),
                sigma_grey.to_bits(),
                saturation_grey.to_bits(),
            ],
            levels,
        }
    }

    /// The levels of `irradiance_grey` with read noise `sigma_grey` (> 0), from a cache of
    /// the last ones this thread computed (a run's frames share their settings).
    fn cached(irradiance_grey: f64, sigma_grey: f64, saturation_grey: f64) -> Arc<Self> {
        thread_local! {
            static LAST: RefCell<Option<Arc<ExposedLevels>>> = const { RefCell::new(None) };
        }
        let key = [
            irradiance_grey.to_bits(),
            sigma_grey.to_bits(),
            saturation_grey.to_bits(),
        ];
        LAST.with(|last| {
            let mut last = last.borrow_mut();
            match &*last {
                Some(levels) if levels.key == key => levels.clone(),
                _ => {
                    let levels = Arc::new(Self::new(irradiance_grey, sigma_grey, saturation_grey));
                    *last = Some(levels.clone());
                    levels
                }
            }
        })
    }
}

impl RenderedFrame<'_> {
    /// The settings it is drawn with.
    pub fn settings(&self) -> &RenderSettings {
        self.settings
    }

    /// The ray slope `d.x` of image abscissa `u`.
    #[inline(always)]
    fn slope_x(&self, u: f64) -> f64 {
        (u - self.intrinsics.cx_px) * self.inv_focal_px.0
    }

    /// Appends to `labels` the surface labels of the `count` image points
    /// `u = (gx0 + i) + offset` (`i = 0..count`) of `row`: the same as [`Self::surface_at`]
    /// at each. A simple row ([`Row::is_simple`]) is labelled by spans: `slope_x` does not
    /// decrease with `u` (fx > 0, which the scene checks), so the points whose slope lies in
    /// the chord are a run of `i`, found by testing `slope_x` itself with the comparisons of
    /// `surface_at`.
    fn push_labels(
        &self,
        row: &Row,
        (gx0, offset): (i64, f64),
        count: usize,
        labels: &mut Vec<u8>,
    ) {
        let u = |i: usize| (gx0 + i as i64) as f64 + offset;
        let start = labels.len();
        if row.is_empty() {
            labels.resize(start + count, BACKGROUND);
            return;
        }
        let Some((x_min, x_max)) = row.lone_chord.filter(|_| self.inv_focal_px.0 > 0.0) else {
            labels.extend((0..count).map(|i| self.surface_at(u(i), row)));
            return;
        };
        labels.resize(start + count, BACKGROUND);
        // Where slope x_edge falls among the points (a guess: the search is exact).
        let guess = |x_edge: f64| {
            let u_edge = x_edge * self.intrinsics.fx_px + self.intrinsics.cx_px;
            let i = (u_edge - offset - gx0 as f64).ceil();
            i.max(0.0).min(count as f64) as usize
        };
        let lo = first_true(guess(x_min), count, |i| self.slope_x(u(i)) >= x_min);
        let hi = first_true(guess(x_max), count, |i| self.slope_x(u(i)) > x_max);
        if lo < hi {
            labels[start + lo..start + hi].fill(DOT);
        }
    }

    /// Surface label of the ray through image point `(u, row.v)`, among the geometry of
    /// `row`.
    fn surface_at(&self, u: f64, row: &Row) -> u8 {
        let x = self.slope_x(u);
        // One chord alone: the loop below returns a dot on a hit, the background otherwise.
        if let Some(chord) = row.lone_chord {
            return chord_label(x, chord);
        }
        let dir = Vec3::new(x, row.slope_y, 1.0);
        let alone = row.discs.len() + row.occluders.len() == 1;
        let mut nearest_t = f64::INFINITY;
        let mut label = BACKGROUND;
        for row_disc in &row.discs {
            let disc = &self.discs[row_disc.index];
            let hit = match row_disc.chord {
                Some((x_min, x_max)) => x >= x_min && x <= x_max,
                None => disc.bounds.contains(u, row.v) && disc.hit_fraction(&dir).is_some(),
            };
            if hit {
                if alone {
                    return DOT;
                }
                let t = disc.depth(x, row.slope_y);
                if t < nearest_t {
                    nearest_t = t;
                    label = DOT;
                }
            }
        }
        for occluder in row.occluders.iter().map(|&i| &self.occluders[i]) {
            if occluder.bounds.contains(u, row.v) {
                let max_t = nearest_t.min(f64::from(f32::MAX));
                if let Some(t) = occluder.hit(self, &dir, max_t) {
                    if t <= nearest_t {
                        nearest_t = t;
                        label = OCCLUDER;
                    }
                }
            }
        }
        label
    }

    /// Mean grey over the `n × n` sub-samples of pixel `(x, y)`, with `sub_rows` its `n`
    /// sub-sample rows.
    fn supersampled_grey(&self, x: i64, sub_rows: &[Row]) -> f64 {
        let n = sub_rows.len() as u32;
        let step = 1.0 / f64::from(n);
        let mut sum = 0.0;
        for row in sub_rows {
            for i in 0..n {
                let u = x as f64 + (f64::from(i) + 0.5) * step;
                let label = match row.lone_chord {
                    Some(chord) => chord_label(self.slope_x(u), chord),
                    None => self.surface_at(u, row),
                };
                sum += self.greys[label as usize];
            }
        }
        sum / f64::from(n * n)
    }

    /// Fills `sub_rows` with the `n` sub-sample rows of pixel row `y`.
    fn fill_sub_rows(&self, y: i64, active: &Active, sub_rows: &mut Vec<Row>) {
        let n = self.settings.supersampling.max(1);
        let step = 1.0 / f64::from(n);
        sub_rows.resize_with(n as usize, Row::default);
        for (j, row) in sub_rows.iter_mut().enumerate() {
            row.fill(active, self, y as f64 + (j as f64 + 0.5) * step);
        }
    }

    /// Fills `scratch.ideal` with the ideal image of the `gw × gh` pixels from `(gx0, gy0)`
    /// (possibly outside the image), and `scratch.ideal_spans` with each row's columns that
    /// may differ from the background.
    fn ideal_image(&self, (gx0, gy0): (i64, i64), (gw, gh): (usize, usize), scratch: &mut Scratch) {
        let stride = gw + 1;
        let background_grey = self.greys[BACKGROUND as usize];
        let Scratch {
            active,
            row,
            sub_rows,
            corner_labels: corners,
            corner_rows,
            centre_labels,
            ideal_spans,
            ideal,
            ..
        } = scratch;
        corners.clear();
        corners.resize(stride, BACKGROUND);
        corner_rows.clear();
        for j in 0..=gh {
            row.fill(active, self, (gy0 + j as i64) as f64);
            if row.is_empty() {
                corner_rows.push(0);
            } else {
                corner_rows.push(corners.len());
                self.push_labels(row, (gx0, 0.0), stride, corners);
            }
        }
        ensure_len(ideal, gw * gh);
        ideal_spans.clear();
        for (j, ideal_row) in ideal.chunks_exact_mut(gw).take(gh).enumerate() {
            let y = gy0 + j as i64;
            row.fill(active, self, y as f64 + 0.5);
            if row.is_empty() && corner_rows[j] == 0 && corner_rows[j + 1] == 0 {
                ideal_spans.push(EMPTY_SPAN);
                continue;
            }
            centre_labels.clear();
            if row.is_simple() {
                self.push_labels(row, (gx0, 0.5), gw, centre_labels);
            }
            let top = &corners[corner_rows[j]..corner_rows[j] + stride];
            let bottom = &corners[corner_rows[j + 1]..corner_rows[j + 1] + stride];
            let mut span = EMPTY_SPAN;
            let mut sub_rows_filled = false;
            for (i, ideal_grey) in ideal_row.iter_mut().enumerate() {
                let x = gx0 + i as i64;
                let corner = top[i];
                let agree = top[i + 1] == corner
                    && bottom[i] == corner
                    && bottom[i + 1] == corner
                    && match centre_labels.get(i) {
                        Some(&centre) => centre == corner,
                        None => self.surface_at(x as f64 + 0.5, row) == corner,
                    };
                let grey = if agree {
                    self.greys[corner as usize]
                } else {
                    if !sub_rows_filled {
                        self.fill_sub_rows(y, active, sub_rows);
                        sub_rows_filled = true;
                    }
                    self.supersampled_grey(x, sub_rows)
                };
                if grey != background_grey {
                    span = span_hull(span, (i, i + 1));
                }
                *ideal_grey = grey;
            }
            ideal_spans.push(span);
        }
    }

    /// Blurs `scratch.ideal` (`(tw + 2R) × (th + 2R)`) into `scratch.blurred` (`tw × th`),
    /// with `scratch.blurred_spans`. Only the outputs whose taps reach a column of a span
    /// are convolved; the others are the blurred background's (the same sums in the same
    /// order), left to [`Self::expose`].
    fn blur(&self, (tw, th): (usize, usize), scratch: &mut Scratch) {
        let kernel = &self.blur_kernel;
        let taps = kernel.len();
        let gw = tw + taps - 1;
        let gh = th + taps - 1;
        let Scratch {
            ideal,
            ideal_spans,
            horizontal,
            horizontal_spans,
            blurred,
            blurred_spans,
            ..
        } = scratch;
        ensure_len(horizontal, tw * gh);
        horizontal_spans.clear();
        for (r, &(a, b)) in ideal_spans.iter().enumerate() {
            if a >= b {
                horizontal_spans.push(EMPTY_SPAN);
                continue;
            }
            // Output i reads inputs i..i + taps: those that reach [a, b).
            let (s, e) = (a.saturating_sub(taps - 1), b.min(tw));
            let row_in = &ideal[r * gw..(r + 1) * gw];
            let row_out = &mut horizontal[r * tw + s..r * tw + e];
            convolve_row(kernel, |k, i| row_in[s + i + k], row_out);
            horizontal_spans.push((s, e));
        }
        blurred_spans.clear();
        blurred_spans.extend((0..th).map(|j| {
            horizontal_spans[j..j + taps]
                .iter()
                .fold(EMPTY_SPAN, |h, &s| span_hull(h, s))
        }));
        // The vertical pass reads row r over the spans of output rows r − taps + 1..=r:
        // outside its own span, those columns are the horizontally blurred background.
        for (r, &(s, e)) in horizontal_spans.iter().enumerate() {
            let outputs = r.saturating_sub(taps - 1)..(r + 1).min(th);
            let (n0, n1) = blurred_spans[outputs]
                .iter()
                .fold(EMPTY_SPAN, |h, &s| span_hull(h, s));
            let row = &mut horizontal[r * tw..(r + 1) * tw];
            if s >= e {
                if n0 < n1 {
                    row[n0..n1].fill(self.horizontal_background);
                }
            } else {
                row[n0..s].fill(self.horizontal_background);
                row[e..n1].fill(self.horizontal_background);
            }
        }
        ensure_len(blurred, tw * th);
        for (j, &(s, e)) in blurred_spans.iter().enumerate() {
            if s < e {
                convolve_row(
                    kernel,
                    |k, i| horizontal[(j + k) * tw + s + i],
                    &mut blurred[j * tw + s..j * tw + e],
                );
            }
        }
    }

    /// Renders the pixels of `tile` into `out` (the pixels of `rect`, row by row).
    fn render_tile(&self, tile: Rect, rect: Rect, scratch: &mut Scratch, out: &mut [u8]) {
        let radius = self.settings.blur_radius_px() as i64;
        let (tw, th) = (tile.width as usize, tile.height as usize);
        let gx0 = i64::from(tile.x0) - radius;
        let gy0 = i64::from(tile.y0) - radius;
        let (gw, gh) = (tw + 2 * radius as usize, th + 2 * radius as usize);
        let u_range = (gx0 as f64, (gx0 + gw as i64) as f64);
        let v_range = (gy0 as f64, (gy0 + gh as i64) as f64);
        let active = &mut scratch.active;
        active.discs.clear();
        active.discs.extend(
            (0..self.discs.len()).filter(|&i| self.discs[i].bounds.overlaps(u_range, v_range)),
        );
        active.occluders.clear();
        active.occluders.extend(
            (0..self.occluders.len())
                .filter(|&i| self.occluders[i].bounds.overlaps(u_range, v_range)),
        );
        if active.is_empty() {
            scratch.blurred_spans.clear();
            scratch.blurred_spans.resize(th, EMPTY_SPAN);
        } else {
            self.ideal_image((gx0, gy0), (gw, gh), scratch);
            if radius == 0 {
                std::mem::swap(&mut scratch.ideal, &mut scratch.blurred);
                std::mem::swap(&mut scratch.ideal_spans, &mut scratch.blurred_spans);
            } else {
                self.blur((tw, th), scratch);
            }
        }
        self.expose(tile, rect, (&scratch.blurred, &scratch.blurred_spans), out);
    }

    /// Sensor: adds read noise to the blurred irradiance of `tile` (`blurred` over the
    /// columns of each row's span, the blurred background elsewhere), clips and quantises
    /// into `out` (the pixels of `rect`).
    fn expose(&self, tile: Rect, rect: Rect, (blurred, spans): (&[f64], &[Span]), out: &mut [u8]) {
        let tw = tile.width as usize;
        let x0 = (tile.x0 - rect.x0) as usize;
        for (j, &(s, e)) in spans.iter().enumerate() {
            let y = tile.y0 + j as u32;
            let start = (y - rect.y0) as usize * rect.width as usize + x0;
            let row_out = &mut out[start..start + tw];
            let (s, e) = (s.min(tw), e.min(tw));
            if s >= e {
                self.expose_background(tile.x0, y, row_out);
                continue;
            }
            self.expose_background(tile.x0, y, &mut row_out[..s]);
            let row_in = &blurred[j * tw + s..j * tw + e];
            self.expose_span(tile.x0 + s as u32, y, row_in, &mut row_out[s..e]);
            self.expose_background(tile.x0 + e as u32, y, &mut row_out[e..]);
        }
    }

    /// The sensor's levels of the pixels `x0.., y` at the blurred background's irradiance:
    /// from [`RenderedFrame::background_levels`] unless the pixel's bin is mixed (the same
    /// level as [`Self::expose_span`] gives).
    fn expose_background(&self, x0: u32, y: u32, out: &mut [u8]) {
        let saturation = self.settings.saturation_grey;
        let Some(levels) = self.background_levels.as_deref() else {
            out.fill(quantise(self.blurred_background, 0.0, saturation));
            return;
        };
        let sigma = self.settings.read_noise_grey;
        let table = noise_table();
        for (i, level) in out.iter_mut().enumerate() {
            let hash = pixel_hash(self.seed_hash, x0 + i as u32, y);
            let known = levels.levels[noise_bin(hash)];
            *level = if known != MIXED_BIN {
                known as u8
            } else {
                let noise = sigma * noise_of_hash(table, hash);
                quantise(self.blurred_background, noise, saturation)
            };
        }
    }

    /// The sensor's levels of the pixels `x0.., y` of irradiance `irradiance` (pixels at the
    /// blurred background's take the path of [`Self::expose_background`]).
    fn expose_span(&self, x0: u32, y: u32, irradiance: &[f64], out: &mut [u8]) {
        let saturation = self.settings.saturation_grey;
        let Some(levels) = self.background_levels.as_deref() else {
            for (level, &grey) in out.iter_mut().zip(irradiance) {
                *level = quantise(grey, 0.0, saturation);
            }
            return;
        };
        let sigma = self.settings.read_noise_grey;
        let table = noise_table();
        for (i, (level, &grey)) in out.iter_mut().zip(irradiance).enumerate() {
            let hash = pixel_hash(self.seed_hash, x0 + i as u32, y);
            let known = if grey == self.blurred_background {
                levels.levels[noise_bin(hash)]
            } else {
                MIXED_BIN
            };
            *level = if known != MIXED_BIN {
                known as u8
            } else {
                quantise(grey, sigma * noise_of_hash(table, hash), saturation)
            };
        }
    }
}

/// The smallest `i` in `[0, count)` where `past(i)` holds, `count` if none, for a `past`
/// false then true; the search starts at `guess` (exact whatever the guess).
fn first_true(guess: usize, count: usize, past: impl Fn(usize) -> bool) -> usize {
    let mut i = guess.min(count);
    while i > 0 && past(i - 1) {
        i -= 1;
    }
    while i < count && !past(i) {
        i += 1;
    }
    i
}

impl Frame for RenderedFrame<'_> {
    fn size_px(&self) -> (u32, u32) {
        (self.width_px, self.height_px)
    }

    fn read(&self, rect: Rect, out: &mut Vec<u8>) {
        out.clear();
        out.resize(rect.area(), 0);
        let mut scratch = self.scratch.borrow_mut();
        let mut y0 = rect.y0;
        while y0 < rect.y0 + rect.height {
            let height = TILE_PX.min(rect.y0 + rect.height - y0);
            let mut x0 = rect.x0;
            while x0 < rect.x0 + rect.width {
                let width = TILE_PX.min(rect.x0 + rect.width - x0);
                let tile = Rect {
                    x0,
                    y0,
                    width,
                    height,
                };
                self.render_tile(tile, rect, &mut scratch, out);
                x0 += width;
            }
            y0 += height;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec2;
    use crate::vision::GreyImage;
    use std::time::Instant;

    const DEPTH_M: f64 = 0.5;

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            fx_px: 1600.0,
            fy_px: 1600.0,
            cx_px: 64.3,
            cy_px: 63.7,
        }
    }

    fn clean() -> RenderSettings {
        RenderSettings {
            blur_sigma_px: 0.0,
            read_noise_grey: 0.0,
            ..RenderSettings::default()
        }
    }

    fn fronto_disc(x_m: f64, y_m: f64) -> Disc {
        Disc {
            centre_camera_m: Vec3::new(x_m, y_m, DEPTH_M),
            normal_camera: Vec3::z(),
            radius_m: 0.004,
        }
    }

    fn view(discs: Vec<Disc>, obstacles: &[Obstacle], links: Vec<LinkCapsule>) -> View<'_> {
        View {
            intrinsics: intrinsics(),
            width_px: 128,
            height_px: 128,
            world_from_camera: Iso3::identity(),
            near_m: 0.01,
            discs,
            obstacles,
            links,
        }
    }

    /// Grey-weighted moments (weights background − grey): (mass, centroid, second central
    /// moments xx, yy).
    fn moments(image: &GreyImage, background: f64) -> (f64, Vec2, f64, f64) {
        let (mut m, mut mx, mut my, mut mxx, mut myy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for y in 0..image.height {
            for x in 0..image.width {
                let w = background - f64::from(image.get(x, y));
                let (u, v) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
                m += w;
                mx += w * u;
                my += w * v;
                mxx += w * u * u;
                myy += w * v * v;
            }
        }
        let c = Vec2::new(mx / m, my / m);
        (m, c, mxx / m - c.x * c.x, myy / m - c.y * c.y)
    }

    fn whole(settings: &RenderSettings, view: View<'_>, seed: u64) -> GreyImage {
        GreyImage::from_frame(&render(settings, view, seed))
    }

    #[test]
    fn fronto_parallel_disc_centroid_and_area() {
        let settings = clean();
        let disc = fronto_disc(0.0012, -0.0007);
        let expected = intrinsics().project(&disc.centre_camera_m).unwrap();
        let image = whole(&settings, view(vec![disc], &[], vec![]), 1);
        let (mass, centroid, _, _) = moments(&image, settings.background_grey);
        assert!(
            (centroid - expected).norm() <= 0.02,
            "{centroid} vs {expected}"
        );
        let area_px2 = mass / (settings.background_grey - settings.dot_grey);
        let r_px = 0.004 * 1600.0 / DEPTH_M;
        let ideal = std::f64::consts::PI * r_px * r_px;
        assert!(
            (area_px2 / ideal - 1.0).abs() < 0.005,
            "{area_px2} vs {ideal}"
        );
    }

    #[test]
    fn sub_pixel_shift_moves_the_centroid() {
        let settings = clean();
        let shift_m = 0.3 * DEPTH_M / 1600.0;
        let centroid = |x_m: f64| {
            let image = whole(
                &settings,
                view(vec![fronto_disc(x_m, 0.0003)], &[], vec![]),
                1,
            );
            moments(&image, settings.background_grey).1
        };
        let (a, b) = (centroid(0.0004), centroid(0.0004 + shift_m));
        assert!(((b.x - a.x) - 0.3).abs() <= 0.02, "moved {}", b.x - a.x);
        assert!((b.y - a.y).abs() <= 0.02);
    }

    /// Four discs (two fronto-parallel, a tilted one, a floor crossing the camera plane), a
    /// ball in front of the central one and a link across the image.
    fn busy_scene() -> (Vec<Disc>, [Obstacle; 1], Vec<LinkCapsule>) {
        let obstacles = [Obstacle {
            name: "ball".into(),
            shape: ObstacleShape::Ball { radius_m: 0.002 },
            world_from_obstacle: Iso3::translation(0.003, 0.0, 0.3),
        }];
        let tilted = Disc {
            normal_camera: Vec3::new(0.6, 0.3, -0.74).normalize(),
            ..fronto_disc(0.011, -0.013)
        };
        // Crosses the camera plane (a floor at the bottom of the image): tested ray by ray,
        // not by chords.
        let unbounded = Disc {
            centre_camera_m: Vec3::new(0.0, 0.002, 0.03),
            normal_camera: Vec3::y(),
            radius_m: 0.05,
        };
        let discs = vec![
            fronto_disc(0.0, 0.0),
            fronto_disc(-0.012, 0.01),
            tilted,
            unbounded,
        ];
        let link = LinkCapsule {
            name: "link".into(),
            a_world: Vec3::new(-0.1, 0.008, 0.4),
            b_world: Vec3::new(0.1, 0.01, 0.45),
            radius_m: 0.003,
        };
        (discs, obstacles, vec![link])
    }

    #[test]
    fn a_window_equals_the_whole_frame_with_blur_and_noise() {
        let settings = RenderSettings {
            blur_sigma_px: 1.3,
            read_noise_grey: 3.0,
            ..RenderSettings::default()
        };
        let (discs, obstacles, links) = busy_scene();
        let frame = render(&settings, view(discs, &obstacles, links), 7);
        let image = GreyImage::from_frame(&frame);
        // The floor and the link show.
        assert!((0..128).all(|x| image.get(x, 120) < 60));
        assert!((0..128).all(|x| (90..100).any(|y| (90..130).contains(&image.get(x, y)))));
        let mut window = Vec::new();
        for rect in [
            Rect::around(64.3, 63.7, 20.0, 128, 128),
            Rect {
                x0: 0,
                y0: 0,
                width: 7,
                height: 5,
            },
            Rect {
                x0: 1,
                y0: 77,
                width: 90,
                height: 51,
            },
            Rect {
                x0: 121,
                y0: 3,
                width: 7,
                height: 80,
            },
            Rect {
                x0: 33,
                y0: 40,
                width: 1,
                height: 1,
            },
        ] {
            frame.read(rect, &mut window);
            let expected: Vec<u8> = (rect.y0..rect.y0 + rect.height)
                .flat_map(|y| (rect.x0..rect.x0 + rect.width).map(move |x| (x, y)))
                .map(|(x, y)| image.get(x, y))
                .collect();
            assert_eq!(window, expected, "{rect:?}");
        }
    }

    #[test]
    fn the_seed_decides_the_noise() {
        let settings = RenderSettings::default();
        let frame = |seed| {
            whole(
                &settings,
                view(vec![fronto_disc(0.0, 0.0)], &[], vec![]),
                seed,
            )
        };
        let (a, b, c) = (frame(3), frame(3), frame(4));
        assert_eq!(a, b);
        let differing = a.data.iter().zip(&c.data).filter(|(p, q)| p != q).count();
        assert!(differing > a.data.len() / 4, "{differing}");
        // The noise has the configured σ on the background.
        let background: Vec<f64> = a.data[..128 * 10].iter().map(|&p| f64::from(p)).collect();
        let mean = background.iter().sum::<f64>() / background.len() as f64;
        let var =
            background.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / background.len() as f64;
        assert!((mean - 200.0).abs() < 0.2, "{mean}");
        // 1.5² plus the quantisation's 1/12.
        assert!(
            (var.sqrt() - (1.5f64.powi(2) + 1.0 / 12.0).sqrt()).abs() < 0.15,
            "{var}"
        );
    }

    /// Centroid of the dot at the image centre with `obstacles` and `links` in front, and
    /// the dot's projection. The occluders are drawn in the background's grey, so the
    /// moments are those of the dot's visible part.
    fn occluded_centroid(obstacles: &[Obstacle], links: Vec<LinkCapsule>) -> (Vec2, Vec2) {
        let settings = RenderSettings {
            occluder_grey: 200.0,
            ..clean()
        };
        let disc = fronto_disc(0.0, 0.0);
        let expected = intrinsics().project(&disc.centre_camera_m).unwrap();
        let image = whole(&settings, view(vec![disc], obstacles, links), 1);
        (moments(&image, settings.background_grey).1, expected)
    }

    #[test]
    fn an_obstacle_in_front_hides_half_the_dot() {
        // A box covering x < 0 of the camera frame at depth 0.3 m.
        let obstacles = [Obstacle {
            name: "box".into(),
            shape: ObstacleShape::Cuboid {
                half_extents_m: Vec3::new(0.05, 0.05, 0.01),
            },
            world_from_obstacle: Iso3::translation(-0.05, 0.0, 0.3),
        }];
        let (centroid, expected) = occluded_centroid(&obstacles, vec![]);
        // Half disc: centroid 4r/(3π) ≈ 5.4 px to the right.
        let r_px = 0.004 * 1600.0 / DEPTH_M;
        let shift = 4.0 * r_px / (3.0 * std::f64::consts::PI);
        assert!(
            (centroid.x - expected.x - shift).abs() < 0.05,
            "{centroid} {expected}"
        );
        assert!((centroid.y - expected.y).abs() < 0.02);
        // Not drawn: the whole dot is back.
        let settings = RenderSettings {
            draw_obstacles: false,
            ..clean()
        };
        let image = whole(
            &settings,
            view(vec![fronto_disc(0.0, 0.0)], &obstacles, vec![]),
            1,
        );
        let (_, c, _, _) = moments(&image, 200.0);
        assert!((c - expected).norm() < 0.02);
    }

    #[test]
    fn a_link_in_front_hides_the_top_of_the_dot() {
        // A horizontal capsule covering y < 0 (image top) at depth 0.3 m.
        let link = LinkCapsule {
            name: "link".into(),
            a_world: Vec3::new(-0.1, -0.02, 0.3),
            b_world: Vec3::new(0.1, -0.02, 0.3),
            radius_m: 0.02,
        };
        let (centroid, expected) = occluded_centroid(&[], vec![link.clone()]);
        assert!(centroid.y - expected.y > 5.0, "{centroid} {expected}");
        // A capsule around the camera centre is skipped.
        let around = LinkCapsule {
            a_world: Vec3::new(0.0, 0.0, -0.1),
            b_world: Vec3::new(0.0, 0.0, 0.1),
            ..link
        };
        let (centroid, expected) = occluded_centroid(&[], vec![around]);
        assert!((centroid - expected).norm() < 0.02);
    }

    #[test]
    fn a_tilted_disc_is_an_ellipse() {
        let settings = clean();
        let tilt = 60f64.to_radians();
        let disc = Disc {
            normal_camera: Vec3::new(tilt.sin(), 0.0, -tilt.cos()),
            ..fronto_disc(0.0, 0.0)
        };
        let image = whole(&settings, view(vec![disc], &[], vec![]), 1);
        let (_, _, var_u, var_v) = moments(&image, settings.background_grey);
        // Foreshortened along u by cos 60° = ½: variances in ratio ≈ ¼.
        assert!((var_u / var_v - 0.25).abs() < 0.03, "{var_u} {var_v}");
    }

    #[test]
    fn the_noise_table_is_a_unit_normal() {
        assert!((inverse_normal_cdf(0.975) - 1.959_963_985).abs() < 2e-5);
        assert!((inverse_normal_cdf(0.001) + 3.090_232_306).abs() < 2e-5);
        assert!((inverse_normal_cdf(0.841_344_746_068_543) - 1.0).abs() < 2e-5);
        let table = noise_table();
        let draws: Vec<f64> = (0..1_000_000u32)
            .map(|k| pixel_noise(table, splitmix64(5), k % 1000, k / 1000))
            .collect();
        let n = draws.len() as f64;
        let mean = draws.iter().sum::<f64>() / n;
        let var = draws.iter().map(|q| q * q).sum::<f64>() / n;
        let kurtosis = draws.iter().map(|q| q.powi(4)).sum::<f64>() / n;
        let beyond_3 = draws.iter().filter(|q| q.abs() > 3.0).count() as f64 / n;
        assert!(
            mean.abs() < 0.005 && (var - 1.0).abs() < 0.005,
            "{mean} {var}"
        );
        assert!((kurtosis - 3.0).abs() < 0.03, "{kurtosis}");
        // P(|N| > 3) = 0.0027.
        assert!((beyond_3 - 0.0027).abs() < 0.0003, "{beyond_3}");
    }

    #[test]
    fn validate_names_the_key() {
        assert_eq!(RenderSettings::default().validate(), Ok(()));
        let cases = [
            (
                RenderSettings {
                    dot_radius_m: -1.0,
                    ..Default::default()
                },
                "`camera.render.dot_radius_m` must be finite and > 0, got -1",
            ),
            (
                RenderSettings {
                    blur_sigma_px: 1e300,
                    ..Default::default()
                },
                "`camera.render.blur_sigma_px`",
            ),
            (
                RenderSettings {
                    dot_grey: 200.5,
                    ..Default::default()
                },
                "`camera.render.dot_grey`",
            ),
            (
                RenderSettings {
                    supersampling: 0,
                    ..Default::default()
                },
                "`camera.render.supersampling`",
            ),
            (
                RenderSettings {
                    read_noise_grey: f64::NAN,
                    ..Default::default()
                },
                "`camera.render.read_noise_grey`",
            ),
            (
                RenderSettings {
                    saturation_grey: 300.0,
                    ..Default::default()
                },
                "`camera.render.saturation_grey`",
            ),
        ];
        for (settings, message) in cases {
            let err = settings.validate().unwrap_err();
            assert!(err.starts_with(message), "{err}");
        }
    }

    #[test]
    fn settings_read_from_toml_with_defaults() {
        let settings: RenderSettings = toml::from_str("dot_radius_m = 0.01").unwrap();
        assert_eq!(
            settings,
            RenderSettings {
                dot_radius_m: 0.01,
                ..Default::default()
            }
        );
        assert!(toml::from_str::<RenderSettings>("dot_radius = 0.01").is_err());
        let text = toml::to_string(&RenderSettings::default()).unwrap();
        assert_eq!(
            toml::from_str::<RenderSettings>(&text).unwrap(),
            RenderSettings::default()
        );
    }

    /// Timing on the `han2024_2dof` geometry (1024², f = 1600 px, a dot at 0.5 m):
    /// `cargo test --release --locked --lib vision::render -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing() {
        for (blur, noise) in [(0.7, 1.5), (0.0, 1.5), (0.7, 0.0), (0.0, 0.0)] {
            let settings = RenderSettings {
                blur_sigma_px: blur,
                read_noise_grey: noise,
                ..RenderSettings::default()
            };
            println!("blur {blur}, noise {noise}:");

            time_han2024(&settings);
        }
    }

    fn time_han2024(settings: &RenderSettings) {
        let intrinsics = Intrinsics {
            fx_px: 1600.0,
            fy_px: 1600.0,
            cx_px: 512.0,
            cy_px: 512.0,
        };
        let discs: Vec<Disc> = [(-0.03, -0.03), (0.03, -0.03), (0.03, 0.03), (-0.03, 0.03)]
            .iter()
            .map(|&(x, y)| fronto_disc(x, y))
            .collect();
        let clear = View {
            intrinsics,
            width_px: 1024,
            height_px: 1024,
            discs: discs.clone(),
            ..view(vec![], &[], vec![])
        };
        let frame = render(settings, clear, 1);
        let p = intrinsics.project(&discs[0].centre_camera_m).unwrap();
        let rect = Rect::around(p.x + 0.37, p.y - 0.21, 20.0, 1024, 1024);
        let mut out = Vec::new();
        // The fastest of 30 batches (the machine is shared): µs per read.
        let mut time = |rect: Rect, reads: u32| {
            (0..30)
                .map(|_| {
                    let start = Instant::now();
                    for _ in 0..reads {
                        frame.read(rect, &mut out);
                    }
                    start.elapsed().as_secs_f64() / f64::from(reads) * 1e6
                })
                .fold(f64::INFINITY, f64::min)
        };
        let per_window = time(rect, 100);
        let empty = Rect {
            x0: 700,
            y0: 100,
            ..rect
        };
        let per_empty = time(empty, 100);
        let per_frame = time(Rect::whole(1024, 1024), 1) * 1e-3;
        let image = GreyImage::from_frame(&frame);
        println!(
            "{}×{} window with a dot: {per_window:.1} µs; without: {per_empty:.1} µs; \
             whole 1024² frame: {per_frame:.1} ms ({} px)",
            rect.width,
            rect.height,
            image.data.len()
        );
        // The same window, half the dot behind a box edge (a parry cast per ray in it).
        let obstacles = [Obstacle {
            name: "box".into(),
            shape: ObstacleShape::Cuboid {
                half_extents_m: Vec3::new(0.05, 0.05, 0.01),
            },
            world_from_obstacle: Iso3::translation(-0.018 - 0.05, 0.0, 0.3),
        }];
        let occluded = View {
            intrinsics,
            width_px: 1024,
            height_px: 1024,
            discs,
            ..view(vec![], &obstacles, vec![])
        };
        let frame = render(settings, occluded, 1);
        let per_occluded = (0..30)
            .map(|_| {
                let start = Instant::now();
                for _ in 0..20 {
                    frame.read(rect, &mut out);
                }
                start.elapsed().as_secs_f64() / 20.0 * 1e6
            })
            .fold(f64::INFINITY, f64::min);
        println!("the window, half the dot behind a box: {per_occluded:.1} µs");
    }
}
