//! `servoscope scenes` and `servoscope controllers`: what is bundled.

use super::Failure;
use clap::Args;
use servoscope::{control, report, scene};
use std::process::ExitCode;

/// `controllers`.
#[derive(Args, Debug, Clone)]
pub struct ControllersArgs {
    /// Also list the named presets of this scene (path or bundled name).
    #[arg(long)]
    pub scene: Option<String>,
}

/// `scenes`: every bundled scene with its description.
pub fn scenes() -> Result<ExitCode, Failure> {
    let columns: &[report::Column<(&str, &str)>] = &[
        ("scene", &|(name, _)| name.to_string()),
        ("description", &|(name, _)| {
            scene::load(name)
                .map(|s| s.description)
                .unwrap_or_else(|e| format!("(invalid: {e})"))
        }),
    ];
    print!("{}", report::render_columns(columns, scene::BUNDLED_SCENES));
    Ok(ExitCode::SUCCESS)
}

/// `controllers`: the catalogue, and a scene's presets.
pub fn controllers(a: &ControllersArgs) -> Result<ExitCode, Failure> {
    let columns: &[report::Column<control::ControllerInfo>] = &[
        ("controller", &|c| c.kind.to_string()),
        ("applies to", &|c| c.applies_to.to_string()),
        ("what it does", &|c| c.summary.to_string()),
    ];
    print!("{}", report::render_columns(columns, control::catalog()));
    if let Some(name) = &a.scene {
        let scene = scene::load(name).map_err(Failure::input)?;
        println!("\npresets of scene `{}`:", scene.name);
        for (preset, table) in &scene.controller_presets {
            let settings: Vec<String> = table
                .iter()
                .filter(|(k, _)| *k != "kind")
                .map(|(k, v)| format!("{k} = {v}"))
                .collect();
            let kind = table.get("kind").and_then(|v| v.as_str()).unwrap_or("?");
            println!("  {preset:<16} {kind:<6} {}", settings.join(", "));
        }
    }
    Ok(ExitCode::SUCCESS)
}
