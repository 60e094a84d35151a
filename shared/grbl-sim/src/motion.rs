//! The simulator's planner and motion, in GRBL 1.1h's two stages: up to N planner blocks,
//! each a straight line at its nominal speed (F capped by the axes' max rates, as GRBL's
//! planner does silently), with GRBL's junction-deviation corner speeds; and the step
//! segment buffer (stepper.c): the main loop prepares the trapezoid in segments of 10 ms
//! (ACCELERATION_TICKS_PER_SECOND 100), at most 5 ahead (SEGMENT_BUFFER_SIZE 6), and the
//! stepper executes them at each segment's average speed. So a block leaves the planner
//! (`Bf:` frees it) when its last segment is *prepared*, up to ~50 ms before its steps
//! end; a hold only changes the segments not yet prepared (the prepared ones run out
//! first); and `FS:` (the prepared speed) reads 0 while the last segments still move.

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

/// GRBL's SEGMENT_BUFFER_SIZE 6: one slot stays free, so 5 segments are prepared,
/// the one the stepper executes included.
pub const SEGMENTS: usize = 5;
/// GRBL's segment time, 1 / ACCELERATION_TICKS_PER_SECOND (100), s.
pub const SEGMENT_TIME: f64 = 0.01;
const SUBSTEPS: usize = (SEGMENT_TIME / DT + 0.5) as usize;

/// One prepared step segment: a straight piece of one block run at its average speed.
#[derive(Clone, Copy, Debug)]
struct Segment {
    start: [f64; 3],
    end: [f64; 3],
    duration: f64,
    elapsed: f64,
    /// The block's last segment: when it has run, the block's motion has ended.
    ends_block: bool,
}

/// The blocks planned, the segments prepared from them and the machine's motion.
#[derive(Debug)]
pub struct Planner {
    blocks: VecDeque<Block>,
    capacity: usize,
    /// Machine position (the steps executed), mm.
    pub pos: [f64; 3],
    /// Where the prepared segments end.
    prep_pos: [f64; 3],
    /// GRBL's `prep.current_speed`: the speed at the end of the last prepared segment, mm/s.
    prep_speed: f64,
    segments: VecDeque<Segment>,
    hold: bool,
    /// Blocks whose last segment has been executed, since the planner was made.
    blocks_done: u64,
}

impl Planner {
    pub fn new(capacity: usize) -> Planner {
        Planner {
            blocks: VecDeque::with_capacity(capacity),
            capacity,
            pos: [0.0; 3],
            prep_pos: [0.0; 3],
            prep_speed: 0.0,
            segments: VecDeque::with_capacity(SEGMENTS),
            hold: false,
            blocks_done: 0,
        }
    }

    /// Blocks in the planner (not yet fully prepared), the running one included.
    pub fn len(&self) -> usize {
        self.blocks.len()
    }

    /// No block left in the planner (prepared segments may still run: [`Self::is_idle`]).
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Neither blocks nor segments: the stepper has nothing left to do.
    pub fn is_idle(&self) -> bool {
        self.blocks.is_empty() && self.segments.is_empty()
    }

    pub fn is_full(&self) -> bool {
        self.blocks.len() >= self.capacity
    }

    /// Free blocks, as `Bf:` reports them.
    pub fn available(&self) -> usize {
        self.capacity - self.blocks.len()
    }

    /// Speed of the steps being executed along the path, mm/min (the machine's truth).
    pub fn feed_mm_min(&self) -> f64 {
        self.segments.front().map_or(0.0, |s| {
            let d = (0..3).map(|i| (s.end[i] - s.start[i]).powi(2)).sum::<f64>();
            d.sqrt() / s.duration * 60.0
        })
    }

    /// `st_get_realtime_rate`: the prepared speed, what `FS:` reports while a motion
    /// or hold runs, mm/min. It leads the executed motion by the prepared segments.
    pub fn prepared_feed_mm_min(&self) -> f64 {
        self.prep_speed * 60.0
    }

    /// Blocks whose motion has ended (their last segment executed) since the planner was
    /// made; a cleared block never ends.
    pub fn blocks_done(&self) -> u64 {
        self.blocks_done
    }

    /// Prepared segments not yet executed, the running one included.
    pub fn prepared_segments(&self) -> usize {
        self.segments.len()
    }

    pub fn is_moving(&self) -> bool {
        !self.segments.is_empty() || (!self.hold && !self.blocks.is_empty())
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
            // No block left to blend with: the last one was prepared down to rest (its
            // segments may still run), so this one starts from rest, as on the firmware.
            None => 0.0,
            Some(prev) => junction_speed(prev.unit, prev.nominal, unit, nominal, accels, s),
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

    /// Starts decelerating to a stop along the path (from the segments not yet prepared).
    pub fn hold(&mut self) {
        self.hold = true;
    }

    pub fn resume(&mut self) {
        self.hold = false;
    }

    /// A hold has brought the machine to rest: prepared to zero speed and executed.
    pub fn hold_complete(&self) -> bool {
        self.hold && self.prep_speed == 0.0 && self.segments.is_empty()
    }

    /// Forgets every block and segment (jog cancel after its hold, reset, alarm): stops at
    /// once where the steps are.
    pub fn clear(&mut self) {
        self.blocks.clear();
        self.segments.clear();
        self.prep_speed = 0.0;
        self.prep_pos = self.pos;
        self.hold = false;
    }

    /// Advances the motion by one [`DT`]: the main loop tops the segment buffer up, the
    /// stepper executes.
    pub fn step(&mut self) {
        while self.segments.len() < SEGMENTS && self.prepare_segment() {}
        let mut left = DT;
        while left > 0.0 {
            let Some(seg) = self.segments.front_mut() else {
                break;
            };
            let run = left.min(seg.duration - seg.elapsed);
            seg.elapsed += run;
            left -= run;
            let f = (seg.elapsed / seg.duration).min(1.0);
            for i in 0..3 {
                self.pos[i] = seg.start[i] + (seg.end[i] - seg.start[i]) * f;
            }
            if seg.elapsed >= seg.duration - 1e-12 {
                self.pos = seg.end;
                self.blocks_done += u64::from(seg.ends_block);
                self.segments.pop_front();
            }
        }
    }

    /// `st_prep_segment`: up to 10 ms of the profile of the front block, ending early at
    /// the block's end (the block then leaves the planner) or at the end of a hold's
    /// deceleration. False when there is nothing to prepare.
    fn prepare_segment(&mut self) -> bool {
        if self.blocks.is_empty() || (self.hold && self.prep_speed == 0.0) {
            return false;
        }
        let start = self.prep_pos;
        let mut duration = 0.0;
        let mut ends_block = false;
        for _ in 0..SUBSTEPS {
            let b0 = self.blocks.front().expect("checked above");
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
            let new_speed = if self.prep_speed < limit {
                (self.prep_speed + a * DT).min(limit)
            } else {
                (self.prep_speed - a * DT).max(limit)
            };
            let travel = 0.5 * (self.prep_speed + new_speed) * DT;
            self.prep_speed = new_speed;
            let b = self.blocks.front_mut().expect("checked above");
            // The block's end within this ms: only the time it takes counts.
            duration += DT * (b.remaining / travel.max(1e-12)).min(1.0);
            if travel >= b.remaining || b.remaining < 1e-7 {
                // plan_discard_current_block: its last segment is prepared.
                self.prep_pos = b.target;
                self.blocks.pop_front();
                ends_block = true;
                if self.blocks.is_empty() {
                    self.prep_speed = 0.0;
                }
                break;
            }
            b.remaining -= travel;
            for i in 0..3 {
                self.prep_pos[i] = b.target[i] - b.unit[i] * b.remaining;
            }
            if self.hold && self.prep_speed == 0.0 {
                break;
            }
        }
        self.segments.push_back(Segment {
            start,
            end: self.prep_pos,
            duration,
            elapsed: 0.0,
            ends_block,
        });
        true
    }
}

/// GRBL's junction speed between two blocks (planner.c): `sqrt(a δ sin(θ/2) / (1 -
/// sin(θ/2)))` with `δ = $11`, capped by both nominal speeds; 0 for a reversal.
fn junction_speed(
    prev_unit: [f64; 3],
    prev_nominal: f64,
    unit: [f64; 3],
    nominal: f64,
    accels: [f64; 3],
    s: &Settings,
) -> f64 {
    // GRBL: cos of the angle between the paths, negated.
    let cos = -(0..3).map(|i| prev_unit[i] * unit[i]).sum::<f64>();
    let junction = if cos > 0.999_999 {
        0.0
    } else if cos < -0.999_999 {
        f64::INFINITY
    } else {
        let ju = [0, 1, 2].map(|i| unit[i] - prev_unit[i]);
        let jl = (ju[0].powi(2) + ju[1].powi(2) + ju[2].powi(2)).sqrt();
        let ja = limit_by_axis(accels, ju.map(|v| v / jl));
        let sin_half = (0.5 * (1.0 - cos)).sqrt();
        (ja * s.get(11) * sin_half / (1.0 - sin_half)).sqrt()
    };
    junction.min(nominal).min(prev_nominal)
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
        assert!(p.is_moving() && p.pos[0] < 1.4647);
        run(&mut p, 0.10);
        assert!(p.is_idle());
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
        // The 4-5 prepared segments (40-50 ms at 8.333 mm/s) run out first, then
        // v²/2a = (8.333 mm/s)² / 20 mm/s² = 3.47 mm.
        let d = p.pos[0] - at;
        assert!(d > 3.472 + 0.333 - 0.02 && d < 3.472 + 0.417 + 0.02, "{d}");
    }

    #[test]
    fn a_block_leaves_the_planner_when_its_last_segment_is_prepared() {
        let s = Settings::stock().with(120, 1000.0);
        let mut p = Planner::new(15);
        p.push([0.0; 3], [2.0, 0.0, 0.0], 500.0, &s);
        // 2 mm at 8.33 mm/s: ~0.25 s. 30 ms before the end the block is gone from the
        // planner (Bf: frees it) but the steps still run, and FS: already reads 0.
        run(&mut p, 0.225);
        assert!(p.is_empty() && p.is_moving(), "{p:?}");
        assert_eq!(p.prepared_feed_mm_min(), 0.0);
        assert!(p.feed_mm_min() > 0.0 && p.pos[0] < 2.0);
        run(&mut p, 0.05);
        assert!(p.is_idle() && (p.pos[0] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn collinear_blocks_do_not_stop_between_them() {
        let s = Settings::stock().with(120, 1000.0).with(121, 1000.0);
        let mut p = Planner::new(15);
        p.push([0.0; 3], [5.0, 0.0, 0.0], 500.0, &s);
        p.push([5.0, 0.0, 0.0], [10.0, 0.0, 0.0], 500.0, &s);
        run(&mut p, 0.65);
        // 0.6 s at 8.33 mm/s is 5 mm: the junction is passed at full speed.
        assert!(p.pos[0] > 5.3 && (p.feed_mm_min() - 500.0).abs() < 1e-6);
    }
}
