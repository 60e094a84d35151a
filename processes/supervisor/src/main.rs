//! pushq-supervisor: runs the processes of a launch file in one iceoryx2 domain, in order,
//! restarts them per policy, prints a status line, and stops them all on Ctrl-C or SIGTERM.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use pushq_launch::{
    DOMAIN_ENV, DomainChoice, LaunchFile, Pipeline, ProgramLookup, SUPERVISOR_ENV, SignalWaiter,
    Stale, StartError, StatusMonitor, Wake, clean_stale_domains, finish_domain, list_domains,
    print_sink,
};
use pushq_messages::Domain;
use pushq_messages::iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use tracing::{error, info, warn};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, format};
use tracing_subscriber::registry::LookupSpan;

/// Longest sleep of the main loop; SIGCHLD and messages wake it earlier.
const SAFETY_TICK: Duration = Duration::from_millis(200);
/// Loop period while a restarted process is to become ready again.
const READINESS_TICK: Duration = Duration::from_millis(20);

#[derive(Parser)]
#[command(
    version,
    about = "Start a pushq pipeline from a launch file and supervise it"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Args {
    /// Launch file (TOML) listing the processes to start, in order.
    #[arg(default_value = "launch/sim.toml")]
    launch_file: PathBuf,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Remove the files of every pushq domain that no live process uses (what killed
    /// pipelines left in /dev/shm and /tmp/iceoryx2), and say what was removed. A domain
    /// with a live node is never touched.
    Clean,
    /// Show the pushq domains on this host, each with its processes (iceoryx2 nodes, alive
    /// or dead) and services, on stdout. Only reads.
    List,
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
    if let Some(Command::List) = args.command {
        let domains = list_domains();
        if domains.is_empty() {
            println!("no pushq domain on this host");
        }
        for d in &domains {
            println!("{d}");
        }
        return ExitCode::SUCCESS;
    }
    if let Some(Command::Clean) = args.command {
        let removed = clean_stale_domains(Stale::Idle, "");
        for r in &removed {
            info!("removed domain {}: {} file(s)", r.domain, r.files);
        }
        info!("{} stale domain(s) removed", removed.len());
        return ExitCode::SUCCESS;
    }
    if let Some(parent) = supervising_parent() {
        eprintln!(
            "pushq-supervisor: {SUPERVISOR_ENV}={parent}: started under pushq-supervisor (pid {parent}); a supervisor does not run under another (does a process of its launch file start one?)"
        );
        return ExitCode::from(2);
    }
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
    let name = launch.resolve_domain(std::process::id());
    let domain = Domain::from_name(&name).with_context(|| launch.path.display().to_string())?;
    // What supervisors killed with SIGKILL left (their children died with them).
    for r in clean_stale_domains(Stale::DeadSupervisors, &name) {
        info!(
            "removed stale domain {} of a supervisor no longer running: {} file(s)",
            r.domain, r.files
        );
    }
    info!(
        "domain {name} ({DOMAIN_ENV}={name}), launch file {}",
        launch.path.display()
    );
    let mut pipeline = Pipeline::new(launch, &name, print_sink());
    pipeline.set_env(SUPERVISOR_ENV, &std::process::id().to_string());
    if !std::io::stderr().is_terminal() {
        // Children log through pipes; escape codes only belong on a terminal.
        pipeline.set_env("NO_COLOR", "1");
    }
    let outcome = match pipeline.start(&domain, signals) {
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
            supervise(launch, &mut pipeline, &domain, signals)
        }
    };
    let report = pipeline.stop(signals);
    if !report.killed.is_empty() {
        info!("killed: {}", report.killed.join(", "));
    }
    let leftovers = finish_domain(&domain, launch.domain == DomainChoice::Auto);
    if !leftovers.is_empty() {
        let list: Vec<String> = leftovers.iter().map(|p| p.display().to_string()).collect();
        error!(
            "domain {name} left {} file(s) behind: {}",
            list.len(),
            list.join(" ")
        );
        return Ok(Outcome::Failed);
    }
    info!("pipeline stopped, domain {name} clean");
    Ok(outcome)
}

/// The pid in `$PUSHQ_SUPERVISOR_PID` when it is a running pushq-supervisor: this
/// supervisor was started, directly or by a script, by a process of that one's pipeline.
fn supervising_parent() -> Option<u32> {
    let pid: u32 = std::env::var(SUPERVISOR_ENV).ok()?.parse().ok()?;
    let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).ok()?;
    // The kernel keeps 15 characters of the name.
    (pid != std::process::id() && "pushq-supervisor".starts_with(comm.trim())).then_some(pid)
}

/// The one loop: sleeps until a child exits, a motor report arrives, a restart or status line
/// is due, or a termination signal arrives.
fn supervise(
    launch: &LaunchFile,
    pipeline: &mut Pipeline,
    domain: &Domain,
    signals: &SignalWaiter,
) -> Outcome {
    // After start: opening a service creates it, which would have fooled readiness checks.
    let mut monitor = match StatusMonitor::open(domain) {
        Ok(monitor) => {
            info!(
                "status every {:.1} s from pushq/state, pushq/stats, pushq/motor, pushq/link",
                launch.status_interval.as_secs_f64()
            );
            Some(monitor)
        }
        Err(e) => {
            warn!("no status line: {e}");
            None
        }
    };
    let mut next_status = Instant::now() + launch.status_interval;
    loop {
        if let Err(ended) = pipeline.poll(domain) {
            if ended.is_failure() {
                error!("{ended}");
                break Outcome::Failed;
            }
            info!("{ended}");
            break Outcome::Finished;
        }
        let now = Instant::now();
        if now >= next_status {
            if let Some(monitor) = monitor.as_mut() {
                let mut status = monitor.finish();
                status.down = pipeline.down(now);
                info!("status: {status}");
            }
            next_status = now + launch.status_interval;
        }
        let wake_at = pipeline
            .next_restart()
            .map_or(next_status, |r| r.min(next_status));
        let tick = if pipeline.awaiting_readiness() {
            READINESS_TICK
        } else {
            SAFETY_TICK
        };
        let timeout = wake_at.saturating_duration_since(now).min(tick);
        let fds = monitor
            .as_ref()
            .map(StatusMonitor::wake_fds)
            .unwrap_or_default();
        match signals.wait_or_readable(&fds, timeout) {
            Wake::Termination(t) => {
                info!("{t} received: stopping the pipeline");
                break Outcome::Terminated;
            }
            Wake::Suspend => {
                let paused = pipeline.suspend(signals);
                next_status += paused;
            }
            Wake::Continued => pipeline.resume(Duration::ZERO),
            _ => {}
        }
        if let Some(monitor) = monitor.as_mut() {
            monitor.drain();
        }
    }
}

/// `[supervisor] message`, or `warn [supervisor] message`, on stderr; `RUST_LOG` filters (default info).
/// iceoryx2's own log goes to stderr too, filtered by `IOX2_LOG_LEVEL` (default error).
fn init_tracing() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    // iceoryx2 logs its warnings with multi-kilobyte config dumps, e.g. each time it reaps a
    // dead child's ports by itself: only its errors by default (IOX2_LOG_LEVEL overrides).
    set_log_level_from_env_or(LogLevel::Error);
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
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
