//! Identity linking: each frame's balls are matched to the previous tracks by global greedy
//! nearest-neighbour pairing (closest pairs first, within a maximum jump), which is what the
//! Hungarian method gives whenever balls move less than half their spacing between frames.

use crate::result::{BallId, Flags, TrackedBall};
use nalgebra::Point2;

#[derive(Clone, Copy, Debug)]
struct Track {
    id: BallId,
    mm: Point2<f64>,
    /// Frames since last seen (0: seen in the latest frame).
    missed: u32,
    at_edge: bool,
}

pub(crate) struct Linker {
    tracks: Vec<Track>,
    next_id: u32,
    max_jump_mm: f64,
    keep_lost_frames: u32,
    pairs: Vec<(f64, u32, u32)>,
    track_taken: Vec<bool>,
    ball_taken: Vec<bool>,
}

impl Linker {
    pub fn new(max_jump_mm: f64, keep_lost_frames: u32) -> Linker {
        Linker {
            tracks: Vec::new(),
            next_id: 0,
            max_jump_mm,
            keep_lost_frames,
            pairs: Vec::new(),
            track_taken: Vec::new(),
            ball_taken: Vec::new(),
        }
    }

    /// Last known plane positions of tracks that may still be matched (for seeding blob splits).
    pub fn recent_positions(&self) -> impl Iterator<Item = Point2<f64>> + '_ {
        self.tracks.iter().map(|t| t.mm)
    }

    /// Gives every ball in `balls` (positions set, ids ignored) an identity, flagging new ones;
    /// pushes identities seen last frame but not now into `lost`. Returns whether any was lost.
    pub fn link(&mut self, balls: &mut [TrackedBall], lost: &mut Vec<BallId>) -> bool {
        self.pairs.clear();
        let max2 = self.max_jump_mm * self.max_jump_mm;
        for (ti, t) in self.tracks.iter().enumerate() {
            for (bi, b) in balls.iter().enumerate() {
                let d2 = (b.mm - t.mm).norm_squared();
                if d2 <= max2 {
                    self.pairs.push((d2, ti as u32, bi as u32));
                }
            }
        }
        self.pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        self.track_taken.clear();
        self.track_taken.resize(self.tracks.len(), false);
        self.ball_taken.clear();
        self.ball_taken.resize(balls.len(), false);
        for &(_, ti, bi) in &self.pairs {
            let (ti, bi) = (ti as usize, bi as usize);
            if self.track_taken[ti] || self.ball_taken[bi] {
                continue;
            }
            self.track_taken[ti] = true;
            self.ball_taken[bi] = true;
            let t = &mut self.tracks[ti];
            balls[bi].id = t.id;
            t.mm = balls[bi].mm;
            t.missed = 0;
            t.at_edge = balls[bi].flags.contains(Flags::AT_EDGE);
        }
        let mut any_lost = false;
        for (t, &taken) in self.tracks.iter_mut().zip(&self.track_taken) {
            if !taken {
                if t.missed == 0 {
                    lost.push(t.id);
                    any_lost = true;
                }
                t.missed += 1;
            }
        }
        let keep = self.keep_lost_frames;
        self.tracks
            .retain(|t| t.missed == 0 || (!t.at_edge && t.missed <= keep));
        for (b, &taken) in balls.iter_mut().zip(&self.ball_taken) {
            if !taken {
                b.id = BallId(self.next_id);
                self.next_id = self.next_id.wrapping_add(1);
                b.flags.insert(Flags::NEW);
                self.tracks.push(Track {
                    id: b.id,
                    mm: b.mm,
                    missed: 0,
                    at_edge: b.flags.contains(Flags::AT_EDGE),
                });
            }
        }
        any_lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ball(x: f64, y: f64) -> TrackedBall {
        TrackedBall {
            id: BallId(u32::MAX),
            px: Point2::origin(),
            mm: Point2::new(x, y),
            flags: Flags::empty(),
            blob_count: 1,
        }
    }

    #[test]
    fn ids_follow_motion_and_new_balls_get_new_ids() {
        let mut l = Linker::new(3.0, 2);
        let mut lost = Vec::new();
        let mut f = vec![ball(10.0, 10.0), ball(20.0, 10.0)];
        l.link(&mut f, &mut lost);
        assert_eq!((f[0].id, f[1].id), (BallId(0), BallId(1)));
        assert!(f.iter().all(|b| b.flags.contains(Flags::NEW)));
        // Order swapped, both moved, one more ball far away.
        let mut g = vec![ball(21.0, 11.0), ball(11.5, 9.0), ball(60.0, 60.0)];
        assert!(!l.link(&mut g, &mut lost));
        assert_eq!(
            (g[0].id, g[1].id, g[2].id),
            (BallId(1), BallId(0), BallId(2))
        );
        assert!(!g[0].flags.contains(Flags::NEW) && g[2].flags.contains(Flags::NEW));
    }

    #[test]
    fn closest_pair_wins_and_lost_ids_come_back_within_the_keep_window() {
        let mut l = Linker::new(3.0, 2);
        let mut lost = Vec::new();
        l.link(&mut [ball(10.0, 10.0), ball(13.0, 10.0)], &mut lost);
        // One blob between them, nearer to ball 1: ball 1 keeps it, ball 0 is lost.
        let mut g = vec![ball(12.0, 10.0)];
        assert!(l.link(&mut g, &mut lost));
        assert_eq!(g[0].id, BallId(1));
        assert_eq!(lost, vec![BallId(0)]);
        lost.clear();
        let mut h = vec![ball(12.0, 10.0), ball(9.5, 10.0)];
        assert!(!l.link(&mut h, &mut lost));
        assert_eq!((h[0].id, h[1].id), (BallId(1), BallId(0)));
    }

    #[test]
    fn a_ball_gone_at_the_edge_reappearing_elsewhere_gets_a_new_id() {
        let mut l = Linker::new(3.0, 5);
        let mut lost = Vec::new();
        let mut f = vec![ball(140.0, 50.0)];
        f[0].flags.insert(Flags::AT_EDGE);
        l.link(&mut f, &mut lost);
        assert!(l.link(&mut [], &mut lost));
        let mut g = vec![ball(139.0, 50.0)];
        l.link(&mut g, &mut lost);
        assert_eq!(
            g[0].id,
            BallId(1),
            "a track lost at the border is not revived"
        );
    }
}
