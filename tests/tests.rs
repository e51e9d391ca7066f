//! The one integration-test binary: one module per area.

mod camera;
mod cli;
mod compare;
mod disturbance_study;
mod docs;
mod estimation;
mod external;
mod fuzz;
mod he2022;
mod interrupt;
mod koopman;
mod layout;
mod linalg;
mod lmi;
mod misbehaving;
mod mpc;
mod noise;
mod record;
mod rendered;
mod robot;
mod scene;
mod shard;
mod sim;
mod unchanged;
mod wang;
mod wang_scenes;
