//! `servoscope tp vertices`: arguments → [`TpVerticesSettings`].

use super::{context, finish, Failure};
use crate::cli::args::OutputArgs;
use clap::{Args, Subcommand};
use servoscope::experiment::tp_vertices::{self, TpVerticesSettings};
use std::process::ExitCode;

#[derive(Subcommand, Debug)]
pub enum Tp {
    /// Wang et al.'s efficient TP transformation of (13) over the paper's Ω (or the Ω of a
    /// scene's qmm_mpc preset, with --scene): a uniform design
    /// U_M(M⁵) (good lattice points, its CD2), HOSVD on the first mode, the convex-hull step.
    /// Prints the singular values, the number of vertices, the worst reconstruction error of
    /// the sampled Jacobians (and on random points of Ω), and the classic full-grid TP's
    /// vertex count for comparison (paper: 5 vs 162).
    Vertices(TpVerticesArgs),
}

#[derive(Args, Debug, Clone)]
pub struct TpVerticesArgs {
    /// Use the Ω of this scene's qmm controller (path or bundled name) instead of the
    /// paper's (qmm_mpc_nominal collapses 1/z, kx, ky to the scene's belief).
    #[arg(long)]
    scene: Option<String>,
    /// With --scene: the qmm_mpc or qmm_mpc_nominal preset or kind to read Ω from.
    #[arg(long, default_value = "qmm_mpc", requires = "scene")]
    controller: String,
    /// Runs M of the uniform design U_M(M⁵).
    #[arg(long = "m", default_value_t = 200)]
    runs: u32,
    /// Number of vertices (default: keep the centred singular values above 5 % of the
    /// largest, i.e. 5 vertices on the paper's Ω).
    #[arg(long)]
    vertices: Option<usize>,
    /// Grid points per parameter of the classic full-grid TP.
    #[arg(long, default_value_t = 7)]
    classic_grid: usize,
    /// Writes the figures as one JSON object (not the results document).
    #[command(flatten)]
    output: OutputArgs,
}

/// Runs a `tp` subcommand.
pub fn run(t: &Tp) -> Result<ExitCode, Failure> {
    let Tp::Vertices(a) = t;
    a.output.check()?;
    let settings = TpVerticesSettings {
        scene: a.scene.clone(),
        controller: a.controller.clone(),
        design_runs: a.runs,
        vertices: a.vertices,
        classic_grid: a.classic_grid,
    };
    let mut outcome = tp_vertices::run(&context(a.output.quiet, None, None), &settings)?;
    finish(&mut outcome, &a.output)
}
