//! `experiment detector` — the rendered camera's dot detector against the truth, on static
//! frames (no control loop, no robot).
//!
//! The camera has `han2024_2dof`'s focal length (1600 px) on a [`IMAGE_PX`] × [`IMAGE_PX`]
//! image (principal point at its centre, so a lost dot's whole-image scan stays cheap) and
//! looks at dark discs on a plane parallel to the image at [`DEPTH_M`] (tilted only in the
//! tilt sweep). A disc's
//! radius is set in pixels (`r_m = r_px · z / f`). Each case runs trials; a trial draws its
//! positions at random (sub-pixel), starts a fresh [`Detector`] with a click one pixel or
//! less off the true projection, moves the dots a little for a few frames (the lead-in, not
//! measured) and then measures [`MEASURED_PER_TRIAL`] frames, comparing each detection with
//! the true projection of its disc's centre. Five sweeps:
//!
//! 1. **accuracy**: dot radius × blur σ × centroid kind;
//! 2. **border**: the distance of the dot's centre from the image's left edge, in radii (the
//!    dot starts [`BORDER_START_RADII`] radii in and moves to it);
//! 3. **approach**: two dots whose centres close from [`APPROACH_START_RADII`] radii apart to
//!    the case's separation are measured there; then, in even trials, they go back the way
//!    they came and, in odd trials, they pass each other on parallel lines (each ends on
//!    the other's side), until they are as far apart as at the start: the last frame says
//!    whether each tracker is on its own dot or on the other (a swap);
//! 4. **tilt**: the disc's plane turned about the camera's y axis. The image of a tilted disc
//!    is an ellipse whose centre is not the projection of the disc's centre: the row gives
//!    that offset computed from the geometry beside the measured bias. Fronto-parallel
//!    (tilt 0, sweeps 1–3) it is exactly 0: a plane parallel to the image maps to it by a
//!    similarity, so a circle's centre projects to its image's centre;
//! 5. **phase**: a dot that stays still at a given sub-pixel phase of its centre (only the
//!    read noise changes between frames): the bias a still dot has there, which the random
//!    positions of sweep 1 average out.
//!
//! Every random number comes from the seed: case `k` of sweep `s` has the seed
//! `seed::derive(seed, s, k)`, its trial `t` `seed::derive(case, 0, t)` and the read noise
//! of that trial's frame `i` `seed::derive(trial, 1, i)`. Cases run in parallel; the
//! results do not depend on the number of threads. Not sharded: the default study takes
//! seconds.

use super::{Context, ExperimentError, Meta, Outcome};
use crate::camera::Intrinsics;
use crate::math::{Iso3, Real, Vec2, Vec3};
use crate::report::{self, Column, Results, OUTLIER_PX};
use crate::seed;
use crate::vision::detect::{CentroidKind, Detection, DetectionStatus, Detector, DetectorSettings};
use crate::vision::render::{self, Disc, RenderSettings, View};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// The experiment's name: its subcommand.
pub const NAME: &str = "detector";
/// Width and height of the image, px.
pub const IMAGE_PX: u32 = 256;
/// Focal length, px (`han2024_2dof`'s: f = 8 mm on 5 µm pixels).
pub const FOCAL_PX: Real = 1600.0;
/// Depth of the dots' plane (of a tilted disc's centre), m.
pub const DEPTH_M: Real = 0.5;
/// Frames measured per trial, after its lead-in.
pub const MEASURED_PER_TRIAL: usize = 4;
/// Border sweep: the dot starts at least this many radii from the edge.
pub const BORDER_START_RADII: Real = 3.0;
/// Approach sweep: the dots start (and end) at least this many radii apart.
pub const APPROACH_START_RADII: Real = 6.0;
/// During a lead-in, a dot moves at most this many radii per frame.
pub const STEP_RADII: Real = 0.25;
/// Largest dot radius, px.
const MAX_RADIUS_PX: Real = 40.0;
/// Largest blur σ, px (the renderer's).
const MAX_BLUR_PX: Real = 20.0;

/// Settings of the experiment. An empty list skips its sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectorStudySettings {
    /// Sweep 1: dot radii, px, each in [1, 40]. Default 1, 1.5, 2, 3, 5, 8, 13, 20.
    pub radii_px: Vec<Real>,
    /// Sweep 1: blur σ, px, each in [0, 20]. Default 0, 0.7, 1.5, 3.
    pub blurs_px: Vec<Real>,
    /// Sweep 1: centroid kinds. Default both (`grey_weighted`, `binary`).
    pub centroids: Vec<CentroidKind>,
    /// Sweep 2: distances of the dot's centre from the image's edge, in radii, each in
    /// [−1, 10] (negative: outside). Default 2, 1.5, 1, 0.75, 0.5, 0.25, 0, −0.25, −0.5,
    /// −0.75, −0.9.
    pub border_radii: Vec<Real>,
    /// Sweep 3: separations of the two dots' centres, in radii, each in [0.5, 10]
    /// (below 2 the discs overlap). Default 4, 2.5, 2.2, 2.1, 2.05, 2, 1.8, 1.6, 1.5, 1.4,
    /// 1.2, 1.
    pub separations_radii: Vec<Real>,
    /// Sweep 4: tilts of the disc's plane, degrees, each in [0, 80]. Default 0, 30, 45, 60,
    /// 75.
    pub tilts_deg: Vec<Real>,
    /// Sweep 5: sub-pixel phases of a still dot's centre along u, px, each in [0, 1) (its v
    /// phase is 0.5). Default 0, 0.1, …, 0.9.
    pub phases_px: Vec<Real>,
    /// Dot radius of sweeps 2–5, px, in [1, 40]. Default 13 (the default dot on
    /// `han2024_2dof`: 4 mm at 0.5 m).
    pub dot_radius_px: Real,
    /// Blur σ of sweeps 2–5, px. Default 0.7 (the renderer's default).
    pub blur_sigma_px: Real,
    /// Measured frames per case (≥ 1). Default 1000.
    pub frames: usize,
    /// Base seed. Default 1.
    pub seed: u64,
    /// Worker threads. Default: the available cores.
    #[serde(skip)]
    pub threads: Option<usize>,
}

impl Default for DetectorStudySettings {
    fn default() -> Self {
        Self {
            radii_px: vec![1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 13.0, 20.0],
            blurs_px: vec![0.0, 0.7, 1.5, 3.0],
            centroids: vec![CentroidKind::GreyWeighted, CentroidKind::Binary],
            border_radii: vec![
                2.0, 1.5, 1.0, 0.75, 0.5, 0.25, 0.0, -0.25, -0.5, -0.75, -0.9,
            ],
            separations_radii: vec![4.0, 2.5, 2.2, 2.1, 2.05, 2.0, 1.8, 1.6, 1.5, 1.4, 1.2, 1.0],
            tilts_deg: vec![0.0, 30.0, 45.0, 60.0, 75.0],
            phases_px: (0..10).map(|k| Real::from(k) / 10.0).collect(),
            dot_radius_px: 13.0,
            blur_sigma_px: RenderSettings::default().blur_sigma_px,
            frames: 1000,
            seed: 1,
            threads: None,
        }
    }
}

/// `Err` naming `flag` unless every value is finite and in `[min, max]`.
fn check_all(flag: &str, values: &[Real], min: Real, max: Real) -> Result<(), ExperimentError> {
    match values
        .iter()
        .find(|v| !(v.is_finite() && (min..=max).contains(*v)))
    {
        Some(v) => Err(ExperimentError::Invalid(format!(
            "{flag}: every value must be in [{min}, {max}], got {v}"
        ))),
        None => Ok(()),
    }
}

impl DetectorStudySettings {
    /// Checks the ranges and that every case's dots fit in the image; the message names the
    /// flag.
    pub fn validate(&self) -> Result<(), ExperimentError> {
        if self.frames == 0 {
            return Err(ExperimentError::Invalid(
                "--frames must be ≥ 1 (measured frames per case)".into(),
            ));
        }
        check_all("--radii", &self.radii_px, 1.0, MAX_RADIUS_PX)?;
        check_all("--blurs", &self.blurs_px, 0.0, MAX_BLUR_PX)?;
        check_all("--border", &self.border_radii, -1.0, 10.0)?;
        check_all("--separations", &self.separations_radii, 0.5, 10.0)?;
        check_all("--tilts", &self.tilts_deg, 0.0, 80.0)?;
        check_all("--phases", &self.phases_px, 0.0, 0.999)?;
        check_all("--radius-px", &[self.dot_radius_px], 1.0, MAX_RADIUS_PX)?;
        check_all("--blur-px", &[self.blur_sigma_px], 0.0, MAX_BLUR_PX)?;
        if self.radii_px.is_empty()
            && self.border_radii.is_empty()
            && self.separations_radii.is_empty()
            && self.tilts_deg.is_empty()
            && self.phases_px.is_empty()
        {
            return Err(ExperimentError::Invalid(
                "every sweep is empty: nothing to measure".into(),
            ));
        }
        let r = self.dot_radius_px;
        let half = Real::from(IMAGE_PX) / 2.0;
        let border_start = self
            .border_radii
            .iter()
            .fold(BORDER_START_RADII, |a, &d| a.max(d));
        if !self.border_radii.is_empty() && (border_start + 1.0) * r + 1.0 > 2.0 * half {
            return Err(ExperimentError::Invalid(format!(
                "--border with --radius-px {r}: a dot {border_start} radii from the edge does not fit the {IMAGE_PX} px image"
            )));
        }
        let apart = self
            .separations_radii
            .iter()
            .fold(APPROACH_START_RADII, |a, &s| a.max(s));
        if !self.separations_radii.is_empty() && (apart / 2.0 + 1.0) * r + 5.0 > half {
            return Err(ExperimentError::Invalid(format!(
                "--separations with --radius-px {r}: two dots {apart} radii apart do not fit the {IMAGE_PX} px image"
            )));
        }
        Ok(())
    }
}

/// Which sweep a case belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Sweep {
    /// Dot radius × blur × centroid kind.
    Accuracy,
    /// Distance from the image's edge.
    Border,
    /// Two dots approaching each other.
    Approach,
    /// The disc's plane tilted.
    Tilt,
    /// A still dot at a given sub-pixel position.
    Phase,
}

impl Sweep {
    /// The stream of [`seed::derive`] its cases' seeds come from.
    fn stream(self) -> u64 {
        match self {
            Sweep::Accuracy => 0,
            Sweep::Border => 1,
            Sweep::Approach => 2,
            Sweep::Tilt => 3,
            Sweep::Phase => 4,
        }
    }
}

/// One case: what is drawn and how it is detected.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Case {
    sweep: Sweep,
    radius_px: Real,
    blur_sigma_px: Real,
    centroid: CentroidKind,
    /// The sweep's variable: border distance (radii), separation (radii) or tilt (degrees);
    /// 0 for the accuracy sweep.
    param: Real,
    seed: u64,
}

/// Every case of `s`, sweep after sweep.
fn cases(s: &DetectorStudySettings) -> Vec<Case> {
    let mut out = Vec::new();
    let mut push = |sweep: Sweep, index: usize, radius_px, blur_sigma_px, centroid, param| {
        out.push(Case {
            sweep,
            radius_px,
            blur_sigma_px,
            centroid,
            param,
            seed: seed::derive(s.seed, sweep.stream(), index),
        });
    };
    let mut k = 0;
    for &r in &s.radii_px {
        for &b in &s.blurs_px {
            for &c in &s.centroids {
                push(Sweep::Accuracy, k, r, b, c, 0.0);
                k += 1;
            }
        }
    }
    let (r, b, c) = (s.dot_radius_px, s.blur_sigma_px, CentroidKind::default());
    for (k, &d) in s.border_radii.iter().enumerate() {
        push(Sweep::Border, k, r, b, c, d);
    }
    for (k, &d) in s.separations_radii.iter().enumerate() {
        push(Sweep::Approach, k, r, b, c, d);
    }
    for (k, &t) in s.tilts_deg.iter().enumerate() {
        push(Sweep::Tilt, k, r, b, c, t);
    }
    for (k, &phase) in s.phases_px.iter().enumerate() {
        push(Sweep::Phase, k, r, b, c, phase);
    }
    out
}

/// What the last frame of an approach trial checks: which dot each tracker is on once the
/// dots are far apart again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Check {
    /// Nothing (the other sweeps).
    None,
    /// The dots went back the way they came.
    Returned,
    /// The dots passed each other, each ending on the other's side.
    Passed,
}

/// A trial's frames: the true projections of the dots' centres in each, px.
#[derive(Debug, Clone)]
struct Plan {
    frames: Vec<Vec<Vec2>>,
    /// The first measured frame.
    measured_from: usize,
    /// Frames measured from `measured_from` on.
    measured: usize,
    /// What the last frame checks.
    check: Check,
}

/// A uniform offset in `[−h, h]²`, px.
fn jitter(rng: &mut ChaCha8Rng, h: Real) -> Vec2 {
    Vec2::new(rng.random_range(-h..=h), rng.random_range(-h..=h))
}

/// `n ≥ 1` positions from `from` towards `to` (excluded) in `n` equal steps of at most
/// `step`: only `from` when they are closer than a step.
fn lead_in(from: Real, to: Real, step: Real) -> Vec<Real> {
    let n = ((from - to).abs() / step).ceil().max(1.0) as usize;
    (0..n)
        .map(|i| from + (to - from) * i as Real / n as Real)
        .collect()
}

/// The frames of one trial of `case` (measuring `measured` frames); an approach trial
/// `passing` each other rather than returning.
fn plan(case: &Case, measured: usize, passing: bool, rng: &mut ChaCha8Rng) -> Plan {
    let r = case.radius_px;
    let centre = Real::from(IMAGE_PX) / 2.0;
    let mut p = Plan {
        frames: Vec::new(),
        measured_from: 0,
        measured,
        check: Check::None,
    };
    match case.sweep {
        Sweep::Accuracy | Sweep::Tilt => {
            let p0 = Vec2::new(centre, centre) + jitter(rng, 8.0);
            p.frames.push(vec![p0]);
            p.measured_from = 1;
            for _ in 0..measured {
                p.frames.push(vec![p0 + jitter(rng, 1.0)]);
            }
        }
        Sweep::Phase => {
            let p0 = Vec2::new(centre.floor() + case.param, centre.floor() + 0.5);
            p.frames.push(vec![p0]);
            p.measured_from = 1;
            for _ in 0..measured {
                p.frames.push(vec![p0]);
            }
        }
        Sweep::Border => {
            let u = case.param * r + rng.random_range(-0.5..=0.5);
            let v = centre + rng.random_range(-8.0..=8.0);
            let start = case.param.max(BORDER_START_RADII) * r;
            for lead in lead_in(start, u, STEP_RADII * r) {
                p.frames.push(vec![Vec2::new(lead, v)]);
            }
            p.measured_from = p.frames.len();
            for _ in 0..measured {
                p.frames.push(vec![Vec2::new(u, v) + jitter(rng, 0.5)]);
            }
        }
        Sweep::Approach => approach(case, passing, rng, &mut p),
    }
    p
}

/// An approach trial into `p`: two dots [`APPROACH_START_RADII`] radii apart (or the case's
/// separation, if larger) close to the case's separation along a random axis, are measured
/// there, then return the way they came or (`passing`) pass each other on parallel lines,
/// until they are as far apart as at the start.
fn approach(case: &Case, passing: bool, rng: &mut ChaCha8Rng, p: &mut Plan) {
    let r = case.radius_px;
    let angle: Real = rng.random_range(0.0..std::f64::consts::PI);
    let axis = Vec2::new(angle.cos(), angle.sin());
    let across = Vec2::new(-axis.y, axis.x);
    let centre = Real::from(IMAGE_PX) / 2.0;
    let middle = Vec2::new(centre, centre) + jitter(rng, 4.0);
    let (closest, far) = (case.param * r, case.param.max(APPROACH_START_RADII) * r);
    // Each dot `t` from its closest position: along the axis (returning) or across it, the
    // two in opposite directions (passing).
    let at = |t: Real| -> Vec<Vec2> {
        let half = axis * closest / 2.0;
        if passing {
            vec![middle - half - across * t, middle + half + across * t]
        } else {
            vec![middle - half - axis * t, middle + half + axis * t]
        }
    };
    let (t_start, t_end) = if passing {
        let t = (far * far - closest * closest).max(0.0).sqrt() / 2.0;
        (t, -t)
    } else {
        ((far - closest) / 2.0, (far - closest) / 2.0)
    };
    let step = STEP_RADII * r;
    p.frames
        .extend(lead_in(t_start, 0.0, step).into_iter().map(at));
    p.measured_from = p.frames.len();
    for _ in 0..p.measured {
        let dots = at(0.0);
        p.frames
            .push(dots.iter().map(|d| d + jitter(rng, 0.5)).collect());
    }
    p.frames
        .extend(lead_in(0.0, t_end, step).into_iter().skip(1).map(at));
    p.frames.push(at(t_end));
    p.check = if passing {
        Check::Passed
    } else {
        Check::Returned
    };
}

/// The camera: [`FOCAL_PX`], principal point at the image's centre.
fn intrinsics() -> Intrinsics {
    let c = Real::from(IMAGE_PX) / 2.0;
    Intrinsics {
        fx_px: FOCAL_PX,
        fy_px: FOCAL_PX,
        cx_px: c,
        cy_px: c,
    }
}

/// The point at depth [`DEPTH_M`] that projects to `px`, camera frame, m.
fn at_depth(px: Vec2) -> Vec3 {
    let c = Real::from(IMAGE_PX) / 2.0;
    let scale = DEPTH_M / FOCAL_PX;
    Vec3::new((px.x - c) * scale, (px.y - c) * scale, DEPTH_M)
}

/// The unit normal of a disc tilted by `tilt_deg` about the camera's y axis.
fn disc_normal(tilt_deg: Real) -> Vec3 {
    let t = tilt_deg.to_radians();
    Vec3::new(t.sin(), 0.0, t.cos())
}

/// What one frame of `case` shows: a disc centred on each of `centres_px`.
fn view(case: &Case, centres_px: &[Vec2]) -> View<'static> {
    let tilt_deg = if case.sweep == Sweep::Tilt {
        case.param
    } else {
        0.0
    };
    let discs = centres_px
        .iter()
        .map(|&px| Disc {
            centre_camera_m: at_depth(px),
            normal_camera: disc_normal(tilt_deg),
            radius_m: case.radius_px * DEPTH_M / FOCAL_PX,
        })
        .collect();
    View {
        intrinsics: intrinsics(),
        width_px: IMAGE_PX,
        height_px: IMAGE_PX,
        world_from_camera: Iso3::identity(),
        near_m: 0.01,
        discs,
        obstacles: &[],
        links: Vec::new(),
    }
}

/// The image offset of a tilted disc's outline's centroid from the projection of its
/// centre, u and v, px: the area centroid of the projected outline (a 4096-gon) on the
/// optical axis, where the accuracy and tilt sweeps' dots lie within 9 px of it.
pub fn perspective_offset_px(radius_px: Real, tilt_deg: Real) -> Vec2 {
    let n = disc_normal(tilt_deg);
    let a = Vec3::new(n.z, 0.0, -n.x);
    let b = Vec3::y();
    let centre = Vec3::new(0.0, 0.0, DEPTH_M);
    let radius_m = radius_px * DEPTH_M / FOCAL_PX;
    let outline: Vec<Vec2> = (0..4096)
        .map(|k| {
            let phi = std::f64::consts::TAU * k as Real / 4096.0;
            let p = centre + radius_m * (phi.cos() * a + phi.sin() * b);
            Vec2::new(FOCAL_PX * p.x / p.z, FOCAL_PX * p.y / p.z)
        })
        .collect();
    let (mut area2, mut sum) = (0.0, Vec2::zeros());
    for (k, p) in outline.iter().enumerate() {
        let q = outline[(k + 1) % outline.len()];
        let cross = p.x * q.y - q.x * p.y;
        area2 += cross;
        sum += (p + q) * cross;
    }
    sum / (3.0 * area2)
}

/// What the measured frames of a case's trials gave.
#[derive(Debug, Clone, Default)]
struct Tally {
    /// Measured feature-frames.
    feature_frames: usize,
    /// Detection − truth of every detection with a position, px.
    errors_px: Vec<Vec2>,
    lost: usize,
    rejected: usize,
    merged: usize,
    /// Detections nearer another dot's truth than their own.
    swaps: usize,
    /// Approach: the last frame of the trials whose dots returned and of those that passed.
    returned: Afterwards,
    passed: Afterwards,
}

/// The index of the truth nearest to `px`.
fn nearest(px: Vec2, truth: &[Vec2]) -> usize {
    let distance = |k: &usize| (px - truth[*k]).norm();
    (0..truth.len())
        .min_by(|a, b| distance(a).total_cmp(&distance(b)))
        .unwrap_or(0)
}

impl Tally {
    /// Counts one measured frame.
    fn measure(&mut self, detections: &[Detection], truth: &[Vec2]) {
        for (i, (d, t)) in detections.iter().zip(truth).enumerate() {
            self.feature_frames += 1;
            match (d.status, d.px) {
                (DetectionStatus::Lost, _) => self.lost += 1,
                (DetectionStatus::Rejected, _) => self.rejected += 1,
                (DetectionStatus::Merged, _) => self.merged += 1,
                (_, Some(px)) => {
                    self.errors_px.push(px - t);
                    self.swaps += usize::from(nearest(px, truth) != i);
                }
                (_, None) => self.lost += 1,
            }
        }
    }

    /// Counts the last frame of an approach trial.
    fn check(&mut self, check: Check, detections: &[Detection], truth: &[Vec2]) {
        let after = match check {
            Check::None => return,
            Check::Returned => &mut self.returned,
            Check::Passed => &mut self.passed,
        };
        for (i, d) in detections.iter().enumerate() {
            after.features += 1;
            if let Some(px) = d.px {
                if nearest(px, truth) == i {
                    after.own += 1;
                } else {
                    after.other += 1;
                }
            }
        }
    }
}

/// Runs trial `trial` of `case` (measuring `measured` frames) into `tally`.
fn run_trial(case: &Case, trial: usize, measured: usize, tally: &mut Tally) {
    let trial_seed = seed::derive(case.seed, 0, trial);
    let mut rng = ChaCha8Rng::seed_from_u64(trial_seed);
    let passing = case.sweep == Sweep::Approach && trial % 2 == 1;
    let plan = plan(case, measured, passing, &mut rng);
    let clicks: Vec<Option<Vec2>> = plan.frames[0]
        .iter()
        .map(|p| Some(p + jitter(&mut rng, 1.0)))
        .collect();
    let render_settings = RenderSettings {
        dot_radius_m: case.radius_px * DEPTH_M / FOCAL_PX,
        blur_sigma_px: case.blur_sigma_px,
        ..RenderSettings::default()
    };
    let detector_settings = DetectorSettings {
        centroid: case.centroid,
        ..DetectorSettings::default()
    };
    let mut detector = Detector::new(detector_settings, &clicks);
    let measured_frames = plan.measured_from..plan.measured_from + plan.measured;
    for (i, truth) in plan.frames.iter().enumerate() {
        let frame_seed = seed::derive(trial_seed, 1, i);
        let frame = render::render(&render_settings, view(case, truth), frame_seed);
        let detections = detector.detect(&frame);
        if measured_frames.contains(&i) {
            tally.measure(detections, truth);
        }
        if i + 1 == plan.frames.len() {
            tally.check(plan.check, detections, truth);
        }
    }
}

/// Runs every trial of `case`: `frames` measured frames, [`MEASURED_PER_TRIAL`] a trial.
fn run_case(case: &Case, frames: usize) -> Tally {
    let mut tally = Tally::default();
    for trial in 0..frames.div_ceil(MEASURED_PER_TRIAL) {
        let measured = MEASURED_PER_TRIAL.min(frames - trial * MEASURED_PER_TRIAL);
        run_trial(case, trial, measured, &mut tally);
    }
    tally
}

/// The last frame of an approach trial, counted.
#[derive(Debug, Clone, Copy, Default)]
struct Afterwards {
    features: usize,
    /// Detected on their own dot.
    own: usize,
    /// Detected on the other dot.
    other: usize,
}

impl Afterwards {
    fn row(&self) -> AfterwardsRow {
        AfterwardsRow {
            features: self.features,
            own_share: share(self.own, self.features),
            other_share: share(self.other, self.features),
        }
    }
}

/// Which dot the trackers are on once two dots are far apart again.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AfterwardsRow {
    /// Features checked (2 per trial).
    pub features: usize,
    /// Share detected on their own dot.
    pub own_share: Real,
    /// Share detected on the other dot (a swap).
    pub other_share: Real,
}

/// One row of the results: a case and the detector's errors and statuses over its measured
/// frames. Shares are of the measured feature-frames, except `outlier_share` (of the
/// detections with a position); a share or error with nothing to count is `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectorRow {
    /// The sweep.
    pub sweep: Sweep,
    /// Dot radius, px.
    pub radius_px: Real,
    /// Blur σ, px.
    pub blur_sigma_px: Real,
    /// Centroid kind.
    pub centroid: CentroidKind,
    /// Border sweep: the distance of the dot's centre from the image's edge, radii.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub border_distance_radii: Option<Real>,
    /// Approach sweep: the separation of the dots' centres, radii.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub separation_radii: Option<Real>,
    /// Tilt sweep: the tilt of the disc's plane, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_deg: Option<Real>,
    /// Phase sweep: the sub-pixel phase of the dot's centre along u, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phase_u_px: Option<Real>,
    /// Tilt sweep: the offset of the outline's centroid from the projection of the centre
    /// along u ([`perspective_offset_px`]), px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub perspective_offset_u_px: Option<Real>,
    /// Measured frames.
    pub frames: usize,
    /// Measured feature-frames (frames × dots).
    pub feature_frames: usize,
    /// Detections with a position (`tracked` or `redetected`).
    pub detections: usize,
    /// ‖mean(detection − truth)‖, px.
    pub bias_px: Real,
    /// mean(detection − truth) along u, px.
    pub bias_u_px: Real,
    /// mean(detection − truth) along v, px.
    pub bias_v_px: Real,
    /// RMS of ‖detection − truth‖, px.
    pub error_px_rms: Real,
    /// Its 99th percentile (nearest rank), px.
    pub error_px_p99: Real,
    /// Its largest value, px.
    pub error_px_max: Real,
    /// Share of the detections further than `OUTLIER_PX` (3 px) from their truth.
    pub outlier_share: Real,
    /// Share `lost`.
    pub lost_share: Real,
    /// Share `rejected`.
    pub rejected_share: Real,
    /// Share `merged`.
    pub merged_share: Real,
    /// Detections nearer another dot's truth than their own.
    pub swaps: usize,
    /// Approach sweep: the trials whose dots went back the way they came (even trials),
    /// once they are far apart again.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub returned: Option<AfterwardsRow>,
    /// Approach sweep: the trials whose dots passed each other (odd trials), once they are
    /// far apart again.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub passed: Option<AfterwardsRow>,
}

/// `count / total`, NaN when `total` is 0.
fn share(count: usize, total: usize) -> Real {
    if total == 0 {
        Real::NAN
    } else {
        count as Real / total as Real
    }
}

/// The row of `case` from its tally.
fn row(case: &Case, frames: usize, t: &Tally) -> DetectorRow {
    let n = t.errors_px.len();
    let mean = t.errors_px.iter().sum::<Vec2>() / n.max(1) as Real;
    let mut norms: Vec<Real> = t.errors_px.iter().map(|e| e.norm()).collect();
    norms.sort_by(|a, b| a.total_cmp(b));
    let nan_if_none = |x: Real| if n == 0 { Real::NAN } else { x };
    let rank = ((0.99 * n as Real).ceil() as usize).clamp(1, n.max(1));
    let param = |sweep: Sweep| (case.sweep == sweep).then_some(case.param);
    let approach = case.sweep == Sweep::Approach;
    DetectorRow {
        sweep: case.sweep,
        radius_px: case.radius_px,
        blur_sigma_px: case.blur_sigma_px,
        centroid: case.centroid,
        border_distance_radii: param(Sweep::Border),
        separation_radii: param(Sweep::Approach),
        tilt_deg: param(Sweep::Tilt),
        phase_u_px: param(Sweep::Phase),
        perspective_offset_u_px: param(Sweep::Tilt)
            .map(|tilt| perspective_offset_px(case.radius_px, tilt).x),
        frames,
        feature_frames: t.feature_frames,
        detections: n,
        bias_px: nan_if_none(mean.norm()),
        bias_u_px: nan_if_none(mean.x),
        bias_v_px: nan_if_none(mean.y),
        error_px_rms: nan_if_none(
            (norms.iter().map(|e| e * e).sum::<Real>() / n.max(1) as Real).sqrt(),
        ),
        error_px_p99: norms.get(rank - 1).copied().unwrap_or(Real::NAN),
        error_px_max: norms.last().copied().unwrap_or(Real::NAN),
        outlier_share: share(norms.iter().filter(|&&e| e > OUTLIER_PX).count(), n),
        lost_share: share(t.lost, t.feature_frames),
        rejected_share: share(t.rejected, t.feature_frames),
        merged_share: share(t.merged, t.feature_frames),
        swaps: t.swaps,
        returned: approach.then(|| t.returned.row()),
        passed: approach.then(|| t.passed.row()),
    }
}

/// The study's tables.
#[derive(Debug)]
pub struct DetectorStudyOutcome {
    /// The settings it ran with.
    pub settings: DetectorStudySettings,
    /// One row per case run, sweep after sweep (cases not started before an interruption
    /// are missing).
    pub rows: Vec<DetectorRow>,
    /// Wall time, seconds.
    pub wall_secs: Real,
    /// Notes, interruption.
    pub meta: Meta,
}

/// Runs every case of every sweep, in parallel.
pub fn run(
    ctx: &Context,
    settings: &DetectorStudySettings,
) -> Result<DetectorStudyOutcome, ExperimentError> {
    settings.validate()?;
    let started = Instant::now();
    let cases = cases(settings);
    let indices: Vec<usize> = (0..cases.len()).collect();
    let bar = ctx.progress_bar(cases.len() as u64, "detector cases");
    let threads = super::worker_threads(settings.threads);
    let tallies = super::run_parallel(&indices, threads, ctx.stop, bar.as_ref(), |k| {
        run_case(&cases[k], settings.frames)
    });
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let rows = tallies
        .iter()
        .map(|(k, tally)| row(&cases[*k], settings.frames, tally))
        .collect();
    Ok(DetectorStudyOutcome {
        settings: settings.clone(),
        rows,
        wall_secs: started.elapsed().as_secs_f64(),
        meta: Meta {
            interrupted: ctx.stopped(),
            ..Meta::default()
        },
    })
}

/// `x` with `digits` decimals (no sign on a zero), `-` when not finite.
fn num(x: Real, digits: usize) -> String {
    if !x.is_finite() {
        return "-".into();
    }
    let text = format!("{x:.digits$}");
    match text.strip_prefix('-') {
        Some(unsigned) if unsigned.chars().all(|c| c == '0' || c == '.') => unsigned.into(),
        _ => text,
    }
}

/// A share as a percentage with one decimal, `-` when not finite.
fn pct(x: Real) -> String {
    if x.is_finite() {
        format!("{:.1}%", 100.0 * x)
    } else {
        "-".into()
    }
}

impl DetectorStudyOutcome {
    /// The rows of one sweep.
    fn of(&self, sweep: Sweep) -> Vec<DetectorRow> {
        self.rows
            .iter()
            .filter(|r| r.sweep == sweep)
            .cloned()
            .collect()
    }

    /// Sweep 1's table.
    fn accuracy_table(&self) -> String {
        let columns: &[Column<DetectorRow>] = &[
            ("radius px", &|r| r.radius_px.to_string()),
            ("blur σ px", &|r| r.blur_sigma_px.to_string()),
            ("centroid", &|r| r.centroid.as_str().into()),
            ("bias px", &|r| num(r.bias_px, 3)),
            ("RMS px", &|r| num(r.error_px_rms, 3)),
            ("99 % px", &|r| num(r.error_px_p99, 3)),
            ("max px", &|r| num(r.error_px_max, 3)),
            ("lost", &|r| pct(r.lost_share)),
            ("rejected", &|r| pct(r.rejected_share)),
        ];
        report::render_columns(columns, &self.of(Sweep::Accuracy))
    }

    /// Sweep 2's table.
    fn border_table(&self) -> String {
        let edge = |r: &DetectorRow| r.border_distance_radii.unwrap_or(Real::NAN);
        let columns: &[Column<DetectorRow>] = &[
            ("edge radii", &|r| edge(r).to_string()),
            ("edge px", &|r| num(edge(r) * r.radius_px, 2)),
            ("bias u px", &|r| num(r.bias_u_px, 3)),
            ("RMS px", &|r| num(r.error_px_rms, 3)),
            ("99 % px", &|r| num(r.error_px_p99, 3)),
            ("max px", &|r| num(r.error_px_max, 3)),
            ("outliers", &|r| pct(r.outlier_share)),
            ("lost", &|r| pct(r.lost_share)),
            ("rejected", &|r| pct(r.rejected_share)),
        ];
        report::render_columns(columns, &self.of(Sweep::Border))
    }

    /// Sweep 3's table.
    fn approach_table(&self) -> String {
        let apart = |r: &DetectorRow| r.separation_radii.unwrap_or(Real::NAN);
        let after = |a: &Option<AfterwardsRow>, own: bool| {
            pct(a
                .as_ref()
                .map_or(Real::NAN, |a| if own { a.own_share } else { a.other_share }))
        };
        let columns: &[Column<DetectorRow>] = &[
            ("sep. radii", &|r| apart(r).to_string()),
            ("gap px", &|r| num((apart(r) - 2.0) * r.radius_px, 2)),
            ("merged", &|r| pct(r.merged_share)),
            ("rejected", &|r| pct(r.rejected_share)),
            ("lost", &|r| pct(r.lost_share)),
            ("outliers", &|r| pct(r.outlier_share)),
            ("swaps", &|r| r.swaps.to_string()),
            ("RMS px", &|r| num(r.error_px_rms, 3)),
            ("99 % px", &|r| num(r.error_px_p99, 3)),
            ("back: own", &|r| after(&r.returned, true)),
            ("back: other", &|r| after(&r.returned, false)),
            ("passed: own", &|r| after(&r.passed, true)),
            ("passed: other", &|r| after(&r.passed, false)),
        ];
        report::render_columns(columns, &self.of(Sweep::Approach))
    }

    /// Sweep 4's table.
    fn tilt_table(&self) -> String {
        let columns: &[Column<DetectorRow>] = &[
            ("tilt °", &|r| r.tilt_deg.unwrap_or(Real::NAN).to_string()),
            ("geometry u px", &|r| {
                num(r.perspective_offset_u_px.unwrap_or(Real::NAN), 3)
            }),
            ("bias u px", &|r| num(r.bias_u_px, 3)),
            ("bias v px", &|r| num(r.bias_v_px, 3)),
            ("RMS px", &|r| num(r.error_px_rms, 3)),
            ("99 % px", &|r| num(r.error_px_p99, 3)),
            ("lost", &|r| pct(r.lost_share)),
            ("rejected", &|r| pct(r.rejected_share)),
        ];
        report::render_columns(columns, &self.of(Sweep::Tilt))
    }

    /// Sweep 5's table.
    fn phase_table(&self) -> String {
        let columns: &[Column<DetectorRow>] = &[
            ("phase u px", &|r| {
                r.phase_u_px.unwrap_or(Real::NAN).to_string()
            }),
            ("bias u px", &|r| num(r.bias_u_px, 3)),
            ("bias v px", &|r| num(r.bias_v_px, 3)),
            ("RMS px", &|r| num(r.error_px_rms, 3)),
            ("99 % px", &|r| num(r.error_px_p99, 3)),
            ("lost", &|r| pct(r.lost_share)),
            ("rejected", &|r| pct(r.rejected_share)),
        ];
        report::render_columns(columns, &self.of(Sweep::Phase))
    }
}

impl Outcome for DetectorStudyOutcome {
    fn results(&self) -> Results {
        let s = &self.settings;
        Results::experiment(
            NAME,
            s.seed,
            &self.rows,
            serde_json::json!({
                "experiment": NAME,
                "settings": s,
                "image_px": [IMAGE_PX, IMAGE_PX],
                "focal_px": FOCAL_PX,
                "depth_m": DEPTH_M,
                "render": RenderSettings::default(),
                "measured_per_trial": MEASURED_PER_TRIAL,
                "outlier_px": OUTLIER_PX,
                "wall_secs": self.wall_secs,
            }),
        )
    }

    fn render_results(&self) -> String {
        let s = &self.settings;
        let render = RenderSettings::default();
        let mut out = format!(
            "detector: {} measured frames per case, seed {}; {IMAGE_PX} × {IMAGE_PX} px, f = {FOCAL_PX} px, dots at {DEPTH_M} m, read noise σ {} grey, default detector ({:.1} s wall)\n",
            s.frames, s.seed, render.read_noise_grey, self.wall_secs
        );
        let sweeps = [
            (Sweep::Accuracy, "1. accuracy: one fronto-parallel dot at a random sub-pixel position".to_string(), self.accuracy_table()),
            (Sweep::Border, format!("2. border: a {} px dot, its centre this far from the image's left edge (outliers: > {OUTLIER_PX} px off)", s.dot_radius_px), self.border_table()),
            (Sweep::Approach, format!("3. approach: two {} px dots this far apart; {APPROACH_START_RADII} radii apart again (back or passed), each tracker on its own dot or the other", s.dot_radius_px), self.approach_table()),
            (Sweep::Tilt, format!("4. tilt: a {} px disc turned about the camera's y axis; geometry = its outline's centroid − the projection of its centre", s.dot_radius_px), self.tilt_table()),
            (Sweep::Phase, format!("5. phase: a still {} px dot, its centre at this sub-pixel u (v at 0.5); only the read noise changes between frames", s.dot_radius_px), self.phase_table()),
        ];
        for (sweep, title, table) in sweeps {
            if self.rows.iter().any(|r| r.sweep == sweep) {
                out += &format!("\n{title}\n{table}");
            }
        }
        out
    }

    outcome_fields!(meta);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_case_has_its_own_seed() {
        let cases = cases(&DetectorStudySettings::default());
        assert_eq!(cases.len(), 8 * 4 * 2 + 11 + 12 + 5 + 10);
        let mut seeds: Vec<u64> = cases.iter().map(|c| c.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), cases.len());
    }

    #[test]
    fn plans_measure_where_they_say_and_move_in_small_steps() {
        let s = DetectorStudySettings::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in cases(&s) {
            for passing in [false, true] {
                let p = plan(&case, 3, passing, &mut rng);
                assert!(p.measured_from >= 1 && p.measured_from + 3 <= p.frames.len());
                // A lead-in step, or a jitter of at most ±1 px per axis around a position.
                let limit = STEP_RADII * case.radius_px + 8.0_f64.sqrt() + 1e-9;
                for pair in p.frames.windows(2) {
                    for (a, b) in pair[0].iter().zip(&pair[1]) {
                        assert!((a - b).norm() <= limit, "{case:?}: {a} → {b}");
                    }
                }
                if case.sweep == Sweep::Approach {
                    let (first, last) = (&p.frames[0], &p.frames[p.frames.len() - 1]);
                    let far = case.param.max(APPROACH_START_RADII) * case.radius_px;
                    assert!(((last[0] - last[1]).norm() - far).abs() < 1e-9);
                    // Passing at a separation below far/√2, the line from dot 0 to dot 1
                    // turns by more than 90°; returning, it does not turn.
                    let turned = (first[0] - first[1]).dot(&(last[0] - last[1])) < 0.0;
                    let below = case.param < APPROACH_START_RADII / 2.0_f64.sqrt();
                    assert_eq!(turned, passing && below, "{case:?}");
                }
            }
        }
    }

    #[test]
    fn a_rows_statistics_come_from_its_tally() {
        let case = cases(&DetectorStudySettings::default())[0];
        let tally = Tally {
            feature_frames: 4,
            errors_px: vec![
                Vec2::new(3.0, 4.0),
                Vec2::new(-3.0, -4.0),
                Vec2::new(0.0, 1.0),
            ],
            lost: 1,
            ..Tally::default()
        };
        let r = row(&case, 4, &tally);
        assert!((r.bias_px - 1.0 / 3.0).abs() < 1e-12);
        assert!((r.error_px_rms - (51.0_f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!((r.error_px_p99, r.error_px_max), (5.0, 5.0));
        assert!((r.outlier_share - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((r.lost_share, r.rejected_share), (0.25, 0.0));
        let empty = row(&case, 4, &Tally::default());
        assert!(empty.error_px_rms.is_nan() && empty.lost_share.is_nan());
    }
}
