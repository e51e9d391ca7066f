//! Wang et al.'s robust IBVS: quasi-min-max MPC on a TP model of the interaction matrix,
//! solved as LMIs (15)–(21) with clarabel's PSD cone every step.
//!
//! Kinds:
//! - `qmm_mpc`: the polytope is the efficient TP model (uniform design U_M(M⁵) + centred
//!   HOSVD + convex hull, [`crate::tp::model`]) of (13) over the uncertainty box Ω of
//!   (ū, v̄, 1/z, kx, ky) — by default derived from the belief ([`QmmSettings::omega`]);
//!   `wang_sim` sets the paper's.
//! - `qmm_mpc_nominal`: the same LMIs with the polytope of the *nominal* model (the paper's
//!   reference [14], "without considering the model uncertainties"): Ω keeps the ū, v̄
//!   ranges but collapses 1/z, kx and ky to the believed values.
//!
//! The formulation, per the paper's indices: each visible point i has its own error
//! e_i ∈ ℝ² and the model e_i(k+1) = e_i(k) + T J_si v_c(k) (14). The variables are the
//! current input v_c(k|k) (shared by all points), γ, Q = Qᵀ ∈ ℝ²ˣ² and Y ∈ ℝ⁶ˣ²: one
//! feedback F = Y Q⁻¹ for every point's error and one bound γ on every point's cost. LMIs:
//! - (16) per visible point, with the current Ĵ_i(k) (measured pixels, believed intrinsics
//!   and depth): 11×11;
//! - (17) per TP vertex J_r: 12×12;
//! - (18) |v_c,l(k|k)| ≤ v_l,max (linear), (19) [v_l,max², Y_l; Y_lᵀ, Q] ⪰ 0 per input l;
//! - (20) ‖e_i + T Ĵ_i v_c‖ ≤ e_max per point (3×3), (21) per vertex (4×4).
//!
//! The paper writes (20)–(21) without T; we use the model (14) as written, with T. A stacked
//! 8-dimensional error with one 8×8 Q is ill-posed here (with 6 inputs two directions of
//! e(k+1) = e + T J v cannot decay, so the infinite-horizon LMI has no solution — measured
//! before this was built: clarabel ends in `NumericalError` after ~3 s); per-point errors
//! keep each LMI small (the largest is 12×12). The problem is scaled to normalised image
//! coordinates: e and J are divided by the believed focal length f̂ = (k̂x + k̂y)/2.

use super::mpc::lmi::{LmiBlock, LmiProblem, LmiSettings, LmiSolution, MatrixVar, SymmetricVar};
use super::{
    joint_velocity_for_twist, Command, ControlError, ControlOutput, Controller, Observation, Prior,
    VisibleFeatures,
};
use crate::math::{DMat, DVec, Real, Twist};
use crate::settings::{keys, range};
use crate::telemetry::SolverStats;
use crate::tp::model::{efficient_tp, TpModel, TpSettings};
use crate::tp::{interaction_13, TransformationSpace};
use serde::Deserialize;

/// Largest 1/z of Ω, 1/m (a point 1 mm in front of the camera).
pub const MAX_INVERSE_DEPTH_PER_M: Real = 1e3;
/// Ω's ū and v̄ lie within this many image sizes of the principal point.
pub const OMEGA_IMAGE_SIZES: Real = 4.0;
/// Largest number of runs of the uniform design (its construction is O(M³)).
pub const MAX_DESIGN_RUNS: u32 = 1000;
/// Largest number of TP vertices (each adds two LMIs to every step's problem).
pub const MAX_VERTICES: usize = 64;

/// Settings of `qmm_mpc` and `qmm_mpc_nominal`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct QmmSettings {
    /// Range of ū = u − û0, px. Default: the image around the believed principal point,
    /// [−û0, width − û0]. (The paper's Ω, set by `wang_sim`: [−176, 176].)
    pub omega_u_px: Option<[Real; 2]>,
    /// Range of v̄ = v − v̂0, px. Default [−v̂0, height − v̂0]. (Paper: [−132, 132].)
    pub omega_v_px: Option<[Real; 2]>,
    /// Range of 1/z, 1/m. Default: within a factor 3 of the believed 1/ẑ. (Paper: [0.7, 20].)
    pub omega_inverse_depth_per_m: Option<[Real; 2]>,
    /// Range of kx, px. Default: the believed kx ± 20 %. (Paper: [350, 500].)
    pub omega_fx_px: Option<[Real; 2]>,
    /// Range of ky, px. Default: the believed ky ± 20 %. (Paper: [350, 500].)
    pub omega_fy_px: Option<[Real; 2]>,
    /// Runs M of the uniform design. Default 200.
    pub design_runs: u32,
    /// Number of TP vertices; default: keep the centred singular values above
    /// `relative_tolerance` (5 vertices on the paper's Ω).
    pub vertices: Option<usize>,
    /// Relative singular-value threshold of the TP model. Default 0.05.
    pub relative_tolerance: Real,
    /// Q_w = q·I on the normalised error. Default 1.
    pub error_weight: Real,
    /// R_w = r·I on the camera twist (m/s, rad/s). Default 0.001 (a noisier scene wants more:
    /// `wang_sim`, ±5 px, uses 0.01).
    pub input_weight: Real,
    /// v_l,max of the three translational inputs, m/s. Default 0.25.
    pub max_speed_m_s: Real,
    /// v_l,max of the three rotational inputs, rad/s. Default 0.5.
    pub max_rate_rad_s: Real,
    /// e_max of (20)–(21), px. Default: the image diagonal (any visible point is within it of
    /// its desired pixel, so the bound never forbids a visible configuration).
    pub max_error_px: Option<Real>,
    /// Interior-point tolerance of the LMI solve. Default 1e-7.
    pub lmi_tolerance: Real,
    /// Interior-point iteration limit. Default 100.
    pub lmi_max_iterations: u32,
    /// Cap on every joint speed (arms), rad/s. Default: the robot's limits.
    pub max_joint_speed_rad_s: Option<Real>,
}

keys::deserialize_naming_keys!(QmmSettings);

impl Default for QmmSettings {
    fn default() -> Self {
        Self {
            omega_u_px: None,
            omega_v_px: None,
            omega_inverse_depth_per_m: None,
            omega_fx_px: None,
            omega_fy_px: None,
            design_runs: 200,
            vertices: None,
            relative_tolerance: 0.05,
            error_weight: 1.0,
            input_weight: 0.001,
            max_speed_m_s: 0.25,
            max_rate_rad_s: 0.5,
            max_error_px: None,
            lmi_tolerance: 1e-7,
            lmi_max_iterations: 100,
            max_joint_speed_rad_s: None,
        }
    }
}

impl QmmSettings {
    /// Checks the settings on their own: every Ω range finite, ordered and within absolute
    /// bounds (|ū|, |v̄| ≤ 4 × the largest image side, 1/z in (0, 1e3] 1/m, kx, ky in
    /// [1, 1e6] px), the design and solver sizes bounded, weights and speed caps positive
    /// and finite. [`QmmMpc::new`] also checks ū, v̄ against the scene's image
    /// ([`QmmSettings::validate_for_image`]).
    pub fn validate(&self) -> Result<(), String> {
        let pixel = 4.0 * Real::from(range::MAX_IMAGE_PX);
        for (name, given, lo, hi) in [
            ("omega_u_px", self.omega_u_px, -pixel, pixel),
            ("omega_v_px", self.omega_v_px, -pixel, pixel),
            (
                "omega_inverse_depth_per_m",
                self.omega_inverse_depth_per_m,
                0.0,
                MAX_INVERSE_DEPTH_PER_M,
            ),
            (
                "omega_fx_px",
                self.omega_fx_px,
                range::MIN_FOCAL_PX,
                range::MAX_FOCAL_PX,
            ),
            (
                "omega_fy_px",
                self.omega_fy_px,
                range::MIN_FOCAL_PX,
                range::MAX_FOCAL_PX,
            ),
        ] {
            let Some(r) = given else { continue };
            range::interval(name, r, lo, hi)?;
        }
        if let Some([lo, _]) = self.omega_inverse_depth_per_m {
            if lo <= 0.0 {
                return Err(format!(
                    "`omega_inverse_depth_per_m` = [{}, ..]: 1/z must be > 0 (points in front of the camera)",
                    range::num(lo)
                ));
            }
        }
        range::count("design_runs", self.design_runs, 7, MAX_DESIGN_RUNS)?;
        if let Some(r) = self.vertices {
            range::count("vertices", r, 1, MAX_VERTICES)?;
        }
        if !(self.relative_tolerance > 0.0 && self.relative_tolerance < 1.0) {
            return Err(format!(
                "`relative_tolerance` = {}: must be in (0, 1)",
                range::num(self.relative_tolerance)
            ));
        }
        range::positive("error_weight", self.error_weight, range::MAX_WEIGHT)?;
        range::positive("input_weight", self.input_weight, range::MAX_WEIGHT)?;
        range::positive("max_speed_m_s", self.max_speed_m_s, range::MAX_SPEED)?;
        range::positive("max_rate_rad_s", self.max_rate_rad_s, range::MAX_SPEED)?;
        if let Some(e) = self.max_error_px {
            range::positive("max_error_px", e, 1e6)?;
        }
        range::within(
            "lmi_tolerance",
            self.lmi_tolerance,
            range::MIN_TOLERANCE,
            range::MAX_TOLERANCE,
        )?;
        range::count(
            "lmi_max_iterations",
            self.lmi_max_iterations,
            1,
            range::MAX_SOLVER_ITERATIONS,
        )?;
        if let Some(c) = self.max_joint_speed_rad_s {
            range::positive("max_joint_speed_rad_s", c, range::MAX_SPEED)?;
        }
        Ok(())
    }

    /// ū and v̄ of Ω within 4 image sizes of the principal point
    /// (a TP model over a far larger box models pixels no camera of this size measures).
    pub fn validate_for_image(&self, image_size_px: (u32, u32)) -> Result<(), String> {
        let (w, h) = image_size_px;
        for (name, given, size) in [
            ("omega_u_px", self.omega_u_px, w),
            ("omega_v_px", self.omega_v_px, h),
        ] {
            let Some(r) = given else { continue };
            let bound = OMEGA_IMAGE_SIZES * Real::from(size);
            range::interval(name, r, -bound, bound)
                .map_err(|e| format!("{e} ({OMEGA_IMAGE_SIZES} × the image size {size} px)"))?;
        }
        Ok(())
    }

    /// Ω with the defaults filled in from the prior (order ū, v̄, 1/z, kx, ky); `nominal`
    /// collapses 1/z, kx and ky to the believed values.
    pub fn omega(&self, prior: &Prior, nominal: bool) -> TransformationSpace {
        let k = &prior.intrinsics;
        let (w, h) = prior.image_size_px;
        let rho = 1.0 / prior.depth_m;
        let u = self.omega_u_px.unwrap_or([-k.cx_px, w as Real - k.cx_px]);
        let v = self.omega_v_px.unwrap_or([-k.cy_px, h as Real - k.cy_px]);
        if nominal {
            return TransformationSpace {
                ranges: [u, v, [rho, rho], [k.fx_px, k.fx_px], [k.fy_px, k.fy_px]],
            };
        }
        TransformationSpace {
            ranges: [
                u,
                v,
                self.omega_inverse_depth_per_m
                    .unwrap_or([rho / 3.0, 3.0 * rho]),
                self.omega_fx_px.unwrap_or([0.8 * k.fx_px, 1.2 * k.fx_px]),
                self.omega_fy_px.unwrap_or([0.8 * k.fy_px, 1.2 * k.fy_px]),
            ],
        }
    }

    /// v_l,max for the six inputs [v; ω].
    pub fn input_bounds(&self) -> [Real; 6] {
        let (v, w) = (self.max_speed_m_s, self.max_rate_rad_s);
        [v, v, v, w, w, w]
    }
}

/// The variables of the LMI problem.
struct Vars {
    /// v_c(k|k): 0..6.
    gamma: usize,
    q: SymmetricVar,
    y: MatrixVar,
    count: usize,
}

impl Vars {
    fn new() -> Self {
        let q = SymmetricVar { first: 7, size: 2 };
        let y = MatrixVar {
            first: 7 + SymmetricVar::len(2),
            rows: 6,
            cols: 2,
        };
        Self {
            gamma: 6,
            q,
            y,
            count: y.first + 12,
        }
    }
}

/// The quasi-min-max MPC controllers.
pub struct QmmMpc {
    settings: QmmSettings,
    prior: Prior,
    /// The TP model (vertices in px units).
    model: TpModel,
    /// Vertices divided by f̂, 2×6 each.
    vertices: Vec<DMat>,
    /// Believed focal length f̂, px (the normalisation).
    focal_px: Real,
    /// e_max / f̂.
    max_error: Real,
}

fn add_q(block: &mut LmiBlock, r0: usize, c0: usize, q: &SymmetricVar, scale: Real) {
    // A Q-sized sub-block: on the diagonal of the LMI only its upper triangle is added.
    for a in 0..2 {
        for b in 0..2 {
            if r0 == c0 && a > b {
                continue;
            }
            block.add_term(r0 + a, c0 + b, q.var(a, b), scale);
        }
    }
}

/// The one-step prediction e + T Ĵ v (2×1) at rows r0.., column 0.
fn add_prediction(block: &mut LmiBlock, r0: usize, e: &DVec, j: &DMat, t: Real) {
    for a in 0..2 {
        block.add_constant(r0 + a, 0, e[a]);
        for l in 0..6 {
            block.add_term(r0 + a, 0, l, t * j[(a, l)]);
        }
    }
}

/// The closed loop on a vertex, Q + T J_r Y (2×2), at rows r0.., columns 0..2.
fn add_closed_loop(block: &mut LmiBlock, r0: usize, jr: &DMat, t: Real, vars: &Vars) {
    add_q(block, r0, 0, &vars.q, 1.0);
    for a in 0..2 {
        for c in 0..2 {
            for l in 0..6 {
                block.add_term(r0 + a, c, vars.y.var(l, c), t * jr[(a, l)]);
            }
        }
    }
}

fn add_scaled_identity(block: &mut LmiBlock, r0: usize, n: usize, var: usize) {
    for a in 0..n {
        block.add_term(r0 + a, r0 + a, var, 1.0);
    }
}

impl QmmMpc {
    /// Builds it; `nominal` collapses 1/z, kx, ky of Ω to the believed values.
    pub fn new(
        name: &str,
        settings: QmmSettings,
        nominal: bool,
        prior: Prior,
    ) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        settings
            .validate_for_image(prior.image_size_px)
            .map_err(invalid)?;
        let omega = settings.omega(&prior, nominal);
        let k = &prior.intrinsics;
        let model = efficient_tp(
            &omega,
            &TpSettings {
                design_runs: settings.design_runs,
                vertices: settings.vertices,
                relative_tolerance: settings.relative_tolerance,
            },
        )
        .map_err(invalid)?;
        let focal_px = 0.5 * (k.fx_px + k.fy_px);
        let vertices = model
            .vertices
            .iter()
            .map(|v| DMat::from_row_slice(2, 6, v) / focal_px)
            .collect();
        let (w, h) = prior.image_size_px;
        let diagonal = ((w as Real).powi(2) + (h as Real).powi(2)).sqrt();
        let max_error = settings.max_error_px.unwrap_or(diagonal) / focal_px;
        Ok(Self {
            settings,
            prior,
            model,
            vertices,
            focal_px,
            max_error,
        })
    }

    /// The TP model in use.
    pub fn model(&self) -> &TpModel {
        &self.model
    }

    /// Ĵ_i(k) / f̂ at a measured pixel (believed intrinsics and depth).
    fn current_jacobian(&self, px: &crate::math::Vec2) -> DMat {
        let k = &self.prior.intrinsics;
        let p = [
            px.x - k.cx_px,
            px.y - k.cy_px,
            1.0 / self.prior.depth_m,
            k.fx_px,
            k.fy_px,
        ];
        DMat::from_row_slice(2, 6, &interaction_13(&p)) / self.focal_px
    }

    /// LMIs (15)–(21) for the visible points' normalised errors and current Jacobians.
    fn problem(
        &self,
        errors: &[DVec],
        jacobians: &[DMat],
        vertices: &[DMat],
        output_bound: bool,
    ) -> LmiProblem {
        let s = &self.settings;
        let t = self.prior.dt_secs;
        let vars = Vars::new();
        let (qw, rw) = (s.error_weight.sqrt(), s.input_weight.sqrt());
        let mut p = LmiProblem::new(vars.count);
        p.set_cost(vars.gamma, 1.0);
        // (16) per point: [1, *, *, *; e + TĴv, Q, *, *; Q_w^½ e, 0, γI, *; R_w^½ v, 0, 0, γI].
        for (e, j) in errors.iter().zip(jacobians) {
            let mut b = LmiBlock::new(11);
            b.add_constant(0, 0, 1.0);
            add_prediction(&mut b, 1, e, j, t);
            for a in 0..2 {
                b.add_constant(3 + a, 0, qw * e[a]);
            }
            add_q(&mut b, 1, 1, &vars.q, 1.0);
            add_scaled_identity(&mut b, 3, 2, vars.gamma);
            for l in 0..6 {
                b.add_term(5 + l, 0, l, rw);
            }
            add_scaled_identity(&mut b, 5, 6, vars.gamma);
            p.add_psd(b);
        }
        // (17) per vertex: [Q, *, *, *; Q + T J_r Y, Q, *, *; Q_w^½ Q, 0, γI, *; R_w^½ Y, 0, 0, γI].
        for jr in vertices {
            let mut b = LmiBlock::new(12);
            add_q(&mut b, 0, 0, &vars.q, 1.0);
            add_closed_loop(&mut b, 2, jr, t, &vars);
            add_q(&mut b, 2, 2, &vars.q, 1.0);
            add_q(&mut b, 4, 0, &vars.q, qw);
            add_scaled_identity(&mut b, 4, 2, vars.gamma);
            for l in 0..6 {
                for c in 0..2 {
                    b.add_term(6 + l, c, vars.y.var(l, c), rw);
                }
            }
            add_scaled_identity(&mut b, 6, 6, vars.gamma);
            p.add_psd(b);
        }
        // (18) |v_l| ≤ v_l,max and (19) [v_l,max², Y_l; Y_lᵀ, Q] ⪰ 0.
        for (l, vmax) in s.input_bounds().into_iter().enumerate() {
            p.add_nonnegative(vmax, vec![(l, -1.0)]);
            p.add_nonnegative(vmax, vec![(l, 1.0)]);
            let mut b = LmiBlock::new(3);
            b.add_constant(0, 0, vmax * vmax);
            for c in 0..2 {
                b.add_term(1 + c, 0, vars.y.var(l, c), 1.0);
            }
            add_q(&mut b, 1, 1, &vars.q, 1.0);
            p.add_psd(b);
        }
        if output_bound {
            let emax = self.max_error;
            // (20) per point: [e_max, *; e + TĴv, e_max I] ⪰ 0.
            for (e, j) in errors.iter().zip(jacobians) {
                let mut b = LmiBlock::new(3);
                for d in 0..3 {
                    b.add_constant(d, d, emax);
                }
                add_prediction(&mut b, 1, e, j, t);
                p.add_psd(b);
            }
            // (21) per vertex: [Q, *; Q + T J_r Y, e_max² I] ⪰ 0.
            for jr in vertices {
                let mut b = LmiBlock::new(4);
                add_q(&mut b, 0, 0, &vars.q, 1.0);
                add_closed_loop(&mut b, 2, jr, t, &vars);
                for a in 0..2 {
                    b.add_constant(2 + a, 2 + a, emax * emax);
                }
                p.add_psd(b);
            }
        }
        p
    }

    fn hold(&self, out_events: Vec<String>) -> ControlOutput {
        let n = self.prior.kinematics.dof();
        let mut out = ControlOutput::command(if self.prior.kinematics.is_free_camera() {
            Command::CameraTwist(Twist::zeros())
        } else {
            Command::JointVelocity(DVec::zeros(n))
        });
        out.camera_twist = Some(Twist::zeros());
        out.events = out_events;
        out
    }
}

impl Controller for QmmMpc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let visible = VisibleFeatures::of(&self.prior, obs);
        if visible.is_empty() {
            return self.hold(vec!["no feature visible: holding still".into()]);
        }
        let errors: Vec<DVec> = (0..visible.indices.len())
            .map(|k| {
                DVec::from_fn(2, |a, _| {
                    (visible.measured_px[2 * k + a] - visible.desired_px[2 * k + a]) / self.focal_px
                })
            })
            .collect();
        let jacobians: Vec<DMat> = visible
            .indices
            .iter()
            .map(|&i| self.current_jacobian(&obs.features_px[i].expect("visible")))
            .collect();
        let mut events = Vec::new();
        let (solution, stats, degraded) = self.solve_lmis(&errors, &jacobians, &mut events);
        if !solution.status.usable() || solution.x[..6].iter().any(|v| !v.is_finite()) {
            events.push(format!("LMI {}: holding still", solution.status.name()));
            let mut out = self.hold(events);
            out.solver = Some(stats);
            return out;
        }
        let mut out = self.output(obs, &visible, &jacobians, &solution, stats, degraded);
        if obs.step == 0 {
            events.push(self.model_event());
        }
        out.events = events;
        out
    }
}

impl QmmMpc {
    /// Solves the LMIs, degrading when they fail (an event says so each time): without the
    /// output bound (20)–(21), then on the current Jacobians as the only vertices. Returns
    /// the last solution, the statistics over all solves, and how far it degraded (0 the
    /// full LMIs, 1 without the output bound, 2 on the current Jacobians only).
    fn solve_lmis(
        &self,
        errors: &[DVec],
        jacobians: &[DMat],
        events: &mut Vec<String>,
    ) -> (LmiSolution, SolverStats, Real) {
        let lmi = LmiSettings {
            max_iterations: self.settings.lmi_max_iterations,
            tolerance: self.settings.lmi_tolerance,
        };
        let mut solution = self
            .problem(errors, jacobians, &self.vertices, true)
            .solve(&lmi);
        let mut time_us = solution.solve_time_secs * 1e6;
        let mut iterations = solution.iterations;
        let mut degraded = 0.0;
        if !solution.status.usable() {
            events.push(format!(
                "LMI with the output bound (20)-(21): {}; solved again without it",
                solution.status.name()
            ));
            solution = self
                .problem(errors, jacobians, &self.vertices, false)
                .solve(&lmi);
            time_us += solution.solve_time_secs * 1e6;
            iterations += solution.iterations;
            degraded = 1.0;
        }
        if !solution.status.usable() {
            // The polytope admits no common feedback (or clarabel cannot show one): this
            // step uses the current Jacobians as the only vertices (the nominal model).
            events.push(format!(
                "robust LMI over the {} TP vertices: {}; this step uses the current Jacobians as vertices",
                self.vertices.len(),
                solution.status.name()
            ));
            solution = self
                .problem(errors, jacobians, jacobians, false)
                .solve(&lmi);
            time_us += solution.solve_time_secs * 1e6;
            iterations += solution.iterations;
            degraded = 2.0;
        }
        let stats = SolverStats {
            status: solution.status.name().into(),
            iterations,
            time_us,
            active_constraints: 0,
        };
        (solution, stats, degraded)
    }

    /// The command of a usable solution (its twist within the input bounds, realised by
    /// the joints on arms) with the Jacobians used, the LMI's scalars and `stats`.
    fn output(
        &self,
        obs: &Observation,
        visible: &VisibleFeatures,
        jacobians: &[DMat],
        solution: &LmiSolution,
        stats: SolverStats,
        degraded: Real,
    ) -> ControlOutput {
        let bounds = self.settings.input_bounds();
        let mut twist = Twist::from_fn(|l, _| solution.x[l].clamp(-bounds[l], bounds[l]));
        let active = (0..6)
            .filter(|&l| (twist[l].abs() - bounds[l]).abs() <= 1e-6 * bounds[l])
            .count() as u32;
        let vars = Vars::new();
        let q = vars.q.value(&solution.x);
        let y = vars.y.value(&solution.x);
        let gamma = solution.x[vars.gamma];
        let command = if self.prior.kinematics.is_free_camera() {
            Command::CameraTwist(twist)
        } else {
            let (qd, realised) = joint_velocity_for_twist(
                &self.prior,
                obs.q,
                &twist,
                self.settings.max_joint_speed_rad_s,
            );
            twist = realised;
            Command::JointVelocity(qd)
        };
        let mut out = ControlOutput::command(command);
        out.camera_twist = Some(twist);
        let mut jac = DMat::zeros(2 * self.prior.desired_px.len(), 6);
        for (k, &i) in visible.indices.iter().enumerate() {
            jac.view_mut((2 * i, 0), (2, 6))
                .copy_from(&(&jacobians[k] * self.focal_px));
        }
        out.jacobian_used = Some(jac);
        let e_px = &visible.measured_px - &visible.desired_px;
        out.scalars
            .push(("error_sq_px2".into(), e_px.norm_squared()));
        out.scalars.push(("lmi_gamma".into(), gamma));
        out.scalars
            .push(("tp_vertices".into(), self.vertices.len() as Real));
        // 0 the full LMIs, 1 without the output bound, 2 on the current Jacobians only.
        out.scalars.push(("lmi_degraded".into(), degraded));
        if let Some(qi) = q.clone().try_inverse() {
            out.scalars.push(("feedback_norm".into(), (&y * qi).norm()));
        }
        out.scalars
            .push(("lyapunov_q_min_eig".into(), q.symmetric_eigenvalues().min()));
        out.solver = Some(SolverStats {
            active_constraints: active,
            ..stats
        });
        out
    }

    /// The first step's event describing the TP model.
    fn model_event(&self) -> String {
        let r = self.model.reconstruction;
        format!(
            "TP model: {} vertices over Ω = {:?} (ū, v̄, 1/z, kx, ky), worst reconstruction error {:.2} % of the largest entry on the {} design samples",
            self.vertices.len(),
            self.model.omega.ranges,
            100.0 * r.max_relative_error,
            self.settings.design_runs
        )
    }
}

impl std::fmt::Debug for QmmMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QmmMpc")
            .field("vertices", &self.vertices.len())
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A robust LMI that clarabel cannot solve (here: a vertex with a non-finite entry, as a
    /// broken TP model would give; without the output bound the LMIs are always feasible,
    /// Y = 0, so only a solver failure reaches this path) falls back to the current
    /// Jacobians as the only vertices, says so, and still commands a finite motion.
    #[test]
    fn an_unsolvable_robust_lmi_falls_back_to_the_current_jacobians() {
        let scene = crate::scene::load("he2022_task1").unwrap();
        let prior = crate::sim::prior_from_scene(&scene);
        let mut c = QmmMpc::new("qmm", QmmSettings::default(), false, prior.clone()).unwrap();
        let offset = crate::math::Vec2::new(40.0, -30.0);
        let pixels: Vec<Option<crate::math::Vec2>> =
            prior.desired_px.iter().map(|d| Some(d + offset)).collect();
        let mut broken = c.vertices[0].clone();
        broken[(0, 0)] = Real::NAN;
        c.vertices.push(broken);
        let q = scene.task.q_init.clone();
        let qd = DVec::zeros(q.len());
        let out = c.step(&Observation {
            step: 1,
            time_secs: prior.dt_secs,
            features_px: &pixels,
            q: &q,
            qd: &qd,
            true_jacobian: None,
        });
        assert!(
            out.events
                .iter()
                .any(|e| e.contains("this step uses the current Jacobians as vertices")),
            "{:?}",
            out.events
        );
        let degraded = out.scalars.iter().find(|(n, _)| n == "lmi_degraded");
        assert_eq!(degraded.map(|(_, v)| *v), Some(2.0));
        let Command::JointVelocity(qd) = &out.command else {
            panic!("no joint velocity: {:?}", out.command);
        };
        assert!(qd.norm() > 0.0 && qd.iter().all(|v| v.is_finite()));
    }
}
