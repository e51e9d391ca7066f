//! The Koopman model of Han 2024 §4.2 (Algorithm 2): the arm's unknown dynamics predicted by
//! a linear model on lifted states, learned from input–state data only.
//!
//! - `observables`: the lifting g(x) (state + thin-plate spline RBFs; trait for other bases),
//! - `data`: training and test trajectories from the true equations of motion,
//! - `edmd`: the least-squares fit [A B] = X₂[X₁; U]⁺ with a rank tolerance,
//! - `model`: the model, its prediction and its file (provenance, checks on load),
//! - `npz`: dataset export for outside tools.

mod data;
mod edmd;
mod model;
mod npz;
mod observables;

pub use data::{generate, test_set, DataSettings, Dataset, Stepper, TestSet};
pub use edmd::{fit, spectral_radius, FitReport, FitSettings, Fitted};
pub use model::{Expected, KoopmanModel, ModelFileError, Provenance, MODEL_FORMAT, MODEL_VERSION};
pub use npz::{write_npz, NpzArray};
pub use observables::{thin_plate, Basis, Observables};

use crate::scene::Scene;
use indicatif::ProgressBar;
use std::path::PathBuf;

/// N_lift of the model the 2-DOF scene's controllers use (Han 2024 §5.2).
pub const DEFAULT_N_LIFT: usize = 66;

/// Why a model cannot be identified for a scene.
#[derive(Debug, thiserror::Error)]
pub enum KoopmanError {
    /// The scene or the settings do not allow it.
    #[error("koopman: {0}")]
    Invalid(String),
    /// A model file problem.
    #[error(transparent)]
    File(#[from] ModelFileError),
}

/// Generates the data of `settings` on `scene`'s robot and fits an N_lift model with
/// thin-plate RBF centres seeded by the data seed.
pub fn identify(
    scene: &Scene,
    n_lift: usize,
    settings: &DataSettings,
    fit_settings: &FitSettings,
    progress: Option<&ProgressBar>,
) -> Result<KoopmanModel, KoopmanError> {
    settings.validate().map_err(KoopmanError::Invalid)?;
    let stepper = Stepper::new(
        scene.robot.as_ref(),
        scene.task.dt_secs,
        scene.task.substeps,
    )
    .map_err(|e| KoopmanError::Invalid(format!("scene `{}`: {e}", scene.name)))?;
    let basis = Basis::thin_plate_seeded(stepper.state_dim(), n_lift, 1.0, settings.seed)
        .map_err(KoopmanError::Invalid)?;
    let data = generate(&stepper, settings, progress);
    let fitted = fit(&data, &basis, fit_settings);
    Ok(KoopmanModel {
        provenance: Provenance {
            scene: scene.name.clone(),
            robot_kind: scene.robot.kind().to_string(),
            dof: scene.robot.dof(),
            dt_secs: scene.task.dt_secs,
            substeps: scene.task.substeps,
            seed: settings.seed,
            basis_seed: settings.seed,
            trajectories: settings.trajectories,
            snapshots: settings.snapshots,
            input_std_nm: settings.input_std_nm,
            state_range: settings.state_range,
            fit: fitted.report,
            servoscope_version: env!("CARGO_PKG_VERSION").to_string(),
        },
        basis,
        a: fitted.a,
        b: fitted.b,
    })
}

/// Where the shipped model of a scene lives: `assets/koopman/<scene>_nlift<N>.json` in the
/// source tree.
pub fn shipped_model_path(scene_name: &str, n_lift: usize) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("assets/koopman")
        .join(format!("{scene_name}_nlift{n_lift}.json"))
}

/// The model a controller uses on `scene`: the shipped file if it exists and fits the scene;
/// otherwise a fresh fit with the paper's data sizes (with the reason in the returned note).
pub fn model_for_scene(
    scene: &Scene,
    n_lift: usize,
) -> Result<(KoopmanModel, Option<String>), KoopmanError> {
    let path = shipped_model_path(&scene.name, n_lift);
    let expected = Expected {
        scene: scene.name.clone(),
        dof: scene.robot.dof(),
        dt_secs: scene.task.dt_secs,
        n_lift: Some(n_lift),
    };
    let why = match KoopmanModel::load(&path, Some(&expected)) {
        Ok(model) => return Ok((model, None)),
        Err(e) => e.to_string(),
    };
    let model = identify(
        scene,
        n_lift,
        &DataSettings::default(),
        &FitSettings::default(),
        None,
    )?;
    Ok((
        model,
        Some(format!(
            "{why}; fitted a new N_lift = {n_lift} model (servoscope koopman fit {} --out {} ships one)",
            scene.name,
            path.display()
        )),
    ))
}
