//! Numeric flag values checked before anything is made of them: clap value parsers for
//! seconds, rates and counts that refuse `-1`, `0`, `inf`, `nan`, `1e300` and `1e-300` with
//! the accepted range (so no `Duration` conversion can panic), and one-line argument errors.
//! Flags using them take `allow_negative_numbers = true`, so that `-1` reaches the check
//! instead of clap's `unexpected argument '-1'`.

use std::fmt::Display;
use std::str::FromStr;

/// Seconds from `min` to `max` (both > 0 for a positive duration), finite.
pub fn seconds(min: f64, max: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |text| {
        real(
            text,
            min,
            max,
            format!("expected seconds from {min} to {max}"),
        )
    }
}

/// A rate (per second) from `min` to `max`, finite.
pub fn rate(min: f64, max: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |text| {
        real(
            text,
            min,
            max,
            format!("expected a rate from {min} to {max} per second"),
        )
    }
}

/// A whole number from `min` to `max`; `unit` names what is counted (`frames`, `ms`).
pub fn count<T>(
    min: T,
    max: T,
    unit: &'static str,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync
where
    T: Copy + PartialOrd + Display + FromStr + Send + Sync + 'static,
{
    move |text| {
        let expected = || format!("expected a whole number of {unit} from {min} to {max}");
        // A negative or fractional number fails to parse as an unsigned: say what it is.
        let value: T = text
            .trim()
            .parse()
            .map_err(|_| format!("{}, found {text}", expected()))?;
        if value < min || value > max {
            return Err(format!("{}, found {text}", expected()));
        }
        Ok(value)
    }
}

fn real(text: &str, min: f64, max: f64, expected: String) -> Result<f64, String> {
    let value: f64 = text.trim().parse().ok().unwrap_or(f64::NAN);
    // NaN (also what is no number at all) fails both comparisons.
    if !(value >= min && value <= max) {
        return Err(format!("{expected}, found {text}"));
    }
    Ok(value)
}

/// Parses the command line like `T::parse()`, but a refused argument is one line (clap's
/// `error: …` line, naming the flag, without its usage hint) and exit code 2; `--help`
/// and `--version` print as usual.
pub fn parse_args<T: clap::Parser>() -> T {
    match T::try_parse() {
        Ok(args) => args,
        Err(e) if !e.use_stderr() => e.exit(),
        Err(e) => {
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: bad arguments"));
            std::process::exit(2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_absurd_number_is_refused_with_the_range() {
        let secs = seconds(0.001, 86_400.0);
        for bad in ["-1", "0", "inf", "nan", "1e300", "1e-300", "-inf", "x", ""] {
            let err = secs(bad).unwrap_err();
            assert!(
                err.starts_with("expected seconds from 0.001 to 86400, found "),
                "{bad}: {err}"
            );
        }
        assert_eq!(secs("2.5"), Ok(2.5));
        assert_eq!(rate(0.01, 1000.0)("25"), Ok(25.0));
        assert!(
            rate(0.01, 1000.0)("1e-300")
                .unwrap_err()
                .ends_with("found 1e-300")
        );
        let frames = count(0u64, 1_000_000_000, "frames");
        assert_eq!(frames("10"), Ok(10));
        assert_eq!(
            frames("-1").unwrap_err(),
            "expected a whole number of frames from 0 to 1000000000, found -1"
        );
        assert!(frames("1e300").is_err() && frames("2000000000").is_err());
    }
}
