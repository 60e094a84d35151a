//! The jog line grammar of GRBL 1.1 (`$J=` followed by G-code words) and the few G-code
//! words the simulator runs (G0/G1 moves in `Run`), with the error codes GRBL gives for
//! each way a line can be wrong.

/// GRBL 1.1 status codes the parser produces (`error:N`).
pub mod code {
    /// Expected command letter.
    pub const EXPECTED_LETTER: u32 = 1;
    /// Bad number format.
    pub const BAD_NUMBER: u32 = 2;
    /// Value < 0.0 for a value that must be positive.
    pub const NEGATIVE_VALUE: u32 = 4;
    /// Invalid jog command (a word or G-code a jog does not allow).
    pub const INVALID_JOG: u32 = 16;
    /// Undefined feed rate (a jog line without `F`).
    pub const UNDEFINED_FEED: u32 = 22;
    /// Repeated word in one block.
    pub const REPEATED_WORD: u32 = 25;
    /// No axis words in a block that needs them.
    pub const NO_AXIS_WORDS: u32 = 26;
}

/// One parsed jog: a target given relative (G91) or absolute (G90) in mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Jog {
    /// Axis words (X, Y, Z) in mm; `None` = axis not named.
    pub axes: [Option<f64>; 3],
    pub relative: bool,
    /// G53: absolute in machine coordinates (the simulator has no work offsets, so it
    /// only matters that it is accepted).
    pub machine_coordinates: bool,
    pub feed_mm_min: f64,
}

impl Jog {
    /// Where this jog ends when started from `from`.
    pub fn target(&self, from: [f64; 3]) -> [f64; 3] {
        let mut to = from;
        for (i, v) in self.axes.iter().enumerate() {
            if let Some(v) = v {
                to[i] = if self.relative { from[i] + v } else { *v };
            }
        }
        to
    }
}

/// The words of one line as (letter, value), split as GRBL's parser reads them.
fn words(line: &str) -> Result<Vec<(u8, f64)>, u32> {
    let bytes = line.as_bytes();
    let mut i = 0;
    let mut out = Vec::new();
    while i < bytes.len() {
        let letter = bytes[i];
        if !letter.is_ascii_uppercase() {
            return Err(code::EXPECTED_LETTER);
        }
        i += 1;
        let start = i;
        while i < bytes.len()
            && (bytes[i].is_ascii_digit() || matches!(bytes[i], b'.' | b'-' | b'+'))
        {
            i += 1;
        }
        let value: f64 = line[start..i].parse().map_err(|_| code::BAD_NUMBER)?;
        out.push((letter, value));
    }
    Ok(out)
}

/// Parses the words after `$J=` (already upper-cased, whitespace removed, as GRBL's
/// line reader does). `Err(n)` is GRBL's `error:n`.
pub fn parse(line: &str) -> Result<Jog, u32> {
    let mut axes = [None; 3];
    let mut feed = None;
    let mut relative = false;
    let mut inches = false;
    let mut machine_coordinates = false;
    let (mut distance_set, mut units_set) = (false, false);
    for (letter, value) in words(line)? {
        match letter {
            b'G' => {
                if value == 90.0 || value == 91.0 {
                    if distance_set {
                        return Err(code::REPEATED_WORD);
                    }
                    distance_set = true;
                    relative = value == 91.0;
                } else if value == 20.0 || value == 21.0 {
                    if units_set {
                        return Err(code::REPEATED_WORD);
                    }
                    units_set = true;
                    inches = value == 20.0;
                } else if value == 53.0 {
                    machine_coordinates = true;
                } else {
                    return Err(code::INVALID_JOG);
                }
            }
            b'X' | b'Y' | b'Z' => {
                let axis = (letter - b'X') as usize;
                if axes[axis].is_some() {
                    return Err(code::REPEATED_WORD);
                }
                axes[axis] = Some(value);
            }
            b'F' => {
                if feed.is_some() {
                    return Err(code::REPEATED_WORD);
                }
                if value < 0.0 {
                    return Err(code::NEGATIVE_VALUE);
                }
                feed = Some(value);
            }
            // Line numbers are allowed in any block.
            b'N' => {}
            _ => return Err(code::INVALID_JOG),
        }
    }
    let mut feed_mm_min = feed.ok_or(code::UNDEFINED_FEED)?;
    if axes.iter().all(Option::is_none) {
        return Err(code::NO_AXIS_WORDS);
    }
    if inches {
        for v in axes.iter_mut().flatten() {
            *v *= 25.4;
        }
        feed_mm_min *= 25.4;
    }
    Ok(Jog {
        axes,
        relative,
        machine_coordinates,
        feed_mm_min,
    })
}

/// The G-code parser's modal state (GRBL's `gc_state`) as far as the simulator keeps
/// it: distance mode, units, motion mode and feed. A soft reset restores the default.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Modal {
    pub relative: bool,
    pub inches: bool,
    /// G0 (rapid, at the axes' max rates) rather than G1 (at F).
    pub rapid: bool,
    /// mm/min; 0 = never set (a G1 then is `error:22`).
    pub feed_mm_min: f64,
}

impl Default for Modal {
    /// GRBL's power-up state: G0 G90 G21, no feed.
    fn default() -> Self {
        Modal {
            relative: false,
            inches: false,
            rapid: true,
            feed_mm_min: 0.0,
        }
    }
}

/// A motion a G-code line asks for: its target (mm, machine) and feed (mm/min,
/// infinite for G0: the planner caps it at the max rates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    pub target: [f64; 3],
    pub feed_mm_min: f64,
}

/// One G-code line from `from` (G0, G1, G20/G21, G90/G91, G53, F, X/Y/Z, N; anything
/// else is `error:20`, unsupported here). The modal state changes only when the line is
/// accepted, as GRBL commits it. `Ok(None)`: a line without axis words (modal only).
pub fn parse_gcode(line: &str, modal: &mut Modal, from: [f64; 3]) -> Result<Option<Motion>, u32> {
    const UNSUPPORTED: u32 = 20;
    let mut next = *modal;
    let mut axes: [Option<f64>; 3] = [None; 3];
    let mut feed = None;
    for (letter, value) in words(line)? {
        match letter {
            b'G' => match value {
                0.0 => next.rapid = true,
                1.0 => next.rapid = false,
                20.0 => next.inches = true,
                21.0 => next.inches = false,
                90.0 => next.relative = false,
                91.0 => next.relative = true,
                53.0 => {}
                _ => return Err(UNSUPPORTED),
            },
            b'X' | b'Y' | b'Z' => {
                let axis = (letter - b'X') as usize;
                if axes[axis].replace(value).is_some() {
                    return Err(code::REPEATED_WORD);
                }
            }
            b'F' => {
                if feed.replace(value).is_some() {
                    return Err(code::REPEATED_WORD);
                }
                if value < 0.0 {
                    return Err(code::NEGATIVE_VALUE);
                }
            }
            b'N' => {}
            _ => return Err(UNSUPPORTED),
        }
    }
    let scale = if next.inches { 25.4 } else { 1.0 };
    if let Some(f) = feed {
        next.feed_mm_min = f * scale;
    }
    let motion = if axes.iter().all(Option::is_none) {
        None
    } else {
        if !next.rapid && next.feed_mm_min <= 0.0 {
            return Err(code::UNDEFINED_FEED);
        }
        let mut target = from;
        for (i, v) in axes.iter().enumerate() {
            if let Some(v) = v {
                target[i] = if next.relative {
                    from[i] + v * scale
                } else {
                    v * scale
                };
            }
        }
        Some(Motion {
            target,
            feed_mm_min: if next.rapid {
                f64::INFINITY
            } else {
                next.feed_mm_min
            },
        })
    };
    *modal = next;
    Ok(motion)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_jog_parses() {
        let j = parse("G91G21X1.5Y-0.250F2000").unwrap();
        assert_eq!(j.axes, [Some(1.5), Some(-0.25), None]);
        assert!(j.relative);
        assert_eq!(j.feed_mm_min, 2000.0);
        assert_eq!(j.target([1.0, 1.0, 0.0]), [2.5, 0.75, 0.0]);
    }

    #[test]
    fn absolute_is_the_default_and_inches_convert() {
        let j = parse("G20X1F10").unwrap();
        assert!(!j.relative);
        assert_eq!(j.target([5.0, 5.0, 0.0]), [25.4, 5.0, 0.0]);
        assert_eq!(j.feed_mm_min, 254.0);
    }

    #[test]
    fn bad_jogs_give_grbls_codes() {
        assert_eq!(parse("G91X1"), Err(code::UNDEFINED_FEED));
        assert_eq!(parse("G91F100"), Err(code::NO_AXIS_WORDS));
        assert_eq!(parse("G0X1F100"), Err(code::INVALID_JOG));
        assert_eq!(parse("M3X1F100"), Err(code::INVALID_JOG));
        assert_eq!(parse("X1X2F100"), Err(code::REPEATED_WORD));
        assert_eq!(parse("X1.2.3F100"), Err(code::BAD_NUMBER));
        assert_eq!(parse("1X1F100"), Err(code::EXPECTED_LETTER));
        assert_eq!(parse("X1F-5"), Err(code::NEGATIVE_VALUE));
    }

    #[test]
    fn gcode_is_modal_and_committed_only_when_accepted() {
        let mut m = Modal::default();
        assert_eq!(
            parse_gcode("G1X1", &mut m, [0.0; 3]),
            Err(code::UNDEFINED_FEED)
        );
        assert_eq!(m, Modal::default(), "a refused line changes nothing");
        let g = parse_gcode("G91G1X1F600", &mut m, [1.0, 0.0, 0.0]).unwrap();
        assert_eq!(
            g.map(|g| (g.target, g.feed_mm_min)),
            Some(([2.0, 0.0, 0.0], 600.0))
        );
        let g = parse_gcode("Y-2", &mut m, [2.0, 0.0, 0.0])
            .unwrap()
            .unwrap();
        assert_eq!((g.target, g.feed_mm_min), ([2.0, -2.0, 0.0], 600.0));
        assert_eq!(parse_gcode("G90", &mut m, [0.0; 3]), Ok(None));
        let g = parse_gcode("G0X5", &mut m, [2.0, -2.0, 0.0])
            .unwrap()
            .unwrap();
        assert_eq!(g.target, [5.0, -2.0, 0.0]);
        assert!(g.feed_mm_min.is_infinite());
        assert_eq!(parse_gcode("M3S100", &mut m, [0.0; 3]), Err(20));
    }
}
