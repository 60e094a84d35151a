//! GRBL 1.1 in jog mode, safe on the firmware as it really behaves: one
//! `$J=G91 G21 X.. Y.. F..` line per move, streamed send-response (at most one line of
//! ≤ 80 bytes unacknowledged, far under the 127-byte receive buffer), at most
//! [`MAX_JOGS_IN_CONTROLLER`] jogs in GRBL's planner counted from what GRBL says
//! ([`queue`]: `Bf:` and the `ok`s), the end of each jog's motion seen (`Idle`), a stop
//! that is verified and escalated only when the stage is not slowing ([`stop`]), alarms
//! recovered by the firmware's own messages ([`alarm`]), the version and the settings
//! checked at connect and the travel bounded. [`protocol`] reads and writes the lines.

mod alarm;
mod protocol;
mod queue;
mod reply;
pub mod settings;
mod stop;

use std::time::{Duration, Instant};

pub use reply::{Reply, State, Status, alarm_meaning, error_meaning};
use settings::ControllerSettings;

use crate::{
    Ack, Interrupt, MachineMove, MachinePosition, MmPerMin, MotionEvent, Outcome, SerialLines,
    Stage, StageError, three_decimals,
};
use pushq_world::Millimetres;
use queue::Queue;

const STATUS_QUERY: u8 = b'?';
const JOG_CANCEL: u8 = 0x85;
const FEED_HOLD: u8 = b'!';
const SOFT_RESET: u8 = 0x18;
/// GRBL's longest line (LINE_BUFFER_SIZE 80, newline included).
const MAX_LINE: usize = 80;
/// Jogs pushq keeps in GRBL's planner (the running one and one queued behind it): with
/// settings where a step from rest fits a frame ([`settings::budget`]) the stage keeps
/// up with one command per frame, a jog line never meets a full planner, and a stop has
/// at most two steps of planned motion to cut short.
pub const MAX_JOGS_IN_CONTROLLER: usize = 2;
/// A GRBL board that resets when its port opens (Arduino DTR) needs this to boot.
const BOOT_WINDOW: Duration = Duration::from_millis(2500);
const BOOT_POLL: Duration = Duration::from_millis(250);

/// Whether settings that cannot keep up with the loop are adapted to or refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SettingsPolicy {
    /// Lower the feed to the max rate, set `$10=3`, and warn once with the numbers.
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

    fn contains(&self, p: MachinePosition) -> bool {
        self.clamp(p) == p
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
    /// Raise the feed to what a step from rest needs ([`settings::budget`]).
    pub auto_feed: bool,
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
    /// `[MSG:Reset to continue]` has come: a reset now is not forgotten.
    reset_allowed: bool,
    alarm_at: Option<Instant>,
    settings: ControllerSettings,
    planner_blocks: usize,
    /// The feed sent, after the settings check.
    feed: MmPerMin,
    /// Lowest axis acceleration, mm/s² (stop budgets); stock until `$$` is read.
    accel: f64,
    queue: Queue,
    /// Where the last jog sent ends, machine coordinates.
    planned_end: Option<MachinePosition>,
    bounds: Option<Bounds>,
    busy_logged: bool,
    /// SIGINT/SIGTERM, asked during the wait for Idle after `error:8`.
    interrupt: Option<Interrupt>,
}

impl GrblStage {
    /// Finds a GRBL 1.1 controller on `io` (polling `?` through a board's boot), refuses
    /// any other with a feed hold sent first, stops whatever it is doing, reads and
    /// checks its settings, homes if asked and unlocks an alarm when allowed.
    pub fn connect(io: SerialLines, options: GrblOptions) -> Result<GrblStage, StageError> {
        let mut stage = GrblStage {
            io,
            options,
            position: None,
            alarm: None,
            needs_reset: false,
            reset_allowed: false,
            alarm_at: None,
            settings: ControllerSettings::default(),
            planner_blocks: 15,
            feed: options.feed,
            accel: 10.0,
            queue: Queue::default(),
            planned_end: None,
            bounds: options.bounds,
            busy_logged: false,
            interrupt: None,
        };
        match stage.handshake() {
            Ok(()) => {}
            // Not GRBL 1.1: `!` is sent; its stop logic is not this one's.
            Err(e @ StageError::Dialect { .. }) => return Err(e),
            Err(e) => {
                // The port is open: whatever the controller is doing, ask it to stop.
                stage.emergency_stop();
                return Err(e);
            }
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
                // The stop's budgets need the real acceleration, not the stock one.
                if let Ok(lines) = self.command("$$") {
                    for line in lines {
                        self.settings.absorb(&line);
                    }
                    if let Some(a) = self.settings.acceleration() {
                        self.accel = a.max(1e-3);
                    }
                }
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
        self.refresh()?;
        match (self.bounds, self.position) {
            (None, _) => tracing::warn!(
                "port {}: no travel bounds (--home or --bounds): jogs are not limited",
                self.device()
            ),
            (Some(b), Some(p)) if !b.contains(p) => tracing::warn!(
                "port {}: the machine at MPos {:.3},{:.3} is outside the travel bounds X {:?} \
                 Y {:?}: the first jogs move it into them (check --bounds against where the \
                 controller counts from)",
                self.device(),
                p.x.0,
                p.y.0,
                b.x,
                b.y
            ),
            _ => {}
        }
        Ok(())
    }

    /// `$I` (the version) and `$$`, then the check of max rate, acceleration, report mask and `$1`.
    fn read_settings(&mut self) -> Result<(), StageError> {
        for line in self.check_version()? {
            // [OPT:V,15,128]: the planner's usable blocks.
            if let Some(opt) = line.strip_prefix("[OPT:").and_then(|o| o.strip_suffix(']'))
                && let Some(blocks) = opt.split(',').nth(1).and_then(|b| b.parse().ok())
            {
                self.planner_blocks = blocks;
            }
        }
        for line in self.command("$$")? {
            self.settings.absorb(&line);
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
        let b = settings::budget(
            rate,
            accel,
            self.settings.get(11).unwrap_or(0.01),
            self.options.step.0,
            want,
            self.options.auto_feed,
            self.options.frame_period,
        );
        let ms = |d: Duration| d.as_secs_f64() * 1000.0;
        let mut problems = Vec::new();
        if !b.fits || b.feed + 0.5 < want {
            problems.push(format!(
                "$110={:.0} $111={:.0} (mm/min) and $120={:.0} $121={:.0} (mm/s²) make a {} mm \
                 step from rest to rest (a reversal: GRBL stops there) take {:.0} ms at \
                 {:.0} mm/min, over the {:.0} ms one step per {:.0} ms frame allows (in a \
                 straight run {:.0} ms, between 90° turns {:.0} ms at GRBL's {:.1} mm/s junction \
                 speed); set $110 and $111 to at least {:.0} and $120 and $121 to at least {:.0} \
                 (and leave --feed-mm-min out: the feed is then the one that fits)",
                self.settings.get(110).unwrap_or(0.0),
                self.settings.get(111).unwrap_or(0.0),
                self.settings.get(120).unwrap_or(0.0),
                self.settings.get(121).unwrap_or(0.0),
                three_decimals(self.options.step.0),
                ms(b.rest_to_rest),
                b.feed,
                ms(b.allowed),
                ms(self.options.frame_period),
                ms(b.straight_run),
                ms(b.turn_90),
                b.junction_90_mm_s,
                b.needed_rate.ceil(),
                b.needed_accel.ceil(),
            ));
        }
        let mask = self.settings.get(10).unwrap_or(0.0);
        let mask_ok = self.settings.reports_mpos() && self.settings.reports_buffer();
        if !mask_ok {
            problems.push(format!(
                "$10={mask:.0}: pushq counts GRBL's planner blocks from Bf: in machine-position \
                 reports; set $10=3"
            ));
        }
        if let Some(lock) = self.settings.get(1).filter(|l| *l < 255.0 && *l > 0.0) {
            tracing::warn!(
                "port {device}: $1={lock:.0}: GRBL's main loop stalls {lock:.0} ms each time a \
                 motion ends (no ok, no status report meanwhile); $1=255 keeps the steppers \
                 enabled and avoids it"
            );
        }
        self.feed = MmPerMin(b.feed);
        if problems.is_empty() {
            return Ok(());
        }
        if self.options.settings_policy == SettingsPolicy::Strict {
            return Err(StageError::Settings {
                device,
                detail: format!("{} (or run with --adapt-feed)", problems.join("; ")),
            });
        }
        if !mask_ok {
            self.command("$10=3")?;
            self.settings.absorb("$10=3");
        }
        tracing::warn!(
            "port {device}: {}; adapted: feed {:.0} mm/min (asked {want:.0}){}, at most \
             {MAX_JOGS_IN_CONTROLLER} jogs in the controller, commands meeting a busy stage are \
             skipped",
            problems.join("; "),
            b.feed,
            if mask_ok { "" } else { ", $10=3 set" },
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

    /// Whether SIGINT/SIGTERM came (never, without an [`Interrupt`]).
    fn interrupted(&mut self) -> bool {
        self.interrupt.as_mut().is_some_and(|check| check())
    }

    fn limit(&self) -> usize {
        MAX_JOGS_IN_CONTROLLER.min(self.planner_blocks).max(1)
    }

    /// Whether the planner has room for pushq's next jog: the count from `Bf:` and the
    /// `ok`s, and when it says full, a fresh status report.
    fn has_room(&mut self) -> Result<bool, StageError> {
        if self.queue.blocks() < self.limit() {
            return Ok(true);
        }
        self.refresh()?;
        Ok(self.queue.blocks() < self.limit())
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
                detail: "status reports carry no position; travel bounds need MPos ($10=3)".into(),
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
        if !self.has_room()? {
            let queued = self.queue.blocks();
            if !self.busy_logged {
                tracing::warn!(
                    "port {}: {queued} jogs still in GRBL's planner (Bf:): commands are skipped \
                     until one is done (logged once)",
                    self.device()
                );
                self.busy_logged = true;
            }
            return Ok(Ack::unsent(Outcome::Busy(queued as u32)));
        }
        let line = jog_line(mv, self.feed)?;
        let jog_time = settings::move_time(mv.x.0.hypot(mv.y.0), self.feed.0 / 60.0, self.accel);
        let (written, acked, result) = self.send_line(&line, jog_time)?;
        let outcome = match result {
            Ok(()) => {
                self.queue.acknowledged();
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
            Err(9) if self.alarm.is_none() => {
                // G-code lock without an alarm pushq knows of: refused, not an alarm.
                tracing::warn!(
                    "port {}: `{}` refused with error:9 ({})",
                    self.device(),
                    line.trim_end(),
                    error_meaning(9)
                );
                Outcome::Rejected(9)
            }
            Err(n @ (8 | 9)) => {
                tracing::warn!(
                    "port {}: `{}` refused with error:{n} ({}): the controller is locked",
                    self.device(),
                    line.trim_end(),
                    error_meaning(n)
                );
                Outcome::Alarm(self.alarm.unwrap_or(0))
            }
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
        self.refresh()?;
        Ok(())
    }

    fn has_status(&self) -> bool {
        true
    }

    fn position(&self) -> Option<MachinePosition> {
        self.position
    }

    fn emergency_stop(&mut self) {
        self.emergency();
    }

    fn unfinished_jogs(&self) -> usize {
        self.queue.unfinished()
    }

    fn take_motion_events(&mut self) -> Vec<MotionEvent> {
        self.queue.take_events()
    }

    fn set_interrupt(&mut self, interrupt: Interrupt) {
        self.interrupt = Some(interrupt);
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
        assert!(!b.contains(MachinePosition {
            x: Millimetres(0.0),
            y: Millimetres(-50.0)
        }));
        assert!("1,0,0,1".parse::<Bounds>().is_err());
        assert!("1,2,3".parse::<Bounds>().is_err());
    }
}
