//! The loop of pushq-motor: one WaitSet over `pushq/command` with a deadline (the
//! watchdog), a status interval and, while jogs run, a fast poll for their end; each
//! command becomes a stage move or stop and a `MotorReport` on `pushq/motor`, and each
//! moved one a second report, `Completed`, once the stage is seen at rest after it. The
//! stage is stopped when neither a command nor an end of motion came for the deadline
//! while it may be moving, on a STOP command, on SIGINT/SIGTERM (also one that comes
//! during a driver's own wait), and (best effort) when the stage fails.

use std::cell::Cell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

use pushq_messages::iceoryx2::node::NodeWaitFailure;
use pushq_messages::iceoryx2::prelude::{Node, ipc};
use pushq_messages::{
    CommandReceiver, Domain, DomainError, MessagesError, MotorCommand, MotorOutcome, MotorReport,
    MotorReportSender, Timestamps, monotonic_ns, waitset,
};
use pushq_world::Millimetres;

use crate::{Ack, AxisMap, Escalation, Interrupt, MotionEvent, Outcome, Stage, StageError};

/// Status polling while a jog runs, to see its end: a report costs ~4.5 ms of byte time
/// at 115200 baud, so this keeps the line half free and the end seen within ~15 ms.
pub const REST_POLL: Duration = Duration::from_millis(10);

/// What the loop does with commands.
#[derive(Clone, Copy, Debug)]
pub struct MotorOptions {
    /// Move per axis of one action.
    pub step: Millimetres,
    pub axes: AxisMap,
    /// Stop a stage that may be moving when neither a command nor the end of a jog's
    /// motion came for this long (the publisher stalled or died: iceoryx2 has no
    /// peer-death event, the silence is the signal). A learner that waits out each
    /// motion sends nothing while the stage moves, so the end of motion counts too.
    pub deadline: Duration,
    /// Status polling period (GRBL `?`); `None` = never between commands.
    pub status_interval: Option<Duration>,
}

/// Counts of one run, logged at the end.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Summary {
    pub commands: u64,
    pub moved: u64,
    pub stopped: u64,
    pub dry_run: u64,
    pub rejected: u64,
    pub alarm: u64,
    pub skipped: u64,
    pub watchdog_stops: u64,
    /// Commands skipped because the controller still held its maximum of jogs.
    pub busy: u64,
    /// Stops that needed more than a jog cancel (feed hold, soft reset).
    pub escalated_stops: u64,
    /// Longest path travelled after a stop request, µm, and longest stop time.
    pub max_stop_um: u64,
    pub max_stop_ns: u64,
    /// Commands whose `command_seq` did not follow the previous one (lost commands).
    pub gaps: u64,
    /// Moved commands whose end of motion was seen (`Completed`), and those a stop or
    /// alarm cut short (no `Completed`).
    pub completed: u64,
    pub abandoned: u64,
    /// Longest and total time from a command's `ok` to its `Completed` report.
    pub max_completion_ns: u64,
    pub total_completion_ns: u64,
    /// Longest write -> acknowledgement of a command.
    pub max_serial_ns: u64,
    /// Sum of write -> acknowledgement over the commands that have both stamps.
    pub total_serial_ns: u64,
    pub serial_legs: u64,
}

impl Summary {
    /// Mean write -> acknowledgement, if any command reached the controller.
    pub fn mean_serial(&self) -> Option<Duration> {
        (self.serial_legs > 0)
            .then(|| Duration::from_nanos(self.total_serial_ns / self.serial_legs))
    }
}

/// Failures of the motor loop.
#[derive(Debug, thiserror::Error)]
pub enum MotorError {
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
    #[error(transparent)]
    Stage(#[from] StageError),
}

fn motor_outcome(ack: &Ack) -> (MotorOutcome, u32) {
    match ack.outcome {
        Outcome::Moved => (MotorOutcome::Moved, 0),
        Outcome::Stopped => (
            MotorOutcome::Stopped,
            ack.stop.and_then(|s| s.alarm).unwrap_or(0),
        ),
        Outcome::DryRun => (MotorOutcome::DryRun, 0),
        Outcome::Rejected(n) => (MotorOutcome::Rejected, n),
        Outcome::Alarm(n) => (MotorOutcome::Alarm, n),
        Outcome::Busy(n) => (MotorOutcome::Skipped, n),
    }
}

/// A moved command whose end of motion is owed.
struct Unfinished {
    frame_seq: u64,
    command_seq: u64,
    action: u8,
    stamps: Timestamps,
}

struct Loop<'a> {
    stage: &'a mut dyn Stage,
    options: MotorOptions,
    reports: MotorReportSender,
    summary: Summary,
    /// Moved since the last stop or the last end of all motion: the watchdog stops a
    /// stage that may be moving, once, not every period, and never one seen at rest.
    moving: bool,
    /// The later of the last command's arrival and the last `Completed`
    /// (`monotonic_ns`): the watchdog's silence counts from here.
    last_activity_ns: u64,
    /// SIGINT/SIGTERM seen by the stage's own check (which consumes it): end the loop.
    interrupted: Rc<Cell<bool>>,
    last: Option<(u64, u64)>,
    /// Moved commands, oldest first, not yet seen finished.
    unfinished: VecDeque<Unfinished>,
}

impl Loop<'_> {
    /// `action`: the command's action byte, STOP for the watchdog's own stop.
    fn report(
        &mut self,
        frame_seq: u64,
        command_seq: u64,
        action: u8,
        stamps: Timestamps,
        ack: Option<&Ack>,
    ) -> Result<(), MotorError> {
        let (outcome, code) = ack.map_or((MotorOutcome::Skipped, 0), motor_outcome);
        let mut r = MotorReport::new(frame_seq, command_seq, stamps, outcome);
        r.action = action;
        r.code = code;
        if let Some(stop) = ack.and_then(|a| a.stop) {
            r.stop_escalation = stop.escalation as u8;
            r.stop_distance_mm = stop.distance_mm;
            r.stop_ns = stop.duration.as_nanos() as u64;
        }
        if let Some(p) = self.stage.position() {
            let (x, y) = self.options.axes.to_plane(p);
            r.position_x_mm = x;
            r.position_y_mm = y;
        }
        self.reports.send(r)?;
        Ok(())
    }

    /// Reports `Completed` for the jogs the stage has seen end, and forgets those it
    /// has seen cut short; in the order they were sent.
    fn motion_events(&mut self) -> Result<(), MotorError> {
        for event in self.stage.take_motion_events() {
            match event {
                MotionEvent::AtRest {
                    jogs,
                    at_ns,
                    position,
                } => {
                    for _ in 0..jogs {
                        let Some(u) = self.unfinished.pop_front() else {
                            break;
                        };
                        let mut stamps = u.stamps;
                        let acked = stamps.acknowledged;
                        stamps.acknowledged = at_ns;
                        self.last_activity_ns = self.last_activity_ns.max(at_ns);
                        let mut r = MotorReport::new(
                            u.frame_seq,
                            u.command_seq,
                            stamps,
                            MotorOutcome::Completed,
                        );
                        r.action = u.action;
                        if let Some(p) = position {
                            let (x, y) = self.options.axes.to_plane(p);
                            r.position_x_mm = x;
                            r.position_y_mm = y;
                        }
                        self.reports.send(r)?;
                        let s = &mut self.summary;
                        s.completed += 1;
                        if let Some(ns) = Timestamps::span(acked, at_ns) {
                            s.max_completion_ns = s.max_completion_ns.max(ns);
                            s.total_completion_ns += ns;
                        }
                    }
                }
                MotionEvent::Abandoned { jogs } => {
                    for _ in 0..jogs {
                        if self.unfinished.pop_front().is_some() {
                            self.summary.abandoned += 1;
                        }
                    }
                }
            }
            // Every jog seen ended (at rest, or cut short by a stop or an alarm): the
            // stage is not moving, and a silence from here needs no stop.
            if self.unfinished.is_empty() && self.stage.unfinished_jogs() == 0 {
                self.moving = false;
            }
        }
        Ok(())
    }

    /// The fast poll while jogs run: a status report, which may show them ended.
    fn poll_rest(&mut self) -> Result<(), MotorError> {
        if self.stage.unfinished_jogs() > 0 {
            self.stage.poll_status()?;
        }
        self.motion_events()
    }

    fn count(&mut self, ack: &Ack) {
        let s = &mut self.summary;
        match ack.outcome {
            Outcome::Moved => s.moved += 1,
            Outcome::Stopped => s.stopped += 1,
            Outcome::DryRun => s.dry_run += 1,
            Outcome::Rejected(_) => s.rejected += 1,
            Outcome::Alarm(_) => s.alarm += 1,
            Outcome::Busy(_) => s.busy += 1,
        }
        self.count_stop(ack);
    }

    /// A verified stop's figures into the summary.
    fn count_stop(&mut self, ack: &Ack) {
        let s = &mut self.summary;
        if let Some(stop) = ack.stop {
            s.max_stop_um = s
                .max_stop_um
                .max((stop.distance_mm * 1000.0).round() as u64);
            s.max_stop_ns = s.max_stop_ns.max(stop.duration.as_nanos() as u64);
            if stop.escalation != Escalation::JogCancel {
                s.escalated_stops += 1;
            }
        }
    }

    fn command(&mut self, c: &MotorCommand, received: u64) -> Result<(), MotorError> {
        self.summary.commands += 1;
        self.last_activity_ns = self.last_activity_ns.max(received);
        if let Some((_, prev)) = self.last
            && c.command_seq != prev.wrapping_add(1)
        {
            self.summary.gaps += 1;
        }
        self.last = Some((c.frame_seq, c.command_seq));
        let mut stamps = c.stamps;
        stamps.motor_received = received;
        let ack: Ack = match c.action() {
            Err(e) => {
                tracing::warn!("command {}: {e}; skipped", c.command_seq);
                self.summary.skipped += 1;
                return self.report(c.frame_seq, c.command_seq, c.action, stamps, None);
            }
            Ok(None) => {
                let ack = self.stage.stop()?;
                self.motion_events()?;
                self.moving = false;
                self.log_stop(&ack);
                ack
            }
            Ok(Some(action)) => {
                let mv = self.options.axes.action_move(action, self.options.step);
                let ack = self.stage.jog(mv)?;
                // Ends the stage saw while sending (a room check) belong to earlier jogs.
                self.motion_events()?;
                if ack.outcome == Outcome::Moved {
                    self.moving = true;
                }
                tracing::debug!(
                    "command {} {action}: {:?} in {} us",
                    c.command_seq,
                    ack.outcome,
                    Timestamps::span(ack.written_ns, ack.acknowledged_ns).unwrap_or(0) / 1000
                );
                ack
            }
        };
        stamps.serial_written = ack.written_ns;
        stamps.acknowledged = ack.acknowledged_ns;
        if let Some(ns) = Timestamps::span(ack.written_ns, ack.acknowledged_ns) {
            self.summary.max_serial_ns = self.summary.max_serial_ns.max(ns);
            self.summary.total_serial_ns += ns;
            self.summary.serial_legs += 1;
        }
        self.count(&ack);
        self.report(c.frame_seq, c.command_seq, c.action, stamps, Some(&ack))?;
        if ack.outcome == Outcome::Moved && self.stage.unfinished_jogs() > 0 {
            self.unfinished.push_back(Unfinished {
                frame_seq: c.frame_seq,
                command_seq: c.command_seq,
                action: c.action,
                stamps,
            });
        }
        Ok(())
    }

    fn log_stop(&self, ack: &Ack) {
        if let Some(s) = ack.stop {
            tracing::info!(
                "stage at rest {:.3} mm and {:.0} ms after the stop request ({})",
                s.distance_mm,
                s.duration.as_secs_f64() * 1000.0,
                s.escalation.describe()
            );
        }
    }

    /// Whether the stage may be moving and neither a command nor an end of motion came
    /// for the deadline.
    fn silent(&self) -> bool {
        let quiet = monotonic_ns().saturating_sub(self.last_activity_ns);
        self.moving && u128::from(quiet) >= self.options.deadline.as_nanos()
    }

    /// Stops a stage that may be moving after a silence ([`Self::silent`]); reported as
    /// `Stopped` under the last command's sequence numbers with only the serial stamps set.
    fn watchdog(&mut self) -> Result<(), MotorError> {
        if !self.silent() {
            return Ok(());
        }
        tracing::warn!(
            "no command for {} ms, nor an end of motion (publisher stalled or gone): stopping \
             the stage",
            self.options.deadline.as_millis()
        );
        let ack = self.stage.stop()?;
        self.motion_events()?;
        self.moving = false;
        self.log_stop(&ack);
        self.summary.watchdog_stops += 1;
        let (frame_seq, command_seq) = self.last.unwrap_or((0, 0));
        let stamps = Timestamps {
            serial_written: ack.written_ns,
            acknowledged: ack.acknowledged_ns,
            ..Timestamps::NONE
        };
        self.count(&ack);
        self.report(
            frame_seq,
            command_seq,
            MotorCommand::STOP,
            stamps,
            Some(&ack),
        )
    }
}

/// The stage's own check for SIGINT/SIGTERM: asking iceoryx2 consumes the request, so
/// once seen it is kept in `flag`, which ends the motor's loop too.
fn termination_check(node: &Rc<Node<ipc::Service>>, flag: &Rc<Cell<bool>>) -> Interrupt {
    let (node, flag) = (node.clone(), flag.clone());
    Box::new(move || {
        if !flag.get()
            && matches!(
                node.wait(Duration::ZERO),
                Err(NodeWaitFailure::TerminationRequest)
            )
        {
            flag.set(true);
        }
        flag.get()
    })
}

/// The motor's iceoryx2 node. Made before the stage is opened: from then on SIGINT and
/// SIGTERM are caught, so one during the controller's handshake ends the run as soon as
/// it starts (the stage stopped first) instead of killing the process without a word.
pub fn node(domain: &Domain) -> Result<Node<ipc::Service>, MotorError> {
    Ok(domain.node("pushq-motor")?)
}

/// Runs until SIGINT/SIGTERM (stopping the stage before returning) or a failure (after
/// a best-effort stop). `node` is [`node`]'s.
pub fn run(
    domain: &Domain,
    node: Node<ipc::Service>,
    stage: &mut dyn Stage,
    options: MotorOptions,
) -> Result<Summary, MotorError> {
    let node = Rc::new(node);
    let interrupted = Rc::new(Cell::new(false));
    stage.set_interrupt(termination_check(&node, &interrupted));
    let commands = CommandReceiver::new(&node)?;
    let reports = MotorReportSender::new(&node)?;
    let ws = waitset()?;
    let command_guard = commands.attach_deadline(&ws, options.deadline)?;
    let status_guard = match options.status_interval {
        Some(period) if stage.has_status() => Some(
            ws.attach_interval(period)
                .map_err(|e| MessagesError::WaitSet(format!("attach status interval: {e:?}")))?,
        ),
        _ => None,
    };
    let rest_guard = if stage.has_status() {
        Some(
            ws.attach_interval(REST_POLL)
                .map_err(|e| MessagesError::WaitSet(format!("attach rest poll: {e:?}")))?,
        )
    } else {
        None
    };
    tracing::info!(
        "pushq-motor: stage {} in domain {}, step {} per axis, watchdog {} ms",
        stage.device(),
        domain.name(),
        options.step,
        options.deadline.as_millis()
    );
    let mut lp = Loop {
        stage,
        options,
        reports,
        summary: Summary::default(),
        moving: false,
        last_activity_ns: monotonic_ns(),
        interrupted,
        last: None,
        unfinished: VecDeque::new(),
    };
    let mut batch: Vec<(MotorCommand, u64)> = Vec::with_capacity(16);
    let result = pushq_messages::run(&ws, |id| -> Result<bool, MotorError> {
        let from_commands = id.has_event_from(&command_guard);
        let silence = id.has_missed_deadline(&command_guard);
        if from_commands || silence {
            // Also on a missed deadline: a long stage wait (a full GRBL planner) can
            // make the deadline pass while commands are queued; those are no silence.
            batch.clear();
            commands.drain(|c| batch.push((*c, monotonic_ns())))?;
            for (c, received) in &batch {
                // A stop on SIGINT ends the run: no later command moves the stage.
                if lp.interrupted.get() {
                    break;
                }
                lp.command(c, *received)?;
            }
        } else if let Some(g) = &rest_guard
            && id.has_event_from(g)
            && !lp.unfinished.is_empty()
        {
            lp.poll_rest()?;
        } else if let Some(g) = &status_guard
            && id.has_event_from(g)
        {
            lp.stage.poll_status()?;
            lp.motion_events()?;
        }
        // On every wake-up, the 10 ms rest poll's too: the silence may have begun at an
        // end of motion, after the command deadline was last due.
        lp.watchdog()?;
        Ok(!lp.interrupted.get())
    });
    let result = match result {
        Err(MotorError::Messages(e)) => Err(e),
        Err(e) => {
            lp.stage.emergency_stop();
            return Err(e);
        }
        Ok(_) => Ok(()),
    };
    // Stop before the port closes, whatever the reason the loop ended; the summary
    // counts this stop too.
    let stop = lp.stage.stop();
    if let Ok(ack) = &stop {
        lp.log_stop(ack);
        lp.count_stop(ack);
    }
    let _ = lp.motion_events();
    // The check holds the node: let it go with the run.
    lp.stage.set_interrupt(Box::new(|| false));
    if lp.interrupted.get() {
        tracing::info!("pushq-motor: SIGINT/SIGTERM during a wait of the stage's own");
    }
    result?;
    stop?;
    let s = lp.summary;
    tracing::info!(
        "pushq-motor: stage stopped; {} commands: moved {} (completed {}, cut short {}; ok to \
         rest mean {:?}, max {:?}), stopped {}, dry run {}, rejected {}, alarm {}, skipped {} \
         (busy stage {}); {} watchdog stops, {} escalated, longest stop {:.3} mm / {:.0} ms; {} \
         sequence gaps; serial leg mean {:?}, max {:?}",
        s.commands,
        s.moved,
        s.completed,
        s.abandoned,
        Duration::from_nanos(s.total_completion_ns / s.completed.max(1)),
        Duration::from_nanos(s.max_completion_ns),
        s.stopped,
        s.dry_run,
        s.rejected,
        s.alarm,
        s.skipped + s.busy,
        s.busy,
        s.watchdog_stops,
        s.escalated_stops,
        s.max_stop_um as f64 / 1000.0,
        s.max_stop_ns as f64 / 1e6,
        s.gaps,
        s.mean_serial().unwrap_or_default(),
        Duration::from_nanos(s.max_serial_ns)
    );
    Ok(lp.summary)
}
