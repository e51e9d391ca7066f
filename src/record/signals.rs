//! The per-step scalar signals of a run, each defined once: where it lives under
//! `/runs/<run>/`, how its series are named, which values it takes from a step's
//! [`StepTelemetry`], and the panel of the session layout that plots it.
//!
//! The recorder writes every signal of [`SIGNALS`] at every step (a series is created and
//! styled the first time the step has values for it); the session layout builds its plot
//! tabs from [`PANELS`]. A new per-step scalar is a [`Signal`] here, listed in [`SIGNALS`]
//! and shown by a [`Panel`] (see docs/ARCHITECTURE.md, "A new per-step signal").
//! Signals that are not plain scalars (the image plane, the arm in 3D, the Jacobians, text
//! logs) are written by the recorder's own code, at the leaves of [`super::paths::leaf`].

use super::paths::leaf;
use crate::camera::Visibility;
use crate::math::Real;
use crate::telemetry::StepTelemetry;
use crate::vision::detect::DetectionStatus;

/// How many series a signal has, where they live and what the legend calls them (always
/// after the run's name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Components {
    /// One series at the leaf itself, called `label`; the run's colour.
    One(&'static str),
    /// One series per joint at `<leaf>/<i>`, called `label` with `{i}` replaced by the
    /// index; shades of the run's colour.
    PerJoint(&'static str),
    /// One series per target point at `<leaf>/<i>`, called as [`Components::PerJoint`].
    PerFeature(&'static str),
    /// One series per `(name, label)` at `<leaf>/<name>`; shades of the run's colour.
    Named(&'static [(&'static str, &'static str)]),
}

/// A per-step scalar signal.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Signal {
    /// Where it lives under `/runs/<run>/`.
    pub leaf: &'static str,
    /// Its series.
    pub components: Components,
    /// Puts the step's values into the (empty) buffer, one per series in order; nothing
    /// when the step has none (a controller without a twist command, say).
    pub values: fn(&StepTelemetry, &mut Vec<Real>),
}

impl Signal {
    const fn new(
        leaf: &'static str,
        components: Components,
        values: fn(&StepTelemetry, &mut Vec<Real>),
    ) -> Self {
        Self {
            leaf,
            components,
            values,
        }
    }
}

/// Joint positions, rad (free camera: position and rotation vector).
pub(crate) const JOINTS_Q: Signal =
    Signal::new("joints/q", Components::PerJoint("q{i}"), |d, out| {
        out.extend_from_slice(&d.q)
    });

/// Joint velocities, rad/s.
pub(crate) const JOINTS_QD: Signal =
    Signal::new("joints/qd", Components::PerJoint("q̇{i}"), |d, out| {
        out.extend_from_slice(&d.qd)
    });

/// Joint torques after saturation, N·m.
pub(crate) const JOINTS_TAU: Signal =
    Signal::new("joints/tau", Components::PerJoint("τ{i}"), |d, out| {
        out.extend_from_slice(&d.tau_nm)
    });

/// ‖e‖, px.
pub(crate) const ERROR_NORM: Signal =
    Signal::new("error/norm_px", Components::One("‖e‖"), |d, out| {
        out.push(d.error_norm_px)
    });

/// Per-point error, px.
pub(crate) const ERROR_PER_POINT: Signal = Signal::new(
    "error/per_point",
    Components::PerFeature("‖e{i}‖"),
    |d, out| out.extend_from_slice(&d.error_per_point_px),
);

/// Visibility of each feature (1 = seen, 0 = not).
pub(crate) const VISIBILITY: Signal = Signal::new(
    "visibility",
    Components::PerFeature("seen {i}"),
    |d, out| {
        out.extend(d.visibility.iter().map(|v| {
            if matches!(v, Visibility::Visible) {
                1.0
            } else {
                0.0
            }
        }));
    },
);

/// Names of the camera twist components, in `[v; ω]` order.
pub(crate) const TWIST_NAMES: [(&str, &str); 6] = [
    ("vx", "vx"),
    ("vy", "vy"),
    ("vz", "vz"),
    ("wx", "wx"),
    ("wy", "wy"),
    ("wz", "wz"),
];

/// The commanded camera twist (controllers that command one).
pub(crate) const CAMERA_TWIST: Signal =
    Signal::new("camera_twist", Components::Named(&TWIST_NAMES), |d, out| {
        if let Some(twist) = &d.camera_twist_cmd {
            out.extend(twist.iter());
        }
    });

/// The solver statistics (controllers with a solver): (leaf, what it is).
pub(crate) const SOLVER_STATS: [(&str, &str); 3] = [
    ("time_us", "solve µs"),
    ("iterations", "iterations"),
    ("active_constraints", "active constraints"),
];

/// Solve time, iterations and active constraints.
pub(crate) const SOLVER: Signal =
    Signal::new(leaf::SOLVER, Components::Named(&SOLVER_STATS), |d, out| {
        if let Some(stats) = &d.solver {
            out.extend([
                stats.time_us,
                Real::from(stats.iterations),
                Real::from(stats.active_constraints),
            ]);
        }
    });

/// Rendered camera: ‖detection − true projection‖ per feature, px (a gap when not detected).
pub(crate) const DETECTION_ERROR: Signal = Signal::new(
    "detection/error_px",
    Components::PerFeature("det. error {i}"),
    |d, out| out.extend_from_slice(&d.detection_error_px),
);

/// Rendered camera: the detector's status per feature, as a number (0 tracked,
/// 1 re-detected, 2 lost, 3 merged, 4 rejected).
pub(crate) const DETECTION_STATUS: Signal = Signal::new(
    "detection/status",
    Components::PerFeature("det. status {i}"),
    |d, out| out.extend(d.detection_status.iter().map(|s| status_code(*s))),
);

/// The number a detector status is plotted as.
fn status_code(status: DetectionStatus) -> Real {
    match status {
        DetectionStatus::Tracked => 0.0,
        DetectionStatus::Redetected => 1.0,
        DetectionStatus::Lost => 2.0,
        DetectionStatus::Merged => 3.0,
        DetectionStatus::Rejected => 4.0,
    }
}

/// The controller's step time, µs.
pub(crate) const STEP_TIME: Signal = Signal::new(
    "timing/step_time_us",
    Components::One("step µs"),
    |d, out| out.push(d.step_time_us),
);

/// Every per-step scalar signal the recorder writes.
pub(crate) const SIGNALS: [Signal; 11] = [
    JOINTS_Q,
    JOINTS_QD,
    JOINTS_TAU,
    ERROR_NORM,
    ERROR_PER_POINT,
    VISIBILITY,
    CAMERA_TWIST,
    SOLVER,
    STEP_TIME,
    DETECTION_ERROR,
    DETECTION_STATUS,
];

/// The estimator internals plotted (name under `/runs/<run>/jacobian/`, title).
pub(crate) const ESTIMATOR_INTERNALS: [(&str, &str); 5] = [
    ("alpha", "adaptive factor α(k)"),
    ("innovation_norm_px", "innovation ‖ε‖ (px)"),
    ("covariance_trace", "covariance trace tr P"),
    ("gated", "gated updates (1 = skipped)"),
    ("noise_r_px2", "estimated pixel noise R̂ (px²)"),
];

/// The session layout's tabs of plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PlotTab {
    /// "plots": what a user looks at first.
    Main,
    /// "more plots".
    More,
}

/// Where a panel's legend goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PanelLegend {
    /// Always at the top right: the key of the run colours.
    RunColours,
    /// At the top right with one run (its components need telling apart), hidden with
    /// several.
    Components,
}

/// What a panel shows of each run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Shows {
    /// The entity at the leaf.
    Leaf(&'static str),
    /// Everything below the leaf.
    Below(&'static str),
    /// The named children `(name, title)` of the leaf.
    Children(&'static str, &'static [(&'static str, &'static str)]),
}

/// A time-series panel of the session layout.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Panel {
    /// Its title.
    pub title: &'static str,
    /// Its tab.
    pub tab: PlotTab,
    /// Its legend.
    pub legend: PanelLegend,
    /// What it shows of each run.
    pub shows: &'static [Shows],
    /// Shown only when a run has the rendered camera (the detector's signals).
    pub rendered_only: bool,
}

impl Panel {
    /// A panel of the "plots" tab.
    const fn main(title: &'static str, legend: PanelLegend, shows: &'static [Shows]) -> Self {
        Self {
            title,
            tab: PlotTab::Main,
            legend,
            shows,
            rendered_only: false,
        }
    }

    /// A panel of the "more plots" tab (its legend: the components').
    const fn more(title: &'static str, shows: &'static [Shows]) -> Self {
        Self {
            title,
            tab: PlotTab::More,
            legend: PanelLegend::Components,
            shows,
            rendered_only: false,
        }
    }

    /// A panel of the "more plots" tab shown only with the rendered camera.
    const fn rendered(title: &'static str, shows: &'static [Shows]) -> Self {
        Self {
            rendered_only: true,
            ..Self::more(title, shows)
        }
    }
}

/// The session layout's time-series panels, in order within each tab.
pub(crate) const PANELS: [Panel; 14] = {
    use PanelLegend::{Components as Parts, RunColours};
    use Shows::{Below, Children, Leaf};
    [
        Panel::main("‖e‖ (px)", RunColours, &[Leaf(ERROR_NORM.leaf)]),
        Panel::main("joint torques τ (N·m)", Parts, &[Below(JOINTS_TAU.leaf)]),
        Panel::main("joint angles q (rad)", Parts, &[Below(JOINTS_Q.leaf)]),
        Panel::main(
            "Jacobian error ‖Ĵ − J‖_F (and running RMSD)",
            Parts,
            &[Leaf(leaf::JACOBIAN_ERROR_FRO), Leaf(leaf::JACOBIAN_RMSD)],
        ),
        Panel::more("joint velocities q̇ (rad/s)", &[Below(JOINTS_QD.leaf)]),
        Panel::more("per-point error (px)", &[Below(ERROR_PER_POINT.leaf)]),
        Panel::more("visibility (1 = seen)", &[Below(VISIBILITY.leaf)]),
        Panel::more("camera twist command", &[Below(CAMERA_TWIST.leaf)]),
        Panel::more("controller internals", &[Below(leaf::CONTROLLER)]),
        Panel::more(
            "estimator internals",
            &[Children(leaf::JACOBIAN, &ESTIMATOR_INTERNALS)],
        ),
        Panel::more(
            "solver (time µs, iterations, active constraints)",
            &[Children(SOLVER.leaf, &SOLVER_STATS)],
        ),
        Panel::more("controller step time (µs)", &[Leaf(STEP_TIME.leaf)]),
        Panel::rendered(
            "detection error (px, rendered camera)",
            &[Below(DETECTION_ERROR.leaf)],
        ),
        Panel::rendered(
            "detector status (0 tracked, 1 re-detected, 2 lost, 3 merged, 4 rejected)",
            &[Below(DETECTION_STATUS.leaf)],
        ),
    ]
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_signal_is_plotted_and_every_leaf_is_unique() {
        let mut leaves: Vec<&str> = SIGNALS.iter().map(|s| s.leaf).collect();
        leaves.sort_unstable();
        leaves.dedup();
        assert_eq!(leaves.len(), SIGNALS.len(), "two signals share a leaf");
        for s in &SIGNALS {
            let shown = PANELS.iter().flat_map(|p| p.shows).any(|q| match q {
                Shows::Leaf(l) | Shows::Below(l) | Shows::Children(l, _) => *l == s.leaf,
            });
            assert!(shown, "signal `{}` is in no panel", s.leaf);
        }
    }
}
