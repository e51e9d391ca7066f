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
