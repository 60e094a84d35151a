//! `pushq-motor`: command line over [`pushq_stage::motor::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_process::values;
use pushq_stage::grbl::{Bounds, SettingsPolicy};
use pushq_stage::motor::{MotorOptions, node, run};
use pushq_stage::{AxisMap, MmPerMin, Protocol, StageSpec};
use pushq_world::Millimetres;

/// Drives the two-axis stage from `pushq/command` and reports each command on `pushq/motor`.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Log what would be sent instead of opening a port.
    #[arg(long, conflicts_with = "port")]
    dry_run: bool,
    /// Serial device of the controller (e.g. /dev/ttyUSB0, /dev/serial/by-id/...).
    #[arg(long, value_name = "PATH", required_unless_present = "dry_run")]
    port: Option<PathBuf>,
    /// Controller language: `grbl` (GRBL 1.1 jog mode) or `line` (see pushq-stage's line module).
    #[arg(long, default_value = "grbl")]
    protocol: Protocol,
    /// Serial speed of the port.
    #[arg(long, allow_negative_numbers = true, default_value_t = 115_200,
          value_parser = values::count(300u32, 4_000_000, "bit/s"))]
    baud: u32,
    /// Move per axis of one action (diagonals move this on both axes); default: the
    /// world's step, the one the tables are trained with (`[world] step`).
    #[arg(long, allow_negative_numbers = true, value_name = "MM",
          default_value_t = pushq_world::WorldConfig::default().step.0,
          value_parser = values::number(0.001, 100.0, "mm"))]
    step_mm: f64,
    /// Jog feed rate along the path; default (GRBL): the lowest with which a step from
    /// rest to rest fits 90 % of a frame period at the controller's acceleration, at
    /// least a diagonal step (sqrt 2 x step: GRBL's F is along the path) per frame, at
    /// most what the max rates allow a diagonal.
    #[arg(long, allow_negative_numbers = true, value_name = "F",
          value_parser = values::number(1.0, 100_000.0, "mm/min"))]
    feed_mm_min: Option<f64>,
    /// Commands per second the loop sends (the camera's frame rate): a step must fit in
    /// one period.
    #[arg(long, allow_negative_numbers = true, value_name = "HZ", default_value_t = 25.0,
          value_parser = values::rate(0.01, 10_000.0))]
    fps: f64,
    /// GRBL settings too slow for one step per frame: lower the feed to the max rate and
    /// warn once (the default).
    #[arg(long, conflicts_with = "strict_settings")]
    adapt_feed: bool,
    /// GRBL settings too slow for one step per frame: refuse to start, naming the
    /// settings and the values to set.
    #[arg(long)]
    strict_settings: bool,
    /// Home the machine at start (GRBL `$H`, needs $22=1); the travel bounds then follow
    /// from $130/$131.
    #[arg(long)]
    home: bool,
    /// Travel bounds in machine coordinates (mm, as GRBL's MPos): jogs never leave them.
    #[arg(long, value_name = "XMIN,XMAX,YMIN,YMAX", allow_hyphen_values = true)]
    bounds: Option<Bounds>,
    /// Stop a stage that may be moving when neither a command nor the end of a jog's
    /// motion came for this long (keep it above the longest step).
    #[arg(long, allow_negative_numbers = true, value_name = "MS", default_value_t = 200,
          value_parser = values::count(1u64, 3_600_000, "ms"))]
    deadline_ms: u64,
    /// Unlock after an alarm: `$X` (after a soft reset for GRBL's critical limit alarms);
    /// otherwise commands report Alarm and nothing is sent until someone clears it.
    #[arg(long)]
    unlock_on_alarm: bool,
    /// GRBL `?` status polls per second between commands (0 = none; GRBL asks for at most
    /// 5-10 a second).
    #[arg(long, allow_negative_numbers = true, value_name = "HZ", default_value_t = 5.0,
          value_parser = status_rate)]
    status_hz: f64,
    /// Longest wait for any controller answer.
    #[arg(long, allow_negative_numbers = true, value_name = "MS", default_value_t = 1000,
          value_parser = values::count(1u64, 600_000, "ms"))]
    ack_timeout_ms: u64,
    /// Machine axes as plane axes (plane y points down the image): `x,-y` = machine Y up.
    #[arg(long, value_name = "MX,MY", default_value = "x,-y")]
    axes: AxisMap,
}

/// `--status-hz`: 0 (no polls) or 0.1 to 10 a second (a rate near 0 would make a period
/// no `Duration` holds).
fn status_rate(text: &str) -> Result<f64, String> {
    if text.trim().parse::<f64>() == Ok(0.0) {
        return Ok(0.0);
    }
    values::rate(0.1, 10.0)(text).map_err(|e| e.replacen("expected", "expected 0 (no polls) or", 1))
}

fn main() -> ExitCode {
    pushq_process::run("pushq-motor", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args: Args = values::parse_args();
    let domain = Domain::from_name(&args.domain)?;
    // Before the port opens: a Ctrl-C during the handshake is caught, not fatal.
    let node = node(&domain)?;
    // Both in range (their parsers): the feed is finite and positive.
    let frame_period = 1.0 / args.fps;
    let feed = args
        .feed_mm_min
        .unwrap_or(args.step_mm * std::f64::consts::SQRT_2 / frame_period * 60.0);
    let spec = StageSpec {
        port: if args.dry_run { None } else { args.port },
        protocol: args.protocol,
        baud: args.baud,
        feed: MmPerMin(feed),
        ack_timeout: Duration::from_millis(args.ack_timeout_ms),
        unlock_on_alarm: args.unlock_on_alarm,
        settings_policy: match (args.strict_settings, args.adapt_feed) {
            (true, _) => SettingsPolicy::Strict,
            // --adapt-feed, the default.
            (false, _) => SettingsPolicy::Adapt,
        },
        step: Millimetres(args.step_mm),
        frame_period: Duration::from_secs_f64(frame_period),
        auto_feed: args.feed_mm_min.is_none(),
        home: args.home,
        bounds: args.bounds,
    };
    let mut stage = pushq_stage::open(&spec)?;
    let options = MotorOptions {
        step: Millimetres(args.step_mm),
        axes: args.axes,
        deadline: Duration::from_millis(args.deadline_ms),
        status_interval: (args.status_hz > 0.0)
            .then(|| Duration::from_secs_f64(1.0 / args.status_hz)),
    };
    run(&domain, node, stage.as_mut(), options)?;
    Ok(())
}
