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

pub use data::{
    generate, generate_until, test_set, test_set_until, DataSettings, Dataset, Stepper, TestSet,
};
pub use edmd::{fit, spectral_radius, FitReport, FitSettings, Fitted};
pub use model::{Expected, KoopmanModel, ModelFileError, Provenance, MODEL_FORMAT, MODEL_VERSION};
pub use npz::{write_npz, NpzArray};
pub use observables::{thin_plate, Basis, Observables};

use crate::scene::Scene;
use indicatif::ProgressBar;
use std::path::PathBuf;
use std::sync::Arc;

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
    identify_until(scene, n_lift, settings, fit_settings, progress, None)
        .map(|m| m.expect("no stop flag"))
}

/// [`identify`], ending early with `Ok(None)` once `stop` is set (Ctrl-C).
pub fn identify_until(
    scene: &Scene,
    n_lift: usize,
    settings: &DataSettings,
    fit_settings: &FitSettings,
    progress: Option<&ProgressBar>,
    stop: Option<&std::sync::atomic::AtomicBool>,
) -> Result<Option<KoopmanModel>, KoopmanError> {
    settings.validate().map_err(KoopmanError::Invalid)?;
    let stepper = Stepper::new(
        scene.robot.as_ref(),
        scene.task.dt_secs,
        scene.task.substeps,
    )
    .map_err(|e| KoopmanError::Invalid(format!("scene `{}`: {e}", scene.name)))?;
    let basis = Basis::thin_plate_seeded(stepper.state_dim(), n_lift, 1.0, settings.seed)
        .map_err(KoopmanError::Invalid)?;
    let Some(data) = generate_until(&stepper, settings, progress, stop) else {
        return Ok(None);
    };
    let fitted = fit(&data, &basis, fit_settings);
    Ok(Some(model_from_fit(scene, settings, fitted, basis)))
}

/// The model of `fitted` on `basis`, with the provenance of `scene` and the data `settings`.
pub fn model_from_fit(
    scene: &Scene,
    settings: &DataSettings,
    fitted: Fitted,
    basis: Basis,
) -> KoopmanModel {
    KoopmanModel {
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
    }
}

/// The models shipped with servoscope (embedded in the binary): file name under
/// `assets/koopman/` and its JSON. Each was fitted with [`DataSettings::default`] on the
/// bundled scene its provenance names.
const SHIPPED_MODELS: &[(&str, &str)] = &[(
    "han2024_2dof_nlift66.json",
    include_str!("../../assets/koopman/han2024_2dof_nlift66.json"),
)];

/// What an identified model depends on, as one number: the arm's dynamics, the control
/// period and the integrator substeps (a fingerprint of the next states of a fixed set of
/// probe states and torques, which any change of a dynamic parameter, `dt_secs` or
/// `substeps` changes), together with N_lift. Two scenes with the same arm and period share a
/// key, whatever their names, cameras or targets.
pub fn model_key(scene: &Scene, n_lift: usize) -> Result<u64, KoopmanError> {
    let stepper = Stepper::new(
        scene.robot.as_ref(),
        scene.task.dt_secs,
        scene.task.substeps,
    )
    .map_err(|e| KoopmanError::Invalid(format!("scene `{}`: {e}", scene.name)))?;
    let n = stepper.state_dim();
    let m = n / 2;
    // FNV-1a over the bit patterns.
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for byte in x.to_le_bytes() {
            hash ^= u64::from(byte);
            hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    eat(n as u64);
    eat(n_lift as u64);
    for probe in 0..4 {
        let x: Vec<crate::math::Real> = (0..n)
            .map(|i| 0.37 * (probe as f64 + 1.0) * ((i as f64 + 1.0) * 0.9).sin())
            .collect();
        let u: Vec<crate::math::Real> = (0..m)
            .map(|j| 0.8 * ((probe * m + j) as f64 * 1.3 + 0.2).cos())
            .collect();
        for v in stepper.step(&x, &u) {
            eat(v.to_bits());
        }
    }
    Ok(hash)
}

/// Models fitted in this process, by [`model_key`]: a comparison of several Koopman
/// controllers on an arm without a shipped model fits once.
static FITTED: std::sync::Mutex<Vec<(u64, Arc<KoopmanModel>)>> = std::sync::Mutex::new(Vec::new());

/// The model a controller uses on `scene`: a shipped model whose arm, period and N_lift
/// match (see [`model_key`]; the scene's name does not matter), else a model already fitted
/// in this process for the same key, else a fresh fit with the paper's data sizes — then the
/// returned note says so.
pub fn model_for_scene(
    scene: &Scene,
    n_lift: usize,
) -> Result<(Arc<KoopmanModel>, Option<String>), KoopmanError> {
    let key = model_key(scene, n_lift)?;
    for (file, text) in SHIPPED_MODELS {
        let path = PathBuf::from("assets/koopman").join(file);
        let model = KoopmanModel::from_json(text, &path, None)?;
        if model.n_lift() != n_lift {
            continue;
        }
        let Ok(source) = crate::scene::load(&model.provenance.scene) else {
            continue;
        };
        if model_key(&source, n_lift)? == key {
            return Ok((Arc::new(model), None));
        }
    }
    let fitted = FITTED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some((_, model)) = fitted.iter().find(|(k, _)| *k == key) {
        return Ok((model.clone(), None));
    }
    drop(fitted);
    let started = std::time::Instant::now();
    let model = Arc::new(identify(
        scene,
        n_lift,
        &DataSettings::default(),
        &FitSettings::default(),
        None,
    )?);
    FITTED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .push((key, model.clone()));
    Ok((
        model,
        Some(format!(
            "no shipped Koopman model for the arm of scene `{}` with N_lift = {n_lift} (shipped: the arm of han2024_2dof, N_lift 66); fitted one with the paper's data sizes in {:.1} s (kept for this process; `servoscope koopman fit {} --nlift {n_lift} --out FILE` writes one)",
            scene.name,
            started.elapsed().as_secs_f64(),
            scene.source,
        )),
    ))
}
