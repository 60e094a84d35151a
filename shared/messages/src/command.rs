//! Motor commands: one magnet move (or STOP) per tracked state, answered by the motor
//! process (or the sim). The action travels as a `u8` so a foreign writer cannot
//! produce an invalid Rust enum.

use iceoryx2::prelude::ZeroCopySend;
use pushq_world::Action;

use crate::Timestamps;

/// A command, published on `pushq/command`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, ZeroCopySend)]
#[type_name("pushq::MotorCommand")]
pub struct MotorCommand {
    /// `FrameHeader::seq` of the frame the decision was taken on.
    pub frame_seq: u64,
    /// Counter of the sender, +1 per command: a gap at the motor means lost commands.
    pub command_seq: u64,
    pub stamps: Timestamps,
    /// `0..=7` = [`pushq_world::Action`] index, [`MotorCommand::STOP`] = stay put.
    pub action: u8,
    /// Zero; makes the trailing padding explicit for foreign clients.
    pub reserved: [u8; 7],
}

/// An action byte that is neither an [`Action`] index nor STOP.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("motor command: action byte {0}, expected 0..=7 (an Action) or 255 (STOP)")]
pub struct InvalidAction(pub u8);

impl MotorCommand {
    /// The action byte that means "do not move".
    pub const STOP: u8 = 255;

    pub fn new(
        frame_seq: u64,
        command_seq: u64,
        stamps: Timestamps,
        action: Option<Action>,
    ) -> Self {
        MotorCommand {
            frame_seq,
            command_seq,
            stamps,
            action: encode_action(action),
            reserved: [0; 7],
        }
    }

    /// The move to make (`None` = STOP).
    pub fn action(&self) -> Result<Option<Action>, InvalidAction> {
        decode_action(self.action)
    }
}

/// `Some(a)` -> `a.index()`, `None` -> [`MotorCommand::STOP`].
pub fn encode_action(action: Option<Action>) -> u8 {
    match action {
        Some(a) => a.index() as u8,
        None => MotorCommand::STOP,
    }
}

/// Inverse of [`encode_action`].
pub fn decode_action(byte: u8) -> Result<Option<Action>, InvalidAction> {
    if byte == MotorCommand::STOP {
        return Ok(None);
    }
    Action::from_index(byte as usize)
        .map(Some)
        .ok_or(InvalidAction(byte))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(offset_of!(MotorCommand, frame_seq), 0);
        assert_eq!(offset_of!(MotorCommand, command_seq), 8);
        assert_eq!(offset_of!(MotorCommand, stamps), 16);
        assert_eq!(offset_of!(MotorCommand, action), 80);
        assert_eq!(offset_of!(MotorCommand, reserved), 81);
        assert_eq!(size_of::<MotorCommand>(), 88);
    }

    #[test]
    fn every_action_round_trips_and_other_bytes_are_rejected() {
        for a in Action::ALL {
            let c = MotorCommand::new(1, 2, Timestamps::NONE, Some(a));
            assert_eq!(c.action as usize, a.index());
            assert_eq!(c.action(), Ok(Some(a)));
        }
        assert_eq!(
            MotorCommand::new(0, 0, Timestamps::NONE, None).action(),
            Ok(None)
        );
        assert_eq!(decode_action(8), Err(InvalidAction(8)));
        assert_eq!(decode_action(254), Err(InvalidAction(254)));
    }
}
