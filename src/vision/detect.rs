//! A vpDot2-style dot tracker, one per feature, in the controller's world: it sees only
//! frames (through [`Frame`]), never the scene.
//!
//! The method follows ViSP's `vpDot2` (initialise from a click, then track in a search
//! window around the last position), with this crate's choices:
//!
//! 1. **Initialisation** (the first frame given to [`Detector::detect`]): around each click
//!    a window is read (grown until the dot fits in it and the window shows contrast); its
//!    darkest and high-percentile grey levels give a first threshold; the region nearest to
//!    the click (within [`DetectorSettings::gate_px`]) is the dot. Its low-percentile grey
//!    level and the window's high percentile are the *learnt* dot and background levels
//!    ([`DotLevels`]), fixed from then on; the region found with the learnt threshold sets
//!    the position and the reference area.
//! 2. **Tracking**: the search window's half size is
//!    `search_half_size_factor × radius + search_margin_px` (radius from the reference
//!    area), clipped to the image. Pixels darker than the learnt threshold are labelled in
//!    8-connected regions; regions of at least `min_area_px` pixels are candidates; the one
//!    whose centroid is nearest to the last position within `gate_px` is picked. When the
//!    picked region (or, with none picked, any candidate) touches an edge of the window that
//!    is not the image's border, the window is doubled once and the search repeated, so a
//!    large move or a large dot is not cut by the window.
//! 3. **Association**: two trackers that picked regions sharing pixels are both
//!    [`DetectionStatus::Merged`]. A lost tracker never takes (or merges with) a region
//!    another tracker picked this frame.
//! 4. **Checks**: the fill ratio `area / (π a b)` of the region's moment ellipse must be at
//!    least `min_fill_ratio`, and the area must be within a factor `1 + area_tolerance` of
//!    the reference area (the last accepted area of a region that did not touch the image's
//!    border). A region cut by the image's border is still reported (its centroid is biased
//!    towards the inside: that is what a real detector does), and only the upper bound
//!    applies to it (the border explains a smaller area, nothing explains a larger one); it
//!    does not update the reference area. A failed check is [`DetectionStatus::Rejected`]
//!    and the tracker keeps its last good state.
//! 5. **Loss and re-detection**: no candidate within the gate is
//!    [`DetectionStatus::Lost`]. From the next frame on, a lost tracker still searches its
//!    window around its last good position; if that finds nothing and `redetect` is on, it
//!    labels the whole image with its learnt threshold, skips regions another tracker took
//!    this frame, keeps those passing the area and shape checks against its reference area,
//!    and takes the nearest to its last position. Found either way, it is
//!    [`DetectionStatus::Redetected`], then [`DetectionStatus::Tracked`] from the following
//!    frame.
//!
//! A feature whose click is `None`, or whose click found no dot, has nothing learnt: it is
//! `Lost` (it has no levels, area or position to re-detect it with) until it is clicked
//! again ([`Detector::click`]); the next frame initialises it as the first frame does.
//!
//! Centroids are in image coordinates: pixel `(x, y)` covers `[x, x + 1) × [y, y + 1)`, so
//! a one-pixel region at `(x, y)` has its centroid at `(x + 0.5, y + 0.5)`.
//!
//! After the first frames, a frame allocates nothing (every buffer is reused). Everything is
//! sequential and in feature order, so the output is a pure function of the frames.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::{Frame, Rect};
use crate::math::Vec2;

/// How a region's centroid is computed from its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CentroidKind {
    /// Each pixel of the region weighs `max(0, background − I)` (the learnt background
    /// level): sub-pixel accurate on blurred dots. The default.
    #[default]
    GreyWeighted,
    /// Each pixel of the region weighs 1.
    Binary,
}

impl CentroidKind {
    /// The name used in the settings (`"grey_weighted"`, `"binary"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::GreyWeighted => "grey_weighted",
            Self::Binary => "binary",
        }
    }
}

/// The dot detector's settings, `[camera.detector]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorSettings {
    /// Centroid from grey-weighted or binary moments. Default `grey_weighted`.
    pub centroid: CentroidKind,
    /// Where the threshold lies between the dot's and the background's grey levels learnt at
    /// initialisation: `level = dot + fraction · (background − dot)`; pixels darker than the
    /// level belong to dots. In (0, 1). Default 0.5.
    pub threshold_fraction: f64,
    /// Search window half size = this factor × the dot's radius (from its reference area)
    /// + `search_margin_px`. At least 1. Default 2.5.
    pub search_half_size_factor: f64,
    /// Added to the search window's half size, px. Default 6.
    pub search_margin_px: f64,
    /// Largest accepted move of a dot's centroid between frames, px. Default 25.
    pub gate_px: f64,
    /// The area may change by this factor between frames: accepted if
    /// `area / reference` is in `[1/(1+t), 1+t]`. Default 0.6.
    pub area_tolerance: f64,
    /// Smallest region kept, px. Default 4.
    pub min_area_px: f64,
    /// Shape check: smallest `area / (π a b)` of the region's moment ellipse (semi-axes
    /// `a`, `b`); a filled disc or ellipse has about 1. In [0, 1]. Default 0.6.
    pub min_fill_ratio: f64,
    /// Re-detect a lost dot in the whole image. Default true.
    pub redetect: bool,
}

impl Default for DetectorSettings {
    fn default() -> Self {
        Self {
            centroid: CentroidKind::GreyWeighted,
            threshold_fraction: 0.5,
            search_half_size_factor: 2.5,
            search_margin_px: 6.0,
            gate_px: 25.0,
            area_tolerance: 0.6,
            min_area_px: 4.0,
            min_fill_ratio: 0.6,
            redetect: true,
        }
    }
}

/// Largest accepted window factor, margin and gate (px); beyond any image.
const MAX_SETTING_PX: f64 = 65_536.0;

impl DetectorSettings {
    /// Rejects non-finite and out-of-range values; the message starts with the key,
    /// `camera.detector.<key>`.
    pub fn validate(&self) -> Result<(), String> {
        let check = |key: &str, value: f64, ok: bool, range: &str| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(format!(
                    "camera.detector.{key} = {value}: must be in {range}"
                ))
            }
        };
        let s = self;
        let f = s.threshold_fraction;
        check("threshold_fraction", f, f > 0.0 && f < 1.0, "(0, 1)")?;
        let k = s.search_half_size_factor;
        check(
            "search_half_size_factor",
            k,
            (1.0..=1e3).contains(&k),
            "[1, 1000]",
        )?;
        let m = s.search_margin_px;
        check(
            "search_margin_px",
            m,
            (0.0..=MAX_SETTING_PX).contains(&m),
            "[0, 65536]",
        )?;
        let g = s.gate_px;
        check("gate_px", g, g > 0.0 && g <= MAX_SETTING_PX, "(0, 65536]")?;
        let t = s.area_tolerance;
        check("area_tolerance", t, t > 0.0 && t <= 1e3, "(0, 1000]")?;
        let a = s.min_area_px;
        check("min_area_px", a, (1.0..=1e9).contains(&a), "[1, 1e9]")?;
        let r = s.min_fill_ratio;
        check("min_fill_ratio", r, (0.0..=1.0).contains(&r), "[0, 1]")
    }
}

/// What a tracker made of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionStatus {
    /// Found in the search window and accepted.
    Tracked,
    /// Found again after being lost (in its search window or by the whole-image scan);
    /// `Tracked` from the next frame.
    Redetected,
    /// No region within the gate (or nothing learnt to look for).
    Lost,
    /// Another tracker picked the same region (both are `Merged`).
    Merged,
    /// A region was found but failed the area or shape check; the tracker keeps its last
    /// good state.
    Rejected,
}

impl DetectionStatus {
    /// The snake-case name (as serialised).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Tracked => "tracked",
            Self::Redetected => "redetected",
            Self::Lost => "lost",
            Self::Merged => "merged",
            Self::Rejected => "rejected",
        }
    }

    /// Whether a position is reported (`Tracked` or `Redetected`).
    pub fn has_position(self) -> bool {
        matches!(self, Self::Tracked | Self::Redetected)
    }
}

/// One feature's detection in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Detection {
    /// The centroid in image coordinates, px; `None` unless `Tracked` or `Redetected`.
    pub px: Option<Vec2>,
    /// What the tracker made of the frame.
    pub status: DetectionStatus,
    /// The area of the region found (also when `Merged` or `Rejected`), px; 0 when `Lost`.
    pub area_px: f64,
}

impl Detection {
    const LOST: Self = Self {
        px: None,
        status: DetectionStatus::Lost,
        area_px: 0.0,
    };
}

/// The grey levels a tracker learnt from its feature's first frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DotLevels {
    /// The dot's grey level: a low percentile of its region's pixels.
    pub dot_grey: f64,
    /// The background's grey level: a high percentile of the initial window.
    pub background_grey: f64,
    /// Pixels darker than this belong to dots: `dot + threshold_fraction · (background − dot)`.
    pub threshold_grey: f64,
}

impl DotLevels {
    fn new(dot_grey: f64, background_grey: f64, fraction: f64) -> Self {
        Self {
            dot_grey,
            background_grey,
            threshold_grey: dot_grey + fraction * (background_grey - dot_grey),
        }
    }

    /// `I < threshold_grey` as an integer comparison: `I < ceil(threshold_grey)`.
    fn below(&self) -> u16 {
        self.threshold_grey.ceil().clamp(0.0, 256.0) as u16
    }
}

/// Initialisation: first window half size, px.
const INIT_HALF_PX: f64 = 16.0;
/// Initialisation: windows tried (doubling each time).
const INIT_ATTEMPTS: usize = 8;
/// Initialisation: the window must span at least this many grey levels (darkest to the
/// high percentile) to hold a dot.
const MIN_CONTRAST_GREY: f64 = 20.0;
/// Percentile of the region's pixels taken as the dot's grey level.
const DOT_PERCENTILE: f64 = 0.05;
/// Percentile of the window's pixels taken as the background's grey level.
const BACKGROUND_PERCENTILE: f64 = 0.95;

/// Region touches the window's left, right, top, bottom column / row.
const LEFT: u8 = 1;
const RIGHT: u8 = 2;
const TOP: u8 = 4;
const BOTTOM: u8 = 8;

/// Moments of one 8-connected region of a labelled window (coordinates local to it).
#[derive(Debug, Clone, Copy, Default)]
struct Region {
    /// `Labeller::pixels[start..end]` are the region's pixels ([`pack`]ed window coordinates).
    start: usize,
    end: usize,
    area: usize,
    sum_x: f64,
    sum_y: f64,
    sum_xx: f64,
    sum_yy: f64,
    sum_xy: f64,
    sum_w: f64,
    sum_wx: f64,
    sum_wy: f64,
    /// `LEFT | RIGHT | TOP | BOTTOM`: the window edges the region touches.
    edges: u8,
}

impl Region {
    fn add(&mut self, x: usize, y: usize, weight: f64, (width, height): (usize, usize)) {
        let (xf, yf) = (x as f64, y as f64);
        self.area += 1;
        self.sum_x += xf;
        self.sum_y += yf;
        self.sum_xx += xf * xf;
        self.sum_yy += yf * yf;
        self.sum_xy += xf * yf;
        self.sum_w += weight;
        self.sum_wx += weight * xf;
        self.sum_wy += weight * yf;
        let edge = |on: bool, bit: u8| if on { bit } else { 0 };
        self.edges |= edge(x == 0, LEFT)
            | edge(x + 1 == width, RIGHT)
            | edge(y == 0, TOP)
            | edge(y + 1 == height, BOTTOM);
    }

    /// `area / (π a b)` of the moment ellipse, each pixel a unit square (variance + 1/12).
    fn fill_ratio(&self) -> f64 {
        let n = self.area as f64;
        let (mx, my) = (self.sum_x / n, self.sum_y / n);
        let var_x = self.sum_xx / n - mx * mx + 1.0 / 12.0;
        let var_y = self.sum_yy / n - my * my + 1.0 / 12.0;
        let cov = self.sum_xy / n - mx * my;
        let det = (var_x * var_y - cov * cov).max(1e-12);
        n / (4.0 * PI * det.sqrt())
    }

    /// The region seen in the image: `rect` is the labelled window, `image` the image size.
    fn blob(&self, rect: Rect, image: (u32, u32), kind: CentroidKind) -> Blob {
        let n = self.area as f64;
        let (cx, cy) = match kind {
            CentroidKind::GreyWeighted if self.sum_w > 0.0 => {
                (self.sum_wx / self.sum_w, self.sum_wy / self.sum_w)
            }
            _ => (self.sum_x / n, self.sum_y / n),
        };
        let at_left = rect.x0 == 0;
        let at_right = rect.x0 + rect.width == image.0;
        let at_top = rect.y0 == 0;
        let at_bottom = rect.y0 + rect.height == image.1;
        let border = |bit: u8, at_image: bool| self.edges & bit != 0 && at_image;
        let inner = |bit: u8, at_image: bool| self.edges & bit != 0 && !at_image;
        Blob {
            centroid_px: Vec2::new(f64::from(rect.x0) + cx + 0.5, f64::from(rect.y0) + cy + 0.5),
            area_px: n,
            fill_ratio: self.fill_ratio(),
            cut_by_window: inner(LEFT, at_left)
                || inner(RIGHT, at_right)
                || inner(TOP, at_top)
                || inner(BOTTOM, at_bottom),
            cut_by_image: border(LEFT, at_left)
                || border(RIGHT, at_right)
                || border(TOP, at_top)
                || border(BOTTOM, at_bottom),
        }
    }
}

/// A region in image coordinates.
#[derive(Debug, Clone, Copy)]
struct Blob {
    centroid_px: Vec2,
    area_px: f64,
    fill_ratio: f64,
    /// Touches an edge of the search window that is not the image's border.
    cut_by_window: bool,
    /// Touches the image's border.
    cut_by_image: bool,
}

/// Connected-component labelling of a thresholded window: 8-connectivity, breadth-first
/// flood fill whose queue is also the region's pixel list.
///
/// Hand-written rather than `imageproc`'s `connected_components`: the windows are small
/// (a few thousand pixels), the moments are accumulated during the fill, the buffers are
/// reused from frame to frame (no allocation per frame), and it adds no dependency.
#[derive(Debug, Default)]
struct Labeller {
    /// `(width + 2) × (height + 2)`, the window in a one-pixel frame of background:
    /// 0 background, 1 foreground not yet visited, 2 visited.
    mask: Vec<u8>,
    /// The pixels of every kept region, region after region (window indices).
    pixels: Vec<u32>,
    /// The regions of at least the minimum area.
    regions: Vec<Region>,
    size: (usize, usize),
}

/// A pixel's window coordinates in one `u32` (`x` low, `y` high; a window side is at most
/// 65 536 px).
fn pack(x: usize, y: usize) -> u32 {
    (y as u32) << 16 | x as u32
}

/// See [`pack`].
fn unpack(p: u32) -> (usize, usize) {
    ((p & 0xffff) as usize, (p >> 16) as usize)
}

/// The row-major index of a [`pack`]ed pixel of an image `width` wide.
fn image_index(p: u32, width: usize) -> usize {
    let (x, y) = unpack(p);
    y * width + x
}

const FOREGROUND: u8 = 1;
const VISITED: u8 = 2;

impl Labeller {
    /// Labels the pixels of `grey` (`width × height`, row by row) darker than `below`
    /// (`I < below`); keeps the regions of at least `min_area` pixels. Grey weights are
    /// `max(0, background − I)`.
    fn label(
        &mut self,
        grey: &[u8],
        size: (usize, usize),
        below: u16,
        background: f64,
        min_area: usize,
    ) {
        let (width, height) = size;
        self.size = size;
        // A one-pixel background frame around the window: no bounds checks in the fill.
        let padded = width + 2;
        self.mask.clear();
        self.mask.resize(padded * (height + 2), 0);
        for (row, out) in grey
            .chunks_exact(width.max(1))
            .zip(self.mask.chunks_exact_mut(padded).skip(1))
        {
            for (m, &g) in out[1..=width].iter_mut().zip(row) {
                *m = u8::from(u16::from(g) < below);
            }
        }
        self.pixels.clear();
        self.regions.clear();
        let mut seed = 0;
        while let Some(offset) = self.mask[seed..].iter().position(|&m| m == FOREGROUND) {
            seed += offset;
            let region = self.flood(grey, seed, background);
            if region.area >= min_area {
                self.regions.push(region);
            } else {
                self.pixels.truncate(region.start);
            }
            seed += 1;
        }
    }

    /// The 8-connected region of the foreground pixel at padded-mask index `seed`.
    fn flood(&mut self, grey: &[u8], seed: usize, background: f64) -> Region {
        let (width, _) = self.size;
        let padded = width + 2;
        let neighbours: [(isize, isize); 8] = [
            (-1, -1),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ];
        let start = self.pixels.len();
        let mut region = Region {
            start,
            ..Region::default()
        };
        self.mask[seed] = VISITED;
        self.pixels.push(pack(seed % padded - 1, seed / padded - 1));
        let mut head = start;
        while head < self.pixels.len() {
            let (x, y) = unpack(self.pixels[head]);
            head += 1;
            let weight = (background - f64::from(grey[y * width + x])).max(0.0);
            region.add(x, y, weight, self.size);
            let i = (y + 1) * padded + x + 1;
            for (dx, dy) in neighbours {
                let j = i.wrapping_add_signed(dy * padded as isize + dx);
                if self.mask[j] == FOREGROUND {
                    self.mask[j] = VISITED;
                    let (nx, ny) = (x.wrapping_add_signed(dx), y.wrapping_add_signed(dy));
                    self.pixels.push(pack(nx, ny));
                }
            }
        }
        region.end = self.pixels.len();
        region
    }
}

/// A tracker's state.
#[derive(Debug, Clone)]
struct Track {
    click_px: Option<Vec2>,
    /// Initialised from `click_px` on the next frame (the first frame, or after
    /// [`Detector::click`]).
    pending: bool,
    /// `None`: nothing learnt (no click, or no dot at it); `Lost` for good.
    levels: Option<DotLevels>,
    /// Last accepted centroid, px.
    last_px: Vec2,
    /// Reference area: the last accepted area of a region not cut by the image's border
    /// (or, while there has been none, the last accepted area), px.
    ref_area_px: f64,
    /// Whether `ref_area_px` comes from a region not cut by the image's border.
    ref_full: bool,
    lost: bool,
}

/// The region a tracker picked this frame; its pixels are `Detector::taken_px[taken.0..taken.1]`.
#[derive(Debug, Clone, Copy)]
struct Pick {
    blob: Blob,
    taken: (usize, usize),
}

/// One vpDot2-style tracker per feature (see the [module documentation](self)).
#[derive(Debug)]
pub struct Detector {
    settings: DetectorSettings,
    tracks: Vec<Track>,
    detections: Vec<Detection>,
    /// Per tracker: initialised (from its click) this frame.
    initialising: Vec<bool>,
    image_size: (u32, u32),
    /// The search window's grey levels.
    window: Vec<u8>,
    labeller: Labeller,
    picks: Vec<Option<Pick>>,
    merged: Vec<bool>,
    was_lost: Vec<bool>,
    /// Image indices of the pixels picked this frame (all trackers).
    taken_px: Vec<u32>,
    /// Per image pixel: 1 + the tracker that took it this frame, 0 if none.
    owner: Vec<u32>,
    /// The whole frame, read (once per frame) when a lost tracker scans it.
    whole: Vec<u8>,
    whole_read: bool,
    whole_labeller: Labeller,
    /// `(below, background)` the whole frame is labelled with this frame, if any.
    whole_key: Option<(u16, u64)>,
}

impl Detector {
    /// One tracker per click (image coordinates, px; the caller gives the first frame's
    /// projections). A `None` click starts, and stays, `Lost`. The first frame given to
    /// [`Detector::detect`] initialises the trackers.
    pub fn new(settings: DetectorSettings, clicks_px: &[Option<Vec2>]) -> Self {
        let tracks: Vec<Track> = clicks_px
            .iter()
            .map(|&click_px| Track {
                click_px,
                pending: true,
                levels: None,
                last_px: click_px.unwrap_or_else(Vec2::zeros),
                ref_area_px: 0.0,
                ref_full: false,
                lost: true,
            })
            .collect();
        let n = tracks.len();
        Self {
            settings,
            tracks,
            detections: vec![Detection::LOST; n],
            initialising: vec![false; n],
            image_size: (0, 0),
            window: Vec::new(),
            labeller: Labeller::default(),
            picks: vec![None; n],
            merged: vec![false; n],
            was_lost: vec![false; n],
            taken_px: Vec::new(),
            owner: Vec::new(),
            whole: Vec::new(),
            whole_read: false,
            whole_labeller: Labeller::default(),
            whole_key: None,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &DetectorSettings {
        &self.settings
    }

    /// Clicks feature `feature` again at `click_px` (image coordinates, px) when it has
    /// nothing learnt (no click at the start, or no dot found at it): the next frame
    /// initialises it from this click. Returns whether the click was taken (`false` for a
    /// feature that has learnt its dot, or does not exist).
    pub fn click(&mut self, feature: usize, click_px: Vec2) -> bool {
        match self.tracks.get_mut(feature) {
            Some(track) if track.levels.is_none() => {
                track.click_px = Some(click_px);
                track.last_px = click_px;
                track.pending = true;
                true
            }
            _ => false,
        }
    }

    /// Whether feature `feature` has learnt its dot (its levels and reference area).
    pub fn has_learnt(&self, feature: usize) -> bool {
        self.levels(feature).is_some()
    }

    /// The grey levels feature `feature` learnt at initialisation (`None` before the first
    /// frame, or if nothing was learnt).
    pub fn levels(&self, feature: usize) -> Option<DotLevels> {
        self.tracks.get(feature).and_then(|t| t.levels)
    }

    /// Detects every feature in `frame`: one [`Detection`] per feature, in feature order.
    /// The first call initialises the trackers from the clicks (a later call, those clicked
    /// since).
    pub fn detect(&mut self, frame: &dyn Frame) -> &[Detection] {
        self.begin_frame(frame);
        for i in 0..self.tracks.len() {
            self.initialising[i] = std::mem::take(&mut self.tracks[i].pending);
            self.picks[i] = if self.initialising[i] {
                self.initialise(frame, i)
            } else {
                self.search(frame, i)
            };
        }
        self.mark_merges();
        for i in 0..self.tracks.len() {
            self.detections[i] = self.judge(i, self.initialising[i]);
        }
        if self.settings.redetect {
            for i in 0..self.tracks.len() {
                let lost = self.detections[i].status == DetectionStatus::Lost;
                let learnt = self.tracks[i].levels.is_some();
                if lost && self.was_lost[i] && learnt && !self.initialising[i] {
                    self.detections[i] = self.redetect(frame, i);
                }
            }
        }
        for &px in &self.taken_px {
            self.owner[px as usize] = 0;
        }
        &self.detections
    }

    fn begin_frame(&mut self, frame: &dyn Frame) {
        let (width, height) = frame.size_px();
        if self.image_size != (width, height) || self.owner.is_empty() {
            self.image_size = (width, height);
            self.owner.clear();
            self.owner.resize(width as usize * height as usize, 0);
        }
        self.taken_px.clear();
        self.whole_read = false;
        self.whole_key = None;
        for (i, track) in self.tracks.iter().enumerate() {
            self.was_lost[i] = track.lost;
            self.merged[i] = false;
        }
    }

    /// Labels `rect` of `frame` with `levels` into `self.labeller`.
    fn label_window(&mut self, frame: &dyn Frame, rect: Rect, levels: &DotLevels) {
        frame.read(rect, &mut self.window);
        let size = (rect.width as usize, rect.height as usize);
        let min_area = self.settings.min_area_px.ceil() as usize;
        self.labeller.label(
            &self.window,
            size,
            levels.below(),
            levels.background_grey,
            min_area,
        );
    }

    /// The labelled region (of `self.labeller`, window `rect`) whose centroid is nearest to
    /// `to_px` within the gate.
    fn nearest_in_window(&self, rect: Rect, to_px: Vec2) -> Option<(usize, Blob)> {
        let mut best: Option<(usize, Blob, f64)> = None;
        for (k, region) in self.labeller.regions.iter().enumerate() {
            let blob = region.blob(rect, self.image_size, self.settings.centroid);
            let distance_px = (blob.centroid_px - to_px).norm();
            if distance_px <= self.settings.gate_px && best.is_none_or(|b| distance_px < b.2) {
                best = Some((k, blob, distance_px));
            }
        }
        best.map(|(k, blob, _)| (k, blob))
    }

    /// Copies region `k` of `self.labeller` (window `rect`) into `taken_px` as image indices.
    fn take(&mut self, k: usize, rect: Rect, blob: Blob) -> Pick {
        let region = self.labeller.regions[k];
        let image_width = self.image_size.0 as usize;
        let start = self.taken_px.len();
        for &p in &self.labeller.pixels[region.start..region.end] {
            let (x, y) = unpack(p);
            let image_index = (rect.y0 as usize + y) * image_width + rect.x0 as usize + x;
            self.taken_px.push(image_index as u32);
        }
        Pick {
            blob,
            taken: (start, self.taken_px.len()),
        }
    }

    /// Tracking: the nearest region within the gate in the search window (grown once when
    /// the window cuts a region).
    fn search(&mut self, frame: &dyn Frame, i: usize) -> Option<Pick> {
        let track = &self.tracks[i];
        let levels = track.levels?;
        let last_px = track.last_px;
        let radius_px = (track.ref_area_px / PI).sqrt();
        let (width, height) = self.image_size;
        let mut half_px =
            self.settings.search_half_size_factor * radius_px + self.settings.search_margin_px;
        for attempt in 0..2 {
            let rect = Rect::around(last_px.x, last_px.y, half_px, width, height);
            if rect.area() == 0 {
                return None;
            }
            self.label_window(frame, rect, &levels);
            let best = self.nearest_in_window(rect, last_px);
            let cut = match best {
                Some((_, blob)) => blob.cut_by_window,
                None => self.labeller.regions.iter().any(|r| {
                    r.blob(rect, self.image_size, self.settings.centroid)
                        .cut_by_window
                }),
            };
            if cut && attempt == 0 {
                half_px *= 2.0;
                continue;
            }
            return best.map(|(k, blob)| self.take(k, rect, blob));
        }
        None
    }

    /// Marks the picked pixels' owners: trackers (not lost) whose picks share pixels are
    /// merged; then a lost tracker's pick is dropped if another tracker took any of its
    /// pixels (a lost tracker must not steal, or merge with, another's dot).
    fn mark_merges(&mut self) {
        for pass_lost in [false, true] {
            for i in 0..self.tracks.len() {
                if self.was_lost[i] != pass_lost {
                    continue;
                }
                let Some(pick) = self.picks[i] else { continue };
                let pixels = &self.taken_px[pick.taken.0..pick.taken.1];
                if pass_lost && pixels.iter().any(|&px| self.owner[px as usize] != 0) {
                    self.picks[i] = None;
                    continue;
                }
                let me = i as u32 + 1;
                for &px in pixels {
                    let owner = &mut self.owner[px as usize];
                    if *owner == 0 {
                        *owner = me;
                    } else if *owner != me {
                        self.merged[i] = true;
                        self.merged[*owner as usize - 1] = true;
                    }
                }
            }
        }
    }

    /// The area and shape checks of `blob` against track `i`'s reference.
    fn passes_checks(&self, i: usize, blob: &Blob) -> bool {
        let track = &self.tracks[i];
        if blob.fill_ratio < self.settings.min_fill_ratio {
            return false;
        }
        if !track.ref_full {
            return true;
        }
        let grow = 1.0 + self.settings.area_tolerance;
        let ratio = blob.area_px / track.ref_area_px;
        ratio <= grow && (blob.cut_by_image || ratio * grow >= 1.0)
    }

    /// Accepts `blob` as track `i`'s new state.
    fn accept(&mut self, i: usize, blob: &Blob) {
        let track = &mut self.tracks[i];
        track.last_px = blob.centroid_px;
        track.lost = false;
        if !blob.cut_by_image {
            track.ref_area_px = blob.area_px;
            track.ref_full = true;
        } else if !track.ref_full {
            track.ref_area_px = blob.area_px;
        }
    }

    /// Track `i`'s status from its pick (initialisation accepts without checks).
    fn judge(&mut self, i: usize, first: bool) -> Detection {
        let Some(pick) = self.picks[i] else {
            self.tracks[i].lost = true;
            return Detection::LOST;
        };
        let blob = pick.blob;
        if first {
            self.accept(i, &blob);
        }
        let status = if self.merged[i] {
            DetectionStatus::Merged
        } else if first || self.passes_checks(i, &blob) {
            self.accept(i, &blob);
            if self.was_lost[i] && !first {
                DetectionStatus::Redetected
            } else {
                DetectionStatus::Tracked
            }
        } else {
            DetectionStatus::Rejected
        };
        Detection {
            px: status.has_position().then_some(blob.centroid_px),
            status,
            area_px: blob.area_px,
        }
    }

    /// Initialisation of track `i` from its click: learns the levels, picks the region.
    fn initialise(&mut self, frame: &dyn Frame, i: usize) -> Option<Pick> {
        let click_px = self.tracks[i].click_px?;
        let (width, height) = self.image_size;
        let mut half_px = INIT_HALF_PX;
        for _ in 0..INIT_ATTEMPTS {
            let rect = Rect::around(click_px.x, click_px.y, half_px, width, height);
            if rect.area() == 0 {
                return None;
            }
            let whole = rect == Rect::whole(width, height);
            half_px *= 2.0;
            frame.read(rect, &mut self.window);
            let window_histogram = histogram(self.window.iter().copied());
            let darkest = f64::from(percentile(&window_histogram, 0.0));
            let background = f64::from(percentile(&window_histogram, BACKGROUND_PERCENTILE));
            if background - darkest < MIN_CONTRAST_GREY {
                if whole {
                    return None;
                }
                continue;
            }
            let guess = DotLevels::new(darkest, background, self.settings.threshold_fraction);
            self.label_window(frame, rect, &guess);
            let (k, blob) = self.nearest_in_window(rect, click_px)?;
            if blob.cut_by_window {
                continue;
            }
            let region = self.labeller.regions[k];
            let pixels = &self.labeller.pixels[region.start..region.end];
            let width = rect.width as usize;
            let dot_histogram = histogram(pixels.iter().map(|&p| {
                let (x, y) = unpack(p);
                self.window[y * width + x]
            }));
            let dot = f64::from(percentile(&dot_histogram, DOT_PERCENTILE));
            let levels = DotLevels::new(dot, background, self.settings.threshold_fraction);
            self.tracks[i].levels = Some(levels);
            self.label_window(frame, rect, &levels);
            let (k, blob) = self.nearest_in_window(rect, click_px)?;
            return Some(self.take(k, rect, blob));
        }
        None
    }

    /// Labels the whole frame with track `i`'s levels into `self.whole_labeller` (the frame
    /// is read once per frame; the labelling is kept while the levels are the same).
    fn label_whole(&mut self, frame: &dyn Frame, levels: &DotLevels) {
        let (width, height) = self.image_size;
        if !self.whole_read {
            frame.read(Rect::whole(width, height), &mut self.whole);
            self.whole_read = true;
        }
        let key = (levels.below(), levels.background_grey.to_bits());
        if self.whole_key != Some(key) {
            let min_area = self.settings.min_area_px.ceil() as usize;
            let size = (width as usize, height as usize);
            self.whole_labeller
                .label(&self.whole, size, key.0, levels.background_grey, min_area);
            self.whole_key = Some(key);
        }
    }

    /// Re-detection of lost track `i` in the whole frame.
    fn redetect(&mut self, frame: &dyn Frame, i: usize) -> Detection {
        let Some(levels) = self.tracks[i].levels else {
            return Detection::LOST;
        };
        self.label_whole(frame, &levels);
        let (width, height) = self.image_size;
        let rect = Rect::whole(width, height);
        let last_px = self.tracks[i].last_px;
        let mut best: Option<(usize, Blob, f64)> = None;
        for (k, region) in self.whole_labeller.regions.iter().enumerate() {
            let pixels = &self.whole_labeller.pixels[region.start..region.end];
            if pixels
                .iter()
                .any(|&p| self.owner[image_index(p, width as usize)] != 0)
            {
                continue;
            }
            let blob = region.blob(rect, self.image_size, self.settings.centroid);
            let distance_px = (blob.centroid_px - last_px).norm();
            if self.passes_checks(i, &blob) && best.is_none_or(|b| distance_px < b.2) {
                best = Some((k, blob, distance_px));
            }
        }
        let Some((k, blob, _)) = best else {
            return Detection::LOST;
        };
        let region = self.whole_labeller.regions[k];
        for &p in &self.whole_labeller.pixels[region.start..region.end] {
            let index = image_index(p, width as usize);
            self.owner[index] = i as u32 + 1;
            self.taken_px.push(index as u32);
        }
        self.accept(i, &blob);
        Detection {
            px: Some(blob.centroid_px),
            status: DetectionStatus::Redetected,
            area_px: blob.area_px,
        }
    }
}

/// The histogram of grey levels.
fn histogram(levels: impl Iterator<Item = u8>) -> [u32; 256] {
    let mut counts = [0u32; 256];
    for level in levels {
        counts[level as usize] += 1;
    }
    counts
}

/// The smallest grey level with at least `fraction` of the histogram at or below it.
fn percentile(histogram: &[u32; 256], fraction: f64) -> u8 {
    let total: u32 = histogram.iter().sum();
    let wanted = ((fraction * f64::from(total)).ceil() as u32).max(1);
    let mut cumulative = 0;
    for (level, &count) in histogram.iter().enumerate() {
        cumulative += count;
        if cumulative >= wanted {
            return level as u8;
        }
    }
    u8::MAX
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::GreyImage;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const BACKGROUND: f64 = 200.0;
    const DOT: f64 = 40.0;
    const BLUR_SIGMA_PX: f64 = 0.7;
    const NOISE_SIGMA: f64 = 1.5;

    /// A dark disc: centre (image coordinates) and radius, px.
    #[derive(Debug, Clone, Copy)]
    struct Disc(f64, f64, f64);

    /// The fraction of pixel `(x, y)` inside any disc (8 × 8 supersampling near edges).
    fn coverage(x: u32, y: u32, discs: &[Disc]) -> f64 {
        let (cx, cy) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
        let distance = |d: &Disc| ((cx - d.0).powi(2) + (cy - d.1).powi(2)).sqrt();
        if discs.iter().any(|d| distance(d) < d.2 - 0.75) {
            return 1.0;
        }
        if discs.iter().all(|d| distance(d) > d.2 + 0.75) {
            return 0.0;
        }
        let mut inside = 0;
        for sy in 0..8 {
            for sx in 0..8 {
                let px = f64::from(x) + (f64::from(sx) + 0.5) / 8.0;
                let py = f64::from(y) + (f64::from(sy) + 0.5) / 8.0;
                if discs
                    .iter()
                    .any(|d| (px - d.0).powi(2) + (py - d.1).powi(2) < d.2 * d.2)
                {
                    inside += 1;
                }
            }
        }
        f64::from(inside) / 64.0
    }

    /// A separable Gaussian blur (σ = `BLUR_SIGMA_PX`, radius 2, borders clamped).
    fn blur(levels: &[f64], width: usize, height: usize) -> Vec<f64> {
        let kernel: Vec<f64> = (-2..=2_i32)
            .map(|k| (-f64::from(k * k) / (2.0 * BLUR_SIGMA_PX * BLUR_SIGMA_PX)).exp())
            .collect();
        let total: f64 = kernel.iter().sum();
        let pass = |input: &[f64], step: (isize, isize)| {
            let mut out = vec![0.0; input.len()];
            for y in 0..height as isize {
                for x in 0..width as isize {
                    let mut sum = 0.0;
                    for (k, weight) in kernel.iter().enumerate() {
                        let o = k as isize - 2;
                        let sx = (x + o * step.0).clamp(0, width as isize - 1);
                        let sy = (y + o * step.1).clamp(0, height as isize - 1);
                        sum += weight * input[sy as usize * width + sx as usize];
                    }
                    out[y as usize * width + x as usize] = sum / total;
                }
            }
            out
        };
        pass(&pass(levels, (1, 0)), (0, 1))
    }

    /// Dark discs (grey 40) on a light background (200), anti-aliased, blurred, with read
    /// noise of σ `noise` grey levels (seeded) and 8-bit quantisation.
    fn draw(size: (u32, u32), discs: &[Disc], noise: f64, seed: u64) -> GreyImage {
        let (width, height) = size;
        let mut levels = Vec::with_capacity(width as usize * height as usize);
        for y in 0..height {
            for x in 0..width {
                levels.push(BACKGROUND - (BACKGROUND - DOT) * coverage(x, y, discs));
            }
        }
        let levels = blur(&levels, width as usize, height as usize);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0, noise.max(1e-12)).unwrap();
        let data = levels
            .iter()
            .map(|&l| {
                let n = if noise > 0.0 {
                    normal.sample(&mut rng)
                } else {
                    0.0
                };
                (l + n).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        GreyImage {
            width,
            height,
            data,
        }
    }

    fn binary() -> DetectorSettings {
        DetectorSettings {
            centroid: CentroidKind::Binary,
            ..DetectorSettings::default()
        }
    }

    fn error_px(detection: &Detection, disc: Disc) -> f64 {
        let px = detection.px.expect("a position");
        (px - Vec2::new(disc.0, disc.1)).norm()
    }

    fn statuses(detections: &[Detection]) -> Vec<DetectionStatus> {
        detections.iter().map(|d| d.status).collect()
    }

    #[test]
    fn sub_pixel_accuracy_on_a_noisy_disc() {
        for (kind, settings, bound_px) in [
            ("grey", DetectorSettings::default(), 0.05),
            ("binary", binary(), 0.3),
        ] {
            let mut worst_px: f64 = 0.0;
            for k in 0..8_u32 {
                let disc = Disc(
                    50.0 + 0.137 * f64::from(k),
                    49.5 + 0.291 * f64::from(k),
                    12.0,
                );
                let click = Vec2::new(disc.0 + 1.3, disc.1 - 0.8);
                let mut detector = Detector::new(settings.clone(), &[Some(click)]);
                for frame in 0..2 {
                    let image = draw((100, 100), &[disc], NOISE_SIGMA, 10 * u64::from(k) + frame);
                    let detection = detector.detect(&image)[0];
                    assert_eq!(detection.status, DetectionStatus::Tracked);
                    worst_px = worst_px.max(error_px(&detection, disc));
                }
            }
            println!("{kind}: worst centroid error {worst_px:.4} px");
            assert!(
                worst_px <= bound_px,
                "{kind}: {worst_px} px > {bound_px} px"
            );
        }
    }

    #[test]
    fn tracks_a_dot_moving_three_px_per_frame() {
        let start = Vec2::new(40.0, 60.0);
        let step = Vec2::new(3.0, 0.9);
        let mut detector = Detector::new(DetectorSettings::default(), &[Some(start)]);
        for frame in 0..30_u32 {
            let centre = start + step * f64::from(frame);
            let disc = Disc(centre.x, centre.y, 8.0);
            let image = draw((200, 150), &[disc], NOISE_SIGMA, frame.into());
            let detection = detector.detect(&image)[0];
            assert_eq!(detection.status, DetectionStatus::Tracked, "frame {frame}");
            assert!(error_px(&detection, disc) < 0.1, "frame {frame}");
        }
    }

    #[test]
    fn a_dot_leaving_the_image_is_lost_then_redetected_then_tracked() {
        let mut detector =
            Detector::new(DetectorSettings::default(), &[Some(Vec2::new(60.0, 50.0))]);
        let path: Vec<f64> = (0..25)
            .chain((0..25).rev())
            .map(|k| 60.0 + 4.0 * f64::from(k))
            .collect();
        let mut seen = Vec::new();
        for (frame, &x) in path.iter().enumerate() {
            let disc = Disc(x, 50.0, 8.0);
            let image = draw((120, 100), &[disc], NOISE_SIGMA, frame as u64);
            let detection = detector.detect(&image)[0];
            if x + 8.0 < 118.0
                && detection.status == DetectionStatus::Tracked
                && seen.last() != Some(&DetectionStatus::Lost)
            {
                assert!(error_px(&detection, disc) < 0.1, "frame {frame}");
            }
            if x + 9.0 < 120.0 {
                assert!(detection.status.has_position(), "frame {frame}");
            } else if let Some(px) = detection.px.filter(|_| x > 114.0) {
                // Cut by the image's border: reported, biased towards the inside.
                assert!(px.x < x && px.x < 120.0, "frame {frame}: {px} vs {x}");
            }
            seen.push(detection.status);
        }
        let first_lost = seen
            .iter()
            .position(|s| *s == DetectionStatus::Lost)
            .expect("lost");
        let last_lost = seen
            .iter()
            .rposition(|s| *s == DetectionStatus::Lost)
            .unwrap();
        assert!(
            seen[..first_lost]
                .iter()
                .all(|s| *s == DetectionStatus::Tracked),
            "{seen:?}"
        );
        assert!(
            seen[first_lost..=last_lost]
                .iter()
                .all(|s| *s == DetectionStatus::Lost),
            "{seen:?}"
        );
        assert_eq!(seen[last_lost + 1], DetectionStatus::Redetected, "{seen:?}");
        assert!(
            seen[last_lost + 2..]
                .iter()
                .all(|s| *s == DetectionStatus::Tracked),
            "{seen:?}"
        );
        // Back in the middle of the image: accurate again.
        let disc = Disc(60.0, 50.0, 8.0);
        let detection = detector.detect(&draw((120, 100), &[disc], NOISE_SIGMA, 99))[0];
        assert!(error_px(&detection, disc) < 0.1);
    }

    #[test]
    fn two_dots_that_touch_are_merged_for_both() {
        let clicks = [Some(Vec2::new(50.0, 50.0)), Some(Vec2::new(90.0, 50.0))];
        let mut detector = Detector::new(DetectorSettings::default(), &clicks);
        for frame in 0..14_u32 {
            let offset = 2.0 * f64::from(frame);
            let discs = [
                Disc(50.0 + offset, 50.0, 8.0),
                Disc(90.0 - offset, 50.0, 8.0),
            ];
            let gap_px = discs[1].0 - discs[0].0 - 16.0;
            let image = draw((140, 100), &discs, NOISE_SIGMA, frame.into());
            let got = statuses(detector.detect(&image));
            if gap_px >= 4.0 {
                assert_eq!(got, [DetectionStatus::Tracked; 2], "gap {gap_px}");
            } else if gap_px <= 0.0 {
                assert_eq!(got, [DetectionStatus::Merged; 2], "gap {gap_px}");
            }
        }
    }

    #[test]
    fn a_dot_shrinking_to_a_tenth_of_its_area_is_rejected() {
        let mut detector =
            Detector::new(DetectorSettings::default(), &[Some(Vec2::new(50.0, 50.0))]);
        let big = Disc(50.3, 50.2, 12.0);
        let small = Disc(50.3, 50.2, 12.0 / 10f64.sqrt());
        assert_eq!(
            detector.detect(&draw((100, 100), &[big], NOISE_SIGMA, 1))[0].status,
            DetectionStatus::Tracked
        );
        let rejected = detector.detect(&draw((100, 100), &[small], NOISE_SIGMA, 2))[0];
        assert_eq!(rejected.status, DetectionStatus::Rejected);
        assert_eq!(rejected.px, None);
        assert!(rejected.area_px < 0.2 * PI * 144.0);
        let back = detector.detect(&draw((100, 100), &[big], NOISE_SIGMA, 3))[0];
        assert_eq!(back.status, DetectionStatus::Tracked);
    }

    #[test]
    fn four_dots_in_a_square_keep_their_association() {
        let corners = [(60.0, 60.0), (100.0, 60.0), (100.0, 100.0), (60.0, 100.0)];
        let clicks: Vec<Option<Vec2>> = corners
            .iter()
            .map(|&(x, y)| Some(Vec2::new(x, y)))
            .collect();
        let mut detector = Detector::new(DetectorSettings::default(), &clicks);
        for frame in 0..20_u32 {
            let (dx, dy) = (2.5 * f64::from(frame), 1.5 * f64::from(frame));
            let discs: Vec<Disc> = corners
                .iter()
                .map(|&(x, y)| Disc(x + dx, y + dy, 7.0))
                .collect();
            let image = draw((220, 180), &discs, NOISE_SIGMA, frame.into());
            let detections = detector.detect(&image);
            for (detection, &disc) in detections.iter().zip(&discs) {
                assert_eq!(detection.status, DetectionStatus::Tracked, "frame {frame}");
                assert!(error_px(detection, disc) < 0.15, "frame {frame}");
            }
        }
    }

    #[test]
    fn a_jump_beyond_the_gate_is_lost_then_redetected_by_the_whole_image_scan() {
        let clicks = [Some(Vec2::new(60.0, 60.0)), Some(Vec2::new(60.0, 95.0))];
        let mut detector = Detector::new(DetectorSettings::default(), &clicks);
        let still = Disc(60.0, 95.0, 8.0);
        let before = [Disc(60.0, 60.0, 8.0), still];
        let after = [Disc(140.0, 60.0, 8.0), still];
        let size = (200, 150);
        assert_eq!(
            statuses(detector.detect(&draw(size, &before, NOISE_SIGMA, 1))),
            [DetectionStatus::Tracked; 2]
        );
        let lost = statuses(detector.detect(&draw(size, &after, NOISE_SIGMA, 2)));
        assert_eq!(lost, [DetectionStatus::Lost, DetectionStatus::Tracked]);
        let again = detector
            .detect(&draw(size, &after, NOISE_SIGMA, 3))
            .to_vec();
        assert_eq!(
            statuses(&again),
            [DetectionStatus::Redetected, DetectionStatus::Tracked]
        );
        assert!(error_px(&again[0], after[0]) < 0.1);
        let next = detector
            .detect(&draw(size, &after, NOISE_SIGMA, 4))
            .to_vec();
        assert_eq!(statuses(&next), [DetectionStatus::Tracked; 2]);
    }

    #[test]
    fn a_dot_cut_by_the_search_window_grows_the_window() {
        // Radius 4: the window's half size is 2.5 × 4 + 6 = 16 px; a 18 px move leaves the
        // dot straddling the window's edge.
        let mut detector =
            Detector::new(DetectorSettings::default(), &[Some(Vec2::new(50.0, 50.0))]);
        let size = (120, 100);
        let first = Disc(50.2, 50.1, 4.0);
        let moved = Disc(68.2, 50.1, 4.0);
        detector.detect(&draw(size, &[first], NOISE_SIGMA, 1));
        let detection = detector.detect(&draw(size, &[moved], NOISE_SIGMA, 2))[0];
        assert_eq!(detection.status, DetectionStatus::Tracked);
        assert!(error_px(&detection, moved) < 0.1, "{:?}", detection.px);
    }

    /// The capacities of the detector's buffers (unchanged: nothing was reallocated).
    fn capacities(d: &Detector) -> [usize; 9] {
        [
            d.window.capacity(),
            d.labeller.mask.capacity(),
            d.labeller.pixels.capacity(),
            d.labeller.regions.capacity(),
            d.taken_px.capacity(),
            d.owner.capacity(),
            d.whole.capacity(),
            d.whole_labeller.pixels.capacity(),
            d.whole_labeller.regions.capacity(),
        ]
    }

    #[test]
    fn no_buffer_grows_after_warm_up() {
        let corners = [(60.0, 60.0), (100.0, 60.0), (100.0, 100.0), (60.0, 100.0)];
        let clicks: Vec<Option<Vec2>> = corners
            .iter()
            .map(|&(x, y)| Some(Vec2::new(x, y)))
            .collect();
        let mut detector = Detector::new(DetectorSettings::default(), &clicks);
        let frame = |k: u32| {
            let dx = 2.0 * f64::from(k % 10);
            let discs: Vec<Disc> = corners.iter().map(|&(x, y)| Disc(x + dx, y, 7.0)).collect();
            draw((200, 160), &discs, NOISE_SIGMA, k.into())
        };
        let frames: Vec<GreyImage> = (0..20).map(frame).collect();
        let mut before = None;
        for (k, image) in frames.iter().enumerate() {
            let detections = detector.detect(image);
            assert!(detections.iter().all(|d| d.status.has_position()));
            if k == 10 {
                before = Some(capacities(&detector));
            }
        }
        assert_eq!(Some(capacities(&detector)), before);
    }

    #[test]
    fn without_redetect_a_lost_dot_is_found_only_near_its_last_position() {
        let settings = DetectorSettings {
            redetect: false,
            ..DetectorSettings::default()
        };
        let mut detector = Detector::new(settings, &[Some(Vec2::new(60.0, 60.0))]);
        let size = (200, 150);
        let mut status = |x: f64, seed: u64| {
            let image = draw(size, &[Disc(x, 60.0, 8.0)], NOISE_SIGMA, seed);
            detector.detect(&image)[0].status
        };
        assert_eq!(status(60.0, 1), DetectionStatus::Tracked);
        assert_eq!(status(140.0, 2), DetectionStatus::Lost);
        assert_eq!(status(140.0, 3), DetectionStatus::Lost);
        assert_eq!(status(62.0, 4), DetectionStatus::Redetected);
        assert_eq!(status(64.0, 5), DetectionStatus::Tracked);
    }

    #[test]
    fn a_lost_tracker_does_not_take_another_trackers_dot() {
        let clicks = [Some(Vec2::new(30.0, 40.0)), Some(Vec2::new(120.0, 40.0))];
        let mut detector = Detector::new(DetectorSettings::default(), &clicks);
        let size = (200, 150);
        let both = [Disc(30.0, 40.0, 6.0), Disc(120.0, 40.0, 6.0)];
        let got = statuses(detector.detect(&draw(size, &both, NOISE_SIGMA, 1)));
        assert_eq!(got, [DetectionStatus::Tracked; 2]);
        // Dot 0 disappears (occluded); dot 1 then passes over its last position.
        for frame in 0..21_u32 {
            let disc = Disc(120.0 - 5.0 * f64::from(frame), 40.0, 6.0);
            let detections = detector.detect(&draw(size, &[disc], NOISE_SIGMA, frame.into()));
            let got = statuses(detections);
            assert_eq!(
                got,
                [DetectionStatus::Lost, DetectionStatus::Tracked],
                "frame {frame}"
            );
            assert!(error_px(&detections[1], disc) < 0.15, "frame {frame}");
        }
    }

    #[test]
    fn a_feature_clicked_after_the_first_frame_is_initialised_on_the_next() {
        let clicks = [Some(Vec2::new(30.0, 40.0)), None];
        let mut detector = Detector::new(DetectorSettings::default(), &clicks);
        let size = (200, 150);
        let one = [Disc(30.0, 40.0, 6.0)];
        let got = statuses(detector.detect(&draw(size, &one, NOISE_SIGMA, 1)));
        assert_eq!(got, [DetectionStatus::Tracked, DetectionStatus::Lost]);
        assert!(!detector.has_learnt(1));
        // Dot 1 comes into view; it stays lost until it is clicked.
        let both = [Disc(30.5, 40.0, 6.0), Disc(150.2, 90.7, 6.0)];
        let got = statuses(detector.detect(&draw(size, &both, NOISE_SIGMA, 2)));
        assert_eq!(got, [DetectionStatus::Tracked, DetectionStatus::Lost]);
        assert!(detector.click(1, Vec2::new(151.0, 90.0)));
        for frame in 3..8_u32 {
            let moved = [
                Disc(30.5, 40.0, 6.0),
                Disc(150.2 - f64::from(frame), 90.7, 6.0),
            ];
            let detections = detector.detect(&draw(size, &moved, NOISE_SIGMA, frame.into()));
            assert_eq!(statuses(detections), [DetectionStatus::Tracked; 2]);
            assert!(error_px(&detections[1], moved[1]) < 0.15, "frame {frame}");
        }
        // A feature that has learnt its dot takes no second click.
        assert!(!detector.click(0, Vec2::new(100.0, 100.0)));
        assert!(!detector.click(5, Vec2::new(100.0, 100.0)));
    }

    #[test]
    fn detection_is_deterministic() {
        let frames: Vec<GreyImage> = (0..12_u32)
            .map(|k| {
                let x = 60.0 + 7.0 * f64::from(k);
                draw(
                    (120, 100),
                    &[Disc(x, 50.0, 8.0), Disc(40.0, 30.0, 5.0)],
                    NOISE_SIGMA,
                    k.into(),
                )
            })
            .collect();
        let clicks = [
            Some(Vec2::new(60.0, 50.0)),
            Some(Vec2::new(40.0, 30.0)),
            None,
        ];
        let run = || {
            let mut detector = Detector::new(DetectorSettings::default(), &clicks);
            frames
                .iter()
                .flat_map(|f| detector.detect(f).to_vec())
                .collect::<Vec<_>>()
        };
        assert_eq!(run(), run());
    }

    /// Plain moments over the whole frame of the pixels darker than the threshold.
    fn whole_frame_centroid(image: &GreyImage, levels: &DotLevels, kind: CentroidKind) -> Vec2 {
        let (mut sum_w, mut sum_wx, mut sum_wy) = (0.0, 0.0, 0.0);
        for y in 0..image.height {
            for x in 0..image.width {
                let grey = f64::from(image.get(x, y));
                if grey < levels.threshold_grey {
                    let w = match kind {
                        CentroidKind::Binary => 1.0,
                        CentroidKind::GreyWeighted => levels.background_grey - grey,
                    };
                    sum_w += w;
                    sum_wx += w * (f64::from(x) + 0.5);
                    sum_wy += w * (f64::from(y) + 0.5);
                }
            }
        }
        Vec2::new(sum_wx / sum_w, sum_wy / sum_w)
    }

    #[test]
    fn centroid_equals_plain_whole_frame_moments() {
        let disc = Disc(41.7, 33.2, 10.0);
        for settings in [DetectorSettings::default(), binary()] {
            let mut detector = Detector::new(settings.clone(), &[Some(Vec2::new(42.0, 33.0))]);
            for seed in 0..3 {
                let image = draw((90, 70), &[disc], NOISE_SIGMA, seed);
                let px = detector.detect(&image)[0].px.unwrap();
                let levels = detector.levels(0).unwrap();
                let expected = whole_frame_centroid(&image, &levels, settings.centroid);
                assert!((px - expected).norm() < 0.01, "{px} vs {expected}");
            }
        }
    }

    #[test]
    fn a_missing_click_stays_lost() {
        let mut detector = Detector::new(
            DetectorSettings::default(),
            &[None, Some(Vec2::new(50.0, 50.0))],
        );
        let image = draw((100, 100), &[Disc(50.0, 50.0, 6.0)], NOISE_SIGMA, 1);
        for _ in 0..3 {
            let got = statuses(detector.detect(&image));
            assert_eq!(got, [DetectionStatus::Lost, DetectionStatus::Tracked]);
        }
        assert_eq!(detector.levels(0), None);
    }

    #[test]
    fn validate_names_the_bad_key() {
        assert_eq!(DetectorSettings::default().validate(), Ok(()));
        type Spoil = fn(&mut DetectorSettings);
        let bad: [(&str, Spoil); 9] = [
            ("threshold_fraction", |s| s.threshold_fraction = 1.0),
            ("threshold_fraction", |s| s.threshold_fraction = f64::NAN),
            ("search_half_size_factor", |s| {
                s.search_half_size_factor = 0.5
            }),
            ("search_margin_px", |s| s.search_margin_px = -1.0),
            ("gate_px", |s| s.gate_px = 0.0),
            ("area_tolerance", |s| s.area_tolerance = f64::INFINITY),
            ("min_area_px", |s| s.min_area_px = 0.0),
            ("min_fill_ratio", |s| s.min_fill_ratio = 1.5),
            ("min_fill_ratio", |s| s.min_fill_ratio = -0.1),
        ];
        for (key, spoil) in bad {
            let mut settings = DetectorSettings::default();
            spoil(&mut settings);
            let message = settings.validate().unwrap_err();
            assert!(
                message.starts_with(&format!("camera.detector.{key} = ")),
                "{message}"
            );
        }
    }

    #[test]
    fn settings_read_from_toml() {
        let settings: DetectorSettings =
            toml::from_str("centroid = \"binary\"\ngate_px = 12.0").unwrap();
        assert_eq!(settings.centroid, CentroidKind::Binary);
        assert_eq!(settings.gate_px, 12.0);
        assert_eq!(
            settings.min_area_px,
            DetectorSettings::default().min_area_px
        );
        assert!(toml::from_str::<DetectorSettings>("gate = 12.0").is_err());
        let round: DetectorSettings = toml::from_str(&toml::to_string(&settings).unwrap()).unwrap();
        assert_eq!(round, settings);
        assert_eq!(DetectionStatus::Redetected.as_str(), "redetected");
        assert_eq!(
            serde_json::to_string(&DetectionStatus::Merged).unwrap(),
            "\"merged\""
        );
    }

    /// `cargo test --release --locked --lib vision::detect -- --ignored --nocapture`
    #[test]
    #[ignore = "timing: run in release with --nocapture"]
    fn timing_per_dot_per_frame() {
        let corners = [
            (200.0, 150.0),
            (300.0, 150.0),
            (300.0, 250.0),
            (200.0, 250.0),
        ];
        let frames: Vec<GreyImage> = (0..40_u32)
            .map(|k| {
                let (dx, dy) = (2.0 * f64::from(k), 1.0 * f64::from(k));
                let discs: Vec<Disc> = corners
                    .iter()
                    .map(|&(x, y)| Disc(x + dx, y + dy, 10.0))
                    .collect();
                draw((640, 480), &discs, NOISE_SIGMA, k.into())
            })
            .collect();
        let clicks: Vec<Option<Vec2>> = corners
            .iter()
            .map(|&(x, y)| Some(Vec2::new(x, y)))
            .collect();
        for settings in [DetectorSettings::default(), binary()] {
            let mut detector = Detector::new(settings.clone(), &clicks);
            detector.detect(&frames[0]);
            let rounds = 50;
            let start = std::time::Instant::now();
            let mut calls = 0;
            for _ in 0..rounds {
                for frame in frames.iter().skip(1).chain(frames.iter().rev().skip(1)) {
                    let detections = detector.detect(frame);
                    assert!(detections
                        .iter()
                        .all(|d| d.status == DetectionStatus::Tracked));
                    calls += 1;
                }
            }
            let per_dot_us = start.elapsed().as_secs_f64() * 1e6 / (calls * corners.len()) as f64;
            println!(
                "{}: {per_dot_us:.2} µs per dot per frame (radius 10 px, 640×480)",
                settings.centroid.as_str()
            );
        }
        // A lost tracker scanning the whole 640×480 frame (its dot is gone) every frame.
        let empty = draw((640, 480), &[], NOISE_SIGMA, 7);
        let mut detector = Detector::new(DetectorSettings::default(), &clicks[..1]);
        detector.detect(&frames[0]);
        let scans = 100;
        let start = std::time::Instant::now();
        for _ in 0..scans {
            assert_eq!(detector.detect(&empty)[0].status, DetectionStatus::Lost);
        }
        let per_scan_us = start.elapsed().as_secs_f64() * 1e6 / f64::from(scans);
        println!("lost (whole-image scan): {per_scan_us:.0} µs per frame (640×480)");
    }
}
