//! Entity paths of the recording layout (see docs/ARCHITECTURE.md, "Recording layout"). Paths of a run are built once,
//! when its header arrives, so logging a step allocates no path strings.

use rerun::{EntityPath, EntityPathPart};

/// The entities of a run, as leaves under `/runs/<run>/`: written by the recorder, shown by
/// the layouts, defined here only. The per-step scalar signals (joints, errors, visibility,
/// twist, solver statistics, step time) have their leaves in `super::signals`.
pub(crate) mod leaf {
    /// The image plane (its view's origin).
    pub const IMAGE: &str = "image";
    /// Desired pattern (static boxes).
    pub const IMAGE_DESIRED: &str = "image/desired";
    /// The rendered camera's frame (a JPEG image under the features).
    pub const IMAGE_FRAME: &str = "image/frame";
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
    /// Solver statistics, one per statistic below it (`signals::SOLVER`).
    pub const SOLVER: &str = "solver";
    /// Solver status (text log).
    pub const SOLVER_STATUS: &str = "solver/status";
    /// Events (text log).
    pub const EVENTS: &str = "events";
    /// "What went wrong" (text log).
    pub const MOMENTS: &str = "moments";
}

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
