//! Bad-input fuzzing: every key of every bundled scene, its controller presets included, is
//! mutated (NaN, ±inf, ±1e300, 0, negative, wrong type, missing, empty list, over-long
//! list), and each case must end with an input error whose message names the mutated key
//! (the exit-code-2 class: a scene or controller input error) or with runs that finish —
//! never a panic, never a hang.
//!
//! The cases are enumerated deterministically (scene × key path × mutation). `cargo test`
//! runs a seeded sample of [`SAMPLE_CASES`] plus the two reported regressions; set
//! `SERVOSCOPE_FUZZ_CASES=all` for every case, `=<n>` for a sample of n, or
//! `=<text>` for the cases whose id contains the text (an id is
//! `scene/key.path[i]/mutation`, as printed on failure). `SERVOSCOPE_FUZZ_SEED` changes the
//! sample, `SERVOSCOPE_FUZZ_TIMEOUT_SECS` the per-case timeout.
//!
//! Each case drives the library as the CLI does: `scene::parse` on the mutated TOML, then
//! for the scene's default controller and each preset `control::resolve` and
//! `sim::run_headless` for [`RUN_PERIODS`] control periods (and a check that the scene's
//! own duration is within the step bound). It runs in its own thread under a timeout, with
//! panics caught.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use servoscope::{control, scene, sim};
use std::collections::BTreeSet;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Cases of the default sample (on top of [`REGRESSIONS`]).
const SAMPLE_CASES: usize = 100;
/// Seed of the default sample.
const SAMPLE_SEED: u64 = 14;
/// Control periods each controller runs per case.
const RUN_PERIODS: f64 = 10.0;
/// Per-case timeout, seconds (dev profile; a case takes well under a second).
const CASE_TIMEOUT_SECS: u64 = 20;
/// The reported hangs (issue 14) and the `n_lift` cases that once reached the Koopman fit
/// before validation (0: an error not naming the key; 2⁶³ − 1: an allocation panic), always
/// in the sample.
const REGRESSIONS: &[&str] = &[
    "he2022_task1/task.desired_px[0][0]/huge",
    "wang_irb120_task1/controllers.qmm_mpc.omega_u_px[1]/huge",
    "han2024_2dof/controllers.fuzz_arkf_kmpc.n_lift/zero",
    "han2024_2dof/controllers.fuzz_arkf_kmpc.n_lift/huge",
];

/// Extra presets added to some scenes so that the settings of every controller kind are
/// mutated too (the bundled presets only use `ibvs` and `qmm_mpc`): each lists the kind's
/// keys with their default values.
const EXTRA_PRESETS: &[(&str, &str)] = &[
    (
        "he2022_task1",
        r#"
[controllers.fuzz_vsc_im]
kind = "vsc_im"
gain = 1.0
window = 2
learning_rate = 0.01
min_excitation = 5.0
q_weight = 0.1
max_joint_speed_rad_s = 1.5

[controllers.fuzz_vsc_qn]
kind = "vsc_qn"
broyden = { step = 1.0, forgetting = 0.99, p0 = 1.0, initial = "analytic", min_pose_change = 1e-6, covariance_cap = 1e6 }

[controllers.fuzz_vsc_dij]
kind = "vsc_dij"
depth = { rate = 0.5 }
"#,
    ),
    (
        "free_camera_square",
        r#"
[controllers.fuzz_ibvs_kf]
kind = "ibvs"
gain = 1.0
estimator = "kf"
max_angular_speed_rad_s = 1.0
kf = { p0 = 10.0, q = 0.1, r = 0.1, initial = "analytic", min_pose_change = 1e-9, pose_unit = 1e-3, covariance_cap = 1e6 }

[controllers.fuzz_ibvs_arkf]
kind = "ibvs"
estimator = "arkf"
arkf = { p0 = 10.0, q = 0.1, r = 0.1, c0 = 1.0, c1 = 3.0, window = 1, alpha_override = 0.5, min_pose_change = 1e-9, pose_unit = 1e-3, covariance_cap = 1e6 }

[controllers.fuzz_qmm_mpc]
kind = "qmm_mpc"
design_runs = 50
vertices = 5
relative_tolerance = 0.05
error_weight = 1.0
input_weight = 0.001
max_speed_m_s = 0.25
max_rate_rad_s = 0.5
max_error_px = 800.0
lmi_tolerance = 1e-7
lmi_max_iterations = 100
"#,
    ),
    (
        "han2024_2dof",
        r#"
[controllers.fuzz_kin_mpc]
kind = "kin_mpc"
horizon_steps = 5
feature_weight = 1.0
terminal_weight = 100.0
velocity_weight = 100.0
max_joint_speed_rad_s = 1.0
visibility = true
visibility_margin_px = 0.0
slack_weight = 1e4
estimator = "kf"

[controllers.fuzz_kin_mpc_pid]
kind = "kin_mpc_pid"
horizon_steps = 5
tau_rate_max_nm = 0.5
pid = { kp = 10.0, ki = 40.0, kd = 0.0 }

[controllers.fuzz_kin_mpc_nmpc]
kind = "kin_mpc_nmpc"
horizon_steps = 5
estimator = "arkf"
nmpc = { horizon_steps = 3, velocity_weight = 1e4, torque_rate_weight = 1.0, sqp = { max_iterations = 2, damping = 0.1, tolerance = 1e-6, model_substeps = 2, difference_step_nm = 1e-6, qp_tolerance = 1e-7, qp_constraint_generation = true } }

[controllers.fuzz_arkf_kmpc]
kind = "arkf_kmpc"
horizon_steps = 5
feature_weight = 1.0
terminal_weight = 100.0
torque_weight = 0.1
torque_cost = "absolute"
tau_rate_max_nm = 0.5
visibility = true
visibility_margin_px = 0.0
slack_weight = 1e4
n_lift = 66
estimator = "arkf"
qp_tolerance = 1e-7
qp_constraint_generation = true
qp_warm_active_set = true
qp_dual_active_set = true
qp_algorithm = "daqp"

[controllers.fuzz_nmpc_true_model]
kind = "nmpc_true_model"
horizon_steps = 4
feature_weight = 1.0
terminal_weight = 100.0
torque_weight = 0.1
torque_cost = "increment"
tau_rate_max_nm = 0.5
visibility = true
visibility_margin_px = 0.0
slack_weight = 1e4
sqp = { max_iterations = 2 }
"#,
    ),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Mutation {
    Nan,
    PosInf,
    NegInf,
    Huge,
    NegHuge,
    Zero,
    Negative,
    WrongType,
    Missing,
    EmptyList,
    LongList,
}

impl Mutation {
    fn name(self) -> &'static str {
        match self {
            Mutation::Nan => "nan",
            Mutation::PosInf => "inf",
            Mutation::NegInf => "-inf",
            Mutation::Huge => "huge",
            Mutation::NegHuge => "-huge",
            Mutation::Zero => "zero",
            Mutation::Negative => "negative",
            Mutation::WrongType => "wrong_type",
            Mutation::Missing => "missing",
            Mutation::EmptyList => "empty_list",
            Mutation::LongList => "long_list",
        }
    }

    const NUMERIC: [Mutation; 8] = [
        Mutation::Nan,
        Mutation::PosInf,
        Mutation::NegInf,
        Mutation::Huge,
        Mutation::NegHuge,
        Mutation::Zero,
        Mutation::Negative,
        Mutation::WrongType,
    ];
}

#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
enum Step {
    Key(String),
    Index(usize),
}

/// A dotted key path in the serde / scene-error notation: `robot.links[2].a_m`.
fn path_string(path: &[Step]) -> String {
    let mut s = String::new();
    for step in path {
        match step {
            Step::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

#[derive(Debug, Clone)]
struct Case {
    scene: &'static str,
    path: Vec<Step>,
    mutation: Mutation,
}

impl Case {
    fn id(&self) -> String {
        format!(
            "{}/{}/{}",
            self.scene,
            path_string(&self.path),
            self.mutation.name()
        )
    }
}

/// The scene's TOML with its extra presets, as a table.
fn base_table(scene_name: &str) -> toml::Table {
    let mut text = scene::bundled_scene_source(scene_name)
        .expect("bundled")
        .to_string();
    for (name, extra) in EXTRA_PRESETS {
        if *name == scene_name {
            text.push_str(extra);
        }
    }
    text.parse().unwrap_or_else(|e| panic!("{scene_name}: {e}"))
}

fn mutations_of(value: &toml::Value, in_table: bool) -> Vec<Mutation> {
    let mut m = match value {
        toml::Value::Float(_) | toml::Value::Integer(_) => Mutation::NUMERIC.to_vec(),
        toml::Value::Array(_) => vec![Mutation::EmptyList, Mutation::LongList, Mutation::WrongType],
        _ => vec![Mutation::WrongType],
    };
    if in_table {
        m.push(Mutation::Missing);
    }
    m
}

fn enumerate(
    scene: &'static str,
    value: &toml::Value,
    path: &mut Vec<Step>,
    in_table: bool,
    out: &mut Vec<Case>,
) {
    if !path.is_empty() {
        for mutation in mutations_of(value, in_table) {
            out.push(Case {
                scene,
                path: path.clone(),
                mutation,
            });
        }
    }
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                path.push(Step::Key(k.clone()));
                enumerate(scene, v, path, true, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                path.push(Step::Index(i));
                enumerate(scene, v, path, false, out);
                path.pop();
            }
        }
        _ => {}
    }
}

/// Every case, in a fixed order.
fn all_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for name in scene::bundled_scene_names() {
        let table = toml::Value::Table(base_table(name));
        enumerate(name, &table, &mut Vec::new(), false, &mut out);
    }
    out
}

fn mutated_value(old: &toml::Value, mutation: Mutation) -> Option<toml::Value> {
    use toml::Value as V;
    let negative = |v: f64| if v > 0.0 { -v } else { v - 1.0 };
    Some(match (mutation, old) {
        (Mutation::Nan, _) => V::Float(f64::NAN),
        (Mutation::PosInf, _) => V::Float(f64::INFINITY),
        (Mutation::NegInf, _) => V::Float(f64::NEG_INFINITY),
        (Mutation::Huge, V::Integer(_)) => V::Integer(i64::MAX),
        (Mutation::NegHuge, V::Integer(_)) => V::Integer(i64::MIN),
        (Mutation::Huge, _) => V::Float(1e300),
        (Mutation::NegHuge, _) => V::Float(-1e300),
        (Mutation::Zero, V::Integer(_)) => V::Integer(0),
        (Mutation::Zero, _) => V::Float(0.0),
        (Mutation::Negative, V::Integer(i)) => V::Integer(if *i > 0 { -i } else { i - 1 }),
        (Mutation::Negative, V::Float(f)) => V::Float(negative(*f)),
        (Mutation::Negative, _) => V::Float(-1.0),
        (Mutation::WrongType, V::String(_)) => V::Integer(7),
        (Mutation::WrongType, _) => V::String("not-a-value".into()),
        (Mutation::EmptyList, _) => V::Array(Vec::new()),
        (Mutation::LongList, V::Array(a)) => {
            let mut a = a.clone();
            let last = a.last().cloned().unwrap_or(V::Float(0.0));
            a.extend(std::iter::repeat_n(last, 100));
            V::Array(a)
        }
        (Mutation::LongList, _) | (Mutation::Missing, _) => return None,
    })
}

/// The mutated scene text.
fn mutated_text(case: &Case) -> String {
    let mut root = toml::Value::Table(base_table(case.scene));
    let (last, parents) = case.path.split_last().expect("non-empty path");
    let mut cursor = &mut root;
    for step in parents {
        cursor = match step {
            Step::Key(k) => cursor.get_mut(k.as_str()),
            Step::Index(i) => cursor.get_mut(*i),
        }
        .expect("path exists");
    }
    match (last, case.mutation) {
        (Step::Key(k), Mutation::Missing) => {
            cursor
                .as_table_mut()
                .expect("table")
                .remove(k.as_str())
                .expect("key exists");
        }
        (step, mutation) => {
            let slot = match step {
                Step::Key(k) => cursor.get_mut(k.as_str()),
                Step::Index(i) => cursor.get_mut(*i),
            }
            .expect("path exists");
            *slot = mutated_value(slot, mutation).expect("applicable mutation");
        }
    }
    toml::to_string(&root).expect("serialisable")
}

/// How a case ended.
#[derive(Debug)]
enum Outcome {
    /// The scene was rejected.
    SceneError(String),
    /// Runs: per controller, `Ok(final error)` or the controller error.
    Runs(Vec<(String, Result<f64, String>)>),
}

fn run_case(scene_name: &str, text: &str) -> Outcome {
    let scene = match scene::parse(text, "fuzz.toml", scene_name) {
        Ok(s) => s,
        Err(e) => return Outcome::SceneError(e.to_string()),
    };
    // The scene's own duration passed validation: its step count is bounded.
    let steps = sim::step_count(scene.task.duration_secs, scene.task.dt_secs);
    assert!(
        steps <= servoscope::settings::range::MAX_STEPS,
        "the scene's duration passed validation with {steps} steps"
    );
    let mut names: BTreeSet<String> = scene.controller_presets.keys().cloned().collect();
    names.insert(scene.default_controller.clone());
    let mut runs = Vec::new();
    for name in names {
        let result = control::resolve(&name, &scene.controller_presets)
            .and_then(|controller| {
                let spec = sim::RunSpec {
                    controller,
                    seed: scene.task.seed,
                    duration_secs: RUN_PERIODS * scene.task.dt_secs,
                };
                sim::run_headless(&scene, &spec)
            })
            .map(|trace| trace.final_error_px)
            .map_err(|e| e.to_string());
        runs.push((name, result));
    }
    Outcome::Runs(runs)
}

/// Whether `message` names the key at `path` (trailing list indices dropped): the full
/// dotted path; or its last key together with its parent's path (serde's "missing field
/// `x`" at `parent`); or, for an error about several keys together (a target point behind
/// the camera, a desired pose that does not see the target), an enclosing key of at least
/// two levels (`robot.links`, `camera.intrinsics`, `task.camera_init`) among those it lists.
fn names_key(message: &str, path: &[Step]) -> bool {
    let mut path = path.to_vec();
    while matches!(path.last(), Some(Step::Index(_))) {
        path.pop();
    }
    let full = path_string(&path);
    if message.contains(&full) {
        return true;
    }
    let Some((Step::Key(leaf), parent)) = path.split_last() else {
        return false;
    };
    if message.contains(leaf.as_str()) && message.contains(&path_string(parent)) {
        return true;
    }
    (2..path.len()).any(|n| {
        let prefix = &path[..n];
        let keys = prefix.iter().filter(|s| matches!(s, Step::Key(_))).count();
        keys >= 2 && message.contains(&path_string(prefix))
    })
}

/// `None` when the outcome is acceptable, else why not.
fn judge(case: &Case, outcome: &Outcome) -> Option<String> {
    match outcome {
        Outcome::SceneError(message) => (!names_key(message, &case.path))
            .then(|| format!("scene error does not name the key: {message}")),
        Outcome::Runs(runs) => {
            // A mutation inside a preset may fail that preset's build naming the key
            // relative to the preset; every other controller must run.
            let preset = match case.path.as_slice() {
                [Step::Key(c), Step::Key(p), rest @ ..] if c == "controllers" => {
                    Some((p.clone(), rest.to_vec()))
                }
                _ => None,
            };
            for (name, result) in runs {
                let Err(message) = result else { continue };
                let named = match &preset {
                    Some((p, rest)) if p == name => {
                        message.contains(&format!("`{p}`"))
                            && (rest.is_empty() || names_key(message, rest))
                    }
                    _ => names_key(message, &case.path),
                };
                if !named {
                    return Some(format!(
                        "controller `{name}` failed without naming the key: {message}"
                    ));
                }
            }
            None
        }
    }
}

/// Runs one case in its own thread under a timeout, panics caught.
/// A case's outcome class and time, or why it failed.
type CaseResult = Result<(String, Duration), String>;

fn execute(case: &Case, timeout: Duration) -> CaseResult {
    let text = mutated_text(case);
    let scene_name = case.scene;
    let (tx, rx) = mpsc::channel();
    let started = Instant::now();
    std::thread::Builder::new()
        .name(case.id())
        .spawn(move || {
            let outcome = std::panic::catch_unwind(|| run_case(scene_name, &text)).map_err(|p| {
                p.downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "non-string panic".into())
            });
            let _ = tx.send(outcome);
        })
        .expect("spawn");
    let outcome = match rx.recv_timeout(timeout) {
        Ok(Ok(outcome)) => outcome,
        Ok(Err(panic)) => return Err(format!("panicked: {panic}")),
        Err(_) => return Err(format!("no result within {} s (hang)", timeout.as_secs())),
    };
    let elapsed = started.elapsed();
    if let Some(why) = judge(case, &outcome) {
        return Err(why);
    }
    let kind = match &outcome {
        Outcome::SceneError(_) => "scene error".to_string(),
        Outcome::Runs(runs) => {
            let failed = runs.iter().filter(|(_, r)| r.is_err()).count();
            if failed == 0 {
                "finished".to_string()
            } else {
                format!("controller error ({failed} of {})", runs.len())
            }
        }
    };
    Ok((kind, elapsed))
}

fn selection(all: &[Case]) -> Vec<Case> {
    let seed = std::env::var("SERVOSCOPE_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(SAMPLE_SEED);
    let sample = |n: usize| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut picked: Vec<Case> = all
            .iter()
            .filter(|c| REGRESSIONS.contains(&c.id().as_str()))
            .cloned()
            .collect();
        let mut rest: Vec<&Case> = all
            .iter()
            .filter(|c| !REGRESSIONS.contains(&c.id().as_str()))
            .collect();
        rest.shuffle(&mut rng);
        picked.extend(rest.into_iter().take(n).cloned());
        picked
    };
    match std::env::var("SERVOSCOPE_FUZZ_CASES").ok().as_deref() {
        None | Some("") => sample(SAMPLE_CASES),
        Some("all") => all.to_vec(),
        Some(v) => match v.parse::<usize>() {
            Ok(n) => sample(n),
            Err(_) => all.iter().filter(|c| c.id().contains(v)).cloned().collect(),
        },
    }
}

#[test]
fn the_enumeration_is_deterministic_and_covers_the_reported_cases() {
    let a: Vec<String> = all_cases().iter().map(Case::id).collect();
    let b: Vec<String> = all_cases().iter().map(Case::id).collect();
    assert_eq!(a, b);
    for r in REGRESSIONS {
        assert!(a.iter().any(|id| id == r), "{r} is not enumerated");
    }
    // Every scene with its extra presets parses and every mutation applies.
    for name in scene::bundled_scene_names() {
        let text = toml::to_string(&base_table(name)).unwrap();
        scene::parse(&text, "fuzz.toml", name).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    for case in all_cases() {
        let _ = mutated_text(&case);
    }
}

#[test]
fn mutated_scenes_give_a_named_input_error_or_finish() {
    let all = all_cases();
    let cases = selection(&all);
    let timeout = Duration::from_secs(
        std::env::var("SERVOSCOPE_FUZZ_TIMEOUT_SECS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(CASE_TIMEOUT_SECS),
    );
    let workers = if cases.len() > 100 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        1
    };
    let started = Instant::now();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(usize, CaseResult)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(case) = cases.get(i) else { break };
                        out.push((i, execute(case, timeout)));
                        if workers > 1 && (i + 1).is_multiple_of(500) {
                            eprintln!(
                                "fuzz: {} of {} cases started after {:.0} s",
                                i + 1,
                                cases.len(),
                                started.elapsed().as_secs_f64()
                            );
                        }
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("worker"))
            .collect()
    });
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    let mut failures = Vec::new();
    let mut slowest = (Duration::ZERO, String::new());
    for (i, result) in &results {
        match result {
            Ok((kind, elapsed)) => {
                let class = kind.split(" (").next().unwrap_or(kind).to_string();
                *counts.entry(class).or_default() += 1;
                if *elapsed > slowest.0 {
                    slowest = (*elapsed, cases[*i].id());
                }
            }
            Err(why) => failures.push(format!(
                "SERVOSCOPE_FUZZ_CASES='{}' cargo test --test tests fuzz:: -- {why}",
                cases[*i].id()
            )),
        }
    }
    println!(
        "fuzz: {} of {} cases in {:.1} s ({workers} worker(s)): {counts:?}, {} failed; slowest {:.2} s ({})",
        cases.len(),
        all.len(),
        started.elapsed().as_secs_f64(),
        failures.len(),
        slowest.0.as_secs_f64(),
        slowest.1
    );
    failures.sort();
    assert!(
        failures.is_empty(),
        "{} fuzz case(s) failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
