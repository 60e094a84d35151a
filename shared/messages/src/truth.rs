//! Ground truth of the simulated world per frame, for evaluating the tracker and the
//! learner against what really happened. Only `pushq-sim` publishes it.

use iceoryx2::prelude::ZeroCopySend;

use crate::{MAX_BALLS, Timestamps};

/// Published on `pushq/truth`, one per frame, with the frame's `seq` and stamps.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("pushq::GroundTruth")]
pub struct GroundTruth {
    pub frame_seq: u64,
    pub stamps: Timestamps,
    /// Bit `i` set: ball `i` left the plane since the previous frame and was put back at
    /// a random position.
    pub replaced: u64,
    pub magnet_mm: [f64; 2],
    pub tool_mm: [f64; 2],
    pub tool_px: [f64; 2],
    /// Valid entries of `balls_mm` / `balls_px`.
    pub ball_count: u32,
    /// Zero; makes the padding before the arrays explicit for foreign clients.
    pub reserved: u32,
    pub balls_mm: [[f64; 2]; MAX_BALLS],
    pub balls_px: [[f64; 2]; MAX_BALLS],
}

impl GroundTruth {
    pub fn empty(frame_seq: u64, stamps: Timestamps) -> GroundTruth {
        GroundTruth {
            frame_seq,
            stamps,
            replaced: 0,
            magnet_mm: [0.0; 2],
            tool_mm: [0.0; 2],
            tool_px: [0.0; 2],
            ball_count: 0,
            reserved: 0,
            balls_mm: [[0.0; 2]; MAX_BALLS],
            balls_px: [[0.0; 2]; MAX_BALLS],
        }
    }

    fn count(&self) -> usize {
        (self.ball_count as usize).min(MAX_BALLS)
    }

    /// Valid ball positions in millimetres.
    pub fn balls_mm(&self) -> &[[f64; 2]] {
        &self.balls_mm[..self.count()]
    }

    /// Valid ball positions in pixels.
    pub fn balls_px(&self) -> &[[f64; 2]] {
        &self.balls_px[..self.count()]
    }

    /// Whether ball `i` was re-placed before this frame.
    pub fn was_replaced(&self, i: usize) -> bool {
        i < MAX_BALLS && self.replaced & (1 << i) != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(offset_of!(GroundTruth, frame_seq), 0);
        assert_eq!(offset_of!(GroundTruth, stamps), 8);
        assert_eq!(offset_of!(GroundTruth, replaced), 72);
        assert_eq!(offset_of!(GroundTruth, magnet_mm), 80);
        assert_eq!(offset_of!(GroundTruth, tool_mm), 96);
        assert_eq!(offset_of!(GroundTruth, tool_px), 112);
        assert_eq!(offset_of!(GroundTruth, ball_count), 128);
        assert_eq!(offset_of!(GroundTruth, reserved), 132);
        assert_eq!(offset_of!(GroundTruth, balls_mm), 136);
        assert_eq!(offset_of!(GroundTruth, balls_px), 136 + 16 * MAX_BALLS);
        assert_eq!(size_of::<GroundTruth>(), 136 + 32 * MAX_BALLS);
    }

    #[test]
    fn accessors_respect_count_and_bits() {
        let mut t = GroundTruth::empty(0, Timestamps::NONE);
        t.ball_count = 2;
        t.balls_mm[1] = [5.0, 6.0];
        t.replaced = 0b10;
        assert_eq!(t.balls_mm(), &[[0.0, 0.0], [5.0, 6.0]]);
        assert_eq!(t.balls_px().len(), 2);
        assert!(t.was_replaced(1));
        assert!(!t.was_replaced(0));
        assert!(!t.was_replaced(64));
    }
}
