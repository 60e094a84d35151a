//! The two-axis stage that drags the magnet, behind one interface ([`Stage`]) with three
//! drivers: GRBL 1.1 jog mode ([`grbl`]), a minimal line protocol for a custom
//! open-loop controller ([`line`]) and a dry run ([`dry_run`]); plus the loop of
//! pushq-motor ([`motor`]): commands in, moves out, a watchdog that stops the stage.
//!
//! Axis mapping: the world's plane has `x` to the right and `y` DOWN (image rows).
//! A machine's Y axis usually points away from the operator, which the camera above
//! sees as up the image, so the default [`AxisMap`] is `x,-y`: machine X = plane x,
//! machine Y = -plane y (North = +Y). `--axes` changes it for other mountings.

pub mod dry_run;
pub mod grbl;
pub mod line;
pub mod motor;
pub mod port;

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use pushq_world::{Action, Millimetres};

pub use port::SerialLines;

/// Which controller language the port speaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Protocol {
    Grbl,
    Line,
}

impl FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "grbl" => Ok(Protocol::Grbl),
            "line" => Ok(Protocol::Line),
            _ => Err(format!("protocol {s:?}: expected grbl or line")),
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Protocol::Grbl => "grbl",
            Protocol::Line => "line",
        })
    }
}

/// A feed rate in mm/min, the unit of GRBL's `F` word.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
pub struct MmPerMin(pub f64);

/// One relative move in machine axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MachineMove {
    pub x: Millimetres,
    pub y: Millimetres,
}

/// A machine position (X, Y) in mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MachinePosition {
    pub x: Millimetres,
    pub y: Millimetres,
}

/// One machine axis as a signed plane axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct SignedAxis {
    plane_y: bool,
    negate: bool,
}

/// How plane directions map to machine axes: `"x,-y"` = machine X is plane x, machine
/// Y is minus plane y (the default); `"y,x"` swaps the axes, and so on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AxisMap {
    machine_x: SignedAxis,
    machine_y: SignedAxis,
}

impl Default for AxisMap {
    fn default() -> Self {
        "x,-y".parse().expect("the default axis map parses")
    }
}

impl FromStr for AxisMap {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("axes {s:?}: expected two of x, -x, y, -y naming both, e.g. x,-y");
        let axis = |t: &str| match t.trim() {
            "x" | "+x" => Some(SignedAxis {
                plane_y: false,
                negate: false,
            }),
            "-x" => Some(SignedAxis {
                plane_y: false,
                negate: true,
            }),
            "y" | "+y" => Some(SignedAxis {
                plane_y: true,
                negate: false,
            }),
            "-y" => Some(SignedAxis {
                plane_y: true,
                negate: true,
            }),
            _ => None,
        };
        let (a, b) = s.split_once(',').ok_or_else(bad)?;
        let (mx, my) = (axis(a).ok_or_else(bad)?, axis(b).ok_or_else(bad)?);
        if mx.plane_y == my.plane_y {
            return Err(bad());
        }
        Ok(AxisMap {
            machine_x: mx,
            machine_y: my,
        })
    }
}

impl AxisMap {
    fn pick(a: SignedAxis, dx: f64, dy: f64) -> f64 {
        let v = if a.plane_y { dy } else { dx };
        if a.negate { -v } else { v }
    }

    /// The machine move for a plane displacement.
    pub fn to_machine(&self, dx: f64, dy: f64) -> MachineMove {
        MachineMove {
            x: Millimetres(Self::pick(self.machine_x, dx, dy)),
            y: Millimetres(Self::pick(self.machine_y, dx, dy)),
        }
    }

    /// The plane coordinates of a machine position (the inverse of [`Self::to_machine`]).
    pub fn to_plane(&self, p: MachinePosition) -> (f64, f64) {
        let (mut x, mut y) = (0.0, 0.0);
        for (a, v) in [(self.machine_x, p.x.0), (self.machine_y, p.y.0)] {
            let v = if a.negate { -v } else { v };
            if a.plane_y { y = v } else { x = v }
        }
        (x, y)
    }

    /// The machine move of `action` with `step` per axis (a diagonal moves a step on
    /// both axes, as the world model does).
    pub fn action_move(&self, action: Action, step: Millimetres) -> MachineMove {
        let d = action.direction();
        self.to_machine(d.x * step.0, d.y * step.0)
    }
}

/// `v` mm with three decimals (GRBL's resolution), never `-0.000`.
pub(crate) fn three_decimals(v: f64) -> String {
    let r = (v * 1000.0).round() / 1000.0;
    // -0.0 (a negated zero axis) would print as "-0.000".
    format!("{:.3}", if r == 0.0 { 0.0 } else { r })
}

/// How a stage handled one move or stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Moved,
    Stopped,
    DryRun,
    /// `error:N` (GRBL) or `ERR` (line protocol, code 0): refused, the stage carries on.
    Rejected(u32),
    /// The controller is in alarm `N` (0 = code unknown): nothing moved.
    Alarm(u32),
    /// Not sent: `N` jogs are still in the controller (it cannot keep up).
    Busy(u32),
}

/// What a stop took to be verified.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Escalation {
    /// The jog cancel (or the line protocol's `S`) was enough.
    JogCancel = 1,
    /// A feed hold `!` was needed (the machine ran in `Run`, or kept moving).
    FeedHold = 2,
    /// A soft reset while moving was needed: the controller is left in `ALARM:3`.
    SoftReset = 3,
}

impl Escalation {
    pub fn describe(self) -> &'static str {
        match self {
            Escalation::JogCancel => "jog cancel (0x85)",
            Escalation::FeedHold => "feed hold (!)",
            Escalation::SoftReset => "soft reset (0x18)",
        }
    }
}

/// A verified stop: the controller reported the machine at rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StopReport {
    /// Path length from the position at the stop request to the position at rest, mm.
    pub distance_mm: f64,
    /// From the stop request to the machine seen at rest.
    pub duration: Duration,
    pub escalation: Escalation,
    /// The alarm the controller is left in (`ALARM:3` after a reset while moving).
    pub alarm: Option<u32>,
}

/// When the request left for the device and when the device confirmed it, in
/// `pushq_messages::monotonic_ns`; 0 = did not happen (dry run, not sent in alarm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ack {
    pub written_ns: u64,
    pub acknowledged_ns: u64,
    pub outcome: Outcome,
    /// For a stop the driver verified: how far and how long.
    pub stop: Option<StopReport>,
}

impl Ack {
    pub fn unsent(outcome: Outcome) -> Ack {
        Ack {
            written_ns: 0,
            acknowledged_ns: 0,
            outcome,
            stop: None,
        }
    }
}

/// The end of jogs a stage acknowledged, in the order they were sent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionEvent {
    /// The controller reported the machine at rest (GRBL `Idle`) after the `jogs` oldest
    /// unfinished jogs: their motion has ended. When, `pushq_messages::monotonic_ns`.
    AtRest {
        jogs: usize,
        at_ns: u64,
        position: Option<MachinePosition>,
    },
    /// The `jogs` oldest unfinished jogs were cut short (a stop, an alarm, a reset).
    Abandoned { jogs: usize },
}

/// A stage failure: each names the device and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("port {device}: {detail}")]
    Open { device: String, detail: String },
    #[error("port {device}: {detail}")]
    Io { device: String, detail: String },
    #[error(
        "port {device}: no answer within {} ms, expected {expected} \
         (is the controller powered, the baud rate right, the protocol {protocol}?)",
        timeout.as_millis()
    )]
    Timeout {
        device: String,
        timeout: Duration,
        expected: String,
        protocol: Protocol,
    },
    #[error("port {device}: controller answered {got:?}, expected {expected}")]
    Unexpected {
        device: String,
        got: String,
        expected: String,
    },
    #[error(
        "port {device}: controller refused `{line}` with error:{code} ({meaning}), expected ok"
    )]
    Refused {
        device: String,
        line: String,
        code: u32,
        meaning: &'static str,
    },
    #[error("port {device}: {detail}")]
    State { device: String, detail: String },
    #[error("port {device}: controller settings: {detail}")]
    Settings { device: String, detail: String },
    #[error(
        "port {device}: controller is not GRBL 1.1 ({found}); pushq-motor speaks GRBL 1.1's \
         jog mode: flash GRBL 1.1 (the stage was sent a feed hold `!` first)"
    )]
    Dialect { device: String, found: String },
    #[error("step {0} mm and feed {1} mm/min make a jog line longer than GRBL's 80 characters")]
    LineTooLong(f64, f64),
}

/// Asks whether SIGINT/SIGTERM came (true once it has, from then on): lets a driver end
/// a long wait of its own early instead of holding the process past Ctrl-C.
pub type Interrupt = Box<dyn FnMut() -> bool>;

/// The one interface of every stage driver.
pub trait Stage {
    /// The device path, or `dry-run`.
    fn device(&self) -> &str;
    /// Moves by `mv` (relative, machine axes) and waits for the controller's answer.
    fn jog(&mut self, mv: MachineMove) -> Result<Ack, StageError>;
    /// Stops any motion and waits until the stage stands still.
    fn stop(&mut self) -> Result<Ack, StageError>;
    /// Refreshes [`Stage::position`] from the controller (GRBL `?`); a no-op elsewhere.
    fn poll_status(&mut self) -> Result<(), StageError> {
        Ok(())
    }
    /// Whether [`Stage::poll_status`] does anything.
    fn has_status(&self) -> bool {
        false
    }
    /// Last known machine position; `None` for open-loop controllers.
    fn position(&self) -> Option<MachinePosition> {
        None
    }
    /// Best effort after a failure: ask the controller to stop without waiting.
    fn emergency_stop(&mut self) {}
    /// Jogs acknowledged whose end the stage has not seen yet (0 where it cannot see).
    fn unfinished_jogs(&self) -> usize {
        0
    }
    /// What the stage has seen of its jogs' ends since the last call, oldest first.
    fn take_motion_events(&mut self) -> Vec<MotionEvent> {
        Vec::new()
    }
    /// Where the driver asks whether to give up a long wait (drivers without one ignore it).
    fn set_interrupt(&mut self, _interrupt: Interrupt) {}
}

/// Everything needed to open a stage.
#[derive(Clone, Debug)]
pub struct StageSpec {
    /// `None` = dry run.
    pub port: Option<PathBuf>,
    pub protocol: Protocol,
    pub baud: u32,
    pub feed: MmPerMin,
    pub ack_timeout: Duration,
    pub unlock_on_alarm: bool,
    pub settings_policy: grbl::SettingsPolicy,
    /// Move per axis of one action, and one command per frame period (settings check).
    pub step: Millimetres,
    pub frame_period: Duration,
    /// Raise `feed` (GRBL) to the lowest that lets a step from rest fit one frame
    /// period at the controller's acceleration.
    pub auto_feed: bool,
    /// Home at connect (GRBL `$H`).
    pub home: bool,
    /// Travel bounds in machine coordinates.
    pub bounds: Option<grbl::Bounds>,
}

impl StageSpec {
    /// `port` (None = dry run) speaking `protocol` with pushq-motor's defaults: 115,200
    /// baud, the step of the trained table, one step per 40 ms frame at a feed that does
    /// a diagonal step in one frame, 1 s ack timeout, settings adapted, no homing, no
    /// bounds, alarms not unlocked.
    pub fn new(port: Option<PathBuf>, protocol: Protocol) -> StageSpec {
        let step = 1.4647;
        StageSpec {
            port,
            protocol,
            baud: 115_200,
            feed: MmPerMin(step * std::f64::consts::SQRT_2 / 0.04 * 60.0),
            ack_timeout: Duration::from_secs(1),
            unlock_on_alarm: false,
            settings_policy: grbl::SettingsPolicy::Adapt,
            step: Millimetres(step),
            frame_period: Duration::from_millis(40),
            auto_feed: false,
            home: false,
            bounds: None,
        }
    }
}

/// Opens the stage `spec` describes: the port (checked, FTDI latency timer read) and
/// the protocol's handshake, or a dry run.
pub fn open(spec: &StageSpec) -> Result<Box<dyn Stage>, StageError> {
    let Some(path) = &spec.port else {
        return Ok(Box::new(dry_run::DryRun::new(spec.protocol, spec.feed)));
    };
    let port = port::open(path, spec.baud)?;
    port::warn_on_slow_latency_timer(path);
    let io = SerialLines::new(port, path.display().to_string());
    Ok(match spec.protocol {
        Protocol::Grbl => Box::new(grbl::GrblStage::connect(
            io,
            grbl::GrblOptions {
                feed: spec.feed,
                ack_timeout: spec.ack_timeout,
                unlock_on_alarm: spec.unlock_on_alarm,
                settings_policy: spec.settings_policy,
                step: spec.step,
                frame_period: spec.frame_period,
                auto_feed: spec.auto_feed,
                home: spec.home,
                bounds: spec.bounds,
            },
        )?),
        Protocol::Line => Box::new(line::LineStage::connect(io, spec.ack_timeout)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_axes_flip_y_so_north_is_machine_plus_y() {
        let m = AxisMap::default();
        let step = Millimetres(2.0);
        let north = m.action_move(Action::North, step);
        assert_eq!((north.x.0, north.y.0), (0.0, 2.0));
        let se = m.action_move(Action::SouthEast, step);
        assert_eq!((se.x.0, se.y.0), (2.0, -2.0));
        let p = MachinePosition {
            x: Millimetres(3.0),
            y: Millimetres(4.0),
        };
        assert_eq!(m.to_plane(p), (3.0, -4.0));
    }

    #[test]
    fn swapped_axes_round_trip() {
        let m: AxisMap = "-y,x".parse().unwrap();
        let mv = m.to_machine(1.0, 2.0);
        assert_eq!((mv.x.0, mv.y.0), (-2.0, 1.0));
        let back = m.to_plane(MachinePosition { x: mv.x, y: mv.y });
        assert_eq!(back, (1.0, 2.0));
        assert!("x,x".parse::<AxisMap>().is_err());
        assert!("x".parse::<AxisMap>().is_err());
    }
}
