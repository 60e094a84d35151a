//! Range checks for the learner's number flags, run by clap as it parses: a bad value is
//! refused in one line naming the flag, the value and the accepted range, before a
//! `Duration` or an allocation could panic on it. Values the config also holds (α, γ, ε,
//! balls, method parameters) are checked by the config's own validation ([`validate`]).

use pushq_learning::Config;

/// A whole number of `unit` from `min` to `max` (clap adds the flag and the value).
pub fn whole(
    min: u64,
    max: u64,
    unit: &'static str,
) -> impl Fn(&str) -> Result<u64, String> + Clone + Send + Sync + 'static {
    move |text| match text.trim().parse::<u64>() {
        Ok(n) if (min..=max).contains(&n) => Ok(n),
        _ => Err(format!(
            "expected a whole number of {unit} from {min} to {max}"
        )),
    }
}

/// [`whole`] as a `usize` (counts of things held in memory).
pub fn count(
    min: usize,
    max: usize,
    unit: &'static str,
) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync + 'static {
    let parse = whole(min as u64, max as u64, unit);
    move |text| parse(text).map(|n| n as usize)
}

/// Seconds from `min` to `max`: finite, so that `Duration::from_secs_f64` cannot panic.
pub fn seconds(
    min: f64,
    max: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text| match text.trim().parse::<f64>() {
        Ok(s) if (min..=max).contains(&s) => Ok(s),
        _ => Err(format!("expected seconds from {min} to {max}")),
    }
}

/// A number (any `f64` spelling: `-1`, `inf`, `nan` reach [`validate`], which names the
/// range).
pub fn number(text: &str) -> Result<f64, String> {
    text.trim()
        .parse()
        .map_err(|_| "expected a number".to_string())
}

/// Validates `config` after the flags were applied to it: the config file itself was
/// validated when loaded, so a field out of range now came from its flag, which the line
/// names (`--epsilon: expected a value in [0, 1], got 2`).
pub fn validate(config: &Config) -> anyhow::Result<()> {
    config.validate().map_err(|(field, message)| {
        let flag = match field.as_str() {
            "world.objects" => "--objects",
            "agent.alpha" => "--alpha",
            "agent.gamma" => "--gamma",
            "agent.epsilon" => "--epsilon",
            "method.outcomes" => "--model-outcomes",
            "method.planning_alpha" => "--planning-alpha",
            "method.queue_capacity" => "--queue-capacity",
            "method.threshold" => "--priority-threshold",
            other => other,
        };
        anyhow::anyhow!("{flag}: {message}")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_spellings_are_refused_with_the_range() {
        let steps = whole(1, 1000, "steps");
        for bad in ["-1", "0", "inf", "nan", "1e300", "1e-300", "1001", ""] {
            assert_eq!(
                steps(bad),
                Err("expected a whole number of steps from 1 to 1000".into()),
                "{bad}"
            );
        }
        assert_eq!(steps("1000"), Ok(1000));
        let s = seconds(0.1, 86400.0);
        for bad in ["-1", "0", "inf", "-inf", "nan", "1e300", "1e-300"] {
            assert_eq!(s(bad), Err("expected seconds from 0.1 to 86400".into()));
        }
        assert_eq!(s("0.2"), Ok(0.2));
        assert_eq!(number("nan").map(f64::is_nan), Ok(true));
    }
}
