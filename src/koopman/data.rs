//! Training and test data per Han 2024 Algorithm 2 / §5.1, from the true plant's equations of
//! motion (`robot`, never `sim`): trajectories of `snapshots` steps from random initial
//! states x₀ ~ U[−r, r]²ⁿ (x = (q, q̇)) under random torques u ~ N(0, σ²I) held over each
//! control period, integrated with RK4 substeps. Joint and torque limits are not applied
//! (the data describe the free dynamics). Every trajectory has its own seed, so the data do
//! not depend on the number of threads.

use crate::math::{DVec, Real};
use crate::robot::{rk4_step, Dynamics, Robot};
use indicatif::ProgressBar;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::sync::atomic::{AtomicBool, Ordering};

/// How the data are generated (CLI flags of `koopman fit` / `koopman dataset`).
#[derive(Debug, Clone, PartialEq)]
pub struct DataSettings {
    /// Trajectories. Default 1000 (the paper).
    pub trajectories: usize,
    /// Snapshot pairs per trajectory. Default 100 (the paper).
    pub snapshots: usize,
    /// Standard deviation of each joint's random torque, N·m. Default √2 (N(0, 2I)).
    pub input_std_nm: Real,
    /// Initial states are uniform in [−range, range] (rad, rad/s). Default 1.
    pub state_range: Real,
    /// Base seed. Default 1.
    pub seed: u64,
    /// Worker threads. Default: the available cores.
    pub threads: Option<usize>,
}

impl Default for DataSettings {
    fn default() -> Self {
        Self {
            trajectories: 1000,
            snapshots: 100,
            input_std_nm: std::f64::consts::SQRT_2,
            state_range: 1.0,
            seed: 1,
            threads: None,
        }
    }
}

impl DataSettings {
    /// Checks sizes and ranges.
    pub fn validate(&self) -> Result<(), String> {
        if self.trajectories == 0 || self.snapshots == 0 {
            return Err("trajectories and snapshots must be ≥ 1".into());
        }
        if !(self.input_std_nm.is_finite() && self.input_std_nm >= 0.0) {
            return Err(format!("input std must be ≥ 0, got {}", self.input_std_nm));
        }
        if !(self.state_range.is_finite() && self.state_range > 0.0) {
            return Err(format!("state range must be > 0, got {}", self.state_range));
        }
        Ok(())
    }
}

/// One control period of the true dynamics: x = (q, q̇) → x⁺ under a constant torque.
#[derive(Clone, Copy)]
pub struct Stepper<'a> {
    dynamics: &'a dyn Dynamics,
    dof: usize,
    dt_secs: Real,
    substeps: u32,
}

impl<'a> Stepper<'a> {
    /// The stepper of `robot` (it must have dynamics) with period `dt_secs` in `substeps`
    /// RK4 substeps.
    pub fn new(robot: &'a dyn Robot, dt_secs: Real, substeps: u32) -> Result<Self, String> {
        let dynamics = robot.dynamics().ok_or_else(|| {
            format!(
                "the {} robot has no dynamics; the Koopman model learns torque-level dynamics",
                robot.kind()
            )
        })?;
        Ok(Self {
            dynamics,
            dof: robot.dof(),
            dt_secs,
            substeps: substeps.max(1),
        })
    }

    /// State dimension 2·dof.
    pub fn state_dim(&self) -> usize {
        2 * self.dof
    }

    /// Input dimension dof.
    pub fn input_dim(&self) -> usize {
        self.dof
    }

    /// Control period, seconds.
    pub fn dt_secs(&self) -> Real {
        self.dt_secs
    }

    /// x(k+1) from x(k) and u(k).
    pub fn step(&self, x: &[Real], u: &[Real]) -> Vec<Real> {
        let n = self.dof;
        let mut q = DVec::from_column_slice(&x[..n]);
        let mut qd = DVec::from_column_slice(&x[n..2 * n]);
        let tau = DVec::from_column_slice(u);
        let h = self.dt_secs / self.substeps as Real;
        for _ in 0..self.substeps {
            (q, qd) = rk4_step(self.dynamics, &q, &qd, &tau, h);
        }
        q.iter().chain(qd.iter()).copied().collect()
    }
}

/// Snapshot pairs, row-major: row j of `x`, `u`, `x_next` is one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// State dimension n.
    pub state_dim: usize,
    /// Input dimension m.
    pub input_dim: usize,
    /// P × n states x(j).
    pub x: Vec<Real>,
    /// P × m inputs u(j).
    pub u: Vec<Real>,
    /// P × n successors x(j+1).
    pub x_next: Vec<Real>,
}

impl Dataset {
    /// Number of pairs P.
    pub fn len(&self) -> usize {
        self.x.len() / self.state_dim.max(1)
    }

    /// True when there are no pairs.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

/// Held-out trajectories: T initial states, T × H inputs and the true T × (H+1) states.
#[derive(Debug, Clone, PartialEq)]
pub struct TestSet {
    /// Horizon H, steps.
    pub horizon: usize,
    /// T × n initial states.
    pub x0: Vec<Real>,
    /// T × H × m inputs.
    pub u: Vec<Real>,
    /// T × (H+1) × n true states (the first is x0).
    pub x: Vec<Real>,
}

/// One trajectory: (states x(0..=len), inputs u(0..len)), flattened.
fn trajectory(
    stepper: &Stepper,
    settings: &DataSettings,
    stream: u64,
    index: usize,
    len: usize,
) -> (Vec<Real>, Vec<Real>) {
    let (n, m) = (stepper.state_dim(), stepper.input_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(crate::seed::derive(settings.seed, stream, index));
    let normal =
        Normal::new(0.0, settings.input_std_nm.max(1e-300)).expect("validated standard deviation");
    let r = settings.state_range;
    let mut x: Vec<Real> = (0..n).map(|_| rng.random_range(-r..=r)).collect();
    let mut xs = Vec::with_capacity((len + 1) * n);
    let mut us = Vec::with_capacity(len * m);
    xs.extend_from_slice(&x);
    for _ in 0..len {
        let u: Vec<Real> = (0..m)
            .map(|_| {
                if settings.input_std_nm > 0.0 {
                    normal.sample(&mut rng)
                } else {
                    0.0
                }
            })
            .collect();
        x = stepper.step(&x, &u);
        xs.extend_from_slice(&x);
        us.extend_from_slice(&u);
    }
    (xs, us)
}

/// Runs `count` trajectories of `len` steps on the worker threads, in index order; `None`
/// when `stop` was set before all were done.
fn trajectories(
    stepper: &Stepper,
    settings: &DataSettings,
    stream: u64,
    count: usize,
    len: usize,
    progress: Option<&ProgressBar>,
    stop: Option<&AtomicBool>,
) -> Option<Vec<(Vec<Real>, Vec<Real>)>> {
    let stopped = || stop.is_some_and(|s| s.load(Ordering::Relaxed));
    let threads = settings
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, count.max(1));
    let chunk = count.div_ceil(threads);
    let mut out: Vec<(Vec<Real>, Vec<Real>)> = Vec::with_capacity(count);
    let mut complete = true;
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let range = (t * chunk)..((t + 1) * chunk).min(count);
                    range
                        .map(|i| {
                            if stopped() {
                                return None;
                            }
                            let tr = trajectory(stepper, settings, stream, i, len);
                            if let Some(bar) = progress {
                                bar.inc(1);
                            }
                            Some(tr)
                        })
                        .collect::<Option<Vec<_>>>()
                })
            })
            .collect();
        for h in handles {
            match h.join().expect("data generation thread panicked") {
                Some(part) => out.extend(part),
                None => complete = false,
            }
        }
    });
    complete.then_some(out)
}

/// The training data of Algorithm 2.
pub fn generate(
    stepper: &Stepper,
    settings: &DataSettings,
    progress: Option<&ProgressBar>,
) -> Dataset {
    generate_until(stepper, settings, progress, None).expect("no stop flag")
}

/// [`generate`], ending early with `None` once `stop` is set (Ctrl-C).
pub fn generate_until(
    stepper: &Stepper,
    settings: &DataSettings,
    progress: Option<&ProgressBar>,
    stop: Option<&AtomicBool>,
) -> Option<Dataset> {
    let (n, m) = (stepper.state_dim(), stepper.input_dim());
    let runs = trajectories(
        stepper,
        settings,
        0,
        settings.trajectories,
        settings.snapshots,
        progress,
        stop,
    )?;
    let pairs = settings.trajectories * settings.snapshots;
    let mut data = Dataset {
        state_dim: n,
        input_dim: m,
        x: Vec::with_capacity(pairs * n),
        u: Vec::with_capacity(pairs * m),
        x_next: Vec::with_capacity(pairs * n),
    };
    for (xs, us) in runs {
        for j in 0..settings.snapshots {
            data.x.extend_from_slice(&xs[j * n..(j + 1) * n]);
            data.x_next.extend_from_slice(&xs[(j + 1) * n..(j + 2) * n]);
        }
        data.u.extend_from_slice(&us);
    }
    Some(data)
}

/// `count` held-out test trajectories of `horizon` steps (a seed stream distinct from the
/// training data's).
pub fn test_set(
    stepper: &Stepper,
    settings: &DataSettings,
    count: usize,
    horizon: usize,
    progress: Option<&ProgressBar>,
) -> TestSet {
    test_set_until(stepper, settings, count, horizon, progress, None).expect("no stop flag")
}

/// [`test_set`], ending early with `None` once `stop` is set (Ctrl-C).
pub fn test_set_until(
    stepper: &Stepper,
    settings: &DataSettings,
    count: usize,
    horizon: usize,
    progress: Option<&ProgressBar>,
    stop: Option<&AtomicBool>,
) -> Option<TestSet> {
    let n = stepper.state_dim();
    let runs = trajectories(stepper, settings, 1, count, horizon, progress, stop)?;
    let mut set = TestSet {
        horizon,
        x0: Vec::with_capacity(count * n),
        u: Vec::with_capacity(count * horizon * stepper.input_dim()),
        x: Vec::with_capacity(count * (horizon + 1) * n),
    };
    for (xs, us) in runs {
        set.x0.extend_from_slice(&xs[..n]);
        set.x.extend_from_slice(&xs);
        set.u.extend_from_slice(&us);
    }
    Some(set)
}
