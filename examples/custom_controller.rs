//! Your own controller, written against servoscope's library: a Jacobian-transpose visual
//! servo, v = −λ L̂ᵀ e / ‖L̂ᵀ‖², with L̂ from the believed camera at the current pixels. It
//! implements the public [`Controller`] trait from what a built-in controller is told (a
//! [`Prior`]) and what it measures each step (an [`Observation`]), and runs on a bundled
//! scene beside the built-in `ibvs`, recorded to `custom_controller.rrd`. (With the default
//! gain 200 it ends at 0.73 px after 10 s, where `ibvs` settles within 0.5 px at 7.2 s: the
//! transpose law is slow along the directions where L̂ is weak. The first argument sets the
//! gain.)
//!
//! ```sh
//! cargo run --release --example custom_controller
//! rerun custom_controller.rrd
//! ```

use servoscope::control::{
    self, Command, ControlOutput, Controller, Observation, Prior, ResolvedController,
};
use servoscope::math::{DMat, DVec, Real, Twist};
use servoscope::record::{Recorder, SinkOptions};
use servoscope::sim::{self, RunSpec};
use servoscope::{report, scene};
use std::sync::atomic::AtomicBool;

/// v = −λ L̂ᵀ e / ‖L̂‖²_F on a free-flying camera (a camera twist each step).
struct JacobianTranspose {
    prior: Prior,
    gain: Real,
}

impl Controller for JacobianTranspose {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        // Only the visible features: rows of L̂ at the measured pixels, assumed depth.
        let visible: Vec<_> = obs
            .features_px
            .iter()
            .zip(&self.prior.desired_px)
            .filter_map(|(p, d)| p.map(|p| (p, *d)))
            .collect();
        if visible.is_empty() {
            let mut out = ControlOutput::command(Command::CameraTwist(Twist::zeros()));
            out.events.push("no feature visible: holding still".into());
            return out;
        }
        let mut l = DMat::zeros(2 * visible.len(), 6);
        let mut e = DVec::zeros(2 * visible.len());
        for (r, (s, d)) in visible.iter().enumerate() {
            let li = self
                .prior
                .intrinsics
                .interaction_matrix_point(s, self.prior.depth_m);
            l.fixed_view_mut::<2, 6>(2 * r, 0).copy_from(&li);
            e[2 * r] = s.x - d.x;
            e[2 * r + 1] = s.y - d.y;
        }
        let v = -(l.transpose() * &e) * (self.gain / l.norm_squared());
        let twist = Twist::from_column_slice(v.as_slice());
        let mut out = ControlOutput::command(Command::CameraTwist(twist));
        // What the recording shows under the run: the twist, the Jacobian used (plotted
        // against the truth), and any named scalar.
        out.camera_twist = Some(twist);
        out.scalars.push(("error_norm_px".into(), e.norm()));
        out
    }
}

fn main() -> anyhow::Result<()> {
    let scene = scene::load("free_camera_square")?;
    let spec = |controller: ResolvedController| RunSpec {
        controller,
        seed: scene.task.seed,
        duration_secs: scene.task.duration_secs,
    };
    // The built-in IBVS, by name, and ours, built here from the scene's prior.
    let builtin = spec(control::resolve("ibvs", &scene.controller_presets)?);
    let ours = spec(ResolvedController::custom("jacobian_transpose"));
    let runs: Vec<(RunSpec, Box<dyn Controller>)> = vec![
        (builtin.clone(), sim::build_controller(&scene, &builtin)?),
        (
            ours,
            Box::new(JacobianTranspose {
                prior: sim::prior_from_scene(&scene),
                gain: std::env::args().nth(1).map_or(Ok(200.0), |g| g.parse())?,
            }),
        ),
    ];
    let path = std::path::PathBuf::from("custom_controller.rrd");
    let recorder = Recorder::open(
        "servoscope",
        "custom controller",
        &SinkOptions {
            save: Some(path.clone()),
            ..SinkOptions::default()
        },
    )?;
    let stop = AtomicBool::new(false);
    let outcome = report::run_session(&scene, runs, Some(recorder), &stop, false);
    if let Some(e) = outcome.record_error {
        return Err(e.into());
    }
    let summaries: Vec<_> = outcome.traces.iter().map(report::summarize).collect();
    print!("{}", report::summary_table(&summaries));
    if let Some(recorder) = outcome.recorder {
        recorder.finish()?;
    }
    println!(
        "recording saved to {} (open it with `rerun {}`)",
        path.display(),
        path.display()
    );
    Ok(())
}
