//! `pushq-learner`: trains a table headless, reproduces the paper's figures, and (in the
//! pipeline) learns and acts on tracked state.

mod audit;
mod flags;
mod method;
mod policy;
mod reproduce;
mod restore;
mod run;
mod step;
mod train;

use clap::error::ErrorKind;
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

/// The command line. Negative numbers reach the flags' range checks (`--steps -1` is a
/// bad number of steps, not an unknown flag), and a refused value is one line naming the
/// flag, the value and the range, without clap's usage hint.
fn parse() -> Cli {
    let command = Cli::command().mut_subcommands(|sub| {
        sub.mut_args(|arg| {
            let takes_value = arg.get_action().takes_values();
            arg.allow_negative_numbers(takes_value)
        })
    });
    match command
        .try_get_matches()
        .and_then(|m| Cli::from_arg_matches(&m))
    {
        Ok(cli) => cli,
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::ValueValidation | ErrorKind::InvalidValue
            ) =>
        {
            let text = e.render().to_string();
            let line: Vec<&str> = text
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with("For more information"))
                .collect();
            eprintln!("pushq-learner: {}", line.join(" "));
            std::process::exit(2)
        }
        Err(e) => e.exit(),
    }
}
