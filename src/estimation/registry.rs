//! The estimator catalogue: one [`EstimatorInfo`] entry per [`EstimatorKind`] (its name,
//! what it is, where its settings sit in a controller's table, whether the MPCs take it,
//! what it records, how its settings are checked and how it is built), the settings of every
//! estimator as a controller carries them ([`EstimatorSettings`]) and construction by kind
//! ([`build`]).
//!
//! Adding an estimator: its settings and the estimator in one file, a variant of
//! [`EstimatorKind`], a field of [`EstimatorSettings`] and one catalogue entry here. The two
//! estimators no scene can name are not in the catalogue: `oracle_truth` (the truth, for the
//! experiments) and `depth` (built by `vsc_dij` itself, which logs its depths).

use super::{
    AnalyticJacobian, Arkf, ArkfSettings, Broyden, BroydenSettings, InteractionChoice,
    JacobianEstimator, Kf, KfSettings, RoughModel,
};
use crate::settings::keys;
use serde::Deserialize;

/// Which estimator a controller uses (scene key `estimator`, CLI `--estimator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// `analytic`: see its catalogue entry.
    Analytic,
    /// `kf`: see its catalogue entry.
    Kf,
    /// `arkf`: see its catalogue entry.
    Arkf,
    /// `broyden`: see its catalogue entry.
    Broyden,
}

/// The settings of every estimator, as a controller carries them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EstimatorSettings {
    /// Analytic choice.
    pub interaction: InteractionChoice,
    /// `kf` settings.
    pub kf: KfSettings,
    /// `arkf` settings.
    pub arkf: ArkfSettings,
    /// `broyden` settings.
    pub broyden: BroydenSettings,
}

/// Checks one estimator's part of [`EstimatorSettings`]; keys are named relative to its
/// settings table (`` `p0` ``, not `` `kf.p0` ``).
pub type ValidateFn = fn(&EstimatorSettings) -> Result<(), String>;

/// Builds one estimator from its part of [`EstimatorSettings`] and the rough model.
pub type BuildFn = fn(&EstimatorSettings, &RoughModel) -> Box<dyn JacobianEstimator>;

/// One entry of the estimator catalogue.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorInfo {
    /// The kind.
    pub kind: EstimatorKind,
    /// Its name in scenes, on the command line and in recordings (the serde name of the
    /// kind; [`JacobianEstimator::kind`] of what it builds).
    pub name: &'static str,
    /// One-line description.
    pub summary: &'static str,
    /// The key of its settings in a controller's settings table (`kf = { ... }`; for
    /// `analytic` the value `interaction = "current"`), `None` when it has none.
    pub settings_key: Option<&'static str>,
    /// Whether the MPCs that take an online estimator (the KMPC kinds, `kin_mpc*`) accept
    /// it: a Kalman-type filter, whose `robust` prior the KMPC loosens.
    pub mpc: bool,
    /// The internals it may report ([`super::EstimatorReport::scalars`]; `noise_r_px2` and
    /// `gated` come from the noise-aware techniques of [`super::robust`]), recorded under
    /// `/runs/<run>/jacobian/<name>`.
    pub records: &'static [&'static str],
    /// Checks its settings.
    pub validate: ValidateFn,
    /// The constructor.
    pub build: BuildFn,
}

/// What `arkf` reports: `kf`'s internals and the adaptive factor α with its statistic Δε.
const ARKF_RECORDS: &[&str] = &[
    "noise_r_px2",
    "gated",
    "alpha",
    "delta_eps",
    "innovation_norm_px",
    "covariance_trace",
];

const CATALOG: [EstimatorInfo; 4] = [
    EstimatorInfo {
        kind: EstimatorKind::Analytic,
        name: "analytic",
        summary: "the rough analytic model: L̂ from the believed intrinsics and the assumed depth at the current pixels, the desired pixels or their mean (Chaumette & Hutchinson 2006); does not learn",
        settings_key: Some("interaction"),
        mpc: false,
        records: &[],
        validate: |_| Ok(()),
        build: |s, model| Box::new(AnalyticJacobian::new(model.clone(), s.interaction)),
    },
    EstimatorInfo {
        kind: EstimatorKind::Kf,
        name: "kf",
        summary: "Kalman filter on the rows of L (Qian & Su 2002)",
        settings_key: Some("kf"),
        mpc: true,
        records: &["noise_r_px2", "gated", "innovation_norm_px", "covariance_trace"],
        validate: |s| s.kf.validate(),
        build: |s, model| Box::new(Kf::new(s.kf.clone(), model.clone())),
    },
    EstimatorInfo {
        kind: EstimatorKind::Arkf,
        name: "arkf",
        summary: "adaptive robust Kalman filter (Han 2024 Algorithm 1): the correction scaled by α(Δε), with a fast block path and the full 48-state reference form",
        settings_key: Some("arkf"),
        mpc: true,
        records: ARKF_RECORDS,
        validate: |s| s.arkf.validate(),
        build: |s, model| Box::new(Arkf::new(s.arkf.clone(), model.clone())),
    },
    EstimatorInfo {
        kind: EstimatorKind::Broyden,
        name: "broyden",
        summary: "Broyden rank-one secant updates (Jagersand 1997), optionally with forgetting",
        settings_key: Some("broyden"),
        mpc: false,
        records: &["noise_r_px2", "gated", "innovation_norm_px"],
        validate: |s| s.broyden.validate(),
        build: |s, model| Box::new(Broyden::new(s.broyden.clone(), model.clone())),
    },
];

/// Every estimator a scene or the CLI can name, in the order they are listed.
pub fn catalog() -> &'static [EstimatorInfo] {
    &CATALOG
}

impl EstimatorKind {
    /// Every kind with its scene/CLI name (the catalogue's order).
    pub const ALL: [(EstimatorKind, &'static str); CATALOG.len()] = {
        let mut all = [(EstimatorKind::Analytic, ""); CATALOG.len()];
        let mut i = 0;
        while i < all.len() {
            all[i] = (CATALOG[i].kind, CATALOG[i].name);
            i += 1;
        }
        all
    };

    /// Its catalogue entry.
    pub fn info(self) -> &'static EstimatorInfo {
        catalog()
            .iter()
            .find(|e| e.kind == self)
            .expect("every kind has a catalogue entry (tested)")
    }

    /// The scene/CLI name.
    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// Parses a scene/CLI name.
    pub fn parse(name: &str) -> Option<Self> {
        catalog().iter().find(|e| e.name == name).map(|e| e.kind)
    }

    /// Whether the MPCs that take an online estimator accept this one
    /// ([`EstimatorInfo::mpc`]); the error names the `estimator` key and the kinds they
    /// accept ("`estimator`: must be `kf` or `arkf`").
    pub fn check_mpc(self) -> Result<(), String> {
        if self.info().mpc {
            return Ok(());
        }
        let names: Vec<String> = catalog()
            .iter()
            .filter(|e| e.mpc)
            .map(|e| format!("`{}`", e.name))
            .collect();
        let accepted = match names.split_last() {
            Some((last, [])) => last.clone(),
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => "none".to_string(),
        };
        Err(format!("`estimator`: must be {accepted}"))
    }
}

/// Builds an estimator of `kind` with its settings.
pub fn build(
    kind: EstimatorKind,
    settings: &EstimatorSettings,
    model: &RoughModel,
) -> Box<dyn JacobianEstimator> {
    (kind.info().build)(settings, model)
}

impl EstimatorSettings {
    /// Checks every estimator's settings, in catalogue order; a message names the key
    /// within the controller's table (`` `kf.p0` ``).
    pub fn validate(&self) -> Result<(), String> {
        for e in catalog() {
            (e.validate)(self).map_err(|message| match e.settings_key {
                Some(key) => keys::nested(key, message),
                None => message,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::estimation::{EstimatorInput, EstimatorReport};
    use crate::math::{Twist, Vec2};

    #[test]
    fn every_kind_has_one_entry_named_as_serde_names_it() {
        for (i, e) in catalog().iter().enumerate() {
            let parsed: EstimatorKind = toml::Value::String(e.name.to_string()).try_into().unwrap();
            assert_eq!(parsed, e.kind, "{}", e.name);
            assert_eq!(catalog().iter().filter(|o| o.kind == e.kind).count(), 1);
            assert_eq!(EstimatorKind::ALL[i], (e.kind, e.name));
            assert_eq!(EstimatorKind::parse(e.name), Some(e.kind));
            assert_eq!(e.kind.name(), e.name);
        }
        assert_eq!(EstimatorKind::parse("depth"), None);
    }

    #[test]
    fn the_mpc_message_names_the_kalman_filters() {
        assert_eq!(EstimatorKind::Kf.check_mpc(), Ok(()));
        assert_eq!(EstimatorKind::Arkf.check_mpc(), Ok(()));
        for kind in [EstimatorKind::Analytic, EstimatorKind::Broyden] {
            assert_eq!(
                kind.check_mpc(),
                Err("`estimator`: must be `kf` or `arkf`".to_string())
            );
        }
    }

    #[test]
    fn validation_names_the_key_in_the_controllers_table() {
        assert_eq!(EstimatorSettings::default().validate(), Ok(()));
        let mut s = EstimatorSettings::default();
        s.arkf.p0 = -1.0;
        let message = s.validate().unwrap_err();
        assert!(message.starts_with("`arkf.p0`"), "{message}");
    }

    /// Each estimator reports only the internals its entry lists, and is named as its entry.
    #[test]
    fn every_estimator_records_what_its_entry_says() {
        let model = RoughModel {
            intrinsics: Intrinsics {
                fx_px: 1450.0,
                fy_px: 1450.0,
                cx_px: 500.0,
                cy_px: 525.0,
            },
            depth_m: 0.55,
            desired_px: vec![
                Vec2::new(454.8, 377.7),
                Vec2::new(654.8, 377.7),
                Vec2::new(654.8, 577.7),
                Vec2::new(454.8, 577.7),
            ],
        };
        for e in catalog() {
            let mut estimator = (e.build)(&EstimatorSettings::default(), &model);
            assert_eq!(estimator.kind(), e.name);
            let mut seen = EstimatorReport::default();
            for k in 0..40 {
                let t = k as f64;
                let px: Vec<Option<Vec2>> = model
                    .desired_px
                    .iter()
                    .map(|p| Some(p + Vec2::new(3.0 * (0.3 * t).sin(), 2.0 * (0.2 * t).cos())))
                    .collect();
                let dr = (k > 0).then(|| {
                    Twist::new(
                        1e-3 * (0.3 * t).cos(),
                        7e-4 * (0.2 * t).sin(),
                        2e-4,
                        1e-3 * (0.1 * t).sin(),
                        5e-4,
                        -3e-4 * (0.4 * t).cos(),
                    )
                });
                let report = estimator.update(&EstimatorInput {
                    features_px: &px,
                    pose_change: dr,
                });
                seen.scalars.extend(report.scalars);
            }
            for (name, _) in &seen.scalars {
                assert!(e.records.contains(name), "{}: `{name}` not listed", e.name);
            }
        }
    }
}
