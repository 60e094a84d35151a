//! How a step's ball transitions become backups: the paper's parallel Q-learning (`q`),
//! parallel Dyna-Q over a model of the last h outcomes of every pair seen (`dyna`), and
//! prioritised sweeping over the same model (`ps`). The headless trainer and, later, the
//! online learner call the same [`Learner::step`] with the transitions of one step.

use crate::{Agent, QValue, StateIndex};
use pushq_world::Action;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// K of `dyna` and `ps` when none is given.
pub const DEFAULT_PLANNING_STEPS: usize = 100;
/// K accepted at most: more planning backups than this would stall each step for seconds.
pub const MAX_PLANNING_STEPS: usize = 100_000;
/// Queue capacity accepted at most (the queue never holds more pairs than the table has).
pub const MAX_QUEUE: usize = 1_000_000_000;
/// A priority is a relative change, in [0, 2] ([`Model::priority`]): a threshold above 2
/// would queue nothing.
pub const MAX_THRESHOLD: f64 = 2.0;

/// Which method learns, with its parameters: `[method]` of a config file, recorded in
/// `meta.toml`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum MethodConfig {
    /// One Q-learning backup per ball per step, nothing else (the paper's Fig. 4).
    #[default]
    Q,
    /// The thesis's Dyna-Q: after the direct backups, `planning_steps` backups of pairs
    /// drawn uniformly from those seen, each towards the mean of its stored outcomes.
    Dyna {
        model: ModelParams,
        planning_steps: usize,
    },
    /// Prioritised sweeping (Moore & Atkeson 1993) over the same model: up to
    /// `planning_steps` backups a step, largest priority first. A backup that changed
    /// V(s) = max_b q(s,b) by Δ queues every predecessor pair p of s with the priority of
    /// the change Δ makes to p's target, γ Δ / (outcomes p stores), relative to q(p).
    Ps {
        model: ModelParams,
        planning_steps: usize,
        sweep: SweepParams,
    },
}

/// The model of `dyna` and `ps`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelParams {
    /// h: outcomes (s′, r) kept per (state, action) pair, the newest replacing the oldest.
    pub outcomes: usize,
    /// Step size of a planning backup towards the model's mean target; 1 (the thesis's
    /// `q(s,a) ← mean_h [r + γ max_b q(s′,b)]`) replaces the value by the mean.
    pub planning_alpha: f64,
}

impl Default for ModelParams {
    fn default() -> Self {
        ModelParams {
            outcomes: 10,
            planning_alpha: 1.0,
        }
    }
}

/// The priority queue of `ps`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepParams {
    /// Pairs queued at most; when full, a new pair replaces a leaf of lower priority.
    pub queue_capacity: usize,
    /// Pairs whose priority is below this are not queued.
    pub threshold: f64,
}

impl Default for SweepParams {
    fn default() -> Self {
        SweepParams {
            queue_capacity: 50_000,
            threshold: 1e-3,
        }
    }
}

impl MethodConfig {
    pub fn name(&self) -> &'static str {
        match self {
            MethodConfig::Q => "q",
            MethodConfig::Dyna { .. } => "dyna",
            MethodConfig::Ps { .. } => "ps",
        }
    }

    /// The name with its parameters, e.g. `dyna K = 100, h = 10`.
    pub fn label(&self) -> String {
        match self {
            MethodConfig::Q => "q".into(),
            MethodConfig::Dyna {
                model,
                planning_steps,
            } => format!("dyna K = {planning_steps}, h = {}", model.outcomes),
            MethodConfig::Ps {
                model,
                planning_steps,
                sweep,
            } => format!(
                "ps K = {planning_steps}, h = {}, queue {}, threshold {}",
                model.outcomes, sweep.queue_capacity, sweep.threshold
            ),
        }
    }

    /// The first parameter outside its range, as `(name, what was expected)`.
    pub fn invalid(&self) -> Option<(&'static str, String)> {
        let (model, planning_steps, sweep) = match self {
            MethodConfig::Q => return None,
            MethodConfig::Dyna {
                model,
                planning_steps,
            } => (model, *planning_steps, None),
            MethodConfig::Ps {
                model,
                planning_steps,
                sweep,
            } => (model, *planning_steps, Some(sweep)),
        };
        if !(1..=usize::from(u8::MAX)).contains(&model.outcomes) {
            return Some((
                "outcomes",
                format!("expected 1 to 255 outcomes, got {}", model.outcomes),
            ));
        }
        if planning_steps > MAX_PLANNING_STEPS {
            return Some((
                "planning_steps",
                format!(
                    "expected 0 to {MAX_PLANNING_STEPS} planning backups a step, got {planning_steps}"
                ),
            ));
        }
        if !(model.planning_alpha > 0.0 && model.planning_alpha <= 1.0) {
            return Some((
                "planning_alpha",
                format!("expected a value in (0, 1], got {}", model.planning_alpha),
            ));
        }
        if let Some(sweep) = sweep {
            if !(1..=MAX_QUEUE).contains(&sweep.queue_capacity) {
                return Some((
                    "queue_capacity",
                    format!(
                        "expected 1 to {MAX_QUEUE} pairs, got {}",
                        sweep.queue_capacity
                    ),
                ));
            }
            // NaN fails the comparison too.
            if !(sweep.threshold >= 0.0 && sweep.threshold <= MAX_THRESHOLD) {
                return Some((
                    "threshold",
                    format!(
                        "expected a relative priority from 0 to {MAX_THRESHOLD}, got {}",
                        sweep.threshold
                    ),
                ));
            }
        }
        None
    }
}

/// One ball's transition in the step just taken (the action is the step's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BallTransition {
    pub state: StateIndex,
    pub reward: f64,
    /// `None` when the ball left the plane and was re-placed: its episode ended.
    pub next: Option<StateIndex>,
}

/// The method's state between steps, and what it has done.
pub struct Learner {
    planning: Planning,
    backups: u64,
}

enum Planning {
    None,
    Dyna {
        model: Model,
        steps: usize,
    },
    Ps {
        model: Model,
        steps: usize,
        queue: PairQueue,
        threshold: f64,
    },
}

impl Learner {
    /// A learner for a table of `states` rows. A model allocates its per-pair index here
    /// and its outcome storage as pairs are first seen (see [`Model`] for the bound).
    pub fn new(method: &MethodConfig, states: usize) -> Learner {
        let planning = match *method {
            MethodConfig::Q => Planning::None,
            MethodConfig::Dyna {
                model,
                planning_steps,
            } => Planning::Dyna {
                model: Model::new(states, model),
                steps: planning_steps,
            },
            MethodConfig::Ps {
                model,
                planning_steps,
                sweep,
            } => Planning::Ps {
                model: Model::new(states, model),
                steps: planning_steps,
                queue: PairQueue::new(states * Action::COUNT, sweep.queue_capacity),
                threshold: sweep.threshold,
            },
        };
        Learner {
            planning,
            backups: 0,
        }
    }

    /// Backups made so far, direct and planned.
    pub fn backups(&self) -> u64 {
        self.backups
    }

    /// The model, for `dyna` and `ps`.
    pub fn model(&self) -> Option<&Model> {
        match &self.planning {
            Planning::None => None,
            Planning::Dyna { model, .. } | Planning::Ps { model, .. } => Some(model),
        }
    }

    /// Learns from one real step: every ball's direct Q-learning backup, in ball order
    /// (for `q` that is all, as the paper's loop), then the method's planning.
    pub fn step<R: Rng>(
        &mut self,
        agent: &mut Agent,
        action: Action,
        transitions: &[BallTransition],
        rng: &mut R,
    ) {
        for t in transitions {
            agent.backup(t.state, action, t.reward, t.next);
        }
        self.backups += transitions.len() as u64;
        match &mut self.planning {
            Planning::None => {}
            Planning::Dyna { model, steps } => {
                for t in transitions {
                    model.record(t.state, action, t.reward, t.next);
                }
                for _ in 0..*steps {
                    let pair = model.random_pair(rng);
                    model.plan(agent, pair);
                }
                self.backups += *steps as u64;
            }
            Planning::Ps {
                model,
                steps,
                queue,
                threshold,
            } => {
                for t in transitions {
                    let pair = model.record(t.state, action, t.reward, t.next);
                    queue.push(pair, model.priority(agent, pair), *threshold);
                }
                let gamma = agent.params().gamma;
                for _ in 0..*steps {
                    let Some(pair) = queue.pop() else { break };
                    let changed = pair.state();
                    let before = agent.max_value(changed);
                    model.plan(agent, pair);
                    self.backups += 1;
                    let delta_v = agent.max_value(changed) - before;
                    queue_predecessors(model, agent, queue, changed, gamma * delta_v, *threshold);
                }
            }
        }
    }
}

/// After V(s) changed so that each of its predecessors' outcomes into s changed by
/// `change` (γ ΔV), queues every predecessor pair with the relative change of its target:
/// an outcome is 1 / (outcomes the pair stores) of it. Nothing when V(s) did not move.
fn queue_predecessors(
    model: &Model,
    agent: &Agent,
    queue: &mut PairQueue,
    changed: StateIndex,
    change: QValue,
    threshold: f64,
) {
    if change == 0.0 {
        return;
    }
    model.for_each_predecessor_outcome(changed, |pred, outcomes| {
        let q = agent.table().get(pred.state(), pred.action());
        queue.push(
            pred,
            relative_change(q, q + change / outcomes as f64),
            threshold,
        );
    });
}

/// A (state, action) pair as one index, `state * 8 + action`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pair(u32);

impl Pair {
    pub fn new(s: StateIndex, a: Action) -> Pair {
        Pair((s.get() * Action::COUNT + a.index()) as u32)
    }

    pub fn state(self) -> StateIndex {
        StateIndex(self.0 / Action::COUNT as u32)
    }

    pub fn action(self) -> Action {
        Action::ALL[self.0 as usize % Action::COUNT]
    }

    fn index(self) -> usize {
        self.0 as usize
    }
}

/// No slot, no outcome, no link: the `u32` sentinel of the model's flat arrays.
const NONE: u32 = u32::MAX;

/// One stored outcome: where the ball went (`NONE`: re-placed, the episode ended) and
/// what it earned. Rewards are 0 or 1 (every [`crate::RewardRule`]), exact in `f32`.
#[derive(Clone, Copy, Debug)]
struct Outcome {
    next: u32,
    reward: f32,
}

/// The last h outcomes of every (state, action) pair seen, in flat arrays.
///
/// Memory, bounded by the table's size: a `u32` slot index per pair (3.5 MB for the
/// default grid's 110,495 × 8 = 883,960 pairs) and a `u32` head per state for the
/// predecessor lists (0.4 MB); then per pair seen, in order of first sight, its pair
/// (4 B), ring length and position (2 B), and h outcomes of 8 B with a predecessor link
/// of 8 B each. At most every pair is seen: 3.9 MB + 883,960 × (6 + 16 h) B, 151 MB at
/// h = 10 ([`Model::max_bytes`]); a run at N = 10 sees about a third of the pairs in its
/// first 100 k steps ([`Model::bytes`] reports the actual size).
pub struct Model {
    params: ModelParams,
    /// Per pair: its slot, or `NONE` if never seen.
    slot_of: Vec<u32>,
    /// Per slot: the pair, so that a random slot is a random seen pair.
    pair_of: Vec<Pair>,
    /// Per slot: outcomes stored (≤ h) and where the next one goes.
    len: Vec<u8>,
    head: Vec<u8>,
    /// Per slot, h entries each: the ring of outcomes.
    outcomes: Vec<Outcome>,
    /// Predecessor index: per state, the first outcome (slot × h + ring position) whose
    /// next state it is, and per outcome the next and previous such outcome, so that an
    /// outcome overwritten in its ring leaves its list in O(1).
    pred_head: Vec<u32>,
    pred_next: Vec<u32>,
    pred_prev: Vec<u32>,
}

impl Model {
    pub fn new(states: usize, params: ModelParams) -> Model {
        assert!(
            (1..=255).contains(&params.outcomes),
            "validated: 1 ≤ h ≤ 255"
        );
        Model {
            params,
            slot_of: vec![NONE; states * Action::COUNT],
            pair_of: Vec::new(),
            len: Vec::new(),
            head: Vec::new(),
            outcomes: Vec::new(),
            pred_head: vec![NONE; states],
            pred_next: Vec::new(),
            pred_prev: Vec::new(),
        }
    }

    /// Pairs seen so far.
    pub fn pairs_seen(&self) -> usize {
        self.pair_of.len()
    }

    /// Bytes the model holds now.
    pub fn bytes(&self) -> usize {
        4 * (self.slot_of.len() + self.pred_head.len())
            + self.pairs_seen() * Self::bytes_per_seen_pair(self.params.outcomes)
    }

    /// The most the model can ever hold for a table of `states` rows and h outcomes.
    pub fn max_bytes(states: usize, outcomes: usize) -> usize {
        4 * (states * Action::COUNT + states)
            + states * Action::COUNT * Self::bytes_per_seen_pair(outcomes)
    }

    fn bytes_per_seen_pair(outcomes: usize) -> usize {
        std::mem::size_of::<Pair>() + 2 + outcomes * (std::mem::size_of::<Outcome>() + 8)
    }

    /// The outcomes stored for `pair` as `(s′, r)`, in ring order (not oldest first).
    pub fn outcomes(&self, pair: Pair) -> impl Iterator<Item = (Option<StateIndex>, f64)> + '_ {
        let h = self.params.outcomes;
        let (start, len) = match self.slot_of[pair.index()] {
            NONE => (0, 0),
            slot => (slot as usize * h, usize::from(self.len[slot as usize])),
        };
        self.outcomes[start..start + len].iter().map(|o| {
            let next = (o.next != NONE).then_some(StateIndex(o.next));
            (next, f64::from(o.reward))
        })
    }

    /// Stores one outcome of `(s, a)`, replacing its oldest when h are stored.
    pub fn record(
        &mut self,
        s: StateIndex,
        a: Action,
        reward: f64,
        next: Option<StateIndex>,
    ) -> Pair {
        let h = self.params.outcomes;
        let pair = Pair::new(s, a);
        let slot = match self.slot_of[pair.index()] {
            NONE => {
                let slot = self.pair_of.len();
                self.slot_of[pair.index()] = slot as u32;
                self.pair_of.push(pair);
                self.len.push(0);
                self.head.push(0);
                let empty = Outcome {
                    next: NONE,
                    reward: 0.0,
                };
                self.outcomes.extend(std::iter::repeat_n(empty, h));
                self.pred_next.extend(std::iter::repeat_n(NONE, h));
                self.pred_prev.extend(std::iter::repeat_n(NONE, h));
                slot
            }
            slot => slot as usize,
        };
        let at = usize::from(self.head[slot]);
        let entry = slot * h + at;
        if usize::from(self.len[slot]) == h {
            self.unlink(entry);
        } else {
            self.len[slot] += 1;
        }
        self.head[slot] = ((at + 1) % h) as u8;
        let next = next.map_or(NONE, |n| n.get() as u32);
        self.outcomes[entry] = Outcome {
            next,
            reward: reward as f32,
        };
        if next != NONE {
            self.link(entry, next as usize);
        }
        pair
    }

    fn link(&mut self, entry: usize, state: usize) {
        let first = self.pred_head[state];
        self.pred_next[entry] = first;
        self.pred_prev[entry] = NONE;
        if first != NONE {
            self.pred_prev[first as usize] = entry as u32;
        }
        self.pred_head[state] = entry as u32;
    }

    fn unlink(&mut self, entry: usize) {
        let state = self.outcomes[entry].next;
        if state == NONE {
            return;
        }
        let (prev, next) = (self.pred_prev[entry], self.pred_next[entry]);
        if prev == NONE {
            self.pred_head[state as usize] = next;
        } else {
            self.pred_next[prev as usize] = next;
        }
        if next != NONE {
            self.pred_prev[next as usize] = prev;
        }
    }

    /// Calls `f` with every seen pair that has `state` among its stored next states, once
    /// per such outcome (a pair that led there twice comes twice).
    pub fn for_each_predecessor(&self, state: StateIndex, mut f: impl FnMut(Pair)) {
        self.for_each_predecessor_outcome(state, |pair, _| f(pair));
    }

    /// As [`Model::for_each_predecessor`], with the number of outcomes the pair stores:
    /// one outcome's share of the pair's target is 1 / that.
    pub fn for_each_predecessor_outcome(&self, state: StateIndex, mut f: impl FnMut(Pair, usize)) {
        let h = self.params.outcomes;
        let mut entry = self.pred_head[state.get()];
        while entry != NONE {
            let slot = entry as usize / h;
            f(self.pair_of[slot], usize::from(self.len[slot]));
            entry = self.pred_next[entry as usize];
        }
    }

    /// A pair drawn uniformly from those seen. Call only after something was recorded.
    pub fn random_pair<R: Rng>(&self, rng: &mut R) -> Pair {
        self.pair_of[rng.random_range(0..self.pair_of.len())]
    }

    /// The model's target for `pair`: the mean over its stored outcomes of
    /// `r + γ max_b q(s′,b)` (`r` alone for an outcome that ended the episode).
    pub fn target(&self, agent: &Agent, pair: Pair) -> QValue {
        let gamma = agent.params().gamma;
        let (mut sum, mut n) = (0.0, 0usize);
        for (next, r) in self.outcomes(pair) {
            sum += r + next.map_or(0.0, |s| gamma * agent.max_value(s));
            n += 1;
        }
        sum / n.max(1) as f64
    }

    /// One planning backup of `pair` towards [`Model::target`].
    pub fn plan(&self, agent: &mut Agent, pair: Pair) {
        let target = self.target(agent, pair);
        let (s, a) = (pair.state(), pair.action());
        let q = agent.table().get(s, a);
        agent.set(s, a, q + self.params.planning_alpha * (target - q));
    }

    /// How much a planning backup would change `pair`, relative to the values involved:
    /// `|target − q| / max(|target|, |q|)`, in [0, 2]. Values fall off as γ^distance, so
    /// absolute changes far from a ball are tiny and would never be swept (the throwaway
    /// model's finding); relative ones are as large there as near the ball.
    pub fn priority(&self, agent: &Agent, pair: Pair) -> f64 {
        let target = self.target(agent, pair);
        relative_change(agent.table().get(pair.state(), pair.action()), target)
    }
}

/// `|to − from| / max(|to|, |from|)`, in [0, 2]; 0 when both are 0.
fn relative_change(from: QValue, to: QValue) -> f64 {
    let scale = to.abs().max(from.abs());
    if scale > 0.0 {
        (to - from).abs() / scale
    } else {
        0.0
    }
}

/// A max-heap of pairs by priority with a per-pair position index, so that a pair is
/// queued at most once (a new priority raises its old one). Holds at most `capacity`
/// pairs: when full, a new pair replaces the last leaf if its priority is higher (a leaf,
/// so among the lower priorities, though not always the lowest: a cheap bound).
struct PairQueue {
    heap: Vec<(f64, Pair)>,
    position: Vec<u32>,
    capacity: usize,
}

impl PairQueue {
    fn new(pairs: usize, capacity: usize) -> PairQueue {
        PairQueue {
            heap: Vec::with_capacity(capacity.min(pairs)),
            position: vec![NONE; pairs],
            capacity,
        }
    }

    fn push(&mut self, pair: Pair, priority: f64, threshold: f64) {
        // NaN never queues.
        if priority.is_nan() || priority <= threshold {
            return;
        }
        match self.position[pair.index()] {
            NONE if self.heap.len() < self.capacity => {
                self.heap.push((priority, pair));
                self.position[pair.index()] = (self.heap.len() - 1) as u32;
                self.sift_up(self.heap.len() - 1);
            }
            NONE => {
                let last = self.heap.len() - 1;
                if self.heap[last].0 < priority {
                    self.position[self.heap[last].1.index()] = NONE;
                    self.heap[last] = (priority, pair);
                    self.position[pair.index()] = last as u32;
                    self.sift_up(last);
                }
            }
            at => {
                let at = at as usize;
                if self.heap[at].0 < priority {
                    self.heap[at].0 = priority;
                    self.sift_up(at);
                }
            }
        }
    }

    fn pop(&mut self) -> Option<Pair> {
        let last = self.heap.len().checked_sub(1)?;
        self.swap(0, last);
        let (_, pair) = self.heap.pop().expect("not empty");
        self.position[pair.index()] = NONE;
        if !self.heap.is_empty() {
            self.sift_down(0);
        }
        Some(pair)
    }

    fn swap(&mut self, i: usize, j: usize) {
        self.heap.swap(i, j);
        self.position[self.heap[i].1.index()] = i as u32;
        self.position[self.heap[j].1.index()] = j as u32;
    }

    fn sift_up(&mut self, mut i: usize) {
        while i > 0 {
            let parent = (i - 1) / 2;
            if self.heap[parent].0 >= self.heap[i].0 {
                break;
            }
            self.swap(i, parent);
            i = parent;
        }
    }

    fn sift_down(&mut self, mut i: usize) {
        loop {
            let (l, r) = (2 * i + 1, 2 * i + 2);
            let mut top = i;
            if l < self.heap.len() && self.heap[l].0 > self.heap[top].0 {
                top = l;
            }
            if r < self.heap.len() && self.heap[r].0 > self.heap[top].0 {
                top = r;
            }
            if top == i {
                return;
            }
            self.swap(i, top);
            i = top;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(i: usize) -> StateIndex {
        StateIndex(i as u32)
    }

    #[test]
    fn the_queue_pops_the_highest_priority_once_and_keeps_its_bound() {
        let mut q = PairQueue::new(64, 3);
        let p = |i| Pair(i);
        q.push(p(1), 0.2, 0.1);
        q.push(p(2), 0.5, 0.1);
        q.push(p(1), 0.9, 0.1); // raises pair 1, not a second entry
        q.push(p(3), 0.05, 0.1); // below the threshold
        q.push(p(4), 0.3, 0.1);
        q.push(p(5), 0.25, 0.1); // full, lower than the last leaf (0.3): dropped
        assert_eq!(q.heap.len(), 3);
        assert_eq!(q.pop(), Some(p(1)));
        assert_eq!(q.pop(), Some(p(2)));
        assert_eq!(q.pop(), Some(p(4)));
        assert_eq!(q.pop(), None);
    }

    #[test]
    fn a_change_of_v_queues_predecessors_by_their_share_of_it() {
        use crate::{AgentParams, QTable};
        let params = ModelParams {
            outcomes: 4,
            planning_alpha: 1.0,
        };
        let mut m = Model::new(10, params);
        let (a, b) = (Action::ALL[0], Action::ALL[1]);
        // (1, a) led to 5 once in 2 outcomes; (2, b) led to 5 in its only outcome.
        m.record(s(1), a, 0.0, Some(s(5)));
        m.record(s(1), a, 0.0, Some(s(6)));
        m.record(s(2), b, 0.0, Some(s(5)));
        let mut agent = Agent::new(QTable::zeros(10), AgentParams::default());
        agent.set(s(1), a, 0.2);
        agent.set(s(2), b, 0.2);
        let mut queue = PairQueue::new(80, 10);
        queue_predecessors(&m, &agent, &mut queue, s(5), 0.0, 1e-3);
        assert!(queue.heap.is_empty(), "V(s) unchanged: nothing to sweep");
        queue_predecessors(&m, &agent, &mut queue, s(5), 0.1, 1e-3);
        let mut queued = queue.heap.clone();
        queued.sort_by(|x, y| x.0.total_cmp(&y.0));
        // (1, a): 0.2 → 0.25, relative 0.05 / 0.25; (2, b): 0.2 → 0.3, 0.1 / 0.3.
        assert_eq!(queued.len(), 2);
        assert_eq!(queued[0].1, Pair::new(s(1), a));
        assert!((queued[0].0 - 0.2).abs() < 1e-12, "{queued:?}");
        assert_eq!(queued[1].1, Pair::new(s(2), b));
        assert!((queued[1].0 - 1.0 / 3.0).abs() < 1e-12, "{queued:?}");
    }

    #[test]
    fn a_ring_keeps_the_last_h_outcomes_and_their_predecessor_links() {
        let params = ModelParams {
            outcomes: 2,
            planning_alpha: 1.0,
        };
        let mut m = Model::new(10, params);
        let a = Action::ALL[3];
        m.record(s(1), a, 1.0, Some(s(5)));
        m.record(s(1), a, 0.0, Some(s(6)));
        m.record(s(1), a, 0.0, Some(s(7))); // replaces the s(5) outcome
        let preds = |m: &Model, st| {
            let mut v = Vec::new();
            m.for_each_predecessor(s(st), |p| v.push(p));
            v
        };
        assert!(preds(&m, 5).is_empty());
        assert_eq!(preds(&m, 6), vec![Pair::new(s(1), a)]);
        assert_eq!(preds(&m, 7), vec![Pair::new(s(1), a)]);
        let mut stored: Vec<_> = m.outcomes(Pair::new(s(1), a)).collect();
        stored.sort_by_key(|o| o.0.map(|n| n.get()));
        assert_eq!(stored, vec![(Some(s(6)), 0.0), (Some(s(7)), 0.0)]);
        assert_eq!(m.pairs_seen(), 1);
        assert!(m.bytes() <= Model::max_bytes(10, 2));
    }
}
