//! `external`: a controller in another process, in any language, driven over its standard
//! input and output with one JSON object per line (protocol version [`PROTOCOL_VERSION`],
//! written down in `docs/external-controllers.md`, with a JSON Schema in
//! `docs/external-controller.schema.json`).
//!
//! servoscope starts the command (without a shell), writes a `prior` message — exactly what
//! a built-in controller is told, see [`Prior`] — and waits for `ready`. Every step it
//! writes an `observation` (the measured pixels, `null` for features not visible, the joint
//! readings and the believed camera Jacobian from the known kinematics) and reads one
//! `command` (`tau`, `qd` or `twist`, with optional named scalars, a note and an image
//! Jacobian estimate for the recording). Nothing of the truth crosses the pipe.
//!
//! Failures never break the run or the recording:
//! - a reply that is late (more than `step_timeout_ms`), malformed, of the wrong kind or
//!   size, or not finite: the previous command is held (within the joint limits) and an event
//!   says why; a late reply that arrives afterwards is recognised by its `step` and dropped;
//! - a child that exits or closes its output: the run ends after this step with a clear
//!   message (the recording so far is complete).

use super::{Command, ControlError, ControlOutput, Controller, Observation, Prior};
use crate::math::{DMat, DVec, Real, Twist};
use crate::scene::range;
use crossbeam_channel::{Receiver, RecvTimeoutError};
use serde::Deserialize;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Stdio};
use std::time::{Duration, Instant};

/// The version of the line protocol (the `protocol` field of the `prior` message).
pub const PROTOCOL_VERSION: u32 = 1;

/// Settings of `external` (scene table `[controllers.<name>]` with `kind = "external"`, or
/// `--external-cmd` on the command line).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct ExternalSettings {
    /// The program and its arguments, started directly (no shell). Required.
    pub command: Vec<String>,
    /// How long a step waits for the reply, ms. Default 5000 (generous: a late reply holds
    /// the previous command, it does not end the run).
    pub step_timeout_ms: u64,
    /// How long the start waits for `ready` after the prior (interpreters, imports), ms.
    /// Default 30000.
    pub start_timeout_ms: u64,
}

range::deserialize_naming_keys!(ExternalSettings);

impl Default for ExternalSettings {
    fn default() -> Self {
        Self {
            command: Vec::new(),
            step_timeout_ms: 5000,
            start_timeout_ms: 30_000,
        }
    }
}

impl ExternalSettings {
    /// Checks the command and the timeouts.
    pub fn validate(&self) -> Result<(), String> {
        if self.command.is_empty() || self.command[0].trim().is_empty() {
            return Err(
                "`command`: no program given (`--external-cmd \"python3 my_controller.py\"`, or `command = [\"python3\", \"my_controller.py\"]` in the scene)"
                    .into(),
            );
        }
        for (key, v) in [
            ("step_timeout_ms", self.step_timeout_ms),
            ("start_timeout_ms", self.start_timeout_ms),
        ] {
            if v == 0 || v > 3_600_000 {
                return Err(format!("`{key}`: must be in 1..=3600000 ms, got {v}"));
            }
        }
        Ok(())
    }
}

/// Splits a command line into program and arguments the way a POSIX shell would split
/// words — single and double quotes, backslash escapes — without running a shell (no
/// variables, globs, pipes or redirections).
pub fn split_command(line: &str) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => word.push(c),
                        None => return Err(format!("unclosed ' in `{line}`")),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(c @ ('"' | '\\' | '$' | '`')) => word.push(c),
                            Some(c) => {
                                word.push('\\');
                                word.push(c);
                            }
                            None => return Err(format!("unclosed \" in `{line}`")),
                        },
                        Some(c) => word.push(c),
                        None => return Err(format!("unclosed \" in `{line}`")),
                    }
                }
            }
            '\\' => {
                in_word = true;
                match chars.next() {
                    Some(c) => word.push(c),
                    None => return Err(format!("trailing \\ in `{line}`")),
                }
            }
            c if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            c => {
                in_word = true;
                word.push(c);
            }
        }
    }
    if in_word {
        words.push(word);
    }
    if words.is_empty() {
        return Err("empty command".into());
    }
    Ok(words)
}

/// `words` as one would type them ([`split_command`] gives them back): words with spaces,
/// quotes or backslashes in single quotes.
fn shell_words(words: &[String]) -> String {
    words
        .iter()
        .map(|w| {
            if !w.is_empty()
                && !w
                    .chars()
                    .any(|c| c.is_whitespace() || "'\"\\$`".contains(c))
            {
                w.clone()
            } else {
                format!("'{}'", w.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// What the arm takes, as the protocol names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Actuation {
    /// `tau`: joint torques, N·m.
    Torque,
    /// `qd`: joint velocities, rad/s.
    JointVelocity,
    /// `twist`: camera twist [v; ω], camera frame.
    CameraTwist,
}

impl Actuation {
    fn of(prior: &Prior) -> Self {
        if prior.kinematics.is_free_camera() {
            Actuation::CameraTwist
        } else if prior.kinematics.is_torque_controlled() {
            Actuation::Torque
        } else {
            Actuation::JointVelocity
        }
    }

    /// The reply fields that may carry the command: torque arms take torques or joint
    /// velocities (tracked by the arm's joint servo, as for the built-in `ibvs`).
    fn keys(self) -> &'static [&'static str] {
        match self {
            Actuation::Torque => &["tau", "qd"],
            Actuation::JointVelocity => &["qd"],
            Actuation::CameraTwist => &["twist"],
        }
    }

    /// The protocol's name for it (the `prior`'s `actuation`).
    fn name(self) -> &'static str {
        match self {
            Actuation::Torque => "torque",
            Actuation::JointVelocity => "joint_velocity",
            Actuation::CameraTwist => "camera_twist",
        }
    }
}

/// The `prior` message: everything a built-in controller is told, nothing more.
pub fn prior_message(name: &str, prior: &Prior) -> Value {
    let k = &prior.intrinsics;
    let mount = &prior.ee_from_camera;
    let t = mount.translation.vector;
    let r = mount.rotation.quaternion();
    let limits = prior.kinematics.limits();
    let list = |v: &DVec| -> Vec<Value> { v.iter().map(|x| finite_or_null(*x)).collect() };
    json!({
        "type": "prior",
        "protocol": PROTOCOL_VERSION,
        "name": name,
        "intrinsics": {"fx_px": k.fx_px, "fy_px": k.fy_px, "cx_px": k.cx_px, "cy_px": k.cy_px},
        "ee_from_camera": {
            "translation_m": [t.x, t.y, t.z],
            "rotation_xyzw": [r.i, r.j, r.k, r.w],
        },
        "depth_m": prior.depth_m,
        "desired_px": prior.desired_px.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>(),
        "image_size_px": [prior.image_size_px.0, prior.image_size_px.1],
        "dt_secs": prior.dt_secs,
        "robot": prior.kinematics.kind(),
        "dof": prior.kinematics.dof(),
        "joint_limits": {
            "q_min_rad": list(&limits.q_min_rad),
            "q_max_rad": list(&limits.q_max_rad),
            "qd_max_rad_s": list(&limits.qd_max_rad_s),
            "tau_max_nm": list(&limits.tau_max_nm),
        },
        "actuation": Actuation::of(prior).name(),
        "commands": Actuation::of(prior).keys(),
    })
}

/// JSON has no infinity: unlimited joints are `null`.
fn finite_or_null(x: Real) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

/// The `observation` message of one step.
pub fn observation_message(prior: &Prior, obs: &Observation) -> Value {
    let jc = prior.camera_jacobian(obs.q);
    let rows: Vec<Vec<Real>> = (0..6)
        .map(|r| (0..jc.ncols()).map(|c| jc[(r, c)]).collect())
        .collect();
    json!({
        "type": "observation",
        "step": obs.step,
        "time_secs": obs.time_secs,
        "features_px": obs
            .features_px
            .iter()
            .map(|p| p.map(|p| [p.x, p.y]))
            .collect::<Vec<_>>(),
        "q": obs.q.as_slice(),
        "qd": obs.qd.as_slice(),
        "camera_jacobian": rows,
    })
}

/// A command reply as parsed.
struct Reply {
    /// `tau`, `qd` or `twist`.
    key: &'static str,
    command: Vec<Real>,
    scalars: Vec<(String, Real)>,
    note: Option<String>,
    jacobian: Option<DMat>,
}

/// Parses one reply line for `step`; `Ok(None)` for a stale reply (an earlier step's).
fn parse_reply(
    line: &str,
    step: u64,
    actuation: Actuation,
    dof: usize,
    features: usize,
) -> Result<Option<Reply>, String> {
    let v: Value = serde_json::from_str(line).map_err(|e| format!("not JSON ({e})"))?;
    let obj = v.as_object().ok_or("not a JSON object")?;
    match obj.get("type").and_then(Value::as_str) {
        Some("command") => {}
        Some(other) => return Err(format!("`type` is `{other}`, expected `command`")),
        None => return Err("no `type` (expected `command`)".into()),
    }
    if let Some(s) = obj.get("step") {
        let s = s.as_u64().ok_or("`step` is not a step number")?;
        if s < step {
            return Ok(None);
        }
        if s > step {
            return Err(format!("`step` {s} is ahead of the current step {step}"));
        }
    }
    let allowed = actuation.keys();
    let given: Vec<&'static str> = ["tau", "qd", "twist"]
        .into_iter()
        .filter(|k| obj.contains_key(*k))
        .collect();
    let takes = allowed
        .iter()
        .map(|k| format!("`{k}`"))
        .collect::<Vec<_>>()
        .join(" or ");
    let key = match given.as_slice() {
        [k] if allowed.contains(k) => *k,
        [k] => {
            return Err(format!(
                "`{k}` given, but this arm ({}) takes {takes}",
                actuation.name()
            ))
        }
        [] => return Err(format!("no command: this arm takes {takes}")),
        _ => return Err(format!("several commands given ({})", given.join(", "))),
    };
    let size = if key == "twist" { 6 } else { dof };
    let numbers = |name: &str, value: &Value| -> Result<Vec<Real>, String> {
        let items = value
            .as_array()
            .ok_or_else(|| format!("`{name}` is not an array of numbers"))?;
        items
            .iter()
            .map(|x| {
                x.as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("`{name}` holds {x}, not a finite number"))
            })
            .collect()
    };
    let command = numbers(key, &obj[key])?;
    if command.len() != size {
        return Err(format!(
            "`{key}` has {} entries, the arm takes {size}",
            command.len()
        ));
    }
    let mut scalars = Vec::new();
    if let Some(s) = obj.get("scalars") {
        let map = s.as_object().ok_or("`scalars` is not an object")?;
        for (name, x) in map {
            match x.as_f64() {
                Some(x) => scalars.push((name.clone(), x)),
                None => return Err(format!("`scalars.{name}` is not a number")),
            }
        }
    }
    let note = match obj.get("note") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.clone()),
        Some(_) => return Err("`note` is not a string".into()),
    };
    let jacobian = match obj.get("jacobian") {
        None | Some(Value::Null) => None,
        Some(rows) => {
            let rows = rows
                .as_array()
                .ok_or("`jacobian` is not an array of rows")?;
            if rows.len() != 2 * features {
                return Err(format!(
                    "`jacobian` has {} rows, expected {} (2 per feature)",
                    rows.len(),
                    2 * features
                ));
            }
            let mut l = DMat::zeros(2 * features, 6);
            for (r, row) in rows.iter().enumerate() {
                let row = numbers("jacobian", row)?;
                if row.len() != 6 {
                    return Err(format!(
                        "`jacobian` row {r} has {} entries, not 6",
                        row.len()
                    ));
                }
                for (c, x) in row.into_iter().enumerate() {
                    l[(r, c)] = x;
                }
            }
            Some(l)
        }
    };
    Ok(Some(Reply {
        key,
        command,
        scalars,
        note,
        jacobian,
    }))
}

/// The longest part of a bad line quoted in an event.
const QUOTE_CHARS: usize = 120;

fn quote(line: &str) -> String {
    let mut q: String = line.chars().take(QUOTE_CHARS).collect();
    if line.chars().count() > QUOTE_CHARS {
        q.push('…');
    }
    q
}

/// A controller in a child process (see the module docs).
pub struct External {
    name: String,
    settings: ExternalSettings,
    prior: Prior,
    actuation: Actuation,
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    /// The command applied at the previous step.
    previous: Command,
    /// Set once the child is gone: every later step holds and ends the run.
    gone: Option<String>,
}

impl External {
    /// Starts the command, sends the prior and waits for `ready`; a command that does not
    /// start, exits or does not answer in time is an error before the run starts.
    pub fn new(name: &str, settings: ExternalSettings, prior: Prior) -> Result<Self, ControlError> {
        let invalid = |message: String| ControlError::Invalid {
            name: name.to_string(),
            message,
        };
        settings.validate().map_err(&invalid)?;
        let program = &settings.command[0];
        let mut child = std::process::Command::new(program)
            .args(&settings.command[1..])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| {
                invalid(format!(
                    "cannot start `{}`: {e}",
                    shell_words(&settings.command)
                ))
            })?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, lines) = crossbeam_channel::unbounded();
        std::thread::Builder::new()
            .name(format!("external-{name}"))
            .spawn(move || {
                for line in BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| invalid(format!("cannot start the reader thread: {e}")))?;
        let actuation = Actuation::of(&prior);
        let dof = prior.kinematics.dof();
        let previous = match actuation {
            Actuation::CameraTwist => Command::CameraTwist(Twist::zeros()),
            Actuation::Torque => Command::Torque(DVec::zeros(dof)),
            Actuation::JointVelocity => Command::JointVelocity(DVec::zeros(dof)),
        };
        let mut me = Self {
            name: name.to_string(),
            stdin: child.stdin.take(),
            child,
            lines,
            actuation,
            previous,
            gone: None,
            settings,
            prior,
        };
        let hello = prior_message(name, &me.prior);
        if let Err(e) = me.send(&hello) {
            let why = me.exit_status();
            return Err(invalid(format!(
                "`{}` did not take the prior: {e}{why}",
                shell_words(&me.settings.command)
            )));
        }
        let timeout = Duration::from_millis(me.settings.start_timeout_ms);
        match me.lines.recv_timeout(timeout) {
            Ok(line) => {
                let v: Value = serde_json::from_str(&line).unwrap_or(Value::Null);
                if v.get("type").and_then(Value::as_str) != Some("ready") {
                    return Err(invalid(format!(
                        "`{}` answered the prior with `{}`, expected {{\"type\": \"ready\"}}",
                        shell_words(&me.settings.command),
                        quote(&line)
                    )));
                }
            }
            Err(RecvTimeoutError::Timeout) => {
                return Err(invalid(format!(
                    "`{}` did not answer the prior with `ready` within {} ms (start_timeout_ms)",
                    shell_words(&me.settings.command),
                    me.settings.start_timeout_ms
                )))
            }
            Err(RecvTimeoutError::Disconnected) => {
                let why = me.exit_status();
                return Err(invalid(format!(
                    "`{}` closed its output before `ready`{why}",
                    shell_words(&me.settings.command)
                )));
            }
        }
        Ok(me)
    }

    /// Writes one message line.
    fn send(&mut self, message: &Value) -> std::io::Result<()> {
        let stdin = self
            .stdin
            .as_mut()
            .ok_or_else(|| std::io::Error::other("input closed"))?;
        let mut line = serde_json::to_string(message).map_err(std::io::Error::other)?;
        line.push('\n');
        stdin.write_all(line.as_bytes())?;
        stdin.flush()
    }

    /// ", exit status N" once the child has exited (waiting up to 200 ms), else "".
    fn exit_status(&mut self) -> String {
        let until = Instant::now() + Duration::from_millis(200);
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => return format!(" ({status})"),
                Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(5)),
                _ => return String::new(),
            }
        }
    }

    /// The previous command within the joint limits.
    fn held(&self) -> Command {
        let limits = self.prior.kinematics.limits();
        let clamp = |v: &DVec, max: &DVec| {
            DVec::from_iterator(
                v.len(),
                v.iter().zip(max.iter()).map(|(x, m)| x.clamp(-m, *m)),
            )
        };
        match &self.previous {
            Command::Torque(t) => Command::Torque(clamp(t, &limits.tau_max_nm)),
            Command::JointVelocity(qd) => Command::JointVelocity(clamp(qd, &limits.qd_max_rad_s)),
            Command::CameraTwist(t) => Command::CameraTwist(*t),
        }
    }

    /// The output that holds the previous command, with the reason as an event.
    fn hold(&self, why: String) -> ControlOutput {
        let mut out = ControlOutput::command(self.held());
        out.events
            .push(format!("{why}: holding the previous command"));
        out
    }

    /// The child is gone: hold, and end the run with `why`.
    fn end(&mut self, why: String) -> ControlOutput {
        let why = format!("{why}{}", self.exit_status());
        self.gone = Some(why.clone());
        let mut out = ControlOutput::command(self.held());
        out.end_run = Some(why);
        out
    }
}

impl Controller for External {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        if let Some(why) = &self.gone {
            let mut out = ControlOutput::command(self.held());
            out.end_run = Some(why.clone());
            return out;
        }
        let program = shell_words(&self.settings.command);
        let message = observation_message(&self.prior, obs);
        if let Err(e) = self.send(&message) {
            return self.end(format!(
                "external controller `{program}` stopped taking input at step {} ({e})",
                obs.step
            ));
        }
        let deadline = Instant::now() + Duration::from_millis(self.settings.step_timeout_ms);
        let dof = self.prior.kinematics.dof();
        let features = self.prior.desired_px.len();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = match self.lines.recv_timeout(left) {
                Ok(line) => line,
                Err(RecvTimeoutError::Timeout) => {
                    return self.hold(format!(
                        "external controller `{program}`: no reply within {} ms at step {} (step_timeout_ms)",
                        self.settings.step_timeout_ms, obs.step
                    ));
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return self.end(format!(
                        "external controller `{program}` exited at step {}",
                        obs.step
                    ));
                }
            };
            match parse_reply(&line, obs.step, self.actuation, dof, features) {
                Ok(None) => continue, // a late reply to an earlier step
                Ok(Some(reply)) => {
                    let command = match reply.key {
                        "tau" => Command::Torque(DVec::from_vec(reply.command)),
                        "qd" => Command::JointVelocity(DVec::from_vec(reply.command)),
                        _ => Command::CameraTwist(Twist::from_column_slice(&reply.command)),
                    };
                    let mut out = ControlOutput::command(command.clone());
                    if let Command::CameraTwist(t) = command {
                        out.camera_twist = Some(t);
                    }
                    self.previous = command;
                    out.scalars = reply.scalars;
                    if let Some(note) = reply.note {
                        out.events.push(note);
                    }
                    if let Some(l) = reply.jacobian {
                        out.jacobian_used = Some(l);
                    }
                    return out;
                }
                Err(why) => {
                    return self.hold(format!(
                        "external controller `{program}`: bad reply at step {}: {why} (line: {})",
                        obs.step,
                        quote(&line)
                    ));
                }
            }
        }
    }
}

impl Drop for External {
    fn drop(&mut self) {
        if self.gone.is_none() {
            let _ = self.send(&json!({"type": "end"}));
        }
        // Closing the input tells a well-behaved client to exit; give it a moment.
        self.stdin = None;
        let until = Instant::now() + Duration::from_millis(500);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl std::fmt::Debug for External {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("External")
            .field("name", &self.name)
            .field("command", &self.settings.command)
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_split_like_a_shell_without_one() {
        assert_eq!(
            split_command("python3 my_controller.py").unwrap(),
            ["python3", "my_controller.py"]
        );
        assert_eq!(
            split_command(r#"  "/opt/my tools/ctl" --gain '0.5 1' a\ b "x\"y" "#).unwrap(),
            ["/opt/my tools/ctl", "--gain", "0.5 1", "a b", "x\"y"]
        );
        for bad in ["", "   ", "'open", "\"open", "end\\"] {
            assert!(split_command(bad).is_err(), "{bad:?}");
        }
        // Quoted back for messages, so that they split into the same words again.
        let words = split_command(r#"sh -c 'head -1 > f' "it's" plain"#).unwrap();
        let shown = shell_words(&words);
        assert_eq!(shown, r#"sh -c 'head -1 > f' 'it'\''s' plain"#);
        assert_eq!(split_command(&shown).unwrap(), words);
    }

    #[test]
    fn replies_are_checked_against_the_arm() {
        let p = |line: &str| parse_reply(line, 7, Actuation::Torque, 2, 4).map(|r| r.is_some());
        assert_eq!(p(r#"{"type":"command","step":7,"tau":[0.5,-1]}"#), Ok(true));
        assert_eq!(p(r#"{"type":"command","tau":[0.5,-1]}"#), Ok(true));
        assert_eq!(p(r#"{"type":"command","qd":[0.5,-1]}"#), Ok(true));
        assert_eq!(
            p(r#"{"type":"command","step":6,"tau":[0.5,-1]}"#),
            Ok(false)
        );
        for (bad, says) in [
            ("nope", "not JSON"),
            (
                r#"{"type":"command","twist":[0,0,0,0,0,0]}"#,
                "takes `tau` or `qd`",
            ),
            (r#"{"type":"command","tau":[0,0],"qd":[0,0]}"#, "several"),
            (r#"{"type":"command"}"#, "no command"),
            (r#"{"type":"command","tau":[1]}"#, "has 1 entries"),
            (
                r#"{"type":"command","tau":[1,null]}"#,
                "not a finite number",
            ),
            (r#"{"type":"ready"}"#, "expected `command`"),
            (r#"{"type":"command","step":9,"tau":[0,0]}"#, "ahead"),
            (
                r#"{"type":"command","tau":[0,0],"jacobian":[[1,2]]}"#,
                "rows",
            ),
        ] {
            let e = p(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
