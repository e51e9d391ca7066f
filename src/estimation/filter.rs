//! Pieces the filter-type estimators (`kf`, `arkf`, `broyden`) share: a row of L̂ as a
//! 6-vector, the cap on a covariance block, and the events when updates pause at rest.

use crate::math::{DMat, Real};
use nalgebra as na;

/// Row `r` of L̂ as a 6-vector.
pub(crate) fn row6(l: &DMat, r: usize) -> na::Vector6<Real> {
    na::Vector6::from_iterator(l.row(r).iter().copied())
}

/// Tracks whether updates are paused because the pose change is too small, so that an event
/// is emitted when they pause and when they resume (not once per idle step).
#[derive(Debug, Clone, Default)]
pub(crate) struct RestTracker {
    idle_steps: u64,
}

impl RestTracker {
    /// Notes an idle step; returns the event text when this starts a pause.
    pub fn idle(&mut self, norm: Real, threshold: Real) -> Option<String> {
        self.idle_steps += 1;
        (self.idle_steps == 1).then(|| {
            format!("Jacobian updates paused: pose change {norm:.3e} below {threshold:.1e}")
        })
    }

    /// Notes an active step; returns the event text when this ends a pause.
    pub fn active(&mut self) -> Option<String> {
        let idle = std::mem::take(&mut self.idle_steps);
        (idle > 0).then(|| format!("Jacobian updates resumed after {idle} idle steps"))
    }
}

/// Scales a symmetric 6×6 covariance block down so that its largest diagonal entry is at
/// most `cap` (an unexcited direction otherwise grows without bound, by Q every step, or
/// geometrically under an adaptive factor or a forgetting factor < 1).
pub(crate) fn cap_block(p: &mut na::Matrix6<Real>, cap: Real) {
    let max = p.diagonal().max();
    if max > cap {
        *p *= cap / max;
    }
}
