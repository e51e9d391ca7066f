//! Physical range checks shared by the scene validation and the controller and estimator
//! settings: every input value is finite (unless infinity is documented as "unlimited") and
//! inside a plausible physical range, so a typo such as `1e300` is rejected with the key's
//! name before a run starts instead of overflowing inside a solver.
//!
//! The bounds are deliberately generous (orders of magnitude beyond any bundled scene):
//! they reject values no physical setup has, not unusual ones. Each check returns an error
//! message that starts with the key, e.g. "`gain` = 1e300: must be in (0, 1000]".

use crate::math::Real;
use std::f64::consts::PI;

/// Largest |coordinate| of a position (poses, target points, obstacles), m.
pub const MAX_POSITION_M: Real = 1e3;
/// Largest D-H link length or offset, centre-of-mass offset and planar link length, m.
pub const MAX_LINK_M: Real = 100.0;
/// Largest |angle| of an orientation (roll-pitch-yaw, D-H α and θ offsets): two turns, rad.
pub const MAX_ANGLE_RAD: Real = 4.0 * PI;
/// Largest |joint position| of a revolute joint (initial, desired, finite limits): two
/// turns, rad. (`q_min_rad = -inf` / `q_max_rad = inf` mean unlimited.)
pub const MAX_JOINT_RAD: Real = 4.0 * PI;
/// Largest finite joint speed limit and speed cap, rad/s (or m/s on the free camera).
pub const MAX_SPEED: Real = 1e3;
/// Largest finite joint torque limit, N·m.
pub const MAX_TORQUE_NM: Real = 1e5;
/// Largest link mass, kg.
pub const MAX_MASS_KG: Real = 1e4;
/// Largest moment of inertia (and |product of inertia|), kg·m².
pub const MAX_INERTIA_KGM2: Real = 1e4;
/// Largest |gravitational acceleration|, m/s².
pub const MAX_GRAVITY_M_S2: Real = 100.0;
/// Largest link capsule radius, m.
pub const MAX_LINK_RADIUS_M: Real = 1.0;
/// Largest image side, px.
pub const MAX_IMAGE_PX: u32 = 65_536;
/// Focal lengths lie in `[MIN_FOCAL_PX, MAX_FOCAL_PX]`, px.
pub const MIN_FOCAL_PX: Real = 1.0;
/// See [`MIN_FOCAL_PX`].
pub const MAX_FOCAL_PX: Real = 1e6;
/// The principal point lies within this many image sizes of the image (cx ∈ [−k·w, (1+k)·w]).
pub const PRINCIPAL_POINT_IMAGES: Real = 1.0;
/// Largest depth, clipping distance or assumed depth, m.
pub const MAX_DEPTH_M: Real = 1e4;
/// Largest pixel-noise σ or bound, px.
pub const MAX_NOISE_PX: Real = 1e3;
/// The control period lies in `[MIN_DT_SECS, MAX_DT_SECS]`, s.
pub const MIN_DT_SECS: Real = 1e-5;
/// See [`MIN_DT_SECS`].
pub const MAX_DT_SECS: Real = 1.0;
/// Largest number of RK4 substeps per control period.
pub const MAX_SUBSTEPS: u32 = 1000;
/// Largest number of control steps of a run (`duration_secs / dt_secs`). The simulation
/// keeps one trace row per step in memory (preallocated, ~200 bytes each), so 10⁶ steps
/// are ~200 MB; at the fastest controllers' ~10 µs a step that is also ~10 s of compute.
pub const MAX_STEPS: u64 = 1_000_000;
/// Largest number of target points.
pub const MAX_POINTS: usize = 1000;
/// Largest number of obstacles.
pub const MAX_OBSTACLES: usize = 1000;
/// Largest number of D-H links.
pub const MAX_LINKS: usize = 64;
/// Largest controller gain, 1/s.
pub const MAX_GAIN_PER_S: Real = 1e3;
/// Largest cost weight, covariance or penalty.
pub const MAX_WEIGHT: Real = 1e12;
/// Largest prediction horizon, steps.
pub const MAX_HORIZON_STEPS: usize = 500;
/// Largest solver iteration limit.
pub const MAX_SOLVER_ITERATIONS: u32 = 10_000;
/// Solver tolerances lie in `[MIN_TOLERANCE, MAX_TOLERANCE]`.
pub const MIN_TOLERANCE: Real = 1e-14;
/// See [`MIN_TOLERANCE`].
pub const MAX_TOLERANCE: Real = 1e-1;

/// A number for a message: plain for ordinary magnitudes, exponent form otherwise (so
/// `1e300` is not printed with 300 digits).
pub fn num(v: Real) -> String {
    let a = v.abs();
    if v.is_finite() && a != 0.0 && !(1e-4..1e6).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn bound(v: Real) -> String {
    if v == PI {
        "π".into()
    } else if v == 4.0 * PI {
        "4π".into()
    } else if v == -4.0 * PI {
        "−4π".into()
    } else {
        num(v)
    }
}

/// `value` finite and in `[lo, hi]`.
pub fn within(key: &str, value: Real, lo: Real, hi: Real) -> Result<Real, String> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(format!(
            "`{key}` = {}: must be a finite number in [{}, {}]",
            num(value),
            bound(lo),
            bound(hi)
        ))
    }
}

/// `value` finite and in `(0, hi]`.
pub fn positive(key: &str, value: Real, hi: Real) -> Result<Real, String> {
    if value.is_finite() && value > 0.0 && value <= hi {
        Ok(value)
    } else {
        Err(format!(
            "`{key}` = {}: must be a finite number in (0, {}]",
            num(value),
            bound(hi)
        ))
    }
}

/// `value` finite and in `[0, hi]`.
pub fn non_negative(key: &str, value: Real, hi: Real) -> Result<Real, String> {
    within(key, value, 0.0, hi)
}

/// `value` in `(0, hi]`, or `+inf` (documented as "unlimited").
pub fn positive_or_unlimited(key: &str, value: Real, hi: Real) -> Result<Real, String> {
    if value == Real::INFINITY || (value > 0.0 && value <= hi) {
        Ok(value)
    } else {
        Err(format!(
            "`{key}` = {}: must be in (0, {}], or inf for no limit",
            num(value),
            bound(hi)
        ))
    }
}

/// Every entry of `values` finite and in `[lo, hi]`; `key[i]` names the entry.
pub fn all_within(key: &str, values: &[Real], lo: Real, hi: Real) -> Result<(), String> {
    for (i, &v) in values.iter().enumerate() {
        within(&format!("{key}[{i}]"), v, lo, hi)?;
    }
    Ok(())
}

/// An interval `[a, b]`: both ends finite, `a ≤ b`, both in `[lo, hi]`.
pub fn interval(key: &str, range: [Real; 2], lo: Real, hi: Real) -> Result<[Real; 2], String> {
    let [a, b] = range;
    if !(a.is_finite() && b.is_finite()) {
        return Err(format!(
            "`{key}` = [{}, {}]: both ends must be finite",
            num(a),
            num(b)
        ));
    }
    if a > b {
        return Err(format!(
            "`{key}` = [{}, {}]: must be [lo, hi] with lo ≤ hi",
            num(a),
            num(b)
        ));
    }
    if a < lo || b > hi {
        return Err(format!(
            "`{key}` = [{}, {}]: must lie within [{}, {}]",
            num(a),
            num(b),
            bound(lo),
            bound(hi)
        ));
    }
    Ok(range)
}

/// An integer count in `[lo, hi]`.
pub fn count<T>(key: &str, value: T, lo: T, hi: T) -> Result<T, String>
where
    T: PartialOrd + std::fmt::Display + Copy,
{
    if value >= lo && value <= hi {
        Ok(value)
    } else {
        Err(format!(
            "`{key}` = {value}: must be an integer in [{lo}, {hi}]"
        ))
    }
}
