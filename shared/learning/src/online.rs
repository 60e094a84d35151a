//! Learning from what the camera sees: each tracked frame is one step. Balls are matched
//! across frames by the tracker's ids; their observed displacement is the reward, so
//! the same table learns on the sim pipeline and on the rig.

use crate::{Agent, CurvePoint, Grid, RewardRule, RewardWindow, StateIndex};
use pushq_world::{Action, Millimetres, Point, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// How observations become rewards.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineConfig {
    /// Observed motion shorter than this is tracking noise, not a push. The tracker's
    /// centroids are good to ≈0.04 mm (0.2 px); a push moves a ball about a step (1.5 mm).
    pub min_motion: Millimetres,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        OnlineConfig {
            min_motion: Millimetres(0.15),
        }
    }
}

/// One tracked ball: the tracker's stable id and its position on the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeenBall {
    pub id: u32,
    pub at: Point,
}

struct Previous {
    action: Action,
    balls: Vec<(SeenBall, StateIndex)>,
}

/// The agent acting on observations, one step per frame.
pub struct OnlineLearner {
    agent: Agent,
    grid: Grid,
    reward: RewardRule,
    config: OnlineConfig,
    world: WorldConfig,
    rng: Pcg64Mcg,
    learning: bool,
    previous: Option<Previous>,
    window: RewardWindow,
    steps: u64,
    states: Vec<StateIndex>,
}

impl OnlineLearner {
    pub fn new(
        agent: Agent,
        grid: Grid,
        reward: RewardRule,
        config: OnlineConfig,
        world: WorldConfig,
        window: u64,
        seed: u64,
    ) -> OnlineLearner {
        OnlineLearner {
            agent,
            grid,
            reward,
            config,
            world,
            rng: Pcg64Mcg::seed_from_u64(seed),
            learning: true,
            previous: None,
            window: RewardWindow::new(window),
            steps: 0,
            states: Vec::new(),
        }
    }

    /// Frozen: act on the table, never change it.
    pub fn set_learning(&mut self, on: bool) {
        self.learning = on;
    }

    pub fn is_learning(&self) -> bool {
        self.learning
    }

    /// Backs up the last action's outcome for every ball seen before and now, then
    /// chooses the next action. Returns the action and, when it closes one, the window.
    pub fn observe(&mut self, tool: Point, balls: &[SeenBall]) -> (Action, Option<CurvePoint>) {
        let tool_cell = self.grid.cell(tool);
        self.states.clear();
        self.states.extend(
            balls
                .iter()
                .map(|b| self.grid.state_from_tool_cell(b.at, tool_cell)),
        );

        let mut point = None;
        // The previous step's list is refilled below: no allocation per frame.
        let mut kept = Vec::new();
        if let Some(prev) = self.previous.take() {
            let mut step_reward: f64 = 0.0;
            for &(before, s) in &prev.balls {
                let now = balls.iter().position(|b| b.id == before.id);
                let (r, next) = match now {
                    Some(k) => (
                        self.reward_for(before.at, balls[k].at),
                        Some(self.states[k]),
                    ),
                    // Gone: pushed over an edge (its episode ends there), or lost by the
                    // tracker mid-plane (then nothing is known: no backup).
                    None => match self.left_over_edge(before.at) {
                        Some(right) => (if right { 1.0 } else { 0.0 }, None),
                        None => continue,
                    },
                };
                step_reward = step_reward.max(r);
                if self.learning {
                    self.agent.backup(s, prev.action, r, next);
                }
            }
            self.steps += 1;
            point = self.window.push(step_reward);
            kept = prev.balls;
        }

        let action = self.agent.act(&self.states, &mut self.rng);
        kept.clear();
        kept.extend(balls.iter().copied().zip(self.states.iter().copied()));
        self.previous = Some(Previous {
            action,
            balls: kept,
        });
        (action, point)
    }

    /// Forgets the last observation (the tool was lost, or the loop paused), so that
    /// no transition spans the gap.
    pub fn interrupt(&mut self) {
        self.previous = None;
    }

    fn reward_for(&self, before: Point, after: Point) -> f64 {
        if (after - before).norm() < self.config.min_motion.0 {
            0.0
        } else {
            self.reward.reward(&self.grid, before, after)
        }
    }

    /// `Some(true)` for a ball last seen close to the right edge, `Some(false)` near
    /// another edge, `None` mid-plane.
    fn left_over_edge(&self, p: Point) -> Option<bool> {
        let margin = self.world.ball_diameter.0 + self.world.step.0 * std::f64::consts::SQRT_2;
        if p.x > self.world.width.0 - margin {
            Some(true)
        } else if p.x < margin || p.y < margin || p.y > self.world.height.0 - margin {
            Some(false)
        } else {
            None
        }
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn last_point(&self) -> Option<CurvePoint> {
        self.window.last()
    }

    pub fn agent(&self) -> &Agent {
        &self.agent
    }
}

/// Watches an online learner's windowed reward for a collapse: `windows` windows in a row
/// below `fraction` of the best window seen (or of a reference given at start, e.g. the
/// best checkpoint's score). A table that stops pushing while it learns is caught within
/// those windows, and the best checkpoint is still there to go back to.
#[derive(Clone, Debug, PartialEq)]
pub struct CollapseGuard {
    fraction: f64,
    windows: u64,
    best: Option<f64>,
    low: u64,
}

/// What one closed window changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Collapse {
    /// No change.
    Steady,
    /// The reward has just been low for `windows` windows in a row: below `threshold`.
    Started { threshold: f64, best: f64 },
    /// A window at or above the threshold again after a collapse.
    Ended,
}

impl CollapseGuard {
    /// Half the best for 20 windows: 20 × 250 steps is 200 s at 25 frames/s, far longer
    /// than the spread of healthy windows (0.3–0.8 at N = 10) ever stays low.
    pub const DEFAULT_FRACTION: f64 = 0.5;
    pub const DEFAULT_WINDOWS: u64 = 20;

    pub fn new(fraction: f64, windows: u64, reference: Option<f64>) -> CollapseGuard {
        CollapseGuard {
            fraction,
            windows: windows.max(1),
            best: reference.filter(|r| r.is_finite()),
            low: 0,
        }
    }

    /// Takes one closed window's average reward.
    pub fn push(&mut self, avg_reward: f64) -> Collapse {
        let Some(best) = self.best.filter(|&b| b > 0.0) else {
            self.best = Some(avg_reward);
            return Collapse::Steady;
        };
        let threshold = best * self.fraction;
        if avg_reward >= threshold {
            let was = self.is_collapsed();
            self.low = 0;
            self.best = Some(best.max(avg_reward));
            return if was {
                Collapse::Ended
            } else {
                Collapse::Steady
            };
        }
        self.low += 1;
        if self.low == self.windows {
            Collapse::Started { threshold, best }
        } else {
            Collapse::Steady
        }
    }

    pub fn is_collapsed(&self) -> bool {
        self.low >= self.windows
    }
}
