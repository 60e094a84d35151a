//! What the tracker saw in one frame: the tool and every ball, in pixels and plane
//! millimetres, as a fixed-size `#[repr(C)]` record (no heap in shared memory).

use iceoryx2::prelude::ZeroCopySend;

use crate::Timestamps;

/// Most balls one message can carry. The paper runs up to a few tens of balls
/// (N = 10 in Figs. 8–10); 64 leaves room for tracker false positives, keeps a
/// [`TrackedState`] at about 2.7 KiB, and lets per-ball flags elsewhere
/// ([`crate::GroundTruth::replaced`]) be one `u64` bitmask.
pub const MAX_BALLS: usize = 64;

/// A position seen in the image and the same position on the plane.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("pushq::TrackedPoint")]
pub struct TrackedPoint {
    /// Image coordinates (x right, y down), pixels, sub-pixel.
    pub px: [f64; 2],
    /// Plane coordinates (x right, y down, origin top-left of the plane), millimetres.
    pub mm: [f64; 2],
}

/// One tracked ball.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("pushq::TrackedBall")]
pub struct TrackedBall {
    /// Track identity, stable from frame to frame while the tracker can follow the ball.
    pub id: u32,
    /// `BALL_*` bits of [`TrackedState`] that concern this ball.
    pub flags: u32,
    pub px: [f64; 2],
    pub mm: [f64; 2],
}

/// Result of tracking one frame, published on `pushq/state`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("pushq::TrackedState")]
pub struct TrackedState {
    /// `FrameHeader::seq` of the frame this state was measured in.
    pub frame_seq: u64,
    pub stamps: Timestamps,
    /// `TOOL_FOUND | BALLS_MERGED | BALL_LOST` bits.
    pub flags: u32,
    /// Valid entries at the start of `balls`; never more than [`MAX_BALLS`].
    pub ball_count: u32,
    /// Meaningful only with [`TrackedState::TOOL_FOUND`].
    pub tool: TrackedPoint,
    pub balls: [TrackedBall; MAX_BALLS],
}

/// A ball that does not fit into a [`TrackedState`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("tracked state: more than {MAX_BALLS} balls (MAX_BALLS)")]
pub struct TooManyBalls;

impl TrackedState {
    /// The tool was found in this frame.
    pub const TOOL_FOUND: u32 = 1 << 0;
    /// At least one blob was taken for several touching balls (count is uncertain).
    pub const BALLS_MERGED: u32 = 1 << 1;
    /// A ball seen in the previous frame was not found in this one.
    pub const BALL_LOST: u32 = 1 << 2;

    /// An empty state for frame `frame_seq`: no tool, no balls.
    pub fn empty(frame_seq: u64, stamps: Timestamps) -> TrackedState {
        TrackedState {
            frame_seq,
            stamps,
            flags: 0,
            ball_count: 0,
            tool: TrackedPoint::default(),
            balls: [TrackedBall::default(); MAX_BALLS],
        }
    }

    /// The valid balls. A `ball_count` above [`MAX_BALLS`] (only a foreign writer can
    /// produce one) is clamped.
    pub fn balls(&self) -> &[TrackedBall] {
        &self.balls[..(self.ball_count as usize).min(MAX_BALLS)]
    }

    /// Appends a ball; refuses (and changes nothing) when [`MAX_BALLS`] are there.
    pub fn push_ball(&mut self, ball: TrackedBall) -> Result<(), TooManyBalls> {
        let n = self.ball_count as usize;
        if n >= MAX_BALLS {
            return Err(TooManyBalls);
        }
        self.balls[n] = ball;
        self.ball_count += 1;
        Ok(())
    }

    /// Removes all balls.
    pub fn clear_balls(&mut self) {
        self.ball_count = 0;
    }

    /// Sets the tool and the [`TrackedState::TOOL_FOUND`] bit.
    pub fn set_tool(&mut self, tool: TrackedPoint) {
        self.tool = tool;
        self.flags |= Self::TOOL_FOUND;
    }

    /// The tool, if it was found.
    pub fn tool(&self) -> Option<&TrackedPoint> {
        (self.flags & Self::TOOL_FOUND != 0).then_some(&self.tool)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(size_of::<TrackedPoint>(), 32);
        assert_eq!(size_of::<TrackedBall>(), 40);
        assert_eq!(offset_of!(TrackedBall, id), 0);
        assert_eq!(offset_of!(TrackedBall, flags), 4);
        assert_eq!(offset_of!(TrackedBall, px), 8);
        assert_eq!(offset_of!(TrackedBall, mm), 24);
        assert_eq!(offset_of!(TrackedState, frame_seq), 0);
        assert_eq!(offset_of!(TrackedState, stamps), 8);
        assert_eq!(offset_of!(TrackedState, flags), 72);
        assert_eq!(offset_of!(TrackedState, ball_count), 76);
        assert_eq!(offset_of!(TrackedState, tool), 80);
        assert_eq!(offset_of!(TrackedState, balls), 112);
        assert_eq!(size_of::<TrackedState>(), 112 + 40 * MAX_BALLS);
        assert_eq!(align_of::<TrackedState>(), 8);
    }

    #[test]
    fn push_refuses_beyond_max_and_balls_shows_only_valid_ones() {
        let mut s = TrackedState::empty(3, Timestamps::NONE);
        assert!(s.balls().is_empty());
        assert!(s.tool().is_none());
        for i in 0..MAX_BALLS as u32 {
            s.push_ball(TrackedBall {
                id: i,
                ..Default::default()
            })
            .unwrap();
        }
        assert_eq!(s.push_ball(TrackedBall::default()), Err(TooManyBalls));
        assert_eq!(s.balls().len(), MAX_BALLS);
        assert_eq!(s.balls()[MAX_BALLS - 1].id, MAX_BALLS as u32 - 1);
        s.ball_count = 1000;
        assert_eq!(s.balls().len(), MAX_BALLS);
        s.clear_balls();
        assert!(s.balls().is_empty());
        s.set_tool(TrackedPoint {
            px: [1.0, 2.0],
            mm: [3.0, 4.0],
        });
        assert_eq!(s.tool().unwrap().mm, [3.0, 4.0]);
    }
}
