//! `pushq-profile`: command line over [`pushq_latency::profile`] (attach to a running
//! pipeline's domain) and [`pushq_latency::plot`] (redraw latency.png from a samples.csv).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use pushq_latency::{ProfileOptions, TableOutput, plot, profile, read_csv};
use pushq_messages::{DOMAIN_ENV, Domain, wait_for_pipeline};
use pushq_process::values;

/// Per-stage latency of a running pushq pipeline: a passive subscriber of pushq/state and
/// pushq/motor (each motor report carries its command's stamps), polled every 2 ms. Without
/// motor reports (sim --no-motor-report, no pushq-motor) only the tracker-side stages are
/// measured. Prints a table every second; on exit (--duration over, SIGINT or SIGTERM)
/// writes DIR/summary.json, DIR/samples.csv and DIR/latency.png. A domain in which no
/// pushq process comes alive within --wait-s (a typo'd --domain) is refused, nothing
/// written.
#[derive(Debug, Parser)]
#[command(version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Redraw the latency plot from a samples.csv written by an earlier run.
    Plot(PlotArgs),
}

#[derive(Debug, Args)]
struct RunArgs {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Stop after S seconds (default: until SIGINT / SIGTERM).
    #[arg(long, value_name = "S", allow_negative_numbers = true,
          value_parser = values::seconds(0.001, 1e7))]
    duration: Option<f64>,
    /// Folder for summary.json, samples.csv and latency.png (created if absent).
    #[arg(long, value_name = "DIR", default_value = "runs/profile")]
    out: PathBuf,
    /// No live table (the summary still goes to the files).
    #[arg(long)]
    quiet: bool,
    /// Seconds to wait for a process of the domain before refusing it (nothing written).
    #[arg(long, value_name = "S", default_value_t = 5.0, allow_negative_numbers = true,
          value_parser = values::seconds(0.0, 3600.0))]
    wait_s: f64,
}

#[derive(Debug, Args)]
struct PlotArgs {
    /// samples.csv of a pushq-profile run.
    #[arg(long, value_name = "FILE")]
    csv: PathBuf,
    /// PNG to write.
    #[arg(long, value_name = "PNG")]
    out: PathBuf,
}

fn main() -> ExitCode {
    let cli: Cli = values::parse_args();
    pushq_process::run("pushq-profile", || match cli.command {
        Some(Command::Plot(args)) => redraw(&args),
        None => attach(&cli.run),
    })
}

fn attach(args: &RunArgs) -> anyhow::Result<()> {
    // Both in range already (their value parsers).
    let duration = args.duration.map(Duration::from_secs_f64);
    let domain = Domain::from_name(&args.domain)?;
    // Before the profiler's node: none of its own nodes counts yet.
    wait_for_pipeline(&domain, Duration::from_secs_f64(args.wait_s), 0)?;
    let table = if args.quiet {
        TableOutput::Off
    } else if std::io::stdout().is_terminal() {
        TableOutput::Redraw
    } else {
        TableOutput::Append
    };
    let opts = ProfileOptions {
        duration,
        out: args.out.clone(),
        table,
    };
    profile(&domain, &opts).with_context(|| format!("domain {}", domain.name()))?;
    Ok(())
}

fn redraw(args: &PlotArgs) -> anyhow::Result<()> {
    let samples = read_csv(&args.csv)?;
    let title = format!("pushq latency per stage, {}", args.csv.display());
    plot::draw(&samples, &args.out, &title)?;
    tracing::info!(
        stages = plot::drawn(&samples).len(),
        png = %args.out.display(),
        "plot written"
    );
    Ok(())
}
