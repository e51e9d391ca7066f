//! The rendered camera: what the camera sees and a detector that finds the features in it.
//!
//! - [`render`]: the grey-level image of the target's dots (and of the obstacles and arm
//!   links in front of them) seen from the *true* camera pose with the *true* intrinsics:
//!   perspective outlines, anti-aliased coverage, Gaussian blur, read noise and 8-bit
//!   quantisation. A frame is evaluated lazily, window by window: every pixel is a pure
//!   function of the scene, the frame's seed and its position, so a window reads exactly the
//!   pixels the whole frame holds.
//! - [`detect`]: a vpDot2-style dot tracker per feature, in the controller's world (it sees
//!   only frames): threshold, connected region, centroid from binary or grey-weighted
//!   moments, area and shape checks, a search window with a gate, re-detection in the whole
//!   image when a dot is lost, and association to the feature order.
//!
//! Both read images through [`Frame`]; [`GreyImage`] is a frame held in memory (tests, the
//! recording).

pub mod detect;
mod model;
pub mod render;

pub use model::{CameraModel, RenderedCamera, MAX_RENDERED_FRAME_PX};

/// A rectangle of pixels `[x0, x0 + width) × [y0, y0 + height)`; pixel `(x, y)` covers
/// `[x, x + 1) × [y, y + 1)` in image coordinates, so its centre is at `(x + 0.5, y + 0.5)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rect {
    /// Left column.
    pub x0: u32,
    /// Top row.
    pub y0: u32,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

impl Rect {
    /// The rectangle of a whole `width × height` image.
    pub fn whole(width: u32, height: u32) -> Self {
        Self {
            x0: 0,
            y0: 0,
            width,
            height,
        }
    }

    /// The pixels within `half_px` of `(u, v)` (image coordinates), clipped to a
    /// `width × height` image; empty when nothing of it is inside.
    pub fn around(u: f64, v: f64, half_px: f64, width: u32, height: u32) -> Self {
        let clip = |a: f64, n: u32| a.floor().clamp(0.0, f64::from(n)) as u32;
        let (x0, x1) = (clip(u - half_px, width), clip(u + half_px + 1.0, width));
        let (y0, y1) = (clip(v - half_px, height), clip(v + half_px + 1.0, height));
        Self {
            x0,
            y0,
            width: x1 - x0,
            height: y1 - y0,
        }
    }

    /// Number of pixels.
    pub fn area(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Whether pixel `(x, y)` is inside.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && y >= self.y0 && x - self.x0 < self.width && y - self.y0 < self.height
    }
}

/// An 8-bit grey image that can be read window by window.
pub trait Frame {
    /// Width and height, pixels.
    fn size_px(&self) -> (u32, u32);

    /// The grey levels of `rect` (which lies inside the image), row by row, into `out`
    /// (cleared first; `rect.area()` values).
    fn read(&self, rect: Rect, out: &mut Vec<u8>);
}

/// A frame held in memory, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GreyImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width × height` grey levels, row by row.
    pub data: Vec<u8>,
}

impl GreyImage {
    /// An image of one grey level.
    pub fn filled(width: u32, height: u32, level: u8) -> Self {
        Self {
            width,
            height,
            data: vec![level; width as usize * height as usize],
        }
    }

    /// Reads the whole of `frame` into memory.
    pub fn from_frame(frame: &dyn Frame) -> Self {
        let (width, height) = frame.size_px();
        let mut data = Vec::new();
        frame.read(Rect::whole(width, height), &mut data);
        Self {
            width,
            height,
            data,
        }
    }

    /// The grey level of pixel `(x, y)`.
    pub fn get(&self, x: u32, y: u32) -> u8 {
        self.data[y as usize * self.width as usize + x as usize]
    }
}

impl Frame for GreyImage {
    fn size_px(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn read(&self, rect: Rect, out: &mut Vec<u8>) {
        out.clear();
        let w = self.width as usize;
        for y in rect.y0..rect.y0 + rect.height {
            let start = y as usize * w + rect.x0 as usize;
            out.extend_from_slice(&self.data[start..start + rect.width as usize]);
        }
    }
}
