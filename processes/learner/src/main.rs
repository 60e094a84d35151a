//! `pushq-learner`: trains a table headless, reproduces the paper's figures, and (in the
//! pipeline) learns and acts on tracked state.

mod audit;
mod flags;
mod method;
mod policy;
mod reproduce;
mod restore;
mod rig;
mod run;
mod step;
mod train;

use clap::{Parser, Subcommand};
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
    // Negative numbers reach the flags' range checks (`--steps -1` is a bad number of
    // steps, not an unknown flag); a refused value is one line naming the flag and range.
    let cli: Cli = pushq_process::values::parse_args();
    pushq_process::run("pushq-learner", || match cli.command {
        Command::Train(args) => train::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Run(args) => run::run(args),
        Command::Restore(args) => restore::run(args),
        Command::Policy(args) => policy::run(args),
    })
}
