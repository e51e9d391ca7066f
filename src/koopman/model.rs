//! The identified model z(k+1) = A z(k) + B u(k), x̂ = C z with C = [I 0] (Han 2024 eq. 29),
//! its provenance, and its file: JSON with a format tag and version, checked on load
//! (dimensions, finiteness, the scene it was fitted for) so that a wrong or damaged file is
//! an error, never a silent garbage model.

use super::edmd::FitReport;
use super::observables::{Basis, Observables};
use crate::math::{DMat, DVec, Real};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The `format` field of a model file.
pub const MODEL_FORMAT: &str = "servoscope-koopman";
/// The current model file version.
pub const MODEL_VERSION: u32 = 1;

/// Where a model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Scene whose robot generated the data.
    pub scene: String,
    /// Robot kind.
    pub robot_kind: String,
    /// Joints (state dimension 2·dof, input dimension dof).
    pub dof: usize,
    /// Control period, seconds.
    pub dt_secs: Real,
    /// RK4 substeps per period in the data.
    pub substeps: u32,
    /// Data seed.
    pub seed: u64,
    /// Seed of the RBF centres.
    pub basis_seed: u64,
    /// Trajectories × snapshots = pairs.
    pub trajectories: usize,
    /// Snapshots per trajectory.
    pub snapshots: usize,
    /// Random torque standard deviation, N·m.
    pub input_std_nm: Real,
    /// Initial states uniform in [−range, range].
    pub state_range: Real,
    /// How the fit went.
    pub fit: FitReport,
    /// servoscope version that wrote it.
    pub servoscope_version: String,
}

/// A Koopman model with its lifting.
#[derive(Debug, Clone, PartialEq)]
pub struct KoopmanModel {
    /// The observables g.
    pub basis: Basis,
    /// N_lift × N_lift.
    pub a: DMat,
    /// N_lift × m.
    pub b: DMat,
    /// Where it came from.
    pub provenance: Provenance,
}

/// What a model file holds.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    format: String,
    version: u32,
    provenance: Provenance,
    basis: Basis,
    /// Rows of A.
    a: Vec<Vec<Real>>,
    /// Rows of B.
    b: Vec<Vec<Real>>,
}

/// Why a model file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    /// Cannot read or write the file.
    #[error("Koopman model {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a model file, or damaged.
    #[error("Koopman model {path}: not a valid model file: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A valid model, but for something else.
    #[error("Koopman model {path} does not fit: {message}")]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// What differs.
        message: String,
    },
}

/// What a loaded model must match.
#[derive(Debug, Clone, PartialEq)]
pub struct Expected {
    /// Scene name.
    pub scene: String,
    /// Joints.
    pub dof: usize,
    /// Control period, seconds.
    pub dt_secs: Real,
    /// N_lift, if a particular one is wanted.
    pub n_lift: Option<usize>,
}

fn rows(m: &DMat) -> Vec<Vec<Real>> {
    m.row_iter().map(|r| r.iter().copied().collect()).collect()
}

fn matrix(rows: &[Vec<Real>], ncols: usize, what: &str) -> Result<DMat, String> {
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != ncols) {
        return Err(format!(
            "{what} row {i} has {} entries, expected {ncols}",
            r.len()
        ));
    }
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err(format!("{what} has a non-finite entry"));
    }
    Ok(DMat::from_fn(rows.len(), ncols, |i, j| rows[i][j]))
}

impl KoopmanModel {
    /// N_lift.
    pub fn n_lift(&self) -> usize {
        self.basis.lifted_dim()
    }

    /// State dimension n.
    pub fn state_dim(&self) -> usize {
        self.basis.state_dim()
    }

    /// Input dimension m.
    pub fn input_dim(&self) -> usize {
        self.b.ncols()
    }

    /// z = g(x).
    pub fn lift(&self, x: &[Real]) -> DVec {
        DVec::from_vec(self.basis.lift(x))
    }

    /// Open-loop prediction from x0 under `inputs` (H × m, row-major): (H+1) × n states,
    /// row-major, the first being x0 (C = [I 0] reads the state out of z).
    pub fn predict(&self, x0: &[Real], inputs: &[Real]) -> Vec<Real> {
        let (n, m) = (self.state_dim(), self.input_dim());
        let horizon = inputs.len() / m.max(1);
        let mut z = self.lift(x0);
        let mut out = Vec::with_capacity((horizon + 1) * n);
        out.extend_from_slice(&x0[..n]);
        for k in 0..horizon {
            let u = DVec::from_column_slice(&inputs[k * m..(k + 1) * m]);
            z = &self.a * &z + &self.b * u;
            out.extend(z.iter().take(n));
        }
        out
    }

    /// Writes the model file (through a temporary file, so a failure leaves no partial file).
    pub fn save(&self, path: &Path) -> Result<(), ModelFileError> {
        let file = ModelFile {
            format: MODEL_FORMAT.to_string(),
            version: MODEL_VERSION,
            provenance: self.provenance.clone(),
            basis: self.basis.clone(),
            a: rows(&self.a),
            b: rows(&self.b),
        };
        let text = serde_json::to_string(&file).map_err(|e| ModelFileError::Corrupt {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let io = |source| ModelFileError::Io {
            path: path.to_path_buf(),
            source,
        };
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text + "\n").map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads and checks a model file; with `expected`, also that it was fitted for that
    /// scene, robot size, period and N_lift.
    pub fn load(path: &Path, expected: Option<&Expected>) -> Result<KoopmanModel, ModelFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text, path, expected)
    }

    /// Parses and checks model-file text (`path` is for messages).
    pub fn from_json(
        text: &str,
        path: &Path,
        expected: Option<&Expected>,
    ) -> Result<KoopmanModel, ModelFileError> {
        let corrupt = |message: String| ModelFileError::Corrupt {
            path: path.to_path_buf(),
            message,
        };
        let mismatch = |message: String| ModelFileError::Mismatch {
            path: path.to_path_buf(),
            message,
        };
        let file: ModelFile = serde_json::from_str(text)
            .map_err(|e| corrupt(format!("{e} (line {}, column {})", e.line(), e.column())))?;
        if file.format != MODEL_FORMAT {
            return Err(corrupt(format!(
                "format is `{}`, expected `{MODEL_FORMAT}`",
                file.format
            )));
        }
        if file.version != MODEL_VERSION {
            return Err(corrupt(format!(
                "version {} is not supported (this servoscope reads version {MODEL_VERSION})",
                file.version
            )));
        }
        file.basis.validate().map_err(corrupt)?;
        let nl = file.basis.lifted_dim();
        let n = file.basis.state_dim();
        let dof = file.provenance.dof;
        if n != 2 * dof {
            return Err(corrupt(format!(
                "the basis lifts a {n}-dimensional state but the robot has {dof} joints (state {})",
                2 * dof
            )));
        }
        if file.a.len() != nl {
            return Err(corrupt(format!(
                "A has {} rows, N_lift is {nl}",
                file.a.len()
            )));
        }
        if file.b.len() != nl {
            return Err(corrupt(format!(
                "B has {} rows, N_lift is {nl}",
                file.b.len()
            )));
        }
        let a = matrix(&file.a, nl, "A").map_err(corrupt)?;
        let b = matrix(&file.b, dof, "B").map_err(corrupt)?;
        if let Some(e) = expected {
            let p = &file.provenance;
            if p.scene != e.scene {
                return Err(mismatch(format!(
                    "fitted for scene `{}`, not `{}`",
                    p.scene, e.scene
                )));
            }
            if p.dof != e.dof {
                return Err(mismatch(format!(
                    "{} joints, the scene's robot has {}",
                    p.dof, e.dof
                )));
            }
            if (p.dt_secs - e.dt_secs).abs() > 1e-12 {
                return Err(mismatch(format!(
                    "period {} s, the scene's is {} s",
                    p.dt_secs, e.dt_secs
                )));
            }
            if let Some(want) = e.n_lift {
                if want != nl {
                    return Err(mismatch(format!("N_lift {nl}, {want} wanted")));
                }
            }
        }
        Ok(KoopmanModel {
            basis: file.basis,
            a,
            b,
            provenance: file.provenance,
        })
    }
}
