//! `tp vertices` — Wang et al.'s efficient TP transformation of (13) over Ω: the uniform
//! design U_M(M⁵) (good lattice points, its CD2), HOSVD on the first mode, the convex-hull
//! step; its singular values, vertices and reconstruction error, beside the classic
//! full-grid TP transformation's vertex count (paper: 5 vs 162).

use super::{Context, ExperimentError, Meta, Outcome};
use crate::control;
use crate::report::Results;
use crate::tp::model::{classic_tp, efficient_tp, ClassicTp, Reconstruction, TpModel, TpSettings};
use crate::tp::TransformationSpace;

/// Random points of Ω on which the model is checked beyond its design.
pub const RANDOM_CHECK_POINTS: usize = 2000;

/// Settings of the command.
#[derive(Debug, Clone, PartialEq)]
pub struct TpVerticesSettings {
    /// Read Ω from this scene's qmm controller (path or bundled name) instead of the
    /// paper's. Default: none (the paper's Ω).
    pub scene: Option<String>,
    /// With `scene`: the `qmm_mpc` or `qmm_mpc_nominal` preset or kind. Default `qmm_mpc`.
    pub controller: String,
    /// Runs M of the uniform design U_M(M⁵). Default 200 (the paper's).
    pub design_runs: u32,
    /// Number of vertices. Default: keep the centred singular values above 5 % of the
    /// largest (5 vertices on the paper's Ω).
    pub vertices: Option<usize>,
    /// Grid points per parameter of the classic full-grid TP. Default 7.
    pub classic_grid: usize,
}

impl Default for TpVerticesSettings {
    fn default() -> Self {
        Self {
            scene: None,
            controller: "qmm_mpc".into(),
            design_runs: 200,
            vertices: None,
            classic_grid: 7,
        }
    }
}

/// The figures of the TP model.
#[derive(Debug)]
pub struct TpVerticesOutcome {
    /// The settings it was computed with.
    pub settings: TpVerticesSettings,
    /// Ω used.
    pub omega: TransformationSpace,
    /// The efficient TP model.
    pub model: TpModel,
    /// Its reconstruction on [`RANDOM_CHECK_POINTS`] random points of Ω (seed 1).
    pub random: Reconstruction,
    /// The classic full-grid TP model.
    pub classic: ClassicTp,
    /// Notes, interruption.
    pub meta: Meta,
}

/// Builds both TP models.
pub fn run(
    ctx: &Context,
    settings: &TpVerticesSettings,
) -> Result<TpVerticesOutcome, ExperimentError> {
    if settings.vertices == Some(0) {
        return Err(ExperimentError::Invalid("--vertices must be ≥ 1".into()));
    }
    if settings.classic_grid < 2 {
        return Err(ExperimentError::Invalid(
            "--classic-grid must be ≥ 2 points per parameter".into(),
        ));
    }
    let omega = match &settings.scene {
        None => TransformationSpace::wang_simulation(),
        Some(name) => {
            let scene = crate::scene::load(name)?;
            let resolved = control::resolve(&settings.controller, &scene.controller_presets)?;
            super::wang::omega(&scene, &resolved)
                .map_err(|m| ExperimentError::Invalid(format!("{}: {m}", settings.controller)))?
        }
    };
    let tp = TpSettings {
        design_runs: settings.design_runs,
        vertices: settings.vertices,
        ..TpSettings::default()
    };
    let model = efficient_tp(&omega, &tp)
        .map_err(|m| ExperimentError::Invalid(format!("--m {}: {m}", settings.design_runs)))?;
    let random = model.check_random(RANDOM_CHECK_POINTS, 1);
    let classic = classic_tp(&omega, settings.classic_grid);
    Ok(TpVerticesOutcome {
        settings: settings.clone(),
        omega,
        model,
        random,
        classic,
        meta: Meta {
            interrupted: ctx.stopped(),
            ..Meta::default()
        },
    })
}

impl TpVerticesOutcome {
    /// The figures as one flat JSON object (what `tp vertices --json` writes).
    pub fn figures(&self) -> serde_json::Value {
        let (model, classic, s) = (&self.model, &self.classic, &self.settings);
        serde_json::json!({
                "omega": self.omega.ranges,
                "scene": s.scene,
                "controller": s.scene.as_ref().map(|_| &s.controller),
                "design_runs": s.design_runs,
                "generator": model.generator,
                "cd2": model.cd2,
                "singular_values": model.singular_values,
                "centred_singular_values": model.centred_singular_values,
                "vertices": model.vertices.len(),
                "vertex_jacobians_row_major": model.vertices,
                "reconstruction_design": model.reconstruction,
                "reconstruction_random_2000": self.random,
                "classic": {
                    "grid_points": classic.grid_points,
                    "vertices_per_mode": classic.vertices_per_mode,
                    "vertices": classic.vertex_count,
                    "reconstruction": classic.reconstruction,
                },
                "paper": {"cd2_at_most": 0.0207, "vertices": 5, "classic_vertices": 162},
        })
    }
}

impl Outcome for TpVerticesOutcome {
    fn results(&self) -> Results {
        Results {
            scene: self
                .settings
                .scene
                .clone()
                .unwrap_or_else(|| "wang_simulation_omega".into()),
            seed: 1,
            runs: Vec::new(),
            table: Vec::new(),
            details: Some(self.figures()),
        }
    }

    /// Not the results document: the flat figures of [`TpVerticesOutcome::figures`].
    fn json(&self) -> serde_json::Value {
        self.figures()
    }

    fn render_results(&self) -> String {
        let (model, classic, s) = (&self.model, &self.classic, &self.settings);
        let paper = s.scene.is_none();
        let relative = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{:.4}", x / v[0]))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let r = &model.reconstruction;
        let mut out = String::new();
        out += &format!(
            "Ω = {:?} (ū px, v̄ px, 1/z 1/m, kx px, ky px)\n",
            self.omega.ranges
        );
        out += &format!(
            "uniform design U_{m}({m}^5): generator {:?}, CD2 {:.6}{}\n",
            model.generator,
            model.cd2,
            if s.design_runs == 200 {
                " (paper: ≤ 0.0207)"
            } else {
                ""
            },
            m = s.design_runs
        );
        out += &format!(
            "first-mode singular values (relative): {}\n",
            relative(&model.singular_values)
        );
        out += &format!(
            "centred singular values (relative):    {}\n",
            relative(&model.centred_singular_values)
        );
        out += &format!(
            "vertices: {}{}; classic full-grid TP ({} points per parameter): {} = {:?}{}\n",
            model.vertices.len(),
            if paper { " (paper: 5)" } else { "" },
            classic.grid_points,
            classic.vertex_count,
            classic.vertices_per_mode,
            if paper { " (paper: 162)" } else { "" },
        );
        out += &format!(
            "reconstruction on the {} design samples: worst |ΔJ| {:.2} ({:.2} % of the largest entry), weights ≥ {:.3}, |Σw − 1| ≤ {:.1e}\n",
            s.design_runs,
            r.max_abs_error,
            100.0 * r.max_relative_error,
            r.min_weight,
            r.max_sum_error
        );
        out += &format!(
            "on {RANDOM_CHECK_POINTS} random points of Ω (seed 1):       worst |ΔJ| {:.2} ({:.2} %), weights ≥ {:.3} (negative: outside the polytope)\n",
            self.random.max_abs_error,
            100.0 * self.random.max_relative_error,
            self.random.min_weight
        );
        out += &format!(
            "classic TP reconstruction on its grid: worst |ΔJ| {:.2e} ({:.2e} %)\n",
            classic.reconstruction.max_abs_error,
            100.0 * classic.reconstruction.max_relative_error
        );
        out
    }

    outcome_fields!(meta);
}
