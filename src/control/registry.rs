//! Controller registry: the catalogue of controller kinds (one [`ControllerInfo`] entry per
//! [`ControllerKind`]: what it is, what it applies to, what it needs, its kind-specific
//! defaults and its constructor), name resolution (bundled kinds and a scene's named presets)
//! and construction from a TOML settings table.
//!
//! Adding a controller: a settings struct and a `Controller` next to it (one file), a
//! variant of [`ControllerKind`], and one catalogue entry here.

use super::mpc::{InnerLoop, KinMpc, Kmpc, KmpcSettings, NmpcTrueModel};
use super::{
    ControlError, Controller, External, Ibvs, Kinematics, NoControl, Prior, QmmMpc, Vsc, VscVariant,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Every controller kind servoscope knows (scene key `kind`, CLI `--controller`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum ControllerKind {
    /// `ibvs`: see its catalogue entry.
    Ibvs,
    /// `arkf_kmpc`: see its catalogue entry.
    ArkfKmpc,
    /// `arkf_kmpc_of`: see its catalogue entry.
    ArkfKmpcOf,
    /// `kf_kmpc`: see its catalogue entry.
    KfKmpc,
    /// `kin_mpc`: see its catalogue entry.
    KinMpc,
    /// `kin_mpc_pid`: see its catalogue entry.
    KinMpcPid,
    /// `kin_mpc_nmpc`: see its catalogue entry.
    KinMpcNmpc,
    /// `nmpc_true_model`: see its catalogue entry.
    NmpcTrueModel,
    /// `vsc`: see its catalogue entry.
    Vsc,
    /// `vsc_im`: see its catalogue entry.
    VscIm,
    /// `vsc_qn`: see its catalogue entry.
    VscQn,
    /// `vsc_dij`: see its catalogue entry.
    VscDij,
    /// `qmm_mpc`: see its catalogue entry.
    QmmMpc,
    /// `qmm_mpc_nominal`: see its catalogue entry.
    QmmMpcNominal,
    /// `none`: see its catalogue entry.
    None,
    /// `external`: see its catalogue entry.
    External,
    /// `custom`: a controller your own Rust code builds (see its catalogue entry).
    Custom,
}

impl ControllerKind {
    /// The kind's name in scenes, on the command line and in recordings.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ibvs => "ibvs",
            Self::ArkfKmpc => "arkf_kmpc",
            Self::ArkfKmpcOf => "arkf_kmpc_of",
            Self::KfKmpc => "kf_kmpc",
            Self::KinMpc => "kin_mpc",
            Self::KinMpcPid => "kin_mpc_pid",
            Self::KinMpcNmpc => "kin_mpc_nmpc",
            Self::NmpcTrueModel => "nmpc_true_model",
            Self::Vsc => "vsc",
            Self::VscIm => "vsc_im",
            Self::VscQn => "vsc_qn",
            Self::VscDij => "vsc_dij",
            Self::QmmMpc => "qmm_mpc",
            Self::QmmMpcNominal => "qmm_mpc_nominal",
            Self::None => "none",
            Self::External => "external",
            Self::Custom => "custom",
        }
    }

    /// The kind named `name`, if any.
    pub fn parse(name: &str) -> Option<Self> {
        catalog()
            .iter()
            .map(|c| c.kind)
            .find(|k| k.as_str() == name)
    }

    /// Its catalogue entry.
    pub fn info(self) -> &'static ControllerInfo {
        catalog()
            .iter()
            .find(|c| c.kind == self)
            .expect("every kind has a catalogue entry (tested)")
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A kind-specific default for one settings key, used when the table leaves the key out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SettingDefault {
    /// A string value (an enum setting such as `estimator = "kf"`).
    Str(&'static str),
    /// A number.
    Float(f64),
}

impl SettingDefault {
    fn to_toml(self) -> toml::Value {
        match self {
            Self::Str(s) => toml::Value::String(s.to_string()),
            Self::Float(x) => toml::Value::Float(x),
        }
    }
}

/// Builds a controller of one kind: run name, settings table (kind defaults merged in), prior.
pub type BuildFn =
    fn(ControllerKind, &str, &toml::Table, Prior) -> Result<Box<dyn Controller>, ControlError>;

/// One entry of the catalogue (printed by `servoscope controllers`).
#[derive(Debug, Clone, Copy)]
pub struct ControllerInfo {
    /// The kind.
    pub kind: ControllerKind,
    /// One-line description.
    pub summary: &'static str,
    /// Which robots it applies to (human-readable).
    pub applies_to: &'static str,
    /// Whether it can drive a robot with these kinematics.
    pub applies: fn(&Kinematics) -> bool,
    /// Whether it takes an `estimator` setting (`--estimator`).
    pub takes_estimator: bool,
    /// Whether it needs the arm's Koopman model in its [`Prior`] (N_lift from its `n_lift`
    /// setting, default [`crate::koopman::DEFAULT_N_LIFT`]).
    pub needs_koopman: bool,
    /// Whether it is an oracle baseline that sees the plant's truth ([`super::Oracle`]:
    /// dynamics, true camera, true target). Such kinds say so in their summary.
    pub oracle: bool,
    /// Whether it uses an image Jacobian (L̂ or a fixed L) that `servoscope diagnose` can
    /// replace by the truth ([`ResolvedController::with_true_jacobian`]): its step reads
    /// [`super::Observation::true_jacobian`] and uses it in place of its own (the estimator
    /// still runs, its output unused).
    pub takes_true_jacobian: bool,
    /// Settings this kind defaults differently from its settings struct's `Default`.
    pub defaults: &'static [(&'static str, SettingDefault)],
    /// The constructor.
    pub build: BuildFn,
}

fn torque_arm(k: &Kinematics) -> bool {
    k.is_torque_controlled()
}

fn arm(k: &Kinematics) -> bool {
    !k.is_free_camera()
}

fn any_robot(_: &Kinematics) -> bool {
    true
}

/// Six or more joints (or the free camera): a camera twist can be realised.
fn six_dof(k: &Kinematics) -> bool {
    k.dof() >= 6
}

/// Both torque inner loops of `kin_mpc` lag the reference (|Δτ| ≤ Δτ_max): a slower,
/// smoother outer plan (measured on han2024_2dof: kin_mpc_nmpc without the cap ends at
/// 594 px, with it at 0.03 px).
const TORQUE_INNER_LOOP_DEFAULTS: &[(&str, SettingDefault)] = &[
    ("max_joint_speed_rad_s", SettingDefault::Float(0.3)),
    ("velocity_weight", SettingDefault::Float(1000.0)),
];

/// The catalogue. Each `build` is a [`BuildFn`] `|kind, name, table, prior|` (written
/// `|k, n, t, p|`): [`build_from`] parses the table into the settings struct its
/// constructor takes, then calls it. The kinds of one family (one constructor) say only what
/// differs from the family's first kind (`..VSC`: the rest as for `vsc`).
static CATALOG: [ControllerInfo; 17] = [
    ControllerInfo {
        kind: ControllerKind::Ibvs,
        summary: "IBVS v = -λ L̂⁺ e (Chaumette & Hutchinson 2006); L̂ analytic from believed intrinsics and depth (current/desired/mean) or estimated online (estimator = kf | arkf | broyden); adaptive gain, speed caps",
        applies_to: "any robot (joint velocities on arms, camera twist on free_camera)",
        applies: any_robot,
        takes_estimator: true,
        needs_koopman: false,
        oracle: false,
        takes_true_jacobian: true,
        defaults: &[],
        build: |_, n, t, p| build_from(n, t, |s| Ibvs::new(n, s, p)),
    },
    ARKF_KMPC,
    ControllerInfo {
        kind: ControllerKind::ArkfKmpcOf,
        summary: "ARKF-KMPC, offset-free: the torque term penalises Δτ instead of τ (no steady-state error under gravity)",
        defaults: &[("torque_cost", SettingDefault::Str("increment"))],
        ..ARKF_KMPC
    },
    ControllerInfo {
        kind: ControllerKind::KfKmpc,
        summary: "KMPC with the plain KF's L̂ (isolates the estimator's effect)",
        defaults: &[("estimator", SettingDefault::Str("kf"))],
        ..ARKF_KMPC
    },
    KIN_MPC,
    ControllerInfo {
        kind: ControllerKind::KinMpcPid,
        summary: "Han 2024 Table 4 (b): kin_mpc outer loop, controller-side PID joint-velocity tracking to torques (|τ|, |Δτ| bounded)",
        applies_to: "torque-controlled arms",
        applies: torque_arm,
        defaults: TORQUE_INNER_LOOP_DEFAULTS,
        ..KIN_MPC
    },
    ControllerInfo {
        kind: ControllerKind::KinMpcNmpc,
        summary: "Han 2024 Table 4 (c): kin_mpc outer loop, nonlinear MPC (Gauss–Newton SQP, clarabel) tracking the joint-velocity reference with the TRUE dynamics (oracle inner loop)",
        applies_to: "torque-controlled arms",
        applies: torque_arm,
        oracle: true,
        defaults: TORQUE_INNER_LOOP_DEFAULTS,
        ..KIN_MPC
    },
    ControllerInfo {
        kind: ControllerKind::NmpcTrueModel,
        summary: "ORACLE: nonlinear MPC on the image error with the true dynamics, camera and target (Han 2024's nonlinear-model comparison); Gauss–Newton SQP on clarabel, (38)–(40)",
        applies_to: "torque-controlled arms",
        applies: torque_arm,
        takes_estimator: false,
        needs_koopman: false,
        oracle: true,
        takes_true_jacobian: false,
        defaults: &[],
        build: |_, n, t, p| build_from(n, t, |s| NmpcTrueModel::new(n, s, p)),
    },
    VSC,
    ControllerInfo {
        kind: ControllerKind::VscIm,
        summary: "He 2022 VSC with input mapping (Algorithm 1): the base law corrected by a least-squares combination of the last l error increments and velocities (window l = 2, η = 0.01, ε = 5, Q = 0.1 I)",
        ..VSC
    },
    ControllerInfo {
        kind: ControllerKind::VscQn,
        summary: "He 2022 baseline VSC-QN: V_c = −λ L̂⁺ e with L̂ from Broyden's quasi-Newton update (Piepmeier 2004), starting from L_e*",
        ..VSC
    },
    ControllerInfo {
        kind: ControllerKind::VscDij,
        summary: "He 2022 baseline VSC-DIJ, reduced: V_c = −λ L(y, ρ̂)⁺ e with each point's inverse depth ρ̂ adapted online in the depth-independent parametrisation (Cheah et al.); keeps the rough intrinsics",
        ..VSC
    },
    QMM_MPC,
    ControllerInfo {
        kind: ControllerKind::QmmMpcNominal,
        summary: "the same quasi-min-max MPC without the uncertainty (the paper's [14]): TP vertices of (13) over the image only, 1/z, kx, ky at the believed values",
        ..QMM_MPC
    },
    ControllerInfo {
        kind: ControllerKind::None,
        summary: "zero command every step (passive run)",
        applies_to: "any robot",
        applies: any_robot,
        takes_estimator: false,
        needs_koopman: false,
        oracle: false,
        takes_true_jacobian: false,
        defaults: &[],
        build: |_, n, t, p| build_from(n, t, |_: EmptySettings| Ok(NoControl::new(p))),
    },
    ControllerInfo {
        kind: ControllerKind::External,
        summary: "your controller in another process, any language: JSON lines on its stdin/stdout (docs/external-controllers.md); `command` (or --external-cmd) names the program, started without a shell",
        applies_to: "any robot (torques, joint velocities or a camera twist, as the arm takes)",
        applies: any_robot,
        takes_estimator: false,
        needs_koopman: false,
        oracle: false,
        takes_true_jacobian: false,
        defaults: &[],
        build: |_, n, t, p| build_from(n, t, |s| External::new(n, s, p)),
    },
    ControllerInfo {
        kind: ControllerKind::Custom,
        summary: "a controller written in your own Rust code against servoscope's library (implement `Controller`, name the run with `ResolvedController::custom`; examples/custom_controller.rs); not buildable by name",
        applies_to: "any robot",
        applies: any_robot,
        takes_estimator: false,
        needs_koopman: false,
        oracle: false,
        takes_true_jacobian: false,
        defaults: &[],
        build: build_custom,
    },
];

/// `arkf_kmpc`, and what `arkf_kmpc_of` and `kf_kmpc` share with it (the same constructor).
const ARKF_KMPC: ControllerInfo = ControllerInfo {
    kind: ControllerKind::ArkfKmpc,
    summary: "Han 2024 ARKF-KMPC: torque MPC on the Koopman model with the ARKF's L̂, QP (clarabel) under visibility, |τ| and |Δτ| constraints; the paper's cost (40)",
    applies_to: "torque-controlled arms",
    applies: torque_arm,
    takes_estimator: true,
    needs_koopman: true,
    oracle: false,
    takes_true_jacobian: true,
    defaults: &[],
    build: |_, n, t, p| build_from(n, t, |s| Kmpc::new(n, s, p)),
};

/// `kin_mpc`, and what `kin_mpc_pid` and `kin_mpc_nmpc` share with it (the same constructor,
/// with their inner loop).
const KIN_MPC: ControllerInfo = ControllerInfo {
    kind: ControllerKind::KinMpc,
    summary: "Han 2024 Table 4 (a): MPC on joint velocities from the kinematic model (ARKF L̂), visibility constrained; the arm's joint-velocity interface tracks it",
    applies_to: "arms",
    applies: arm,
    takes_estimator: true,
    needs_koopman: false,
    oracle: false,
    takes_true_jacobian: true,
    defaults: &[],
    build: |k, n, t, p| build_from(n, t, |s| KinMpc::new(n, s, inner_loop(k), p)),
};

/// `vsc`, and what `vsc_im`, `vsc_qn` and `vsc_dij` share with it (the same constructor,
/// with their variant).
const VSC: ControllerInfo = ControllerInfo {
    kind: ControllerKind::Vsc,
    summary: "He 2022 base law V_c = −λ L_e*⁺ e (desired features, assumed depth, believed intrinsics); q̇ = J_r⁺ V_c on arms",
    applies_to: "6-DOF arms and the free camera",
    applies: six_dof,
    takes_estimator: false,
    needs_koopman: false,
    oracle: false,
    takes_true_jacobian: true,
    defaults: &[],
    build: |k, n, t, p| build_from(n, t, |s| Vsc::new(n, vsc_variant(k), s, p)),
};

/// `qmm_mpc`, and what `qmm_mpc_nominal` shares with it (the same constructor).
const QMM_MPC: ControllerInfo = ControllerInfo {
    kind: ControllerKind::QmmMpc,
    summary: "Wang et al. robust IBVS: quasi-min-max MPC, LMIs (15)-(21) on clarabel's PSD cone each step, one LMI (17) per vertex of the efficient TP model (uniform design + HOSVD + convex hull) of (13) over the uncertainty box Ω",
    applies_to: "6-DOF arms and the free camera",
    applies: six_dof,
    takes_estimator: false,
    needs_koopman: false,
    oracle: false,
    takes_true_jacobian: false,
    defaults: &[],
    build: |k, n, t, p| build_from(n, t, |s| QmmMpc::new(n, s, nominal(k), p)),
};

/// Every controller kind servoscope knows, in the order `servoscope controllers` lists them.
pub fn catalog() -> &'static [ControllerInfo] {
    &CATALOG
}

/// Names a comparison runs by default: every preset of the scene whose kind applies to the
/// robot, then every applicable kind not already a preset name, except `none` and the
/// oracle baselines (name them to compare against the truth).
pub fn applicable(presets: &BTreeMap<String, toml::Table>, kinematics: &Kinematics) -> Vec<String> {
    let applies =
        |kind: &str| ControllerKind::parse(kind).is_some_and(|k| (k.info().applies)(kinematics));
    let mut names: Vec<String> = presets
        .iter()
        .filter(|(_, t)| t.get("kind").and_then(|k| k.as_str()).is_some_and(applies))
        .map(|(n, _)| n.clone())
        .collect();
    for c in catalog() {
        if !matches!(
            c.kind,
            ControllerKind::None | ControllerKind::External | ControllerKind::Custom
        ) && !c.oracle
            && (c.applies)(kinematics)
            && !presets.contains_key(c.kind.as_str())
        {
            names.push(c.kind.to_string());
        }
    }
    names
}

fn valid_kinds() -> String {
    catalog()
        .iter()
        .map(|c| c.kind.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A controller name resolved to its kind and settings.
#[derive(Debug, Clone)]
pub struct ResolvedController {
    /// Name of the run (the preset or kind name as asked).
    pub name: String,
    /// Controller kind.
    pub kind: ControllerKind,
    /// Settings table (without `kind`), the kind's [`ControllerInfo::defaults`] filled in
    /// for the keys the preset leaves out.
    pub settings: toml::Table,
    /// `servoscope diagnose`'s `+true_jacobian` variant: the simulation hands the controller
    /// the true image Jacobian with each observation ([`super::Observation::true_jacobian`]),
    /// and the controller uses it in place of its own. False for every other run (an oracle
    /// made explicit by the run's name, [`ResolvedController::with_true_jacobian`]).
    pub true_jacobian: bool,
}

impl ResolvedController {
    /// The name of a run whose controller your own code builds (kind `custom`): pass it in
    /// the [`crate::sim::RunSpec`] beside the boxed controller.
    pub fn custom(name: &str) -> Self {
        Self::new(name, ControllerKind::Custom, toml::Table::new())
    }

    /// A kind with its default settings, run under the kind's name.
    pub fn of_kind(kind: ControllerKind) -> Self {
        Self::new(kind.as_str(), kind, toml::Table::new())
    }

    /// `kind` with `settings` (the kind defaults are filled in), run as `name`.
    pub fn new(name: &str, kind: ControllerKind, mut settings: toml::Table) -> Self {
        for (key, value) in kind.info().defaults {
            if !settings.contains_key(*key) {
                settings.insert(key.to_string(), value.to_toml());
            }
        }
        Self {
            name: name.to_string(),
            kind,
            settings,
            true_jacobian: false,
        }
    }

    /// Its catalogue entry.
    pub fn info(&self) -> &'static ControllerInfo {
        self.kind.info()
    }

    /// The same controller with `estimator` (`analytic`, `kf`, `arkf`, `broyden`) as its
    /// image-Jacobian source, named `<name>_<estimator>` (unless its settings already use
    /// that estimator). Fails when the kind takes no estimator or the name is unknown.
    pub fn with_estimator(mut self, estimator: &str) -> Result<Self, ControlError> {
        if !self.info().takes_estimator {
            return Err(ControlError::invalid(
                &self.name,
                format!("kind `{}` takes no estimator", self.kind),
            ));
        }
        if crate::estimation::EstimatorKind::parse(estimator).is_none() {
            return Err(ControlError::Unknown {
                name: format!("{estimator}` (estimator"),
                valid: crate::estimation::catalog()
                    .iter()
                    .map(|e| e.name)
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        let already = self.settings.get("estimator").and_then(|v| v.as_str()) == Some(estimator);
        if !already {
            self.name = format!("{}_{estimator}", self.name);
            self.settings
                .insert("estimator".into(), toml::Value::String(estimator.into()));
        }
        Ok(self)
    }

    /// The same controller handed the true image Jacobian every step, in place of its own
    /// (its estimator still runs and is recorded), named `<name>+true_jacobian`. Fails when
    /// its kind uses no image Jacobian it can be handed ([`ControllerInfo::takes_true_jacobian`]).
    pub fn with_true_jacobian(mut self) -> Result<Self, ControlError> {
        if !self.info().takes_true_jacobian {
            return Err(ControlError::invalid(
                &self.name,
                format!(
                    "kind `{}` uses no image Jacobian that can be replaced",
                    self.kind
                ),
            ));
        }
        self.name = format!("{}+true_jacobian", self.name);
        self.true_jacobian = true;
        Ok(self)
    }

    /// N_lift of the Koopman model the controller needs, read from its settings; `None`
    /// when its kind needs no model.
    pub fn koopman_n_lift(&self) -> Result<Option<usize>, ControlError> {
        if !self.info().needs_koopman {
            return Ok(None);
        }
        let s: KmpcSettings = settings(self)?;
        // Validated here, before the (possibly long) model fit, so that a bad `n_lift` (or any
        // other key) is reported by name instead of failing inside the identification.
        s.validate()
            .map_err(ControlError::invalid_for(&self.name))?;
        Ok(Some(s.n_lift))
    }

    /// Builds the controller from its prior knowledge.
    pub fn build(&self, prior: Prior) -> Result<Box<dyn Controller>, ControlError> {
        (self.info().build)(self.kind, &self.name, &self.settings, prior)
    }
}

/// Resolves `name` against the scene's presets first, then the built-in kinds.
pub fn resolve(
    name: &str,
    presets: &BTreeMap<String, toml::Table>,
) -> Result<ResolvedController, ControlError> {
    if let Some(table) = presets.get(name) {
        let mut settings = table.clone();
        let kind = match settings.remove("kind") {
            Some(toml::Value::String(k)) => k,
            _ => return Err(ControlError::invalid(name, "preset has no `kind`")),
        };
        let Some(kind) = ControllerKind::parse(&kind) else {
            return Err(ControlError::Unknown {
                name: format!("{kind}` (kind of preset `{name}"),
                valid: valid_kinds(),
            });
        };
        return Ok(ResolvedController::new(name, kind, settings));
    }
    if let Some(kind) = ControllerKind::parse(name) {
        return Ok(ResolvedController::of_kind(kind));
    }
    let mut valid: Vec<String> = catalog().iter().map(|c| c.kind.to_string()).collect();
    valid.extend(presets.keys().cloned());
    Err(ControlError::Unknown {
        name: name.to_string(),
        valid: valid.join(", "),
    })
}

fn settings<T: serde::de::DeserializeOwned>(
    resolved: &ResolvedController,
) -> Result<T, ControlError> {
    parse_settings(&resolved.name, &resolved.settings)
}

fn parse_settings<T: serde::de::DeserializeOwned>(
    name: &str,
    table: &toml::Table,
) -> Result<T, ControlError> {
    table
        .clone()
        .try_into()
        .map_err(|e: toml::de::Error| ControlError::Settings {
            name: name.to_string(),
            message: e.message().trim().to_string(),
        })
}

/// Builds a controller from a resolved name and its prior knowledge.
pub fn build(
    resolved: &ResolvedController,
    prior: Prior,
) -> Result<Box<dyn Controller>, ControlError> {
    resolved.build(prior)
}

/// The constructor of every buildable kind: parses the settings table into the settings
/// struct `S` the constructor `new` takes (a bad key or value is a
/// [`ControlError::Settings`]), then builds.
fn build_from<S, C>(
    name: &str,
    table: &toml::Table,
    new: impl FnOnce(S) -> Result<C, ControlError>,
) -> Result<Box<dyn Controller>, ControlError>
where
    S: serde::de::DeserializeOwned,
    C: Controller + 'static,
{
    Ok(Box::new(new(parse_settings(name, table)?)?))
}

fn build_custom(
    _: ControllerKind,
    name: &str,
    _: &toml::Table,
    _: Prior,
) -> Result<Box<dyn Controller>, ControlError> {
    Err(ControlError::invalid(
        name,
        "a `custom` controller is built by your own code (examples/custom_controller.rs); from the command line, run another process with `--controller external`",
    ))
}

/// The inner loop of a `kin_mpc*` kind.
fn inner_loop(kind: ControllerKind) -> InnerLoop {
    match kind {
        ControllerKind::KinMpcPid => InnerLoop::Pid,
        ControllerKind::KinMpcNmpc => InnerLoop::Nmpc,
        _ => InnerLoop::Servo,
    }
}

/// Whether a `qmm_mpc*` kind is the nominal one (no uncertainty).
fn nominal(kind: ControllerKind) -> bool {
    kind == ControllerKind::QmmMpcNominal
}

/// The variant of a `vsc*` kind.
fn vsc_variant(kind: ControllerKind) -> VscVariant {
    match kind {
        ControllerKind::VscIm => VscVariant::InputMapping,
        ControllerKind::VscQn => VscVariant::QuasiNewton,
        ControllerKind::VscDij => VscVariant::DepthAdaptive,
        _ => VscVariant::Base,
    }
}

/// Controllers without settings reject any key.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct EmptySettings {}
