//! GRBL 1.1 in jog mode, safe on the firmware as it really behaves: one
//! `$J=G91 G21 X.. Y.. F..` line per move, streamed send-response (at most one line of
//! ≤ 80 bytes unacknowledged, far under the 127-byte receive buffer), at most
//! [`MAX_JOGS_IN_CONTROLLER`] jogs in the controller so that no jog line ever waits for
//! planner room (on a planner of at most that many blocks, `$I`, each jog only after a
//! status report shows room), a stop that is verified and escalated, alarms that recover, the
//! controller's settings checked at connect and the travel bounded.
//!
//! Policies (each outcome is one log line):
//! - stop: jog cancel 0x85, then `?` every 10 ms until two consecutive reports are Idle
//!   at the same position. If the machine is in `Run` (0x85 is ignored there) or keeps
//!   moving past what its deceleration explains, feed hold `!`; at rest in `Hold:0`, a
//!   soft reset flushes the planner without an alarm. If it still moves, a soft reset
//!   while moving (`ALARM:3`: position may be lost, needs `$X` or homing). If even that
//!   fails the stop is an error: pushq never reports a stop it has not seen;
//! - `error:15` (soft limits) and `error:13` (door) are `Rejected` and the run goes on;
//!   `error:8` to a jog means "not Idle" (the Jog/Run race): pushq waits for Idle and
//!   reports the jog `Rejected(8)`; every other error is fatal (not GRBL 1.1 jog mode);
//! - alarms: the hard and soft limit alarms (1, 2) lock GRBL until a soft reset, so pushq
//!   waits for `[MSG:Reset to continue]`, sends 0x18 and waits for the greeting; then,
//!   as for every alarm, `$X` with `--unlock-on-alarm`, otherwise commands report `Alarm`.
//!   `[MSG:Check Limits]` after the reset (a switch still pressed) locks the same way
//!   without an `ALARM:N`; leaving the switch then raises `ALARM:1` once more (the stock
//!   firmware alarms on any limit pin change), recovered in the same way.

mod reply;
pub mod settings;

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use pushq_messages::monotonic_ns;

pub use reply::{Reply, State, Status, alarm_meaning, error_meaning};
use settings::{ControllerSettings, move_time};

use crate::{
    Ack, Escalation, MachineMove, MachinePosition, MmPerMin, Outcome, Protocol, SerialLines, Stage,
    StageError, StopReport, three_decimals,
};
use pushq_world::Millimetres;

const STATUS_QUERY: u8 = b'?';
const JOG_CANCEL: u8 = 0x85;
const FEED_HOLD: u8 = b'!';
const SOFT_RESET: u8 = 0x18;
/// GRBL's feedback after a critical alarm (hard or soft limit): only a reset helps.
const CRITICAL_EVENT: &str = "[MSG:Reset to continue]";
/// GRBL's feedback when a reset or power-up finds a limit switch pressed (hard limits on).
const CHECK_LIMITS: &str = "[MSG:Check Limits]";
/// GRBL's longest line (LINE_BUFFER_SIZE 80, newline included).
const MAX_LINE: usize = 80;
/// Jogs pushq keeps in GRBL's planner (the running one and one queued behind it): the
/// motion stays continuous at one step per frame, a jog line never meets a full
/// planner, and a stop has at most two steps of planned motion to cut short.
pub const MAX_JOGS_IN_CONTROLLER: usize = 2;
/// Status polling while a stop is verified: a stop lasts well under a second.
const STOP_POLL: Duration = Duration::from_millis(10);
/// A busy stage is asked (`?`) whether a jog has ended at most this often, to keep the
/// status queries near the 5-10 Hz GRBL's manual asks for.
const ROOM_CHECK: Duration = Duration::from_millis(100);
/// Status polling while waiting for Idle after `error:8`.
const IDLE_POLL: Duration = Duration::from_millis(50);
/// A GRBL board that resets when its port opens (Arduino DTR) needs this to boot.
const BOOT_WINDOW: Duration = Duration::from_millis(2500);
const BOOT_POLL: Duration = Duration::from_millis(250);
/// `report_alarm_message` blocks the firmware this long after `ALARM:N`.
const ALARM_DELAY: Duration = Duration::from_millis(500);
/// Slack for the deceleration of a stop phase, on top of v/a.
const STOP_SLACK: Duration = Duration::from_millis(60);

/// Whether settings that cannot keep up with the loop are adapted to or refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SettingsPolicy {
    /// Lower the feed to the max rate and warn once with the numbers.
    #[default]
    Adapt,
    /// Refuse to start with one line naming the settings and the values to set.
    Strict,
}

/// Travel bounds in machine coordinates (mm, as `MPos` reports them), inclusive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Bounds {
    fn intersect(self, o: Bounds) -> Bounds {
        Bounds {
            x: (self.x.0.max(o.x.0), self.x.1.min(o.x.1)),
            y: (self.y.0.max(o.y.0), self.y.1.min(o.y.1)),
        }
    }

    fn clamp(&self, p: MachinePosition) -> MachinePosition {
        MachinePosition {
            x: Millimetres(p.x.0.clamp(self.x.0, self.x.1)),
            y: Millimetres(p.y.0.clamp(self.y.0, self.y.1)),
        }
    }
}

impl std::str::FromStr for Bounds {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "bounds {s:?}: expected XMIN,XMAX,YMIN,YMAX in machine mm, e.g. -135,-1,-107,-1"
            )
        };
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        if v.len() != 4 || v.iter().any(|x| !x.is_finite()) || v[0] > v[1] || v[2] > v[3] {
            return Err(bad());
        }
        Ok(Bounds {
            x: (v[0], v[1]),
            y: (v[2], v[3]),
        })
    }
}

/// Options of the GRBL driver.
#[derive(Clone, Copy, Debug)]
pub struct GrblOptions {
    pub feed: MmPerMin,
    /// Longest wait for any answer.
    pub ack_timeout: Duration,
    /// Send `$X` after an alarm (otherwise commands report `Alarm` and nothing moves).
    pub unlock_on_alarm: bool,
    pub settings_policy: SettingsPolicy,
    /// Move per axis of one action, for the settings check.
    pub step: Millimetres,
    /// One command arrives per frame period.
    pub frame_period: Duration,
    /// Home (`$H`) at connect; then the travel bounds come from `$130`/`$131` too.
    pub home: bool,
    pub bounds: Option<Bounds>,
}

/// A GRBL 1.1 controller on a serial port.
pub struct GrblStage {
    io: SerialLines,
    options: GrblOptions,
    position: Option<MachinePosition>,
    /// `Some(code)` while the controller is locked by an alarm (0 = code unknown).
    alarm: Option<u32>,
    /// A critical alarm: GRBL answers nothing before a soft reset.
    needs_reset: bool,
    alarm_at: Option<Instant>,
    settings: ControllerSettings,
    planner_blocks: usize,
    /// The feed sent, after the settings check.
    feed: MmPerMin,
    /// Lowest axis acceleration, mm/s² (to estimate jog and stop times).
    accel: f64,
    /// Estimated end of each jog still in the controller (rest to rest, so never early).
    in_controller: VecDeque<Instant>,
    /// Where the last jog sent ends, machine coordinates.
    planned_end: Option<MachinePosition>,
    bounds: Option<Bounds>,
    busy_logged: bool,
    /// Last time a full estimate was checked with `?` (at most every [`ROOM_CHECK`]).
    room_checked: Option<Instant>,
}

impl GrblStage {
    /// Finds a GRBL controller on `io` (polling `?` through a board's boot), stops
    /// whatever it is doing, reads and checks its settings, homes if asked and unlocks an
    /// alarm when allowed.
    pub fn connect(io: SerialLines, options: GrblOptions) -> Result<GrblStage, StageError> {
        let mut stage = GrblStage {
            io,
            options,
            position: None,
            alarm: None,
            needs_reset: false,
            alarm_at: None,
            settings: ControllerSettings::default(),
            planner_blocks: 15,
            feed: options.feed,
            accel: 10.0,
            in_controller: VecDeque::new(),
            planned_end: None,
            bounds: options.bounds,
            busy_logged: false,
            room_checked: None,
        };
        if let Err(e) = stage.handshake() {
            // The port is open: whatever the controller is doing, ask it to stop.
            stage.emergency_stop();
            return Err(e);
        }
        tracing::info!(
            "port {}: GRBL controller ready ({}, machine at {:?}, feed {:.0} mm/min, bounds {})",
            stage.io.device(),
            if stage.alarm.is_some() {
                "in alarm"
            } else {
                "Idle"
            },
            stage.position.map(|p| (p.x.0, p.y.0)),
            stage.feed.0,
            stage
                .bounds
                .map_or("none".to_string(), |b| format!("X {:?} Y {:?}", b.x, b.y)),
        );
        Ok(stage)
    }

    fn device(&self) -> &str {
        self.io.device()
    }

    fn handshake(&mut self) -> Result<(), StageError> {
        let window = BOOT_WINDOW.max(self.options.ack_timeout);
        let start = Instant::now();
        let status = loop {
            if start.elapsed() >= window {
                return Err(self.timeout(window, "a GRBL 1.1 status report to `?`"));
            }
            self.io.write(&[STATUS_QUERY])?;
            if let Some(s) = self.wait_status(Instant::now() + BOOT_POLL, true)? {
                break s;
            }
        };
        match status.state {
            State::Idle => {}
            State::Jog | State::Run | State::Hold => {
                tracing::warn!(
                    "port {}: controller was in {:?}; stopping it",
                    self.device(),
                    status.state
                );
                self.stop()?;
            }
            State::Alarm => {
                if self.alarm.is_none() {
                    self.alarm = Some(0);
                    self.report_alarm(0);
                }
            }
            other => {
                return Err(StageError::State {
                    device: self.device().into(),
                    detail: format!(
                        "controller is in state {other:?}, expected Idle, Jog, Run, Hold or \
                         Alarm (resume or reset it first)"
                    ),
                });
            }
        }
        self.read_settings()?;
        if self.options.home {
            self.home()?;
        }
        if self.alarm.is_some() && self.options.unlock_on_alarm {
            self.unlock()?;
        }
        if self.bounds.is_none() {
            tracing::warn!(
                "port {}: no travel bounds (--home or --bounds): jogs are not limited",
                self.device()
            );
        }
        self.refresh()?;
        Ok(())
    }

    /// `$$` and `$I`, then the check of max rate, acceleration and report mask.
    fn read_settings(&mut self) -> Result<(), StageError> {
        for line in self.command("$$")? {
            self.settings.absorb(&line);
        }
        for line in self.command("$I")? {
            // [OPT:V,15,128]: the planner's usable blocks.
            if let Some(opt) = line.strip_prefix("[OPT:").and_then(|o| o.strip_suffix(']'))
                && let Some(blocks) = opt.split(',').nth(1).and_then(|b| b.parse().ok())
            {
                self.planner_blocks = blocks;
            }
        }
        let device = self.device().to_string();
        let (Some(rate), Some(accel)) = (self.settings.max_rate(), self.settings.acceleration())
        else {
            return Err(StageError::Settings {
                device,
                detail: "`$$` listed no $110/$111/$120/$121, expected GRBL 1.1's settings".into(),
            });
        };
        self.accel = accel.max(1e-3);
        let want = self.options.feed.0;
        let window = self.options.frame_period * MAX_JOGS_IN_CONTROLLER as u32;
        let b = settings::budget(rate, accel, self.options.step.0, want, window);
        let window_ms = window.as_secs_f64() * 1000.0;
        let needed = format!(
            "set $110 and $111 to at least {:.0} and $120 and $121 to at least {}",
            b.needed_rate,
            b.needed_accel
                .map_or("(none suffices: raise the feed)".to_string(), |a| format!(
                    "{:.0}",
                    a.ceil()
                ))
        );
        let mut problems = Vec::new();
        if !b.fits {
            problems.push(format!(
                "$110={:.0} $111={:.0} (mm/min) and $120={:.0} $121={:.0} (mm/s²) make a {} mm \
                 step take {:.0} ms, over the {window_ms:.0} ms of {MAX_JOGS_IN_CONTROLLER} frame \
                 periods; {needed}",
                self.settings.get(110).unwrap_or(0.0),
                self.settings.get(111).unwrap_or(0.0),
                self.settings.get(120).unwrap_or(0.0),
                self.settings.get(121).unwrap_or(0.0),
                three_decimals(self.options.step.0),
                b.step_time.as_secs_f64() * 1000.0,
            ));
        }
        if !self.settings.reports_mpos() {
            problems.push(format!(
                "$10={:.0} reports work positions; set $10=1 (or 3, with Bf:) for machine positions",
                self.settings.get(10).unwrap_or(0.0)
            ));
        }
        if problems.is_empty() {
            return Ok(());
        }
        if self.options.settings_policy == SettingsPolicy::Strict {
            return Err(StageError::Settings {
                device,
                detail: format!("{} (or run with --adapt-feed)", problems.join("; ")),
            });
        }
        self.feed = MmPerMin(b.feed);
        tracing::warn!(
            "port {device}: {}; adapted: feed {:.0} mm/min (asked {want:.0}), at most \
             {MAX_JOGS_IN_CONTROLLER} jogs in the controller, commands meeting a busy stage are \
             skipped",
            problems.join("; "),
            b.feed
        );
        Ok(())
    }

    /// `$H`, then bounds from `$130`/`$131` (inside the pull-off at both ends).
    fn home(&mut self) -> Result<(), StageError> {
        if !self.settings.homing() {
            return Err(StageError::Settings {
                device: self.device().into(),
                detail: "--home needs homing enabled: set $22=1 (and limit switches wired)".into(),
            });
        }
        let travel = self.settings.travel().unwrap_or((200.0, 200.0));
        let seek = self.settings.get(25).unwrap_or(500.0).max(1.0) / 60.0;
        let limit = Duration::from_secs_f64(2.0 * travel.0.max(travel.1) / seek + 10.0);
        tracing::info!(
            "port {}: homing ($H, up to {} s)",
            self.device(),
            limit.as_secs()
        );
        let (_, _, result) = self.send_line("$H\n", limit)?;
        if let Err(n) = result {
            return Err(StageError::Refused {
                device: self.device().into(),
                line: "$H".into(),
                code: n,
                meaning: error_meaning(n),
            });
        }
        self.alarm = None;
        let margin = self.settings.get(27).unwrap_or(1.0);
        let homed = Bounds {
            x: (-travel.0 + margin, -margin),
            y: (-travel.1 + margin, -margin),
        };
        self.bounds = Some(self.bounds.map_or(homed, |b| b.intersect(homed)));
        tracing::info!("port {}: homed", self.device());
        Ok(())
    }

    /// Sends a `$` command and returns the lines before its `ok`.
    fn command(&mut self, cmd: &str) -> Result<Vec<String>, StageError> {
        let written = format!("{cmd}\n");
        self.io.write(written.as_bytes())?;
        let deadline = Instant::now() + self.options.ack_timeout;
        let mut lines = Vec::new();
        loop {
            let Some(text) = self.io.read_line(deadline)? else {
                return Err(self.timeout(self.options.ack_timeout, &format!("ok to `{cmd}`")));
            };
            match self.absorb(Reply::parse(&text)) {
                None | Some(Reply::Status(_)) => {
                    if text.starts_with('$') || text.starts_with('[') {
                        lines.push(text.trim().to_string());
                    }
                }
                Some(Reply::Ok) => return Ok(lines),
                Some(Reply::Error(n)) => {
                    return Err(StageError::Refused {
                        device: self.device().into(),
                        line: cmd.into(),
                        code: n,
                        meaning: error_meaning(n),
                    });
                }
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => return Err(self.garbage(text, &format!("ok to `{cmd}`"))),
            }
        }
    }

    /// Whether the controller is locked by an alarm.
    pub fn alarm(&self) -> Option<u32> {
        self.alarm
    }

    fn timeout(&self, timeout: Duration, expected: &str) -> StageError {
        StageError::Timeout {
            device: self.device().into(),
            timeout,
            expected: expected.into(),
            protocol: Protocol::Grbl,
        }
    }

    fn garbage(&self, got: String, expected: &str) -> StageError {
        StageError::Unexpected {
            device: self.device().into(),
            got,
            expected: format!("{expected} (wrong --baud, or not a GRBL 1.1 controller?)"),
        }
    }

    fn report_alarm(&self, code: u32) {
        let hint = if self.options.unlock_on_alarm {
            "unlocking with $X"
        } else {
            "motors locked, commands are not sent until it is cleared ($X, or run with --unlock-on-alarm)"
        };
        let reset = if matches!(code, 1 | 2) {
            "soft reset (0x18) first, as GRBL requires; then "
        } else {
            ""
        };
        if code == 0 {
            tracing::error!("port {}: controller is in alarm; {hint}", self.device());
        } else {
            tracing::error!(
                "port {}: ALARM:{code} ({}); {reset}{hint}",
                self.device(),
                alarm_meaning(code)
            );
        }
    }

    /// Handles a line that can arrive at any time; returns it back if it is not one.
    fn absorb(&mut self, reply: Reply) -> Option<Reply> {
        match reply {
            Reply::Alarm(code) => {
                if self.alarm != Some(code) {
                    self.report_alarm(code);
                }
                self.alarm = Some(code);
                self.alarm_at = Some(Instant::now());
                if matches!(code, 1 | 2) {
                    self.needs_reset = true;
                }
                // Whatever was planned is gone.
                self.in_controller.clear();
                self.planned_end = None;
                None
            }
            Reply::Status(s) => {
                if s.position.is_some() {
                    self.position = s.position;
                }
                if s.state == State::Alarm && self.alarm.is_none() {
                    self.report_alarm(0);
                    self.alarm = Some(0);
                }
                Some(Reply::Status(s))
            }
            Reply::Info(text) => {
                if text == CRITICAL_EVENT {
                    self.needs_reset = true;
                }
                if text == CHECK_LIMITS {
                    // Locked without an ALARM:N line.
                    self.alarm.get_or_insert(0);
                    let then = if self.options.unlock_on_alarm {
                        "pushq resets and unlocks again"
                    } else {
                        "clear it by hand ($X), or move off with $21=0 or home with $H"
                    };
                    tracing::warn!(
                        "port {}: {CHECK_LIMITS}: a limit switch is still pressed after the reset; \
                         GRBL stays locked, and moving off the switch raises ALARM:1 once more \
                         (stock GRBL alarms on any limit pin change): {then}",
                        self.device()
                    );
                }
                tracing::debug!("port {}: {text}", self.device());
                None
            }
            other => Some(other),
        }
    }

    /// Waits for a status report until `deadline`. During the handshake stale answers and
    /// the greeting are expected; later a greeting means the controller reset. Returns
    /// `None` early when a critical alarm makes an answer impossible.
    fn wait_status(
        &mut self,
        deadline: Instant,
        handshake: bool,
    ) -> Result<Option<Status>, StageError> {
        const EXPECTED: &str = "a GRBL status report such as <Idle|MPos:0.000,0.000,0.000|FS:0,0>";
        let mut deadline = deadline;
        loop {
            if self.needs_reset {
                return Ok(None);
            }
            let Some(line) = self.io.read_line(deadline)? else {
                return Ok(None);
            };
            let reply = Reply::parse(&line);
            if let Reply::Alarm(_) = reply {
                // The firmware is mute for 500 ms after an alarm, then answers the `?`.
                deadline = deadline.max(Instant::now() + ALARM_DELAY + STOP_SLACK);
            }
            match self.absorb(reply) {
                None => {}
                Some(Reply::Status(s)) => return Ok(Some(s)),
                Some(Reply::Greeting(g)) if handshake => {
                    if !g.starts_with("Grbl 1.1") {
                        tracing::warn!(
                            "port {}: {g:?}: pushq-motor is written for GRBL 1.1",
                            self.device()
                        );
                    } else {
                        tracing::info!("port {}: {g}", self.device());
                    }
                }
                // Send-response leaves no line in flight here: an answer is a late one (to a
                // line an alarm interrupted, or from before the handshake).
                Some(Reply::Ok | Reply::Error(_)) => {
                    tracing::debug!("port {}: stale answer {line:?}", self.device());
                }
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => return Err(self.garbage(line, EXPECTED)),
            }
        }
    }

    /// One status report: after a critical alarm the reset comes first (GRBL answers no
    /// `?` before it).
    fn query_status(&mut self) -> Result<Status, StageError> {
        for _ in 0..3 {
            if self.needs_reset {
                self.reset_after_critical_alarm()?;
            }
            self.io.write(&[STATUS_QUERY])?;
            if let Some(s) = self.wait_status(Instant::now() + self.options.ack_timeout, false)? {
                return Ok(s);
            }
            if !self.needs_reset {
                break;
            }
        }
        Err(self.timeout(self.options.ack_timeout, "a status report to `?`"))
    }

    fn refresh(&mut self) -> Result<Status, StageError> {
        let s = self.query_status()?;
        if s.state == State::Idle {
            self.in_controller.clear();
            self.planned_end = s.position;
        }
        Ok(s)
    }

    fn reset_error(&self, greeting: String) -> StageError {
        StageError::State {
            device: self.device().into(),
            detail: format!(
                "controller restarted ({greeting:?}) during a run; its queue and state are lost"
            ),
        }
    }

    /// After `ALARM:1`/`ALARM:2`: waits out the firmware's 500 ms (a reset sent then is
    /// forgotten) for `[MSG:Reset to continue]`, sends 0x18 and waits for the greeting.
    fn reset_after_critical_alarm(&mut self) -> Result<(), StageError> {
        let since = self.alarm_at.unwrap_or_else(Instant::now);
        let deadline = since + ALARM_DELAY + self.options.ack_timeout;
        // The message may already have been read (it set `needs_reset`); then this only
        // waits for the rest of the 500 ms.
        while Instant::now() < since + ALARM_DELAY {
            if let Some(line) = self.io.read_line(deadline.min(since + ALARM_DELAY))? {
                self.absorb(Reply::parse(&line));
            }
        }
        for attempt in 0..2 {
            self.io.write(&[SOFT_RESET])?;
            let deadline = Instant::now() + ALARM_DELAY + self.options.ack_timeout;
            while let Some(line) = self.io.read_line(deadline)? {
                if let Some(Reply::Greeting(g)) = self.absorb(Reply::parse(&line)) {
                    self.needs_reset = false;
                    tracing::warn!(
                        "port {}: soft reset after ALARM:{} ({g}); controller locked until $X",
                        self.device(),
                        self.alarm.unwrap_or(0)
                    );
                    return Ok(());
                }
            }
            tracing::warn!(
                "port {}: no greeting after soft reset {}; resending 0x18",
                self.device(),
                attempt + 1
            );
        }
        Err(self.timeout(
            ALARM_DELAY + self.options.ack_timeout,
            "the GRBL greeting after a soft reset (0x18) following a limit alarm",
        ))
    }

    /// Sends one line and waits for its `ok` / `error:N` up to the ack timeout plus
    /// `extra`. An alarm meanwhile swallows the line: `Err(8)` without an answer.
    fn send_line(
        &mut self,
        line: &str,
        extra: Duration,
    ) -> Result<(u64, u64, Result<(), u32>), StageError> {
        debug_assert!(line.ends_with('\n') && line.len() <= MAX_LINE);
        let written = monotonic_ns();
        self.io.write(line.as_bytes())?;
        let timeout = self.options.ack_timeout + extra;
        let mut deadline = Instant::now() + timeout;
        let mut alarm_seen = false;
        loop {
            if self.needs_reset {
                return Ok((written, 0, Err(8)));
            }
            let Some(text) = self.io.read_line(deadline)? else {
                if alarm_seen {
                    return Ok((written, 0, Err(8)));
                }
                return Err(
                    self.timeout(timeout, &format!("ok or error:N to `{}`", line.trim_end()))
                );
            };
            let reply = Reply::parse(&text);
            if let Reply::Alarm(_) = reply {
                alarm_seen = true;
                deadline = deadline.min(Instant::now() + ALARM_DELAY + STOP_SLACK);
            }
            match self.absorb(reply) {
                None | Some(Reply::Status(_)) => {}
                Some(Reply::Ok) => return Ok((written, monotonic_ns(), Ok(()))),
                Some(Reply::Error(n)) => return Ok((written, monotonic_ns(), Err(n))),
                Some(Reply::Greeting(g)) => return Err(self.reset_error(g)),
                Some(_) => {
                    return Err(
                        self.garbage(text, &format!("ok or error:N to `{}`", line.trim_end()))
                    );
                }
            }
        }
    }

    /// `$X` clears the alarm lock (after the reset a limit alarm needs).
    fn unlock(&mut self) -> Result<(), StageError> {
        if self.needs_reset {
            self.reset_after_critical_alarm()?;
        }
        // A late answer to a line the alarm interrupted must not pass for $X's.
        for line in self.io.drain(Duration::from_millis(50))? {
            self.absorb(Reply::parse(&line));
        }
        let code = self.alarm.unwrap_or(0);
        match self.send_line("$X\n", Duration::ZERO)?.2 {
            Ok(()) => {
                tracing::warn!(
                    "port {}: unlocked with $X after {}",
                    self.device(),
                    if code == 0 {
                        "an alarm".to_string()
                    } else {
                        format!("ALARM:{code}")
                    }
                );
                self.alarm = None;
                self.refresh()?;
                Ok(())
            }
            Err(n) => Err(StageError::Refused {
                device: self.device().into(),
                line: "$X".into(),
                code: n,
                meaning: error_meaning(n),
            }),
        }
    }

    /// Jogs still in the controller: the estimate, and when it says full, the controller's
    /// word (Idle, or `Bf:`). On a planner with no block to spare beyond pushq's jogs
    /// only the controller's word counts.
    fn jogs_in_controller(&mut self) -> Result<usize, StageError> {
        let now = Instant::now();
        while self.in_controller.front().is_some_and(|end| *end <= now) {
            self.in_controller.pop_front();
        }
        if self.planner_blocks <= MAX_JOGS_IN_CONTROLLER {
            return self.jogs_in_tight_planner(now);
        }
        if self.in_controller.len() < self.limit()
            || self.room_checked.is_some_and(|t| t.elapsed() < ROOM_CHECK)
        {
            return Ok(self.in_controller.len());
        }
        self.room_checked = Some(now);
        let s = self.refresh()?;
        if let Some(free) = s.free_blocks {
            let queued = self.planner_blocks.saturating_sub(free as usize);
            while self.in_controller.len() > queued {
                self.in_controller.pop_front();
            }
        }
        Ok(self.in_controller.len())
    }

    /// The estimate (motion time from the settings) may free a block a moment before the
    /// firmware does, and on a planner pushq's jogs fill that moment would leave the next
    /// line waiting for room: before a jog is sent, a status report must show room (Idle,
    /// or `Bf:` with a free block; moving without `Bf:` counts as full).
    fn jogs_in_tight_planner(&mut self, now: Instant) -> Result<usize, StageError> {
        let s = self.refresh()?;
        if s.state != State::Idle {
            let queued = match s.free_blocks {
                Some(free) => self.planner_blocks.saturating_sub(free as usize),
                None => self.planner_blocks,
            };
            while self.in_controller.len() > queued {
                self.in_controller.pop_front();
            }
            while self.in_controller.len() < queued {
                let end = self.in_controller.back().copied().unwrap_or(now).max(now);
                self.in_controller.push_back(end);
            }
        }
        Ok(self.in_controller.len())
    }

    fn limit(&self) -> usize {
        MAX_JOGS_IN_CONTROLLER.min(self.planner_blocks).max(1)
    }

    /// The move clamped to the bounds from where the last jog ends; `None` = nothing left.
    fn bounded(&mut self, mv: MachineMove) -> Result<Option<MachineMove>, StageError> {
        let Some(bounds) = self.bounds else {
            return Ok(Some(mv));
        };
        let from = match self.planned_end.or(self.position) {
            Some(p) => p,
            None => self.refresh()?.position.ok_or_else(|| StageError::State {
                device: self.device().into(),
                detail: "status reports carry no position; travel bounds need MPos ($10=1)".into(),
            })?,
        };
        let to = bounds.clamp(MachinePosition {
            x: Millimetres(from.x.0 + mv.x.0),
            y: Millimetres(from.y.0 + mv.y.0),
        });
        // Moves are sent with three decimals: round so the planned end stays exact.
        let round = |v: f64| (v * 1000.0).round() / 1000.0;
        let clamped = MachineMove {
            x: Millimetres(round(to.x.0 - from.x.0)),
            y: Millimetres(round(to.y.0 - from.y.0)),
        };
        if clamped.x.0 == 0.0 && clamped.y.0 == 0.0 {
            return Ok(None);
        }
        Ok(Some(clamped))
    }

    /// After `error:8` to a jog: the controller is not Idle (a jog running in Run, a
    /// hold). Waits until it is, or locked; the jog is not retried (it is stale).
    fn wait_idle(&mut self, line: &str) -> Result<Outcome, StageError> {
        let limit = self.options.ack_timeout + self.stop_budget() * 4;
        let start = Instant::now();
        let mut last = State::Other(String::new());
        while start.elapsed() < limit {
            let s = self.refresh()?;
            match s.state {
                State::Idle => {
                    tracing::warn!(
                        "port {}: `{line}` refused with error:8 (controller was {last:?}, not \
                         Idle); waited {} ms for Idle, jog dropped",
                        self.device(),
                        start.elapsed().as_millis()
                    );
                    return Ok(Outcome::Rejected(8));
                }
                State::Alarm => return Ok(Outcome::Alarm(self.alarm.unwrap_or(0))),
                other => last = other,
            }
            std::thread::sleep(IDLE_POLL);
        }
        tracing::warn!(
            "port {}: `{line}` refused with error:8; controller still {last:?} after {} ms",
            self.device(),
            limit.as_millis()
        );
        Ok(Outcome::Rejected(8))
    }

    /// The longest a deceleration from the feed can take, plus slack.
    fn stop_budget(&self) -> Duration {
        let v = self.feed.0 / 60.0 * std::f64::consts::SQRT_2;
        Duration::from_secs_f64(v / (self.accel * std::f64::consts::SQRT_2)) + STOP_SLACK
    }

    /// How far a deceleration from the feed can carry the machine, plus 0.05 mm.
    fn stop_reach(&self) -> f64 {
        let v = self.feed.0 / 60.0 * std::f64::consts::SQRT_2;
        v * v / (2.0 * self.accel) + 0.05
    }

    fn distance(a: Option<MachinePosition>, b: Option<MachinePosition>) -> f64 {
        match (a, b) {
            (Some(a), Some(b)) => (a.x.0 - b.x.0).hypot(a.y.0 - b.y.0),
            _ => 0.0,
        }
    }

    /// Waits for the greeting after a soft reset (through `ALARM:3` and its 500 ms).
    fn wait_greeting(&mut self) -> Result<(), StageError> {
        let limit = ALARM_DELAY + self.options.ack_timeout;
        let deadline = Instant::now() + limit;
        while let Some(line) = self.io.read_line(deadline)? {
            if let Some(Reply::Greeting(g)) = self.absorb(Reply::parse(&line)) {
                tracing::debug!("port {}: {g}", self.device());
                // A reset is not critical: a limit alarm raised before it is cleared too.
                self.needs_reset = false;
                return Ok(());
            }
        }
        Err(self.timeout(limit, "the GRBL greeting after a soft reset (0x18)"))
    }

    /// The verified stop (module docs).
    fn verified_stop(&mut self) -> Result<Ack, StageError> {
        if self.needs_reset {
            // A limit alarm has already killed the motion.
            self.reset_after_critical_alarm()?;
        }
        let written = monotonic_ns();
        self.io.write(&[JOG_CANCEL, STATUS_QUERY])?;
        let mut escalation = Escalation::JogCancel;
        let first = self.wait_any_status()?;
        let origin = first.position.or(self.position);
        if first.state == State::Run {
            // GRBL ignores the jog cancel in Run: hold at once, not a poll later.
            self.escalate(&mut escalation, Escalation::FeedHold, &first);
        }
        let mut prev = first;
        let mut phase = Instant::now();
        let mut phase_origin = origin;
        let overall = Instant::now();
        let give_up = self.stop_budget() * 3 + ALARM_DELAY * 2 + self.options.ack_timeout * 2;
        loop {
            std::thread::sleep(STOP_POLL);
            self.io.write(&[STATUS_QUERY])?;
            let s = self.wait_any_status()?;
            let still = s.position.is_some() && s.position == prev.position;
            let at_rest =
                still && s.state == prev.state && matches!(s.state, State::Idle | State::Alarm);
            if at_rest {
                return Ok(self.stopped(written, origin, escalation, &s));
            }
            let moved = Self::distance(phase_origin, s.position);
            let overdue = phase.elapsed() > self.stop_budget() || moved > self.stop_reach();
            match (escalation, &s.state) {
                (_, State::Hold) if s.hold_complete && still => {
                    // At rest in a hold: the planner still holds the rest of the jogs. A
                    // reset at rest flushes them without an alarm.
                    self.io.write(&[SOFT_RESET])?;
                    self.wait_greeting()?;
                }
                (Escalation::JogCancel, State::Run) => {
                    self.escalate(&mut escalation, Escalation::FeedHold, &s);
                    phase = Instant::now();
                    phase_origin = s.position;
                }
                (Escalation::JogCancel, _) if overdue => {
                    self.escalate(&mut escalation, Escalation::FeedHold, &s);
                    phase = Instant::now();
                    phase_origin = s.position;
                }
                (Escalation::FeedHold, _) if overdue && !s.hold_complete => {
                    self.escalate(&mut escalation, Escalation::SoftReset, &s);
                    self.wait_greeting()?;
                    phase = Instant::now();
                    phase_origin = s.position;
                }
                _ => {}
            }
            if overall.elapsed() > give_up {
                return Err(StageError::State {
                    device: self.device().into(),
                    detail: format!(
                        "stage still {:?} at {:?} {} ms after jog cancel, feed hold and soft \
                         reset; expected it at rest: cut the power",
                        s.state,
                        s.position.map(|p| (p.x.0, p.y.0)),
                        overall.elapsed().as_millis()
                    ),
                });
            }
            prev = s;
        }
    }

    fn escalate(&mut self, level: &mut Escalation, to: Escalation, s: &Status) {
        let byte = match to {
            Escalation::FeedHold => FEED_HOLD,
            _ => SOFT_RESET,
        };
        tracing::warn!(
            "port {}: still {:?} at {:?} after {}: sending {}",
            self.device(),
            s.state,
            s.position.map(|p| (p.x.0, p.y.0)),
            level.describe(),
            to.describe()
        );
        let _ = self.io.write(&[byte]);
        *level = to;
    }

    /// A status report, reading past a greeting (a reset during the stop) and alarms.
    fn wait_any_status(&mut self) -> Result<Status, StageError> {
        let deadline = Instant::now() + self.options.ack_timeout + ALARM_DELAY;
        loop {
            let Some(line) = self.io.read_line(deadline)? else {
                return Err(self.timeout(self.options.ack_timeout, "a status report to `?`"));
            };
            match self.absorb(Reply::parse(&line)) {
                Some(Reply::Status(s)) => return Ok(s),
                Some(Reply::Greeting(_)) => {
                    self.needs_reset = false;
                    self.io.write(&[STATUS_QUERY])?;
                }
                // A jog's late ok or error, feedback: not what a stop waits for.
                _ => {}
            }
            if self.needs_reset {
                self.reset_after_critical_alarm()?;
                self.io.write(&[STATUS_QUERY])?;
            }
        }
    }

    fn stopped(
        &mut self,
        written: u64,
        origin: Option<MachinePosition>,
        escalation: Escalation,
        s: &Status,
    ) -> Ack {
        let acknowledged = monotonic_ns();
        self.in_controller.clear();
        self.planned_end = s.position;
        let distance = Self::distance(origin, s.position);
        let report = StopReport {
            distance_mm: distance,
            duration: Duration::from_nanos(acknowledged.saturating_sub(written)),
            escalation,
            alarm: if s.state == State::Alarm {
                Some(self.alarm.unwrap_or(0))
            } else {
                None
            },
        };
        if escalation != Escalation::JogCancel || report.alarm.is_some() {
            tracing::warn!(
                "port {}: stage stopped by {} after {:.3} mm and {} ms; controller {}",
                self.device(),
                escalation.describe(),
                distance,
                report.duration.as_millis(),
                match report.alarm {
                    Some(code) => format!(
                        "in ALARM:{code} ({}): needs $X (--unlock-on-alarm) or homing",
                        alarm_meaning(code)
                    ),
                    None => "Idle".to_string(),
                }
            );
        }
        Ack {
            written_ns: written,
            acknowledged_ns: acknowledged,
            outcome: Outcome::Stopped,
            stop: Some(report),
        }
    }
}

/// `$J=G91 G21 X<dx> Y<dy> F<feed>`: relative, millimetres (for this line only, whatever
/// the controller's modal state), three decimals as GRBL reports positions.
pub fn jog_line(mv: MachineMove, feed: MmPerMin) -> Result<String, StageError> {
    let line = format!(
        "$J=G91 G21 X{} Y{} F{:.0}\n",
        three_decimals(mv.x.0),
        three_decimals(mv.y.0),
        feed.0
    );
    if line.len() > MAX_LINE {
        return Err(StageError::LineTooLong(
            mv.x.0.abs().max(mv.y.0.abs()),
            feed.0,
        ));
    }
    Ok(line)
}

impl Stage for GrblStage {
    fn device(&self) -> &str {
        self.io.device()
    }

    fn jog(&mut self, mv: MachineMove) -> Result<Ack, StageError> {
        if self.needs_reset {
            self.reset_after_critical_alarm()?;
        }
        if let Some(code) = self.alarm {
            if !self.options.unlock_on_alarm {
                return Ok(Ack::unsent(Outcome::Alarm(code)));
            }
            self.unlock()?;
        }
        let Some(mv) = self.bounded(mv)? else {
            tracing::debug!("port {}: jog at the travel bounds, not sent", self.device());
            return Ok(Ack::unsent(Outcome::Rejected(15)));
        };
        let queued = self.jogs_in_controller()?;
        if queued >= self.limit() {
            if !self.busy_logged {
                tracing::warn!(
                    "port {}: {queued} jogs still in the controller: commands are skipped until \
                     one ends (logged once)",
                    self.device()
                );
                self.busy_logged = true;
            }
            return Ok(Ack::unsent(Outcome::Busy(queued as u32)));
        }
        let line = jog_line(mv, self.feed)?;
        let jog_time = move_time(mv.x.0.hypot(mv.y.0), self.feed.0 / 60.0, self.accel);
        let (written, acked, result) = self.send_line(&line, jog_time)?;
        let outcome = match result {
            Ok(()) => {
                let start = self
                    .in_controller
                    .back()
                    .copied()
                    .unwrap_or_else(Instant::now)
                    .max(Instant::now());
                self.in_controller.push_back(start + jog_time);
                let from = self.planned_end.or(self.position);
                self.planned_end = from.map(|p| MachinePosition {
                    x: Millimetres(p.x.0 + mv.x.0),
                    y: Millimetres(p.y.0 + mv.y.0),
                });
                Outcome::Moved
            }
            Err(n @ (13 | 15)) => {
                tracing::warn!(
                    "port {}: `{}` refused: error:{n} ({})",
                    self.device(),
                    line.trim_end(),
                    error_meaning(n)
                );
                Outcome::Rejected(n)
            }
            Err(8) if self.alarm.is_none() => self.wait_idle(line.trim_end())?,
            Err(8 | 9) => Outcome::Alarm(self.alarm.unwrap_or(0)),
            Err(n) => {
                return Err(StageError::Refused {
                    device: self.device().into(),
                    line: line.trim_end().into(),
                    code: n,
                    meaning: error_meaning(n),
                });
            }
        };
        Ok(Ack {
            written_ns: written,
            acknowledged_ns: acked,
            outcome,
            stop: None,
        })
    }

    /// No line is ever in flight here (send-response), so 0x85 cannot be overtaken by a
    /// jog line still in GRBL's buffer.
    fn stop(&mut self) -> Result<Ack, StageError> {
        self.verified_stop()
    }

    fn poll_status(&mut self) -> Result<(), StageError> {
        self.query_status()?;
        Ok(())
    }

    fn has_status(&self) -> bool {
        true
    }

    fn position(&self) -> Option<MachinePosition> {
        self.position
    }

    /// After a failure: the verified stop if the controller still answers, else jog
    /// cancel, feed hold and, a moment later, a soft reset.
    fn emergency_stop(&mut self) {
        match self.verified_stop() {
            Ok(ack) => {
                if let Some(r) = ack.stop {
                    tracing::warn!(
                        "port {}: emergency stop verified: {:.3} mm after the request, {} ms, by {}",
                        self.io.device(),
                        r.distance_mm,
                        r.duration.as_millis(),
                        r.escalation.describe()
                    );
                }
            }
            Err(e) => {
                tracing::error!(
                    "port {}: emergency stop not verified ({e}); sending jog cancel, feed hold \
                     and soft reset",
                    self.io.device()
                );
                let _ = self.io.write(&[JOG_CANCEL, FEED_HOLD]);
                // Time to decelerate before the reset, bounded: the settings may be unknown.
                std::thread::sleep(self.stop_budget().min(Duration::from_secs(1)));
                let _ = self.io.write(&[SOFT_RESET]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jog_lines_fit_grbl() {
        let mv = MachineMove {
            x: Millimetres(1.4647),
            y: Millimetres(-1.4647),
        };
        let line = jog_line(mv, MmPerMin(2197.05)).unwrap();
        assert_eq!(line, "$J=G91 G21 X1.465 Y-1.465 F2197\n");
        let huge = MachineMove {
            x: Millimetres(1e70),
            y: Millimetres(0.0),
        };
        assert!(jog_line(huge, MmPerMin(1.0)).is_err());
    }

    #[test]
    fn bounds_parse_and_clamp() {
        let b: Bounds = "-135,-1,-107,-1".parse().unwrap();
        let p = b.clamp(MachinePosition {
            x: Millimetres(0.0),
            y: Millimetres(-200.0),
        });
        assert_eq!((p.x.0, p.y.0), (-1.0, -107.0));
        assert!("1,0,0,1".parse::<Bounds>().is_err());
        assert!("1,2,3".parse::<Bounds>().is_err());
    }
}
