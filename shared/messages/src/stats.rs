//! Learning progress published by the learner for monitors (a few times per second).

use iceoryx2::prelude::ZeroCopySend;

/// Published on `pushq/stats`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("pushq::LearningStats")]
pub struct LearningStats {
    /// Steps (an action the stage executed, and the state after its motion ended)
    /// since the learner started.
    pub steps: u64,
    /// Mean step reward over the last closed window of `window` steps; NaN until one has.
    pub avg_reward: f64,
    pub window: u64,
    /// Current exploration rate.
    pub epsilon: f64,
    /// `steps` when the Q table was last written to disk (0 = never).
    pub last_checkpoint_step: u64,
    /// CLOCK_MONOTONIC ns of that write (0 = never).
    pub last_checkpoint_ns: u64,
    /// 1 = table frozen (acting greedily without updates), 0 = learning.
    pub frozen: u8,
    /// Zero; makes the padding explicit for foreign clients.
    pub reserved: [u8; 7],
    /// Commands the motor (or sim) reported not executed (skipped, refused, stopped,
    /// alarm): never backed up as steps.
    pub not_executed: u64,
    /// Commands that got no report, or no end of motion, within the step timeout.
    pub unanswered: u64,
}

impl LearningStats {
    pub fn is_frozen(&self) -> bool {
        self.frozen != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(offset_of!(LearningStats, steps), 0);
        assert_eq!(offset_of!(LearningStats, avg_reward), 8);
        assert_eq!(offset_of!(LearningStats, window), 16);
        assert_eq!(offset_of!(LearningStats, epsilon), 24);
        assert_eq!(offset_of!(LearningStats, last_checkpoint_step), 32);
        assert_eq!(offset_of!(LearningStats, last_checkpoint_ns), 40);
        assert_eq!(offset_of!(LearningStats, frozen), 48);
        assert_eq!(offset_of!(LearningStats, not_executed), 56);
        assert_eq!(offset_of!(LearningStats, unanswered), 64);
        assert_eq!(size_of::<LearningStats>(), 72);
    }
}
