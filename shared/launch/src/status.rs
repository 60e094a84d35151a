//! The supervisor's status line: which processes are down, frames/s, balls tracked, the
//! learner's windowed average reward and unexecuted commands, the bridge's link to the
//! other host (`pushq/link`, where a bridge runs), and end-to-end latency
//! percentiles (capture -> command published, and capture -> motor acknowledged), read
//! from the pipeline's own services (`pushq/state`,
//! `pushq/stats`, `pushq/motor`) through pushq-messages' receivers. It never reads
//! `pushq/command`: that queue never overwrites, so a slow supervisor would make the
//! learner's sends fail; every motor report carries its command's stamps instead.

use std::fmt;
use std::os::fd::RawFd;
use std::time::{Duration, Instant};

use pushq_messages::iceoryx2::prelude::{FileDescriptorBased, Node, ipc};
use pushq_messages::{
    Domain, LearningStats, LinkReceiver, LinkStatus, MotorReport, MotorReportReceiver,
    StateReceiver, StatsReceiver, Timestamps, TrackedState, monotonic_ns,
};
use tracing::warn;

/// iceoryx2 node name of the supervisor (`iox2 node list` shows it).
pub const SUPERVISOR_NODE: &str = "pushq-supervisor";

/// A process of the pipeline that is down (exited, not yet running and ready again).
#[derive(Debug, Clone, PartialEq)]
pub struct DownProcess {
    pub name: String,
    pub down_for: Duration,
    /// Until its scheduled restart; `None` once restarted (waiting for readiness).
    pub restart_in: Option<Duration>,
    /// Restarts counted against its budget, this one included.
    pub restart: u32,
    pub max_restarts: u32,
}

impl fmt::Display for DownProcess {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} down for {:.1} s (restart {} of {} ",
            self.name,
            self.down_for.as_secs_f64(),
            self.restart,
            self.max_restarts
        )?;
        match self.restart_in {
            Some(d) => write!(f, "in {:.1} s)", d.as_secs_f64()),
            None => write!(f, "starting)"),
        }
    }
}

/// A bridge that has not published for this long is not known to be linked (it
/// publishes ten times a second).
const LINK_SILENT: Duration = Duration::from_secs(2);

/// The bridge's link as its last `pushq/link` message told, aged to the end of the
/// interval.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    pub up: bool,
    /// Since the link came up or went down.
    pub for_: Duration,
    /// Since the last message from the other host (`None`: none yet).
    pub last_from_peer: Option<Duration>,
    /// Since the bridge published this.
    pub told: Duration,
}

impl fmt::Display for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.told >= LINK_SILENT {
            return write!(
                f,
                "link unknown (no word from the bridge for {:.1} s)",
                self.told.as_secs_f64()
            );
        }
        let state = if self.up { "up" } else { "DOWN" };
        write!(f, "link {state} {:.1} s", self.for_.as_secs_f64())?;
        match self.last_from_peer {
            Some(age) if age < Duration::from_secs(10) => {
                write!(f, ", last from peer {} ms ago", age.as_millis())
            }
            Some(age) => write!(f, ", last from peer {:.1} s ago", age.as_secs_f64()),
            None => write!(f, ", nothing from peer yet"),
        }
    }
}

/// One status interval's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    /// Processes down at the end of the interval (the supervisor fills this in).
    pub down: Vec<DownProcess>,
    /// The bridge's link (`None`: no bridge ever published in this domain).
    pub link: Option<Link>,
    /// Frames produced per second (from the tracker's `frame_seq`), if two states were seen.
    pub frames_per_s: Option<f64>,
    /// Balls in the interval's newest state; `None` when no state came in the interval
    /// (with no tracker, no count is known).
    pub balls: Option<u32>,
    /// Age of the newest state at the end of the interval (`None`: never any).
    pub state_age: Option<Duration>,
    /// The newest learning stats: `(avg_reward, window)`.
    pub reward: Option<(f64, u64)>,
    /// The newest stats' commands not executed and unanswered (since the learner started).
    pub not_executed: u64,
    pub unanswered: u64,
    /// Captured -> learner published (the command is out), over the interval's commands
    /// (as their motor reports tell).
    pub latency_p50: Option<Duration>,
    pub latency_p99: Option<Duration>,
    pub commands: usize,
    /// Captured -> acknowledged (the motor confirmed the move), over the interval's
    /// motor reports that got that far.
    pub ack_p50: Option<Duration>,
    pub ack_p99: Option<Duration>,
    /// Motor reports of the interval (0: no motor, or the sim runs `--no-motor-report`
    /// without a pushq-motor).
    pub reports: usize,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for down in &self.down {
            write!(f, "{down}, ")?;
        }
        if let Some(link) = &self.link {
            write!(f, "{link}, ")?;
        }
        // A state older than a process's outage tells nothing of the pipeline now (the
        // tracker died after it): no count from it.
        let stale = self
            .state_age
            .is_some_and(|age| self.down.iter().any(|d| age >= d.down_for));
        match (self.balls, self.state_age) {
            (Some(n), _) if !stale => {
                match self.frames_per_s {
                    Some(fps) => write!(f, "{fps:.1} frames/s")?,
                    None => write!(f, "- frames/s")?,
                }
                write!(f, ", {n} balls tracked")?
            }
            (_, Some(age)) => write!(f, "no state for {:.1} s", age.as_secs_f64())?,
            (_, None) => write!(f, "no state")?,
        }
        match self.reward {
            // The learner reports NaN until its first window of steps has closed.
            Some((r, w)) if r.is_nan() => write!(f, ", avg reward - (first {w}-step window)")?,
            Some((r, w)) => write!(f, ", avg reward {r:.3} (window {w})")?,
            None => write!(f, ", no stats")?,
        }
        // Only when non-zero: a healthy run keeps its short line.
        if self.not_executed > 0 {
            write!(f, ", {} not executed", self.not_executed)?;
        }
        if self.unanswered > 0 {
            write!(f, ", {} unanswered", self.unanswered)?;
        }
        match (self.latency_p50, self.latency_p99) {
            (Some(p50), Some(p99)) => write!(
                f,
                ", frame->command p50 {:.2} ms p99 {:.2} ms ({} commands)",
                p50.as_secs_f64() * 1e3,
                p99.as_secs_f64() * 1e3,
                self.commands
            ),
            _ => write!(
                f,
                ", no frame->command latency ({} commands)",
                self.commands
            ),
        }?;
        // Only once a motor reports: pipelines without one keep the line they had.
        match (self.ack_p50, self.ack_p99) {
            (Some(p50), Some(p99)) => write!(
                f,
                ", frame->ack p50 {:.2} ms p99 {:.2} ms ({} motor reports)",
                p50.as_secs_f64() * 1e3,
                p99.as_secs_f64() * 1e3,
                self.reports
            ),
            _ if self.reports > 0 => {
                write!(
                    f,
                    ", no frame->ack latency ({} motor reports)",
                    self.reports
                )
            }
            _ => Ok(()),
        }
    }
}

/// Accumulates one status interval; pure, so it is tested without iceoryx2.
#[derive(Debug, Clone, Default)]
pub struct StatusWindow {
    /// `(frame_seq, when)` the frame rate is measured from.
    baseline: Option<(u64, Instant)>,
    newest: Option<(u64, Instant)>,
    /// Balls in the newest state of the current interval.
    balls: Option<u32>,
    reward: Option<(f64, u64)>,
    not_executed: u64,
    unanswered: u64,
    latencies: Vec<Duration>,
    commands: usize,
    ack_latencies: Vec<Duration>,
    reports: usize,
    /// The newest link status and the instant of its `published` stamp.
    link: Option<(LinkStatus, Instant)>,
}

impl StatusWindow {
    /// `now_ns` is the monotonic clock at `now`: the bridge's stamps are of this host.
    pub fn on_link(&mut self, link: &LinkStatus, now: Instant, now_ns: u64) {
        let age = Duration::from_nanos(now_ns.saturating_sub(link.published));
        self.link = Some((*link, now.checked_sub(age).unwrap_or(now)));
    }

    pub fn on_state(&mut self, state: &TrackedState, now: Instant) {
        // A restarted tracker or source counts frames from the start again.
        let restarted = self.newest.is_some_and(|(seq, _)| state.frame_seq < seq);
        if self.baseline.is_none() || restarted {
            self.baseline = Some((state.frame_seq, now));
        }
        self.newest = Some((state.frame_seq, now));
        self.balls = Some(state.ball_count);
    }

    pub fn on_stats(&mut self, stats: &LearningStats) {
        self.reward = Some((stats.avg_reward, stats.window));
        self.not_executed = stats.not_executed;
        self.unanswered = stats.unanswered;
    }

    pub fn on_report(&mut self, report: &MotorReport) {
        // A command's second report (its motion ended): counted and timed by its first.
        if report.is_completion() {
            return;
        }
        self.reports += 1;
        let s = &report.stamps;
        // A watchdog stop has no command behind it (no motor_received): no command latency.
        if s.motor_received != 0 {
            self.commands += 1;
            if let Some(ns) = Timestamps::span(s.captured, s.learner_published) {
                self.latencies.push(Duration::from_nanos(ns));
            }
        }
        // acknowledged is 0 for a dry run, a rejected line or a skipped command.
        if let Some(ns) = Timestamps::span(s.captured, s.acknowledged) {
            self.ack_latencies.push(Duration::from_nanos(ns));
        }
    }

    /// The interval's figures at `now`; the next interval measures frames from the newest
    /// state and keeps the last known reward (balls are counted anew).
    pub fn finish(&mut self, now: Instant) -> Status {
        let frames_per_s = match (self.baseline, self.newest) {
            (Some((seq0, t0)), Some((seq1, t1))) if t1 > t0 && seq1 >= seq0 => {
                Some((seq1 - seq0) as f64 / (t1 - t0).as_secs_f64())
            }
            _ => None,
        };
        self.latencies.sort_unstable();
        self.ack_latencies.sort_unstable();
        let link = self.link.map(|(l, published_at)| {
            let told = now.saturating_duration_since(published_at);
            let before = |stamp: u64| Duration::from_nanos(l.published.saturating_sub(stamp));
            Link {
                up: l.is_up(),
                for_: before(l.changed) + told,
                last_from_peer: (l.last_received != 0).then(|| before(l.last_received) + told),
                told,
            }
        });
        let status = Status {
            down: Vec::new(),
            link,
            frames_per_s,
            balls: self.balls,
            state_age: self.newest.map(|(_, t)| now.saturating_duration_since(t)),
            reward: self.reward,
            not_executed: self.not_executed,
            unanswered: self.unanswered,
            latency_p50: percentile(&self.latencies, 0.50),
            latency_p99: percentile(&self.latencies, 0.99),
            commands: self.commands,
            ack_p50: percentile(&self.ack_latencies, 0.50),
            ack_p99: percentile(&self.ack_latencies, 0.99),
            reports: self.reports,
        };
        self.baseline = self.newest;
        self.balls = None;
        self.latencies.clear();
        self.commands = 0;
        self.ack_latencies.clear();
        self.reports = 0;
        status
    }
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[Duration], p: f64) -> Option<Duration> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// The supervisor's subscribers. Open them only once the pipeline is up: opening a service
/// creates it when absent, which would fool a readiness check for it.
pub struct StatusMonitor {
    // Ports before the node: fields drop in order.
    states: StateReceiver,
    stats: StatsReceiver,
    reports: MotorReportReceiver,
    links: LinkReceiver,
    window: StatusWindow,
    _node: Node<ipc::Service>,
}

impl StatusMonitor {
    pub fn open(domain: &Domain) -> Result<StatusMonitor, String> {
        let node = domain.node(SUPERVISOR_NODE).map_err(|e| e.to_string())?;
        Ok(StatusMonitor {
            states: StateReceiver::new(&node).map_err(|e| e.to_string())?,
            stats: StatsReceiver::new(&node).map_err(|e| e.to_string())?,
            reports: MotorReportReceiver::new(&node).map_err(|e| e.to_string())?,
            links: LinkReceiver::new(&node).map_err(|e| e.to_string())?,
            window: StatusWindow::default(),
            _node: node,
        })
    }

    /// Descriptors that become readable when a motor report arrives. Every queue it reads
    /// overwrites its oldest message when full, so a supervisor that falls behind loses
    /// figures, never makes a producer's send fail.
    pub fn wake_fds(&self) -> Vec<RawFd> {
        // SAFETY: the descriptor stays owned by the listener, which outlives its use in poll.
        vec![unsafe { self.reports.file_descriptor().native_handle() }]
    }

    /// Takes every queued message into the current interval.
    pub fn drain(&mut self) {
        let now = Instant::now();
        let window = &mut self.window;
        let results = [
            self.states.drain(|s| window.on_state(s, now)).err(),
            self.reports.drain(|r| window.on_report(r)).err(),
        ];
        let stats = self.stats.drain(|s| window.on_stats(s)).err();
        let now_ns = monotonic_ns();
        let links = self.links.drain(|l| window.on_link(l, now, now_ns)).err();
        for e in results.into_iter().chain([stats, links]).flatten() {
            warn!("status: {e}");
        }
    }

    /// Ends the interval and returns its figures.
    pub fn finish(&mut self) -> Status {
        self.drain();
        self.window.finish(Instant::now())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pushq_messages::MotorOutcome;

    const T0: u64 = 1_000_000_000;

    fn trail(command_ms: u64, ack_ms: u64) -> Timestamps {
        Timestamps {
            learner_published: T0 + command_ms * 1_000_000,
            motor_received: T0 + command_ms * 1_000_000,
            acknowledged: T0 + ack_ms * 1_000_000,
            ..Timestamps::captured_at(T0)
        }
    }

    #[test]
    fn motor_reports_add_capture_to_ack_percentiles() {
        let mut w = StatusWindow::default();
        for ms in 1..=100 {
            let stamps = trail(ms, ms + 10);
            w.on_report(&MotorReport::new(ms, ms, stamps, MotorOutcome::Moved));
        }
        // A dry run is reported but never acknowledged: counted, no latency.
        // A watchdog stop has no command: a report, no command latency.
        let dry = Timestamps {
            acknowledged: 0,
            ..trail(1, 1)
        };
        w.on_report(&MotorReport::new(0, 101, dry, MotorOutcome::DryRun));
        let watchdog = Timestamps {
            motor_received: 0,
            ..trail(1, 1)
        };
        w.on_report(&MotorReport::new(0, 101, watchdog, MotorOutcome::Stopped));
        let s = w.finish(Instant::now());
        assert_eq!(s.latency_p50, Some(Duration::from_millis(50)));
        assert_eq!(s.commands, 101);
        assert_eq!(s.ack_p50, Some(Duration::from_millis(60)));
        assert_eq!(s.ack_p99, Some(Duration::from_millis(109)));
        assert_eq!(s.reports, 102);
        assert!(
            s.to_string().ends_with(
                "frame->command p50 50.00 ms p99 99.00 ms (101 commands), \
                 frame->ack p50 60.00 ms p99 109.00 ms (102 motor reports)"
            ),
            "{s}"
        );
        // The next interval starts empty; without reports the line is as before.
        let s = w.finish(Instant::now());
        assert_eq!((s.ack_p50, s.reports), (None, 0));
        assert!(
            s.to_string()
                .ends_with("no frame->command latency (0 commands)")
        );
    }

    #[test]
    fn the_link_is_shown_aged_to_the_end_of_the_interval() {
        let mut w = StatusWindow::default();
        let t0 = Instant::now();
        let ms = |n: u64| n * 1_000_000;
        let link = LinkStatus {
            published: T0 + ms(12_000),
            changed: T0,
            last_received: T0 + ms(11_965),
            up: 1,
            ..LinkStatus::default()
        };
        // Received 100 ms after it was published; the line is made 400 ms later.
        w.on_link(&link, t0, T0 + ms(12_100));
        let s = w.finish(t0 + Duration::from_millis(400));
        assert!(
            s.to_string()
                .starts_with("link up 12.5 s, last from peer 535 ms ago, no state"),
            "{s}"
        );
        let down = LinkStatus {
            up: 0,
            last_received: 0,
            ..link
        };
        w.on_link(&down, t0, T0 + ms(12_000));
        let line = w.finish(t0).to_string();
        assert!(
            line.starts_with("link DOWN 12.0 s, nothing from peer yet, "),
            "{line}"
        );
        // A bridge that stopped publishing is not believed.
        let line = w.finish(t0 + Duration::from_secs(3)).to_string();
        assert!(
            line.starts_with("link unknown (no word from the bridge for 3.0 s), "),
            "{line}"
        );
    }

    #[test]
    fn reports_without_acknowledgement_say_so() {
        let mut w = StatusWindow::default();
        w.on_report(&MotorReport::new(
            1,
            1,
            Timestamps::captured_at(T0),
            MotorOutcome::Rejected,
        ));
        let line = w.finish(Instant::now()).to_string();
        assert!(
            line.ends_with(", no frame->ack latency (1 motor reports)"),
            "{line}"
        );
    }
}
