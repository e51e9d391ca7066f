//! Why a controller could not be built ([`ControlError`]).

/// Why a controller could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// No controller or preset of that name.
    #[error("unknown controller `{name}`; valid: {valid}")]
    Unknown {
        /// What was asked for.
        name: String,
        /// Comma-separated valid names.
        valid: String,
    },
    /// The settings table does not parse.
    #[error("controller `{name}`: bad settings: {message}")]
    Settings {
        /// Controller name.
        name: String,
        /// Parser message.
        message: String,
    },
    /// Settings parse but are invalid, or the controller does not apply to this robot.
    #[error("controller `{name}`: {message}")]
    Invalid {
        /// Controller name.
        name: String,
        /// What is wrong.
        message: String,
    },
}

impl ControlError {
    /// Controller `name` has invalid settings or does not apply (`message` says why).
    pub fn invalid(name: &str, message: impl Into<String>) -> Self {
        Self::Invalid {
            name: name.to_string(),
            message: message.into(),
        }
    }

    /// [`ControlError::invalid`] for one controller, to map its settings' and checks'
    /// messages: `settings.validate().map_err(ControlError::invalid_for(name))`.
    pub fn invalid_for(name: &str) -> impl Fn(String) -> Self + Copy + '_ {
        move |message| Self::invalid(name, message)
    }
}
