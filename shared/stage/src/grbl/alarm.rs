//! Alarms as GRBL 1.1h raises and clears them: one log line with the alarm's meaning;
//! for the critical ones (hard and soft limit) the soft reset only after the firmware's
//! own `[MSG:Reset to continue]` (a reset before it is forgotten), the greeting, then
//! `$X` before any jog (with `--unlock-on-alarm`); and the wait for Idle after `error:8`.

use std::time::{Duration, Instant};

use super::reply::{Reply, State, alarm_meaning, error_meaning};
use super::{GrblStage, SOFT_RESET};
use crate::{Outcome, StageError};

/// GRBL is mute after `ALARM:N` for its `delay_ms(500)`, which ran 524-552 ms on the
/// firmware; this is that and a margin.
pub(super) const ALARM_QUIET: Duration = Duration::from_millis(700);
/// Longest wait for `[MSG:Reset to continue]` after a critical alarm before resetting
/// anyway (a firmware that does not print it).
const CRITICAL_MESSAGE_WAIT: Duration = Duration::from_millis(1000);
/// Status polling while waiting for Idle after `error:8`.
const IDLE_POLL: Duration = Duration::from_millis(20);

/// Hard and soft limit alarms lock GRBL until a soft reset.
pub(super) fn is_critical(code: u32) -> bool {
    matches!(code, 1 | 2)
}

impl GrblStage {
    /// Whether the controller is locked by an alarm.
    pub fn alarm(&self) -> Option<u32> {
        self.alarm
    }

    pub(super) fn report_alarm(&self, code: u32) {
        let hint = if self.options.unlock_on_alarm {
            "unlocking with $X"
        } else {
            "motors locked, commands are not sent until it is cleared ($X, or run with --unlock-on-alarm)"
        };
        let reset = if is_critical(code) {
            "soft reset (0x18) after GRBL's [MSG:Reset to continue], as it requires; then "
        } else {
            ""
        };
        if code == 0 {
            tracing::error!("port {}: controller is in alarm; {hint}", self.device());
        } else {
            tracing::error!(
                "port {}: ALARM:{code} ({}); {reset}{hint}",
                self.device(),
                alarm_meaning(code)
            );
        }
    }

    /// After `ALARM:1`/`ALARM:2`: waits for `[MSG:Reset to continue]` (at most
    /// [`CRITICAL_MESSAGE_WAIT`] after the alarm), sends 0x18 and waits for the greeting.
    pub(super) fn reset_after_critical_alarm(&mut self) -> Result<(), StageError> {
        let since = self.alarm_at.unwrap_or_else(Instant::now);
        let deadline = since + CRITICAL_MESSAGE_WAIT;
        while !self.reset_allowed {
            let Some(line) = self.io.read_line(deadline)? else {
                tracing::warn!(
                    "port {}: no [MSG:Reset to continue] within {} ms of the alarm; resetting \
                     anyway",
                    self.device(),
                    CRITICAL_MESSAGE_WAIT.as_millis()
                );
                break;
            };
            self.absorb(Reply::parse(&line));
        }
        let waited = since.elapsed();
        for attempt in 0..2 {
            self.io.write(&[SOFT_RESET])?;
            let deadline = Instant::now() + ALARM_QUIET + self.options.ack_timeout;
            while let Some(line) = self.io.read_line(deadline)? {
                if let Some(Reply::Greeting(g)) = self.absorb(Reply::parse(&line)) {
                    self.needs_reset = false;
                    self.reset_allowed = false;
                    tracing::warn!(
                        "port {}: soft reset {} ms after ALARM:{} ({g}); controller locked until $X",
                        self.device(),
                        waited.as_millis(),
                        self.alarm.unwrap_or(0)
                    );
                    return Ok(());
                }
            }
            tracing::warn!(
                "port {}: no greeting after soft reset {}; resending 0x18",
                self.device(),
                attempt + 1
            );
        }
        Err(self.timeout(
            ALARM_QUIET + self.options.ack_timeout,
            "the GRBL greeting after a soft reset (0x18) following a limit alarm",
        ))
    }

    /// `$X` clears the alarm lock (after the reset a limit alarm needs); the controller
    /// must then report Idle before anything else is sent.
    pub(super) fn unlock(&mut self) -> Result<(), StageError> {
        if self.needs_reset {
            self.reset_after_critical_alarm()?;
        }
        // A late answer to a line the alarm interrupted must not pass for $X's.
        for line in self.io.drain(Duration::from_millis(20))? {
            self.absorb(Reply::parse(&line));
        }
        let code = self.alarm.unwrap_or(0);
        match self.send_line("$X\n", Duration::ZERO)?.2 {
            Ok(()) => {
                tracing::warn!(
                    "port {}: unlocked with $X after {}",
                    self.device(),
                    if code == 0 {
                        "an alarm".to_string()
                    } else {
                        format!("ALARM:{code}")
                    }
                );
                self.alarm = None;
                let s = self.refresh()?;
                if s.state == State::Alarm {
                    // Still locked ([MSG:Check Limits]): the next command tries again.
                    self.alarm.get_or_insert(0);
                }
                Ok(())
            }
            Err(n) => Err(StageError::Refused {
                device: self.device().into(),
                line: "$X".into(),
                code: n,
                meaning: error_meaning(n),
            }),
        }
    }

    /// After `error:8` to a jog: the controller is not Idle (a jog running in Run, a
    /// hold). Waits until it is, or locked; the jog is not retried (it is stale). SIGINT or
    /// SIGTERM ends the wait at the next poll: the caller's stop then halts the stage.
    pub(super) fn wait_idle(&mut self, line: &str) -> Result<Outcome, StageError> {
        let limit = self.options.ack_timeout + self.stop_budget() * 4;
        let start = Instant::now();
        let mut last = None;
        while start.elapsed() < limit {
            if self.interrupted() {
                tracing::warn!(
                    "port {}: `{line}` refused with error:8; SIGINT/SIGTERM after {} ms of the \
                     wait for Idle: jog dropped, stopping the stage",
                    self.device(),
                    start.elapsed().as_millis()
                );
                return Ok(Outcome::Rejected(8));
            }
            let s = self.refresh()?;
            match s.state {
                State::Idle => {
                    tracing::warn!(
                        "port {}: `{line}` refused with error:8 (not Idle{}); waited {} ms for \
                         Idle, jog dropped",
                        self.device(),
                        last.map_or(String::new(), |l: State| format!(": controller in {l:?}")),
                        start.elapsed().as_millis()
                    );
                    return Ok(Outcome::Rejected(8));
                }
                State::Alarm => return Ok(Outcome::Alarm(self.alarm.unwrap_or(0))),
                other => last = Some(other),
            }
            std::thread::sleep(IDLE_POLL);
        }
        tracing::warn!(
            "port {}: `{line}` refused with error:8; controller still {last:?} after {} ms",
            self.device(),
            limit.as_millis()
        );
        Ok(Outcome::Rejected(8))
    }
}
