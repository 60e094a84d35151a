//! What pushq knows of GRBL's queue, from what GRBL says: the planner blocks of the last
//! status report's `Bf:` plus each `ok` since (send-response leaves no line in flight,
//! and the firmware writes its answers in the order it acts), and the jogs acknowledged
//! but not yet seen finished, whose end-of-motion reports are owed.
//!
//! A block leaves GRBL's planner (and `Bf:` frees it) when its last step segment is
//! *prepared*, up to 5 × 10 ms before those steps run: `Bf:` tells the room for the
//! next line, not the end of a motion. Only `Idle` says the steps have ended, and only for
//! jogs already acknowledged: GRBL enters `Jog` before it answers a jog line's `ok`, and
//! pushq sends no `?` while a line waits for its answer, so a report read after an `ok`
//! was made after it. An `Idle` whose `Bf:` still shows planned blocks (no firmware sends
//! one) ends nothing.

use pushq_messages::monotonic_ns;

use super::{State, Status};
use crate::MotionEvent;

#[derive(Debug, Default)]
pub(super) struct Queue {
    /// Blocks in the planner: `capacity - Bf` at the last report plus the `ok`s since
    /// (a report without `Bf:` leaves the count as it was until Idle).
    blocks: usize,
    /// Jogs acknowledged whose end has not been seen.
    unfinished: usize,
    events: Vec<MotionEvent>,
}

impl Queue {
    /// A jog line's `ok`: one more block, one more motion to see finished.
    pub fn acknowledged(&mut self) {
        self.blocks += 1;
        self.unfinished += 1;
    }

    /// Any status report, in the order it was read.
    pub fn status(&mut self, s: &Status, capacity: usize) {
        if let Some(free) = s.free_blocks {
            self.blocks = capacity.saturating_sub(free as usize);
        }
        let planner_empty = s.free_blocks.is_none_or(|free| free as usize >= capacity);
        if s.state == State::Idle && planner_empty {
            self.blocks = 0;
            if self.unfinished > 0 {
                self.events.push(MotionEvent::AtRest {
                    jogs: self.unfinished,
                    at_ns: monotonic_ns(),
                    position: s.position,
                });
                self.unfinished = 0;
            }
        }
    }

    /// A stop, an alarm or a reset: whatever was queued will not finish as planned.
    pub fn abandon(&mut self) {
        self.blocks = 0;
        if self.unfinished > 0 {
            self.events.push(MotionEvent::Abandoned {
                jogs: self.unfinished,
            });
            self.unfinished = 0;
        }
    }

    pub fn blocks(&self) -> usize {
        self.blocks
    }

    pub fn unfinished(&self) -> usize {
        self.unfinished
    }

    pub fn take_events(&mut self) -> Vec<MotionEvent> {
        std::mem::take(&mut self.events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(state: State, free: Option<u32>) -> Status {
        Status {
            state,
            position: None,
            free_blocks: free,
            hold_complete: false,
            feed: None,
        }
    }

    #[test]
    fn blocks_follow_bf_and_oks_and_idle_finishes_the_jogs() {
        let mut q = Queue::default();
        q.acknowledged();
        q.acknowledged();
        assert_eq!(q.blocks(), 2);
        // Bf: 14 of 15 free: one block left (the other's segments are prepared).
        q.status(&status(State::Jog, Some(14)), 15);
        assert_eq!((q.blocks(), q.unfinished()), (1, 2));
        assert!(
            q.take_events().is_empty(),
            "a freed block is no end of motion"
        );
        q.status(&status(State::Idle, Some(15)), 15);
        assert!(matches!(
            q.take_events()[..],
            [MotionEvent::AtRest { jogs: 2, .. }]
        ));
        q.acknowledged();
        q.abandon();
        assert!(matches!(
            q.take_events()[..],
            [MotionEvent::Abandoned { jogs: 1 }]
        ));
        assert_eq!(q.blocks(), 0);
    }

    #[test]
    fn no_jog_is_completed_before_its_ok_nor_by_an_idle_with_blocks_planned() {
        let mut q = Queue::default();
        q.acknowledged();
        // Idle read while the second jog's line waits for its ok: only the first ended.
        q.status(&status(State::Idle, Some(15)), 15);
        assert!(matches!(
            q.take_events()[..],
            [MotionEvent::AtRest { jogs: 1, .. }]
        ));
        q.acknowledged();
        assert_eq!((q.blocks(), q.unfinished()), (1, 1));
        // An Idle that still counts a planned block is no end of motion.
        q.status(&status(State::Idle, Some(14)), 15);
        assert!(q.take_events().is_empty());
        assert_eq!(q.unfinished(), 1);
        // Nor is a Jog report with every block free (the last one's steps still run).
        q.status(&status(State::Jog, Some(15)), 15);
        assert!(q.take_events().is_empty());
        q.status(&status(State::Idle, None), 15);
        assert!(matches!(
            q.take_events()[..],
            [MotionEvent::AtRest { jogs: 1, .. }]
        ));
        assert_eq!(q.unfinished(), 0);
    }
}
