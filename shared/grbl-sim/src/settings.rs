//! GRBL 1.1h's `$` settings as the simulator keeps them: the stock values of
//! `defaults.h` (DEFAULTS_GENERIC), printed by `$$` in the firmware's order and format,
//! changed by `$N=V` with the firmware's checks.

/// GRBL status codes a setting write can give.
pub mod code {
    /// `$N=V` with an N the firmware does not know (STATUS_INVALID_STATEMENT).
    pub const INVALID_STATEMENT: u32 = 3;
    /// A negative value (STATUS_NEGATIVE_VALUE).
    pub const NEGATIVE_VALUE: u32 = 4;
    /// `$20=1` while homing (`$22`) is off (STATUS_SOFT_LIMIT_ERROR).
    pub const SOFT_LIMIT_ERROR: u32 = 10;
}

/// One setting: its number, value and whether `$$` prints it with three decimals.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    number: u32,
    value: f64,
    float: bool,
}

/// The settings of one simulated controller.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    entries: Vec<Entry>,
}

impl Default for Settings {
    fn default() -> Self {
        Settings::stock()
    }
}

impl Settings {
    /// GRBL 1.1h's generic defaults: 250 steps/mm, 500 mm/min, 10 mm/s², 200 mm of
    /// travel, `$10=1` (MPos, no buffer state), no limits, no homing.
    pub fn stock() -> Settings {
        let ints = [
            (0, 10.0),
            (1, 25.0),
            (2, 0.0),
            (3, 0.0),
            (4, 0.0),
            (5, 0.0),
            (6, 0.0),
            (10, 1.0),
        ];
        let floats_a = [(11, 0.010), (12, 0.002)];
        let ints_b = [(13, 0.0), (20, 0.0), (21, 0.0), (22, 0.0), (23, 0.0)];
        let floats_b = [(24, 25.0), (25, 500.0)];
        let ints_c = [(26, 250.0)];
        let floats_c = [(27, 1.0), (30, 1000.0), (31, 0.0)];
        let ints_d = [(32, 0.0)];
        let axes = [
            (100, 250.0),
            (101, 250.0),
            (102, 250.0),
            (110, 500.0),
            (111, 500.0),
            (112, 500.0),
            (120, 10.0),
            (121, 10.0),
            (122, 10.0),
            (130, 200.0),
            (131, 200.0),
            (132, 200.0),
        ];
        let mut entries = Vec::new();
        let mut add = |list: &[(u32, f64)], float: bool| {
            for &(number, value) in list {
                entries.push(Entry {
                    number,
                    value,
                    float,
                });
            }
        };
        add(&ints, false);
        add(&floats_a, true);
        add(&ints_b, false);
        add(&floats_b, true);
        add(&ints_c, false);
        add(&floats_c, true);
        add(&ints_d, false);
        add(&axes, true);
        Settings { entries }
    }

    /// The stock settings with X and Y tuned for pushq: 60,000 mm/min and 10,000 mm/s²,
    /// so a 1.4647 mm step takes about 25 ms (one step per 40 ms frame at 25 fps).
    pub fn fast() -> Settings {
        let mut s = Settings::stock();
        for axis in 0..2 {
            s = s.with(110 + axis, 60_000.0).with(120 + axis, 10_000.0);
        }
        s
    }

    /// These settings with `$number=value` (no checks: for building test machines).
    pub fn with(mut self, number: u32, value: f64) -> Settings {
        if let Some(e) = self.entries.iter_mut().find(|e| e.number == number) {
            e.value = if e.float { value } else { value.trunc() };
        }
        self
    }

    /// The value of `$number` (0 for an unknown number).
    pub fn get(&self, number: u32) -> f64 {
        self.entries
            .iter()
            .find(|e| e.number == number)
            .map_or(0.0, |e| e.value)
    }

    /// The lines `$$` prints, before its `ok`.
    pub fn lines(&self) -> Vec<String> {
        self.entries
            .iter()
            .map(|e| {
                if e.float {
                    format!("${}={:.3}", e.number, e.value)
                } else {
                    format!("${}={}", e.number, e.value as u64)
                }
            })
            .collect()
    }

    /// `$N=V` as `settings_store_global_setting` checks it; `Err(n)` is `error:n`.
    pub fn store(&mut self, number: u32, value: f64) -> Result<(), u32> {
        if value < 0.0 {
            return Err(code::NEGATIVE_VALUE);
        }
        if !self.entries.iter().any(|e| e.number == number) {
            return Err(code::INVALID_STATEMENT);
        }
        if number == 20 && value != 0.0 && self.get(22) == 0.0 {
            return Err(code::SOFT_LIMIT_ERROR);
        }
        *self = std::mem::take(self).with(number, value);
        Ok(())
    }

    /// `$10` bit 0: report machine positions (`MPos`), else work positions (`WPos`).
    pub fn reports_mpos(&self) -> bool {
        (self.get(10) as u32) & 1 != 0
    }

    /// `$10` bit 1: add `Bf:blocks,bytes` to status reports.
    pub fn reports_buffer(&self) -> bool {
        (self.get(10) as u32) & 2 != 0
    }

    pub fn soft_limits(&self) -> bool {
        self.get(20) != 0.0
    }

    pub fn hard_limits(&self) -> bool {
        self.get(21) != 0.0
    }

    pub fn homing(&self) -> bool {
        self.get(22) != 0.0
    }

    /// `$110 + axis`, mm/min.
    pub fn max_rate(&self, axis: usize) -> f64 {
        self.get(110 + axis as u32)
    }

    /// `$120 + axis`, mm/s².
    pub fn acceleration(&self, axis: usize) -> f64 {
        self.get(120 + axis as u32)
    }

    /// `$130 + axis`, mm (positive; machine space is `[-travel, 0]`).
    pub fn max_travel(&self, axis: usize) -> f64 {
        self.get(130 + axis as u32)
    }
}
