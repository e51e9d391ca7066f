//! The DAQP-class dual active set (`control::mpc::daqp`) against an independent solver,
//! clarabel (interior point, tolerances 1e-10), on random QPs of the KMPC's shapes and on
//! QPs recorded from `han2024_2dof` `arkf_kmpc` runs (`tests/data/kmpc_qps.txt`), and its
//! use in the KMPC (`qp_algorithm`).
//!
//! What each QP must satisfy:
//! - the same minimiser as the reference: ‖x − x_ref‖₂ ≤ 1e-7 · (1 + ‖x‖₂). The reference is
//!   clarabel's x when clarabel's own KKT residuals (below) are within 1e-9; otherwise
//!   clarabel's answer *polished*: the equality-constrained QP on the rows clarabel has
//!   active (dual z_i > slack s_i) solved exactly, kept only when that point passes the same
//!   KKT check. An interior point stops at a tolerance, and on degenerate QPs (many box and
//!   rate rows active together) its x is off by more than its tolerance; the polished point
//!   is clarabel's active set, not the tested solver's. A QP whose reference passes neither
//!   check fails the test.
//! - KKT residuals ≤ 1e-9, each scaled by the size of its terms:
//!   stationarity ‖Hx + f + Aᵀλ‖∞ / (1 + max(‖Hx‖∞, ‖f‖∞, ‖Aᵀλ‖∞)); primal feasibility
//!   max_i (a_i x − b_i)₊ / (1 + |b_i|); dual feasibility max_i (−λ_i)₊ / (1 + ‖λ‖∞);
//!   complementarity max_i min(|λ_i| / (1 + ‖λ‖∞), |a_i x − b_i| / (1 + |b_i| + ‖a_i‖₁‖x‖∞))
//!   (for each row, the multiplier or the slack vanishes).
//! - infeasible QPs (contradictory rows, constructed) reported as infeasible by both.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servoscope::control::mpc::daqp::{Daqp, DaqpSettings, DaqpStatus};
use servoscope::control::mpc::qp::{
    self, DenseQp, QpAlgorithm, QpMethod, QpSettings, QpSolver, QpStatus, RowKey,
};
use servoscope::math::{DMat, DVec, Real};
use std::fmt::Write as _;
use std::path::Path;

/// The bound on every scaled KKT residual.
const KKT_TOLERANCE: Real = 1e-9;
/// Rounds of the reference's polishing (one row leaves or joins per round).
const POLISH_ROUNDS: usize = 30;
/// The bound on ‖x − x_ref‖₂ / (1 + ‖x‖₂).
const SOLUTION_TOLERANCE: Real = 1e-7;

// ---------------------------------------------------------------------------------------
// KKT residuals and the reference solver.

/// Scaled KKT residuals (module docs).
#[derive(Debug, Clone, Copy, Default)]
struct Kkt {
    stationarity: Real,
    primal: Real,
    dual: Real,
    complementarity: Real,
}

impl Kkt {
    fn worst(&self) -> Real {
        self.stationarity
            .max(self.primal)
            .max(self.dual)
            .max(self.complementarity)
    }

    fn max(self, o: Kkt) -> Kkt {
        Kkt {
            stationarity: self.stationarity.max(o.stationarity),
            primal: self.primal.max(o.primal),
            dual: self.dual.max(o.dual),
            complementarity: self.complementarity.max(o.complementarity),
        }
    }
}

/// The KKT residuals of x with multipliers `lambda` (one per row of A).
fn kkt(qp: &DenseQp, x: &DVec, lambda: &DVec) -> Kkt {
    let hx = &qp.hessian * x;
    let atl = qp.a.transpose() * lambda;
    let grad = &hx + &qp.gradient + &atl;
    let scale = 1.0 + hx.amax().max(qp.gradient.amax()).max(atl.amax());
    let lmax = 1.0 + lambda.amax();
    let ax = &qp.a * x;
    let mut out = Kkt {
        stationarity: grad.amax() / scale,
        ..Kkt::default()
    };
    for i in 0..qp.b.len() {
        let b = qp.b[i];
        let r = ax[i] - b;
        out.primal = out.primal.max(r.max(0.0) / (1.0 + b.abs()));
        out.dual = out.dual.max((-lambda[i]).max(0.0) / lmax);
        // Either the multiplier or the slack must vanish: the smaller of the two, each
        // relative to its scale (the slack to that of the row's terms).
        let row_scale = 1.0 + b.abs() + qp.a.row(i).abs().sum() * x.amax();
        let pair = (lambda[i].abs() / lmax).min(r.abs() / row_scale);
        out.complementarity = out.complementarity.max(pair);
    }
    out
}

/// λ over all rows from a working set and its multipliers.
fn full_multipliers(rows: usize, active: &[usize], multipliers: &[Real]) -> DVec {
    let mut l = DVec::zeros(rows);
    for (&r, &v) in active.iter().zip(multipliers) {
        l[r] = v;
    }
    l
}

/// What clarabel says.
enum Reference {
    /// x, its KKT residuals and whether it was polished.
    Solved {
        x: DVec,
        kkt: Kkt,
        polished: bool,
    },
    Infeasible,
}

/// clarabel directly (not through `qp::QpSolver`): all rows, tolerances 1e-10.
fn clarabel(qp: &DenseQp) -> (clarabel::solver::SolverStatus, DVec, DVec, DVec) {
    let tol = 1e-10;
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
    let n = qp.gradient.len();
    let upper = DMat::from_fn(n, n, |i, j| if i <= j { qp.hessian[(i, j)] } else { 0.0 });
    let p = CscMatrix::from(
        upper
            .row_iter()
            .map(|r| r.iter().copied().collect::<Vec<_>>())
            .collect::<Vec<_>>()
            .iter(),
    );
    let a = CscMatrix::from(
        qp.a.row_iter()
            .map(|r| r.iter().copied().collect::<Vec<_>>())
            .collect::<Vec<_>>()
            .iter(),
    );
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(500)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .tol_infeas_abs(1e-10)
        .tol_infeas_rel(1e-10)
        .build()
        .unwrap();
    let cones = [NonnegativeConeT(qp.b.len())];
    let mut solver = DefaultSolver::new(
        &p,
        qp.gradient.as_slice(),
        &a,
        qp.b.as_slice(),
        &cones,
        settings,
    )
    .unwrap();
    solver.solve();
    let s = &solver.solution;
    (
        s.status,
        DVec::from_column_slice(&s.x),
        DVec::from_column_slice(&s.z),
        DVec::from_column_slice(&s.s),
    )
}

/// The equality-constrained QP on `rows` solved exactly: the KKT system
/// [H A_Sᵀ; A_S 0] [x; λ_S] = [−f; b_S] by LU with full pivoting and two rounds of iterative
/// refinement (a range-space solve through H⁻¹ loses digits when x₀ = −H⁻¹f is far larger
/// than x). x and λ over all rows; `None` when the system is singular (dependent rows).
fn polish(qp: &DenseQp, rows: &[usize]) -> Option<(DVec, DVec)> {
    let n = qp.gradient.len();
    let k = rows.len();
    let mut kkt_matrix = DMat::zeros(n + k, n + k);
    kkt_matrix.view_mut((0, 0), (n, n)).copy_from(&qp.hessian);
    for (i, &r) in rows.iter().enumerate() {
        for c in 0..n {
            kkt_matrix[(n + i, c)] = qp.a[(r, c)];
            kkt_matrix[(c, n + i)] = qp.a[(r, c)];
        }
    }
    let mut rhs = DVec::zeros(n + k);
    rhs.rows_mut(0, n).copy_from(&(-&qp.gradient));
    for (i, &r) in rows.iter().enumerate() {
        rhs[n + i] = qp.b[r];
    }
    let lu = kkt_matrix.clone().full_piv_lu();
    let mut sol = lu.solve(&rhs)?;
    for _ in 0..2 {
        let residual = &rhs - &kkt_matrix * &sol;
        sol += lu.solve(&residual)?;
    }
    if sol.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut lambda = DVec::zeros(qp.b.len());
    for (i, &r) in rows.iter().enumerate() {
        lambda[r] = sol[n + i];
    }
    Some((sol.rows(0, n).into_owned(), lambda))
}

/// λ ≥ 0 on `rows` minimising ‖Hx + f + A_rowsᵀ λ‖₂ (Lawson and Hanson's NNLS), over all
/// rows.
fn nonnegative_multipliers(qp: &DenseQp, x: &DVec, rows: &[usize]) -> DVec {
    let n = x.len();
    let k = rows.len();
    let c = DMat::from_fn(n, k, |i, j| qp.a[(rows[j], i)]);
    let d = -(&qp.hessian * x + &qp.gradient);
    let mut lambda = DVec::zeros(k);
    let mut passive = vec![false; k];
    // The least-squares solution on the passive columns.
    let solve = |passive: &[bool]| -> DVec {
        let cols: Vec<usize> = (0..k).filter(|&j| passive[j]).collect();
        let cp = DMat::from_fn(n, cols.len(), |i, j| c[(i, cols[j])]);
        let sol = cp.svd(true, true).solve(&d, 1e-14).unwrap();
        let mut full = DVec::zeros(k);
        for (j, &col) in cols.iter().enumerate() {
            full[col] = sol[j];
        }
        full
    };
    for _ in 0..3 * k + 10 {
        let w = c.transpose() * (&d - &c * &lambda);
        let next = (0..k)
            .filter(|&j| !passive[j] && w[j] > 1e-12 * (1.0 + d.amax()))
            .max_by(|&a, &b| w[a].total_cmp(&w[b]));
        let Some(j) = next else { break };
        passive[j] = true;
        loop {
            let trial = solve(&passive);
            if (0..k).all(|j| !passive[j] || trial[j] > 0.0) {
                lambda = trial;
                break;
            }
            // Step back to the first passive entry that reaches zero.
            let mut alpha = 1.0;
            for j in 0..k {
                if passive[j] && trial[j] <= 0.0 {
                    alpha = Real::min(alpha, lambda[j] / (lambda[j] - trial[j]));
                }
            }
            lambda += (trial - &lambda) * alpha;
            for j in 0..k {
                if passive[j] && lambda[j] <= 1e-15 {
                    passive[j] = false;
                    lambda[j] = 0.0;
                }
            }
        }
    }
    full_multipliers(qp.b.len(), rows, lambda.as_slice())
}

/// The rows clarabel has active (z_i > s_i), most clearly active (largest z_i / s_i)
/// first, skipping each row that depends linearly on those already taken (modified
/// Gram–Schmidt with a relative tolerance 1e-9): several active rows are often dependent
/// (a box and a rate row that meet), and the KKT system needs independent ones.
fn independent_active_rows(qp: &DenseQp, z: &DVec, s: &DVec) -> Vec<usize> {
    let mut candidates: Vec<usize> = (0..qp.b.len()).filter(|&i| z[i] > s[i]).collect();
    candidates.sort_by(|&a, &b| (z[b] / s[b].max(1e-300)).total_cmp(&(z[a] / s[a].max(1e-300))));
    let mut basis: Vec<DVec> = Vec::new();
    let mut rows = Vec::new();
    for r in candidates {
        let a = qp.a.row(r).transpose();
        let mut v = a.clone();
        for _ in 0..2 {
            for q in &basis {
                v -= q * q.dot(&v);
            }
        }
        if v.norm() > 1e-9 * a.norm() {
            basis.push(v.normalize());
            rows.push(r);
        }
    }
    rows.sort_unstable();
    rows
}

/// clarabel's answer, polished (module docs): the equality-constrained QP on the rows
/// clarabel has active (z_i > s_i), solved exactly; while that point fails the KKT check,
/// the row with the most negative multiplier leaves the set (or, when none is negative,
/// the most violated row joins it), up to [`POLISH_ROUNDS`] rounds. `polished` says whether the polished point passed; otherwise the
/// reference is clarabel's own x (and the check fails unless that passes the KKT check).
fn reference(qp: &DenseQp) -> Reference {
    use clarabel::solver::SolverStatus as S;
    let (status, x, z, s) = clarabel(qp);
    match status {
        S::PrimalInfeasible | S::AlmostPrimalInfeasible => return Reference::Infeasible,
        S::Solved | S::AlmostSolved => {}
        other => panic!("clarabel: {other:?}"),
    }
    let candidates: Vec<usize> = (0..qp.b.len()).filter(|&i| z[i] > s[i]).collect();
    let mut active = independent_active_rows(qp, &z, &s);
    for _ in 0..POLISH_ROUNDS {
        let Some((xp, lp)) = polish(qp, &active) else {
            break;
        };
        let kp = kkt(qp, &xp, &lp);
        // Dependent active rows have many multiplier vectors: also the non-negative one
        // that fits best over clarabel's active rows (those active at the polished point)
        // and these.
        // (Only rows active at the polished point can carry a multiplier.)
        let ax = &qp.a * &xp;
        let mut rows: Vec<usize> = candidates
            .iter()
            .copied()
            .filter(|&r| (qp.b[r] - ax[r]).abs() <= KKT_TOLERANCE * (1.0 + qp.b[r].abs()))
            .collect();
        rows.extend(&active);
        rows.sort_unstable();
        rows.dedup();
        let nn = nonnegative_multipliers(qp, &xp, &rows);
        let kn = kkt(qp, &xp, &nn);
        if kn.worst() <= KKT_TOLERANCE {
            return Reference::Solved {
                x: xp,
                kkt: kn,
                polished: true,
            };
        }
        if kp.worst() <= KKT_TOLERANCE {
            return Reference::Solved {
                x: xp,
                kkt: kp,
                polished: true,
            };
        }
        // One row at a time: the most negative multiplier leaves, else the most violated
        // row joins.
        let most_negative = active
            .iter()
            .copied()
            .filter(|&r| lp[r] < -KKT_TOLERANCE * (1.0 + lp.amax()))
            .min_by(|&a, &b| lp[a].total_cmp(&lp[b]));
        if let Some(r) = most_negative {
            active.retain(|&a| a != r);
            continue;
        }
        let ax = &qp.a * &xp;
        let most_violated = (0..qp.b.len())
            .filter(|&r| ax[r] - qp.b[r] > KKT_TOLERANCE * (1.0 + qp.b[r].abs()))
            .max_by(|&a, &b| (ax[a] - qp.b[a]).total_cmp(&(ax[b] - qp.b[b])));
        match most_violated {
            Some(r) => active.push(r),
            None => break,
        }
    }
    let k = kkt(qp, &x, &z);
    Reference::Solved {
        x,
        kkt: k,
        polished: false,
    }
}

/// The outcome of one QP, for the test's summary.
#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    solved: usize,
    infeasible: usize,
    polished: usize,
    worst_difference: Real,
    worst_kkt: Kkt,
    worst_reference_kkt: Kkt,
    iterations: u64,
    max_iterations: u32,
    active_rows: usize,
    /// Solved with no active row.
    unconstrained: usize,
}

impl Tally {
    fn summary(&self, what: &str) -> String {
        format!(
            "{what}: {} solved ({} references polished), {} infeasible; worst ‖x − x_ref‖/(1 + ‖x‖) \
             {:.2e}; worst KKT {:?}; reference KKT {:?}; iterations mean {:.1} max {}; active rows {} ({} unconstrained)",
            self.solved,
            self.polished,
            self.infeasible,
            self.worst_difference,
            self.worst_kkt,
            self.worst_reference_kkt,
            self.iterations as Real / (self.solved + self.infeasible).max(1) as Real,
            self.max_iterations,
            self.active_rows,
            self.unconstrained,
        )
    }
}

/// Solves `qp` with `solver` from the working set `warm` and checks it against the
/// reference; panics with `label` on a failure.
fn check(solver: &mut Daqp, qp: &DenseQp, warm: &[usize], label: &str, tally: &mut Tally) {
    let settings = DaqpSettings::default();
    let status = solver.solve(&qp.hessian, &qp.gradient, &qp.a, &qp.b, warm, &settings);
    tally.iterations += u64::from(solver.iterations());
    tally.max_iterations = tally.max_iterations.max(solver.iterations());
    match reference(qp) {
        Reference::Infeasible => {
            assert_eq!(
                status,
                DaqpStatus::Infeasible,
                "{label}: clarabel says infeasible"
            );
            tally.infeasible += 1;
        }
        Reference::Solved {
            x: x_ref,
            kkt: k_ref,
            polished,
        } => {
            assert_eq!(status, DaqpStatus::Solved, "{label}");
            assert!(
                k_ref.worst() <= KKT_TOLERANCE,
                "{label}: the reference itself fails the KKT check: {k_ref:?}"
            );
            let x = DVec::from_column_slice(solver.x());
            let lambda = full_multipliers(qp.b.len(), solver.active_rows(), solver.multipliers());
            let k = kkt(qp, &x, &lambda);
            assert!(k.worst() <= KKT_TOLERANCE, "{label}: KKT {k:?}");
            let diff = (&x - &x_ref).norm() / (1.0 + x.norm());
            assert!(
                diff <= SOLUTION_TOLERANCE,
                "{label}: ‖x − x_ref‖/(1 + ‖x‖) = {diff:.2e} (reference polished: {polished})"
            );
            tally.solved += 1;
            tally.polished += usize::from(polished);
            tally.worst_difference = tally.worst_difference.max(diff);
            tally.worst_kkt = tally.worst_kkt.max(k);
            tally.worst_reference_kkt = tally.worst_reference_kkt.max(k_ref);
            tally.active_rows += solver.active_rows().len();
            tally.unconstrained += usize::from(solver.active_rows().is_empty());
        }
    }
}

/// The rows of `qp` whose keys were among `previous` one stage later: the KMPC's warm start
/// (the receding horizon moves each constraint one step earlier).
fn shifted(qp: &DenseQp, previous: &[RowKey]) -> Vec<usize> {
    (0..qp.b.len())
        .filter(|&r| {
            let k = qp.keys[r];
            previous.iter().any(|a| {
                a.family == k.family
                    && a.index == k.index
                    && a.upper == k.upper
                    && a.step == k.step + 1
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// Random QPs of the KMPC's shapes.

/// Horizon, torques per stage and feature coordinates per stage of the KMPC on
/// `han2024_2dof` (N = 15, two joints, four points).
const STAGES: usize = 15;
const JOINTS: usize = 2;
const OUTPUTS: usize = 8;

fn key(family: u8, step: usize, index: usize, upper: bool) -> RowKey {
    RowKey {
        family,
        step: step as u32,
        index: index as u32,
        upper,
    }
}

/// A random condensed prediction Φ (STAGES·OUTPUTS × STAGES·JOINTS), block lower-triangular
/// Toeplitz with zero diagonal blocks as the KMPC's (τ(i) acts on s from step i + 2), its
/// blocks growing with the lag, of a random overall size.
fn random_phi(rng: &mut ChaCha8Rng) -> DMat {
    let scale = 10f64.powf(rng.random_range(-0.5..1.0));
    let blocks: Vec<DMat> = (0..STAGES)
        .map(|lag| {
            DMat::from_fn(OUTPUTS, JOINTS, |_, _| {
                lag as Real * scale * rng.random_range(-1.0..1.0)
            })
        })
        .collect();
    let mut phi = DMat::zeros(STAGES * OUTPUTS, STAGES * JOINTS);
    for i in 0..STAGES {
        for j in 0..i {
            phi.view_mut((i * OUTPUTS, j * JOINTS), (OUTPUTS, JOINTS))
                .copy_from(&blocks[i - j]);
        }
    }
    phi
}

/// A row as (column, value) pairs, its bound and its key.
type SparseRow = (Vec<(usize, Real)>, Real, RowKey);

/// A random QP of the KMPC's shape: H = 2ΦᵀQΦ + ridge (Q = 1, terminal 100), f = 2ΦᵀQe
/// for a random tracking error e; box rows ±τ_max on every torque, rate rows
/// |τ_k − τ_{k−1}| ≤ Δ (τ_{−1} = τ_prev), 0–40 dense visibility-like rows ±Φ_r τ ≤ c
/// (feasible by construction: c is met by a random admissible torque sequence with a
/// random margin, zero for some); with `slack`, one more variable ε ≥ 0 subtracted from
/// every visibility row and penalised by w(ε + ε²), whose margins may then be negative.
fn random_kmpc_qp(rng: &mut ChaCha8Rng, slack: bool) -> DenseQp {
    // (The KMPC's own: ridge 2·G* = 0.2, largest eigenvalue of H ≈ 6e5.)
    let nu = STAGES * JOINTS;
    let nv = nu + usize::from(slack);
    let phi = random_phi(rng);
    let mut q = DVec::from_element(STAGES * OUTPUTS, 1.0);
    q.rows_mut((STAGES - 1) * OUTPUTS, OUTPUTS).fill(100.0);
    let error_px = 10f64.powf(rng.random_range(-1.0..2.6));
    let e = DVec::from_fn(STAGES * OUTPUTS, |_, _| {
        error_px * rng.random_range(-1.0..1.0)
    });
    let qphi = DMat::from_fn(STAGES * OUTPUTS, nu, |r, c| q[r] * phi[(r, c)]);
    let ridge = 10f64.powf(rng.random_range(-1.7..0.3));
    let mut h = DMat::zeros(nv, nv);
    h.view_mut((0, 0), (nu, nu))
        .copy_from(&(phi.transpose() * &qphi * 2.0 + DMat::identity(nu, nu) * ridge));
    let mut f = DVec::zeros(nv);
    f.rows_mut(0, nu).copy_from(&(qphi.transpose() * &e * 2.0));
    let tau_max = 10.0;
    let rate = 10f64.powf(rng.random_range(-1.0..0.5));
    // (At rest in some: then a small error leaves the minimiser unconstrained.)
    let at_rest = rng.random_bool(0.2);
    let tau_prev: Vec<Real> = (0..JOINTS)
        .map(|_| {
            if at_rest {
                0.0
            } else {
                rng.random_range(-tau_max..tau_max)
            }
        })
        .collect();
    let mut rows: Vec<SparseRow> = Vec::new();
    for i in 0..STAGES {
        for j in 0..JOINTS {
            for (upper, sign) in [(true, 1.0), (false, -1.0)] {
                rows.push((vec![(i * JOINTS + j, sign)], tau_max, key(0, i, j, upper)));
            }
        }
    }
    for i in 0..STAGES {
        for (j, prev) in tau_prev.iter().enumerate() {
            let k = i * JOINTS + j;
            for (upper, sign) in [(true, 1.0), (false, -1.0)] {
                let mut a = vec![(k, sign)];
                let bound = if i == 0 {
                    rate + sign * prev
                } else {
                    a.push((k - JOINTS, -sign));
                    rate
                };
                rows.push((a, bound, key(1, i, j, upper)));
            }
        }
    }
    // An admissible torque sequence: a random walk within the rate and box bounds.
    let mut walk = DVec::zeros(nu);
    for i in 0..STAGES {
        for j in 0..JOINTS {
            let prev = if i == 0 {
                tau_prev[j]
            } else {
                walk[(i - 1) * JOINTS + j]
            };
            walk[i * JOINTS + j] =
                (prev + rate * rng.random_range(-1.0..1.0)).clamp(-tau_max, tau_max);
        }
    }
    let s_walk = &phi * &walk;
    let mut dense: Vec<(DVec, Real, RowKey)> = Vec::new();
    for _ in 0..rng.random_range(0..=40) {
        let r = rng.random_range(OUTPUTS..STAGES * OUTPUTS);
        let upper = rng.random_bool(0.5);
        let sign = if upper { 1.0 } else { -1.0 };
        let margin = if rng.random_bool(0.2) {
            0.0
        } else if slack && rng.random_bool(0.3) {
            -rng.random_range(0.0..20.0)
        } else {
            rng.random_range(0.0..50.0)
        };
        let row = DVec::from_fn(nv, |c, _| if c < nu { sign * phi[(r, c)] } else { -1.0 });
        let k = key(2, r / OUTPUTS, r % OUTPUTS, upper);
        if dense.iter().any(|d| d.2 == k) {
            continue;
        }
        dense.push((row, sign * s_walk[r] + margin, k));
    }
    let m = rows.len() + dense.len() + usize::from(slack);
    let mut a = DMat::zeros(m, nv);
    let mut b = DVec::zeros(m);
    let mut keys = Vec::with_capacity(m);
    for (i, (entries, bound, k)) in rows.iter().enumerate() {
        for &(c, v) in entries {
            a[(i, c)] = v;
        }
        b[i] = *bound;
        keys.push(*k);
    }
    let lazy_start = rows.len();
    for (d, (row, bound, k)) in dense.iter().enumerate() {
        a.row_mut(lazy_start + d).copy_from(&row.transpose());
        b[lazy_start + d] = *bound;
        keys.push(*k);
    }
    if slack {
        let w = 1e4;
        h[(nu, nu)] = 2.0 * w;
        f[nu] = w;
        a[(m - 1, nu)] = -1.0;
        keys.push(key(3, 0, 0, false));
    }
    DenseQp {
        hessian: h,
        gradient: f,
        a,
        b,
        lazy_rows: lazy_start..lazy_start + dense.len(),
        keys,
    }
}

/// ≥ 1000 random QPs of the KMPC's shapes (a third with the slack), seeded: the solution
/// matches the reference and the KKT conditions hold (module docs). Each QP is solved
/// cold and warm (from the reference's active rows shifted by one stage, as the KMPC
/// does, and from a random subset of rows: dependent or not, dual feasible or not).
#[test]
fn matches_clarabel_on_random_kmpc_shaped_qps() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut solver = Daqp::default();
    let (mut cold, mut warm) = (Tally::default(), Tally::default());
    for case in 0..1050 {
        let qp = random_kmpc_qp(&mut rng, case % 3 == 2);
        check(
            &mut solver,
            &qp,
            &[],
            &format!("case {case} cold"),
            &mut cold,
        );
        // A warm start: the rows the cold solve left active, shifted one stage earlier,
        // and some random rows.
        let active: Vec<RowKey> = solver.active_rows().iter().map(|&r| qp.keys[r]).collect();
        let mut start = shifted(&qp, &active);
        for _ in 0..rng.random_range(0..4) {
            start.push(rng.random_range(0..qp.b.len()));
        }
        check(
            &mut solver,
            &qp,
            &start,
            &format!("case {case} warm"),
            &mut warm,
        );
    }
    println!("{}", cold.summary("random, cold"));
    println!("{}", warm.summary("random, warm"));
    // The rows were active often, and some problems had the minimiser unconstrained.
    assert!(
        cold.active_rows > 5 * cold.solved,
        "{}",
        cold.summary("cold")
    );
    assert!(cold.unconstrained > 0, "{}", cold.summary("cold"));
}

/// Infeasible QPs, constructed: a bound pair that contradicts itself, a visibility row no
/// admissible torque sequence can meet, a zero row with a negative bound, and the rate
/// rows against a box that excludes τ_prev's reach. clarabel says infeasible; the dual
/// active set, cold and warm, never says solved, and says infeasible itself on all but a
/// few (the dual is unbounded, and on those its iterates grow until the factor loses its
/// accuracy: it then says so, and `QpSolver` asks clarabel, so that the QP solver as the
/// KMPC uses it reports every one infeasible).
#[test]
fn reports_constructed_infeasible_qps() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut solver = Daqp::default();
    let settings = DaqpSettings::default();
    let mut qp_solver = QpSolver::default();
    let daqp_settings = QpSettings {
        algorithm: QpAlgorithm::Daqp,
        ..QpSettings::default()
    };
    let (mut detected, mut cases, mut undetected) = (0, 0, Vec::new());
    for case in 0..200 {
        let slack = case % 3 == 2;
        let mut qp = random_kmpc_qp(&mut rng, slack);
        let (m, n) = qp.a.shape();
        let mut extra: Vec<(DVec, Real)> = Vec::new();
        match case % 4 {
            0 => {
                // τ_k ≤ c and −τ_k ≤ −c − δ.
                let k = rng.random_range(0..STAGES * JOINTS);
                let c = rng.random_range(-5.0..5.0);
                let delta = 10f64.powf(rng.random_range(-6.0..0.0));
                extra.push((DVec::from_fn(n, |i, _| if i == k { 1.0 } else { 0.0 }), c));
                extra.push((
                    DVec::from_fn(n, |i, _| if i == k { -1.0 } else { 0.0 }),
                    -c - delta,
                ));
            }
            1 => {
                // A dense row beyond the reach of the box: Σ|a_c|·τ_max < −b.
                let row = DVec::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
                let reach: Real = row.iter().map(|v| v.abs() * 10.0).sum();
                extra.push((row, -reach - rng.random_range(0.01..10.0)));
            }
            2 => extra.push((DVec::zeros(n), -rng.random_range(1e-3..1.0))),
            _ => {
                // τ_{14} ≥ τ_prev + 15·Δ + δ cannot be reached at the rate Δ.
                let j = rng.random_range(0..JOINTS);
                let k = (STAGES - 1) * JOINTS + j;
                let rate_row = (0..m).find(|&r| qp.keys[r] == key(1, 1, 0, true)).unwrap();
                let rate = qp.b[rate_row];
                let first = (0..m).find(|&r| qp.keys[r] == key(1, 0, j, true)).unwrap();
                let tau_prev = qp.b[first] - rate;
                let target = tau_prev + (STAGES as Real) * rate + 1e-3;
                if target < 10.0 {
                    extra.push((
                        DVec::from_fn(n, |i, _| if i == k { -1.0 } else { 0.0 }),
                        -target,
                    ));
                } else {
                    extra.push((DVec::zeros(n), -1.0));
                }
            }
        }
        let rows = m + extra.len();
        let mut a = DMat::zeros(rows, n);
        a.view_mut((0, 0), (m, n)).copy_from(&qp.a);
        let mut b = DVec::zeros(rows);
        b.rows_mut(0, m).copy_from(&qp.b);
        for (k, (row, bound)) in extra.iter().enumerate() {
            a.row_mut(m + k).copy_from(&row.transpose());
            if slack {
                // (Only the visibility rows are softened.)
                a[(m + k, n - 1)] = 0.0;
            }
            b[m + k] = *bound;
            qp.keys.push(key(4, k, 0, true));
        }
        qp.a = a;
        qp.b = b;
        assert!(
            matches!(reference(&qp), Reference::Infeasible),
            "case {case}"
        );
        for warm in [vec![], vec![m, (m + 1).min(rows - 1)]] {
            let status = solver.solve(&qp.hessian, &qp.gradient, &qp.a, &qp.b, &warm, &settings);
            assert_ne!(status, DaqpStatus::Solved, "case {case}");
            if status == DaqpStatus::Infeasible {
                detected += 1;
            } else {
                undetected.push((case, status));
            }
            cases += 1;
        }
        let out = qp_solver.solve(&qp, &daqp_settings);
        assert_eq!(
            out.status,
            QpStatus::Infeasible,
            "case {case}: {:?}",
            out.method
        );
    }
    println!(
        "infeasible: the dual active set says so on {detected} of {cases}; not on {undetected:?}"
    );
    assert!(detected * 50 >= cases * 49, "{detected} of {cases}");
}

/// H that is not positive definite is reported as such, and a NaN as non-finite data.
#[test]
fn reports_an_indefinite_hessian_and_non_finite_data() {
    let mut solver = Daqp::default();
    let s = DaqpSettings::default();
    let h = DMat::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    let f = DVec::from_column_slice(&[1.0, 1.0]);
    let a = DMat::from_row_slice(1, 2, &[1.0, 0.0]);
    let b = DVec::from_column_slice(&[1.0]);
    assert_eq!(
        solver.solve(&h, &f, &a, &b, &[], &s),
        DaqpStatus::NotPositiveDefinite
    );
    let semidefinite = DMat::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
    assert_eq!(
        solver.solve(&semidefinite, &f, &a, &b, &[], &s),
        DaqpStatus::NotPositiveDefinite
    );
    let nan = DVec::from_column_slice(&[Real::NAN]);
    assert_eq!(
        solver.solve(&DMat::identity(2, 2), &f, &a, &nan, &[], &s),
        DaqpStatus::NonFinite
    );
    // The iteration cap.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let qp = random_kmpc_qp(&mut rng, false);
    let capped = DaqpSettings {
        max_iterations: 1,
        ..DaqpSettings::default()
    };
    let status = solver.solve(&qp.hessian, &qp.gradient, &qp.a, &qp.b, &[], &capped);
    let full = solver.solve(&qp.hessian, &qp.gradient, &qp.a, &qp.b, &[], &s);
    assert_eq!(full, DaqpStatus::Solved);
    assert!(
        solver.iterations() > 1,
        "a QP that needs more than one iteration"
    );
    assert_eq!(status, DaqpStatus::IterationLimit);
}

// ---------------------------------------------------------------------------------------
// QPs recorded from the KMPC (tests/data/kmpc_qps.txt).

/// The recorded QPs, relative to the crate.
const DUMP: &str = "tests/data/kmpc_qps.txt";
/// The runs recorded: `han2024_2dof`, `arkf_kmpc`, pixel noise σ (px) and seed.
const DUMP_RUNS: [(Real, u64); 3] = [(0.0, 1), (1.0, 1), (1.0, 2)];
/// The recorded run length, s.
const DUMP_SECS: Real = 1.5;
/// The QPs kept from each run (record indices; consecutive, so that the warm start from
/// the previous one is the KMPC's): the saturated transient and a stretch near the goal.
const DUMP_WINDOWS: [std::ops::Range<usize>; 2] = [0..50, 110..140];

/// One recorded KMPC QP as the dump holds it: what the KMPC built it from.
#[derive(Debug, Clone, PartialEq)]
struct DumpedQp {
    /// `sigma=… seed=… index=…`.
    label: String,
    /// The KMPC settings row of [`servoscope::control::mpc::qp::RecordedQp`]: horizon N,
    /// feature weight, terminal weight, torque weight, 1 for the `increment` torque cost,
    /// Δτ_max, 1 with visibility, margin px, image width and height px, slack weight (NaN:
    /// none).
    settings: Vec<Real>,
    tau_prev: DVec,
    tau_max: DVec,
    s_des: DVec,
    /// The free response s̄ (N·p).
    free: DVec,
    /// Φ's Toeplitz factors: L (p × k) and [D_0 … D_{N−1}] (k × N·m).
    left: DMat,
    right: DMat,
    /// The rows' keys, in order.
    keys: Vec<RowKey>,
}

impl DumpedQp {
    /// The inputs as [`qp::RecordedQp`] names them.
    fn inputs(&self) -> Vec<(&'static str, DMat)> {
        let column = |v: &DVec| DMat::from_column_slice(v.len(), 1, v.as_slice());
        vec![
            ("left", self.left.clone()),
            ("right", self.right.clone()),
            ("free", column(&self.free)),
            ("s_des", column(&self.s_des)),
            ("tau_prev", column(&self.tau_prev)),
            ("tau_max", column(&self.tau_max)),
            (
                "settings",
                DMat::from_row_slice(1, self.settings.len(), &self.settings),
            ),
        ]
    }

    /// The QP, rebuilt by the KMPC's own builder (its rows' keys checked against the dump's).
    fn qp(&self) -> DenseQp {
        let qp = servoscope::control::mpc::rebuild_recorded_qp(&self.inputs());
        assert_eq!(qp.keys, self.keys, "{}: the rows", self.label);
        qp
    }

    /// From a recorded QP.
    fn from_recorded(label: String, rec: &qp::RecordedQp) -> Self {
        let input = |name: &str| {
            rec.inputs
                .iter()
                .find(|(n, _)| *n == name)
                .unwrap_or_else(|| panic!("no input {name}"))
                .1
                .clone()
        };
        let column = |name: &str| DVec::from_column_slice(input(name).as_slice());
        DumpedQp {
            label,
            settings: input("settings").as_slice().to_vec(),
            tau_prev: column("tau_prev"),
            tau_max: column("tau_max"),
            s_des: column("s_des"),
            free: column("free"),
            left: input("left"),
            right: input("right"),
            keys: rec.qp.keys.clone(),
        }
    }
}

/// The text of a number that reads back to the same f64.
fn num(v: Real) -> String {
    format!("{v:e}")
}

fn nums(values: &[Real]) -> String {
    values.iter().map(|&v| num(v)).collect::<Vec<_>>().join(" ")
}

fn key_token(k: &RowKey) -> String {
    format!(
        "{}.{}.{}{}",
        k.family,
        k.step,
        k.index,
        if k.upper { 'u' } else { 'l' }
    )
}

/// The dump's text: a header, then per QP the lines `qp <label>`, `settings …`,
/// `tau_prev …`, `tau_max …`, `s_des …`, `free …`, `left <rows> <cols> …` and
/// `right <rows> <cols> …` (Φ's Toeplitz factors, column-major) and `rows …` (keys
/// `family.step.index` + `u`/`l`).
fn dump_text(qps: &[DumpedQp]) -> String {
    let mut out = String::new();
    writeln!(
        out,
        "# servoscope: QPs of `arkf_kmpc` on han2024_2dof, recorded by"
    )
    .unwrap();
    writeln!(
        out,
        "# `cargo test --release --locked regenerate_kmpc_qp_dump -- --ignored`"
    )
    .unwrap();
    writeln!(
        out,
        "# (tests/daqp.rs: the format and how a QP is rebuilt are documented there)."
    )
    .unwrap();
    for q in qps {
        writeln!(out, "qp {}", q.label).unwrap();
        writeln!(out, "settings {}", nums(&q.settings)).unwrap();
        writeln!(out, "tau_prev {}", nums(q.tau_prev.as_slice())).unwrap();
        writeln!(out, "tau_max {}", nums(q.tau_max.as_slice())).unwrap();
        writeln!(out, "s_des {}", nums(q.s_des.as_slice())).unwrap();
        writeln!(out, "free {}", nums(q.free.as_slice())).unwrap();
        for (tag, f) in [("left", &q.left), ("right", &q.right)] {
            let (r, c) = f.shape();
            writeln!(out, "{tag} {r} {c} {}", nums(f.as_slice())).unwrap();
        }
        let keys: Vec<String> = q.keys.iter().map(key_token).collect();
        writeln!(out, "rows {}", keys.join(" ")).unwrap();
    }
    out
}

fn parse_dump(text: &str) -> Vec<DumpedQp> {
    let mut out: Vec<DumpedQp> = Vec::new();
    let floats = |rest: &str| -> Vec<Real> {
        rest.split_whitespace()
            .map(|t| t.parse().unwrap_or_else(|_| panic!("number {t}")))
            .collect()
    };
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let (tag, rest) = line.split_once(' ').unwrap_or((line, ""));
        if tag == "qp" {
            out.push(DumpedQp {
                label: rest.to_string(),
                settings: Vec::new(),
                tau_prev: DVec::zeros(0),
                tau_max: DVec::zeros(0),
                s_des: DVec::zeros(0),
                free: DVec::zeros(0),
                left: DMat::zeros(0, 0),
                right: DMat::zeros(0, 0),
                keys: Vec::new(),
            });
            continue;
        }
        let q = out.last_mut().expect("a `qp` line first");
        match tag {
            "settings" => q.settings = floats(rest),
            "tau_prev" => q.tau_prev = DVec::from_vec(floats(rest)),
            "tau_max" => q.tau_max = DVec::from_vec(floats(rest)),
            "s_des" => q.s_des = DVec::from_vec(floats(rest)),
            "free" => q.free = DVec::from_vec(floats(rest)),
            "left" | "right" => {
                let v = floats(rest);
                let f = DMat::from_column_slice(v[0] as usize, v[1] as usize, &v[2..]);
                if tag == "left" {
                    q.left = f;
                } else {
                    q.right = f;
                }
            }
            "rows" => {
                q.keys = rest
                    .split_whitespace()
                    .map(|t| {
                        let (body, side) = t.split_at(t.len() - 1);
                        let f: Vec<u32> = body.split('.').map(|x| x.parse().unwrap()).collect();
                        RowKey {
                            family: f[0] as u8,
                            step: f[1],
                            index: f[2],
                            upper: side == "u",
                        }
                    })
                    .collect()
            }
            other => panic!("unknown line {other}"),
        }
    }
    out
}

/// Runs `arkf_kmpc` on han2024_2dof with pixel noise σ and `seed`, and returns every QP its
/// steps solved (through `qp::record_qps`).
fn record_run(sigma_px: Real, seed: u64, duration_secs: Real) -> Vec<qp::RecordedQp> {
    let mut scene = servoscope::scene::load("han2024_2dof").unwrap();
    scene.camera.noise = if sigma_px > 0.0 {
        servoscope::camera::PixelNoise::Gaussian { sigma_px }
    } else {
        servoscope::camera::PixelNoise::None
    };
    let controller = servoscope::control::resolve("arkf_kmpc", &scene.controller_presets).unwrap();
    let spec = servoscope::sim::RunSpec {
        controller,
        seed,
        duration_secs,
    };
    let (trace, recorded) =
        qp::record_qps(|| servoscope::sim::run_headless(&scene, &spec).unwrap());
    assert!(!trace.rows.is_empty());
    recorded
}

/// Writes `tests/data/kmpc_qps.txt` from fresh runs ([`DUMP_RUNS`], [`DUMP_SECS`],
/// [`DUMP_WINDOWS`]) and checks that every QP rebuilt from the file equals the one the
/// controller solved, entry by entry. Run it after a change to how the KMPC builds its QPs:
/// `cargo test --release --locked regenerate_kmpc_qp_dump -- --ignored`.
#[test]
#[ignore]
fn regenerate_kmpc_qp_dump() {
    let mut dumped = Vec::new();
    for (sigma, seed) in DUMP_RUNS {
        let recorded = record_run(sigma, seed, DUMP_SECS);
        for window in DUMP_WINDOWS {
            for index in window {
                let label = format!("sigma={sigma} seed={seed} index={index}");
                let d = DumpedQp::from_recorded(label, &recorded[index]);
                let rebuilt = d.qp();
                let rec = &recorded[index].qp;
                assert_eq!(rebuilt.hessian, rec.hessian, "{}: H", d.label);
                assert_eq!(rebuilt.gradient, rec.gradient, "{}: f", d.label);
                assert_eq!(rebuilt.a, rec.a, "{}: A", d.label);
                assert_eq!(rebuilt.b, rec.b, "{}: b", d.label);
                assert_eq!(rebuilt.lazy_rows, rec.lazy_rows, "{}: lazy rows", d.label);
                assert_eq!(rebuilt.keys, rec.keys, "{}: keys", d.label);
                dumped.push(d);
            }
        }
    }
    let text = dump_text(&dumped);
    // (It reads back: NaN ≠ NaN, so compared as text.)
    assert!(dump_text(&parse_dump(&text)) == text, "the text reads back");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(DUMP);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(&path, text).unwrap();
    println!("wrote {} QPs to {}", dumped.len(), path.display());
}

fn dumped_qps() -> Vec<DumpedQp> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(DUMP);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    parse_dump(&text)
}

/// The QPs recorded from `arkf_kmpc` runs (σ 0 and 1 px, two seeds; `DUMP`): each solved
/// cold and warm (from the previous QP's working set shifted one stage, as the KMPC does)
/// matches the reference and satisfies the KKT conditions (module docs), and `QpSolver`
/// with `QpAlgorithm::Daqp` gives the same minimisers along each run.
#[test]
fn matches_clarabel_on_recorded_kmpc_qps() {
    let dumped = dumped_qps();
    assert!(dumped.len() >= 200, "{} QPs", dumped.len());
    let mut solver = Daqp::default();
    let (mut cold, mut warm) = (Tally::default(), Tally::default());
    let mut previous: Vec<RowKey> = Vec::new();
    let mut qp_solver = QpSolver::default();
    let settings = QpSettings {
        algorithm: QpAlgorithm::Daqp,
        ..QpSettings::default()
    };
    let mut run = String::new();
    for d in &dumped {
        let this_run = d.label.split(" index").next().unwrap().to_string();
        if this_run != run {
            // A new run: no warm start from the last one.
            (previous, run, qp_solver) = (Vec::new(), this_run, QpSolver::default());
        }
        let qp = d.qp();
        check(
            &mut solver,
            &qp,
            &[],
            &format!("{} cold", d.label),
            &mut cold,
        );
        let start = shifted(&qp, &previous);
        check(
            &mut solver,
            &qp,
            &start,
            &format!("{} warm", d.label),
            &mut warm,
        );
        previous = solver.active_rows().iter().map(|&r| qp.keys[r]).collect();
        let out = qp_solver.solve(&qp, &settings);
        assert_eq!(
            (out.status, out.method),
            (QpStatus::Solved, QpMethod::Daqp),
            "{}",
            d.label
        );
        let x = DVec::from_column_slice(solver.x());
        let diff = (&out.x - &x).norm() / (1.0 + x.norm());
        assert!(
            diff <= SOLUTION_TOLERANCE,
            "{}: QpSolver {diff:.2e}",
            d.label
        );
    }
    println!("{}", cold.summary("recorded, cold"));
    println!("{}", warm.summary("recorded, warm"));
    assert!(
        warm.iterations * 2 < cold.iterations,
        "the warm start saves iterations"
    );
}

// ---------------------------------------------------------------------------------------
// The solver in `QpSolver` and in the KMPC.

/// `QpSolver` with `QpAlgorithm::Daqp` asks clarabel when the dual active set cannot run:
/// a positive semidefinite H (not definite) is solved by clarabel, and reported so.
#[test]
fn qp_solver_falls_back_to_clarabel_when_h_is_only_semidefinite() {
    let qp = DenseQp {
        hessian: DMat::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 0.0]),
        gradient: DVec::from_column_slice(&[-2.0, -1.0]),
        // x₀ ≤ 3, x₁ ≤ 2: the minimiser (1, 2).
        a: DMat::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1.0]),
        b: DVec::from_column_slice(&[3.0, 2.0]),
        lazy_rows: 0..0,
        keys: Vec::new(),
    };
    let settings = QpSettings {
        algorithm: QpAlgorithm::Daqp,
        ..QpSettings::default()
    };
    let out = QpSolver::default().solve(&qp, &settings);
    assert_eq!(
        (out.status, out.method),
        (QpStatus::Solved, QpMethod::Clarabel)
    );
    assert!(
        (out.x[0] - 1.0).abs() < 1e-6 && (out.x[1] - 2.0).abs() < 1e-6,
        "{}",
        out.x
    );
    // The same QP made definite is the dual active set's.
    let mut definite = qp.clone();
    definite.hessian[(1, 1)] = 1e-3;
    let out = QpSolver::default().solve(&definite, &settings);
    assert_eq!((out.status, out.method), (QpStatus::Solved, QpMethod::Daqp));
    assert_eq!(out.active, 1);
}

/// After the first solve of a size, a solve allocates nothing: counted by this test
/// binary's allocator, on this thread only, over the recorded QPs (solved cold and warm).
#[test]
fn a_solve_allocates_nothing_after_the_first() {
    let dumped = dumped_qps();
    let qps: Vec<DenseQp> = dumped.iter().take(60).map(DumpedQp::qp).collect();
    let settings = DaqpSettings::default();
    let mut solver = Daqp::default();
    // The largest first (the workspace grows to it), then the warm starts' row lists.
    let largest = qps.iter().max_by_key(|q| q.b.len()).unwrap();
    solver.solve(
        &largest.hessian,
        &largest.gradient,
        &largest.a,
        &largest.b,
        &[],
        &settings,
    );
    let starts: Vec<Vec<usize>> = qps
        .iter()
        .map(|q| (0..q.b.len()).step_by(7).collect())
        .collect();
    let before = allocations();
    let mut solved = 0;
    for (qp, start) in qps.iter().zip(&starts) {
        for warm in [&[][..], &start[..]] {
            let status = solver.solve(&qp.hessian, &qp.gradient, &qp.a, &qp.b, warm, &settings);
            solved += usize::from(status == DaqpStatus::Solved);
        }
    }
    let after = allocations();
    assert_eq!(solved, 2 * qps.len());
    assert_eq!(after - before, 0, "allocations in {} solves", 2 * qps.len());
}

/// Allocations made by this thread so far.
fn allocations() -> u64 {
    ALLOCATIONS.with(std::cell::Cell::get)
}

thread_local! {
    static ALLOCATIONS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// The system allocator, counting each thread's allocations (for
/// [`a_solve_allocates_nothing_after_the_first`]).
struct CountingAllocator;

// SAFETY: every call is forwarded to the system allocator unchanged; the count is a
// thread-local integer without a destructor.
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { std::alloc::System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { std::alloc::System.realloc(ptr, layout, size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static COUNTING_ALLOCATOR: CountingAllocator = CountingAllocator;

/// Runs `arkf_kmpc` on han2024_2dof with extra settings: the applied torques and each
/// step's `qp_method` scalar.
fn kmpc_run(extra: &[(&str, toml::Value)], duration_secs: Real) -> (Vec<Vec<Real>>, Vec<Real>) {
    use servoscope::telemetry::Telemetry;
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let mut controller =
        servoscope::control::resolve("arkf_kmpc", &scene.controller_presets).unwrap();
    for (k, v) in extra {
        controller.settings.insert(k.to_string(), v.clone());
    }
    let spec = servoscope::sim::RunSpec {
        controller,
        seed: 1,
        duration_secs,
    };
    let c = servoscope::sim::build_controller(&scene, &spec).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (tx, rx) = crossbeam_channel::unbounded();
    let io = servoscope::sim::RunIo {
        telemetry: Some(&tx),
        stop: &stop,
        steps_done: None,
    };
    let trace = servoscope::sim::run(&scene, &spec, c, io);
    drop(tx);
    let methods = rx
        .iter()
        .filter_map(|m| match m {
            Telemetry::Step { data, .. } => data
                .controller_scalars
                .iter()
                .find(|(k, _)| k == "qp_method")
                .map(|(_, v)| *v),
            _ => None,
        })
        .collect();
    (
        trace.rows.iter().map(|r| r.tau_nm.clone()).collect(),
        methods,
    )
}

/// `qp_algorithm = "daqp"` in the KMPC: every step's QP is the dual active set's
/// (`qp_method` 4), and the torques agree with the chain's over the first 10 steps to
/// 1e-6 N·m (both solve each QP exactly; the closed loop then amplifies the last bits, as
/// `mpc::the_exact_qp_shortcuts_agree_with_clarabel_in_closed_loop` says). A misspelt value
/// is an error naming the key.
#[test]
fn the_kmpc_solves_its_qps_with_daqp_when_asked() {
    let daqp = [("qp_algorithm", toml::Value::String("daqp".into()))];
    let chain = [("qp_algorithm", toml::Value::String("chain".into()))];
    let (tau_daqp, methods_daqp) = kmpc_run(&daqp, 1.0);
    let (tau_chain, methods_chain) = kmpc_run(&chain, 1.0);
    assert_eq!(methods_daqp.len(), tau_daqp.len());
    assert!(methods_daqp.iter().all(|&m| m == 4.0), "{methods_daqp:?}");
    assert!(methods_chain.iter().all(|&m| m < 4.0), "{methods_chain:?}");
    for (k, (a, b)) in tau_daqp.iter().zip(&tau_chain).take(10).enumerate() {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-6, "step {k}: {x} vs {y} N·m");
        }
    }
    let scene = servoscope::scene::load("han2024_2dof").unwrap();
    let mut bad = servoscope::control::resolve("arkf_kmpc", &scene.controller_presets).unwrap();
    bad.settings
        .insert("qp_algorithm".into(), toml::Value::String("fast".into()));
    let spec = servoscope::sim::RunSpec {
        controller: bad,
        seed: 1,
        duration_secs: 0.1,
    };
    let err = servoscope::sim::build_controller(&scene, &spec)
        .err()
        .expect("an error");
    assert!(err.to_string().contains("qp_algorithm"), "{err}");
}

/// A fixed workload for instruction counts (`valgrind --tool=callgrind` on this test): the
/// recorded QPs along their runs through `QpSolver` with `QpAlgorithm::Daqp`, as the KMPC
/// solves them (warm-started), five times over.
#[test]
#[ignore]
fn solve_the_recorded_qps_for_a_profile() {
    let qps: Vec<DenseQp> = dumped_qps().iter().map(DumpedQp::qp).collect();
    let settings = QpSettings {
        algorithm: QpAlgorithm::Daqp,
        ..QpSettings::default()
    };
    let mut iterations = 0;
    for _ in 0..5 {
        let mut solver = QpSolver::default();
        for qp in &qps {
            let out = solver.solve(qp, &settings);
            assert_eq!(out.status, QpStatus::Solved);
            iterations += out.iterations;
        }
    }
    println!("{} solves, {iterations} iterations", 5 * qps.len());
}
