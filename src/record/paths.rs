//! Entity paths of the recording layout (see docs/ARCHITECTURE.md, "Recording layout"). Paths of a run are built once,
//! when its header arrives, so logging a step allocates no path strings.

use rerun::{EntityPath, EntityPathPart};

/// The entities of a run, as leaves under `/runs/<run>/`: written by the recorder, shown by
/// the layouts, defined here only (a new per-step signal adds its leaf here).
pub(crate) mod leaf {
    /// The image plane (its view's origin).
    pub const IMAGE: &str = "image";
    /// Desired pattern (static boxes).
    pub const IMAGE_DESIRED: &str = "image/desired";
    /// Image border (static box).
    pub const IMAGE_BORDER: &str = "image/border";
    /// Measured features (points).
    pub const IMAGE_FEATURES: &str = "image/features";
    /// Noise-free projections (points).
    pub const IMAGE_FEATURES_TRUE: &str = "image/features_true";
    /// Trail of the noise-free projections (strips).
    pub const IMAGE_TRAIL: &str = "image/trail";
    /// The arm (links and joints below it).
    pub const ARM: &str = "arm";
    /// Arm links (3D strips).
    pub const ARM_LINKS: &str = "arm/links";
    /// Arm joints (3D points).
    pub const ARM_JOINTS: &str = "arm/joints";
    /// True camera pose and pinhole.
    pub const CAMERA: &str = "camera";
    /// Camera frustum (3D strips).
    pub const FRUSTUM: &str = "frustum";
    /// Joint positions, one scalar per joint below it.
    pub const JOINTS_Q: &str = "joints/q";
    /// Joint velocities, one per joint below it.
    pub const JOINTS_QD: &str = "joints/qd";
    /// Joint torques, one per joint below it.
    pub const JOINTS_TAU: &str = "joints/tau";
    /// ‖e‖, px.
    pub const ERROR_NORM: &str = "error/norm_px";
    /// Per-point error, one per feature below it.
    pub const ERROR_PER_POINT: &str = "error/per_point";
    /// Visibility, one per feature below it.
    pub const VISIBILITY: &str = "visibility";
    /// The commanded camera twist, one per component below it.
    pub const CAMERA_TWIST: &str = "camera_twist";
    /// Controller internals, one per name below it.
    pub const CONTROLLER: &str = "controller";
    /// The Jacobians (estimated, true, error) and the estimator's internals below it.
    pub const JACOBIAN: &str = "jacobian";
    /// ‖Ĵ − J‖_F.
    pub const JACOBIAN_ERROR_FRO: &str = "jacobian/error_fro";
    /// Running RMSD of ‖Ĵ − J‖_F.
    pub const JACOBIAN_RMSD: &str = "jacobian/rmsd";
    /// Ĵ, J and Ĵ − J as a markdown table.
    pub const JACOBIAN_NUMBERS: &str = "jacobian/numbers";
    /// Solver statistics, one per statistic below it ([`super::SOLVER_STATS`]).
    pub const SOLVER: &str = "solver";
    /// Solver status (text log).
    pub const SOLVER_STATUS: &str = "solver/status";
    /// The controller's step time, µs.
    pub const STEP_TIME: &str = "timing/step_time_us";
    /// Events (text log).
    pub const EVENTS: &str = "events";
    /// "What went wrong" (text log).
    pub const MOMENTS: &str = "moments";
}

/// The solver statistics under [`leaf::SOLVER`]: (leaf, what it is).
pub(crate) const SOLVER_STATS: [(&str, &str); 3] = [
    ("time_us", "solve µs"),
    ("iterations", "iterations"),
    ("active_constraints", "active constraints"),
];

/// Names of the camera twist components, in `[v; ω]` order.
pub(crate) const TWIST_NAMES: [&str; 6] = ["vx", "vy", "vz", "wx", "wy", "wz"];

/// `/world/target`.
pub(crate) fn world_target() -> EntityPath {
    EntityPath::from("/world/target")
}

/// `/world/obstacles/<name>`.
pub(crate) fn world_obstacle(name: &str) -> EntityPath {
    EntityPath::from("/world/obstacles") / EntityPathPart::new(name)
}

/// `/runs/<run>` (the run name is one path part, escaped if needed).
pub(crate) fn run_root(run_name: &str) -> EntityPath {
    EntityPath::new(vec![
        EntityPathPart::new("runs"),
        EntityPathPart::new(run_name),
    ])
}

/// `<base>/0 … <base>/<n-1>`.
pub(crate) fn indexed(base: &EntityPath, n: usize) -> Vec<EntityPath> {
    (0..n)
        .map(|i| base / EntityPathPart::new(i.to_string()))
        .collect()
}

/// `<base>/<name>` for a name that may contain anything.
pub(crate) fn child(base: &EntityPath, name: &str) -> EntityPath {
    base / EntityPathPart::new(name)
}
