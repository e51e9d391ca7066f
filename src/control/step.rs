//! One step of a controller: the [`Controller`] trait, what it sees ([`Observation`]) and
//! what it returns ([`ControlOutput`]: a [`Command`] and what it wants recorded, or the end
//! of the run, [`RunEnd`]).

use crate::math::{DMat, DVec, Real, Twist, Vec2};
use crate::telemetry::SolverStats;

/// What a controller sees in one step.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Step index, from 0.
    pub step: u64,
    /// Time since the start, seconds.
    pub time_secs: Real,
    /// Measured pixels per feature; `None` when the feature is not visible.
    pub features_px: &'a [Option<Vec2>],
    /// Measured joint positions.
    pub q: &'a DVec,
    /// Measured joint velocities.
    pub qd: &'a DVec,
    /// The true image Jacobian (2m×6, in the believed camera frame, as
    /// [`crate::sim::Sensed::true_interaction_matrix`]), handed in only for `servoscope
    /// diagnose`'s `+true_jacobian` variants ([`super::ResolvedController::with_true_jacobian`]);
    /// `None` for every other run, and when a point is behind the camera. A controller
    /// whose catalogue entry says `takes_true_jacobian` uses it in place of its own.
    pub true_jacobian: Option<&'a DMat>,
}

/// What a controller asks the actuation layer to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Joint torques, N·m (torque-controlled arms).
    Torque(DVec),
    /// Joint velocities, rad/s (tracked by a joint servo on torque-controlled arms).
    JointVelocity(DVec),
    /// Camera twist `[v; ω]` in the camera frame (free camera only).
    CameraTwist(Twist),
}

/// A controller's output for one step: the command plus what it wants recorded.
#[derive(Debug, Clone)]
pub struct ControlOutput {
    /// The command.
    pub command: Command,
    /// Interaction matrix (2m×6) used this step, if any.
    pub jacobian_used: Option<DMat>,
    /// Camera twist the controller intended (camera frame), if it reasons at that level.
    pub camera_twist: Option<Twist>,
    /// Named internals to plot (gain, ...).
    pub scalars: Vec<(String, Real)>,
    /// The Jacobian estimator's internals (α, Δε, innovation norm, ...), if it has any.
    pub estimator: Vec<(&'static str, Real)>,
    /// Solver statistics if an optimisation was solved.
    pub solver: Option<SolverStats>,
    /// Messages worth an event in the recording.
    pub events: Vec<String>,
    /// The controller cannot go on (an external controller's process exited or stopped
    /// answering): the run ends after this step, with this reason and message.
    pub end_run: Option<RunEnd>,
}

/// Why a controller ends its run ([`ControlOutput::end_run`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunEnd {
    /// [`crate::telemetry::EndReason::ControllerEnded`] or
    /// [`crate::telemetry::EndReason::ControllerUnresponsive`].
    pub reason: crate::telemetry::EndReason,
    /// For the user, as the run's last event and its `end_detail`: what happened, with the
    /// child's exit status where there is one.
    pub message: String,
}

impl ControlOutput {
    /// An output with just a command.
    pub fn command(command: Command) -> Self {
        Self {
            command,
            jacobian_used: None,
            camera_twist: None,
            scalars: Vec::new(),
            estimator: Vec::new(),
            solver: None,
            events: Vec::new(),
            end_run: None,
        }
    }
}

/// A feedback law: one observation in, one command out.
pub trait Controller: Send {
    /// Computes the command for this step.
    fn step(&mut self, obs: &Observation) -> ControlOutput;
}
