//! The per-frame latency trail: one CLOCK_MONOTONIC stamp per pipeline stage, copied
//! forward from frame to state to command so any process can measure any stage.

use iceoryx2::prelude::ZeroCopySend;

/// When a frame (and everything caused by it) passed each stage, in nanoseconds of
/// [`crate::monotonic_ns`]. `0` means "stage not reached (yet)". Each process copies
/// the stamps of the message it reacts to into the message it publishes and fills in
/// its own stages.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("pushq::Timestamps")]
pub struct Timestamps {
    /// Exposure end (camera driver time) or render time (sim).
    pub captured: u64,
    pub tracker_received: u64,
    pub tracker_published: u64,
    pub learner_received: u64,
    pub learner_published: u64,
    pub motor_received: u64,
    /// The motor's jog line left for the serial device.
    pub serial_written: u64,
    /// The controller confirmed the move (GRBL `ok`).
    pub acknowledged: u64,
}

impl Timestamps {
    /// No stage reached.
    pub const NONE: Timestamps = Timestamps {
        captured: 0,
        tracker_received: 0,
        tracker_published: 0,
        learner_received: 0,
        learner_published: 0,
        motor_received: 0,
        serial_written: 0,
        acknowledged: 0,
    };

    /// Stamps with only `captured` set.
    pub const fn captured_at(ns: u64) -> Timestamps {
        Timestamps {
            captured: ns,
            ..Timestamps::NONE
        }
    }

    /// Nanoseconds from stage `from` to stage `to`, if both were reached and in order.
    pub fn span(from: u64, to: u64) -> Option<u64> {
        (from != 0 && to != 0 && to >= from).then(|| to - from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(size_of::<Timestamps>(), 64);
        assert_eq!(offset_of!(Timestamps, captured), 0);
        assert_eq!(offset_of!(Timestamps, tracker_received), 8);
        assert_eq!(offset_of!(Timestamps, tracker_published), 16);
        assert_eq!(offset_of!(Timestamps, learner_received), 24);
        assert_eq!(offset_of!(Timestamps, learner_published), 32);
        assert_eq!(offset_of!(Timestamps, motor_received), 40);
        assert_eq!(offset_of!(Timestamps, serial_written), 48);
        assert_eq!(offset_of!(Timestamps, acknowledged), 56);
    }

    #[test]
    fn span_needs_both_stages() {
        let s = Timestamps {
            tracker_received: 15,
            ..Timestamps::captured_at(10)
        };
        assert_eq!(Timestamps::span(s.captured, s.tracker_received), Some(5));
        assert_eq!(Timestamps::span(s.captured, s.tracker_published), None);
        assert_eq!(Timestamps::span(s.tracker_received, s.captured), None);
    }
}
