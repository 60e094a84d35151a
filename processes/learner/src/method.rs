//! The learning method's flags, shared by `train` and `run`: `--method` and its
//! parameters, resolved against a config's `[method]` table.

use crate::flags;
use anyhow::Result;
use clap::{Args, ValueEnum};
use pushq_learning::method::{MAX_PLANNING_STEPS, MAX_QUEUE};
use pushq_learning::{MethodConfig, ModelParams, SweepParams};
use pushq_process::values;

#[derive(Args, Debug)]
pub struct MethodArgs {
    /// Learning method (overrides [method] kind): parallel Q-learning, Dyna-Q, or
    /// prioritised sweeping.
    #[arg(long, value_enum)]
    method: Option<MethodKind>,
    /// dyna, ps: outcomes h kept per (state, action) pair.
    #[arg(long, value_name = "H", value_parser = values::count(1usize, u8::MAX.into(), "outcomes"))]
    model_outcomes: Option<usize>,
    /// dyna, ps: planning backups K after each real step (ps: at most K).
    #[arg(long, value_name = "K", value_parser = values::count(0usize, MAX_PLANNING_STEPS, "planning backups"))]
    planning_steps: Option<usize>,
    /// dyna, ps: step size of a planning backup towards the model's mean target.
    #[arg(long, value_parser = flags::number)]
    planning_alpha: Option<f64>,
    /// ps: pairs queued at most.
    #[arg(long, value_name = "PAIRS", value_parser = values::count(1usize, MAX_QUEUE, "pairs"))]
    queue_capacity: Option<usize>,
    /// ps: smallest relative priority |δ| / max(|target|, |q|) that is queued.
    #[arg(long, value_parser = flags::number)]
    priority_threshold: Option<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
enum MethodKind {
    Q,
    Dyna,
    Ps,
}

impl MethodArgs {
    /// The method the flags ask for: `--method` (else the config's) with its parameters from
    /// the flags, else the config's own, else the defaults. A parameter the method does not
    /// have is refused rather than ignored.
    pub fn resolve(&self, from_config: MethodConfig) -> Result<MethodConfig> {
        let kind = self.method.unwrap_or(match from_config {
            MethodConfig::Q => MethodKind::Q,
            MethodConfig::Dyna { .. } => MethodKind::Dyna,
            MethodConfig::Ps { .. } => MethodKind::Ps,
        });
        let (model, planning_steps, sweep) = match from_config {
            MethodConfig::Q => (
                ModelParams::default(),
                pushq_learning::method::DEFAULT_PLANNING_STEPS,
                SweepParams::default(),
            ),
            MethodConfig::Dyna {
                model,
                planning_steps,
            } => (model, planning_steps, SweepParams::default()),
            MethodConfig::Ps {
                model,
                planning_steps,
                sweep,
            } => (model, planning_steps, sweep),
        };
        let model = ModelParams {
            outcomes: self.model_outcomes.unwrap_or(model.outcomes),
            planning_alpha: self.planning_alpha.unwrap_or(model.planning_alpha),
        };
        let planning_steps = self.planning_steps.unwrap_or(planning_steps);
        let sweep = SweepParams {
            queue_capacity: self.queue_capacity.unwrap_or(sweep.queue_capacity),
            threshold: self.priority_threshold.unwrap_or(sweep.threshold),
        };
        let model_flags = [
            ("--model-outcomes", self.model_outcomes.is_some()),
            ("--planning-steps", self.planning_steps.is_some()),
            ("--planning-alpha", self.planning_alpha.is_some()),
        ];
        let sweep_flags = [
            ("--queue-capacity", self.queue_capacity.is_some()),
            ("--priority-threshold", self.priority_threshold.is_some()),
        ];
        let refused = match kind {
            MethodKind::Q => model_flags.iter().chain(&sweep_flags).find(|f| f.1),
            MethodKind::Dyna => sweep_flags.iter().find(|f| f.1),
            MethodKind::Ps => None,
        };
        if let Some((flag, _)) = refused {
            let name = kind.to_possible_value().expect("no skipped variants");
            anyhow::bail!("{flag}: not a parameter of --method {}", name.get_name());
        }
        Ok(match kind {
            MethodKind::Q => MethodConfig::Q,
            MethodKind::Dyna => MethodConfig::Dyna {
                model,
                planning_steps,
            },
            MethodKind::Ps => MethodConfig::Ps {
                model,
                planning_steps,
                sweep,
            },
        })
    }
}
