//! Entity paths of the recording layout (see `DESIGN.md`), built once per run so logging a
//! step allocates no path strings.

use rerun::{EntityPath, EntityPathPart};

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
    EntityPath::new(vec![EntityPathPart::new("runs"), EntityPathPart::new(run_name)])
}

/// Every entity path of one run.
pub(crate) struct RunPaths {
    pub root: EntityPath,
    pub arm_links: EntityPath,
    pub arm_joints: EntityPath,
    pub camera: EntityPath,
    pub frustum: EntityPath,
    pub features: EntityPath,
    pub features_true: EntityPath,
    pub trail: EntityPath,
    pub desired: EntityPath,
    pub border: EntityPath,
    pub q: Vec<EntityPath>,
    pub qd: Vec<EntityPath>,
    pub tau: Vec<EntityPath>,
    pub error_norm: EntityPath,
    pub error_per_point: Vec<EntityPath>,
    pub visibility: Vec<EntityPath>,
    pub jacobian_estimated: EntityPath,
    pub jacobian_true: EntityPath,
    pub jacobian_error: EntityPath,
    pub jacobian_error_fro: EntityPath,
    pub jacobian_rmsd: EntityPath,
    pub camera_twist: [EntityPath; 6],
    pub solver_time: EntityPath,
    pub solver_iterations: EntityPath,
    pub solver_active: EntityPath,
    pub solver_status: EntityPath,
    pub step_time: EntityPath,
    pub events: EntityPath,
}

fn indexed(base: &EntityPath, n: usize) -> Vec<EntityPath> {
    (0..n)
        .map(|i| base / EntityPathPart::new(i.to_string()))
        .collect()
}

impl RunPaths {
    /// Paths of run `run_name` with `dof` joints and `points` features.
    pub fn new(run_name: &str, dof: usize, points: usize) -> Self {
        let root = run_root(run_name);
        let image = &root / "image";
        let jacobian = &root / "jacobian";
        let solver = &root / "solver";
        let twist = &root / "camera_twist";
        Self {
            arm_links: &root / "arm/links",
            arm_joints: &root / "arm/joints",
            camera: &root / "camera",
            frustum: &root / "frustum",
            features: &image / "features",
            features_true: &image / "features_true",
            trail: &image / "trail",
            desired: &image / "desired",
            border: &image / "border",
            q: indexed(&(&root / "joints/q"), dof),
            qd: indexed(&(&root / "joints/qd"), dof),
            tau: indexed(&(&root / "joints/tau"), dof),
            error_norm: &root / "error/norm_px",
            error_per_point: indexed(&(&root / "error/per_point"), points),
            visibility: indexed(&(&root / "visibility"), points),
            jacobian_estimated: &jacobian / "estimated",
            jacobian_true: &jacobian / "true",
            jacobian_error: &jacobian / "error",
            jacobian_error_fro: &jacobian / "error_fro",
            jacobian_rmsd: &jacobian / "rmsd",
            camera_twist: TWIST_NAMES.map(|n| &twist / n),
            solver_time: &solver / "time_us",
            solver_iterations: &solver / "iterations",
            solver_active: &solver / "active_constraints",
            solver_status: &solver / "status",
            step_time: &root / "timing/step_time_us",
            events: &root / "events",
            root,
        }
    }

    /// `/runs/<run>/controller/<name>`.
    pub fn controller(&self, name: &str) -> EntityPath {
        &self.root / "controller" / EntityPathPart::new(name)
    }
}
