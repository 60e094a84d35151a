//! pushq-supervisor: runs the processes of a launch file in one iceoryx2 domain, in order,
//! restarts them per policy, prints a status line, and stops them all on Ctrl-C or SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use pushq_launch::{
    DOMAIN_ENV, LaunchFile, NoDomain, Pipeline, ProgramLookup, SignalWaiter, StartError, Wake,
    print_sink,
};
use tracing::{error, info};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, format};
use tracing_subscriber::registry::LookupSpan;

/// Longest sleep of the main loop, so that status samples are drained often enough.
const TICK: Duration = Duration::from_millis(20);

#[derive(Parser)]
#[command(
    version,
    about = "Start a pushq pipeline from a launch file and supervise it"
)]
struct Args {
    /// Launch file (TOML) listing the processes to start, in order.
    #[arg(default_value = "launch/sim.toml")]
    launch_file: PathBuf,
}

/// How the pipeline ended, hence the exit code.
enum Outcome {
    /// Ctrl-C, SIGTERM or SIGHUP: a normal stop.
    Terminated,
    /// A child exited successfully with no restart due: the run is over.
    Finished,
    /// A child failed for good, or the pipeline could not start.
    Failed,
}

fn main() -> ExitCode {
    // Before any thread exists, so that every thread inherits the blocked signals.
    let signals = match SignalWaiter::block_in_this_thread() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("pushq-supervisor: cannot block termination signals: {e}");
            return ExitCode::FAILURE;
        }
    };
    init_tracing();
    let args = Args::parse();
    let launch = match LaunchFile::load(&args.launch_file, &ProgramLookup::beside_current_exe()) {
        Ok(launch) => launch,
        Err(e) => {
            eprintln!("pushq-supervisor: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&launch, &signals) {
        Ok(Outcome::Terminated | Outcome::Finished) => ExitCode::SUCCESS,
        Ok(Outcome::Failed) => ExitCode::FAILURE,
        Err(e) => {
            error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(launch: &LaunchFile, signals: &SignalWaiter) -> anyhow::Result<Outcome> {
    let domain = launch.resolve_domain(std::process::id());
    info!(
        "domain {domain} ({DOMAIN_ENV}={domain}), launch file {}",
        launch.path.display()
    );
    let hooks = NoDomain;
    let mut pipeline = Pipeline::new(launch, &domain, print_sink());
    let outcome = match pipeline.start(&hooks, signals) {
        Err(StartError::Interrupted(t)) => {
            info!("{t} received while starting: stopping the pipeline");
            Outcome::Terminated
        }
        Err(e) => {
            error!("{e}: stopping the pipeline");
            Outcome::Failed
        }
        Ok(()) => {
            info!(
                "pipeline started: {} process(es)",
                pipeline.children().len()
            );
            supervise(launch, &mut pipeline, &hooks, signals)
        }
    };
    let report = pipeline.stop(signals);
    if !report.killed.is_empty() {
        info!("killed: {}", report.killed.join(", "));
    }
    info!("pipeline stopped");
    Ok(outcome)
}

/// The one loop: sleeps in `sigtimedwait` until a child exits, a restart or status line is
/// due, or a termination signal arrives.
fn supervise(
    launch: &LaunchFile,
    pipeline: &mut Pipeline,
    hooks: &NoDomain,
    signals: &SignalWaiter,
) -> Outcome {
    let mut next_status = Instant::now() + launch.status_interval;
    loop {
        if let Err(ended) = pipeline.poll(hooks) {
            return if ended.is_failure() {
                error!("{ended}");
                Outcome::Failed
            } else {
                info!("{ended}");
                Outcome::Finished
            };
        }
        let now = Instant::now();
        if now >= next_status {
            next_status = now + launch.status_interval;
        }
        let wake_at = pipeline
            .next_restart()
            .map_or(next_status, |r| r.min(next_status));
        let timeout = wake_at.saturating_duration_since(now).min(TICK);
        if let Wake::Termination(t) = signals.wait(timeout) {
            info!("{t} received: stopping the pipeline");
            return Outcome::Terminated;
        }
    }
}

/// `[supervisor] message`, or `warn [supervisor] message`, on stderr; `RUST_LOG` filters (default info).
fn init_tracing() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .event_format(SupervisorFormat)
        .init();
}

struct SupervisorFormat;

impl<S, N> FormatEvent<S, N> for SupervisorFormat
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: format::Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        let level = *event.metadata().level();
        // The level goes before the tag so that `[supervisor] <message>` reads the same at
        // every level (and greps the same).
        if level != tracing::Level::INFO {
            write!(writer, "{} ", level.as_str().to_lowercase())?;
        }
        write!(writer, "[supervisor] ")?;
        ctx.field_format().format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}
