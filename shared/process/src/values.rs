//! Numeric flag values checked before anything is made of them: clap value parsers for
//! seconds, rates and counts that refuse `-1`, `0`, `inf`, `nan`, `1e300` and `1e-300` with
//! the accepted range (so no `Duration` conversion can panic), and one-line argument errors.
//! [`parse_args`] lets negative numbers reach the checks (`--objects -1` is refused by the
//! flag's range, not as clap's `unexpected argument '-1'`).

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

/// A number of `unit` (`mm/min`) from `min` to `max`, finite.
pub fn number(
    min: f64,
    max: f64,
    unit: &'static str,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |text| {
        real(
            text,
            min,
            max,
            format!("expected a number of {unit} from {min} to {max}"),
        )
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

/// Parses the command line like `T::parse()`, but every argument that takes a value (in
/// every subcommand) allows negative numbers, so `--objects -1` reaches the flag's range
/// check instead of clap's `unexpected argument '-1'`; and a refused argument is one line,
/// `BINARY: error: …` (clap's error line naming the flag, without its usage hint), exit
/// code 2. `--help` and `--version` print as usual.
pub fn parse_args<T: clap::Parser>() -> T {
    let name = std::env::args_os()
        .next()
        .and_then(|a| {
            std::path::Path::new(&a)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
        })
        .unwrap_or_else(|| T::command().get_name().to_string());
    let parsed = negative_numbers_reach_values(T::command())
        .try_get_matches()
        .and_then(|mut m| T::from_arg_matches_mut(&mut m));
    match parsed {
        Ok(args) => args,
        // Help, the version, and the help printed for a missing subcommand, as clap prints them.
        Err(e)
            if !e.use_stderr()
                || e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand =>
        {
            e.exit()
        }
        Err(e) => {
            eprintln!("{name}: {}", one_line(&e));
            std::process::exit(2);
        }
    }
}

/// `command` with `allow_negative_numbers` on every argument that takes a value, in it and
/// in all its subcommands.
fn negative_numbers_reach_values(command: clap::Command) -> clap::Command {
    command
        .mut_args(|arg| {
            let takes_value = arg.get_action().takes_values();
            arg.allow_negative_numbers(takes_value)
        })
        .mut_subcommands(negative_numbers_reach_values)
}

/// Clap's error as one line: its first line, or, for a message that continues on the
/// following lines (a missing argument lists them), those joined, without the usage hint.
fn one_line(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty() && !l.starts_with("tip:"))
        .collect();
    if lines.is_empty() {
        "error: bad arguments".into()
    } else {
        lines.join(" ")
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
        assert_eq!(
            number(1.0, 1e5, "mm/min")("inf").unwrap_err(),
            "expected a number of mm/min from 1 to 100000, found inf"
        );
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

    #[test]
    fn negative_numbers_reach_the_values_of_every_subcommand() {
        let command = clap::Command::new("x")
            .arg(clap::Arg::new("n").long("n"))
            .subcommand(clap::Command::new("sub").arg(clap::Arg::new("m").long("m")));
        let m = negative_numbers_reach_values(command.clone())
            .try_get_matches_from(["x", "--n", "-1", "sub", "--m", "-2.5"])
            .unwrap();
        assert_eq!(m.get_one::<String>("n").map(String::as_str), Some("-1"));
        let sub = m.subcommand_matches("sub").unwrap();
        assert_eq!(sub.get_one::<String>("m").map(String::as_str), Some("-2.5"));
        // Without it, clap takes `-1` for a flag.
        assert!(command.try_get_matches_from(["x", "--n", "-1"]).is_err());
        let e = clap::Command::new("x")
            .arg(clap::Arg::new("n").long("n").required(true))
            .try_get_matches_from(["x"])
            .unwrap_err();
        let line = one_line(&e);
        assert!(
            line.starts_with("error: ") && line.contains("--n"),
            "{line}"
        );
        assert!(!line.contains("Usage"), "{line}");
    }
}
