//! Colours: one per run (fixed palette, in the order runs are announced), shades of it for
//! the components of a vector series, and one colour per image feature.

/// Run colours, assigned in order: Tableau 10, then ten darker or more saturated ones that
/// stay apart from them on the viewer's light background (a 12-run comparison repeats none).
const RUN_PALETTE: [[u8; 3]; 20] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
    [128, 0, 0],
    [0, 0, 128],
    [0, 128, 128],
    [0, 0, 0],
    [128, 128, 0],
    [190, 0, 190],
    [230, 171, 2],
    [27, 158, 119],
    [251, 128, 114],
    [75, 0, 130],
];

/// Feature colours in the image plane (feature `i` has colour `i mod 8`).
const FEATURE_PALETTE: [[u8; 3]; 8] = [
    [230, 25, 75],
    [60, 180, 75],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
];

/// Grey of the noise-free projections.
pub(crate) const TRUE_FEATURE_GREY: [u8; 4] = [160, 160, 160, 200];

/// Colour of the `index`-th run.
pub fn run_color(index: usize) -> [u8; 3] {
    RUN_PALETTE[index % RUN_PALETTE.len()]
}

/// Colour of feature `i`.
pub(crate) fn feature_color(i: usize) -> [u8; 3] {
    FEATURE_PALETTE[i % FEATURE_PALETTE.len()]
}

/// Shade `i` of `n` of a run colour: component 0 is the colour itself, later ones are mixed
/// towards white (at most half way) so the joints of one run stay recognisable as that run.
pub(crate) fn shade(rgb: [u8; 3], i: usize, n: usize) -> [u8; 3] {
    if n <= 1 {
        return rgb;
    }
    let t = 0.5 * i as f32 / (n - 1) as f32;
    rgb.map(|c| (f32::from(c) + t * (255.0 - f32::from(c))).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shades_start_at_the_run_colour_and_stay_distinct() {
        let c = run_color(0);
        assert_eq!(shade(c, 0, 3), c);
        assert_ne!(shade(c, 1, 3), shade(c, 2, 3));
        assert_eq!(shade(c, 0, 1), c);
        assert_ne!(run_color(0), run_color(1));
    }
}
