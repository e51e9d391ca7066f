//! `none`: a zero command every step, for passive runs (the arm falls under gravity, the
//! free camera stays put).

use super::{Command, ControlOutput, Controller, Observation, Prior};
use crate::math::{DVec, Twist};

/// Zero torque, zero joint velocity or zero twist, whichever the robot takes.
pub struct NoControl {
    prior: Prior,
}

impl NoControl {
    /// Builds the passive controller.
    pub fn new(prior: Prior) -> Self {
        Self { prior }
    }
}

impl Controller for NoControl {
    fn step(&mut self, _obs: &Observation) -> ControlOutput {
        let k = &self.prior.kinematics;
        let command = if k.is_free_camera() {
            Command::CameraTwist(Twist::zeros())
        } else if k.is_torque_controlled() {
            Command::Torque(DVec::zeros(k.dof()))
        } else {
            Command::JointVelocity(DVec::zeros(k.dof()))
        };
        ControlOutput::command(command)
    }
}
