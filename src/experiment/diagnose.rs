//! `servoscope diagnose`: why a run fails, found by experiment. The controller runs as given
//! and, beside it with the same seed and noise (common random numbers), once per
//! [`Substitution`]: one belief replaced by the truth (the image Jacobian, the assumed depth,
//! the camera calibration), or one source of trouble removed (the pixel noise, the detector,
//! the actuator limits). The variants that turn the failure into convergence name its cause
//! ([`Verdict`]); when no single one does, the pairs of the three that helped most are tried.
//! Each variant is an ordinary run with the oracle in its name (`<controller>+true_jacobian`);
//! nothing else changes ([docs/diagnose.md](../../docs/diagnose.md)).

use super::{check_duration, Context, ExperimentError, Meta, Outcome};
use crate::camera::PixelNoise;
use crate::control::{self, ControllerKind, ResolvedController};
use crate::math::Real;
use crate::report::{self, Column, Results, RunSummary};
use crate::robot::JointLimits;
use crate::scene::Scene;
use crate::sim::{self, RunSpec};
use crate::vision::CameraModel;
use serde::Serialize;

/// The command's name.
pub const NAME: &str = "diagnose";

/// When no single substitution fixes a failing run, the pairs of at most this many of them
/// (those with the smallest final errors) are tried.
pub const PAIR_CANDIDATES: usize = 3;

/// A variant "helped" when it cuts the final error by at least this share without
/// converging.
pub const HELPED_CUT: Real = 0.5;

/// When no variant fixes the run and every one ends within this share of the as-given final
/// error, the verdict says the goal looks out of reach (the task, not a belief).
pub const SAME_END: Real = 0.01;

/// The unlimited variants raise the actuator limits by this factor (finite, so that the
/// MPCs' quadratic programs keep a bounded box).
pub const LIMIT_FACTOR: Real = 1000.0;

/// One belief replaced by the truth, or one source of trouble removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Substitution {
    /// The image Jacobian the controller uses is the true one, handed in with each
    /// observation; its estimator still runs (recorded as `controller/estimate_error_fro`).
    TrueJacobian,
    /// The assumed depth is the features' true mean depth at the start.
    TrueDepth,
    /// The believed intrinsics and camera mount are the true ones (those of the start).
    TrueCamera,
    /// Noise-free pixels (`camera.noise = none`).
    NoNoise,
    /// The rendered camera's detections replaced by the true projections (the points
    /// camera, with the same pixel noise).
    IdealDetector,
    /// The torque limits raised [`LIMIT_FACTOR`]-fold, for the plant and the controller.
    UnlimitedTorque,
    /// The joint-speed limits raised [`LIMIT_FACTOR`]-fold, for the plant and the controller.
    UnlimitedVelocity,
    /// The controller's model of the arm's dynamics replaced by the true one. No controller
    /// has one that can be swapped ([`Substitution::apply`] says why for each).
    TrueDynamics,
}

impl Substitution {
    /// Every substitution, in the order the variants run.
    pub const ALL: [Substitution; 8] = [
        Self::TrueJacobian,
        Self::TrueDepth,
        Self::TrueCamera,
        Self::NoNoise,
        Self::IdealDetector,
        Self::UnlimitedTorque,
        Self::UnlimitedVelocity,
        Self::TrueDynamics,
    ];

    /// Its name (the suffix of the variant's run name).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::TrueJacobian => "true_jacobian",
            Self::TrueDepth => "true_depth",
            Self::TrueCamera => "true_camera",
            Self::NoNoise => "no_noise",
            Self::IdealDetector => "ideal_detector",
            Self::UnlimitedTorque => "unlimited_torque",
            Self::UnlimitedVelocity => "unlimited_velocity",
            Self::TrueDynamics => "true_dynamics",
        }
    }

    /// Its name in a sentence.
    pub fn phrase(self) -> &'static str {
        match self {
            Self::TrueJacobian => "the true Jacobian",
            Self::TrueDepth => "the true depth",
            Self::TrueCamera => "the true camera",
            Self::NoNoise => "noise-free pixels",
            Self::IdealDetector => "an ideal detector",
            Self::UnlimitedTorque => "unlimited torques",
            Self::UnlimitedVelocity => "unlimited joint speeds",
            Self::TrueDynamics => "the true dynamics",
        }
    }

    /// What is at fault when it fixes the run (a noun phrase: [`Substitution::plural`]
    /// says whether it takes "are").
    pub fn blame(self) -> &'static str {
        match self {
            Self::TrueJacobian => "the image-Jacobian estimate",
            Self::TrueDepth => "the assumed depth",
            Self::TrueCamera => "the camera calibration (intrinsics and mount)",
            Self::NoNoise => "the pixel noise",
            Self::IdealDetector => "the detector",
            Self::UnlimitedTorque => "the torque limits",
            Self::UnlimitedVelocity => "the joint-speed limits",
            Self::TrueDynamics => "the dynamics model",
        }
    }

    /// The variant of `(scene, controller)` with this substitution: the scene (plant and
    /// belief) and the controller, renamed `<name>+<substitution>`. `Err` says why it does not
    /// apply.
    pub fn apply(
        self,
        scene: &Scene,
        controller: &ResolvedController,
    ) -> Result<(Scene, ResolvedController), String> {
        let kind = controller.kind;
        if matches!(kind, ControllerKind::None) {
            return Err("`none` commands nothing".into());
        }
        let oracle = kind == ControllerKind::NmpcTrueModel;
        let mut scene = scene.clone();
        let mut controller = controller.clone();
        match self {
            Self::TrueJacobian => {
                if !controller.info().takes_true_jacobian {
                    return Err(match kind {
                        ControllerKind::QmmMpc | ControllerKind::QmmMpcNominal => {
                            "it predicts the image with its TP model of the interaction matrix; it has no separate Jacobian to replace".into()
                        }
                        ControllerKind::NmpcTrueModel => {
                            "an oracle baseline: it predicts with the true camera and target already".into()
                        }
                        ControllerKind::External => {
                            "an external controller computes its Jacobian in its own process".into()
                        }
                        _ => format!("kind `{kind}` uses no image Jacobian that can be replaced"),
                    });
                }
                return controller
                    .with_true_jacobian()
                    .map(|c| (scene, c))
                    .map_err(|e| e.to_string());
            }
            Self::TrueDepth => {
                if oracle {
                    return Err("an oracle baseline: it knows the true depths already".into());
                }
                let depth_m = true_mean_depth_m(&scene)?;
                if (scene.belief.depth_m - depth_m).abs() <= 1e-9 * depth_m {
                    return Err(format!(
                        "the assumed depth is the true one already ({depth_m:.4} m)"
                    ));
                }
                scene.belief.depth_m = depth_m;
            }
            Self::TrueCamera => {
                if oracle {
                    return Err("an oracle baseline: it knows the true camera already".into());
                }
                if scene.belief.intrinsics == scene.camera.intrinsics
                    && scene.belief.ee_from_camera == scene.camera.ee_from_camera
                {
                    return Err("the belief is the true camera already".into());
                }
                scene.belief.intrinsics = scene.camera.intrinsics;
                scene.belief.ee_from_camera = scene.camera.ee_from_camera;
            }
            Self::NoNoise => {
                if scene.camera.noise == PixelNoise::None {
                    return Err("the pixels are noise-free already".into());
                }
                scene.camera.noise = PixelNoise::None;
            }
            Self::IdealDetector => {
                if scene.camera.model == CameraModel::Points {
                    return Err("the points camera has no detector".into());
                }
                scene.camera.model = CameraModel::Points;
            }
            Self::UnlimitedTorque => {
                if scene.robot.dynamics().is_none() {
                    return Err("the arm is kinematic: it takes no torques".into());
                }
                let mut limits = scene.robot.limits().clone();
                if limits.tau_max_nm.iter().all(|t| t.is_infinite()) {
                    return Err("the arm has no torque limits".into());
                }
                limits.tau_max_nm *= LIMIT_FACTOR;
                scene.robot = scene.robot.with_limits(limits);
            }
            Self::UnlimitedVelocity => {
                let mut limits: JointLimits = scene.robot.limits().clone();
                if limits.qd_max_rad_s.iter().all(|t| t.is_infinite()) {
                    return Err("the joints have no speed limits".into());
                }
                limits.qd_max_rad_s *= LIMIT_FACTOR;
                scene.robot = scene.robot.with_limits(limits);
            }
            Self::TrueDynamics => return Err(no_true_dynamics(&scene, kind)),
        }
        controller.name = format!("{}+{}", controller.name, self.as_str());
        Ok((scene, controller))
    }
}

impl Substitution {
    /// Whether [`Substitution::blame`] is plural.
    pub fn plural(self) -> bool {
        matches!(self, Self::UnlimitedTorque | Self::UnlimitedVelocity)
    }

    /// The substitution named `name`, if any.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == name)
    }
}

/// "the true Jacobian (the image-Jacobian estimate is at fault)"; for a pair, "… and …
/// together (… and … are at fault together)".
fn fix_clause(subs: &[Substitution]) -> String {
    match subs {
        [one] => format!(
            "{} ({} {} at fault)",
            one.phrase(),
            one.blame(),
            if one.plural() { "are" } else { "is" }
        ),
        _ => format!(
            "{} together ({} are at fault together)",
            phrase(subs),
            subs.iter()
                .map(|s| s.blame())
                .collect::<Vec<_>>()
                .join(" and ")
        ),
    }
}

/// What two fixes found together mean: the true Jacobian fixes the run under the noise (or
/// the detector), and so does removing the noise (or the detector) with the estimator kept.
fn interpretation(fixes: &[Vec<Substitution>]) -> Option<&'static str> {
    let has = |s: Substitution| fixes.iter().any(|f| f.as_slice() == [s]);
    if has(Substitution::TrueJacobian) && has(Substitution::NoNoise) {
        Some("the image-Jacobian estimator does not survive the pixel noise")
    } else if has(Substitution::TrueJacobian) && has(Substitution::IdealDetector) {
        Some("the image-Jacobian estimator does not survive the detector's errors")
    } else {
        None
    }
}

/// `a`, `a and b`, `a, b and c` (or `or` for `and`).
fn join(items: &[String], and: &str) -> String {
    match items {
        [] => String::new(),
        [one] => one.clone(),
        [init @ .., last] => format!("{} {and} {last}", init.join(", ")),
    }
}

impl std::fmt::Display for Substitution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why `true_dynamics` does not apply to `kind`.
fn no_true_dynamics(scene: &Scene, kind: ControllerKind) -> String {
    use ControllerKind as K;
    let velocity = if scene.robot.dynamics().is_some() {
        "it commands joint velocities, which the arm's servo tracks with the true model already"
    } else {
        "the arm is kinematic: it has no dynamics"
    };
    match kind {
        K::ArkfKmpc | K::ArkfKmpcOf | K::KfKmpc => {
            "it predicts with a Koopman model identified from data (A, B and observables), which the true dynamics have no form of; `nmpc_true_model` is the oracle baseline that predicts with them (run it with `compare`)".into()
        }
        K::KinMpcPid => "its PID inner loop uses no model".into(),
        K::KinMpcNmpc | K::NmpcTrueModel => {
            "an oracle baseline: it predicts with the true dynamics already".into()
        }
        K::QmmMpc | K::QmmMpcNominal => {
            "it predicts with its TP model of the image dynamics, which the true dynamics have no form of".into()
        }
        K::External | K::Custom => "its model lives in its own code".into(),
        K::Ibvs | K::KinMpc | K::Vsc | K::VscIm | K::VscQn | K::VscDij | K::None => {
            velocity.into()
        }
    }
}

/// The mean depth of the target points in the true camera at the start, metres; `Err` when
/// one is behind the camera.
fn true_mean_depth_m(scene: &Scene) -> Result<Real, String> {
    let camera_from_world =
        (scene.robot.fk(&scene.task.q_init) * scene.camera.ee_from_camera).inverse();
    let depths: Vec<Real> = scene
        .target_points_world
        .iter()
        .map(|p| (camera_from_world * p).z)
        .collect();
    if depths.iter().any(|&z| z <= 0.0) || depths.is_empty() {
        return Err("a target point is behind the camera at the start".into());
    }
    Ok(depths.iter().sum::<Real>() / depths.len() as Real)
}

/// A variant's run `(scene, controller)` with `subs` applied in turn; `Err` names the first
/// that does not apply and why.
pub fn variant(
    scene: &Scene,
    controller: &ResolvedController,
    subs: &[Substitution],
) -> Result<(Scene, ResolvedController), (Substitution, String)> {
    let mut v = (scene.clone(), controller.clone());
    for &s in subs {
        v = s.apply(&v.0, &v.1).map_err(|why| (s, why))?;
    }
    Ok(v)
}

/// Settings of a diagnosis.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnoseSettings {
    /// The controller or preset to diagnose. No default: it is the question.
    pub controller: String,
    /// Seed of the first diagnosed run. Default: the scene's `task.seed`.
    pub seed: Option<u64>,
    /// Seeds diagnosed: `seed`, `seed + 1`, …. Default 1.
    pub seeds: usize,
    /// Simulated seconds. Default: the scene's `task.duration_secs`.
    pub duration_secs: Option<Real>,
    /// Worker threads. Default: every core.
    pub threads: Option<usize>,
}

impl DiagnoseSettings {
    /// The defaults for `controller`.
    pub fn new(controller: &str) -> Self {
        Self {
            controller: controller.to_string(),
            seed: None,
            seeds: 1,
            duration_secs: None,
            threads: None,
        }
    }
}

/// One variant's outcome on one seed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VariantResult {
    /// Run name: the controller's, then `+<substitution>` for each.
    pub name: String,
    /// What it substitutes (empty: the run as given).
    pub substitutions: Vec<Substitution>,
    /// Final ‖e‖ within the scene's tolerance.
    pub converged: bool,
    /// Final ‖e‖ of the true projections, px.
    pub final_error_px: Real,
    /// Time from which ‖e‖ stays within tolerance, s (`null`: never).
    pub settle_time_secs: Option<Real>,
    /// RMS ‖L − L_true‖_F of the Jacobian the controller used (0 with `true_jacobian`).
    pub jacobian_rmsd: Option<Real>,
    /// Joint-steps clipped at the torque or speed limits.
    pub saturation_count: u32,
    /// Features lost from view.
    pub visibility_losses: u32,
    /// How the run ended (`completed`, `non_finite`, …).
    pub end_reason: String,
}

impl VariantResult {
    fn of(subs: &[Substitution], s: &RunSummary) -> Self {
        Self {
            name: s.controller.clone(),
            substitutions: subs.to_vec(),
            converged: s.converged,
            final_error_px: s.final_error_px,
            settle_time_secs: s.settle_time_secs,
            jacobian_rmsd: s.jacobian_rmsd,
            saturation_count: s.saturation_count,
            visibility_losses: s.visibility_losses,
            end_reason: s.end_reason.clone(),
        }
    }

    /// The substitutions joined by `+` (`as_given` for none).
    pub fn label(&self) -> String {
        label(&self.substitutions)
    }
}

fn label(subs: &[Substitution]) -> String {
    if subs.is_empty() {
        "as_given".into()
    } else {
        subs.iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join("+")
    }
}

fn phrase(subs: &[Substitution]) -> String {
    subs.iter()
        .map(|s| s.phrase())
        .collect::<Vec<_>>()
        .join(" and ")
}

/// A substitution that does not apply, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Skipped {
    /// The substitution.
    pub substitution: Substitution,
    /// Why it does not apply.
    pub why: String,
}

/// What the diagnosis concludes.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Verdict {
    /// The substitutions (single, or pairs joined by `+`) that make the failing run
    /// converge; empty when it converges as given or nothing fixes it. Across seeds: those
    /// that fix every failing seed.
    pub fixed_by: Vec<String>,
    /// Those that cut the final error by ≥ 50 % without converging. Across seeds: those
    /// that fix some failing seeds but not all.
    pub helped: Vec<String>,
    /// The verdict in one sentence.
    pub notes: String,
}

/// The verdict on one seed's variants (`variants[0]`: the run as given; the singles, then
/// any pairs), with the scene's tolerance.
pub fn verdict(variants: &[VariantResult], tolerance_px: Real) -> Verdict {
    let Some(given) = variants.first() else {
        return Verdict::default();
    };
    if given.converged {
        return Verdict {
            notes: format!(
                "converges as given (final ‖e‖ {:.3} px ≤ {tolerance_px} px): nothing to fix",
                given.final_error_px
            ),
            ..Verdict::default()
        };
    }
    let tried = &variants[1..];
    let fixed: Vec<&VariantResult> = tried.iter().filter(|v| v.converged).collect();
    let helped: Vec<&VariantResult> = tried
        .iter()
        .filter(|v| {
            !v.converged
                && v.final_error_px.is_finite()
                && (!given.final_error_px.is_finite()
                    || v.final_error_px <= (1.0 - HELPED_CUT) * given.final_error_px)
        })
        .collect();
    let useless: Vec<Substitution> = tried
        .iter()
        .filter(|v| v.substitutions.len() == 1)
        .filter(|v| !fixed.contains(v) && !helped.contains(v))
        .map(|v| v.substitutions[0])
        .collect();
    let failing = format!(
        "fails as given (final ‖e‖ {:.3} px, tolerance {tolerance_px} px)",
        given.final_error_px
    );
    let mut notes = if fixed.is_empty() {
        let how = if tried.iter().any(|v| v.substitutions.len() > 1) {
            "no substitution, single or paired, fixes it"
        } else {
            "no single substitution fixes it"
        };
        let spread = tried
            .iter()
            .map(|v| (v.final_error_px - given.final_error_px).abs())
            .fold(0.0, Real::max);
        if !tried.is_empty() && spread <= SAME_END * given.final_error_px {
            format!("{failing}; {how}: every variant ends within {:.0} % of the same error, so the goal looks out of reach for this arm whatever the controller is told (the task, not a belief)", 100.0 * SAME_END)
        } else if helped.is_empty() {
            format!("{failing}; {how}, and none helps: the cause is not among the beliefs substituted (look at the controller's law and tuning, its model, or the task)")
        } else {
            format!(
                "{failing}; {how}; {} cut the error by ≥ {:.0} %",
                join(
                    &helped
                        .iter()
                        .map(|v| phrase(&v.substitutions))
                        .collect::<Vec<_>>(),
                    "or"
                ),
                100.0 * HELPED_CUT
            )
        }
    } else {
        let parts: Vec<String> = fixed.iter().map(|v| fix_clause(&v.substitutions)).collect();
        let mut notes = format!("{failing}; fixed by {}", join(&parts, "and"));
        let fixes: Vec<Vec<Substitution>> = fixed.iter().map(|v| v.substitutions.clone()).collect();
        if let Some(meaning) = interpretation(&fixes) {
            notes.push_str(&format!(": {meaning}"));
        }
        notes
    };
    if !useless.is_empty() && !fixed.is_empty() {
        let alone: Vec<String> = useless.iter().map(|s| s.phrase().to_string()).collect();
        let verb = if alone.len() == 1 { "does" } else { "do" };
        notes.push_str(&format!("; {} {verb} not help alone", join(&alone, "and")));
    }
    Verdict {
        fixed_by: fixed.iter().map(|v| v.label()).collect(),
        helped: helped.iter().map(|v| v.label()).collect(),
        notes,
    }
}

/// The pairs to try on a seed where no single substitution fixes the failing run: every
/// pair of the [`PAIR_CANDIDATES`] singles with the smallest final errors (finite ones
/// only); none when the run converges as given or a single fixes it.
pub fn pairs_to_try(variants: &[VariantResult]) -> Vec<[Substitution; 2]> {
    let Some(given) = variants.first() else {
        return Vec::new();
    };
    let singles: Vec<&VariantResult> = variants[1..]
        .iter()
        .filter(|v| v.substitutions.len() == 1)
        .collect();
    if given.converged || singles.iter().any(|v| v.converged) {
        return Vec::new();
    }
    let mut best: Vec<&VariantResult> = singles
        .into_iter()
        .filter(|v| v.final_error_px.is_finite())
        .collect();
    best.sort_by(|a, b| a.final_error_px.total_cmp(&b.final_error_px));
    best.truncate(PAIR_CANDIDATES);
    let mut pairs = Vec::new();
    for i in 0..best.len() {
        for j in i + 1..best.len() {
            let mut pair = [best[i].substitutions[0], best[j].substitutions[0]];
            pair.sort();
            pairs.push(pair);
        }
    }
    pairs.sort();
    pairs
}

/// One seed's diagnosis.
#[derive(Debug, Clone, Serialize)]
pub struct SeedDiagnosis {
    /// The seed.
    pub seed: u64,
    /// The run as given, each single substitution that applies, then any pairs.
    pub variants: Vec<VariantResult>,
    /// The verdict on this seed.
    pub verdict: Verdict,
}

/// Per substitution (single or pair), over the seeds: how many failing seeds it fixes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedShare {
    /// The substitution(s), joined by `+`.
    pub fix: String,
    /// Failing seeds it was tried on.
    pub failing_seeds: usize,
    /// Of those, the seeds it made converge.
    pub fixed: usize,
    /// `fixed / failing_seeds` (`null` when it was tried on none).
    pub share: Option<Real>,
}

/// The shares across seeds, singles in their order, then pairs.
pub fn seed_shares(seeds: &[SeedDiagnosis]) -> Vec<SeedShare> {
    let mut labels: Vec<(usize, String)> = Vec::new();
    for d in seeds {
        for v in d.variants.iter().skip(1) {
            let l = v.label();
            if !labels.iter().any(|(_, x)| *x == l) {
                labels.push((v.substitutions.len(), l));
            }
        }
    }
    labels.sort_by_key(|(n, _)| *n);
    labels
        .into_iter()
        .map(|(_, fix)| {
            let failing: Vec<&VariantResult> = seeds
                .iter()
                .filter(|d| d.variants.first().is_some_and(|g| !g.converged))
                .filter_map(|d| d.variants.iter().find(|v| v.label() == fix))
                .collect();
            let fixed = failing.iter().filter(|v| v.converged).count();
            SeedShare {
                share: (!failing.is_empty()).then(|| fixed as Real / failing.len() as Real),
                failing_seeds: failing.len(),
                fixed,
                fix,
            }
        })
        .collect()
}

/// The verdict across seeds: `fixed_by` fix every failing seed, `helped` some of them.
pub fn verdict_across(seeds: &[SeedDiagnosis], shares: &[SeedShare]) -> Verdict {
    let failing: Vec<u64> = seeds
        .iter()
        .filter(|d| d.variants.first().is_some_and(|g| !g.converged))
        .map(|d| d.seed)
        .collect();
    if failing.is_empty() {
        return Verdict {
            notes: format!(
                "converges as given on all {} seeds: nothing to fix",
                seeds.len()
            ),
            ..Verdict::default()
        };
    }
    let all = failing.len();
    let fixed_by: Vec<&SeedShare> = shares
        .iter()
        .filter(|s| s.failing_seeds == all && s.fixed == all)
        .collect();
    let helped: Vec<&SeedShare> = shares
        .iter()
        .filter(|s| s.fixed > 0 && !(s.failing_seeds == all && s.fixed == all))
        .collect();
    let seeds_list = failing
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let mut notes = format!(
        "fails as given on {all} of {} seeds ({seeds_list})",
        seeds.len()
    );
    let subs = |fix: &str| -> Vec<Substitution> {
        fix.split('+').filter_map(Substitution::parse).collect()
    };
    if fixed_by.is_empty() {
        notes.push_str("; nothing fixes every failing seed");
    } else {
        let parts: Vec<String> = fixed_by.iter().map(|s| fix_clause(&subs(&s.fix))).collect();
        notes.push_str(&format!("; fixed on every one by {}", join(&parts, "and")));
        let fixes: Vec<Vec<Substitution>> = fixed_by.iter().map(|s| subs(&s.fix)).collect();
        if let Some(meaning) = interpretation(&fixes) {
            notes.push_str(&format!(": {meaning}"));
        }
    }
    if !helped.is_empty() {
        let parts: Vec<String> = helped
            .iter()
            .map(|s| {
                format!(
                    "{} on {} of {}",
                    phrase(&subs(&s.fix)),
                    s.fixed,
                    s.failing_seeds
                )
            })
            .collect();
        notes.push_str(&format!(
            "; fixed on some only (luck of the seed, or a partial cause) by {}",
            join(&parts, "and")
        ));
    }
    Verdict {
        fixed_by: fixed_by.iter().map(|s| s.fix.clone()).collect(),
        helped: helped.iter().map(|s| s.fix.clone()).collect(),
        notes,
    }
}

/// What a diagnosis produced.
#[derive(Debug)]
pub struct DiagnoseReport {
    /// Scene name.
    pub scene: String,
    /// The scene's tolerance, px.
    pub tolerance_px: Real,
    /// The controller diagnosed (its run name as given).
    pub controller: String,
    /// The first seed's runs, as given first (the results JSON's `runs[]`).
    pub summaries: Vec<RunSummary>,
    /// The substitutions that do not apply, and why.
    pub skipped: Vec<Skipped>,
    /// One diagnosis per seed.
    pub seeds: Vec<SeedDiagnosis>,
    /// Across seeds (with more than one).
    pub shares: Vec<SeedShare>,
    /// The verdict: the seed's, or across seeds.
    pub verdict: Verdict,
    /// Wall time, seconds.
    pub wall_secs: Real,
    /// Notes, interruption, recordings.
    pub meta: Meta,
}

/// What a diagnosis runs: the scene with the context's overrides, the controller, the
/// substitutions that apply (and those that do not, with why), the seeds.
struct Plan {
    scene: Scene,
    controller: ResolvedController,
    singles: Vec<Substitution>,
    skipped: Vec<Skipped>,
    seeds: Vec<u64>,
    duration_secs: Real,
    threads: usize,
}

impl Plan {
    /// Checks the input and builds every single variant's controller once, so that every
    /// input error surfaces before anything runs.
    fn new(
        ctx: &Context,
        scene: &Scene,
        settings: &DiagnoseSettings,
    ) -> Result<Self, ExperimentError> {
        let scene = ctx.scene(scene)?;
        if settings.seeds == 0 {
            return Err(ExperimentError::Invalid(
                "--seeds must be at least 1".into(),
            ));
        }
        let duration_secs = settings.duration_secs.unwrap_or(scene.task.duration_secs);
        check_duration("--duration", duration_secs)?;
        scene.check_disturbances_end(duration_secs)?;
        let controller = control::resolve(&settings.controller, &scene.controller_presets)?;
        let info = controller.info();
        if !(info.applies)(&control::Kinematics::new(scene.robot.clone())) {
            return Err(ExperimentError::Invalid(format!(
                "controller `{}` does not apply to this robot ({})",
                controller.name, info.applies_to
            )));
        }
        let (mut singles, mut skipped) = (Vec::new(), Vec::new());
        for s in Substitution::ALL {
            match s.apply(&scene, &controller) {
                Ok(_) => singles.push(s),
                Err(why) => skipped.push(Skipped {
                    substitution: s,
                    why,
                }),
            }
        }
        let first_seed = settings.seed.unwrap_or(scene.task.seed);
        let plan = Self {
            seeds: (0..settings.seeds as u64).map(|k| first_seed + k).collect(),
            threads: super::worker_threads(settings.threads),
            scene,
            controller,
            singles,
            skipped,
            duration_secs,
        };
        for subs in plan.first_round() {
            let (scene, spec) = plan.run_of(&subs, first_seed)?;
            sim::prepare_controller(&scene, &spec)?;
        }
        Ok(plan)
    }

    /// The run as given, then each single substitution.
    fn first_round(&self) -> Vec<Vec<Substitution>> {
        std::iter::once(Vec::new())
            .chain(self.singles.iter().map(|s| vec![*s]))
            .collect()
    }

    /// The scene and run spec of the variant `subs` on `seed`.
    fn run_of(
        &self,
        subs: &[Substitution],
        seed: u64,
    ) -> Result<(Scene, RunSpec), ExperimentError> {
        let (scene, controller) = variant(&self.scene, &self.controller, subs)
            .map_err(|(_, why)| ExperimentError::Invalid(why))?;
        Ok((
            scene,
            RunSpec {
                controller,
                seed,
                duration_secs: self.duration_secs,
            },
        ))
    }

    /// Runs `(seed index, substitutions)` headless, in parallel; `(seed index, result,
    /// summary)` in the order given.
    fn run_variants(
        &self,
        ctx: &Context,
        runs: &[(usize, Vec<Substitution>)],
        bar: Option<&indicatif::ProgressBar>,
    ) -> Result<Vec<(usize, VariantResult, RunSummary)>, ExperimentError> {
        let indices: Vec<usize> = (0..runs.len()).collect();
        let done = super::run_parallel(&indices, self.threads, ctx.stop, bar, |i| {
            let (k, subs) = &runs[i];
            let (scene, spec) = self.run_of(subs, self.seeds[*k])?;
            let summary = report::summarize(&sim::run_headless(&scene, &spec)?);
            Ok::<_, ExperimentError>((VariantResult::of(subs, &summary), summary))
        });
        done.into_iter()
            .map(|(i, r)| {
                let (v, summary) = r?;
                Ok((runs[i].0, v, summary))
            })
            .collect()
    }
}

/// Files finished runs by seed; the first seed's summaries go to `summaries` too.
fn collect(
    done: Vec<(usize, VariantResult, RunSummary)>,
    results: &mut [Vec<VariantResult>],
    summaries: &mut Vec<RunSummary>,
) {
    for (k, v, summary) in done {
        results[k].push(v);
        if k == 0 {
            summaries.push(summary);
        }
    }
}

/// Runs the diagnosis: every seed's run as given and single variants, then the pairs where
/// needed (all headless, in parallel), then, with a recording, the first seed's variants
/// side by side.
pub fn run(
    ctx: &Context,
    scene: &Scene,
    settings: &DiagnoseSettings,
) -> Result<DiagnoseReport, ExperimentError> {
    let wall = std::time::Instant::now();
    let plan = Plan::new(ctx, scene, settings)?;
    let mut meta = Meta::of(ctx);
    let mut results: Vec<Vec<VariantResult>> = vec![Vec::new(); plan.seeds.len()];
    let mut summaries: Vec<RunSummary> = Vec::new();
    let first_round: Vec<(usize, Vec<Substitution>)> = (0..plan.seeds.len())
        .flat_map(|k| plan.first_round().into_iter().map(move |subs| (k, subs)))
        .collect();
    let bar = ctx.progress_bar(first_round.len() as u64, NAME);
    let done = plan.run_variants(ctx, &first_round, bar.as_ref())?;
    collect(done, &mut results, &mut summaries);
    // Pairs, on the seeds where no single fixes the failure.
    let pairs: Vec<(usize, Vec<Substitution>)> = if ctx.stopped() {
        Vec::new()
    } else {
        results
            .iter()
            .enumerate()
            .flat_map(|(k, r)| pairs_to_try(r).into_iter().map(move |p| (k, p.to_vec())))
            .collect()
    };
    if let Some(bar) = &bar {
        bar.inc_length(pairs.len() as u64);
    }
    let done = plan.run_variants(ctx, &pairs, bar.as_ref())?;
    collect(done, &mut results, &mut summaries);
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let tolerance_px = plan.scene.task.tolerance_px;
    let seeds: Vec<SeedDiagnosis> = plan
        .seeds
        .iter()
        .zip(results)
        .map(|(&seed, variants)| SeedDiagnosis {
            seed,
            verdict: verdict(&variants, tolerance_px),
            variants,
        })
        .collect();
    let shares = if seeds.len() > 1 {
        seed_shares(&seeds)
    } else {
        Vec::new()
    };
    let verdict = if ctx.stopped() {
        // Some variants never ran: no verdict on a part of the evidence.
        Verdict {
            notes: "interrupted before every variant ran: no verdict".into(),
            ..Verdict::default()
        }
    } else if seeds.len() > 1 {
        verdict_across(&seeds, &shares)
    } else {
        seeds[0].verdict.clone()
    };
    let first: Vec<Vec<Substitution>> = seeds[0]
        .variants
        .iter()
        .map(|v| v.substitutions.clone())
        .collect();
    if record(ctx, &plan, &first, &mut meta)? && seeds.len() > 1 {
        meta.notes.push(format!(
            "the recording holds seed {}'s variants; the other seeds are in the report",
            plan.seeds[0]
        ));
    }
    meta.interrupted = ctx.stopped();
    Ok(DiagnoseReport {
        scene: plan.scene.name.clone(),
        tolerance_px,
        controller: plan.controller.name.clone(),
        summaries,
        skipped: plan.skipped,
        seeds,
        shares,
        verdict,
        wall_secs: wall.elapsed().as_secs_f64(),
        meta,
    })
}

/// The first seed's variants side by side in one recording, when a sink is given (the run as
/// given first, [`crate::record::Layout::diagnose`]): run again with telemetry (the runs are
/// deterministic, so they are the diagnosis's runs). True when a recording was written.
fn record(
    ctx: &Context,
    plan: &Plan,
    variants: &[Vec<Substitution>],
    meta: &mut Meta,
) -> Result<bool, ExperimentError> {
    let seed = plan.seeds[0];
    let title = format!(
        "{} · {} · diagnose (seed {seed})",
        plan.scene.name, plan.controller.name
    );
    if ctx.stopped() {
        meta.notes
            .push("interrupted before the recording started: none written".into());
        return Ok(false);
    }
    let Some(recorder) = ctx.open_recorder(&title, None, meta)? else {
        return Ok(false);
    };
    let mut runs = Vec::new();
    for subs in variants {
        let (scene, spec) = plan.run_of(subs, seed)?;
        let built = sim::build_controller(&scene, &spec)?;
        runs.push((scene, spec, built));
    }
    let mut outcome = report::run_session_laid_out(
        runs,
        crate::record::Layout::diagnose,
        Some(recorder),
        ctx.stop,
        ctx.progress,
    );
    meta.absorb(&mut outcome);
    Ok(true)
}

impl DiagnoseReport {
    fn variants_table(&self, d: &SeedDiagnosis) -> String {
        let columns: &[Column<VariantResult>] = &[
            ("variant", &|v| v.label()),
            ("run", &|v| v.name.clone()),
            ("converged", &|v| {
                if v.converged { "yes" } else { "no" }.into()
            }),
            ("final px", &|v| format!("{:.3}", v.final_error_px)),
            ("settle s", &|v| {
                v.settle_time_secs.map_or("-".into(), |t| format!("{t:.2}"))
            }),
            ("Ĵ RMSD", &|v| {
                v.jacobian_rmsd.map_or("-".into(), |r| format!("{r:.1}"))
            }),
            ("saturations", &|v| v.saturation_count.to_string()),
            ("vis. losses", &|v| v.visibility_losses.to_string()),
            ("end", &|v| v.end_reason.clone()),
        ];
        report::render_columns(columns, &d.variants)
    }
}

impl Outcome for DiagnoseReport {
    fn results(&self) -> Results {
        Results {
            scene: self.scene.clone(),
            seed: self.seeds.first().map_or(0, |d| d.seed),
            runs: self.summaries.clone(),
            table: self
                .seeds
                .first()
                .map(|d| {
                    d.variants
                        .iter()
                        .map(|v| serde_json::to_value(v).unwrap_or_default())
                        .collect()
                })
                .unwrap_or_default(),
            details: Some(serde_json::json!({
                "controller": self.controller,
                "skipped": self.skipped,
                "seeds": self.seeds,
                "across_seeds": self.shares,
                "wall_secs": self.wall_secs,
            })),
        }
    }

    /// The results document with the first seed's `variants` and the `verdict` at the top.
    fn json(&self) -> serde_json::Value {
        let mut doc = super::results_json(self);
        if let Some(map) = doc.as_object_mut() {
            let variants = self.seeds.first().map(|d| &d.variants);
            map.insert(
                "variants".into(),
                serde_json::to_value(variants).unwrap_or_default(),
            );
            map.insert(
                "verdict".into(),
                serde_json::to_value(&self.verdict).unwrap_or_default(),
            );
        }
        doc
    }

    fn render_results(&self) -> String {
        let mut out = format!(
            "diagnose {} on {} (tolerance {} px; {:.1} s wall)\n",
            self.controller, self.scene, self.tolerance_px, self.wall_secs
        );
        for d in &self.seeds {
            out.push_str(&format!("seed {}\n", d.seed));
            out.push_str(&self.variants_table(d));
            if self.seeds.len() > 1 {
                out.push_str(&format!("  {}\n", d.verdict.notes));
            }
        }
        if !self.skipped.is_empty() {
            out.push_str("skipped:\n");
            for s in &self.skipped {
                out.push_str(&format!("  {}: {}\n", s.substitution, s.why));
            }
        }
        if !self.shares.is_empty() {
            let columns: &[Column<SeedShare>] = &[
                ("substitution", &|s| s.fix.clone()),
                ("failing seeds", &|s| s.failing_seeds.to_string()),
                ("fixed", &|s| s.fixed.to_string()),
                ("share", &|s| {
                    s.share.map_or("-".into(), |x| format!("{:.0}%", 100.0 * x))
                }),
            ];
            out.push_str("across seeds (the share of failing seeds each fixes)\n");
            out.push_str(&report::render_columns(columns, &self.shares));
        }
        out.push_str(&format!(
            "verdict: {} {}\n",
            self.controller, self.verdict.notes
        ));
        out
    }

    outcome_fields!(meta);
}
