//! GRBL's lines as pushq reads and writes them: `$` commands and their `ok`, a line's
//! answer, status reports (a garbled one asked for again), the lines that can arrive at
//! any time (alarms, feedback), and the version and dialect check at connect.

use std::time::{Duration, Instant};

use super::reply::{Reply, State, Status, error_meaning};
use super::{FEED_HOLD, GrblStage, MAX_LINE, STATUS_QUERY, alarm};
use crate::{Protocol, StageError};

/// GRBL's feedback after a critical alarm (hard or soft limit): only a reset helps.
pub(super) const CRITICAL_EVENT: &str = "[MSG:Reset to continue]";
/// GRBL's feedback when a reset or power-up finds a limit switch pressed (hard limits on).
const CHECK_LIMITS: &str = "[MSG:Check Limits]";
/// Status reports asked for again after a garbled one (a noisy line, a loaded host).
const STATUS_TRIES: usize = 3;

impl GrblStage {
    /// Sends a `$` command and returns the lines before its `ok`.
    pub(super) fn command(&mut self, cmd: &str) -> Result<Vec<String>, StageError> {
        let written = format!("{cmd}\n");
        self.io.write(written.as_bytes())?;
        let deadline = Instant::now() + self.options.ack_timeout;
        let mut lines = Vec::new();
        loop {
            let Some(text) = self.io.read_line(deadline)? else {
                return Err(self.timeout(self.options.ack_timeout, &format!("ok to `{cmd}`")));
            };
            match self.absorb(Reply::parse(&text)) {
                None | Some(Reply::Status(_)) => {
                    if text.starts_with('$') || text.starts_with('[') {
                        lines.push(text.trim().to_string());
                    }
                }
                Some(Reply::Ok) => return Ok(lines),
                Some(Reply::Error(n)) => {
                    return Err(StageError::Refused {
                        device: self.device().into(),
                        line: cmd.into(),
                        code: n,
                        meaning: error_meaning(n),
                    });
                }
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => return Err(self.garbage(text, &format!("ok to `{cmd}`"))),
            }
        }
    }

    pub(super) fn timeout(&self, timeout: Duration, expected: &str) -> StageError {
        StageError::Timeout {
            device: self.device().into(),
            timeout,
            expected: expected.into(),
            protocol: Protocol::Grbl,
        }
    }

    pub(super) fn garbage(&self, got: String, expected: &str) -> StageError {
        StageError::Unexpected {
            device: self.device().into(),
            got,
            expected: format!("{expected} (wrong --baud, or not a GRBL 1.1 controller?)"),
        }
    }

    /// Not GRBL 1.1: a feed hold (`!`, which every GRBL knows) before the refusal.
    pub(super) fn refuse_dialect(&mut self, found: &str) -> StageError {
        let _ = self.io.write(&[FEED_HOLD]);
        StageError::Dialect {
            device: self.device().into(),
            found: found.into(),
        }
    }

    /// `$I` (Idle or Alarm only) must name GRBL 1.1 (`[VER:1.1h.20190830:]`), also when
    /// the board did not reset on open and no greeting came; returns its lines.
    pub(super) fn check_version(&mut self) -> Result<Vec<String>, StageError> {
        let lines = match self.command("$I") {
            Ok(lines) => lines,
            Err(StageError::Unexpected { got, .. }) => return Err(self.refuse_dialect(&got)),
            Err(e) => return Err(e),
        };
        match lines.iter().find(|l| l.starts_with("[VER:")) {
            Some(v) if v.starts_with("[VER:1.1") => Ok(lines),
            Some(v) => Err(self.refuse_dialect(&format!("$I says {v}"))),
            None => {
                let found = format!("$I says {}", lines.join(" "));
                Err(self.refuse_dialect(found.trim_end()))
            }
        }
    }

    /// Handles a line that can arrive at any time; returns it back if it is not one.
    pub(super) fn absorb(&mut self, reply: Reply) -> Option<Reply> {
        match reply {
            Reply::Alarm(code) => {
                if self.alarm != Some(code) {
                    self.report_alarm(code);
                }
                self.alarm = Some(code);
                self.alarm_at = Some(Instant::now());
                if alarm::is_critical(code) {
                    self.needs_reset = true;
                    self.reset_allowed = false;
                }
                // Whatever was planned is gone.
                self.queue.abandon();
                self.planned_end = None;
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
                if s.state == State::Idle {
                    self.planned_end = s.position;
                }
                self.queue.status(&s, self.planner_blocks);
                Some(Reply::Status(s))
            }
            Reply::Info(text) => {
                if text == CRITICAL_EVENT {
                    self.needs_reset = true;
                    self.reset_allowed = true;
                }
                if text == CHECK_LIMITS {
                    // Locked without an ALARM:N line.
                    self.alarm.get_or_insert(0);
                    let then = if self.options.unlock_on_alarm {
                        "pushq resets and unlocks again"
                    } else {
                        "clear it by hand ($X), or move off with $21=0 or home with $H"
                    };
                    tracing::warn!(
                        "port {}: {CHECK_LIMITS}: a limit switch is still pressed after the reset; \
                         GRBL stays locked, and moving off the switch raises ALARM:1 once more \
                         (stock GRBL alarms on any limit pin change): {then}",
                        self.device()
                    );
                }
                tracing::debug!("port {}: {text}", self.device());
                None
            }
            other => Some(other),
        }
    }

    /// Waits for a status report until `deadline`. During the handshake stale answers and
    /// the greeting are expected, and a greeting or report of another GRBL is refused;
    /// later a greeting means the controller reset. Returns `None` early when a critical
    /// alarm makes an answer impossible, and for a garbled report (asked again).
    pub(super) fn wait_status(
        &mut self,
        deadline: Instant,
        handshake: bool,
    ) -> Result<Option<Status>, StageError> {
        const EXPECTED: &str = "a GRBL status report such as <Idle|MPos:0.000,0.000,0.000|FS:0,0>";
        let mut deadline = deadline;
        loop {
            if self.needs_reset {
                return Ok(None);
            }
            let Some(line) = self.io.read_line(deadline)? else {
                return Ok(None);
            };
            let reply = Reply::parse(&line);
            if let Reply::Alarm(_) = reply {
                // The firmware is mute after an alarm, then answers the `?`.
                deadline = deadline.max(Instant::now() + alarm::ALARM_QUIET);
            }
            match self.absorb(reply) {
                None => {}
                Some(Reply::Status(s)) => return Ok(Some(s)),
                Some(Reply::Dialect(d)) => return Err(self.refuse_dialect(&d)),
                Some(Reply::Greeting(g)) if handshake => {
                    if !g.starts_with("Grbl 1.1") {
                        return Err(self.refuse_dialect(&g));
                    }
                    tracing::info!("port {}: {g}", self.device());
                }
                // Send-response leaves no line in flight here: an answer is a late one (to a
                // line an alarm interrupted, or from before the handshake).
                Some(Reply::Ok | Reply::Error(_)) => {
                    tracing::debug!("port {}: stale answer {line:?}", self.device());
                }
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(Reply::Garbage(g)) if !handshake && g.starts_with('<') => {
                    tracing::warn!(
                        "port {}: garbled status report {g:?}; asking again",
                        self.device()
                    );
                    return Ok(None);
                }
                Some(_) => return Err(self.garbage(line, EXPECTED)),
            }
        }
    }

    /// One status report: after a critical alarm the reset comes first (GRBL answers no
    /// `?` before it); a garbled one is asked for again.
    pub(super) fn query_status(&mut self) -> Result<Status, StageError> {
        for _ in 0..STATUS_TRIES {
            if self.needs_reset {
                self.reset_after_critical_alarm()?;
            }
            self.io.write(&[STATUS_QUERY])?;
            if let Some(s) = self.wait_status(Instant::now() + self.options.ack_timeout, false)? {
                return Ok(s);
            }
        }
        Err(self.timeout(self.options.ack_timeout, "a status report to `?`"))
    }

    pub(super) fn refresh(&mut self) -> Result<Status, StageError> {
        self.query_status()
    }

    pub(super) fn reset_error(&self, greeting: String) -> StageError {
        StageError::State {
            device: self.device().into(),
            detail: format!(
                "controller restarted ({greeting:?}) during a run; its queue and state are lost"
            ),
        }
    }

    /// Sends one line and waits for its `ok` / `error:N` up to the ack timeout plus
    /// `extra`. An alarm meanwhile swallows the line: `Err(8)` without an answer.
    pub(super) fn send_line(
        &mut self,
        line: &str,
        extra: Duration,
    ) -> Result<(u64, u64, Result<(), u32>), StageError> {
        debug_assert!(line.ends_with('\n') && line.len() <= MAX_LINE);
        let written = pushq_messages::monotonic_ns();
        self.io.write(line.as_bytes())?;
        let timeout = self.options.ack_timeout + extra;
        let mut deadline = Instant::now() + timeout;
        let mut alarm_seen = false;
        loop {
            if self.needs_reset {
                return Ok((written, 0, Err(8)));
            }
            let Some(text) = self.io.read_line(deadline)? else {
                if alarm_seen {
                    return Ok((written, 0, Err(8)));
                }
                return Err(
                    self.timeout(timeout, &format!("ok or error:N to `{}`", line.trim_end()))
                );
            };
            let reply = Reply::parse(&text);
            if let Reply::Alarm(_) = reply {
                alarm_seen = true;
                deadline = deadline.min(Instant::now() + alarm::ALARM_QUIET);
            }
            match self.absorb(reply) {
                None | Some(Reply::Status(_)) => {}
                Some(Reply::Ok) => {
                    return Ok((written, pushq_messages::monotonic_ns(), Ok(())));
                }
                Some(Reply::Error(n)) => {
                    return Ok((written, pushq_messages::monotonic_ns(), Err(n)));
                }
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => {
                    return Err(
                        self.garbage(text, &format!("ok or error:N to `{}`", line.trim_end()))
                    );
                }
            }
        }
    }
}
