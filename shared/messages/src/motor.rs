//! What the motor (or the sim playing it) did with each command: the command's full
//! stamp trail with the motor-side stages filled in, and the stage position. This is
//! the last message of a frame's causal chain; the profiler reads the whole loop here.

use iceoryx2::prelude::ZeroCopySend;

use crate::{MotorCommand, Timestamps};

/// How a command ended at the motor.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotorOutcome {
    /// The controller acknowledged the move (GRBL `ok`, line protocol `OK`, or the sim).
    Moved = 0,
    /// A STOP command, or the watchdog stopped the stage (verified at rest by the
    /// controller where it reports positions; `code` = the alarm it is left in, if any).
    Stopped = 1,
    /// `--dry-run`: logged, nothing sent.
    DryRun = 2,
    /// The controller refused the line (`error:N`); `code` holds N (15 also for a jog
    /// pushq did not send because it would leave the travel bounds).
    Rejected = 3,
    /// The controller is in alarm (`ALARM:N`); `code` holds N.
    Alarm = 4,
    /// The command was skipped: an invalid action byte (`code` 0), or a busy stage
    /// (`code` = jogs still in the controller).
    Skipped = 5,
    /// The second report of a `Moved` command: the stage finished its motion and was
    /// seen at rest. `stamps.acknowledged` is when it was seen at rest, `position_*`
    /// where. A `Moved` command that never completes (stopped, alarm) gets none; the
    /// learner takes a step's outcome only from the frames after this report.
    Completed = 6,
}

impl MotorOutcome {
    pub fn from_u8(b: u8) -> Option<MotorOutcome> {
        use MotorOutcome::*;
        [Moved, Stopped, DryRun, Rejected, Alarm, Skipped, Completed]
            .into_iter()
            .find(|o| *o as u8 == b)
    }
}

/// Published on `pushq/motor`, one per command handled, and a second one
/// ([`MotorOutcome::Completed`]) when a moved command's motion has ended.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("pushq::MotorReport")]
pub struct MotorReport {
    /// `MotorCommand::frame_seq` of the command.
    pub frame_seq: u64,
    /// `MotorCommand::command_seq` of the command.
    pub command_seq: u64,
    /// The command's stamps with `motor_received`, `serial_written` and `acknowledged`
    /// filled in (0 where the stage did not happen, e.g. a dry run).
    pub stamps: Timestamps,
    /// Last known stage (magnet) position in mm, plane coordinates; NaN when unknown.
    pub position_x_mm: f64,
    pub position_y_mm: f64,
    /// A [`MotorOutcome`] as a byte.
    pub outcome: u8,
    /// For a verified stop, what it took: 1 jog cancel, 2 feed hold, 3 soft reset while
    /// moving; 0 = no stop figures (not a stop, or an open-loop controller).
    pub stop_escalation: u8,
    /// The command's action byte (as `MotorCommand::action`: the learner's chosen action,
    /// whatever the stage made of it); [`MotorCommand::STOP`] for a report that answers
    /// no command (the watchdog's stop). Monitors read the chosen action here, since they
    /// must not subscribe to `pushq/command`, whose queue never overflows.
    pub action: u8,
    /// Zero; makes the padding explicit for foreign clients.
    pub reserved: u8,
    /// Controller error or alarm number for `Rejected` / `Alarm` (and the alarm a
    /// `Stopped` left the controller in), the jogs queued for a busy `Skipped`, else 0.
    pub code: u32,
    /// For a verified stop: path travelled after the stop was asked for, mm; NaN else.
    pub stop_distance_mm: f64,
    /// For a verified stop: ns from the stop request to the stage seen at rest; 0 else.
    pub stop_ns: u64,
}

impl MotorReport {
    /// A report answering no command (its action is STOP); see [`MotorReport::answering`].
    pub fn new(
        frame_seq: u64,
        command_seq: u64,
        stamps: Timestamps,
        outcome: MotorOutcome,
    ) -> MotorReport {
        MotorReport {
            frame_seq,
            command_seq,
            stamps,
            position_x_mm: f64::NAN,
            position_y_mm: f64::NAN,
            outcome: outcome as u8,
            stop_escalation: 0,
            action: MotorCommand::STOP,
            reserved: 0,
            code: 0,
            stop_distance_mm: f64::NAN,
            stop_ns: 0,
        }
    }

    /// The report of `cmd`: its seqs and action byte, with `stamps` and `outcome`.
    pub fn answering(cmd: &MotorCommand, stamps: Timestamps, outcome: MotorOutcome) -> MotorReport {
        MotorReport {
            action: cmd.action,
            ..MotorReport::new(cmd.frame_seq, cmd.command_seq, stamps, outcome)
        }
    }

    /// The chosen action of the command (`None` = STOP).
    pub fn action(&self) -> Result<Option<pushq_world::Action>, crate::InvalidAction> {
        crate::decode_action(self.action)
    }

    pub fn outcome(&self) -> Option<MotorOutcome> {
        MotorOutcome::from_u8(self.outcome)
    }

    /// The end-of-motion report of a command already reported `Moved`: monitors that
    /// count one report per command skip it.
    pub fn is_completion(&self) -> bool {
        self.outcome() == Some(MotorOutcome::Completed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(offset_of!(MotorReport, frame_seq), 0);
        assert_eq!(offset_of!(MotorReport, command_seq), 8);
        assert_eq!(offset_of!(MotorReport, stamps), 16);
        assert_eq!(offset_of!(MotorReport, position_x_mm), 80);
        assert_eq!(offset_of!(MotorReport, position_y_mm), 88);
        assert_eq!(offset_of!(MotorReport, outcome), 96);
        assert_eq!(offset_of!(MotorReport, stop_escalation), 97);
        assert_eq!(offset_of!(MotorReport, action), 98);
        assert_eq!(offset_of!(MotorReport, reserved), 99);
        assert_eq!(offset_of!(MotorReport, code), 100);
        assert_eq!(offset_of!(MotorReport, stop_distance_mm), 104);
        assert_eq!(offset_of!(MotorReport, stop_ns), 112);
        assert_eq!(size_of::<MotorReport>(), 120);
    }

    #[test]
    fn a_report_carries_its_commands_action() {
        let cmd = MotorCommand::new(7, 3, Timestamps::NONE, Some(pushq_world::Action::ALL[5]));
        let r = MotorReport::answering(&cmd, Timestamps::NONE, MotorOutcome::DryRun);
        assert_eq!((r.frame_seq, r.command_seq), (7, 3));
        assert_eq!(r.action(), Ok(Some(pushq_world::Action::ALL[5])));
        let stop = MotorReport::new(7, 3, Timestamps::NONE, MotorOutcome::Stopped);
        assert_eq!(stop.action(), Ok(None));
    }

    #[test]
    fn outcomes_round_trip() {
        for o in [
            MotorOutcome::Moved,
            MotorOutcome::Stopped,
            MotorOutcome::DryRun,
            MotorOutcome::Rejected,
            MotorOutcome::Alarm,
            MotorOutcome::Skipped,
            MotorOutcome::Completed,
        ] {
            assert_eq!(MotorOutcome::from_u8(o as u8), Some(o));
        }
        assert_eq!(MotorOutcome::from_u8(7), None);
    }
}
