//! The sim's event loop: publish a frame and its truth, sleep on a WaitSet until the
//! commands (lock-step) or the next frame time (real time) come, move the stage and
//! report each command on `pushq/motor` as the motor would (`Moved` when accepted,
//! `Completed` when its motion ended). Returns on `--frames`, SIGINT or SIGTERM with
//! every port dropped.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use pushq_messages::iceoryx2::prelude::{WaitSet, ipc};
use pushq_messages::{
    CommandReceiver, Domain, DomainError, FrameSender, LoopEnd, MessagesError, MotorCommand,
    MotorOutcome, MotorReport, MotorReportSender, Timestamps, TruthSender, monotonic_ns,
    signal_pending, waitset,
};

use crate::latency::Latency;
use crate::sim::{SimError, Simulator, Snapshot};
use crate::stage::{Event, FollowError, FollowedGrbl, GrblMotion, Refused, StageModel};

/// How often a moving GRBL stage is integrated between frames, so that a command's end
/// of motion is reported within this of when it happened.
const STAGE_TICK: Duration = Duration::from_millis(2);

/// How frames are paced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Frame k+1 is rendered once the command for frame k arrived (or `timeout`
    /// passed: then the unchanged world is published again as frame k+1).
    Lockstep { timeout: Duration },
    /// One frame every `1/fps`, applying whatever commands arrived meanwhile.
    Realtime { fps: f64 },
}

#[derive(Clone, Debug, PartialEq)]
pub struct RunOptions {
    pub pace: Pace,
    /// Stop after this many frames (0 = run until a signal). In lock-step the last
    /// frame's command (or timeout) is awaited first.
    pub frames: u64,
    /// Publish a [`MotorReport`] on `pushq/motor` for every command received, as the
    /// motor would. `false` when a real `pushq-motor` owns that service.
    pub motor_reports: bool,
    /// How the magnet moves; lock-step takes only [`StageModel::Instant`].
    pub stage: StageModel,
    /// How late frames show the world and commands reach the stage (real time only).
    pub latency: Latency,
}

/// Why [`run`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    FrameLimit,
    /// SIGINT or SIGTERM.
    Signal,
}

/// What a run did, for the exit log and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunSummary {
    pub frames: u64,
    pub commands_applied: u64,
    /// Lock-step commands for a frame other than the one awaited (late answers).
    pub stale_commands: u64,
    pub invalid_commands: u64,
    pub timeouts: u64,
    /// Motor reports published (one per command received, one more per completed
    /// motion, with `motor_reports`).
    pub reports: u64,
    /// Commands skipped because the GRBL stage's planner was full or stopping.
    pub busy: u64,
    /// Of the reports, the `Completed` ones (a moved command's end of motion).
    pub completions: u64,
    /// Mean and worst time from a frame's capture to its command reaching the sim.
    pub mean_loop_ns: u64,
    pub max_loop_ns: u64,
    pub stop: StopReason,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("lock-step command timeout must be positive")]
    ZeroTimeout,
    #[error("--fps: expected a positive finite rate, got {0}")]
    BadFps(f64),
    #[error("--stage grbl and grbl-pty: need --pace realtime (lock-step has no time to move in)")]
    StageNeedsRealtime,
    #[error(
        "--camera-latency-ms and --command-latency-ms: need --pace realtime (lock-step has no time)"
    )]
    LatencyNeedsRealtime,
    #[error(
        "--command-latency-ms with --stage grbl-pty: the real pushq-motor and the pty are the serial leg; only --camera-latency-ms applies"
    )]
    CommandLatencyWithPty,
    #[error(transparent)]
    Follow(#[from] FollowError),
}

/// A camera `latency` late: the world's recent states, so that a frame shows the one of
/// `latency` ago. Recorded at every stage tick, so the state shown is at most one tick
/// older than asked for.
struct DelayedCamera {
    latency_ns: u64,
    /// Oldest first; the front is the state a frame taken now would show.
    states: VecDeque<(u64, Snapshot)>,
    /// Snapshots no longer needed, kept so that recording allocates nothing.
    spare: Vec<Snapshot>,
}

impl DelayedCamera {
    fn new(latency: Duration, sim: &mut Simulator, now_ns: u64) -> DelayedCamera {
        let mut first = Snapshot::default();
        sim.snapshot(&mut first);
        DelayedCamera {
            latency_ns: latency.as_nanos() as u64,
            states: VecDeque::from([(now_ns, first)]),
            spare: Vec::new(),
        }
    }

    /// Records the world as it is at `now_ns` and forgets states no frame can show any
    /// more; a forgotten state's re-placed balls pass to the next, so none goes unreported.
    fn record(&mut self, sim: &mut Simulator, now_ns: u64) {
        let mut s = self.spare.pop().unwrap_or_default();
        sim.snapshot(&mut s);
        self.states.push_back((now_ns, s));
        let shown_at = now_ns.saturating_sub(self.latency_ns);
        while self.states.len() >= 2 && self.states[1].0 <= shown_at {
            let (_, old) = self.states.pop_front().expect("two states");
            self.states[0].1.replaced |= old.replaced;
            self.spare.push(old);
        }
    }

    /// The state a frame taken now shows; its re-placed balls are reported once.
    fn shown(&mut self) -> &mut Snapshot {
        &mut self.states[0].1
    }
}

/// The sim's state across WaitSet callbacks.
struct Loop<'a> {
    sim: Simulator,
    frames: &'a FrameSender,
    truth: &'a TruthSender,
    motor: Option<&'a MotorReportSender>,
    /// The GRBL stage's motion; `None` = instant steps.
    motion: Option<GrblMotion<MotorCommand>>,
    /// The simulated controller pushq-motor drives, which the magnet follows.
    followed: Option<FollowedGrbl>,
    /// What the last integration saw, kept so that the stage tick allocates nothing.
    events: Vec<Event<MotorCommand>>,
    /// Whether the stage moved at the last look, so that the world settles once when
    /// its motion ends.
    stage_moving: bool,
    /// The followed controller's position at the last look.
    followed_at: Option<pushq_world::Point>,
    /// With a camera latency: the states its frames show.
    camera: Option<DelayedCamera>,
    /// With a command latency: how long a command takes to reach the stage.
    command_latency_ns: u64,
    /// Commands received and not yet at the stage: (received, due, command).
    in_transit: VecDeque<(u64, u64, MotorCommand)>,
    /// Seq of the last published frame.
    seq: u64,
    published: u64,
    published_at: Instant,
    limit: u64,
    applied: u64,
    stale: u64,
    invalid: u64,
    timeouts: u64,
    reports: u64,
    busy: u64,
    completions: u64,
    loop_ns_sum: u64,
    loop_ns_max: u64,
}

impl Loop<'_> {
    fn publish(&mut self) -> Result<(), RunError> {
        // The frame shows the stage where it is now (or, with a camera latency, was).
        let now = monotonic_ns();
        self.advance(now);
        let seq = self.published;
        let mut loan = self.frames.loan_frame(self.sim.header(seq))?;
        let truth = match self.camera.as_mut() {
            Some(camera) => {
                let shown = camera.shown();
                self.sim.render_snapshot(shown, loan.pixels_mut())?;
                // Stamped when the state was chosen, not when the render ended: a frame
                // captured at t shows the world at t - latency exactly, however long the
                // render took (a late render would show an older world than its stamp
                // says, and a learner waiting the latency out would see a motion unmade).
                let stamps = pushq_messages::Timestamps::captured_at(now);
                let truth = self.sim.snapshot_truth(shown, seq, stamps);
                shown.replaced = 0;
                truth
            }
            None => {
                self.sim.render(loan.pixels_mut())?;
                // The image is complete now: that is when a camera's exposure would end.
                let stamps = pushq_messages::Timestamps::captured_at(monotonic_ns());
                self.sim.truth(seq, stamps)
            }
        };
        loan.header_mut().stamps = truth.stamps;
        loan.send()?;
        self.truth.send(truth)?;
        tracing::debug!(seq, "frame published");
        self.seq = seq;
        self.published += 1;
        self.published_at = Instant::now();
        Ok(())
    }

    fn limit_reached(&self) -> bool {
        self.limit != 0 && self.published >= self.limit
    }

    /// Brings the stage up to `now_ns`: hands it the commands whose latency has passed,
    /// integrates its motion, and records the state for a delayed camera.
    fn advance(&mut self, now_ns: u64) {
        while let Some(&(received, due, cmd)) = self.in_transit.front() {
            if due > now_ns {
                break;
            }
            self.in_transit.pop_front();
            self.move_stage(due);
            self.apply(&cmd, received, due);
        }
        self.move_stage(now_ns);
        if let Some(camera) = self.camera.as_mut() {
            camera.record(&mut self.sim, now_ns);
        }
    }

    /// A command as it arrives: at the stage at once, or after the command latency.
    fn receive(&mut self, cmd: &MotorCommand) {
        let now = monotonic_ns();
        if self.command_latency_ns == 0 {
            self.advance(now);
            self.apply(cmd, now, now);
            return;
        }
        self.in_transit
            .push_back((now, now + self.command_latency_ns, *cmd));
    }

    /// Integrates the GRBL stage's motion up to `now_ns`, moves the world's magnet
    /// along, and reports the commands whose motion ended (and a stop that came to rest).
    fn move_stage(&mut self, now_ns: u64) {
        if let Some(f) = &self.followed {
            // The controller's position is all there is to see of it: at rest when it
            // did not change over a stage tick.
            let at = f.position();
            let moving = self.followed_at.replace(at).is_some_and(|last| last != at);
            self.sim.move_magnet_to(at);
            if self.stage_moving && !moving {
                self.sim.settle();
            }
            self.stage_moving = moving;
            return;
        }
        let Some(motion) = self.motion.as_mut() else {
            return;
        };
        let mut events = std::mem::take(&mut self.events);
        motion.advance_to(now_ns, |e| events.push(e));
        let at = motion.position();
        let moving = motion.is_moving();
        self.sim.move_magnet_to(at);
        if self.stage_moving && !moving {
            self.sim.settle();
        }
        self.stage_moving = moving;
        for e in events.drain(..) {
            let (c, outcome) = match e {
                Event::Ended(c) => (c, MotorOutcome::Completed),
                Event::Stopped(c) => (c, MotorOutcome::Stopped),
            };
            let mut stamps = c.token.stamps;
            stamps.acknowledged = c.at_ns;
            self.report(&c.token, stamps, outcome);
        }
        self.events = events;
    }

    /// Plays the motor for one command received at `received_ns` and reaching the stage
    /// at `at_ns`: stamps it, moves
    /// the magnet (or plans its motion), reports it.
    fn apply(&mut self, cmd: &MotorCommand, received_ns: u64, at_ns: u64) {
        let mut stamps = cmd.stamps;
        stamps.motor_received = received_ns;
        match cmd.action() {
            Ok(action) => {
                if let Some(ns) = Timestamps::span(stamps.captured, stamps.motor_received) {
                    self.loop_ns_sum += ns;
                    self.loop_ns_max = self.loop_ns_max.max(ns);
                }
                tracing::debug!(
                    frame_seq = cmd.frame_seq,
                    command_seq = cmd.command_seq,
                    ?action,
                    "command received"
                );
                // Written when received; acknowledged when it reached the stage (at
                // once, or after the command latency).
                stamps.serial_written = stamps.motor_received;
                stamps.acknowledged = at_ns;
                let cmd = MotorCommand { stamps, ..*cmd };
                if self.motion.is_some() {
                    self.plan(&cmd, action);
                    return;
                }
                self.sim.apply(action);
                self.applied += 1;
                match action {
                    Some(_) => {
                        self.report(&cmd, stamps, MotorOutcome::Moved);
                        self.report(&cmd, stamps, MotorOutcome::Completed);
                    }
                    None => self.report(&cmd, stamps, MotorOutcome::Stopped),
                }
            }
            Err(e) => {
                self.invalid += 1;
                tracing::warn!(frame_seq = cmd.frame_seq, "ignored: {e}");
                self.report(cmd, stamps, MotorOutcome::Skipped);
            }
        }
    }

    /// Hands `cmd` to the GRBL stage: a jog is planned (`Moved` now, `Completed` when its
    /// motion ends) or skipped when the planner is full; STOP decelerates to rest.
    fn plan(&mut self, cmd: &MotorCommand, action: Option<pushq_world::Action>) {
        let motion = self.motion.as_mut().expect("plan is for the GRBL stage");
        let Some(action) = action else {
            self.applied += 1;
            motion.stop(*cmd);
            return;
        };
        let target = self.sim.step_target(motion.planned_end(), action);
        match motion.push(target, *cmd) {
            Ok(done) => {
                self.applied += 1;
                self.report(cmd, cmd.stamps, MotorOutcome::Moved);
                if done.is_some() {
                    // Against the travel limit: accepted, nothing to move.
                    self.report(cmd, cmd.stamps, MotorOutcome::Completed);
                }
            }
            Err(Refused::Busy(queued)) => {
                self.busy += 1;
                let mut stamps = cmd.stamps;
                stamps.serial_written = 0;
                stamps.acknowledged = 0;
                let mut report = MotorReport::answering(cmd, stamps, MotorOutcome::Skipped);
                report.code = queued as u32;
                self.send_report(report, cmd.command_seq);
            }
        }
    }

    /// A lock-step command for another frame than the awaited one: not applied, but
    /// reported, so a gap in the reports' `command_seq` always means a lost command.
    fn skip(&mut self, cmd: &MotorCommand) {
        let stamps = Timestamps {
            motor_received: monotonic_ns(),
            ..cmd.stamps
        };
        self.report(cmd, stamps, MotorOutcome::Skipped);
    }

    fn report(&mut self, cmd: &MotorCommand, stamps: Timestamps, outcome: MotorOutcome) {
        let report = MotorReport::answering(cmd, stamps, outcome);
        self.send_report(report, cmd.command_seq);
    }

    fn send_report(&mut self, mut report: MotorReport, command_seq: u64) {
        let Some(motor) = self.motor else {
            return;
        };
        let magnet = self.sim.world().magnet();
        report.position_x_mm = magnet.x;
        report.position_y_mm = magnet.y;
        // Safe overflow: only a broken service fails here, and monitors are optional.
        match motor.send(report) {
            Ok(()) => {
                self.reports += 1;
                self.completions += u64::from(report.is_completion());
            }
            Err(e) => tracing::warn!(command_seq, "motor report: {e}"),
        }
    }

    /// Lock-step: applies the first command answering the current frame; returns
    /// whether it came.
    fn take_answer(&mut self, commands: &CommandReceiver) -> Result<bool, RunError> {
        let mut answer = None;
        let mut stale = Vec::new();
        commands.drain(|c| {
            if answer.is_none() && c.frame_seq == self.seq {
                answer = Some(*c);
            } else {
                stale.push(*c);
            }
        })?;
        for c in &stale {
            self.skip(c);
        }
        let stale = stale.len();
        self.stale += stale as u64;
        if stale > 0 {
            tracing::debug!(
                stale,
                awaiting = self.seq,
                "commands for other frames ignored"
            );
        }
        match answer {
            Some(c) => {
                let now = monotonic_ns();
                self.apply(&c, now, now);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    fn on_timeout(&mut self, timeout: Duration) {
        if self.timeouts == 0 {
            tracing::warn!(
                frame = self.seq,
                ?timeout,
                "no command for the frame in time; republishing the unchanged world \
                 (further timeouts are logged at debug)"
            );
        } else {
            tracing::debug!(frame = self.seq, "command timeout");
        }
        self.timeouts += 1;
    }

    fn summary(&self, stop: StopReason) -> RunSummary {
        RunSummary {
            frames: self.published,
            commands_applied: self.applied,
            stale_commands: self.stale,
            invalid_commands: self.invalid,
            timeouts: self.timeouts,
            reports: self.reports,
            busy: self.busy,
            completions: self.completions,
            mean_loop_ns: self.loop_ns_sum.checked_div(self.applied).unwrap_or(0),
            max_loop_ns: self.loop_ns_max,
            stop,
        }
    }
}

/// A signal sent as soon as frames flow must stop the sim cleanly, not kill it.
fn early_stop(ws: &WaitSet<ipc::Service>) -> Option<StopReason> {
    signal_pending(ws).then_some(StopReason::Signal)
}

/// Runs the sim in `domain` until the frame limit or a termination signal.
/// Fails at once (before publishing) when another frame publisher runs in the domain.
pub fn run(domain: &Domain, sim: Simulator, opts: &RunOptions) -> Result<RunSummary, RunError> {
    match opts.pace {
        Pace::Lockstep { timeout } if timeout.is_zero() => return Err(RunError::ZeroTimeout),
        Pace::Realtime { fps } if !(fps.is_finite() && fps > 0.0) => {
            return Err(RunError::BadFps(fps));
        }
        _ => {}
    }
    let realtime = matches!(opts.pace, Pace::Realtime { .. });
    if !realtime && !opts.latency.is_zero() {
        return Err(RunError::LatencyNeedsRealtime);
    }
    if matches!(opts.stage, StageModel::GrblPty { .. }) && !opts.latency.command.is_zero() {
        return Err(RunError::CommandLatencyWithPty);
    }
    let grbl = match (&opts.stage, opts.pace) {
        (StageModel::Instant | StageModel::GrblPty { .. }, _) => None,
        (StageModel::Grbl { .. }, Pace::Lockstep { .. }) => {
            return Err(RunError::StageNeedsRealtime);
        }
        (
            StageModel::Grbl {
                settings,
                feed_mm_min,
            },
            Pace::Realtime { .. },
        ) => Some((settings.clone(), *feed_mm_min)),
    };
    let followed = match &opts.stage {
        StageModel::GrblPty { .. } if matches!(opts.pace, Pace::Lockstep { .. }) => {
            return Err(RunError::StageNeedsRealtime);
        }
        StageModel::GrblPty { link, settings } => {
            let centre = sim.world().magnet();
            let f = FollowedGrbl::start(link, settings.clone(), centre)?;
            tracing::info!(
                link = %link.display(),
                device = %f.device().display(),
                "simulated GRBL 1.1 controller ready: start pushq-motor with --port {}",
                link.display()
            );
            Some(f)
        }
        _ => None,
    };
    // With a followed controller pushq-motor owns the commands and their reports.
    let motor_reports = opts.motor_reports && followed.is_none();
    let node = domain.node("pushq-sim")?;
    let frames = FrameSender::new(&node, sim.frame_bytes())?;
    let truth = TruthSender::new(&node)?;
    let commands = CommandReceiver::new(&node)?;
    let motor = if motor_reports {
        Some(MotorReportSender::new(&node)?)
    } else {
        None
    };
    let ws = waitset()?;
    let mut lp = Loop {
        sim,
        frames: &frames,
        truth: &truth,
        motor: motor.as_ref(),
        motion: None,
        followed,
        events: Vec::new(),
        stage_moving: false,
        followed_at: None,
        camera: None,
        command_latency_ns: opts.latency.command.as_nanos() as u64,
        in_transit: VecDeque::new(),
        seq: 0,
        published: 0,
        published_at: Instant::now(),
        limit: opts.frames,
        applied: 0,
        stale: 0,
        invalid: 0,
        timeouts: 0,
        reports: 0,
        busy: 0,
        completions: 0,
        loop_ns_sum: 0,
        loop_ns_max: 0,
    };
    let end = match opts.pace {
        Pace::Lockstep { timeout } => {
            let guard = commands.attach_deadline(&ws, timeout)?;
            if let Some(stop) = early_stop(&ws) {
                return Ok(lp.summary(stop));
            }
            lp.publish()?;
            pushq_messages::run(&ws, |id| -> Result<bool, RunError> {
                let answered = if id.has_event_from(&guard) {
                    lp.take_answer(&commands)?
                } else {
                    false
                };
                if !answered {
                    // A deadline, or only stale commands: has the frame timed out?
                    if lp.published_at.elapsed() < timeout {
                        return Ok(true);
                    }
                    lp.on_timeout(timeout);
                }
                if lp.limit_reached() {
                    return Ok(false);
                }
                lp.publish()?;
                Ok(true)
            })?
        }
        Pace::Realtime { fps } => {
            let period = Duration::from_secs_f64(1.0 / fps);
            let cmd_guard = commands.attach(&ws)?;
            let tick = ws
                .attach_interval(period)
                .map_err(|e| MessagesError::WaitSet(format!("attach interval: {e:?}")))?;
            if let Some((settings, feed)) = grbl {
                let start = lp.sim.world().magnet();
                lp.motion = Some(GrblMotion::new(settings, feed, start, monotonic_ns()));
            }
            if !opts.latency.camera.is_zero() {
                let camera = DelayedCamera::new(opts.latency.camera, &mut lp.sim, monotonic_ns());
                lp.camera = Some(camera);
            }
            // The stage ticks whenever something happens between frames: a motion (also a
            // followed controller's, whose end settles the world), a command in
            // transit, or a state a delayed camera must keep.
            // A followed controller is read at each frame; between frames only where a
            // rig world must settle when its motion ends (the paper's has nothing to do).
            let settles = lp.followed.is_some() && lp.sim.world().config().rig.is_some();
            let ticking = lp.motion.is_some() || settles || !opts.latency.is_zero();
            let stage_tick =
                if ticking {
                    Some(ws.attach_interval(STAGE_TICK).map_err(|e| {
                        MessagesError::WaitSet(format!("attach stage interval: {e:?}"))
                    })?)
                } else {
                    None
                };
            if let Some(stop) = early_stop(&ws) {
                return Ok(lp.summary(stop));
            }
            lp.publish()?;
            pushq_messages::run(&ws, |id| -> Result<bool, RunError> {
                if id.has_event_from(&cmd_guard) {
                    if lp.followed.is_some() {
                        // pushq-motor moves the followed controller: only keep the queue
                        // empty, so that the learner's sends never fail on it.
                        commands.drain(|_| {})?;
                    } else {
                        commands.drain(|c| lp.receive(c))?;
                    }
                } else if stage_tick.as_ref().is_some_and(|t| id.has_event_from(t)) {
                    lp.advance(monotonic_ns());
                } else if id.has_event_from(&tick) {
                    if lp.limit_reached() {
                        return Ok(false);
                    }
                    lp.publish()?;
                    if lp.limit_reached() {
                        return Ok(false);
                    }
                }
                Ok(true)
            })?
        }
    };
    let stop = match end {
        LoopEnd::Signal => StopReason::Signal,
        LoopEnd::Stopped => StopReason::FrameLimit,
    };
    Ok(lp.summary(stop))
}
