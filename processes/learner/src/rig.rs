//! One rig served by `pushq-learner run`: the services of its own iceoryx2 domain (this
//! is the one place the learner opens them) and its step of its own (the command in
//! flight, the motor's reports about it, its ε-greedy choice), backed up into the table
//! that every rig of the run shares.

use crate::audit::Audit;
use crate::step::{Answer, StepGate, Verdict};
use anyhow::Result;
use pushq_learning::{CurvePoint, OnlineLearner, SeenBall};
use pushq_messages::iceoryx2::prelude::{Node, ipc};
use pushq_messages::{
    CommandSender, Domain, LearningStats, MotorCommand, MotorReportReceiver, StateReceiver,
    StatsSender, TrackedState, TruthReceiver, monotonic_ns,
};
use pushq_process::Throttle;
use pushq_world::Point;
use std::time::{Duration, Instant};
use tracing::{debug, info, warn};

/// Frames between two stats messages (the status line reads them).
const STATS_EVERY: u64 = 25;

/// A rig's services, in its domain: states and motor reports in, commands and stats out
/// (and the sim's truth, for `--audit-truth`).
pub struct RigPorts {
    pub domain: Domain,
    pub states: StateReceiver,
    pub commands: CommandSender,
    reports: MotorReportReceiver,
    stats: StatsSender,
    truths: Option<TruthReceiver>,
    // Last: the ports above are dropped before their node.
    _node: Node<ipc::Service>,
}

impl RigPorts {
    pub fn open(domain: &str, truths: bool) -> Result<RigPorts> {
        let domain = Domain::from_name(domain)?;
        let node = domain.node("pushq-learner")?;
        Ok(RigPorts {
            states: StateReceiver::new(&node)?,
            commands: CommandSender::new(&node)?,
            reports: MotorReportReceiver::new(&node)?,
            stats: StatsSender::new(&node)?,
            truths: if truths {
                Some(TruthReceiver::new(&node)?)
            } else {
                None
            },
            domain,
            _node: node,
        })
    }

    /// Stops the rig's stage: the learner's last word to it.
    pub fn stop(&self, step: &RigStep) {
        let _ = self.commands.send(MotorCommand::new(
            0,
            step.command_seq + 1,
            Default::default(),
            None,
        ));
    }
}

/// What the rig's steps share with the run: settings and the last checkpoint.
pub struct StepSettings {
    pub window: u64,
    pub step_timeout_ms: u64,
    pub test_delay: Duration,
    pub learn_from_truth: bool,
}

/// The table's last checkpoint, as the stats report it.
pub struct CheckpointState {
    pub step: u64,
    pub at_ns: u64,
}

/// One rig's step: rig `index` of the learner's rigs.
pub struct RigStep {
    index: usize,
    gate: StepGate,
    command_seq: u64,
    frames: u64,
    /// Ball transitions this rig's steps backed up (or would have, frozen), and how
    /// many of them paid a reward.
    transitions: u64,
    rewarded: u64,
    seen: Vec<SeenBall>,
    audit: Option<Audit>,
    // A stalled sim or motor would otherwise log one line per frame.
    undelivered: Throttle,
    silent: Throttle,
    unanswered: Throttle,
}

impl RigStep {
    pub fn new(index: usize, gate: StepGate, audit: Option<Audit>) -> RigStep {
        RigStep {
            index,
            gate,
            command_seq: 0,
            frames: 0,
            transitions: 0,
            rewarded: 0,
            seen: Vec::with_capacity(pushq_messages::MAX_BALLS),
            audit,
            undelivered: Throttle::default(),
            silent: Throttle::default(),
            unanswered: Throttle::default(),
        }
    }

    /// The rig's states are late: warn (throttled) and make no transition across the gap.
    pub fn on_silence(&mut self, ports: &RigPorts, learner: &mut OnlineLearner, timeout_ms: u64) {
        if let Some(held) = self.silent.ready() {
            warn!(
                held,
                domain = ports.domain.name(),
                "no tracked state for {timeout_ms} ms"
            );
        }
        learner.interrupt_on(self.index);
    }

    /// The rig's newest state: follow the command in flight through the motor's reports,
    /// and when it ended, back it up and send the next one. Returns the reward window
    /// this step closed, if any.
    pub fn on_state(
        &mut self,
        ports: &RigPorts,
        l: &mut OnlineLearner,
        settings: &StepSettings,
        checkpoint: &CheckpointState,
    ) -> Result<Option<CurvePoint>> {
        // Only the newest state: after a stall, answering older frames would make the
        // sim (or the motors) replay moves that no longer fit what it sees.
        let Some(sample) = ports.states.latest()? else {
            return Ok(None);
        };
        // The shared-memory sample itself, unless --learn-from-truth replaces it.
        let from_truth: TrackedState;
        let mut s: &TrackedState = &sample;
        if let (Some(a), Some(t)) = (self.audit.as_mut(), ports.truths.as_ref()) {
            // The sim sends a frame's truth just after the frame: under load the tracked
            // state can come first, so wait for it (briefly).
            let deadline = Instant::now() + Duration::from_millis(200);
            loop {
                t.drain(|t| a.push_truth(t))?;
                if a.has_truth(s.frame_seq) || Instant::now() > deadline {
                    break;
                }
                std::thread::sleep(Duration::from_micros(50));
            }
            if settings.learn_from_truth {
                from_truth = a.as_tracked(s);
                s = &from_truth;
            }
        }
        let rig = self.index;
        // What the stage did with the last command decides whether this state ends a
        // step: reports are sent before the frames that show their outcome.
        let gate = &mut self.gate;
        ports.reports.drain(|r| {
            if let Answer::NotExecuted(outcome) = gate.report(r) {
                debug!(
                    command_seq = r.command_seq,
                    ?outcome,
                    "not executed: no backup"
                );
                l.interrupt_on(rig);
            }
        })?;
        self.frames += 1;
        if self.frames.is_multiple_of(STATS_EVERY) {
            let _ = ports.stats.send(self.stats(l, checkpoint, settings.window));
        }
        match self.gate.state(s.stamps.captured, monotonic_ns()) {
            Verdict::Wait => return Ok(None),
            Verdict::Act => {}
            Verdict::ActAfterTimeout => {
                if let Some(held) = self.unanswered.ready() {
                    warn!(
                        held,
                        domain = ports.domain.name(),
                        "command {}: no report of its end of motion within {} ms \
                         (is a motor, or the sim, answering on pushq/motor?); not backed up",
                        self.command_seq,
                        settings.step_timeout_ms
                    );
                }
                l.interrupt_on(rig);
            }
        }
        let (command, window) = self.step(l, s, settings.test_delay);
        self.transitions += l.transitions().len() as u64;
        self.rewarded += l.transitions().iter().filter(|t| t.reward > 0.0).count() as u64;
        if let Some(a) = self.audit.as_mut() {
            a.observe(
                s,
                l.transitions(),
                l.agent().table(),
                command.action().ok().flatten(),
            );
        }
        match ports.commands.send(command) {
            Ok(()) => self.gate.sent(
                command.command_seq,
                monotonic_ns(),
                command.action == MotorCommand::STOP,
            ),
            Err(e) => {
                // Nothing will answer it: no step to wait for.
                l.interrupt_on(rig);
                if let Some(held) = self.undelivered.ready() {
                    warn!(
                        held,
                        domain = ports.domain.name(),
                        "command for frame {} not delivered: {e}",
                        s.frame_seq
                    );
                }
            }
        }
        Ok(window)
    }

    /// One step for one tracked frame: learn from it, answer it. Also returns the reward
    /// window this step closed, if any.
    fn step(
        &mut self,
        learner: &mut OnlineLearner,
        s: &TrackedState,
        test_delay: Duration,
    ) -> (MotorCommand, Option<CurvePoint>) {
        let mut stamps = s.stamps;
        stamps.learner_received = monotonic_ns();
        let mut window = None;
        let action = match s.tool() {
            Some(tool) => {
                self.seen.clear();
                self.seen.extend(s.balls().iter().map(|b| SeenBall {
                    id: b.id,
                    at: Point::new(b.mm[0], b.mm[1]),
                }));
                let (action, closed) =
                    learner.observe_on(self.index, Point::new(tool.mm[0], tool.mm[1]), &self.seen);
                window = closed;
                Some(action)
            }
            None => {
                // Without the tool there is no state: hold still and start afresh.
                learner.interrupt_on(self.index);
                None
            }
        };
        self.command_seq += 1;
        if !test_delay.is_zero() {
            std::thread::sleep(test_delay);
        }
        stamps.learner_published = monotonic_ns();
        (
            MotorCommand::new(s.frame_seq, self.command_seq, stamps, action),
            window,
        )
    }

    /// The table's figures, with this rig's counts of commands not executed and
    /// unanswered.
    fn stats(&self, l: &OnlineLearner, c: &CheckpointState, window: u64) -> LearningStats {
        LearningStats {
            steps: l.steps(),
            // NaN: no window has closed yet (the status line shows "-", not a false 0).
            avg_reward: l.last_point().map_or(f64::NAN, |p| p.avg_reward),
            window,
            epsilon: l.agent().params().epsilon,
            last_checkpoint_step: c.step,
            last_checkpoint_ns: c.at_ns,
            frozen: u8::from(!l.is_learning()),
            reserved: [0; 7],
            not_executed: self.gate.not_executed(),
            unanswered: self.gate.unanswered(),
        }
    }

    /// Says what the rig gave the table, and the audit's last tally if it has one.
    pub fn finish(&self, ports: &RigPorts, l: &OnlineLearner) {
        info!(
            rig = self.index + 1,
            domain = ports.domain.name(),
            steps = l.rig_steps(self.index),
            transitions = self.transitions,
            rewarded = self.rewarded,
            "rig served"
        );
        if let Some(a) = self.audit.as_ref() {
            a.finish();
        }
    }
}
