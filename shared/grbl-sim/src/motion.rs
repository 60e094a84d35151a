//! The simulator's planner and motion: up to N blocks, each a straight line at its
//! nominal speed (F capped by the axes' max rates, as GRBL's planner does silently),
//! accelerated and decelerated at the axes' acceleration with GRBL's junction-deviation
//! corner speeds, integrated in 1 ms steps. A hold decelerates along the planned path.

use std::collections::VecDeque;

use crate::settings::Settings;

/// Integration step, s.
pub const DT: f64 = 0.001;

#[derive(Clone, Copy, Debug)]
struct Block {
    target: [f64; 3],
    unit: [f64; 3],
    length: f64,
    remaining: f64,
    /// mm/s, F capped by the max rates along this direction.
    nominal: f64,
    /// mm/s², the acceleration the axes allow along this direction.
    accel: f64,
    /// Highest speed at the junction with the previous block, mm/s.
    max_entry: f64,
}

/// GRBL's `limit_value_by_axis_maximum`: the largest value along `unit` that keeps
/// every axis within its own limit.
fn limit_by_axis(limits: [f64; 3], unit: [f64; 3]) -> f64 {
    let mut v = f64::INFINITY;
    for i in 0..3 {
        if unit[i] != 0.0 {
            v = v.min(limits[i] / unit[i].abs());
        }
    }
    v
}

/// The blocks planned and the machine's motion along them.
#[derive(Debug)]
pub struct Planner {
    blocks: VecDeque<Block>,
    capacity: usize,
    /// Machine position, mm.
    pub pos: [f64; 3],
    /// Speed along the path, mm/s.
    speed: f64,
    hold: bool,
}

impl Planner {
    pub fn new(capacity: usize) -> Planner {
        Planner {
            blocks: VecDeque::with_capacity(capacity),
            capacity,
            pos: [0.0; 3],
            speed: 0.0,
            hold: false,
        }
    }

    /// Blocks in the planner, the running one included.
    pub fn len(&self) -> usize {
        self.blocks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    pub fn is_full(&self) -> bool {
        self.blocks.len() >= self.capacity
    }

    /// Free blocks, as `Bf:` reports them.
    pub fn available(&self) -> usize {
        self.capacity - self.blocks.len()
    }

    /// Speed along the path, mm/min.
    pub fn feed_mm_min(&self) -> f64 {
        self.speed * 60.0
    }

    pub fn is_moving(&self) -> bool {
        self.speed > 0.0 || (!self.hold && !self.blocks.is_empty())
    }

    /// Plans a straight line from the end of the last block to `target` at `feed`
    /// mm/min; a zero-length line plans nothing (GRBL's PLAN_EMPTY_BLOCK).
    pub fn push(&mut self, from: [f64; 3], target: [f64; 3], feed_mm_min: f64, s: &Settings) {
        let delta = [
            target[0] - from[0],
            target[1] - from[1],
            target[2] - from[2],
        ];
        let length = (delta[0].powi(2) + delta[1].powi(2) + delta[2].powi(2)).sqrt();
        if length < 1e-6 {
            return;
        }
        let unit = delta.map(|d| d / length);
        let rates = [0, 1, 2].map(|i| s.max_rate(i) / 60.0);
        let accels = [0, 1, 2].map(|i| s.acceleration(i).max(1e-3));
        let nominal = (feed_mm_min / 60.0)
            .min(limit_by_axis(rates, unit))
            .max(1e-6);
        let accel = limit_by_axis(accels, unit);
        let max_entry = match self.blocks.back() {
            None => 0.0,
            Some(prev) => {
                // GRBL: cos of the angle between the paths, negated.
                let cos = -(0..3).map(|i| prev.unit[i] * unit[i]).sum::<f64>();
                let junction = if cos > 0.999_999 {
                    0.0
                } else if cos < -0.999_999 {
                    f64::INFINITY
                } else {
                    let ju = [0, 1, 2].map(|i| unit[i] - prev.unit[i]);
                    let jl = (ju[0].powi(2) + ju[1].powi(2) + ju[2].powi(2)).sqrt();
                    let ja = limit_by_axis(accels, ju.map(|v| v / jl));
                    let sin_half = (0.5 * (1.0 - cos)).sqrt();
                    (ja * s.get(11) * sin_half / (1.0 - sin_half)).sqrt()
                };
                junction.min(nominal).min(prev.nominal)
            }
        };
        self.blocks.push_back(Block {
            target,
            unit,
            length,
            remaining: length,
            nominal,
            accel,
            max_entry,
        });
    }

    /// Starts decelerating to a stop along the path.
    pub fn hold(&mut self) {
        self.hold = true;
    }

    pub fn resume(&mut self) {
        self.hold = false;
    }

    /// A hold has brought the machine to rest.
    pub fn hold_complete(&self) -> bool {
        self.hold && self.speed == 0.0
    }

    /// Forgets every block (jog cancel after its hold, reset, alarm): stops at once.
    pub fn clear(&mut self) {
        self.blocks.clear();
        self.speed = 0.0;
        self.hold = false;
    }

    /// Advances the motion by one [`DT`].
    pub fn step(&mut self) {
        let Some(b0) = self.blocks.front() else {
            self.speed = 0.0;
            return;
        };
        // The exit speed of the running block: each later block must still be able to
        // stop by the end of the plan.
        let mut next_entry = 0.0_f64;
        for b in self.blocks.iter().skip(1).rev() {
            next_entry = b
                .max_entry
                .min((next_entry.powi(2) + 2.0 * b.accel * b.length).sqrt());
        }
        let limit = if self.hold {
            0.0
        } else {
            b0.nominal
                .min((next_entry.powi(2) + 2.0 * b0.accel * b0.remaining).sqrt())
        };
        let a = b0.accel;
        let new_speed = if self.speed < limit {
            (self.speed + a * DT).min(limit)
        } else {
            (self.speed - a * DT).max(limit)
        };
        let mut travel = 0.5 * (self.speed + new_speed) * DT;
        self.speed = new_speed;
        while travel > 0.0 {
            let Some(b) = self.blocks.front_mut() else {
                self.speed = 0.0;
                return;
            };
            if travel >= b.remaining || b.remaining < 1e-7 {
                travel -= b.remaining;
                self.pos = b.target;
                self.blocks.pop_front();
            } else {
                b.remaining -= travel;
                travel = 0.0;
                for i in 0..3 {
                    self.pos[i] = b.target[i] - b.unit[i] * b.remaining;
                }
            }
        }
        if self.blocks.is_empty() {
            self.speed = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(p: &mut Planner, seconds: f64) {
        for _ in 0..(seconds / DT).round() as usize {
            p.step();
        }
    }

    #[test]
    fn a_stock_jog_is_capped_and_accelerated() {
        let s = Settings::stock();
        let mut p = Planner::new(15);
        // F3000 is capped to $110 = 500 mm/min; at 10 mm/s² a 1.4647 mm step never
        // reaches it: 2 sqrt(s/a) = 0.765 s.
        p.push([0.0; 3], [1.4647, 0.0, 0.0], 3000.0, &s);
        run(&mut p, 0.70);
        assert!(!p.is_empty() && p.pos[0] < 1.4647);
        run(&mut p, 0.10);
        assert!(p.is_empty());
        assert!((p.pos[0] - 1.4647).abs() < 1e-9);
        p.push(p.pos, [21.4647, 0.0, 0.0], 3000.0, &s);
        run(&mut p, 1.5);
        assert!(
            (p.feed_mm_min() - 500.0).abs() < 1e-6,
            "{}",
            p.feed_mm_min()
        );
    }

    #[test]
    fn a_hold_decelerates_at_the_acceleration() {
        let s = Settings::stock();
        let mut p = Planner::new(15);
        p.push([0.0; 3], [50.0, 0.0, 0.0], 500.0, &s);
        run(&mut p, 2.0);
        let at = p.pos[0];
        p.hold();
        run(&mut p, 1.0);
        assert!(p.hold_complete());
        // v²/2a = (8.333 mm/s)² / 20 mm/s² = 3.47 mm.
        assert!((p.pos[0] - at - 3.472).abs() < 0.02, "{}", p.pos[0] - at);
    }

    #[test]
    fn collinear_blocks_do_not_stop_between_them() {
        let s = Settings::stock().with(120, 1000.0).with(121, 1000.0);
        let mut p = Planner::new(15);
        p.push([0.0; 3], [5.0, 0.0, 0.0], 500.0, &s);
        p.push([5.0, 0.0, 0.0], [10.0, 0.0, 0.0], 500.0, &s);
        run(&mut p, 0.6);
        // 0.6 s at 8.33 mm/s is 5 mm: the junction is passed at full speed.
        assert!(p.pos[0] > 4.9 && (p.feed_mm_min() - 500.0).abs() < 1e-6);
    }
}
