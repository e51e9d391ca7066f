//! Observables g(x) that lift the state into the space where the dynamics are (nearly)
//! linear. Every basis starts with the state itself, so C = [I 0] reads the state back out
//! exactly (Han 2024 eqs. 34–35). The [`Observables`] trait is the extension point for other
//! bases; [`Basis`] is the serialisable set servoscope ships.

use crate::math::Real;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A lifting g: Rⁿ → R^N_lift whose first n components are the state.
pub trait Observables: Sync {
    /// Dimension n of the state.
    fn state_dim(&self) -> usize;
    /// N_lift: the number of observables, the state included.
    fn lifted_dim(&self) -> usize;
    /// Writes g(x) into `out` (length [`Observables::lifted_dim`]).
    fn lift_into(&self, x: &[Real], out: &mut [Real]);
    /// g(x) as a new vector.
    fn lift(&self, x: &[Real]) -> Vec<Real> {
        let mut out = vec![0.0; self.lifted_dim()];
        self.lift_into(x, &mut out);
        out
    }
}

/// The thin-plate spline ψ(r) = r² log r (ψ(0) = 0).
pub fn thin_plate(r: Real) -> Real {
    if r <= 0.0 {
        0.0
    } else {
        r * r * r.ln()
    }
}

/// The observables servoscope knows, as stored in a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Basis {
    /// The state only (N_lift = n): the lifted model is plain DMDc.
    StateOnly {
        /// State dimension.
        state_dim: usize,
    },
    /// The state plus thin-plate spline RBFs ψ(‖x − c_i‖) around `centres`.
    ThinPlate {
        /// State dimension.
        state_dim: usize,
        /// RBF centres, each of length `state_dim`.
        centres: Vec<Vec<Real>>,
    },
}

impl Basis {
    /// The state plus `n_lift − n` thin-plate RBFs with centres drawn uniformly in
    /// [−`range`, `range`]ⁿ from `seed`. Fails when `n_lift < n`.
    pub fn thin_plate_seeded(
        state_dim: usize,
        n_lift: usize,
        range: Real,
        seed: u64,
    ) -> Result<Basis, String> {
        if n_lift < state_dim {
            return Err(format!(
                "N_lift = {n_lift} is below the state dimension {state_dim} (the state is always lifted)"
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00C0_FFEE_000B_A515_u64);
        let centres = (0..n_lift - state_dim)
            .map(|_| {
                (0..state_dim)
                    .map(|_| rng.random_range(-range..=range))
                    .collect()
            })
            .collect();
        Ok(Basis::ThinPlate { state_dim, centres })
    }

    /// Checks the shapes (every centre has the state's dimension, values finite).
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Basis::StateOnly { state_dim } if *state_dim == 0 => {
                Err("state_dim must be ≥ 1".into())
            }
            Basis::StateOnly { .. } => Ok(()),
            Basis::ThinPlate { state_dim, centres } => {
                if *state_dim == 0 {
                    return Err("state_dim must be ≥ 1".into());
                }
                for (i, c) in centres.iter().enumerate() {
                    if c.len() != *state_dim {
                        return Err(format!(
                            "centre {i} has {} coordinates, the state has {state_dim}",
                            c.len()
                        ));
                    }
                    if c.iter().any(|v| !v.is_finite()) {
                        return Err(format!("centre {i} is not finite"));
                    }
                }
                Ok(())
            }
        }
    }
}

impl Observables for Basis {
    fn state_dim(&self) -> usize {
        match self {
            Basis::StateOnly { state_dim } | Basis::ThinPlate { state_dim, .. } => *state_dim,
        }
    }

    fn lifted_dim(&self) -> usize {
        match self {
            Basis::StateOnly { state_dim } => *state_dim,
            Basis::ThinPlate { state_dim, centres } => state_dim + centres.len(),
        }
    }

    fn lift_into(&self, x: &[Real], out: &mut [Real]) {
        let n = self.state_dim();
        out[..n].copy_from_slice(&x[..n]);
        if let Basis::ThinPlate { centres, .. } = self {
            for (o, c) in out[n..].iter_mut().zip(centres) {
                let r2: Real = x.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum();
                // r² log r = ½ r² log r².
                *o = if r2 > 0.0 { 0.5 * r2 * r2.ln() } else { 0.0 };
            }
        }
    }
}
