//! `pushq-grbl-sim`: a simulated GRBL 1.1 controller on a pseudo-terminal, for running
//! pushq-motor without hardware (`pushq-motor --port <printed path>`).

use std::process::ExitCode;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::bail;
use clap::Parser;
use pushq_grbl_sim::{Behaviour, GrblSim, Settings, SimOptions};
use pushq_process::values;

/// Prints the slave path of a fresh pty and answers on it as GRBL 1.1 until SIGINT/SIGTERM.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Never answer (a dead or wrong device).
    #[arg(long, conflicts_with_all = ["garbage", "error_every_jog", "delay_ok_ms"])]
    silent: bool,
    /// Answer everything with noise (wrong baud rate).
    #[arg(long, conflicts_with_all = ["error_every_jog", "delay_ok_ms"])]
    garbage: bool,
    /// Answer every jog line with error:N.
    #[arg(long, allow_negative_numbers = true, value_name = "N", conflicts_with = "delay_ok_ms",
          value_parser = values::count(1u32, 255, "error codes"))]
    error_every_jog: Option<u32>,
    /// Answer every line this much later.
    #[arg(long, allow_negative_numbers = true, value_name = "MS",
          value_parser = values::count(1u64, 60_000, "ms"))]
    delay_ok_ms: Option<u64>,
    /// Change a setting from GRBL 1.1h's stock value before start, e.g. `--set 110=5000`
    /// (repeatable).
    #[arg(long = "set", allow_negative_numbers = true, value_name = "N=V",
          value_parser = setting)]
    set: Vec<(u32, f64)>,
    /// Test mode: every Nth jog runs in GRBL's `Run` state (the Jog/Run race).
    #[arg(long, allow_negative_numbers = true, value_name = "N",
          value_parser = values::count(1u64, 1_000_000, "jogs"))]
    run_race_every: Option<u64>,
    /// Serial speed the simulated line keeps: every byte in and out takes 10 bit times.
    #[arg(long, allow_negative_numbers = true, default_value_t = 115_200,
          value_parser = values::count(300u32, 4_000_000, "bit/s"))]
    baud: u32,
    /// Play a GRBL 0.9 controller (its greeting, status reports and `$I`).
    #[arg(long, conflicts_with_all = ["silent", "garbage", "error_every_jog", "delay_ok_ms"])]
    grbl_0_9: bool,
}

/// `N=V` of `--set`: a setting number and a finite value from 0 to 1e6 (GRBL's own
/// check, whether the setting exists, follows at start).
fn setting(spec: &str) -> Result<(u32, f64), String> {
    let parse = || -> Option<(u32, f64)> {
        let (n, v) = spec.split_once('=')?;
        let v: f64 = v.trim().parse().ok()?;
        (0.0..=1e6)
            .contains(&v)
            .then_some((n.trim().parse().ok()?, v))
    };
    parse().ok_or_else(|| {
        format!("expected N=V with V from 0 to 1000000, e.g. 110=5000, found {spec}")
    })
}

fn main() -> ExitCode {
    pushq_process::run("pushq-grbl-sim", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args: Args = values::parse_args();
    let behaviour = if args.silent {
        Behaviour::Silent
    } else if args.garbage {
        Behaviour::Garbage
    } else if let Some(n) = args.error_every_jog {
        Behaviour::ErrorEveryJog(n)
    } else if let Some(ms) = args.delay_ok_ms {
        Behaviour::DelayOk(Duration::from_millis(ms))
    } else if args.grbl_0_9 {
        Behaviour::Grbl09
    } else {
        Behaviour::Normal
    };
    let (tx, rx) = mpsc::channel();
    ctrlc::set_handler(move || {
        let _ = tx.send(());
    })?;
    let mut settings = Settings::stock();
    for &(n, v) in &args.set {
        if settings.store(n, v).is_err() {
            bail!(
                "--set {n}={v}: GRBL 1.1h refuses ${n}={v} (unknown setting, or $20=1 without $22=1)"
            );
        }
    }
    let sim = GrblSim::start(SimOptions {
        behaviour,
        settings,
        run_race_every: args.run_race_every,
        baud: args.baud,
        ..SimOptions::default()
    })?;
    // The one line on stdout: scripts read the path from it.
    println!("{}", sim.path().display());
    tracing::info!(
        "pushq-grbl-sim: GRBL 1.1h ({behaviour:?}, {} baud) on {}",
        args.baud,
        sim.path().display()
    );
    rx.recv()?;
    let c = sim.counters();
    tracing::info!(
        "pushq-grbl-sim: {} lines, {} jogs ({} in Run, {} waited for planner room), {} status \
         queries, {} jog cancels ({} ignored), {} feed holds, {} soft resets, alarms {:?}, \
         {} overflowed bytes; machine at {:?}",
        c.lines.len(),
        c.jogs_accepted,
        c.run_races,
        c.held_lines,
        c.status_queries,
        c.jog_cancels,
        c.jog_cancels_ignored,
        c.feed_holds,
        c.soft_resets,
        c.alarms,
        c.overflowed_bytes,
        sim.snapshot().mpos
    );
    Ok(())
}
