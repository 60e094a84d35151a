//! GRBL 1.1 in jog mode: one `$J=G91 G21 X.. Y.. F..` line per move, streamed
//! send-response (the next line only after the previous one's `ok`/`error:N`, so at
//! most one line, at most 80 bytes, is ever unacknowledged: far under the 127-byte
//! receive buffer), `?` status reports for the machine position, jog cancel (0x85) to
//! stop, alarms reported and unlocked with `$X` only when allowed.
//!
//! Error policy: `error:15` (jog travel exceeds soft limits) and `error:13` (safety
//! door) are reported as `Rejected` and the loop carries on: the stage is at a wall or
//! paused, the next command may be fine. `error:8`/`error:9` mean the controller is
//! locked (alarm): reported as `Alarm`. Every other error means the controller does not
//! understand the jog lines at all (not GRBL 1.1, wrong settings) and is fatal.

use std::time::{Duration, Instant};

use pushq_messages::monotonic_ns;
use pushq_world::Millimetres;

use crate::{
    Ack, MachineMove, MachinePosition, MmPerMin, Outcome, Protocol, SerialLines, Stage, StageError,
    three_decimals,
};

const STATUS_QUERY: u8 = b'?';
const JOG_CANCEL: u8 = 0x85;
const SOFT_RESET: u8 = 0x18;
/// GRBL's feedback after a critical alarm (hard or soft limit): only a reset helps.
const CRITICAL_EVENT: &str = "[MSG:Reset to continue]";
/// GRBL's longest line (LINE_BUFFER_SIZE 80, newline included).
const MAX_LINE: usize = 80;
/// While waiting for Idle after a jog cancel: GRBL's manual asks for at most 5-10 Hz.
const STOP_POLL: Duration = Duration::from_millis(100);
/// A GRBL board that resets when its port opens (Arduino DTR) needs this to boot.
const BOOT_WINDOW: Duration = Duration::from_millis(2500);
const BOOT_POLL: Duration = Duration::from_millis(250);
/// After `ALARM:N` GRBL may or may not still answer the line in flight.
const ALARM_GRACE: Duration = Duration::from_millis(250);

/// Options of the GRBL driver.
#[derive(Clone, Copy, Debug)]
pub struct GrblOptions {
    pub feed: MmPerMin,
    /// Longest wait for any answer.
    pub ack_timeout: Duration,
    /// Send `$X` after an alarm (otherwise commands report `Alarm` and nothing moves).
    pub unlock_on_alarm: bool,
}

/// GRBL's machine state, the first field of a status report.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum State {
    Idle,
    Run,
    Hold,
    Jog,
    Alarm,
    Door,
    Check,
    Home,
    Sleep,
    Other(String),
}

impl State {
    fn parse(s: &str) -> State {
        // "Hold:0", "Door:1": the sub-state does not matter here.
        match s.split(':').next().unwrap_or("") {
            "Idle" => State::Idle,
            "Run" => State::Run,
            "Hold" => State::Hold,
            "Jog" => State::Jog,
            "Alarm" => State::Alarm,
            "Door" => State::Door,
            "Check" => State::Check,
            "Home" => State::Home,
            "Sleep" => State::Sleep,
            other => State::Other(other.to_string()),
        }
    }
}

/// A parsed status report.
#[derive(Clone, Debug, PartialEq)]
pub struct Status {
    pub state: State,
    /// `MPos` (or `WPos` when `$10` asks for work positions).
    pub position: Option<MachinePosition>,
}

/// One line from GRBL.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply {
    Ok,
    Error(u32),
    Alarm(u32),
    Status(Status),
    /// `Grbl 1.1h ['$' for help]`: the controller (re)started.
    Greeting(String),
    /// `[MSG:...]`, `[GC:...]` and other bracketed feedback, `$N=V` settings, blanks.
    Info(String),
    /// Anything else: not GRBL talking.
    Garbage(String),
}

impl Reply {
    pub fn parse(line: &str) -> Reply {
        let t = line.trim();
        if t == "ok" {
            return Reply::Ok;
        }
        if let Some(n) = t.strip_prefix("error:") {
            return n
                .parse()
                .map_or_else(|_| Reply::Garbage(t.into()), Reply::Error);
        }
        if let Some(n) = t.strip_prefix("ALARM:") {
            return n
                .parse()
                .map_or_else(|_| Reply::Garbage(t.into()), Reply::Alarm);
        }
        if let Some(body) = t.strip_prefix('<').and_then(|b| b.strip_suffix('>')) {
            return parse_status(body).map_or_else(|| Reply::Garbage(t.into()), Reply::Status);
        }
        if t.starts_with("Grbl ") {
            return Reply::Greeting(t.into());
        }
        let printable = t.chars().all(|c| c.is_ascii_graphic() || c == ' ');
        if t.is_empty()
            || (printable && t.starts_with('[') && t.ends_with(']'))
            || (printable && t.starts_with('$') && t.contains('='))
            || (printable && t.starts_with('>') && t.ends_with(":ok"))
        {
            return Reply::Info(t.into());
        }
        Reply::Garbage(t.into())
    }
}

fn parse_status(body: &str) -> Option<Status> {
    let mut fields = body.split('|');
    let state = State::parse(fields.next()?);
    let mut position = None;
    for f in fields {
        let (key, value) = f.split_once(':')?;
        if key == "MPos" || key == "WPos" {
            let v: Vec<f64> = value
                .split(',')
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()
                .ok()?;
            if v.len() < 2 {
                return None;
            }
            position = Some(MachinePosition {
                x: Millimetres(v[0]),
                y: Millimetres(v[1]),
            });
        }
    }
    Some(Status { state, position })
}

/// What GRBL 1.1's `ALARM:N` means (from its alarm code table).
pub fn alarm_meaning(code: u32) -> &'static str {
    match code {
        1 => "hard limit triggered; machine position is likely lost, re-homing is recommended",
        2 => "motion target exceeds machine travel (soft limit); position retained",
        3 => "reset while in motion; position may be lost, re-homing is recommended",
        4 => "probe fail: probe not in the expected initial state",
        5 => "probe fail: probe did not contact the workpiece",
        6 => "homing fail: reset during the homing cycle",
        7 => "homing fail: safety door opened during homing",
        8 => "homing fail: cycle failed to clear the limit switch when pulling off",
        9 => "homing fail: could not find the limit switch within the search distance",
        10 => "homing fail: second limit switch not found (dual axis)",
        _ => "unknown alarm code",
    }
}

/// What GRBL 1.1's `error:N` means (from its error code table).
pub fn error_meaning(code: u32) -> &'static str {
    match code {
        1 => "expected command letter",
        2 => "bad number format",
        3 => "invalid $ statement",
        4 => "negative value",
        5 => "homing not enabled",
        6 => "step pulse shorter than 3 us",
        7 => "EEPROM read failed",
        8 => "not idle: the controller is locked (alarm) or busy",
        9 => "G-code locked out during alarm or jog state",
        10 => "soft limits need homing enabled",
        11 => "line longer than 80 characters",
        12 => "step rate above 30 kHz",
        13 => "safety door open",
        14 => "build info or startup line too long",
        15 => "jog travel exceeds machine travel (soft limits)",
        16 => "invalid jog command",
        17 => "laser mode requires PWM output",
        20 => "unsupported or invalid G-code command",
        21 => "more than one G-code command from the same modal group",
        22 => "feed rate not set",
        23 => "G-code command needs an integer value",
        24 => "two G-code commands that both need axis words",
        25 => "repeated G-code word",
        26 => "no axis words in a command that needs them",
        27 => "invalid line number",
        28 => "G-code command is missing a required value word",
        33 => "invalid motion target",
        _ => "see GRBL's error code table",
    }
}

/// A GRBL 1.1 controller on a serial port.
pub struct GrblStage {
    io: SerialLines,
    options: GrblOptions,
    position: Option<MachinePosition>,
    /// `Some(code)` while the controller is locked by an alarm (0 = code unknown).
    alarm: Option<u32>,
    /// A critical alarm: GRBL reads no line before a soft reset.
    needs_reset: bool,
}

impl GrblStage {
    /// Finds a GRBL controller on `io`: polls `?` until a status report arrives (through
    /// a board's boot after a reset on open), then cancels a jog still running, and
    /// unlocks an alarm when allowed.
    pub fn connect(io: SerialLines, options: GrblOptions) -> Result<GrblStage, StageError> {
        let mut stage = GrblStage {
            io,
            options,
            position: None,
            alarm: None,
            needs_reset: false,
        };
        if let Err(e) = stage.handshake() {
            // The port is open: whatever the controller is doing, ask it to stop.
            stage.emergency_stop();
            return Err(e);
        }
        tracing::info!(
            "port {}: GRBL controller ready ({}, machine at {:?})",
            stage.io.device(),
            if stage.alarm.is_some() {
                "in alarm"
            } else {
                "Idle"
            },
            stage.position.map(|p| (p.x.0, p.y.0))
        );
        Ok(stage)
    }

    fn handshake(&mut self) -> Result<(), StageError> {
        let options = self.options;
        let window = BOOT_WINDOW.max(options.ack_timeout);
        let start = Instant::now();
        let status = loop {
            if start.elapsed() >= window {
                return Err(self.timeout(window, "a GRBL 1.1 status report to `?`"));
            }
            self.io.write(&[STATUS_QUERY])?;
            if let Some(s) = self.wait_status(Instant::now() + BOOT_POLL, true)? {
                break s;
            }
        };
        match status.state {
            State::Idle => {}
            State::Jog => {
                tracing::warn!(
                    "port {}: controller was jogging; cancelling",
                    self.io.device()
                );
                self.stop()?;
            }
            State::Alarm => {
                if self.alarm.is_none() {
                    self.alarm = Some(0);
                    self.report_alarm(0);
                }
                if options.unlock_on_alarm {
                    self.unlock()?;
                }
            }
            other => {
                return Err(StageError::State {
                    device: self.io.device().into(),
                    detail: format!(
                        "controller is in state {other:?}, expected Idle, Jog or Alarm \
                         (resume or reset it first)"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Whether the controller is locked by an alarm.
    pub fn alarm(&self) -> Option<u32> {
        self.alarm
    }

    fn timeout(&self, timeout: Duration, expected: &str) -> StageError {
        StageError::Timeout {
            device: self.io.device().into(),
            timeout,
            expected: expected.into(),
            protocol: Protocol::Grbl,
        }
    }

    fn garbage(&self, got: String, expected: &str) -> StageError {
        StageError::Unexpected {
            device: self.io.device().into(),
            got,
            expected: format!("{expected} (wrong --baud, or not a GRBL 1.1 controller?)"),
        }
    }

    fn report_alarm(&self, code: u32) {
        let hint = if self.options.unlock_on_alarm {
            "unlocking with $X"
        } else {
            "motors locked, commands are not sent until it is cleared ($X, or run with --unlock-on-alarm)"
        };
        if code == 0 {
            tracing::error!("port {}: controller is in alarm; {hint}", self.io.device());
        } else {
            tracing::error!(
                "port {}: ALARM:{code} ({}); {hint}",
                self.io.device(),
                alarm_meaning(code)
            );
        }
    }

    /// Handles a line that can arrive at any time; returns it back if it is not one.
    fn absorb(&mut self, reply: Reply) -> Option<Reply> {
        match reply {
            Reply::Alarm(code) => {
                if self.alarm != Some(code) {
                    self.report_alarm(code);
                }
                self.alarm = Some(code);
                None
            }
            Reply::Status(s) => {
                if s.position.is_some() {
                    self.position = s.position;
                }
                if s.state == State::Alarm && self.alarm.is_none() {
                    self.report_alarm(0);
                    self.alarm = Some(0);
                }
                Some(Reply::Status(s))
            }
            Reply::Info(text) => {
                if text == CRITICAL_EVENT {
                    self.needs_reset = true;
                }
                tracing::debug!("port {}: {text}", self.io.device());
                None
            }
            other => Some(other),
        }
    }

    /// Waits for a status report until `deadline`. During the handshake stale answers and
    /// the greeting are expected; later a greeting means the controller reset.
    fn wait_status(
        &mut self,
        deadline: Instant,
        handshake: bool,
    ) -> Result<Option<Status>, StageError> {
        const EXPECTED: &str = "a GRBL status report such as <Idle|MPos:0.000,0.000,0.000|FS:0,0>";
        while let Some(line) = self.io.read_line(deadline)? {
            match self.absorb(Reply::parse(&line)) {
                None => {}
                Some(Reply::Status(s)) => return Ok(Some(s)),
                Some(Reply::Greeting(g)) if handshake => {
                    if !g.starts_with("Grbl 1.1") {
                        tracing::warn!(
                            "port {}: {g:?}: pushq-motor is written for GRBL 1.1",
                            self.io.device()
                        );
                    } else {
                        tracing::info!("port {}: {g}", self.io.device());
                    }
                }
                Some(Reply::Ok | Reply::Error(_)) if handshake => {
                    tracing::debug!("port {}: stale answer {line:?}", self.io.device());
                }
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => return Err(self.garbage(line, EXPECTED)),
            }
        }
        Ok(None)
    }

    fn reset_error(&self, greeting: String) -> StageError {
        StageError::State {
            device: self.io.device().into(),
            detail: format!(
                "controller restarted ({greeting:?}) during a run; its queue and state are lost"
            ),
        }
    }

    /// Sends one line and waits for its `ok` / `error:N` up to the ack timeout plus
    /// `extra`.
    fn send_line(
        &mut self,
        line: &str,
        extra: Duration,
    ) -> Result<(u64, u64, Result<(), u32>), StageError> {
        debug_assert!(line.ends_with('\n') && line.len() <= MAX_LINE);
        let written = monotonic_ns();
        self.io.write(line.as_bytes())?;
        let timeout = self.options.ack_timeout + extra;
        let mut deadline = Instant::now() + timeout;
        let mut alarm_seen = false;
        loop {
            let Some(text) = self.io.read_line(deadline)? else {
                if alarm_seen {
                    // The alarm swallowed the line (GRBL resets its buffers).
                    return Ok((written, 0, Err(8)));
                }
                return Err(
                    self.timeout(timeout, &format!("ok or error:N to `{}`", line.trim_end()))
                );
            };
            let reply = Reply::parse(&text);
            if let Reply::Alarm(_) = reply {
                alarm_seen = true;
                deadline = deadline.min(Instant::now() + ALARM_GRACE);
            }
            match self.absorb(reply) {
                None | Some(Reply::Status(_)) => {}
                Some(Reply::Ok) => return Ok((written, monotonic_ns(), Ok(()))),
                Some(Reply::Error(n)) => return Ok((written, monotonic_ns(), Err(n))),
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => {
                    return Err(
                        self.garbage(text, &format!("ok or error:N to `{}`", line.trim_end()))
                    );
                }
            }
        }
    }

    /// `$X` clears the alarm lock; after a critical alarm a soft reset (0x18) comes
    /// first, as GRBL reads no line before it.
    fn unlock(&mut self) -> Result<(), StageError> {
        if self.needs_reset {
            tracing::warn!(
                "port {}: soft reset (0x18) after a critical alarm",
                self.io.device()
            );
            self.io.write(&[SOFT_RESET])?;
            let deadline = Instant::now() + BOOT_WINDOW.max(self.options.ack_timeout);
            loop {
                let line = self.io.read_line(deadline)?.ok_or_else(|| {
                    self.timeout(
                        BOOT_WINDOW.max(self.options.ack_timeout),
                        "the GRBL greeting after a soft reset",
                    )
                })?;
                if let Some(Reply::Greeting(g)) = self.absorb(Reply::parse(&line)) {
                    tracing::info!("port {}: {g}", self.io.device());
                    break;
                }
            }
            self.needs_reset = false;
        }
        // A late answer to a line the alarm interrupted must not pass for $X's.
        for line in self.io.drain(Duration::from_millis(50))? {
            if let Some(Reply::Greeting(_)) = self.absorb(Reply::parse(&line)) {
                tracing::info!("port {}: {line}", self.io.device());
            }
        }
        let code = self.alarm.unwrap_or(0);
        match self.send_line("$X\n", Duration::ZERO)?.2 {
            Ok(()) => {
                tracing::warn!(
                    "port {}: unlocked with $X after {}",
                    self.io.device(),
                    if code == 0 {
                        "an alarm".to_string()
                    } else {
                        format!("ALARM:{code}")
                    }
                );
                self.alarm = None;
                Ok(())
            }
            Err(n) => Err(StageError::Refused {
                device: self.io.device().into(),
                line: "$X".into(),
                code: n,
                meaning: error_meaning(n),
            }),
        }
    }
}

/// `$J=G91 G21 X<dx> Y<dy> F<feed>`: relative, millimetres (for this line only, whatever
/// the controller's modal state), three decimals as GRBL reports positions.
pub fn jog_line(mv: MachineMove, feed: MmPerMin) -> Result<String, StageError> {
    let line = format!(
        "$J=G91 G21 X{} Y{} F{:.0}\n",
        three_decimals(mv.x.0),
        three_decimals(mv.y.0),
        feed.0
    );
    if line.len() > MAX_LINE {
        return Err(StageError::LineTooLong(
            mv.x.0.abs().max(mv.y.0.abs()),
            feed.0,
        ));
    }
    Ok(line)
}

impl Stage for GrblStage {
    fn device(&self) -> &str {
        self.io.device()
    }

    fn jog(&mut self, mv: MachineMove) -> Result<Ack, StageError> {
        if self.alarm.is_some() {
            if !self.options.unlock_on_alarm {
                return Ok(Ack::unsent(Outcome::Alarm(self.alarm.unwrap_or(0))));
            }
            self.unlock()?;
        }
        let line = jog_line(mv, self.options.feed)?;
        // With its planner full GRBL holds the ok until a block ends: one jog's duration.
        let length = mv.x.0.hypot(mv.y.0);
        let jog_time = Duration::from_secs_f64(length / self.options.feed.0 * 60.0);
        let (written, acked, result) = self.send_line(&line, jog_time)?;
        let outcome = match result {
            Ok(()) => Outcome::Moved,
            Err(n @ (13 | 15)) => {
                tracing::warn!(
                    "port {}: `{}` refused: error:{n} ({})",
                    self.io.device(),
                    line.trim_end(),
                    error_meaning(n)
                );
                Outcome::Rejected(n)
            }
            Err(8 | 9) => {
                if self.alarm.is_none() {
                    self.report_alarm(0);
                    self.alarm = Some(0);
                }
                Outcome::Alarm(self.alarm.unwrap_or(0))
            }
            Err(n) => {
                return Err(StageError::Refused {
                    device: self.io.device().into(),
                    line: line.trim_end().into(),
                    code: n,
                    meaning: error_meaning(n),
                });
            }
        };
        Ok(Ack {
            written_ns: written,
            acknowledged_ns: acked,
            outcome,
        })
    }

    /// No line is ever in flight here (send-response), so 0x85 cannot be overtaken by a
    /// jog line still in GRBL's buffer; then polls `?` until the machine is Idle.
    fn stop(&mut self) -> Result<Ack, StageError> {
        let written = monotonic_ns();
        self.io.write(&[JOG_CANCEL])?;
        let limit = (self.options.ack_timeout * 2).max(Duration::from_secs(3));
        let start = Instant::now();
        loop {
            self.io.write(&[STATUS_QUERY])?;
            let status = self
                .wait_status(Instant::now() + self.options.ack_timeout, false)?
                .ok_or_else(|| self.timeout(self.options.ack_timeout, "a status report to `?`"))?;
            if matches!(status.state, State::Idle | State::Alarm) {
                return Ok(Ack {
                    written_ns: written,
                    acknowledged_ns: monotonic_ns(),
                    outcome: Outcome::Stopped,
                });
            }
            if start.elapsed() > limit {
                return Err(StageError::State {
                    device: self.io.device().into(),
                    detail: format!(
                        "still {:?} {} ms after jog cancel, expected Idle",
                        status.state,
                        limit.as_millis()
                    ),
                });
            }
            std::thread::sleep(STOP_POLL);
        }
    }

    fn poll_status(&mut self) -> Result<(), StageError> {
        self.io.write(&[STATUS_QUERY])?;
        self.wait_status(Instant::now() + self.options.ack_timeout, false)?
            .ok_or_else(|| self.timeout(self.options.ack_timeout, "a status report to `?`"))?;
        Ok(())
    }

    fn has_status(&self) -> bool {
        true
    }

    fn position(&self) -> Option<MachinePosition> {
        self.position
    }

    fn emergency_stop(&mut self) {
        let _ = self.io.write(&[JOG_CANCEL]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_parse() {
        assert_eq!(Reply::parse("ok\r"), Reply::Ok);
        assert_eq!(Reply::parse("error:15"), Reply::Error(15));
        assert_eq!(Reply::parse("ALARM:1"), Reply::Alarm(1));
        let s = Reply::parse("<Jog|MPos:1.000,-2.500,0.000|FS:600,0|WCO:0.000,0.000,0.000>");
        assert_eq!(
            s,
            Reply::Status(Status {
                state: State::Jog,
                position: Some(MachinePosition {
                    x: Millimetres(1.0),
                    y: Millimetres(-2.5)
                }),
            })
        );
        assert!(matches!(
            Reply::parse("<Hold:0|MPos:0,0,0|FS:0,0>"),
            Reply::Status(Status {
                state: State::Hold,
                ..
            })
        ));
        assert!(matches!(
            Reply::parse("Grbl 1.1h ['$' for help]"),
            Reply::Greeting(_)
        ));
        assert!(matches!(
            Reply::parse("[MSG:Caution: Unlocked]"),
            Reply::Info(_)
        ));
        assert!(matches!(Reply::parse("$110=500.000"), Reply::Info(_)));
        assert!(matches!(
            Reply::parse("\u{fffd}~#garbage"),
            Reply::Garbage(_)
        ));
        assert!(matches!(Reply::parse("<Idle|MPos:x,y>"), Reply::Garbage(_)));
        assert!(matches!(Reply::parse("error:x"), Reply::Garbage(_)));
    }

    #[test]
    fn jog_lines_fit_grbl() {
        let mv = MachineMove {
            x: Millimetres(1.4647),
            y: Millimetres(-1.4647),
        };
        let line = jog_line(mv, MmPerMin(2197.05)).unwrap();
        assert_eq!(line, "$J=G91 G21 X1.465 Y-1.465 F2197\n");
        let huge = MachineMove {
            x: Millimetres(1e70),
            y: Millimetres(0.0),
        };
        assert!(jog_line(huge, MmPerMin(1.0)).is_err());
    }
}
