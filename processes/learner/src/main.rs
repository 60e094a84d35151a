//! `pushq-learner`: trains a table headless, reproduces the paper's figures, and (in the
//! pipeline) learns and acts on tracked state.

mod audit;
mod method;
mod policy;
mod reproduce;
mod restore;
mod run;
mod train;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "pushq's parallel Q-learning process")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a table in the simulated world, without the pipeline.
    Train(train::TrainArgs),
    /// Rerun the paper's Figs. 8–11 and compare (plots, CSVs, report.md).
    Reproduce(reproduce::ReproduceArgs),
    /// The pipeline's learner: act on tracked state, publish motor commands.
    Run(run::RunArgs),
    /// Make a kept checkpoint of a learner's folder (best/ by default) its current table.
    Restore(restore::RestoreArgs),
    /// Draw a table's value map and greedy field to a PNG.
    Policy(policy::PolicyArgs),
}

fn main() -> ExitCode {
    let cli = parse();
    pushq_process::run("pushq-learner", || match cli.command {
        Command::Train(args) => train::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Run(args) => run::run(args),
        Command::Restore(args) => restore::run(args),
        Command::Policy(args) => policy::run(args),
    })
}

/// The command line, with the value checks the subcommands' own argument types cannot
/// express: `train --steps 0` would train nothing and exit 0.
fn parse() -> Cli {
    let command = Cli::command().mut_subcommand("train", |train| {
        train.mut_arg("steps", |steps| steps.value_parser(at_least_one_step))
    });
    Cli::from_arg_matches(&command.get_matches()).unwrap_or_else(|e| e.exit())
}

fn at_least_one_step(value: &str) -> Result<u64, String> {
    match value.parse::<u64>() {
        Ok(0) => Err("expected at least 1 step".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("expected a whole number of steps ({e})")),
    }
}
