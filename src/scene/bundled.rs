//! Scenes shipped in `scenes/`, compiled into the binary so a bundled name works from any
//! directory.

/// Bundled scenes: (name, TOML text).
pub const BUNDLED_SCENES: &[(&str, &str)] = &[
    (
        "han2024_2dof",
        include_str!("../../scenes/han2024_2dof.toml"),
    ),
    (
        "free_camera_square",
        include_str!("../../scenes/free_camera_square.toml"),
    ),
    (
        "free_camera_occlusion",
        include_str!("../../scenes/free_camera_occlusion.toml"),
    ),
    (
        "free_camera_border",
        include_str!("../../scenes/free_camera_border.toml"),
    ),
    (
        "he2022_task1",
        include_str!("../../scenes/he2022_task1.toml"),
    ),
    (
        "he2022_task2",
        include_str!("../../scenes/he2022_task2.toml"),
    ),
    ("wang_sim", include_str!("../../scenes/wang_sim.toml")),
    (
        "wang_irb120_task1",
        include_str!("../../scenes/wang_irb120_task1.toml"),
    ),
    (
        "wang_irb120_task2",
        include_str!("../../scenes/wang_irb120_task2.toml"),
    ),
    (
        "wang_irb120_task3",
        include_str!("../../scenes/wang_irb120_task3.toml"),
    ),
    (
        "han2024_2dof_disturbed",
        include_str!("../../scenes/han2024_2dof_disturbed.toml"),
    ),
    (
        "he2022_task1_disturbed",
        include_str!("../../scenes/he2022_task1_disturbed.toml"),
    ),
];

/// Names of the bundled scenes, in listing order.
pub fn bundled_scene_names() -> Vec<&'static str> {
    BUNDLED_SCENES.iter().map(|(n, _)| *n).collect()
}

/// TOML text of a bundled scene.
pub fn bundled_scene_source(name: &str) -> Option<&'static str> {
    BUNDLED_SCENES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}
