//! `pushq-learner`: trains a table headless, reproduces the paper's figures, and (in the
//! pipeline) learns and acts on tracked state.

mod audit;
mod reproduce;
mod restore;
mod run;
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    pushq_process::run("pushq-learner", || match cli.command {
        Command::Train(args) => train::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Run(args) => run::run(args),
        Command::Restore(args) => restore::run(args),
    })
}
