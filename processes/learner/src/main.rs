//! `pushq-learner`: trains a table headless, reproduces the paper's figures, and (in the
//! pipeline) learns and acts on tracked state.

mod reproduce;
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(args) => train::run(args),
        Command::Reproduce(args) => reproduce::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pushq-learner: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
