//! Entity paths of the recording layout (see docs/ARCHITECTURE.md, "Recording layout"). Paths of a run are built once,
//! when its header arrives, so logging a step allocates no path strings.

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
