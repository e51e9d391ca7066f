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
//! Failures never break the run or the recording, and nothing the child does can block
//! servoscope (the pipes are in [`pipe`]: a writer thread that never makes a step wait, a
//! reader that cuts lines at `max_line_bytes` and queues a bounded number):
//! - a reply that is late (more than `step_timeout_ms`), malformed, too long, of the wrong
//!   kind or size, or not finite: the previous command is held (within the joint limits) and
//!   an event says why; a late reply that arrives afterwards is recognised by its `step` and
//!   dropped; a child that has not taken the observation in time (it stopped reading) is a
//!   late step too;
//! - nothing at all from the child for `unresponsive_secs`: the run ends
//!   ([`EndReason::ControllerUnresponsive`]) and the child is killed;
//! - a child that exits or closes its output: the run ends after this step
//!   ([`EndReason::ControllerEnded`]) with its exit status;
//! - Ctrl-C ([`crate::interrupt`]) cuts every wait short.
//!
//! In every case the recording so far is complete.

mod pipe;

use super::{Command, ControlError, ControlOutput, Controller, Observation, Prior, RunEnd};
use crate::math::{DMat, DVec, Real, Twist};
use crate::settings::keys;
use crate::telemetry::EndReason;
use pipe::{Inbox, Incoming, NoLine, Outbox, Posted};
use serde::Deserialize;
use serde_json::{json, Value};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

pub use pipe::INBOX_CAPACITY;

/// The version of the line protocol (the `protocol` field of the `prior` message).
pub const PROTOCOL_VERSION: u32 = 1;

/// The largest `max_line_bytes` accepted (4 MiB): the reply queue then holds at most
/// [`INBOX_CAPACITY`] × 4 MiB = 256 MiB (64 MiB at the default).
pub const MAX_LINE_BYTES_LIMIT: usize = 4 << 20;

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
    /// Nothing read from the child for this long, seconds, ends the run
    /// (`controller_unresponsive`) and kills the child. Default 10.
    pub unresponsive_secs: f64,
    /// The longest reply line kept, bytes; a longer one is read past and dropped as
    /// malformed. Default 1048576 (1 MiB).
    pub max_line_bytes: usize,
}

keys::deserialize_naming_keys!(ExternalSettings);

impl Default for ExternalSettings {
    fn default() -> Self {
        Self {
            command: Vec::new(),
            step_timeout_ms: 5000,
            start_timeout_ms: 30_000,
            unresponsive_secs: 10.0,
            max_line_bytes: 1 << 20,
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
        let u = self.unresponsive_secs;
        if !(u.is_finite() && u > 0.0 && u <= 86_400.0) {
            return Err(format!(
                "`unresponsive_secs`: must be in (0, 86400] s, got {u}"
            ));
        }
        if !(1024..=MAX_LINE_BYTES_LIMIT).contains(&self.max_line_bytes) {
            return Err(format!(
                "`max_line_bytes`: must be in 1024..={MAX_LINE_BYTES_LIMIT}, got {}",
                self.max_line_bytes
            ));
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
    check_type(obj)?;
    if is_stale(obj, step)? {
        return Ok(None);
    }
    let key = command_key(obj, actuation)?;
    let size = if key == "twist" { 6 } else { dof };
    let command = numbers(key, &obj[key])?;
    if command.len() != size {
        return Err(format!(
            "`{key}` has {} entries, the arm takes {size}",
            command.len()
        ));
    }
    Ok(Some(Reply {
        key,
        command,
        scalars: reply_scalars(obj)?,
        note: reply_note(obj)?,
        jacobian: reply_jacobian(obj, features)?,
    }))
}

/// A reply's fields, by name.
type Fields = serde_json::Map<String, Value>;

/// The reply is a `command`.
fn check_type(obj: &Fields) -> Result<(), String> {
    match obj.get("type").and_then(Value::as_str) {
        Some("command") => Ok(()),
        Some(other) => Err(format!("`type` is `{other}`, expected `command`")),
        None => Err("no `type` (expected `command`)".into()),
    }
}

/// True when the reply's `step` is an earlier step's; a step ahead of `step` is an error.
fn is_stale(obj: &Fields, step: u64) -> Result<bool, String> {
    let Some(s) = obj.get("step") else {
        return Ok(false);
    };
    let s = s.as_u64().ok_or("`step` is not a step number")?;
    if s > step {
        return Err(format!("`step` {s} is ahead of the current step {step}"));
    }
    Ok(s < step)
}

/// The one command key given (`tau`, `qd` or `twist`), if the arm takes it.
fn command_key(obj: &Fields, actuation: Actuation) -> Result<&'static str, String> {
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
    match given.as_slice() {
        [k] if allowed.contains(k) => Ok(*k),
        [k] => Err(format!(
            "`{k}` given, but this arm ({}) takes {takes}",
            actuation.name()
        )),
        [] => Err(format!("no command: this arm takes {takes}")),
        _ => Err(format!("several commands given ({})", given.join(", "))),
    }
}

/// An array of finite numbers named `name`.
fn numbers(name: &str, value: &Value) -> Result<Vec<Real>, String> {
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
}

/// The optional named `scalars`.
fn reply_scalars(obj: &Fields) -> Result<Vec<(String, Real)>, String> {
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
    Ok(scalars)
}

/// The optional `note`.
fn reply_note(obj: &Fields) -> Result<Option<String>, String> {
    match obj.get("note") {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) => Ok(Some(s.clone())),
        Some(_) => Err("`note` is not a string".into()),
    }
}

/// The optional `jacobian` (2 rows per feature, 6 columns).
fn reply_jacobian(obj: &Fields, features: usize) -> Result<Option<DMat>, String> {
    let rows = match obj.get("jacobian") {
        None | Some(Value::Null) => return Ok(None),
        Some(rows) => rows
            .as_array()
            .ok_or("`jacobian` is not an array of rows")?,
    };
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
    Ok(Some(l))
}

/// The longest part of a bad line quoted in an event.
const QUOTE_CHARS: usize = 120;

fn quote(line: &str) -> String {
    let mut q: String = line.chars().take(QUOTE_CHARS).collect();
    if line.chars().nth(QUOTE_CHARS).is_some() {
        q.push('…');
    }
    q
}

/// Starts the command (no shell) with its stdin and stdout piped, and the pipe threads of
/// [`pipe`]; the child is killed again when the threads cannot start.
fn spawn(
    name: &str,
    settings: &ExternalSettings,
    program: &str,
) -> Result<(Child, Outbox, Inbox), String> {
    let mut child = std::process::Command::new(&settings.command[0])
        .args(&settings.command[1..])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| format!("cannot start `{program}`: {e}"))?;
    let pipes = child
        .stdin
        .take()
        .zip(child.stdout.take())
        .ok_or_else(|| "no pipes to the child".to_string())
        .and_then(|(stdin, stdout)| {
            let threads = || -> std::io::Result<(Outbox, Inbox)> {
                Ok((
                    Outbox::spawn(name, stdin)?,
                    Inbox::spawn(name, stdout, settings.max_line_bytes)?,
                ))
            };
            threads().map_err(|e| format!("cannot start the pipe threads: {e}"))
        });
    match pipes {
        Ok((input, replies)) => Ok((child, input, replies)),
        Err(e) => {
            let _ = child.kill();
            let _ = child.wait();
            Err(e)
        }
    }
}

/// A controller in a child process (see the module docs).
pub struct External {
    name: String,
    /// The command as one would type it, for messages.
    program: String,
    settings: ExternalSettings,
    prior: Prior,
    actuation: Actuation,
    child: Child,
    input: Outbox,
    replies: Inbox,
    /// When the child last wrote a line (or, before that, when it was started).
    last_heard: Instant,
    /// The command applied at the previous step.
    previous: Command,
    /// Set once the run must end: every later step holds and ends it again.
    gone: Option<RunEnd>,
}

/// How a wait for the child ended.
enum Waited {
    Got(Incoming),
    /// The step's time is up.
    Late,
    /// Nothing from the child for `unresponsive_secs`.
    Unresponsive,
    /// The child closed its output.
    Closed,
    /// Ctrl-C.
    Interrupted,
}

impl External {
    /// Starts the command, sends the prior and waits for `ready`; a command that does not
    /// start, exits or does not answer in time is an error before the run starts.
    pub fn new(name: &str, settings: ExternalSettings, prior: Prior) -> Result<Self, ControlError> {
        let invalid = ControlError::invalid_for(name);
        settings.validate().map_err(invalid)?;
        let program = shell_words(&settings.command);
        let (child, input, replies) = spawn(name, &settings, &program).map_err(invalid)?;
        let actuation = Actuation::of(&prior);
        let dof = prior.kinematics.dof();
        let previous = match actuation {
            Actuation::CameraTwist => Command::CameraTwist(Twist::zeros()),
            Actuation::Torque => Command::Torque(DVec::zeros(dof)),
            Actuation::JointVelocity => Command::JointVelocity(DVec::zeros(dof)),
        };
        let mut me = Self {
            name: name.to_string(),
            program,
            child,
            input,
            replies,
            last_heard: Instant::now(),
            actuation,
            previous,
            gone: None,
            settings,
            prior,
        };
        me.handshake().map_err(invalid)?;
        me.last_heard = Instant::now();
        Ok(me)
    }

    /// Sends the prior and waits for `ready` (at most `start_timeout_ms`).
    fn handshake(&mut self) -> Result<(), String> {
        let hello = prior_message(&self.name, &self.prior);
        if let Err(e) = self.send(&hello) {
            let why = self.exit_status();
            return Err(format!(
                "`{}` did not take the prior: {e}{why}",
                self.program
            ));
        }
        let deadline = Instant::now() + Duration::from_millis(self.settings.start_timeout_ms);
        match self.wait(deadline, false) {
            Waited::Got(Incoming::Line(line)) => {
                let v: Value = serde_json::from_str(&line).unwrap_or(Value::Null);
                if v.get("type").and_then(Value::as_str) != Some("ready") {
                    return Err(format!(
                        "`{}` answered the prior with `{}`, expected {{\"type\": \"ready\"}}",
                        self.program,
                        quote(&line)
                    ));
                }
                Ok(())
            }
            Waited::Got(Incoming::TooLong { bytes }) => Err(format!(
                "`{}` answered the prior with a line of {bytes} bytes (max_line_bytes {}), expected {{\"type\": \"ready\"}}",
                self.program, self.settings.max_line_bytes
            )),
            Waited::Late | Waited::Unresponsive => {
                let taken = if self.input.delivered() {
                    ""
                } else {
                    " (it did not even read the prior)"
                };
                Err(format!(
                    "`{}` did not answer the prior with `ready` within {} ms (start_timeout_ms){taken}",
                    self.program, self.settings.start_timeout_ms
                ))
            }
            Waited::Closed => {
                let why = self.exit_status();
                Err(format!(
                    "`{}` closed its output before `ready`{why}",
                    self.program
                ))
            }
            Waited::Interrupted => Err(format!(
                "interrupted while waiting for `{}` to answer the prior",
                self.program
            )),
        }
    }

    /// Hands one message line to the writer thread (never waits).
    fn send(&mut self, message: &Value) -> Result<Posted, String> {
        let mut line = serde_json::to_vec(message).map_err(|e| e.to_string())?;
        line.push(b'\n');
        self.input.post(line)
    }

    /// Waits for the next item from the child until `deadline` (the step's, or the start's)
    /// and, with `watch`, until nothing has been heard for `unresponsive_secs`; looks at
    /// Ctrl-C every [`crate::interrupt::POLL`].
    fn wait(&mut self, deadline: Instant, watch: bool) -> Waited {
        let silence = Duration::from_secs_f64(self.settings.unresponsive_secs);
        loop {
            if crate::interrupt::requested() {
                return Waited::Interrupted;
            }
            // Bytes of a line not yet ended count as hearing from the child.
            let heard = self.last_heard.max(self.replies.last_activity());
            let unresponsive_at = watch.then(|| heard + silence);
            let now = Instant::now();
            if unresponsive_at.is_some_and(|u| now >= u) {
                return Waited::Unresponsive;
            }
            let until = unresponsive_at.map_or(deadline, |u| deadline.min(u));
            if now >= deadline {
                return Waited::Late;
            }
            let slice = (until - now).min(crate::interrupt::POLL);
            match self.replies.recv_timeout(slice) {
                Ok(item) => {
                    self.last_heard = Instant::now();
                    return Waited::Got(item);
                }
                Err(NoLine::Timeout) => {}
                Err(NoLine::Closed) => return Waited::Closed,
            }
        }
    }

    /// " (exit status N)" once the child has exited (waiting up to 200 ms), else "".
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
        hold_within_limits(&self.previous, &self.prior)
    }

    /// The output that holds the previous command, with the reason as an event.
    fn hold(&self, why: String) -> ControlOutput {
        hold_with_event(&self.previous, &self.prior, why)
    }

    /// The run must end (`reason`, with `why`): hold, and end it.
    fn end(&mut self, reason: EndReason, why: String) -> ControlOutput {
        let end = RunEnd {
            reason,
            message: why,
        };
        self.gone = Some(end.clone());
        let mut out = ControlOutput::command(self.held());
        out.end_run = Some(end);
        out
    }

    /// The child is unresponsive: kill it and end the run.
    fn give_up(&mut self, step: u64) -> ControlOutput {
        let _ = self.child.kill();
        let status = self.exit_status();
        let reading = if self.input.delivered() {
            ""
        } else {
            "; it had stopped reading its input"
        };
        let why = format!(
            "external controller `{}` wrote nothing for {} s (unresponsive_secs) at step {step}{reading}: killed{status}",
            self.program, self.settings.unresponsive_secs
        );
        self.end(EndReason::ControllerUnresponsive, why)
    }

    /// Turns one reply line of `step` into the output; `None` for a stale reply.
    fn take_reply(&mut self, line: &str, step: u64) -> Option<ControlOutput> {
        let who = format!("external controller `{}`", self.program);
        take_reply(
            line,
            step,
            self.actuation,
            &self.prior,
            &mut self.previous,
            &who,
        )
    }
}

/// The output for one reply line of `step` (`None` for a stale reply, an earlier step's): a
/// good reply becomes the command and the new `previous`; a bad one holds `previous` within
/// the limits, with an event that starts with `who` and quotes the line.
fn take_reply(
    line: &str,
    step: u64,
    actuation: Actuation,
    prior: &Prior,
    previous: &mut Command,
    who: &str,
) -> Option<ControlOutput> {
    let dof = prior.kinematics.dof();
    let features = prior.desired_px.len();
    match parse_reply(line, step, actuation, dof, features) {
        Ok(None) => None,
        Ok(Some(reply)) => {
            let (out, command) = output_of(reply);
            *previous = command;
            Some(out)
        }
        Err(why) => Some(hold_with_event(
            previous,
            prior,
            format!(
                "{who}: bad reply at step {step}: {why} (line: {})",
                quote(line)
            ),
        )),
    }
}

/// The output that holds `previous` within the limits, with `why` as an event.
fn hold_with_event(previous: &Command, prior: &Prior, why: String) -> ControlOutput {
    let mut out = ControlOutput::command(hold_within_limits(previous, prior));
    out.events
        .push(format!("{why}: holding the previous command"));
    out
}

/// `previous` within the prior's joint limits.
fn hold_within_limits(previous: &Command, prior: &Prior) -> Command {
    let limits = prior.kinematics.limits();
    let clamp = |v: &DVec, max: &DVec| {
        DVec::from_iterator(
            v.len(),
            v.iter().zip(max.iter()).map(|(x, m)| x.clamp(-m, *m)),
        )
    };
    match previous {
        Command::Torque(t) => Command::Torque(clamp(t, &limits.tau_max_nm)),
        Command::JointVelocity(qd) => Command::JointVelocity(clamp(qd, &limits.qd_max_rad_s)),
        Command::CameraTwist(t) => Command::CameraTwist(*t),
    }
}

/// The output of a good reply, and its command (held if a later reply is bad).
fn output_of(reply: Reply) -> (ControlOutput, Command) {
    let command = match reply.key {
        "tau" => Command::Torque(DVec::from_vec(reply.command)),
        "qd" => Command::JointVelocity(DVec::from_vec(reply.command)),
        _ => Command::CameraTwist(Twist::from_column_slice(&reply.command)),
    };
    let mut out = ControlOutput::command(command.clone());
    if let Command::CameraTwist(t) = command {
        out.camera_twist = Some(t);
    }
    out.scalars = reply.scalars;
    out.events.extend(reply.note);
    out.jacobian_used = reply.jacobian;
    (out, command)
}

impl Controller for External {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        if let Some(end) = &self.gone {
            let mut out = ControlOutput::command(self.held());
            out.end_run = Some(end.clone());
            return out;
        }
        let message = observation_message(&self.prior, obs);
        if let Err(e) = self.send(&message) {
            let status = self.exit_status();
            let why = format!(
                "external controller `{}` stopped taking input at step {} ({e}){status}",
                self.program, obs.step
            );
            return self.end(EndReason::ControllerEnded, why);
        }
        let dropped = self.replies.take_dropped();
        let mut out = self.reply_to(obs.step);
        if dropped > 0 {
            out.events.push(format!(
                "external controller `{}`: {dropped} reply line(s) dropped before step {}: it writes faster than one line a step (at most {INBOX_CAPACITY} wait)",
                self.program, obs.step
            ));
        }
        out
    }
}

impl External {
    /// Waits for this step's reply and turns it into the output.
    fn reply_to(&mut self, step: u64) -> ControlOutput {
        let deadline = Instant::now() + Duration::from_millis(self.settings.step_timeout_ms);
        loop {
            match self.wait(deadline, true) {
                Waited::Got(Incoming::Line(line)) => {
                    if let Some(out) = self.take_reply(&line, step) {
                        return out;
                    }
                }
                Waited::Got(Incoming::TooLong { bytes }) => {
                    return self.hold(format!(
                        "external controller `{}`: bad reply at step {step}: a line of {bytes} bytes, longer than max_line_bytes ({}), dropped",
                        self.program, self.settings.max_line_bytes
                    ));
                }
                Waited::Late => {
                    let why = if self.input.delivered() {
                        format!(
                            "no reply within {} ms at step {step} (step_timeout_ms)",
                            self.settings.step_timeout_ms
                        )
                    } else {
                        format!(
                            "the observation of step {step} not taken within {} ms (step_timeout_ms): the controller does not read its input",
                            self.settings.step_timeout_ms
                        )
                    };
                    return self.hold(format!("external controller `{}`: {why}", self.program));
                }
                Waited::Unresponsive => return self.give_up(step),
                Waited::Closed => {
                    let status = self.exit_status();
                    let why = format!(
                        "external controller `{}` exited at step {step}{status}",
                        self.program
                    );
                    return self.end(EndReason::ControllerEnded, why);
                }
                // The run loop sees the same request before the next step and ends the run.
                Waited::Interrupted => return ControlOutput::command(self.held()),
            }
        }
    }
}

impl Drop for External {
    fn drop(&mut self) {
        // A child that still reads its input is told to end and given a moment to exit; one
        // that stopped reading (or is gone) is killed at once.
        let reading = self.gone.is_none()
            && self.input.delivered()
            && self.send(&json!({"type": "end"})).is_ok()
            && self.input.wait_delivered(Duration::from_millis(100));
        self.input.close();
        if reading {
            let until = Instant::now() + Duration::from_millis(500);
            while Instant::now() < until {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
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

    /// Reply lines: random bytes, random text, and command objects with random fields,
    /// sizes and values (numbers, huge, non-finite spellings, nulls, strings).
    fn reply_line() -> impl proptest::strategy::Strategy<Value = String> {
        use proptest::prelude::*;
        let number = prop_oneof![
            any::<f64>().prop_map(|x| format!("{x:e}")),
            (-10.0..10.0f64).prop_map(|x| x.to_string()),
            Just("1e308".to_string()),
            Just("-1e999".to_string()),
            Just("null".to_string()),
            Just("\"1\"".to_string()),
        ];
        let list =
            prop::collection::vec(number.clone(), 0..9).prop_map(|v| format!("[{}]", v.join(",")));
        let value = prop_oneof![
            list.clone(),
            number,
            prop::collection::vec(list, 0..10).prop_map(|v| format!("[{}]", v.join(","))),
            Just("{\"a\":1,\"b\":\"x\"}".to_string()),
        ];
        let key = prop_oneof![
            Just("tau"),
            Just("qd"),
            Just("twist"),
            Just("jacobian"),
            Just("scalars"),
            Just("note"),
            Just("step"),
            Just("type"),
        ];
        let command = (
            prop::collection::vec((key, value), 0..5),
            prop::option::of(0u64..12),
            any::<bool>(),
        )
            .prop_map(|(fields, step, typed)| {
                let mut parts: Vec<String> = Vec::new();
                if typed {
                    parts.push("\"type\":\"command\"".into());
                }
                if let Some(s) = step {
                    parts.push(format!("\"step\":{s}"));
                }
                parts.extend(fields.iter().map(|(k, v)| format!("\"{k}\":{v}")));
                format!("{{{}}}", parts.join(","))
            });
        prop_oneof![
            prop::collection::vec(any::<u8>(), 0..200)
                .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
            any::<String>(),
            command,
        ]
    }

    fn within(v: &DVec, max: &DVec) -> bool {
        v.iter().zip(max.iter()).all(|(x, m)| x.abs() <= *m)
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]

        /// Whatever the client writes, the parser and the hold logic never panic, and the
        /// command is finite and the arm's size; a held one is within the limits.
        #[test]
        fn any_reply_gives_a_finite_command(
            lines in proptest::collection::vec(reply_line(), 1..12),
            arm in 0usize..2,
        ) {
            let scene = crate::scene::load(["han2024_2dof", "free_camera_square"][arm]).unwrap();
            let prior = crate::sim::prior_from_scene(&scene);
            let actuation = Actuation::of(&prior);
            let dof = prior.kinematics.dof();
            let limits = prior.kinematics.limits();
            let mut previous = match actuation {
                Actuation::CameraTwist => Command::CameraTwist(Twist::zeros()),
                Actuation::Torque => Command::Torque(DVec::from_element(dof, 1e9)),
                Actuation::JointVelocity => Command::JointVelocity(DVec::zeros(dof)),
            };
            for (step, line) in lines.iter().enumerate() {
                let Some(out) = take_reply(line, step as u64, actuation, &prior, &mut previous, "c")
                else {
                    continue;
                };
                let held = out.events.iter().any(|e| e.contains("holding the previous command"));
                match &out.command {
                    Command::Torque(t) => {
                        proptest::prop_assert_eq!(t.len(), dof);
                        proptest::prop_assert!(t.iter().all(|x| x.is_finite()));
                        if held {
                            proptest::prop_assert!(within(t, &limits.tau_max_nm));
                        }
                    }
                    Command::JointVelocity(qd) => {
                        proptest::prop_assert_eq!(qd.len(), dof);
                        proptest::prop_assert!(qd.iter().all(|x| x.is_finite()));
                        if held {
                            proptest::prop_assert!(within(qd, &limits.qd_max_rad_s));
                        }
                    }
                    Command::CameraTwist(t) => {
                        proptest::prop_assert!(t.iter().all(|x| x.is_finite()));
                    }
                }
                if let Some(l) = &out.jacobian_used {
                    proptest::prop_assert!(l.iter().all(|x| x.is_finite()));
                }
            }
        }
    }
}
