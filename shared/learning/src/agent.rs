//! The shared Q table and the parallel Q-learning agent of the paper's Fig. 4.
//! Values are `f64`: with γ = 0.5 they fall off as γ^distance, and 100+ cells away
//! they would underflow `f32` to zero and turn the far field into ties.

use crate::StateIndex;
use bytemuck::{Pod, Zeroable};
use pushq_world::Action;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The number type of the table.
pub type QValue = f64;

/// One state's action values: 8 × 8 bytes, exactly one cache line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C, align(64))]
pub struct Row(pub [QValue; Action::COUNT]);

/// `q[state][action]`, contiguous, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct QTable {
    rows: Vec<Row>,
}

impl QTable {
    /// A table of zeros: every action ties until something is learned.
    pub fn zeros(states: usize) -> QTable {
        QTable {
            rows: vec![Row::default(); states],
        }
    }

    pub fn states(&self) -> usize {
        self.rows.len()
    }

    #[inline]
    pub fn row(&self, s: StateIndex) -> &[QValue; Action::COUNT] {
        &self.rows[s.get()].0
    }

    #[inline]
    pub fn get(&self, s: StateIndex, a: Action) -> QValue {
        self.rows[s.get()].0[a.index()]
    }

    pub fn set(&mut self, s: StateIndex, a: Action, v: QValue) {
        self.rows[s.get()].0[a.index()] = v;
    }

    /// The values in row-major order, as written to `q.npy`.
    pub fn values(&self) -> &[QValue] {
        bytemuck::cast_slice(&self.rows)
    }

    /// A table from row-major values; `None` unless the length is a whole number of rows.
    pub fn from_values(values: &[QValue]) -> Option<QTable> {
        if !values.len().is_multiple_of(Action::COUNT) {
            return None;
        }
        let rows = values
            .chunks_exact(Action::COUNT)
            .map(|c| Row(c.try_into().expect("chunk of 8")))
            .collect();
        Some(QTable { rows })
    }
}

/// Learning rate, discount and exploration rate; the paper's values by default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentParams {
    pub alpha: f64,
    pub gamma: f64,
    pub epsilon: f64,
}

impl Default for AgentParams {
    fn default() -> Self {
        AgentParams {
            alpha: 0.1,
            gamma: 0.5,
            epsilon: 0.1,
        }
    }
}

impl AgentParams {
    /// The first parameter outside its range, as `(name, value, expected)`.
    pub fn invalid(&self) -> Option<(&'static str, f64, &'static str)> {
        let checks = [
            (
                "alpha",
                self.alpha,
                self.alpha > 0.0 && self.alpha <= 1.0,
                "in (0, 1]",
            ),
            (
                "gamma",
                self.gamma,
                (0.0..1.0).contains(&self.gamma),
                "in [0, 1)",
            ),
            (
                "epsilon",
                self.epsilon,
                (0.0..=1.0).contains(&self.epsilon),
                "in [0, 1]",
            ),
        ];
        checks
            .into_iter()
            .find(|(_, _, ok, _)| !ok)
            .map(|(n, v, _, e)| (n, v, e))
    }
}

/// One shared table learned from every ball at once.
#[derive(Clone, Debug)]
pub struct Agent {
    table: QTable,
    params: AgentParams,
}

impl Agent {
    pub fn new(table: QTable, params: AgentParams) -> Agent {
        Agent { table, params }
    }

    pub fn table(&self) -> &QTable {
        &self.table
    }

    pub fn into_table(self) -> QTable {
        self.table
    }

    pub fn params(&self) -> AgentParams {
        self.params
    }

    /// `Q(S,a) = max_i q(s_i,a)` for every action.
    #[inline]
    pub fn global_values(&self, states: &[StateIndex]) -> [QValue; Action::COUNT] {
        let mut q = [QValue::NEG_INFINITY; Action::COUNT];
        for &s in states {
            let row = self.table.row(s);
            for (qa, &v) in q.iter_mut().zip(row) {
                // A plain comparison (not `f64::max`, which handles NaN) vectorises.
                if v > *qa {
                    *qa = v;
                }
            }
        }
        q
    }

    /// The greedy action on `Q(S,·)`, ties broken uniformly at random. With no ball in
    /// view every action ties, so the tool wanders.
    pub fn greedy<R: Rng>(&self, states: &[StateIndex], rng: &mut R) -> Action {
        let q = self.global_values(states);
        let best = row_max(&q);
        let ties = q.iter().filter(|&&v| v == best).count();
        let mut pick = if ties > 1 {
            rng.random_range(0..ties)
        } else {
            0
        };
        for (a, &v) in q.iter().enumerate() {
            if v == best {
                if pick == 0 {
                    return Action::ALL[a];
                }
                pick -= 1;
            }
        }
        unreachable!("the maximum is one of the values")
    }

    /// ε-greedy: a uniformly random action with probability ε, else the greedy one.
    pub fn act<R: Rng>(&self, states: &[StateIndex], rng: &mut R) -> Action {
        if self.params.epsilon > 0.0 && rng.random::<f64>() < self.params.epsilon {
            Action::ALL[rng.random_range(0..Action::COUNT)]
        } else {
            self.greedy(states, rng)
        }
    }

    /// Asks the memory system for a row that is about to be read. Rows of the 7 MB
    /// table miss the cache; fetching the next states' rows together overlaps the misses
    /// (a third of a training step before this).
    #[inline]
    pub fn prefetch(&self, s: StateIndex) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            let Some(row) = self.table.rows.get(s.get()) else {
                return;
            };
            let row: *const Row = row;
            // SAFETY: prefetching is a hint; the address is of a live row.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(row.cast()) };
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = s;
    }

    /// `max_b q(s,b)`: what a backup's target takes from its next state.
    #[inline]
    pub fn max_value(&self, s: StateIndex) -> QValue {
        row_max(self.table.row(s))
    }

    /// Overwrites one value (a planning backup's result).
    #[inline]
    pub fn set(&mut self, s: StateIndex, a: Action, v: QValue) {
        self.table.set(s, a, v);
    }

    /// One Q-learning backup of one ball's transition:
    /// `q(s,a) += α [r + γ max_b q(s',b) − q(s,a)]`. `next = None` ends the ball's
    /// episode (it left the plane and was re-placed): then the target is `r` alone.
    #[inline]
    pub fn backup(&mut self, s: StateIndex, a: Action, r: f64, next: Option<StateIndex>) {
        let future = match next {
            Some(n) => row_max(self.table.row(n)),
            None => 0.0,
        };
        let q = &mut self.table.rows[s.get()].0[a.index()];
        *q += self.params.alpha * (r + self.params.gamma * future - *q);
    }
}

/// The largest of 8 values as a tree of 7 comparisons, 3 deep: a linear scan is a chain
/// of 7 dependent `maxsd`s, and this runs once per ball per step.
#[inline]
fn row_max(r: &[QValue; Action::COUNT]) -> QValue {
    #[inline(always)]
    fn max(a: QValue, b: QValue) -> QValue {
        if a > b { a } else { b }
    }
    max(
        max(max(r[0], r[1]), max(r[2], r[3])),
        max(max(r[4], r[5]), max(r[6], r[7])),
    )
}
