//! The bytes a message has on the wire: exactly its `#[repr(C)]` layout of
//! docs/messages.md, so a Zenoh client in any language decodes it with that page alone.

use pushq_messages::{
    GroundTruth, LearningStats, Message, MotorCommand, MotorReport, TrackedState,
};

/// A payload whose length is not its message's size.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("{service}: payload of {len} bytes, expected {expected} (docs/messages.md)")]
pub struct WrongSize {
    pub service: &'static str,
    pub len: usize,
    pub expected: usize,
}

/// A message that crosses the bridge as its own bytes.
///
/// # Safety
/// The implementer has no padding (every byte is a field, reserved ones included) and every
/// bit pattern of its size is a valid value (integers, floats and byte arrays only: the
/// action and outcome bytes are raw `u8`, checked by their readers).
pub unsafe trait Wire: Message {
    /// The size docs/messages.md gives.
    const SIZE: usize;

    fn to_wire(&self) -> &[u8] {
        // SAFETY: `Self` has no padding (trait contract), so all SIZE bytes are initialised.
        unsafe { core::slice::from_raw_parts((self as *const Self).cast::<u8>(), Self::SIZE) }
    }

    fn from_wire(bytes: &[u8]) -> Result<Self, WrongSize> {
        if bytes.len() != Self::SIZE {
            return Err(WrongSize {
                service: Self::SERVICE,
                len: bytes.len(),
                expected: Self::SIZE,
            });
        }
        // SAFETY: the length is checked, every bit pattern is valid (trait contract), and
        // `read_unaligned` does not need the buffer aligned.
        Ok(unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<Self>()) })
    }
}

// The sizes of docs/messages.md; a layout change fails to compile here.
const _: () = assert!(size_of::<TrackedState>() == 2672);
const _: () = assert!(size_of::<MotorCommand>() == 88);
const _: () = assert!(size_of::<MotorReport>() == 120);
const _: () = assert!(size_of::<LearningStats>() == 72);
const _: () = assert!(size_of::<GroundTruth>() == 2184);

// SAFETY (all five): #[repr(C)] structs of u64/u32/u8/f64 fields and arrays of them, laid
// out without gaps (docs/messages.md's offset tables, asserted in pushq-messages).
unsafe impl Wire for TrackedState {
    const SIZE: usize = 2672;
}
unsafe impl Wire for MotorCommand {
    const SIZE: usize = 88;
}
unsafe impl Wire for MotorReport {
    const SIZE: usize = 120;
}
unsafe impl Wire for LearningStats {
    const SIZE: usize = 72;
}
unsafe impl Wire for GroundTruth {
    const SIZE: usize = 2184;
}

#[cfg(test)]
mod tests {
    use super::*;
    use pushq_messages::{MotorOutcome, Timestamps};

    #[test]
    fn a_report_crosses_byte_for_byte_at_the_documented_offsets() {
        let stamps = Timestamps {
            captured: 11,
            acknowledged: 88,
            ..Timestamps::NONE
        };
        let cmd = MotorCommand::new(5, 6, stamps, None);
        let mut r = MotorReport::answering(&cmd, stamps, MotorOutcome::Completed);
        r.position_x_mm = 1.5;
        let bytes = r.to_wire();
        assert_eq!(bytes.len(), 120);
        assert_eq!(u64::from_le_bytes(bytes[0..8].try_into().unwrap()), 5);
        assert_eq!(u64::from_le_bytes(bytes[8..16].try_into().unwrap()), 6);
        assert_eq!(u64::from_le_bytes(bytes[16..24].try_into().unwrap()), 11);
        assert_eq!(f64::from_le_bytes(bytes[80..88].try_into().unwrap()), 1.5);
        assert_eq!(bytes[96], MotorOutcome::Completed as u8);
        assert_eq!(bytes[98], MotorCommand::STOP);
        let back = MotorReport::from_wire(bytes).unwrap();
        assert_eq!(back.to_wire(), bytes);
    }

    #[test]
    fn a_payload_of_another_size_is_refused_by_name() {
        let e = MotorCommand::from_wire(&[0; 87]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pushq/command: payload of 87 bytes, expected 88 (docs/messages.md)"
        );
    }
}
