//! Headless training: the world and the agent in one loop, as fast as one core allows.
//! The same loop serves `pushq-learner train`, the reproduction and the benchmarks.

use crate::method::{BallTransition, Learner};
use crate::{Agent, Config, CurvePoint, Grid, QTable, RewardRule, RewardWindow, StateIndex};
use pushq_world::{Action, Millimetres, Randomise, RigDynamics, World};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The random generator of a run: seedable, fast, and the same on every platform.
pub type TrainRng = Pcg64Mcg;

/// A world, an agent and the bookkeeping between them.
pub struct Trainer {
    world: World,
    agent: Agent,
    learner: Learner,
    grid: Grid,
    reward: RewardRule,
    rng: TrainRng,
    states: Vec<StateIndex>,
    next_states: Vec<StateIndex>,
    transitions: Vec<BallTransition>,
    window: RewardWindow,
    steps: u64,
    learning: bool,
    /// One magnet step in grid cells along x and y, rounded.
    step_cells: (i32, i32),
    /// Domain randomisation (`[world.randomise]`), if any.
    randomise: Option<Randomiser>,
}

/// Draws a world around the configured one every `every` steps, from its own
/// generator so that the run's other draws do not depend on it.
struct Randomiser {
    ranges: Randomise,
    dead_zone: f64,
    rig: RigDynamics,
    rng: TrainRng,
}

/// Mixed into the seed of the randomiser's generator.
const RANDOMISE_STREAM: u64 = 0x7269_6721;

impl Trainer {
    /// A fresh run; `table` continues from a trained table, else all zeros.
    /// `config` must have passed [`Config::validate`].
    pub fn new(config: &Config, table: Option<QTable>, seed: u64) -> Trainer {
        let mut rng = TrainRng::seed_from_u64(seed);
        let world = World::new(config.world.clone(), &mut rng).expect("config was validated");
        let grid = Grid::new(config.grid, &config.world);
        let table = table.unwrap_or_else(|| QTable::zeros(grid.states()));
        assert_eq!(table.states(), grid.states(), "table rows match the grid");
        let mut trainer = Trainer {
            world,
            agent: Agent::new(table, config.agent),
            learner: Learner::new(&config.method, grid.states()),
            grid,
            reward: config.reward,
            rng,
            states: Vec::new(),
            next_states: Vec::new(),
            transitions: Vec::new(),
            window: RewardWindow::new(config.training.window),
            steps: 0,
            learning: true,
            randomise: config.world.randomise.map(|ranges| Randomiser {
                ranges,
                dead_zone: config.world.dead_zone.0,
                rig: config.world.rig.unwrap_or_default(),
                rng: TrainRng::seed_from_u64(seed ^ RANDOMISE_STREAM),
            }),
            step_cells: {
                let (cx, cy) = grid.cells_per_mm();
                let step = config.world.step.0;
                ((step * cx).round() as i32, (step * cy).round() as i32)
            },
        };
        trainer.observe();
        trainer
    }

    /// With learning off the agent only acts (to evaluate a table).
    pub fn set_learning(&mut self, on: bool) {
        self.learning = on;
    }

    fn observe(&mut self) {
        let tool = self.world.tool();
        self.states.clear();
        self.states
            .extend(self.world.balls().iter().map(|&b| self.grid.state(b, tool)));
    }

    /// One step of Fig. 4: choose, act, back up every ball. Returns the step reward:
    /// 1 if at least one ball earned its reward (by default: its grid column increased),
    /// else 0, so that the average reads as the paper's "fraction of good pushing actions".
    #[inline]
    pub fn step(&mut self) -> (f64, Option<CurvePoint>) {
        if let Some(r) = &mut self.randomise
            && self.steps.is_multiple_of(r.ranges.every)
        {
            let rng = &mut r.rng;
            let (dz, rig) = r
                .ranges
                .draw(r.dead_zone, r.rig, |lo, hi| rng.random_range(lo..=hi));
            self.world
                .set_dynamics(Millimetres(dz), Some(rig))
                .expect("randomise ranges were validated");
        }
        let action: Action = self.agent.act(&self.states, &mut self.rng);
        // Start fetching the rows the balls will most likely be in after the move, so
        // the memory latency hides behind the world's step.
        let (mx, my) = self.step_cells;
        let dir = action.direction();
        let (tdx, tdy) = (dir.x as i32 * mx, dir.y as i32 * my);
        for &s in &self.states {
            if let Some(guess) = self.grid.shifted(s, tdx, tdy) {
                self.agent.prefetch(guess);
            }
        }
        self.world.step(action, &mut self.rng);
        let tool_cell = self.grid.cell(self.world.tool());
        let report = self.world.report();
        self.next_states.clear();
        for &ball in self.world.balls() {
            let next = self.grid.state_from_tool_cell(ball, tool_cell);
            self.agent.prefetch(next);
            self.next_states.push(next);
        }
        let mut step_reward: f64 = 0.0;
        self.transitions.clear();
        for i in 0..self.states.len() {
            let r = self
                .reward
                .reward(&self.grid, report.start(i), report.end(i));
            step_reward = step_reward.max(r);
            self.transitions.push(BallTransition {
                state: self.states[i],
                reward: r,
                next: (!report.was_replaced(i)).then_some(self.next_states[i]),
            });
        }
        if self.learning {
            self.learner
                .step(&mut self.agent, action, &self.transitions, &mut self.rng);
        }
        std::mem::swap(&mut self.states, &mut self.next_states);
        self.steps += 1;
        (step_reward, self.window.push(step_reward))
    }

    /// Runs `steps` steps, calling `on_point` at every closed window; stops early when
    /// `keep_going` returns false (checked once per window).
    pub fn run(
        &mut self,
        steps: u64,
        mut on_point: impl FnMut(CurvePoint),
        mut keep_going: impl FnMut() -> bool,
    ) {
        for _ in 0..steps {
            if let (_, Some(p)) = self.step() {
                on_point(p);
                if !keep_going() {
                    return;
                }
            }
        }
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn last_point(&self) -> Option<CurvePoint> {
        self.window.last()
    }

    /// The method's learner: its backups so far and its model.
    pub fn learner(&self) -> &Learner {
        &self.learner
    }

    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn into_table(self) -> QTable {
        self.agent.into_table()
    }
}

/// Writes `curve.csv` (header `step,avg_reward`), one row per closed window.
pub fn curve_csv(points: &[CurvePoint]) -> String {
    let mut out = String::from("step,avg_reward\n");
    for p in points {
        out.push_str(&format!("{},{:.6}\n", p.step, p.avg_reward));
    }
    out
}
