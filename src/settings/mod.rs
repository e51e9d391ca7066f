//! Helpers every settings struct uses (scene, controller and estimator settings alike): the
//! physical range checks of their values (`range`) and deserialization whose errors name
//! the key (`keys`).

pub mod keys;
pub mod range;
