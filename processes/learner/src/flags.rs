//! The learner's flags whose values the config also holds (α, γ, ε, balls, method
//! parameters): read as any number, then checked by the config's own validation
//! ([`validate`]), which names the flag and the range. Counts and seconds of the learner's
//! own are checked as clap parses them, by `pushq_process::values`.

use pushq_learning::Config;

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
            "method.planning_steps" => "--planning-steps",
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
    fn any_spelling_of_a_number_reaches_the_validation_which_names_the_flag() {
        assert_eq!(number("nan").map(f64::is_nan), Ok(true));
        assert_eq!(number("-1"), Ok(-1.0));
        assert!(number("x").is_err());
        let mut config = Config::default();
        config.agent.epsilon = number("inf").unwrap();
        let e = validate(&config).unwrap_err().to_string();
        assert!(
            e.starts_with("--epsilon: expected a value in [0, 1], got inf"),
            "{e}"
        );
    }
}
