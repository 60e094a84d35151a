//! Learning from what the camera sees: each tracked frame is one step. Balls are matched
//! across frames by the tracker's ids and earn the headless trainer's reward on their
//! observed positions, through a hysteresis that tracking jitter cannot cross. Several
//! rigs can feed one learner: each keeps its own last observation and ε-greedy draws,
//! all back up into the one table.

use crate::{
    Agent, BallTransition, CurvePoint, Grid, Learner, MethodConfig, QTable, RewardRule,
    RewardWindow, StateIndex,
};
use pushq_world::{Action, Millimetres, Point, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// How observations become rewards.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineConfig {
    /// Observed motion shorter than this is tracking noise, not a push. The tracker's
    /// centroids are good to ≈0.01 mm on free balls; a push moves a ball up to a step
    /// (2.2 mm).
    pub min_motion: Millimetres,
    /// With the `cell` reward, a ball's column changes only once it is this far past the
    /// column's edge. Without it, a resting ball whose tracked centre jitters across a
    /// column edge (seen: ±0.07 mm for a ball 0.36 mm from its neighbour) earns a reward
    /// every other frame whatever the tool does, and the learner drifts to chasing it.
    pub column_hysteresis: Millimetres,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        OnlineConfig {
            min_motion: Millimetres(0.15),
            column_hysteresis: Millimetres(0.2),
        }
    }
}

/// One tracked ball: the tracker's stable id and its position on the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeenBall {
    pub id: u32,
    pub at: Point,
}

/// One ball's backup of the last step, as the learner made it (or would have, frozen).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    pub id: u32,
    /// Where the ball was seen before the step.
    pub before: Point,
    pub reward: f64,
    /// `None`: the ball's episode ended (it left over an edge).
    pub next: Option<StateIndex>,
}

/// A ball as the last step left it.
#[derive(Clone, Copy)]
struct Held {
    ball: SeenBall,
    state: StateIndex,
    /// Its column with hysteresis: what the `cell` reward compares.
    column: i32,
}

struct Previous {
    action: Action,
    tool: Point,
    balls: Vec<Held>,
}

/// What one rig's steps need of their own: its last observation (a transition spans
/// one rig's consecutive frames only) and its random draws (ε-greedy, planning).
struct Rig {
    rng: Pcg64Mcg,
    previous: Option<Previous>,
    steps: u64,
}

impl Rig {
    /// Rig 0 draws from `seed` itself, so a one-rig learner is what it always was.
    fn new(seed: u64, index: usize) -> Rig {
        Rig {
            rng: Pcg64Mcg::seed_from_u64(seed.wrapping_add(index as u64)),
            previous: None,
            steps: 0,
        }
    }
}

/// The agent acting on observations, one step per frame.
pub struct OnlineLearner {
    agent: Agent,
    grid: Grid,
    reward: RewardRule,
    config: OnlineConfig,
    world: WorldConfig,
    seed: u64,
    rigs: Vec<Rig>,
    learning: bool,
    window: RewardWindow,
    steps: u64,
    states: Vec<StateIndex>,
    columns: Vec<i32>,
    /// Per ball of the previous step: could anything have pushed it in this step.
    reach: Vec<bool>,
    before: Vec<Point>,
    moved: Vec<bool>,
    matched: Vec<Option<usize>>,
    transitions: Vec<Transition>,
    /// How a step's transitions become backups: the paper's, or with planning.
    method: Learner,
    backups: Vec<BallTransition>,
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
            seed,
            rigs: vec![Rig::new(seed, 0)],
            learning: true,
            window: RewardWindow::new(window),
            steps: 0,
            states: Vec::new(),
            columns: Vec::new(),
            reach: Vec::new(),
            before: Vec::new(),
            moved: Vec::new(),
            matched: Vec::new(),
            transitions: Vec::new(),
            method: Learner::new(&MethodConfig::Q, grid.states()),
            backups: Vec::new(),
        }
    }

    /// Learns with `method` from now on (parallel Q-learning until then): the headless
    /// trainer's [`Learner`], fed every ball's transition of each frame, plans once per
    /// frame after the direct backups.
    pub fn set_method(&mut self, method: &MethodConfig) {
        self.method = Learner::new(method, self.grid.states());
    }

    /// The method's backups so far, direct and planned.
    pub fn backups(&self) -> u64 {
        self.method.backups()
    }

    /// Frozen: act on the table, never change it.
    pub fn set_learning(&mut self, on: bool) {
        self.learning = on;
    }

    pub fn is_learning(&self) -> bool {
        self.learning
    }

    /// Serves `rigs` rigs from now on (1 at start): rig `r` draws from `seed + r`.
    pub fn set_rigs(&mut self, rigs: usize) {
        let seed = self.seed;
        let have = self.rigs.len();
        self.rigs
            .extend((have..rigs.max(1)).map(|r| Rig::new(seed, r)));
        self.rigs.truncate(rigs.max(1));
    }

    pub fn rigs(&self) -> usize {
        self.rigs.len()
    }

    /// [`OnlineLearner::observe_on`] rig 0: the one-rig learner.
    pub fn observe(&mut self, tool: Point, balls: &[SeenBall]) -> (Action, Option<CurvePoint>) {
        self.observe_on(0, tool, balls)
    }

    /// Backs up rig `rig`'s last action's outcome for every ball it saw before and sees
    /// now, into the one table, then chooses that rig's next action. Returns the action
    /// and, when this step closes one, the reward window (all rigs' steps together).
    pub fn observe_on(
        &mut self,
        rig: usize,
        tool: Point,
        balls: &[SeenBall],
    ) -> (Action, Option<CurvePoint>) {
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
        self.columns.clear();
        self.transitions.clear();
        self.backups.clear();
        if let Some(prev) = self.rigs[rig].previous.take() {
            let mut step_reward: f64 = 0.0;
            self.before.clear();
            self.before.extend(prev.balls.iter().map(|h| h.ball.at));
            // Each ball of the last step, found again by id: once, for the gate and the backups.
            self.matched.clear();
            self.matched.extend(
                prev.balls
                    .iter()
                    .map(|h| balls.iter().position(|b| b.id == h.ball.id)),
            );
            self.moved.clear();
            self.moved
                .extend(prev.balls.iter().zip(&self.matched).map(|(h, k)| {
                    k.is_some_and(|k| (balls[k].at - h.ball.at).norm() >= self.config.min_motion.0)
                }));
            within_reach(
                &self.world,
                prev.tool,
                &self.before,
                &self.moved,
                &mut self.reach,
            );
            for b in balls {
                let column = match prev.balls.iter().find(|h| h.ball.id == b.id) {
                    Some(h) => self.column(h.column, b.at),
                    None => self.grid.cell(b.at).0,
                };
                self.columns.push(column);
            }
            for (j, held) in prev.balls.iter().enumerate() {
                let (r, next) = match self.matched[j] {
                    // Nothing can have pushed a ball out of reach: its motion is tracking
                    // error, and paying it would seed the far field (see `within_reach`).
                    Some(k) if !self.reach[j] => (0.0, Some(self.states[k])),
                    Some(k) => (
                        self.reward_for(held, balls[k].at, self.columns[k]),
                        Some(self.states[k]),
                    ),
                    // Gone out of reach: lost by the tracker, for nothing pushed it off.
                    None if !self.reach[j] => continue,
                    // Gone: pushed over an edge (its episode ends there), or lost by the
                    // tracker mid-plane (then nothing is known: no backup).
                    None => match left_over_edge(&self.world, held.ball.at) {
                        Some(right) => (if right { 1.0 } else { 0.0 }, None),
                        None => continue,
                    },
                };
                step_reward = step_reward.max(r);
                self.transitions.push(Transition {
                    id: held.ball.id,
                    before: held.ball.at,
                    reward: r,
                    next,
                });
                self.backups.push(BallTransition {
                    state: held.state,
                    reward: r,
                    next,
                });
            }
            if self.learning {
                self.method.step(
                    &mut self.agent,
                    prev.action,
                    &self.backups,
                    &mut self.rigs[rig].rng,
                );
            }
            self.steps += 1;
            self.rigs[rig].steps += 1;
            point = self.window.push(step_reward);
            kept = prev.balls;
        } else {
            self.columns
                .extend(balls.iter().map(|b| self.grid.cell(b.at).0));
        }

        let action = self.agent.act(&self.states, &mut self.rigs[rig].rng);
        kept.clear();
        kept.extend((0..balls.len()).map(|k| Held {
            ball: balls[k],
            state: self.states[k],
            column: self.columns[k],
        }));
        self.rigs[rig].previous = Some(Previous {
            action,
            tool,
            balls: kept,
        });
        (action, point)
    }

    /// [`OnlineLearner::interrupt_on`] rig 0.
    pub fn interrupt(&mut self) {
        self.interrupt_on(0);
    }

    /// Forgets rig `rig`'s last observation (the tool was lost, or the loop paused), so
    /// that no transition spans the gap; the other rigs' steps go on.
    pub fn interrupt_on(&mut self, rig: usize) {
        self.rigs[rig].previous = None;
        self.transitions.clear();
    }

    fn reward_for(&self, before: &Held, after: Point, column: i32) -> f64 {
        if (after - before.ball.at).norm() < self.config.min_motion.0 {
            0.0
        } else if matches!(self.reward, RewardRule::Cell) {
            // The trainer's rule on exact positions, here on columns with hysteresis.
            if column > before.column { 1.0 } else { 0.0 }
        } else {
            self.reward.reward(&self.grid, before.ball.at, after)
        }
    }

    /// A ball's column with hysteresis: `held` until the ball is more than
    /// `column_hysteresis` past that column's edges, then the column it is in.
    fn column(&self, held: i32, at: Point) -> i32 {
        let now = self.grid.cell(at).0;
        if now == held {
            return held;
        }
        let h = self.config.column_hysteresis.0;
        let w = 1.0 / self.grid.cells_per_mm().0;
        let (left, right) = (held as f64 * w - h, (held + 1) as f64 * w + h);
        if (left..right).contains(&at.x) {
            held
        } else {
            now
        }
    }

    /// Steps backed up into the table, all rigs together.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Rig `rig`'s steps.
    pub fn rig_steps(&self, rig: usize) -> u64 {
        self.rigs[rig].steps
    }

    /// The backups of the last [`OnlineLearner::observe`] (none after an interrupt).
    pub fn transitions(&self) -> &[Transition] {
        &self.transitions
    }

    pub fn last_point(&self) -> Option<CurvePoint> {
        self.window.last()
    }

    pub fn agent(&self) -> &Agent {
        &self.agent
    }
}

/// Marks the balls that something could have pushed in the last step: those the tool could
/// touch within one step, and, in turn, those a ball seen `moved` could touch (a chain).
/// A ball out of reach cannot move in the world, so a reward for it can only come from
/// tracking error. The far field is where that matters: its honest values are
/// γ^distance (1e-14 at 130 cells), so one false reward there (α = 0.1) outranks every
/// honest value whenever the max over balls picks it, and bootstrapping spreads it. That
/// was issue 16's collapse. A chain goes on only through balls that moved: a resting
/// cluster by a wall is not a path, however close its balls are.
pub fn within_reach(
    world: &WorldConfig,
    tool: Point,
    before: &[Point],
    moved: &[bool],
    reach: &mut Vec<bool>,
) {
    // The tool and what it pushes move at most a diagonal step; 1 mm covers tracking error
    // and the contact solver's slop.
    let travel = world.step.0 * std::f64::consts::SQRT_2 + 1.0;
    let tool_reach = world.tool_radius() + world.ball_radius() + travel;
    let ball_reach = world.ball_diameter.0 + travel;
    reach.clear();
    reach.extend(before.iter().map(|&b| (b - tool).norm() <= tool_reach));
    let mut frontier: Vec<usize> = (0..before.len()).filter(|&i| reach[i]).collect();
    while let Some(i) = frontier.pop() {
        if !moved[i] {
            continue;
        }
        for j in 0..before.len() {
            if !reach[j] && (before[j] - before[i]).norm() <= ball_reach {
                reach[j] = true;
                frontier.push(j);
            }
        }
    }
}

/// Where a ball that vanished went: `Some(true)` when it was last seen close to the right
/// edge (within a ball and a diagonal step), `Some(false)` near another edge, `None`
/// mid-plane (lost by the tracker, not pushed off).
pub fn left_over_edge(world: &WorldConfig, p: Point) -> Option<bool> {
    let margin = world.ball_diameter.0 + world.step.0 * std::f64::consts::SQRT_2;
    if p.x > world.width.0 - margin {
        Some(true)
    } else if p.x < margin || p.y < margin || p.y > world.height.0 - margin {
        Some(false)
    } else {
        None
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

/// Watches the share of a table's values above zero, checkpoint by checkpoint: learning
/// that drives learned values to zero (issue 16's first cause took a table from 92 % to
/// 67 % positive) has lost what the table knew, whatever the reward says yet. A fall of
/// more than `fraction` of the positive values at start is a loss; it ends when the share
/// is back above that line.
#[derive(Clone, Debug, PartialEq)]
pub struct ZeroingGuard {
    fraction: f64,
    at_start: Option<f64>,
    lost: bool,
}

/// What one checkpoint's table changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Zeroing {
    /// No change.
    Steady,
    /// The share of positive values has just fallen below `threshold` (from `at_start`).
    Started {
        share: f64,
        threshold: f64,
        at_start: f64,
    },
    /// Back above the threshold.
    Ended { share: f64 },
}

impl ZeroingGuard {
    /// A tenth of the positive values gone: healthy online runs of 0.4–2 M frames moved the
    /// share by less than 3 % of itself (0.577 → 0.583 at N = 10, 0.616 → 0.631 at N = 30).
    pub const DEFAULT_FRACTION: f64 = 0.1;

    pub fn new(fraction: f64) -> ZeroingGuard {
        ZeroingGuard {
            fraction,
            at_start: None,
            lost: false,
        }
    }

    /// Takes the table of a checkpoint; the first one (or the table loaded) is the start.
    pub fn push(&mut self, table: &QTable) -> Zeroing {
        let share = positive_share(table);
        let Some(at_start) = self.at_start.filter(|&s| s > 0.0) else {
            self.at_start = Some(share);
            return Zeroing::Steady;
        };
        let threshold = at_start * (1.0 - self.fraction);
        match (share < threshold, self.lost) {
            (true, false) => {
                self.lost = true;
                Zeroing::Started {
                    share,
                    threshold,
                    at_start,
                }
            }
            (false, true) => {
                self.lost = false;
                Zeroing::Ended { share }
            }
            _ => Zeroing::Steady,
        }
    }
}

/// The share of a table's values above zero.
pub fn positive_share(table: &QTable) -> f64 {
    let values = table.values();
    values.iter().filter(|&&v| v > 0.0).count() as f64 / values.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{AgentParams, GridConfig, QTable};

    fn learner() -> OnlineLearner {
        let world = WorldConfig::default();
        let grid = Grid::new(GridConfig::default(), &world);
        let agent = Agent::new(
            QTable::zeros(grid.states()),
            AgentParams {
                epsilon: 0.0,
                ..AgentParams::default()
            },
        );
        OnlineLearner::new(
            agent,
            grid,
            RewardRule::Cell,
            OnlineConfig::default(),
            world,
            1,
            1,
        )
    }

    /// Left of a ball at `at`, 6 mm from its centre: within reach, not touching.
    fn beside(at: Point) -> Point {
        Point::new(at.x - 6.0, at.y)
    }

    /// The reward of the step to `to` for ball 0, the tool beside it before and after.
    fn reward(l: &mut OnlineLearner, to: Point) -> f64 {
        l.observe(beside(to), &[SeenBall { id: 0, at: to }])
            .1
            .unwrap()
            .avg_reward
    }

    #[test]
    fn a_resting_ball_jittering_across_a_column_edge_earns_nothing() {
        let mut l = learner();
        let w = 1.0 / l.grid.cells_per_mm().0;
        let edge = 12.0 * w;
        // Seen in the pipeline: a ball next to another, tracked 0.07 mm either side of an
        // edge (and 0.15 mm apart, so past the motion gate) frame after frame.
        let (a, b) = (
            Point::new(edge - 0.05, 14.71),
            Point::new(edge + 0.02, 14.57),
        );
        l.observe(beside(a), &[SeenBall { id: 0, at: a }]);
        for _ in 0..50 {
            assert_eq!(reward(&mut l, b), 0.0);
            assert_eq!(reward(&mut l, a), 0.0);
        }
    }

    /// The reach gate changes no reward the world pays: over long random walks in crowded
    /// worlds, every ball the headless trainer rewards was within reach of the tool.
    #[test]
    fn every_ball_the_world_rewards_was_within_reach() {
        use pushq_world::World;
        use rand::Rng;
        let grid = Grid::new(GridConfig::default(), &WorldConfig::default());
        for (objects, seed) in [(10, 1), (30, 2), (60, 3)] {
            let world_config = WorldConfig {
                objects,
                ..WorldConfig::default()
            };
            let mut rng = Pcg64Mcg::seed_from_u64(seed);
            let mut world = World::new(world_config.clone(), &mut rng).unwrap();
            let (mut reach, mut before, mut moved) = (Vec::new(), Vec::new(), Vec::new());
            let (mut rewarded, mut through_a_chain) = (0u64, 0u64);
            let min_motion = OnlineConfig::default().min_motion.0;
            for _ in 0..100_000 {
                before.clear();
                before.extend_from_slice(world.balls());
                let tool = world.tool();
                let action = Action::ALL[rng.random_range(0..Action::ALL.len())];
                let report = world.step(action, &mut rng).clone();
                moved.clear();
                moved
                    .extend((0..before.len()).map(|i| report.displacement(i).norm() >= min_motion));
                within_reach(&world_config, tool, &before, &moved, &mut reach);
                for (i, &within) in reach.iter().enumerate() {
                    // What the online learner can pay: a column gained by at least its
                    // motion gate.
                    if moved[i]
                        && RewardRule::Cell.reward(&grid, report.start(i), report.end(i)) > 0.0
                    {
                        rewarded += 1;
                        assert!(within, "N = {objects}: ball {i} rewarded out of reach");
                        let touch = world_config.tool_radius() + world_config.ball_radius();
                        through_a_chain += u64::from((before[i] - tool).norm() > touch + 3.2);
                    }
                }
            }
            // Enough pushes, some of them through other balls, for the test to mean
            // something.
            assert!(rewarded > 300, "N = {objects}: only {rewarded} rewards");
            assert!(
                through_a_chain > 0,
                "N = {objects}: no push through a chain"
            );
        }
    }

    /// Two rigs, one table: a transition spans one rig's consecutive frames only, and
    /// both rigs' backups land in the same table.
    #[test]
    fn each_rig_backs_up_its_own_steps_into_the_one_table() {
        let mut l = learner();
        l.set_rigs(2);
        let w = 1.0 / l.grid.cells_per_mm().0;
        let (a, b) = (Point::new(12.5 * w, 20.0), Point::new(40.5 * w, 60.0));
        let seen = |at: Point| [SeenBall { id: 0, at }];
        l.observe_on(0, beside(a), &seen(a));
        // Rig 1's first frame: nothing of rig 0's is backed up against it.
        assert!(l.observe_on(1, beside(b), &seen(b)).1.is_none());
        assert!(l.transitions().is_empty());
        // Each rig's push pays once, against its own last frame.
        let a2 = Point::new(15.5 * w, 20.0);
        assert_eq!(
            l.observe_on(0, beside(a2), &seen(a2)).1.unwrap().avg_reward,
            1.0
        );
        let b2 = Point::new(43.5 * w, 60.0);
        assert_eq!(
            l.observe_on(1, beside(b2), &seen(b2)).1.unwrap().avg_reward,
            1.0
        );
        assert_eq!((l.steps(), l.rig_steps(0), l.rig_steps(1)), (2, 1, 1));
        // Rig 1 interrupted: its next frame backs nothing up, rig 0 goes on.
        l.interrupt_on(1);
        assert!(l.observe_on(1, beside(b2), &seen(b2)).1.is_none());
        assert!(l.observe_on(0, beside(a2), &seen(a2)).1.is_some());
        assert_eq!((l.rig_steps(0), l.rig_steps(1)), (2, 1));
        assert!(l.agent().table().values().iter().any(|&v| v > 0.0));
    }

    #[test]
    fn a_push_across_a_column_edge_earns_once() {
        let mut l = learner();
        let w = 1.0 / l.grid.cells_per_mm().0;
        let at = Point::new(12.5 * w, 20.0);
        l.observe(beside(at), &[SeenBall { id: 0, at }]);
        // One step to the right: three columns on, far past the hysteresis.
        assert_eq!(reward(&mut l, Point::new(15.5 * w, 20.0)), 1.0);
        assert_eq!(reward(&mut l, Point::new(15.5 * w + 0.01, 20.0)), 0.0);
        // Back left, then right again: only a real return across the edge pays.
        assert_eq!(reward(&mut l, Point::new(14.5 * w, 20.0)), 0.0);
        assert_eq!(reward(&mut l, Point::new(15.5 * w, 20.0)), 1.0);
        // Vertical shove: no column change.
        assert_eq!(reward(&mut l, Point::new(15.5 * w, 23.0)), 0.0);
    }

    /// Issue 16's collapse: a resting ball 130 cells from the tool, tracked 0.6 mm off and
    /// jittering 0.25 mm across a column edge, was paid, and the far field filled with
    /// values 1e13 above its honest ones. Out of reach, nothing pays; a chain does.
    #[test]
    fn only_balls_within_reach_earn() {
        let mut l = learner();
        let tool = Point::new(100.0, 60.0);
        let far = |x: f64| SeenBall {
            id: 0,
            at: Point::new(x, 15.0),
        };
        // Tool, then ball 1 touching it, then ball 2 touching ball 1: a chain.
        let chain = |dx: f64| {
            [
                SeenBall {
                    id: 1,
                    at: Point::new(104.6 + dx, 60.0),
                },
                SeenBall {
                    id: 2,
                    at: Point::new(108.3 + dx, 60.0),
                },
            ]
        };
        let seen = |x: f64, dx: f64| {
            let mut v = vec![far(x)];
            v.extend(chain(dx));
            v
        };
        let paid = |l: &OnlineLearner, id: u32| {
            l.transitions()
                .iter()
                .find(|t| t.id == id)
                .map(|t| t.reward)
        };
        l.observe(tool, &seen(8.8, 0.0));
        // The far ball "moves" three columns; the chain is pushed one step right.
        l.observe(Point::new(102.2, 60.0), &seen(11.0, 2.2));
        assert_eq!(paid(&l, 0), Some(0.0));
        assert_eq!(paid(&l, 1), Some(1.0));
        assert_eq!(paid(&l, 2), Some(1.0));
        // A resting chain is no path: the tool backs away from ball 1, which stays put, and
        // ball 2 beyond it "jumps" a column (seen at N = 30: clusters by a wall, tracked up
        // to 2 mm off).
        // The tool 8.6 mm from ball 1 (within its reach) and 12.3 mm from ball 2 (not).
        let mut l = learner();
        l.observe(Point::new(96.0, 60.0), &seen(8.8, 0.0));
        let mut jumped = seen(8.8, 0.0);
        jumped[2].at.x += 2.2;
        l.observe(Point::new(94.0, 60.0), &jumped);
        assert_eq!(paid(&l, 1), Some(0.0));
        assert_eq!(paid(&l, 2), Some(0.0));
        // A far ball that vanishes by the right edge was lost, not pushed off: no backup.
        let mut l = learner();
        let edge = SeenBall {
            id: 3,
            at: Point::new(139.0, 15.0),
        };
        l.observe(tool, &[edge]);
        l.observe(tool, &[]);
        assert!(l.transitions().is_empty());
    }
}
