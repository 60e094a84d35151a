//! `pushq-learner reproduce`: the paper's Figs. 8–11 and the methods figure rerun on
//! every core, with plots, CSVs and a report comparing our numbers with the paper's.

use anyhow::{Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use pushq_learning::Config;
use pushq_reproduce::experiments::Figure;
use pushq_reproduce::{Plan, reproduce};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// Folder for report.md, figN.png and figN.csv.
    #[arg(long, value_name = "DIR", default_value = "runs/reproduction")]
    out: PathBuf,
    /// Fewer seeds and steps (under 2 minutes): the same report, noisier.
    #[arg(long)]
    quick: bool,
    /// TOML file with the base [world], [grid], [agent], [reward], [training] tables.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The figures to run, comma-separated, from fig8, fig9, fig10, fig11 and methods
    /// (which also runs fig11, its q); default all.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    figures: Vec<String>,
    /// Seeds of every figure, comma-separated (default 1,2,3; --quick: 1,2 and 1).
    #[arg(long, value_name = "LIST", value_delimiter = ',',
          value_parser = pushq_process::values::count(0u64, u64::MAX, "seed"))]
    seeds: Vec<u64>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: ReproduceArgs) -> Result<()> {
    let base = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    let mut plan = if args.quick {
        Plan::quick(base)
    } else {
        Plan::full(base)
    };
    if !args.figures.is_empty() {
        plan.figures = Vec::new();
        for name in &args.figures {
            match Figure::ALL.iter().find(|f| f.name() == name) {
                Some(&f) => plan.figures.push(f),
                None => {
                    bail!("--figures: expected fig8, fig9, fig10, fig11 or methods, got `{name}`")
                }
            }
        }
    }
    if !args.seeds.is_empty() {
        plan.seeds = args.seeds.clone();
        plan.methods_seeds = args.seeds.clone();
    }
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs  {elapsed} elapsed")
            .expect("static template"),
    );
    let results = reproduce(&plan, &args.out, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    println!(
        "{} runs ({:.2}·10⁹ steps) in {:.0} s; wrote {}/report.md",
        results.runs.len(),
        plan.total_steps() as f64 / 1e9,
        results.seconds,
        args.out.display()
    );
    for (what, ours, ok) in pushq_reproduce::report::checks(&results) {
        println!("  {} {what}: {ours}", if ok { "PASS" } else { "FAIL" });
    }
    Ok(())
}
