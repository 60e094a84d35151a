//! The jog line grammar of GRBL 1.1 (`$J=` followed by G-code words), with the error
//! codes GRBL gives for each way a jog line can be wrong.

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

/// Parses the words after `$J=` (already upper-cased, whitespace removed, as GRBL's
/// line reader does). `Err(n)` is GRBL's `error:n`.
pub fn parse(words: &str) -> Result<Jog, u32> {
    let bytes = words.as_bytes();
    let mut i = 0;
    let mut axes = [None; 3];
    let mut feed = None;
    let mut relative = false;
    let mut inches = false;
    let mut machine_coordinates = false;
    let (mut distance_set, mut units_set) = (false, false);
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
        let value: f64 = words[start..i].parse().map_err(|_| code::BAD_NUMBER)?;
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
}
