//! The verified stop, fitted to GRBL 1.1h's motion: jog cancel 0x85, then `?` every
//! 10 ms until two consecutive reports are Idle at the same position. GRBL keeps running
//! the step segments it has prepared (up to 5 × 10 ms: SEGMENT_BUFFER_SIZE 6,
//! ACCELERATION_TICKS_PER_SECOND 100) before it decelerates, so a stop may take that
//! latency at the current feed plus v/a, and run v·50 ms + v²/2a. Escalation only when
//! the stage overruns that *and* is not slowing (the reported feed and the distance per
//! poll both not falling): in `Run` (0x85 ignored there) or still going, a feed hold
//! `!`; at rest in `Hold:0` a soft reset flushes the planner without an alarm; still
//! going after the hold, a soft reset while moving (`ALARM:3`). If even that fails the
//! stop is an error: pushq never reports a stop it has not seen.

use std::time::{Duration, Instant};

use super::alarm::ALARM_QUIET;
use super::reply::{Reply, State, Status, alarm_meaning};
use super::{FEED_HOLD, GrblStage, JOG_CANCEL, SOFT_RESET, STATUS_QUERY};
use crate::{Ack, Escalation, MachinePosition, Outcome, StageError, StopReport};

/// Status polling while a stop is verified.
const STOP_POLL: Duration = Duration::from_millis(10);
/// GRBL's prepared step segments: 5 of 10 ms (stepper.c, config.h).
pub const SEGMENT_LATENCY: Duration = Duration::from_millis(50);
/// Slack for a stop phase, on top of the segment latency and v/a: two polls and their
/// status reports' byte time.
const STOP_SLACK: Duration = Duration::from_millis(40);
/// Slack on a stop's reach, mm (GRBL rounds positions to steps).
const REACH_SLACK: f64 = 0.05;

impl GrblStage {
    /// The fastest the stage can be going: the feed sent, mm/s.
    fn top_speed(&self) -> f64 {
        self.feed.0 / 60.0
    }

    /// The longest a stop phase can take at the feed: the prepared segments, v/a, slack.
    pub(super) fn stop_budget(&self) -> Duration {
        let v = self.top_speed();
        SEGMENT_LATENCY + Duration::from_secs_f64(v / self.accel) + STOP_SLACK
    }

    /// How far a stop can carry the machine at the feed: the prepared segments at full
    /// speed, then v²/2a.
    pub(super) fn stop_reach(&self) -> f64 {
        let v = self.top_speed();
        v * SEGMENT_LATENCY.as_secs_f64() + v * v / (2.0 * self.accel) + REACH_SLACK
    }

    fn distance(a: Option<MachinePosition>, b: Option<MachinePosition>) -> f64 {
        match (a, b) {
            (Some(a), Some(b)) => (a.x.0 - b.x.0).hypot(a.y.0 - b.y.0),
            _ => 0.0,
        }
    }

    /// Waits for the greeting after a soft reset (through `ALARM:3` and its delay).
    fn wait_greeting(&mut self) -> Result<(), StageError> {
        let limit = ALARM_QUIET + self.options.ack_timeout;
        let deadline = Instant::now() + limit;
        while let Some(line) = self.io.read_line(deadline)? {
            if let Some(Reply::Greeting(g)) = self.absorb(Reply::parse(&line)) {
                tracing::debug!("port {}: {g}", self.device());
                // A reset is not critical: a limit alarm raised before it is cleared too.
                self.needs_reset = false;
                self.reset_allowed = false;
                return Ok(());
            }
        }
        Err(self.timeout(limit, "the GRBL greeting after a soft reset (0x18)"))
    }

    /// The verified stop (module docs).
    pub(super) fn verified_stop(&mut self) -> Result<Ack, StageError> {
        // Whatever is queued is cut short: no end of motion is reported for it.
        self.queue.abandon();
        if self.needs_reset {
            // A limit alarm has already killed the motion.
            self.reset_after_critical_alarm()?;
        }
        let written = pushq_messages::monotonic_ns();
        self.io.write(&[JOG_CANCEL, STATUS_QUERY])?;
        let mut escalation = Escalation::JogCancel;
        let first = self.wait_any_status()?;
        let origin = first.position.or(self.position);
        if first.state == State::Run {
            // GRBL ignores the jog cancel in Run: hold at once, not a poll later.
            self.escalate(&mut escalation, Escalation::FeedHold, &first);
        }
        let mut prev = first;
        let mut prev_step = f64::INFINITY;
        let mut phase = Instant::now();
        let mut phase_origin = origin;
        let overall = Instant::now();
        let give_up = self.stop_budget() * 3 + ALARM_QUIET * 2 + self.options.ack_timeout * 2;
        loop {
            std::thread::sleep(STOP_POLL);
            self.io.write(&[STATUS_QUERY])?;
            let s = self.wait_any_status()?;
            let still = s.position.is_some() && s.position == prev.position;
            let at_rest =
                still && s.state == prev.state && matches!(s.state, State::Idle | State::Alarm);
            if at_rest {
                return Ok(self.stopped(written, origin, escalation, &s));
            }
            let step = Self::distance(prev.position, s.position);
            // Slowing: GRBL's prepared feed falls, or each poll covers less ground.
            let slowing = matches!((s.feed, prev.feed), (Some(f), Some(p)) if f < p - 0.5)
                || step < prev_step * 0.95;
            let moved = Self::distance(phase_origin, s.position);
            // A stage seen still (or Idle after a reset at rest) needs nothing more.
            let overdue = !still
                && s.state != State::Idle
                && (phase.elapsed() > self.stop_budget() || moved > self.stop_reach());
            match (escalation, &s.state) {
                (_, State::Hold) if s.hold_complete && still => {
                    // At rest in a hold: the planner still holds the rest of the jogs. A
                    // reset at rest flushes them without an alarm.
                    self.io.write(&[SOFT_RESET])?;
                    self.wait_greeting()?;
                }
                (Escalation::JogCancel, State::Run) => {
                    self.escalate(&mut escalation, Escalation::FeedHold, &s);
                    phase = Instant::now();
                    phase_origin = s.position;
                }
                (Escalation::JogCancel, _) if overdue && !slowing => {
                    self.escalate(&mut escalation, Escalation::FeedHold, &s);
                    phase = Instant::now();
                    phase_origin = s.position;
                }
                (Escalation::FeedHold, _) if overdue && !slowing && !s.hold_complete => {
                    self.escalate(&mut escalation, Escalation::SoftReset, &s);
                    self.wait_greeting()?;
                    phase = Instant::now();
                    phase_origin = s.position;
                }
                _ => {}
            }
            if overall.elapsed() > give_up {
                return Err(StageError::State {
                    device: self.device().into(),
                    detail: format!(
                        "stage still {:?} at {:?} {} ms after jog cancel, feed hold and soft \
                         reset; expected it at rest: cut the power",
                        s.state,
                        s.position.map(|p| (p.x.0, p.y.0)),
                        overall.elapsed().as_millis()
                    ),
                });
            }
            prev_step = step;
            prev = s;
        }
    }

    fn escalate(&mut self, level: &mut Escalation, to: Escalation, s: &Status) {
        let byte = match to {
            Escalation::FeedHold => FEED_HOLD,
            _ => SOFT_RESET,
        };
        tracing::warn!(
            "port {}: still {:?} at {:?} (feed {:?}) after {}: sending {}",
            self.device(),
            s.state,
            s.position.map(|p| (p.x.0, p.y.0)),
            s.feed,
            level.describe(),
            to.describe()
        );
        let _ = self.io.write(&[byte]);
        *level = to;
    }

    /// A status report, reading past a greeting (a reset during the stop) and alarms.
    fn wait_any_status(&mut self) -> Result<Status, StageError> {
        let deadline = Instant::now() + self.options.ack_timeout + ALARM_QUIET;
        loop {
            let Some(line) = self.io.read_line(deadline)? else {
                return Err(self.timeout(self.options.ack_timeout, "a status report to `?`"));
            };
            match self.absorb(Reply::parse(&line)) {
                Some(Reply::Status(s)) => return Ok(s),
                Some(Reply::Greeting(_)) => {
                    self.needs_reset = false;
                    self.reset_allowed = false;
                    self.io.write(&[STATUS_QUERY])?;
                }
                Some(Reply::Garbage(g)) if g.starts_with('<') => {
                    tracing::warn!(
                        "port {}: garbled status report {g:?}; asking again",
                        self.device()
                    );
                    self.io.write(&[STATUS_QUERY])?;
                }
                // A jog's late ok or error, feedback: not what a stop waits for.
                _ => {}
            }
            if self.needs_reset {
                self.reset_after_critical_alarm()?;
                self.io.write(&[STATUS_QUERY])?;
            }
        }
    }

    fn stopped(
        &mut self,
        written: u64,
        origin: Option<MachinePosition>,
        escalation: Escalation,
        s: &Status,
    ) -> Ack {
        let acknowledged = pushq_messages::monotonic_ns();
        self.queue.abandon();
        self.planned_end = s.position;
        let distance = Self::distance(origin, s.position);
        let report = StopReport {
            distance_mm: distance,
            duration: Duration::from_nanos(acknowledged.saturating_sub(written)),
            escalation,
            alarm: if s.state == State::Alarm {
                Some(self.alarm.unwrap_or(0))
            } else {
                None
            },
        };
        if escalation != Escalation::JogCancel || report.alarm.is_some() {
            tracing::warn!(
                "port {}: stage stopped by {} after {:.3} mm and {} ms; controller {}",
                self.device(),
                escalation.describe(),
                distance,
                report.duration.as_millis(),
                match report.alarm {
                    Some(code) => format!(
                        "in ALARM:{code} ({}): needs $X (--unlock-on-alarm) or homing",
                        alarm_meaning(code)
                    ),
                    None => "Idle".to_string(),
                }
            );
        }
        Ack {
            written_ns: written,
            acknowledged_ns: acknowledged,
            outcome: Outcome::Stopped,
            stop: Some(report),
        }
    }

    /// After a failure: the verified stop if the controller still answers, else jog
    /// cancel, feed hold and, a moment later, a soft reset.
    pub(super) fn emergency(&mut self) {
        match self.verified_stop() {
            Ok(ack) => {
                if let Some(r) = ack.stop {
                    tracing::warn!(
                        "port {}: emergency stop verified: {:.3} mm after the request, {} ms, by {}",
                        self.io.device(),
                        r.distance_mm,
                        r.duration.as_millis(),
                        r.escalation.describe()
                    );
                }
            }
            Err(e) => {
                tracing::error!(
                    "port {}: emergency stop not verified ({e}); sending jog cancel, feed hold \
                     and soft reset",
                    self.io.device()
                );
                let _ = self.io.write(&[JOG_CANCEL, FEED_HOLD]);
                // Time to decelerate before the reset, bounded: the settings may be unknown.
                std::thread::sleep(self.stop_budget().min(Duration::from_secs(1)));
                let _ = self.io.write(&[SOFT_RESET]);
            }
        }
    }
}
