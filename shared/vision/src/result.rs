//! What one `Tracker::track` call reports: the tool, the balls with identities, and flags. The
//! flag bits for the tool, merging and loss equal `pushq_messages::TrackedState`'s.

use nalgebra::Point2;
use std::fmt;

/// Bit set of tracking conditions, for a whole frame or for one ball.
#[derive(Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct Flags(pub u32);

impl Flags {
    /// Frame: the tool was found.
    pub const TOOL_FOUND: Flags = Flags(1 << 0);
    /// Frame: some blob held several touching balls. Ball: it came from such a blob, so its
    /// position is a split estimate, less precise than a lone ball's.
    pub const BALLS_MERGED: Flags = Flags(1 << 1);
    /// Frame: a ball seen in the previous frame was not found in this one.
    pub const BALL_LOST: Flags = Flags(1 << 2);
    /// Ball: its blob touches the image border (partly out of view; centroid biased inwards).
    pub const AT_EDGE: Flags = Flags(1 << 8);
    /// Ball: its identity is new in this frame.
    pub const NEW: Flags = Flags(1 << 9);

    pub const fn empty() -> Flags {
        Flags(0)
    }

    pub const fn bits(self) -> u32 {
        self.0
    }

    pub const fn contains(self, other: Flags) -> bool {
        self.0 & other.0 == other.0
    }

    pub fn insert(&mut self, other: Flags) {
        self.0 |= other.0;
    }
}

impl std::ops::BitOr for Flags {
    type Output = Flags;
    fn bitor(self, rhs: Flags) -> Flags {
        Flags(self.0 | rhs.0)
    }
}

impl fmt::Debug for Flags {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names = [
            (Flags::TOOL_FOUND, "TOOL_FOUND"),
            (Flags::BALLS_MERGED, "BALLS_MERGED"),
            (Flags::BALL_LOST, "BALL_LOST"),
            (Flags::AT_EDGE, "AT_EDGE"),
            (Flags::NEW, "NEW"),
        ];
        let mut list = f.debug_set();
        for (flag, name) in names {
            if self.contains(flag) {
                list.entry(&format_args!("{name}"));
            }
        }
        list.finish()
    }
}

/// A ball identity, stable while the tracker can follow the ball.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BallId(pub u32);

/// A found object: sub-pixel image position (see `pushq_camera::model` for the convention), the
/// same position on the plane, and its area.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackedBlob {
    pub px: Point2<f64>,
    pub mm: Point2<f64>,
    /// Pixels at or beyond the object's threshold (≈ its area in square pixels).
    pub area_px: f64,
}

/// One ball.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackedBall {
    pub id: BallId,
    pub px: Point2<f64>,
    pub mm: Point2<f64>,
    /// `BALLS_MERGED`, `AT_EDGE`, `NEW`.
    pub flags: Flags,
    /// How many balls the blob this ball came from held, estimated from its area (1 when alone).
    pub blob_count: u8,
}

/// Everything found in one frame. Owned by the `Tracker`, which reuses its allocations.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackResult {
    pub tool: Option<TrackedBlob>,
    /// Sorted by identity.
    pub balls: Vec<TrackedBall>,
    /// `TOOL_FOUND`, `BALLS_MERGED`, `BALL_LOST`.
    pub flags: Flags,
    /// Identities seen in the previous frame but not in this one.
    pub lost: Vec<BallId>,
}

/// What one frame looked like to the tracker: the background it measured, the thresholds it
/// derived, the contrasts it found and how many candidates of each kind. Contrasts and
/// thresholds are fractions of the local background (negative: darker).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Diagnostics {
    /// Typical (median block) background level, grey.
    pub background: f64,
    /// Lowest and highest block level: the lighting's spread over the frame.
    pub background_range: (f64, f64),
    /// Background noise, standard deviation in grey levels.
    pub noise_sigma: f64,
    /// Background blocks mostly covered by objects (replaced by their neighbours').
    pub repaired_blocks: usize,
    /// Detection thresholds used, as contrasts.
    pub ball_threshold: f64,
    pub tool_threshold: f64,
    pub detect_scale: usize,
    /// Measured mean contrast of lone balls (`None`: no lone ball to measure).
    pub ball_contrast: Option<f64>,
    /// Measured mean contrast of the tool.
    pub tool_contrast: Option<f64>,
    /// Dark blobs found, and how many had the tool's size.
    pub dark_candidates: usize,
    pub tool_candidates: usize,
    /// Light blobs found, of them smaller than a ball's minimum and larger than one ball.
    pub light_candidates: usize,
    pub small_candidates: usize,
    pub merged_candidates: usize,
}
