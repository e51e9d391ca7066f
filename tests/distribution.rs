//! Results judged by their distribution, not their bits. Two QP solvers that agree to 1e-7
//! differ in the last bits, and a noisy closed loop turns that into another realisation of
//! the run, so bit identity under noise cannot be asked of a faster solver. Instead: on the
//! noisy KMPC study (three kinds × σ 0.5 and 1 px × 30 seeds) the final-error distributions
//! of the two QP algorithms (`qp_algorithm = "chain"`, the previous solver chain, and
//! `"daqp"`) must not differ by a two-sample Kolmogorov–Smirnov test nor by a Mann–Whitney
//! test at α = 0.01, and their convergence counts must agree within one run. At σ = 0 every
//! printed digit must stay (`tests/unchanged.rs`). The statistics are tested here on samples
//! whose answer is known (docs/PERFORMANCE.md, "Results by distribution").

use servoscope::camera::PixelNoise;
use servoscope::control::{ControllerKind, ResolvedController};
use servoscope::scene::{self, Scene};
use servoscope::sim::{self, RunSpec};

/// The significance level of both tests.
const ALPHA: f64 = 0.01;

/// The complementary error function (Numerical Recipes' `erfcc`, relative error < 1.2e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Sorts a sample; NaN (a run that ended non-finite) counts as the largest value.
fn sorted(v: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = v
        .iter()
        .map(|x| if x.is_nan() { f64::INFINITY } else { *x })
        .collect();
    v.sort_by(f64::total_cmp);
    v
}

/// Two-sided p-value of the Mann–Whitney U test (normal approximation with the tie
/// correction, no continuity correction).
fn mann_whitney_p(a: &[f64], b: &[f64]) -> f64 {
    let (n1, n2) = (a.len() as f64, b.len() as f64);
    let mut all: Vec<(f64, usize)> = sorted(a)
        .into_iter()
        .map(|x| (x, 0))
        .chain(sorted(b).into_iter().map(|x| (x, 1)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    // Mid-ranks of ties, and Σ(t³ − t) for the variance.
    let (mut rank_sum_a, mut ties) = (0.0, 0.0);
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let t = (j - i + 1) as f64;
        let mid = (i + j) as f64 / 2.0 + 1.0;
        rank_sum_a += mid * all[i..=j].iter().filter(|x| x.1 == 0).count() as f64;
        ties += t * t * t - t;
        i = j + 1;
    }
    let u = rank_sum_a - n1 * (n1 + 1.0) / 2.0;
    let n = n1 + n2;
    let var = n1 * n2 / 12.0 * ((n + 1.0) - ties / (n * (n - 1.0)));
    if var <= 0.0 {
        return 1.0; // every value tied
    }
    let z = (u - n1 * n2 / 2.0) / var.sqrt();
    erfc(z.abs() / std::f64::consts::SQRT_2).min(1.0)
}

/// Two-sample Kolmogorov–Smirnov: the statistic D and its asymptotic p-value (with the
/// small-sample correction of Stephens, as in Numerical Recipes' `kstwo`).
fn kolmogorov_smirnov(a: &[f64], b: &[f64]) -> (f64, f64) {
    let (a, b) = (sorted(a), sorted(b));
    let (n1, n2) = (a.len() as f64, b.len() as f64);
    let (mut i, mut j, mut d) = (0, 0, 0.0_f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / n1 - j as f64 / n2).abs());
    }
    let ne = (n1 * n2 / (n1 + n2)).sqrt();
    let lambda = (ne + 0.12 + 0.11 / ne) * d;
    // Q_KS(λ) = 2 Σ (−1)^{k−1} exp(−2 k² λ²), which tends to 1 as λ → 0 (where the series
    // converges too slowly to sum).
    if lambda < 0.2 {
        return (d, 1.0);
    }
    let mut q = 0.0;
    for k in 1..=100 {
        let k = k as f64;
        let term = 2.0 * (-1.0_f64).powf(k - 1.0) * (-2.0 * k * k * lambda * lambda).exp();
        q += term;
        if term.abs() < 1e-12 {
            break;
        }
    }
    (d, q.clamp(0.0, 1.0))
}

#[test]
fn the_two_sample_tests_give_the_textbook_values() {
    let a = [1.0, 2.0, 3.0, 4.0, 5.0];
    let b = [6.0, 7.0, 8.0, 9.0, 10.0];
    // U = 0, z = −12.5 / √(25·11/12) = −2.611: p = 0.00902.
    assert!(
        (mann_whitney_p(&a, &b) - 0.00902).abs() < 5e-5,
        "{}",
        mann_whitney_p(&a, &b)
    );
    // D = 1, λ = (√2.5 + 0.12 + 0.11/√2.5) = 1.7707: p = 2 e^{−2λ²} − … = 0.00378.
    let (d, p) = kolmogorov_smirnov(&a, &b);
    assert_eq!(d, 1.0);
    assert!((p - 0.00378).abs() < 5e-5, "{p}");
    // The same sample: no difference at all.
    assert_eq!(mann_whitney_p(&a, &a), 1.0);
    assert_eq!(kolmogorov_smirnov(&a, &a), (0.0, 1.0));
    assert!((erfc(0.0) - 1.0).abs() < 1e-7 && (erfc(1.0) - 0.157_299_21).abs() < 1e-7);
}

#[test]
fn the_tests_tell_a_shifted_sample_from_another_draw_of_the_same() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut draw = |shift: f64| -> Vec<f64> {
        (0..30)
            .map(|_| {
                // A skewed, error-like distribution: |N(0,1)|·e^{N(0,0.5)}.
                let g: f64 = rng.sample(rand_distr::StandardNormal);
                let h: f64 = rng.sample(rand_distr::StandardNormal);
                g.abs() * (0.5 * h).exp() + shift
            })
            .collect()
    };
    let (x, y, shifted) = (draw(0.0), draw(0.0), draw(1.5));
    assert!(mann_whitney_p(&x, &y) > ALPHA);
    assert!(kolmogorov_smirnov(&x, &y).1 > ALPHA);
    assert!(mann_whitney_p(&x, &shifted) < ALPHA);
    assert!(kolmogorov_smirnov(&x, &shifted).1 < ALPHA);
}

/// Seeds of the study.
const SEEDS: u64 = 30;

/// The final errors of `kind` with `algorithm` at `sigma_px`, seeds 1..=SEEDS, and how many
/// converged.
fn study(scene: &Scene, kind: ControllerKind, algorithm: &str, sigma_px: f64) -> (Vec<f64>, usize) {
    let mut noisy = scene.clone();
    noisy.camera.noise = PixelNoise::Gaussian { sigma_px };
    let mut table = toml::Table::new();
    table.insert("qp_algorithm".into(), toml::Value::String(algorithm.into()));
    let controller = ResolvedController::new(kind.as_str(), kind, table);
    let seeds: Vec<u64> = (1..=SEEDS).collect();
    let results: Vec<(f64, bool)> = std::thread::scope(|s| {
        let handles: Vec<_> = seeds
            .chunks(SEEDS as usize / 2)
            .map(|chunk| {
                let (noisy, controller) = (&noisy, &controller);
                s.spawn(move || {
                    chunk
                        .iter()
                        .map(|&seed| {
                            let spec = RunSpec {
                                controller: controller.clone(),
                                seed,
                                duration_secs: noisy.task.duration_secs,
                            };
                            let t = sim::run_headless(noisy, &spec).unwrap();
                            (
                                t.final_error_px,
                                t.final_error_px <= noisy.task.tolerance_px,
                            )
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    let converged = results.iter().filter(|r| r.1).count();
    (results.into_iter().map(|r| r.0).collect(), converged)
}

#[test]
fn the_qp_algorithms_give_the_same_noisy_kmpc_distributions() {
    let scene = scene::load("han2024_2dof").unwrap();
    let mut report = String::new();
    let mut failures = Vec::new();
    for kind in [
        ControllerKind::ArkfKmpc,
        ControllerKind::ArkfKmpcOf,
        ControllerKind::KfKmpc,
    ] {
        for sigma in [0.5, 1.0] {
            let (chain, chain_conv) = study(&scene, kind, "chain", sigma);
            let (daqp, daqp_conv) = study(&scene, kind, "daqp", sigma);
            let mw = mann_whitney_p(&chain, &daqp);
            let (d, ks) = kolmogorov_smirnov(&chain, &daqp);
            let line = format!(
                "{kind} σ {sigma}: converged {chain_conv}/{SEEDS} vs {daqp_conv}/{SEEDS}, Mann–Whitney p = {mw:.3}, KS D = {d:.3} p = {ks:.3}\n"
            );
            report.push_str(&line);
            if mw < ALPHA || ks < ALPHA || chain_conv.abs_diff(daqp_conv) > 1 {
                failures.push(line);
            }
        }
    }
    eprint!("{report}");
    assert!(
        failures.is_empty(),
        "the distributions differ:\n{}",
        failures.concat()
    );
}

/// One study's final errors and convergence, by (scene, controller, σ), from the `details`
/// of `experiment noise --json`.
type Samples = std::collections::BTreeMap<(String, String, String), (Vec<f64>, usize)>;

fn study_file(var: &str) -> Samples {
    let path = std::env::var(var).unwrap_or_else(|_| panic!("set {var} to a noise study's JSON"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut out = Samples::new();
    for run in doc["details"]["runs"].as_array().expect("details.runs") {
        let key = (
            run["scene"].as_str().unwrap().to_string(),
            run["controller"].as_str().unwrap().to_string(),
            run["sigma_px"].to_string(),
        );
        let entry = out.entry(key).or_default();
        entry
            .0
            .push(run["final_error_px"].as_f64().unwrap_or(f64::NAN));
        entry.1 += usize::from(run["converged"].as_bool().unwrap());
    }
    out
}

/// Two builds judged by the same criteria as the QP algorithms above: the same
/// `experiment noise --json` run with each build (SERVOSCOPE_STUDY_BEFORE, _AFTER), then
/// every (scene, controller, σ) with σ > 0 must pass both tests at α and agree on
/// convergence within one run, and every σ = 0 run must give the same final error to the
/// printed digits (docs/PERFORMANCE.md, "Results by distribution").
#[test]
#[ignore = "compares two study files: set SERVOSCOPE_STUDY_BEFORE and SERVOSCOPE_STUDY_AFTER"]
fn two_builds_give_the_same_noise_study_distributions() {
    let (before, after) = (
        study_file("SERVOSCOPE_STUDY_BEFORE"),
        study_file("SERVOSCOPE_STUDY_AFTER"),
    );
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>(),
        "the two studies have different cells"
    );
    let mut failures = Vec::new();
    for (key, (a, a_conv)) in &before {
        let (b, b_conv) = &after[key];
        let (scene, controller, sigma) = key;
        let line = if sigma.parse::<f64>().unwrap() == 0.0 {
            let same = a
                .iter()
                .zip(b)
                .all(|(x, y)| format!("{x:.3e}") == format!("{y:.3e}"));
            let line = format!("{scene} {controller} σ 0: printed digits the same: {same}\n");
            if !same {
                failures.push(line.clone());
            }
            line
        } else {
            let mw = mann_whitney_p(a, b);
            let (d, ks) = kolmogorov_smirnov(a, b);
            let line = format!(
                "{scene} {controller} σ {sigma}: converged {a_conv}/{} vs {b_conv}/{}, Mann–Whitney p = {mw:.3}, KS D = {d:.3} p = {ks:.3}\n",
                a.len(),
                b.len()
            );
            if mw < ALPHA || ks < ALPHA || a_conv.abs_diff(*b_conv) > 1 {
                failures.push(line.clone());
            }
            line
        };
        eprint!("{line}");
    }
    assert!(
        failures.is_empty(),
        "the builds differ:\n{}",
        failures.concat()
    );
}
