//! Uniform design tables U_n(n^s) by the good-lattice-point (GLP) method with a power
//! generator, chosen to minimise the centred L2 discrepancy CD2 (Fang & Wang; Hickernell
//! 1998).

use crate::math::Real;

/// Most runs n of a design [`glp_design`] builds. The search tries every generator a < n
/// coprime with n and evaluates the O(n² s) discrepancy of each, O(n³ s) in all: measured
/// with the dev profile (`tp vertices --m n`, whole command), n = 200 (the paper's) 0.3 s,
/// n = 500 2.2 s, n = 1000 9.7 s.
pub const MAX_DESIGN_RUNS: u32 = 500;

/// A design: `levels[i][j]` ∈ 1..=n is the level of factor j in run i.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// Levels, one row per run.
    pub levels: Vec<Vec<u32>>,
    /// The generating vector h (`levels[i][j] = (i+1)·h_j mod n`, 0 read as n).
    pub generator: Vec<u32>,
    /// Its centred L2 discrepancy.
    pub cd2: Real,
}

impl Design {
    /// Number of runs n.
    pub fn runs(&self) -> usize {
        self.levels.len()
    }
    /// Number of factors s.
    pub fn factors(&self) -> usize {
        self.levels.first().map_or(0, Vec::len)
    }
    /// Run i, factor j mapped to the unit interval: (level − ½)/n.
    pub fn unit(&self, i: usize, j: usize) -> Real {
        (self.levels[i][j] as Real - 0.5) / self.runs() as Real
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Centred L2 discrepancy of points in [0, 1]^s (Hickernell 1998):
/// CD2² = (13/12)^s − (2/n) Σ_k Π_j (1 + ½|x_kj − ½| − ½|x_kj − ½|²)
///      + (1/n²) Σ_k Σ_l Π_j (1 + ½|x_kj − ½| + ½|x_lj − ½| − ½|x_kj − x_lj|).
pub fn centred_l2_discrepancy(points: &[Vec<Real>]) -> Real {
    let n = points.len();
    if n == 0 {
        return Real::NAN;
    }
    let s = points[0].len();
    let mut single = 0.0;
    for x in points {
        single += x
            .iter()
            .map(|&v| {
                let d = (v - 0.5).abs();
                1.0 + 0.5 * d - 0.5 * d * d
            })
            .product::<Real>();
    }
    let mut double = 0.0;
    for a in points {
        for b in points {
            double += a
                .iter()
                .zip(b)
                .map(|(&x, &y)| {
                    1.0 + 0.5 * (x - 0.5).abs() + 0.5 * (y - 0.5).abs() - 0.5 * (x - y).abs()
                })
                .product::<Real>();
        }
    }
    let nf = n as Real;
    let sq = (13.0 / 12.0 as Real).powi(s as i32) - 2.0 / nf * single + double / (nf * nf);
    sq.max(0.0).sqrt()
}

fn table(n: u32, generator: &[u32]) -> Vec<Vec<u32>> {
    (1..=n as u64)
        .map(|i| {
            generator
                .iter()
                .map(|&h| match (i * h as u64) % n as u64 {
                    0 => n,
                    r => r as u32,
                })
                .collect()
        })
        .collect()
}

/// The GLP design U_n(n^s) with the power generator (1, a, a², …) mod n of least CD2 over
/// every a coprime with n whose powers are distinct mod n (so every column is a
/// permutation of the levels). Errors when n < 2, n > [`MAX_DESIGN_RUNS`], s < 1, s > n,
/// or no such a exists.
pub fn glp_design(n: u32, s: usize) -> Result<Design, String> {
    if n < 2 || s < 1 {
        return Err(format!(
            "need n ≥ 2 runs and s ≥ 1 factors, got n = {n}, s = {s}"
        ));
    }
    if n > MAX_DESIGN_RUNS {
        return Err(format!(
            "a uniform design of {n} runs: at most {MAX_DESIGN_RUNS} (the search is O(n³))"
        ));
    }
    if s > n as usize {
        return Err(format!("{s} factors need at least {s} runs, got n = {n}"));
    }
    let mut best: Option<Design> = None;
    for a in 1..n as u64 {
        if gcd(a, n as u64) != 1 {
            continue;
        }
        let mut h = vec![1u64];
        for _ in 1..s {
            h.push(h.last().unwrap() * a % n as u64);
        }
        let mut sorted = h.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != s {
            continue;
        }
        let generator: Vec<u32> = h.iter().map(|&v| v as u32).collect();
        let levels = table(n, &generator);
        let unit: Vec<Vec<Real>> = levels
            .iter()
            .map(|r| r.iter().map(|&l| (l as Real - 0.5) / n as Real).collect())
            .collect();
        let cd2 = centred_l2_discrepancy(&unit);
        if best.as_ref().is_none_or(|b| cd2 < b.cd2) {
            best = Some(Design {
                levels,
                generator,
                cd2,
            });
        }
    }
    best.ok_or_else(|| format!("no power generator gives {s} distinct columns for n = {n}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cd2_of_midpoints_in_one_dimension_is_one_over_sqrt_12_n() {
        // For x_k = (k − ½)/n the formula reduces to CD2² = 1/(12 n²).
        for n in [1usize, 2, 5, 17] {
            let pts: Vec<Vec<Real>> = (1..=n)
                .map(|k| vec![(k as Real - 0.5) / n as Real])
                .collect();
            let want = 1.0 / (12.0_f64.sqrt() * n as Real);
            let got = centred_l2_discrepancy(&pts);
            assert!((got - want).abs() < 1e-12, "n {n}: {got} vs {want}");
        }
    }

    #[test]
    fn glp_columns_are_permutations_and_the_choice_minimises_cd2() {
        let d = glp_design(31, 3).unwrap();
        for j in 0..3 {
            let mut col: Vec<u32> = d.levels.iter().map(|r| r[j]).collect();
            col.sort_unstable();
            assert_eq!(col, (1..=31).collect::<Vec<_>>());
        }
        // Every other admissible generator is at least as discrepant.
        for a in 2..31u32 {
            let h = vec![1, a, a * a % 31];
            if h[1] == h[2] || h[2] == 1 || h[1] == 1 {
                continue;
            }
            let unit: Vec<Vec<Real>> = table(31, &h)
                .iter()
                .map(|r| r.iter().map(|&l| (l as Real - 0.5) / 31.0).collect())
                .collect();
            assert!(centred_l2_discrepancy(&unit) >= d.cd2 - 1e-15, "a = {a}");
        }
        assert!(glp_design(1, 2).is_err());
    }
}
