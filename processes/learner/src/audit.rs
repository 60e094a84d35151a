//! `run --audit-truth` (sim only): every backup the online learner makes, set beside the
//! one the sim's ground truth gives as the headless trainer would make it, counted by kind
//! of disagreement and logged every 10,000 steps: what tracking changes, apart from learning.

use pushq_learning::{Grid, QTable, RewardRule, StateIndex, Transition, left_over_edge};
use pushq_messages::{GroundTruth, MAX_BALLS, TrackedBall, TrackedPoint, TrackedState};
use pushq_world::{Point, WorldConfig};
use std::collections::VecDeque;
use tracing::{info, warn};

/// Tracked balls farther than this from every true ball are counted, not compared.
const MATCH_MM: f64 = 1.0;
/// Examples of paid-but-not-earned backups logged per report.
const EXAMPLES: u64 = 3;
/// Chebyshev distance in cells from the tool beyond which a ball counts as far.
const FAR_CELLS: i32 = 60;
/// No honest backup of a far ball has a target above this (values fall as γ^distance).
const FAR_TARGET: f64 = 1e-3;

#[derive(Default, Debug)]
struct Counts {
    steps: u64,
    /// Steps spanning more than one frame (every step whose motion outlasts a frame).
    gaps: u64,
    /// Steps backed up although the magnet did not move: a command the stage did not
    /// execute, learnt from as if it had (0 is the rule).
    not_applied: u64,
    /// Steps in which the magnet moved, but not along the action chosen.
    wrong_direction: u64,
    /// Steps whose tracked tool is in another cell than the true one.
    tool_cell: u64,
    backups: u64,
    unmatched: u64,
    /// Paid 1 where the truth earns 0, and the reverse.
    paid_not_earned: u64,
    earned_not_paid: u64,
    next_differs: u64,
    /// Of those: within 8 cells of the tool (where pushes happen), and the tracked
    /// ball more than 0.2 mm from the true one.
    next_differs_near_tool: u64,
    next_differs_err: u64,
    /// Sum over backups of max q(tracked next) − max q(true next): the bootstrap's bias.
    bootstrap_bias: f64,
    /// The truth re-placed the ball; the learner ended its episode, or did not.
    replaced_ended: u64,
    replaced_went_on: u64,
    /// The learner ended an episode the truth did not end.
    ended_not_replaced: u64,
    /// Backups of a ball far from the tool (≥ FAR_CELLS) whose target exceeds any value
    /// the far field can hold (FAR_TARGET): what would seed the far field with noise.
    far_injections: u64,
    /// Steps paid by the learner and by the truth.
    step_paid: u64,
    step_earned: u64,
}

pub struct Audit {
    grid: Grid,
    gamma: f64,
    reward: RewardRule,
    world: WorldConfig,
    truths: VecDeque<GroundTruth>,
    last_seq: Option<u64>,
    counts: Counts,
    every: u64,
    /// `--learn-from-truth`: the id given to each true ball, new after a re-placement.
    ids: Vec<u32>,
    next_id: u32,
    action: Option<pushq_world::Action>,
    /// The action of the step being compared (the one chosen at its first state).
    action_of_step: Option<pushq_world::Action>,
    /// The tracked tool of the last observed state.
    last_tool: Option<Point>,
}

impl Audit {
    pub fn new(
        grid: Grid,
        reward: RewardRule,
        gamma: f64,
        world: &WorldConfig,
        every: u64,
    ) -> Audit {
        Audit {
            gamma,
            grid,
            reward,
            world: world.clone(),
            truths: VecDeque::new(),
            last_seq: None,
            counts: Counts::default(),
            every,
            ids: Vec::new(),
            next_id: 0,
            action: None,
            action_of_step: None,
            last_tool: None,
        }
    }

    pub fn push_truth(&mut self, t: &GroundTruth) {
        self.truths.push_back(*t);
        while self.truths.len() > 64 {
            self.truths.pop_front();
        }
    }

    /// The truth of `s`'s frame dressed as a tracked state (unchanged if none came).
    pub fn as_tracked(&mut self, s: &TrackedState) -> TrackedState {
        let Some(t) = self.truth(s.frame_seq) else {
            return *s;
        };
        let mut out = TrackedState::empty(s.frame_seq, s.stamps);
        out.set_tool(TrackedPoint {
            px: t.tool_px,
            mm: t.tool_mm,
        });
        for (i, b) in t.balls_mm().iter().enumerate().take(MAX_BALLS) {
            if i >= self.ids.len() {
                self.ids.push(self.next_id);
                self.next_id += 1;
            } else if t.was_replaced(i) {
                self.ids[i] = self.next_id;
                self.next_id += 1;
            }
            let _ = out.push_ball(TrackedBall {
                id: self.ids[i],
                flags: 0,
                px: t.balls_px[i],
                mm: *b,
            });
        }
        out
    }

    pub fn has_truth(&self, seq: u64) -> bool {
        self.truth(seq).is_some()
    }

    fn truth(&self, seq: u64) -> Option<GroundTruth> {
        self.truths
            .iter()
            .rev()
            .find(|t| t.frame_seq == seq)
            .copied()
    }

    /// The learner has just observed `s` and made `backups` for the step that led to it.
    pub fn observe(
        &mut self,
        s: &TrackedState,
        backups: &[Transition],
        table: &QTable,
        chosen: Option<pushq_world::Action>,
    ) {
        let last = self.last_seq.replace(s.frame_seq);
        let last_tool = std::mem::replace(
            &mut self.last_tool,
            s.tool().map(|t| Point::new(t.mm[0], t.mm[1])),
        );
        let action = std::mem::replace(&mut self.action, chosen);
        self.action_of_step = action;
        if let (Some(a), Some(last)) = (action, last)
            && let (Some(tp), Some(tc)) = (self.truth(last), self.truth(s.frame_seq))
        {
            let d = pushq_world::Vector::new(
                tc.magnet_mm[0] - tp.magnet_mm[0],
                tc.magnet_mm[1] - tp.magnet_mm[1],
            );
            let dir = a.direction();
            // Moved, but against or across the direction asked for (clamping only shortens).
            let off = |d: f64, dir: f64| d * dir < -1e-9 || (dir == 0.0 && d.abs() > 1e-9);
            if d.norm() > 1e-9 && (off(d.x, dir.x) || off(d.y, dir.y)) {
                self.counts.wrong_direction += 1;
            }
        }
        if let (Some(last), Some(tool), false) = (last, s.tool(), backups.is_empty())
            && let (Some(tp), Some(tc)) = (self.truth(last), self.truth(s.frame_seq))
        {
            self.compare(last, s, (last_tool, tool), backups, (&tp, &tc), table);
        }
        if self.counts.steps >= self.every {
            info!(counts = ?self.counts, "audit: online backups vs the truth's");
            self.counts = Counts::default();
        }
    }

    /// At the end of a run: the steps since the last report, so a run shorter than a
    /// report's steps is audited too.
    pub fn finish(&self) {
        if self.counts.steps > 0 {
            info!(counts = ?self.counts, "audit: online backups vs the truth's (the run's last steps)");
        }
    }

    fn compare(
        &mut self,
        last: u64,
        s: &TrackedState,
        (last_tool, tool): (Option<Point>, &TrackedPoint),
        backups: &[Transition],
        (tp, tc): (&GroundTruth, &GroundTruth),
        table: &QTable,
    ) {
        let tool = Point::new(tool.mm[0], tool.mm[1]);
        let pt = |xy: [f64; 2]| Point::new(xy[0], xy[1]);
        let c = &mut self.counts;
        c.steps += 1;
        c.gaps += u64::from(s.frame_seq != last + 1);
        // Not applied: the magnet stayed put where the action could have moved it (a
        // step against the travel limit moves nothing and is honestly executed).
        if let Some(a) = self.action_of_step {
            let from = pt(tp.magnet_mm);
            let could = pushq_world::clamp_to_magnet_range(
                &self.world,
                from + a.direction() * self.world.step.get(),
            );
            let stayed = (pt(tc.magnet_mm) - from).norm() < 1e-9;
            if stayed && (could - from).norm() > 1e-9 {
                c.not_applied += 1;
                // Rare and the rule is 0: each one is logged with what it needs to be traced.
                warn!(
                    action = ?a,
                    from_frame = last,
                    to_frame = s.frame_seq,
                    from_captured_ns = tp.stamps.captured,
                    to_captured_ns = tc.stamps.captured,
                    magnet_mm = ?tp.magnet_mm,
                    "audit: a step backed up although the magnet did not move"
                );
            }
        }
        let true_tool = self.grid.cell(pt(tc.tool_mm));
        c.tool_cell += u64::from(self.grid.cell(tool) != true_tool);
        // A step can span frames: a ball re-placed in any of them was re-placed in it.
        let replaced = self
            .truths
            .iter()
            .filter(|t| t.frame_seq > last && t.frame_seq <= s.frame_seq)
            .fold(0u64, |m, t| m | t.replaced);
        let (mut paid, mut earned) = (0.0f64, 0.0f64);
        for t in backups {
            let c = &mut self.counts;
            c.backups += 1;
            let Some((i, d)) = nearest(tp.balls_mm(), t.before) else {
                continue;
            };
            if d > MATCH_MM {
                c.unmatched += 1;
                continue;
            }
            paid = paid.max(t.reward);
            let before = pt(tp.balls_mm()[i]);
            if replaced & (1 << i) != 0 {
                let e = if left_over_edge(&self.world, before) == Some(true) {
                    1.0
                } else {
                    0.0
                };
                earned = earned.max(e);
                match t.next {
                    None => c.replaced_ended += 1,
                    Some(_) => c.replaced_went_on += 1,
                }
                continue;
            }
            let after = pt(tc.balls_mm()[i]);
            let e = self.reward.reward(&self.grid, before, after);
            earned = earned.max(e);
            let Some(next) = t.next else {
                c.ended_not_replaced += 1;
                continue;
            };
            if t.reward > e {
                c.paid_not_earned += 1;
                if c.paid_not_earned <= EXAMPLES {
                    let seen = s.balls().iter().find(|b| b.id == t.id).map(|b| b.mm);
                    info!(
                        "audit: paid, not earned: ball {} seen {:?} -> {seen:?}, true {:?} -> {:?}",
                        t.id, t.before, before, after
                    );
                }
            } else if t.reward < e {
                c.earned_not_paid += 1;
            }
            let true_next = self.grid.state_from_tool_cell(after, true_tool);
            let v = |s: StateIndex| table.row(s).iter().copied().fold(f64::MIN, f64::max);
            if let Some(lt) = last_tool {
                let (bx, by) = self.grid.cell(t.before);
                let (lx, ly) = self.grid.cell(lt);
                let target = t.reward + self.gamma * v(next);
                if (bx - lx).abs().max((by - ly).abs()) >= FAR_CELLS && target > FAR_TARGET {
                    c.far_injections += 1;
                    if c.far_injections <= EXAMPLES {
                        let seen = s.balls().iter().find(|b| b.id == t.id).map(|b| b.mm);
                        info!(
                            "audit: far-field injection: ball {} paid {} seen {:?} -> {seen:?}, true {:?} -> {:?}; tool seen {:?} -> {:?}; target {target:.3e}, true next's value {:.3e}",
                            t.id,
                            t.reward,
                            t.before,
                            before,
                            after,
                            lt,
                            tool,
                            v(true_next)
                        );
                    }
                }
            }
            c.bootstrap_bias += v(next) - v(true_next);
            if next != true_next {
                c.next_differs += 1;
                let (tx, ty) = self.grid.cell(after);
                if (tx - true_tool.0).abs() <= 8 && (ty - true_tool.1).abs() <= 8 {
                    c.next_differs_near_tool += 1;
                }
                if let Some(seen) = s.balls().iter().find(|b| b.id == t.id)
                    && (pt(seen.mm) - after).norm() > 0.2
                {
                    c.next_differs_err += 1;
                }
            }
        }
        let c = &mut self.counts;
        c.step_paid += paid as u64;
        c.step_earned += earned as u64;
    }
}

fn nearest(balls: &[[f64; 2]], at: Point) -> Option<(usize, f64)> {
    balls
        .iter()
        .enumerate()
        .map(|(i, b)| (i, (Point::new(b[0], b[1]) - at).norm()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}
