//! The profiler as a passive subscriber of a running pipeline: one WaitSet loop that
//! polls `pushq/state` and `pushq/motor` every 2 ms (a report carries its command's whole
//! trail, so neither `pushq/frames` nor `pushq/command` is read), a table every second.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pushq_messages::iceoryx2::prelude::{WaitSet, ipc};
use pushq_messages::{
    Domain, DomainError, LoopEnd, MessagesError, MotorReport, MotorReportReceiver, StateReceiver,
    monotonic_ns, signal_pending, waitset,
};

use crate::collect::Collector;
use crate::report::{CsvWriter, ReportError, Summary, read_csv, write_err};
use crate::{plot, table};

/// iceoryx2 node name of the profiler.
pub const PROFILER_NODE: &str = "pushq-profile";
pub const SUMMARY_FILE: &str = "summary.json";
pub const SAMPLES_FILE: &str = "samples.csv";
pub const PLOT_FILE: &str = "latency.png";
const TABLE_EVERY: Duration = Duration::from_secs(1);
/// States and reports are read in batches this often instead of waking per message
/// (each wake-up takes CPU and a context switch from the loop being measured). The
/// queues (16 states, 64 reports, both latest-wins) cover 8,000 frames/s at this period;
/// a stalled profiler loses its own oldest samples and never blocks or fails a sender.
const POLL_EVERY: Duration = Duration::from_millis(2);
/// How long the profiler waits for a process of the pipeline to be alive in its domain
/// before it takes the domain for a typo: long enough for a pipeline started at the same
/// time (a launch file) to open its nodes on a loaded machine.
pub const PIPELINE_WAIT: Duration = Duration::from_secs(5);

/// Where the live table goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TableOutput {
    /// No table (e.g. under a supervisor that prefixes every line).
    Off,
    /// Clear the terminal and draw the table in place.
    Redraw,
    /// Print each table after the last one (stdout is a file or a pipe).
    Append,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ProfileOptions {
    /// Stop after this long (`None`: until SIGINT / SIGTERM).
    pub duration: Option<Duration>,
    /// Folder for summary.json, samples.csv and latency.png (created if absent).
    pub out: PathBuf,
    pub table: TableOutput,
}

#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
    #[error(transparent)]
    Report(#[from] ReportError),
    #[error("--duration: expected a positive number of seconds")]
    ZeroDuration,
    #[error(transparent)]
    NoPipeline(#[from] pushq_messages::NoPipeline),
}

/// Why the profiler stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    Duration,
    /// SIGINT or SIGTERM (iceoryx2 does not say which).
    Signal,
}

impl Stop {
    pub fn name(self) -> &'static str {
        match self {
            Stop::Duration => "duration",
            Stop::Signal => "signal",
        }
    }
}

/// The files one run wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Outputs {
    pub summary: PathBuf,
    pub samples: PathBuf,
    pub plot: PathBuf,
}

impl Outputs {
    pub fn in_dir(dir: &Path) -> Outputs {
        Outputs {
            summary: dir.join(SUMMARY_FILE),
            samples: dir.join(SAMPLES_FILE),
            plot: dir.join(PLOT_FILE),
        }
    }
}

/// The subscribers. Never attached to the WaitSet: [`Receiver::drain`] consumes their
/// wake-up events with the samples, so the pending events cannot make anything spin.
///
/// [`Receiver::drain`]: pushq_messages::Receiver::drain
struct Ports {
    states: StateReceiver,
    reports: MotorReportReceiver,
    /// Reports copied out before the states are read (reused between polls).
    batch: Vec<MotorReport>,
}

impl Ports {
    /// Reports first, then states, then the reports are applied: a report read here had
    /// its frame's state published before it, so that state is read in this same poll and
    /// the chain does not close (on the report) without it.
    fn drain(&mut self, c: &mut Collector) -> Result<(), MessagesError> {
        let batch = &mut self.batch;
        batch.clear();
        self.reports.drain(|r| batch.push(*r))?;
        let now = monotonic_ns();
        self.states.drain(|s| c.on_state(s, now))?;
        for r in batch.iter() {
            c.on_report(r, now);
        }
        Ok(())
    }
}

fn show(table: TableOutput, text: &str) {
    let mut out = std::io::stdout().lock();
    // A closed stdout (a pipe whose reader left) must not stop the measurement.
    let _ = match table {
        TableOutput::Off => Ok(()),
        TableOutput::Redraw => write!(out, "\x1b[H\x1b[2J{text}"),
        TableOutput::Append => writeln!(out, "{text}"),
    };
    let _ = out.flush();
}

/// A signal right after start must end the run with its files.
fn early_stop(ws: &WaitSet<ipc::Service>) -> Option<Stop> {
    signal_pending(ws).then_some(Stop::Signal)
}

/// Profiles `domain` until the duration is over or a signal comes, then writes
/// summary.json, samples.csv and latency.png into `opts.out`. Refuses (nothing written)
/// a domain in which no process comes alive within [`PIPELINE_WAIT`].
pub fn profile(domain: &Domain, opts: &ProfileOptions) -> Result<Summary, ProfileError> {
    if opts.duration.is_some_and(|d| d.is_zero()) {
        return Err(ProfileError::ZeroDuration);
    }
    // The profiler's own node comes after the wait: none of its own to discount.
    pushq_messages::wait_for_pipeline(domain, PIPELINE_WAIT, 0)?;
    std::fs::create_dir_all(&opts.out).map_err(write_err(&opts.out))?;
    let files = Outputs::in_dir(&opts.out);
    let mut csv = CsvWriter::create(&files.samples)?;

    let node = domain.node(PROFILER_NODE)?;
    let mut ports = Ports {
        states: StateReceiver::new(&node)?,
        reports: MotorReportReceiver::new(&node)?,
        batch: Vec::with_capacity(pushq_messages::MOTOR_QOS.buffer),
    };
    let ws = waitset()?;
    let attach_err = |what: &str, e: &dyn std::fmt::Debug| {
        MessagesError::WaitSet(format!("attach {what}: {e:?}"))
    };
    let poll = ws
        .attach_interval(POLL_EVERY)
        .map_err(|e| attach_err("poll interval", &e))?;
    let tick = ws
        .attach_interval(TABLE_EVERY)
        .map_err(|e| attach_err("table interval", &e))?;
    let end = match opts.duration {
        Some(d) => Some(
            ws.attach_interval(d)
                .map_err(|e| attach_err("duration", &e))?,
        ),
        None => None,
    };
    tracing::info!(
        domain = domain.name(),
        duration_s = opts.duration.map(|d| d.as_secs_f64()),
        out = %opts.out.display(),
        "profiling pushq/state, pushq/motor"
    );

    let start = Instant::now();
    let mut c = Collector::new();
    let mut stop = early_stop(&ws);
    if stop.is_none() {
        let ended = pushq_messages::run(&ws, |id| -> Result<bool, ProfileError> {
            if id.has_event_from(&poll) {
                ports.drain(&mut c)?;
                csv.write(&c.take_rows())?;
            }
            if id.has_event_from(&tick) {
                c.expire(monotonic_ns());
                csv.write(&c.take_rows())?;
                show(
                    opts.table,
                    &table::render(&c, domain.name(), start.elapsed()),
                );
            }
            // The duration is the loop's only own stop.
            Ok(!end.as_ref().is_some_and(|g| id.has_event_from(g)))
        })?;
        stop = Some(match ended {
            LoopEnd::Signal => Stop::Signal,
            LoopEnd::Stopped => Stop::Duration,
        });
    }
    let stop = stop.unwrap_or(Stop::Signal);
    // What was queued when the signal came belongs to the run.
    ports.drain(&mut c)?;
    // Leave the domain before the slow part (the PNG): guards, then ports, then node.
    drop((end, tick, poll));
    drop(ws);
    drop(ports);
    drop(node);
    let elapsed = start.elapsed();
    c.close_all();
    csv.write(&c.take_rows())?;
    csv.finish()?;
    show(opts.table, &table::render(&c, domain.name(), elapsed));

    let summary = Summary::of(&c, domain.name(), elapsed, stop.name());
    summary.write(&files.summary)?;
    let samples = read_csv(&files.samples)?;
    plot::draw(
        &samples,
        &files.plot,
        &format!("pushq latency per stage, domain {}", domain.name()),
    )?;
    tracing::info!(
        stop = stop.name(),
        chains = summary.chains,
        summary = %files.summary.display(),
        samples = %files.samples.display(),
        plot = %files.plot.display(),
        "profile written"
    );
    Ok(summary)
}
