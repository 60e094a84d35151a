//! What makes a step: an action the stage executed, and the first state seen after its
//! motion ended. The gate follows each command through the motor's reports (`Moved`,
//! then `Completed`) and lets the learner act only when the stage can take the next one,
//! so no command that was skipped, refused or stopped is ever backed up as executed.

use std::time::Duration;

use pushq_messages::{MotorOutcome, MotorReport};

/// Where the last command is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// No command in flight: the next state is acted on.
    Ready,
    /// Sent at `sent_ns`; no report yet, or `Moved` and not yet completed.
    InFlight { seq: u64, sent_ns: u64, moved: bool },
    /// Its motion ended at `rest_ns`: the first state captured `settle` after that is
    /// the step's outcome.
    Settling { rest_ns: u64 },
}

/// What the learner does with a tracked state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Observe it (backing up the last step if there is one) and act.
    Act,
    /// The last command ran out of time: forget the step (no backup), then act.
    ActAfterTimeout,
    /// The stage is still busy with the last command: neither learn nor act.
    Wait,
}

/// What a motor report did to the last command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Answer {
    /// Not about the command in flight (an older one's, the watchdog's, a monitor's).
    Other,
    /// Accepted, or completed: the step goes on.
    Progress,
    /// Not executed (skipped, refused, stopped, alarm): the learner forgets the step.
    NotExecuted(MotorOutcome),
}

/// Follows one command at a time from the learner to the end of its motion.
#[derive(Debug)]
pub struct StepGate {
    phase: Phase,
    settle_ns: u64,
    timeout_ns: u64,
    not_executed: u64,
    unanswered: u64,
}

impl StepGate {
    pub fn new(settle: Duration, timeout: Duration) -> StepGate {
        StepGate {
            phase: Phase::Ready,
            settle_ns: settle.as_nanos() as u64,
            timeout_ns: timeout.as_nanos() as u64,
            not_executed: 0,
            unanswered: 0,
        }
    }

    /// A command left for the stage at `now_ns`. A STOP is not followed: the learner
    /// sends it with no step pending, and keeps acting on the states that come.
    pub fn sent(&mut self, seq: u64, now_ns: u64, stop: bool) {
        self.phase = if stop {
            Phase::Ready
        } else {
            Phase::InFlight {
                seq,
                sent_ns: now_ns,
                moved: false,
            }
        };
    }

    /// A report on `pushq/motor`.
    pub fn report(&mut self, r: &MotorReport) -> Answer {
        let Phase::InFlight { seq, moved, .. } = self.phase else {
            return Answer::Other;
        };
        if r.command_seq != seq || r.stamps.learner_published == 0 {
            return Answer::Other;
        }
        let Some(outcome) = r.outcome() else {
            return Answer::Other;
        };
        match outcome {
            MotorOutcome::Moved if !moved => {
                if let Phase::InFlight { moved, .. } = &mut self.phase {
                    *moved = true;
                }
                Answer::Progress
            }
            MotorOutcome::Moved => Answer::Other,
            // Nothing moves in a dry run: the step ends when it is logged.
            MotorOutcome::DryRun => {
                self.phase = Phase::Settling {
                    rest_ns: r.stamps.motor_received,
                };
                Answer::Progress
            }
            MotorOutcome::Completed => {
                self.phase = Phase::Settling {
                    rest_ns: r.stamps.acknowledged,
                };
                Answer::Progress
            }
            MotorOutcome::Skipped
            | MotorOutcome::Rejected
            | MotorOutcome::Alarm
            | MotorOutcome::Stopped => {
                self.not_executed += 1;
                self.phase = Phase::Ready;
                Answer::NotExecuted(outcome)
            }
        }
    }

    /// What to do with a state captured at `captured_ns`, seen at `now_ns`.
    pub fn state(&mut self, captured_ns: u64, now_ns: u64) -> Verdict {
        match self.phase {
            Phase::Ready => Verdict::Act,
            Phase::Settling { rest_ns } if captured_ns >= rest_ns + self.settle_ns => {
                self.phase = Phase::Ready;
                Verdict::Act
            }
            Phase::Settling { .. } => Verdict::Wait,
            Phase::InFlight { sent_ns, .. } if now_ns >= sent_ns + self.timeout_ns => {
                self.unanswered += 1;
                self.phase = Phase::Ready;
                Verdict::ActAfterTimeout
            }
            Phase::InFlight { .. } => Verdict::Wait,
        }
    }

    /// Commands reported not executed so far.
    pub fn not_executed(&self) -> u64 {
        self.not_executed
    }

    /// Commands that got no report, or no end of motion, in time.
    pub fn unanswered(&self) -> u64 {
        self.unanswered
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pushq_messages::{MotorCommand, Timestamps};

    const MS: u64 = 1_000_000;

    fn report(seq: u64, outcome: MotorOutcome, at_ms: u64) -> MotorReport {
        let stamps = Timestamps {
            learner_published: 1,
            motor_received: at_ms * MS,
            acknowledged: at_ms * MS,
            ..Timestamps::NONE
        };
        let cmd = MotorCommand::new(seq, seq, stamps, Some(pushq_world::Action::ALL[0]));
        MotorReport::answering(&cmd, stamps, outcome)
    }

    fn gate() -> StepGate {
        StepGate::new(Duration::from_millis(10), Duration::from_millis(1000))
    }

    #[test]
    fn a_step_ends_with_the_first_state_captured_after_rest_and_settle() {
        let mut g = gate();
        assert_eq!(g.state(0, 0), Verdict::Act);
        g.sent(1, 0, false);
        assert_eq!(g.state(40 * MS, 41 * MS), Verdict::Wait);
        assert_eq!(
            g.report(&report(1, MotorOutcome::Moved, 1)),
            Answer::Progress
        );
        assert_eq!(g.state(80 * MS, 81 * MS), Verdict::Wait);
        assert_eq!(
            g.report(&report(1, MotorOutcome::Completed, 85)),
            Answer::Progress
        );
        // Captured before the rest + 10 ms settle: still the motion's frame.
        assert_eq!(g.state(90 * MS, 91 * MS), Verdict::Wait);
        assert_eq!(g.state(120 * MS, 121 * MS), Verdict::Act);
        assert_eq!((g.not_executed(), g.unanswered()), (0, 0));
    }

    #[test]
    fn commands_not_executed_end_the_step_without_a_backup() {
        for outcome in [
            MotorOutcome::Skipped,
            MotorOutcome::Rejected,
            MotorOutcome::Alarm,
            MotorOutcome::Stopped,
        ] {
            let mut g = gate();
            g.sent(7, 0, false);
            assert_eq!(
                g.report(&report(7, outcome, 1)),
                Answer::NotExecuted(outcome)
            );
            assert_eq!(g.state(40 * MS, 40 * MS), Verdict::Act);
            assert_eq!(g.not_executed(), 1);
        }
        // Moved, then stopped before it completed: not executed either.
        let mut g = gate();
        g.sent(8, 0, false);
        g.report(&report(8, MotorOutcome::Moved, 1));
        assert_eq!(
            g.report(&report(8, MotorOutcome::Stopped, 30)),
            Answer::NotExecuted(MotorOutcome::Stopped)
        );
    }

    #[test]
    fn other_commands_reports_and_the_watchdogs_are_ignored() {
        let mut g = gate();
        g.sent(3, 0, false);
        assert_eq!(
            g.report(&report(2, MotorOutcome::Completed, 5)),
            Answer::Other
        );
        let mut watchdog = report(3, MotorOutcome::Stopped, 5);
        watchdog.stamps.learner_published = 0;
        assert_eq!(g.report(&watchdog), Answer::Other);
        assert_eq!(g.state(10 * MS, 10 * MS), Verdict::Wait);
    }

    #[test]
    fn a_silent_stage_times_out_and_a_dry_run_completes_at_once() {
        let mut g = gate();
        g.sent(4, 0, false);
        assert_eq!(g.state(999 * MS, 999 * MS), Verdict::Wait);
        assert_eq!(g.state(1000 * MS, 1000 * MS), Verdict::ActAfterTimeout);
        assert_eq!(g.unanswered(), 1);

        let mut d = StepGate::new(Duration::ZERO, Duration::from_millis(1000));
        d.sent(5, 0, false);
        assert_eq!(
            d.report(&report(5, MotorOutcome::DryRun, 2)),
            Answer::Progress
        );
        assert_eq!(d.state(2 * MS, 3 * MS), Verdict::Act);
        // A STOP is not followed.
        d.sent(6, 0, true);
        assert_eq!(d.state(4 * MS, 4 * MS), Verdict::Act);
    }
}
