//! What the motor (or the sim playing it) did with each command: the command's full
//! stamp trail with the motor-side stages filled in, and the stage position. This is
//! the last message of a frame's causal chain; the profiler reads the whole loop here.

use iceoryx2::prelude::ZeroCopySend;

use crate::Timestamps;

/// How a command ended at the motor.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotorOutcome {
    /// The controller acknowledged the move (GRBL `ok`, line protocol `OK`, or the sim).
    Moved = 0,
    /// A STOP command, or the watchdog stopped the stage.
    Stopped = 1,
    /// `--dry-run`: logged, nothing sent.
    DryRun = 2,
    /// The controller refused the line (`error:N`); `code` holds N.
    Rejected = 3,
    /// The controller is in alarm (`ALARM:N`); `code` holds N.
    Alarm = 4,
    /// The command was skipped (invalid action byte, busy stage).
    Skipped = 5,
}

impl MotorOutcome {
    pub fn from_u8(b: u8) -> Option<MotorOutcome> {
        use MotorOutcome::*;
        [Moved, Stopped, DryRun, Rejected, Alarm, Skipped]
            .into_iter()
            .find(|o| *o as u8 == b)
    }
}

/// Published on `pushq/motor`, one per command handled.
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
    /// Zero; makes the padding explicit for foreign clients.
    pub reserved: [u8; 3],
    /// Controller error or alarm number for `Rejected` / `Alarm`, else 0.
    pub code: u32,
}

impl MotorReport {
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
            reserved: [0; 3],
            code: 0,
        }
    }

    pub fn outcome(&self) -> Option<MotorOutcome> {
        MotorOutcome::from_u8(self.outcome)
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
        assert_eq!(offset_of!(MotorReport, reserved), 97);
        assert_eq!(offset_of!(MotorReport, code), 100);
        assert_eq!(size_of::<MotorReport>(), 104);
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
        ] {
            assert_eq!(MotorOutcome::from_u8(o as u8), Some(o));
        }
        assert_eq!(MotorOutcome::from_u8(6), None);
    }
}
