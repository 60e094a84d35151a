//! A GRBL 1.1h controller simulator on a pseudo-terminal, as strict as the firmware: a
//! thread answers on the master side as GRBL's protocol, system, jog, planner and report
//! code do, and a host (pushq-motor) opens the slave path as it would `/dev/ttyUSB0`.
//! Tests read the simulated machine, change its settings and trigger faults here.
//!
//! Simulated, after GRBL 1.1h's source (protocol.c, system.c, jog.c, motion_control.c,
//! planner.c, report.c, settings.c, defaults.h) and its interface documents:
//! - the stock settings (`$110=500` mm/min, `$120=10` mm/s², `$10=1`, [`Settings`])
//!   unless told otherwise, `$$` printed as the firmware prints it, `$N=V` with its
//!   checks, `$I` (`[VER:1.1h.20190830:]`, `[OPT:V,15,128]` with the planner's blocks), `$G`, `$#`, `$`;
//! - greeting `Grbl 1.1h ['$' for help]` at start and after a soft reset (0x18);
//! - a 127-byte serial receive buffer: bytes arriving while it is full are dropped and
//!   counted in [`Counters::overflowed_bytes`];
//! - line reading like GRBL's: whitespace and control characters dropped, lower case
//!   upper-cased, more than 79 stored characters = `error:11`, an empty line = `ok`;
//! - `$J=` jog lines ([`jog::parse`]) only in Idle or Jog (else `error:8`), checked
//!   against `$130..$132` with soft limits `$20=1` (`error:15`), planned in a planner of
//!   15 blocks ([`motion`]): F silently capped by `$110..$112`, trapezoidal motion at
//!   `$120..$122` with junction-deviation corners, prepared in 10 ms step segments at
//!   most 5 ahead of the steps (a block leaves the planner, and `Bf:` frees it, when its
//!   last segment is prepared; a hold or jog cancel decelerates only after the prepared
//!   segments have run). A jog line meeting a full planner is held (no `ok`, no further
//!   reading) with the target it was parsed with; a jog cancel meanwhile flushes the
//!   planner and that line is then planned to its old target (the end of all cancelled
//!   jogs plus its own move), as `mc_line` does;
//! - G-code lines `G0`/`G1` with `G20/G21`, `G90/G91`, `G53`, `F`, `X/Y/Z`, `N`
//!   ([`jog::parse_gcode`], modal as GRBL's parser): their motion runs in `Run`; other
//!   G-code words answer `error:20`, any G-code `error:9` in Alarm or Jog;
//! - `$1`, the stepper idle delay: when a motion's steps end (`st_go_idle`, in the
//!   stepper interrupt) the main loop stalls `$1` ms (none at `$1=255`): no line is read
//!   or answered and a `?` meanwhile is answered afterwards, still in `Jog` with `FS:0`,
//!   before the state turns Idle;
//! - the serial line at byte time ([`SimOptions::baud`], 10 bits a byte both ways: a
//!   status report takes ~4 ms at 115200 baud);
//! - real-time bytes on arrival: `?` status `<Idle|MPos:x,y,z|FS:f,0>` (`WPos` and
//!   `Bf:blocks,bytes` per `$10`; `WCO` every 10th report, `Ov` on the next; `FS` is the
//!   prepared speed, as `st_get_realtime_rate`, so it reads 0 while the last prepared
//!   segments still move), `0x85` jog cancel (a deceleration along the path after the
//!   prepared segments, then the planner flushed, Idle; ignored outside Jog), `!` feed
//!   hold (in Jog a jog cancel; in Run a deceleration into `Hold:1`, then `Hold:0` until
//!   `~`; no line is read while holding), `0x18` soft reset (moving: `ALARM:3`, motion
//!   stopped at once);
//! - the Jog/Run race ([`SimOptions::run_race_every`], a test mode): some jogs run in
//!   `Run`, where 0x85 is ignored and `$J` is `error:8`;
//! - alarms: `ALARM:N`, then 524-552 ms ([`ALARM_DELAY_RANGE`]: the firmware's
//!   `delay_ms(500)` as slow as measured) in which nothing is processed. Hard limits
//!   (`$21=1`: the carriage leaves `[-$13x, 0]` of its physical travel, motion killed at
//!   once) and soft limits are critical: then `[MSG:Reset to continue]` and no answer to
//!   anything, `?` included, until a 0x18 (one sent during the delay is forgotten, as
//!   the firmware clears it); after the reset `[MSG:'$H'|'$X' to unlock]` and Alarm
//!   until `$X`. A switch still pressed at a reset or power-up (the carriage at an end
//!   of its travel, `$21=1`) adds `[MSG:Check Limits]` and locks without `ALARM:N`;
//!   leaving a pressed switch is `ALARM:1` again (the stock firmware alarms on any limit
//!   pin change);
//! - homing `$H` with `$22=1` (else `error:5`; and an Alarm at power-up): `Home` for the
//!   seek time, then the machine position is GRBL's (`-$27` on each axis); `$` commands
//!   other than `$$`/`$G`/`$X`/`$J` need Idle or Alarm (`error:8`);
//! - [`Behaviour::Grbl09`]: a GRBL 0.9 controller's greeting, status and `$I`.
//!
//! Not simulated: arcs, spindle and coolant words, overrides, work offsets (WPos =
//! MPos), probing, the safety door, GRBL's 100-byte transmit buffer (a long answer such
//! as `$$` does not stall the main loop here), segments longer than 10 ms at very low
//! speeds.

pub mod jog;
pub mod motion;
pub mod settings;

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use motion::Planner;
pub use settings::Settings;

/// GRBL's greeting, sent on reset.
pub const GREETING: &str = "Grbl 1.1h ['$' for help]";
/// Usable bytes of GRBL's serial receive buffer (RX_BUFFER_SIZE 128, one slot unused).
pub const RX_BUFFER_BYTES: usize = 127;
/// GRBL's LINE_BUFFER_SIZE: a line may store at most 79 characters.
pub const LINE_BUFFER_SIZE: usize = 80;
/// `report_alarm_message` asks for this delay after printing `ALARM:N`...
pub const ALARM_DELAY: Duration = Duration::from_millis(500);
/// ...and the firmware's `delay_ms` loop, slowed by its interrupts, takes this long: the
/// next line came 524-552 ms after `ALARM:1` on GRBL 1.1h (the simulator spreads its
/// alarms over that range).
pub const ALARM_DELAY_RANGE: (Duration, Duration) =
    (Duration::from_millis(524), Duration::from_millis(552));
/// GRBL 0.9's greeting, for [`Behaviour::Grbl09`].
pub const GREETING_09: &str = "Grbl 0.9j ['$' for help]";
/// Real-time bytes.
pub const STATUS_QUERY: u8 = b'?';
pub const JOG_CANCEL: u8 = 0x85;
pub const FEED_HOLD: u8 = b'!';
pub const CYCLE_START: u8 = b'~';
pub const SOFT_RESET: u8 = 0x18;

/// What the controller answers, for tests of a host's error paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Behaviour {
    /// GRBL 1.1h.
    Normal,
    /// Reads everything, never writes a byte (a dead or wrong device).
    Silent,
    /// Answers every line and status query with noise (wrong baud rate, wrong device).
    Garbage,
    /// Answers every jog line with `error:N` (other lines and status queries normally).
    ErrorEveryJog(u32),
    /// Like `Normal`, but each line's answer comes this much later (and the next line
    /// is not read before it), like a controller busy with something else.
    DelayOk(Duration),
    /// A GRBL 0.9 controller: its greeting, `<Idle,MPos:…,WPos:…>` status reports and
    /// `$I` (`[0.9j.20160726:]`); a host written for 1.1 must refuse it.
    Grbl09,
}

/// Options of a simulator.
#[derive(Clone, Debug)]
pub struct SimOptions {
    pub behaviour: Behaviour,
    /// Send the greeting when started (a GRBL board resets when its port opens).
    pub greeting_on_start: bool,
    /// Planner blocks GRBL can queue (15 usable on an Uno).
    pub planner_blocks: usize,
    /// The `$` settings at power-up.
    pub settings: Settings,
    /// Where the carriage physically is at power-up, in the coordinates a homing would
    /// give (travel `[-$13x, 0]`); the machine position reads 0 there until `$H`.
    pub start: [f64; 3],
    /// Test mode for GRBL's Jog/Run race: every Nth jog accepted runs in `Run` (the
    /// firmware does this now and then when a motion ends as the next jog is planned).
    pub run_race_every: Option<u64>,
    /// Serial speed: every byte in and out takes 10 bit times (8N1), as on the wire.
    pub baud: u32,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            behaviour: Behaviour::Normal,
            greeting_on_start: true,
            planner_blocks: 15,
            settings: Settings::stock(),
            start: [-100.0, -100.0, -100.0],
            run_race_every: None,
            baud: 115_200,
        }
    }
}

/// The machine state as a status report names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MachineState {
    Idle,
    Run,
    Jog,
    /// A feed hold: `Hold:1` while decelerating, `Hold:0` at rest.
    Hold,
    Alarm,
    Home,
}

/// The simulated machine at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot {
    pub state: MachineState,
    /// Machine position in mm (X, Y, Z).
    pub mpos: [f64; 3],
    /// Where the carriage is within its physical travel `[-$13x, 0]`.
    pub physical: [f64; 3],
    /// Blocks in the planner, the running one included.
    pub planned_jogs: usize,
    /// Current speed along the path in mm/min (0 when still).
    pub feed_mm_min: f64,
    /// In a critical alarm: only a soft reset is answered.
    pub critical: bool,
}

/// What the host did, for assertions.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Counters {
    /// Every line received, as GRBL stored it (upper case, no whitespace).
    pub lines: Vec<String>,
    pub status_queries: u64,
    /// 0x85 received while jogging (the jog was cancelled).
    pub jog_cancels: u64,
    /// 0x85 received while not jogging (ignored, as GRBL does).
    pub jog_cancels_ignored: u64,
    pub feed_holds: u64,
    pub jogs_accepted: u64,
    /// Jogs that ran in `Run` ([`SimOptions::run_race_every`]).
    pub run_races: u64,
    /// Jog lines that met a full planner and waited for room (a host that bounds its
    /// jogs in the controller never causes one).
    pub held_lines: u64,
    /// Most blocks ever in the planner.
    pub max_planned: usize,
    pub unlocks: u64,
    pub soft_resets: u64,
    pub homings: u64,
    /// Power-ups and resets that found a limit switch pressed (`[MSG:Check Limits]`).
    pub check_limits: u64,
    /// Every `ALARM:N` sent, in order.
    pub alarms: Vec<u32>,
    /// Every `error:N` sent, in order.
    pub errors: Vec<u32>,
    /// Bytes dropped because the 127-byte receive buffer was full: a host that counts
    /// characters correctly never causes one.
    pub overflowed_bytes: u64,
    /// Most bytes ever waiting in the receive buffer.
    pub max_rx_fill: usize,
    /// When the steps of the last motion ended (the segment buffer ran dry).
    pub motion_end: Option<Instant>,
    /// Stepper idle delays (`$1` ms after each motion) that stalled the main loop.
    pub idle_stalls: u64,
    /// When each `[MSG:Reset to continue]` was written.
    pub critical_messages_at: Vec<Instant>,
    /// Soft resets sent during an alarm's delay, which the firmware forgets.
    pub forgotten_resets: u64,
    /// When each jog was accepted (planned).
    pub jogs_at: Vec<Instant>,
}

/// Failures to set up the pseudo-terminal. (No `thiserror`: the crate depends on
/// `serialport` only, so an end-to-end test can compile it in by path.)
#[derive(Debug)]
pub enum SimError {
    Pty(serialport::Error),
    NoSlavePath,
    Thread(std::io::Error),
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Pty(e) => write!(f, "grbl-sim: cannot create a pseudo-terminal pair: {e}"),
            SimError::NoSlavePath => write!(f, "grbl-sim: the pseudo-terminal has no slave path"),
            SimError::Thread(e) => write!(f, "grbl-sim: cannot start the simulator thread: {e}"),
        }
    }
}

impl std::error::Error for SimError {}

impl From<serialport::Error> for SimError {
    fn from(e: serialport::Error) -> Self {
        SimError::Pty(e)
    }
}

/// A running simulator. Dropping it stops the thread and closes the pty.
pub struct GrblSim {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
    // Held open so the master never sees a hang-up between hosts, and so bytes written
    // before a host opens the slave (the greeting) wait in the tty for it.
    _slave: TTYPort,
}

struct Shared {
    machine: Mutex<Machine>,
    stop: AtomicBool,
}

impl GrblSim {
    /// Creates a pty pair and starts answering on its master side.
    pub fn start(options: SimOptions) -> Result<GrblSim, SimError> {
        let (mut master, slave) = TTYPort::pair()?;
        let path = PathBuf::from(slave.name().ok_or(SimError::NoSlavePath)?);
        master.set_timeout(Duration::from_millis(1))?;
        let greet = options.greeting_on_start;
        let byte_time = Duration::from_secs_f64(10.0 / f64::from(options.baud.max(1)));
        let mut machine = Machine::new(options, Instant::now());
        if greet {
            machine.greet();
        }
        let shared = Arc::new(Shared {
            machine: Mutex::new(machine),
            stop: AtomicBool::new(false),
        });
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("grbl-sim".into())
                .spawn(move || serve(master, &shared, byte_time))
                .map_err(SimError::Thread)?
        };
        Ok(GrblSim {
            shared,
            thread: Some(thread),
            path,
            _slave: slave,
        })
    }

    /// The slave device a host opens (e.g. `/dev/pts/7`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn snapshot(&self) -> Snapshot {
        let mut m = self.lock();
        m.advance(Instant::now());
        m.snapshot()
    }

    pub fn counters(&self) -> Counters {
        self.lock().counters.clone()
    }

    /// The current settings.
    pub fn settings(&self) -> Settings {
        self.lock().options.settings.clone()
    }

    /// Raises `ALARM:code` as the firmware would: motion stops at once and the machine
    /// stays locked until `$X`. Codes 1 and 2 (hard and soft limit) are critical: after
    /// the alarm's 500 ms, `[MSG:Reset to continue]` and nothing answered until 0x18.
    pub fn trigger_alarm(&self, code: u32) {
        let mut m = self.lock();
        let now = Instant::now();
        m.advance(now);
        m.enter_alarm(code, now);
    }

    pub fn set_behaviour(&self, behaviour: Behaviour) {
        self.lock().options.behaviour = behaviour;
    }

    /// Changes the Jog/Run race test mode on a running simulator.
    pub fn set_run_race_every(&self, every: Option<u64>) {
        self.lock().options.run_race_every = every;
    }

    /// Changes a setting on a running simulator (no checks, as [`Settings::with`]).
    pub fn set_setting(&self, number: u32, value: f64) {
        let mut m = self.lock();
        m.options.settings = std::mem::take(&mut m.options.settings).with(number, value);
    }

    /// Polls every 5 ms until `cond` holds for the machine or `limit` passes.
    pub fn wait_for(&self, limit: Duration, cond: impl Fn(&Snapshot) -> bool) -> Option<Snapshot> {
        let start = Instant::now();
        loop {
            let s = self.snapshot();
            if cond(&s) {
                return Some(s);
            }
            if start.elapsed() > limit {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn lock(&self) -> MutexGuard<'_, Machine> {
        // A panic in the sim thread must not hide the machine from the test.
        self.shared
            .machine
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

impl Drop for GrblSim {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The serial line at byte time: a byte written by the host reaches the firmware 10 bit
/// times after the previous one, and the firmware's answers leave one byte per bit
/// times × 10 (a status report takes ~4 ms at 115200 baud).
fn serve(mut master: TTYPort, shared: &Shared, byte_time: Duration) {
    let mut buf = [0u8; 512];
    let mut inbound: VecDeque<(Instant, u8)> = VecDeque::new();
    let mut last_in = Instant::now();
    let mut outbound: VecDeque<u8> = VecDeque::new();
    let mut line_free = Instant::now();
    while !shared.stop.load(Ordering::SeqCst) {
        let got = match master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                0
            }
        };
        let now = Instant::now();
        for &b in &buf[..got] {
            last_in = last_in.max(now) + byte_time;
            inbound.push_back((last_in, b));
        }
        let out = {
            let mut m = shared
                .machine
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            while let Some(&(at, b)) = inbound.front() {
                if at > now {
                    break;
                }
                inbound.pop_front();
                m.advance(at);
                m.receive_byte(b, at);
                m.process_lines(at);
            }
            m.advance(now);
            m.process_lines(now);
            std::mem::take(&mut m.out)
        };
        if outbound.is_empty() {
            line_free = line_free.max(now);
        }
        outbound.extend(out);
        let mut due = 0;
        while due < outbound.len() && line_free + byte_time <= now {
            line_free += byte_time;
            due += 1;
        }
        if due > 0 {
            let bytes: Vec<u8> = outbound.drain(..due).collect();
            // A host that stopped reading fills the tty; the answer is then lost, as a
            // real controller's would be.
            let _ = master.write_all(&bytes);
        }
    }
}

#[derive(Debug)]
enum Pending {
    /// A jog or G-code line waiting for a free planner block, with the target it was
    /// parsed with; answered `ok` once planned.
    Planner {
        target: [f64; 3],
        feed_mm_min: f64,
        jog: bool,
    },
    /// An answer to send at a later time.
    Delayed { text: String, at: Instant },
    /// `$H` running; `ok` at the end.
    Homing { until: Instant },
}

/// The 500 ms after an alarm message, in which the firmware processes nothing.
#[derive(Debug)]
struct AlarmDelay {
    until: Instant,
    critical: bool,
    /// Real-time requests that arrived meanwhile (GRBL's flags are set by the
    /// receive interrupt and acted on afterwards).
    status_requested: bool,
    reset_requested: bool,
}

struct Machine {
    options: SimOptions,
    state: MachineState,
    planner: Planner,
    /// Machine position minus physical position.
    offset: [f64; 3],
    /// The G-code parser's position: where the last planned jog ends.
    planned_end: [f64; 3],
    /// A jog cancel decelerating; the planner is flushed when at rest.
    jog_cancel: bool,
    /// Simulated time reached by [`Machine::advance`].
    clock: Instant,
    rx: VecDeque<u8>,
    line: Vec<u8>,
    line_overflow: bool,
    pending: Option<Pending>,
    out: Vec<u8>,
    counters: Counters,
    reports: u64,
    alarm_delay: Option<AlarmDelay>,
    /// After a critical alarm: nothing but 0x18 until a reset.
    critical: bool,
    /// `$1`'s stepper idle delay: `st_go_idle` waits in the stepper interrupt when a
    /// motion ends, so the main loop (lines, status reports, the end of the cycle) stalls.
    stall_until: Option<Instant>,
    /// Real-time bytes received during a stall, acted on after it (GRBL's flags).
    deferred: Vec<u8>,
    gcode: jog::Modal,
}

impl Machine {
    fn new(options: SimOptions, now: Instant) -> Machine {
        let planner = Planner::new(options.planner_blocks);
        let offset = options.start.map(|p| -p);
        // HOMING_INIT_LOCK: with homing enabled GRBL powers up locked.
        let state = if options.settings.homing() {
            MachineState::Alarm
        } else {
            MachineState::Idle
        };
        let mut m = Machine {
            options,
            state,
            planner,
            offset,
            planned_end: [0.0; 3],
            jog_cancel: false,
            clock: now,
            rx: VecDeque::with_capacity(RX_BUFFER_BYTES),
            line: Vec::with_capacity(LINE_BUFFER_SIZE),
            line_overflow: false,
            pending: None,
            out: Vec::new(),
            counters: Counters::default(),
            reports: 0,
            alarm_delay: None,
            critical: false,
            stall_until: None,
            deferred: Vec::new(),
            gcode: jog::Modal::default(),
        };
        // CHECK_LIMITS_AT_INIT: a switch pressed at power-up locks too; the greeting
        // says so (without greeting, nothing is said).
        if m.options.settings.hard_limits() && m.limit_pressed() {
            m.state = MachineState::Alarm;
        }
        m
    }

    /// Whether a limit switch is pressed: the carriage at (or past) an end of its
    /// physical travel `[-$13x, 0]`, where the switches are.
    fn limit_pressed(&self) -> bool {
        const AT: f64 = 1e-9;
        self.physical().iter().enumerate().any(|(i, &p)| {
            let travel = self.options.settings.max_travel(i);
            p >= -AT || p <= -travel + AT
        })
    }

    fn physical(&self) -> [f64; 3] {
        let p = self.planner.pos;
        [0, 1, 2].map(|i| p[i] - self.offset[i])
    }

    fn snapshot(&self) -> Snapshot {
        Snapshot {
            state: self.state,
            mpos: self.planner.pos,
            physical: self.physical(),
            planned_jogs: self.planner.len(),
            feed_mm_min: self.planner.feed_mm_min(),
            critical: self.critical,
        }
    }

    fn emit(&mut self, text: &str) {
        if self.options.behaviour == Behaviour::Silent {
            return;
        }
        self.out.extend_from_slice(text.as_bytes());
        self.out.extend_from_slice(b"\r\n");
    }

    fn greet(&mut self) {
        // GRBL prints an empty line first.
        self.emit("");
        if self.options.behaviour == Behaviour::Grbl09 {
            self.emit(GREETING_09);
            return;
        }
        self.emit(GREETING);
        // protocol_main_loop (CHECK_LIMITS_AT_INIT): a switch still pressed after a
        // reset, with hard limits on, locks the machine with this message, no ALARM:N.
        if self.options.settings.hard_limits() && self.limit_pressed() {
            self.state = MachineState::Alarm;
            self.counters.check_limits += 1;
            self.emit("[MSG:Check Limits]");
        }
        if self.state == MachineState::Alarm {
            self.emit("[MSG:'$H'|'$X' to unlock]");
        }
    }

    fn garbage(&mut self) {
        self.out
            .extend_from_slice(b"\xf3\x9c~#@!\x01garbage 3f\xe0\r\n");
    }

    /// Runs the motion in 1 ms steps up to `now`.
    fn advance(&mut self, now: Instant) {
        let dt = Duration::from_secs_f64(motion::DT);
        while self.clock + dt <= now {
            if self.stall_until.is_some_and(|t| self.clock >= t) {
                self.end_stall();
            }
            if self.planner.is_idle() && !self.jog_cancel && self.stall_until.is_none() {
                self.clock = now;
                break;
            }
            self.clock += dt;
            let pressed = self.limit_pressed();
            let was_moving = self.planner.is_moving();
            self.planner.step();
            self.check_hard_limits(pressed);
            if was_moving && !self.planner.is_moving() && self.state != MachineState::Alarm {
                self.stepper_idle();
            }
            if self.stall_until.is_none() {
                self.settle();
            }
        }
        if self.stall_until.is_some_and(|t| now >= t) {
            self.end_stall();
        }
        if self.stall_until.is_none() {
            self.settle();
        }
    }

    /// The segment buffer ran dry (`st_go_idle`): the steps ended now, and unless
    /// `$1=255` the stepper interrupt waits `$1` ms, stalling everything else.
    fn stepper_idle(&mut self) {
        self.counters.motion_end = Some(self.clock);
        let lock = self.options.settings.get(1);
        if lock < 255.0 && lock > 0.0 {
            self.counters.idle_stalls += 1;
            self.stall_until = Some(self.clock + Duration::from_secs_f64(lock / 1000.0));
        }
    }

    /// The main loop runs again: the real-time requests of the stall are acted on in
    /// GRBL's order (a status report before the cycle stop makes the state Idle).
    fn end_stall(&mut self) {
        let at = self.stall_until.take().unwrap_or(self.clock);
        for b in std::mem::take(&mut self.deferred) {
            self.realtime(b, at);
        }
        self.settle();
    }

    /// State changes that follow from the motion.
    fn settle(&mut self) {
        if self.jog_cancel && self.planner.hold_complete() {
            // protocol.c: a jog cancel's hold complete flushes the planner and syncs
            // the parser's position to where the machine stopped.
            self.jog_cancel = false;
            self.planner.clear();
            self.planned_end = self.planner.pos;
            self.state = MachineState::Idle;
        }
        if matches!(self.state, MachineState::Jog | MachineState::Run) && self.planner.is_idle() {
            self.state = MachineState::Idle;
        }
    }

    /// `$21=1`: a limit switch at either end of the physical travel kills the motion; so
    /// does leaving a switch that was `pressed` before this step (limits.c: the stock
    /// firmware alarms on any pin change, a release included).
    fn check_hard_limits(&mut self, pressed: bool) {
        if !self.options.settings.hard_limits() || self.state == MachineState::Alarm {
            return;
        }
        if pressed && !self.limit_pressed() {
            let at = self.clock;
            self.enter_alarm(1, at);
            return;
        }
        let phys = self.physical();
        let mut hit = false;
        for (i, &p) in phys.iter().enumerate() {
            let travel = self.options.settings.max_travel(i);
            let clamped = p.clamp(-travel, 0.0);
            if clamped != p {
                hit = true;
                self.planner.pos[i] = clamped + self.offset[i];
            }
        }
        if hit {
            let at = self.clock;
            self.enter_alarm(1, at);
        }
    }

    fn halt(&mut self) {
        self.planner.clear();
        self.jog_cancel = false;
        self.planned_end = self.planner.pos;
    }

    fn enter_alarm(&mut self, code: u32, now: Instant) {
        self.halt();
        // An alarm aborts a jog line waiting for the planner and a homing: neither is
        // answered.
        if matches!(
            self.pending,
            Some(Pending::Planner { .. } | Pending::Homing { .. })
        ) {
            self.pending = None;
        }
        self.state = MachineState::Alarm;
        self.stall_until = None;
        self.deferred.clear();
        self.counters.alarms.push(code);
        self.emit(&format!("ALARM:{code}"));
        // Spread over the range the firmware showed, the same for every run.
        let (lo, hi) = ALARM_DELAY_RANGE;
        let spread = (hi - lo).as_millis() as u64 + 1;
        let extra = (self.counters.alarms.len() as u64 * 13) % spread;
        self.alarm_delay = Some(AlarmDelay {
            until: now + lo + Duration::from_millis(extra),
            critical: matches!(code, 1 | 2),
            status_requested: false,
            reset_requested: false,
        });
    }

    /// Ends the 500 ms after an alarm message once they have passed.
    fn end_alarm_delay(&mut self, now: Instant) {
        let Some(d) = &self.alarm_delay else {
            return;
        };
        if now < d.until {
            return;
        }
        let d = self.alarm_delay.take().expect("checked above");
        if d.critical {
            // The firmware clears any reset received so far and spins until a new one.
            self.emit("[MSG:Reset to continue]");
            self.counters.critical_messages_at.push(now);
            self.critical = true;
            return;
        }
        if d.status_requested {
            self.status_report();
        }
        if d.reset_requested {
            self.soft_reset(now);
        }
    }

    fn soft_reset(&mut self, now: Instant) {
        let moving = match self.state {
            MachineState::Jog | MachineState::Run | MachineState::Home => true,
            MachineState::Hold => !self.planner.hold_complete(),
            MachineState::Idle | MachineState::Alarm => false,
        } || self.jog_cancel;
        if moving {
            // mc_reset: steps are killed at once and the position may be lost.
            let code = if self.state == MachineState::Home {
                6
            } else {
                3
            };
            self.enter_alarm(code, now);
            if let Some(d) = &mut self.alarm_delay {
                d.reset_requested = true;
            }
            return;
        }
        self.halt();
        self.pending = None;
        self.rx.clear();
        self.line.clear();
        self.line_overflow = false;
        self.critical = false;
        self.alarm_delay = None;
        self.stall_until = None;
        self.deferred.clear();
        self.gcode = jog::Modal::default();
        if self.state != MachineState::Alarm {
            self.state = MachineState::Idle;
        }
        self.greet();
    }

    fn buffer(&mut self, b: u8) {
        if self.rx.len() >= RX_BUFFER_BYTES {
            self.counters.overflowed_bytes += 1;
        } else {
            self.rx.push_back(b);
            self.counters.max_rx_fill = self.counters.max_rx_fill.max(self.rx.len());
        }
    }

    fn receive_byte(&mut self, b: u8, now: Instant) {
        self.end_alarm_delay(now);
        if b == SOFT_RESET {
            self.counters.soft_resets += 1;
        }
        if self.critical {
            match b {
                SOFT_RESET => self.soft_reset(now),
                STATUS_QUERY => self.counters.status_queries += 1,
                0x80..=0xff => {}
                _ => self.buffer(b),
            }
            return;
        }
        if let Some(d) = &mut self.alarm_delay {
            match b {
                SOFT_RESET if d.critical => self.counters.forgotten_resets += 1,
                SOFT_RESET => d.reset_requested = true,
                STATUS_QUERY => {
                    self.counters.status_queries += 1;
                    d.status_requested = true;
                }
                0x80..=0xff | FEED_HOLD | CYCLE_START => {}
                _ => self.buffer(b),
            }
            return;
        }
        if self.stall_until.is_some() {
            match b {
                STATUS_QUERY | JOG_CANCEL | FEED_HOLD | CYCLE_START | SOFT_RESET => {
                    self.deferred.push(b);
                }
                0x80..=0xff => {}
                _ => self.buffer(b),
            }
            return;
        }
        self.realtime(b, now);
    }

    /// A byte outside an alarm delay or stall: real-time commands act at once.
    fn realtime(&mut self, b: u8, now: Instant) {
        match b {
            STATUS_QUERY => {
                self.counters.status_queries += 1;
                self.status_report();
            }
            JOG_CANCEL => {
                if self.state == MachineState::Jog {
                    self.counters.jog_cancels += 1;
                    self.jog_cancel = true;
                    self.planner.hold();
                    self.settle();
                } else {
                    self.counters.jog_cancels_ignored += 1;
                }
            }
            FEED_HOLD => {
                self.counters.feed_holds += 1;
                match self.state {
                    // Any hold during a jog cancels it.
                    MachineState::Jog => {
                        self.jog_cancel = true;
                        self.planner.hold();
                        self.settle();
                    }
                    MachineState::Run | MachineState::Idle => {
                        self.state = MachineState::Hold;
                        self.planner.hold();
                    }
                    _ => {}
                }
            }
            CYCLE_START => {
                if self.state == MachineState::Hold && self.planner.hold_complete() {
                    self.planner.resume();
                    self.state = if self.planner.is_idle() {
                        MachineState::Idle
                    } else {
                        MachineState::Run
                    };
                }
            }
            SOFT_RESET => self.soft_reset(now),
            // Other extended-ASCII real-time commands (overrides): GRBL never buffers them.
            0x80..=0xff => {}
            _ => self.buffer(b),
        }
    }

    fn status_report(&mut self) {
        match self.options.behaviour {
            Behaviour::Silent => return,
            Behaviour::Garbage => return self.garbage(),
            _ => {}
        }
        if self.options.behaviour == Behaviour::Grbl09 {
            let p = self.planner.pos;
            let state = if self.state == MachineState::Idle {
                "Idle"
            } else {
                "Run"
            };
            let r = format!(
                "<{state},MPos:{:.3},{:.3},{:.3},WPos:{:.3},{:.3},{:.3}>",
                p[0], p[1], p[2], p[0], p[1], p[2]
            );
            return self.emit(&r);
        }
        let name = match self.state {
            MachineState::Idle => "Idle",
            MachineState::Run => "Run",
            MachineState::Jog => "Jog",
            MachineState::Hold if self.planner.hold_complete() => "Hold:0",
            MachineState::Hold => "Hold:1",
            MachineState::Alarm => "Alarm",
            MachineState::Home => "Home",
        };
        let settings = &self.options.settings;
        let p = self.planner.pos;
        let mut r = format!(
            "<{name}|{}:{:.3},{:.3},{:.3}",
            if settings.reports_mpos() {
                "MPos"
            } else {
                "WPos"
            },
            p[0],
            p[1],
            p[2]
        );
        if settings.reports_buffer() {
            r.push_str(&format!(
                "|Bf:{},{}",
                self.planner.available(),
                RX_BUFFER_BYTES + 1 - self.rx.len()
            ));
        }
        // st_get_realtime_rate: the prepared speed in a cycle, hold, jog or homing.
        let rate = match self.state {
            MachineState::Idle | MachineState::Alarm => 0.0,
            _ => self.planner.prepared_feed_mm_min(),
        };
        r.push_str(&format!("|FS:{rate:.0},0"));
        if self.reports.is_multiple_of(10) {
            r.push_str("|WCO:0.000,0.000,0.000");
        } else if self.reports % 10 == 1 {
            r.push_str("|Ov:100,100,100");
        }
        r.push('>');
        self.reports += 1;
        self.emit(&r);
    }

    /// Reads buffered bytes into lines and executes them, as GRBL's main loop does.
    fn process_lines(&mut self, now: Instant) {
        self.end_alarm_delay(now);
        loop {
            if self.critical || self.alarm_delay.is_some() || self.stall_until.is_some() {
                return;
            }
            match self.pending.take() {
                Some(Pending::Planner {
                    target,
                    feed_mm_min,
                    jog,
                }) => {
                    if self.planner.is_full() || self.jog_cancel {
                        self.pending = Some(Pending::Planner {
                            target,
                            feed_mm_min,
                            jog,
                        });
                        return;
                    }
                    self.plan(target, feed_mm_min, jog);
                    self.respond("ok".into(), now);
                }
                Some(Pending::Delayed { text, at }) => {
                    if now < at {
                        self.pending = Some(Pending::Delayed { text, at });
                        return;
                    }
                    self.emit(&text);
                }
                Some(Pending::Homing { until }) => {
                    if now < until {
                        self.pending = Some(Pending::Homing { until });
                        return;
                    }
                    self.finish_homing();
                    self.respond("ok".into(), now);
                }
                None => {}
            }
            if self.pending.is_some() {
                return;
            }
            // While a hold or a jog cancel runs the firmware is suspended: no line is read.
            if self.jog_cancel || self.state == MachineState::Hold {
                return;
            }
            let Some(b) = self.rx.pop_front() else {
                return;
            };
            match b {
                b'\n' | b'\r' => {
                    let line = String::from_utf8_lossy(&self.line).into_owned();
                    let overflow = self.line_overflow;
                    self.line.clear();
                    self.line_overflow = false;
                    self.execute(&line, overflow, now);
                }
                // GRBL throws away whitespace and control characters.
                0..=b' ' => {}
                _ => {
                    if self.line.len() >= LINE_BUFFER_SIZE - 1 {
                        self.line_overflow = true;
                    } else {
                        self.line.push(b.to_ascii_uppercase());
                    }
                }
            }
        }
    }

    fn respond(&mut self, text: String, now: Instant) {
        if let Some(n) = text.strip_prefix("error:").and_then(|n| n.parse().ok()) {
            self.counters.errors.push(n);
        }
        match self.options.behaviour {
            Behaviour::DelayOk(d) => {
                self.pending = Some(Pending::Delayed { text, at: now + d });
            }
            _ => self.emit(&text),
        }
    }

    fn execute(&mut self, line: &str, overflow: bool, now: Instant) {
        self.counters.lines.push(line.to_string());
        match self.options.behaviour {
            Behaviour::Silent => return,
            Behaviour::Garbage => return self.garbage(),
            Behaviour::ErrorEveryJog(n) if line.starts_with("$J=") => {
                return self.respond(format!("error:{n}"), now);
            }
            _ => {}
        }
        let result = if overflow {
            Err(11)
        } else if line.is_empty() {
            Ok(())
        } else if let Some(words) = line.strip_prefix("$J=") {
            match self.jog_line(words) {
                Ok(None) => return,
                Ok(Some(())) => Ok(()),
                Err(n) => Err(n),
            }
        } else if let Some(cmd) = line.strip_prefix('$') {
            match self.system_command(cmd, now) {
                Ok(None) => return,
                Ok(Some(())) => Ok(()),
                Err(n) => Err(n),
            }
        } else if matches!(self.state, MachineState::Alarm | MachineState::Jog) {
            Err(9)
        } else {
            match self.gcode_line(line) {
                Ok(None) => return,
                Ok(Some(())) => Ok(()),
                Err(n) => Err(n),
            }
        };
        let text = match result {
            Ok(()) => "ok".to_string(),
            Err(n) => format!("error:{n}"),
        };
        self.respond(text, now);
    }

    /// A `$J=` line: `Ok(None)` = held for planner room, answered later.
    fn jog_line(&mut self, words: &str) -> Result<Option<()>, u32> {
        if !matches!(self.state, MachineState::Idle | MachineState::Jog) {
            return Err(8);
        }
        let j = jog::parse(words)?;
        // The target is fixed now, from the parser's position: the root of the
        // cancel-while-waiting behaviour.
        let target = j.target(self.planned_end);
        if self.options.settings.soft_limits() {
            for (i, &t) in target.iter().enumerate() {
                if t > 0.0 || t < -self.options.settings.max_travel(i) {
                    return Err(15);
                }
            }
        }
        self.plan_or_hold(target, j.feed_mm_min, true)
    }

    /// A G-code line (G0/G1 and modal words): its motion runs in `Run`.
    fn gcode_line(&mut self, line: &str) -> Result<Option<()>, u32> {
        let from = self.planned_end;
        match jog::parse_gcode(line, &mut self.gcode, from)? {
            None => Ok(Some(())),
            Some(m) => self.plan_or_hold(m.target, m.feed_mm_min, false),
        }
    }

    /// Plans now, or holds the line (no `ok`, nothing more read) until a block is free.
    fn plan_or_hold(
        &mut self,
        target: [f64; 3],
        feed_mm_min: f64,
        jog: bool,
    ) -> Result<Option<()>, u32> {
        if self.planner.is_full() {
            self.counters.held_lines += 1;
            self.pending = Some(Pending::Planner {
                target,
                feed_mm_min,
                jog,
            });
            return Ok(None);
        }
        self.plan(target, feed_mm_min, jog);
        Ok(Some(()))
    }

    fn plan(&mut self, target: [f64; 3], feed_mm_min: f64, jog: bool) {
        let from = self.planned_end;
        self.planner
            .push(from, target, feed_mm_min, &self.options.settings);
        self.planned_end = target;
        if jog {
            self.counters.jogs_accepted += 1;
            self.counters.jogs_at.push(self.clock);
        }
        self.counters.max_planned = self.counters.max_planned.max(self.planner.len());
        if self.planner.is_empty() {
            return;
        }
        if !jog {
            // protocol_auto_cycle_start: a planned G-code motion runs in a cycle.
            if self.state == MachineState::Idle {
                self.state = MachineState::Run;
            }
            return;
        }
        let race = self
            .options
            .run_race_every
            .is_some_and(|n| n > 0 && self.counters.jogs_accepted.is_multiple_of(n));
        if race {
            self.counters.run_races += 1;
            self.state = MachineState::Run;
        } else if self.state == MachineState::Idle {
            self.state = MachineState::Jog;
        }
    }

    fn start_homing(&mut self, now: Instant) {
        let s = &self.options.settings;
        let seek = (s.get(25) / 60.0).max(1e-3);
        let far = self.physical().iter().fold(0.0_f64, |m, p| m.max(p.abs()));
        // Seek to the switches, locate at the feed rate, pull off, debounce.
        let secs = far / seek + 2.0 * s.get(27) / (s.get(24) / 60.0).max(1e-3) + s.get(26) / 1000.0;
        self.halt();
        self.state = MachineState::Home;
        self.counters.homings += 1;
        self.pending = Some(Pending::Homing {
            until: now + Duration::from_secs_f64(secs),
        });
    }

    /// limits_go_home: each axis at its switch, pulled off by `$27`.
    fn finish_homing(&mut self) {
        let s = &self.options.settings;
        let mask = s.get(23) as u32;
        let pulloff = s.get(27);
        let home = [0, 1, 2].map(|i| {
            if mask & (1 << i) != 0 {
                -s.max_travel(i) + pulloff
            } else {
                -pulloff
            }
        });
        self.planner.pos = home;
        self.offset = [0.0; 3];
        self.planned_end = home;
        self.state = MachineState::Idle;
    }

    /// A `$` line other than `$J=`: `Ok(None)` = answered later (homing).
    fn system_command(&mut self, cmd: &str, now: Instant) -> Result<Option<()>, u32> {
        let idle_or_alarm = matches!(self.state, MachineState::Idle | MachineState::Alarm);
        match cmd {
            "" => {
                self.emit(
                    "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]",
                );
            }
            "$" => {
                // Blocked during a cycle or hold: it takes too long to print.
                if matches!(self.state, MachineState::Run | MachineState::Hold) {
                    return Err(8);
                }
                for l in self.options.settings.lines() {
                    self.emit(&l);
                }
            }
            "G" => self.emit("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]"),
            "X" => {
                if self.state == MachineState::Alarm {
                    self.emit("[MSG:Caution: Unlocked]");
                    self.state = MachineState::Idle;
                    self.counters.unlocks += 1;
                }
            }
            _ if !idle_or_alarm => return Err(8),
            "H" => {
                if !self.options.settings.homing() {
                    return Err(5);
                }
                self.start_homing(now);
                return Ok(None);
            }
            "I" if self.options.behaviour == Behaviour::Grbl09 => {
                self.emit("[0.9j.20160726:]");
            }
            "I" => {
                self.emit("[VER:1.1h.20190830:]");
                // report.c prints BLOCK_BUFFER_SIZE-1 (the usable planner blocks).
                let opt = format!("[OPT:V,{},128]", self.options.planner_blocks);
                self.emit(&opt);
            }
            "#" => {
                for p in [
                    "G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92",
                ] {
                    self.emit(&format!("[{p}:0.000,0.000,0.000]"));
                }
                self.emit("[TLO:0.000]");
                self.emit("[PRB:0.000,0.000,0.000:0]");
            }
            _ => {
                // `$N=V`; anything else fails where the firmware's parse does.
                let (n, v) = cmd.split_once('=').unwrap_or((cmd, ""));
                let n: u32 = n.parse().map_err(|_| 2u32)?;
                if !cmd.contains('=') {
                    return Err(3);
                }
                let v: f64 = v.parse().map_err(|_| 2u32)?;
                self.options.settings.store(n, v)?;
            }
        }
        Ok(Some(()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A machine driven by hand, on a clock of its own.
    struct Bench {
        m: Machine,
        t0: Instant,
        t: Duration,
    }

    impl Bench {
        fn new(options: SimOptions) -> Bench {
            let t0 = Instant::now();
            Bench {
                m: Machine::new(options, t0),
                t0,
                t: Duration::ZERO,
            }
        }

        fn stock() -> Bench {
            Bench::new(SimOptions::default())
        }

        fn with(settings: Settings) -> Bench {
            Bench::new(SimOptions {
                settings,
                ..SimOptions::default()
            })
        }

        fn now(&self) -> Instant {
            self.t0 + self.t
        }

        /// Sends `bytes` now and returns what the machine answered.
        fn send(&mut self, bytes: &[u8]) -> String {
            let now = self.now();
            self.m.advance(now);
            for &b in bytes {
                self.m.receive_byte(b, now);
            }
            self.m.process_lines(now);
            String::from_utf8_lossy(&std::mem::take(&mut self.m.out)).into_owned()
        }

        /// Lets `ms` pass and returns what the machine said meanwhile.
        fn wait(&mut self, ms: u64) -> String {
            self.t += Duration::from_millis(ms);
            self.send(b"")
        }
    }

    #[test]
    fn lines_are_answered_like_grbl() {
        let mut b = Bench::stock();
        assert_eq!(b.send(b"$J=G91 x1 F600\n"), "ok\r\n");
        assert_eq!(b.m.state, MachineState::Jog);
        assert_eq!(
            b.send(b"$J=G91X1\n\n$Q\nG0X1\n"),
            "error:22\r\nok\r\nerror:8\r\nerror:9\r\n"
        );
        let long = format!("$J=G91X{}F100\n", "1".repeat(80));
        assert_eq!(b.send(long.as_bytes()), "error:11\r\n");
        assert_eq!(b.m.counters.errors, [22, 8, 9, 11]);
        b.wait(1000);
        assert_eq!(b.send(b"$Q\n"), "error:2\r\n");
    }

    #[test]
    fn stock_settings_and_build_info_print_as_the_firmware_does() {
        let mut b = Bench::stock();
        let all = b.send(b"$$\n");
        let lines: Vec<&str> = all.lines().collect();
        assert_eq!(lines.len(), 35, "{all}");
        assert_eq!(lines[0], "$0=10");
        assert_eq!(lines[7], "$10=1");
        assert_eq!(lines[8], "$11=0.010");
        for l in [
            "$110=500.000",
            "$111=500.000",
            "$120=10.000",
            "$130=200.000",
        ] {
            assert!(lines.contains(&l), "{l} in {all}");
        }
        assert_eq!(lines[34], "ok");
        assert_eq!(
            b.send(b"$I\n"),
            "[VER:1.1h.20190830:]\r\n[OPT:V,15,128]\r\nok\r\n"
        );
        assert_eq!(b.send(b"$110=3000\n"), "ok\r\n");
        assert_eq!(b.m.options.settings.max_rate(0), 3000.0);
        assert_eq!(
            b.send(b"$110=-1\n$999=1\n$20=1\n"),
            "error:4\r\nerror:3\r\nerror:10\r\n"
        );
    }

    #[test]
    fn f_is_capped_by_the_max_rate_and_motion_accelerates() {
        let mut b = Bench::stock();
        b.send(b"$J=G91X20F3000\n");
        b.wait(100);
        // 0.1 s at 10 mm/s²: 1 mm/s = 60 mm/min (the running 10 ms segment's average),
        // 0.05 mm.
        let s = b.m.snapshot();
        assert!((s.feed_mm_min - 60.0).abs() < 4.0, "{s:?}");
        assert!((s.mpos[0] - 0.05).abs() < 0.002, "{s:?}");
        b.wait(2000);
        assert!((b.m.snapshot().feed_mm_min - 500.0).abs() < 1e-6);
    }

    #[test]
    fn the_status_report_follows_the_report_mask() {
        let mut b = Bench::with(Settings::stock().with(10, 2.0));
        b.send(b"?");
        b.send(b"$J=G91X1F100\n");
        let r = b.send(b"?");
        assert!(
            r.starts_with("<Jog|WPos:0.000,0.000,0.000|Bf:14,128|FS:"),
            "{r}"
        );
    }

    #[test]
    fn an_alarm_locks_and_holds_everything_for_500_ms() {
        let mut b = Bench::stock();
        b.m.enter_alarm(3, b.now());
        assert_eq!(b.send(b"?$X\n"), "ALARM:3\r\n");
        assert_eq!(b.wait(400), "");
        let after = b.wait(150);
        assert!(
            after.starts_with("<Alarm|"),
            "the status asked for meanwhile: {after}"
        );
        assert!(
            after.ends_with("[MSG:Caution: Unlocked]\r\nok\r\n"),
            "{after}"
        );
        assert_eq!(b.send(b"$J=G91X1F100\n"), "ok\r\n");
    }

    #[test]
    fn a_critical_alarm_answers_nothing_but_a_reset() {
        let mut b = Bench::stock();
        b.m.enter_alarm(1, b.now());
        // A reset during the alarm's 500 ms is forgotten, as the firmware clears it.
        assert_eq!(b.send(&[SOFT_RESET]), "ALARM:1\r\n");
        assert_eq!(b.wait(600), "[MSG:Reset to continue]\r\n");
        assert_eq!(b.send(b"?$X\n"), "", "not even a status report");
        b.wait(2000);
        assert_eq!(b.send(b"?"), "");
        assert_eq!(
            b.send(&[SOFT_RESET]),
            "\r\nGrbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n"
        );
        assert!(b.send(b"?").starts_with("<Alarm|"));
        assert_eq!(b.send(b"$J=G91X1F100\n"), "error:8\r\n");
        assert_eq!(b.send(b"$X\n"), "[MSG:Caution: Unlocked]\r\nok\r\n");
        assert_eq!(b.m.state, MachineState::Idle);
    }

    #[test]
    fn a_jog_cancel_decelerates_then_flushes() {
        let mut b = Bench::stock();
        b.send(&[JOG_CANCEL]);
        assert_eq!(b.m.counters.jog_cancels_ignored, 1);
        b.send(b"$J=G91X10F500\n$J=G91X10F500\n");
        b.wait(1500);
        assert_eq!(b.m.snapshot().planned_jogs, 2);
        let at = b.m.planner.pos[0];
        b.send(&[JOG_CANCEL]);
        assert_eq!(b.m.state, MachineState::Jog, "decelerating");
        b.wait(1000);
        let s = b.m.snapshot();
        assert_eq!((s.state, s.planned_jogs), (MachineState::Idle, 0));
        // The prepared segments (40-50 ms at 8.33 mm/s) first, then from 8.33 mm/s at
        // 10 mm/s²: 3.47 mm.
        let d = s.mpos[0] - at;
        assert!(
            d > 3.47 + 0.33 - 0.02 && d < 3.47 + 0.42 + 0.02,
            "{s:?} from {at}"
        );
        b.wait(500);
        assert_eq!(b.m.snapshot().mpos, s.mpos);
    }

    #[test]
    fn a_cancel_while_a_line_waits_plans_that_line_to_its_old_target() {
        let mut b = Bench::new(SimOptions {
            planner_blocks: 2,
            settings: Settings::stock().with(120, 1000.0),
            ..SimOptions::default()
        });
        assert_eq!(
            b.send(b"$J=G91X1F60\n$J=G91X1F60\n$J=G91X1F60\n"),
            "ok\r\nok\r\n"
        );
        b.wait(100);
        b.send(&[JOG_CANCEL]);
        // The waiting line was parsed to X3 and is planned there after the flush, once
        // the prepared segments (50 ms) and the `$1` idle delay (25 ms) have passed.
        assert_eq!(b.wait(50), "");
        assert_eq!(b.wait(50), "ok\r\n");
        assert_eq!(b.m.state, MachineState::Jog);
        b.wait(4000);
        let s = b.m.snapshot();
        assert_eq!(s.state, MachineState::Idle);
        assert!((s.mpos[0] - 3.0).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn in_run_a_jog_cancel_is_ignored_and_a_hold_then_reset_stops() {
        let mut b = Bench::new(SimOptions {
            run_race_every: Some(1),
            ..SimOptions::default()
        });
        assert_eq!(b.send(b"$J=G91Y10F500\n"), "ok\r\n");
        assert_eq!(b.m.state, MachineState::Run);
        assert_eq!(b.send(b"$J=G91Y1F500\n$I\n"), "error:8\r\nerror:8\r\n");
        b.wait(200);
        b.send(&[JOG_CANCEL]);
        assert_eq!(b.m.counters.jog_cancels_ignored, 1);
        b.wait(200);
        assert!(b.m.planner.is_moving());
        b.send(b"!");
        assert!(b.send(b"?").starts_with("<Hold:1|"));
        b.wait(1000);
        assert!(b.send(b"?").starts_with("<Hold:0|"));
        // A line waits while holding; the reset flushes it.
        assert_eq!(b.send(b"$$\n"), "");
        let at = b.m.snapshot().mpos;
        assert_eq!(b.send(&[SOFT_RESET]), "\r\nGrbl 1.1h ['$' for help]\r\n");
        assert_eq!(b.m.state, MachineState::Idle);
        b.wait(500);
        assert_eq!(b.m.snapshot().mpos, at);
    }

    #[test]
    fn a_reset_while_moving_raises_alarm_3() {
        let mut b = Bench::stock();
        b.send(b"$J=G91X10F500\n");
        b.wait(100);
        assert_eq!(b.send(&[SOFT_RESET]), "ALARM:3\r\n");
        assert_eq!(
            b.wait(600),
            "\r\nGrbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n"
        );
        assert_eq!(b.m.state, MachineState::Alarm);
    }

    #[test]
    fn homing_then_soft_limits_refuse_jogs_past_the_travel() {
        let settings = Settings::stock().with(22, 1.0);
        let mut b = Bench::with(settings);
        assert_eq!(
            b.m.state,
            MachineState::Alarm,
            "homing enabled: locked at power-up"
        );
        assert_eq!(b.send(b"$20=1\n$H\n"), "ok\r\n");
        assert_eq!(b.m.state, MachineState::Home);
        assert_eq!(b.send(b"?").get(..6), Some("<Home|"));
        assert_eq!(b.wait(30_000), "ok\r\n");
        assert_eq!(b.m.snapshot().mpos, [-1.0; 3]);
        assert_eq!(b.send(b"$J=G91X2F500\n"), "error:15\r\n");
        assert_eq!(b.send(b"$J=G91X-2F500\n"), "ok\r\n");
        assert_eq!(b.send(b"$J=G53X-201F500\n"), "error:15\r\n");
    }

    #[test]
    fn a_hard_limit_kills_the_motion_and_is_critical() {
        let mut b = Bench::new(SimOptions {
            settings: Settings::stock().with(21, 1.0).with(120, 1000.0),
            start: [-1.0, -100.0, -100.0],
            ..SimOptions::default()
        });
        b.send(b"$J=G91X5F500\n");
        assert_eq!(b.wait(500), "ALARM:1\r\n");
        let s = b.m.snapshot();
        assert_eq!((s.state, s.physical[0]), (MachineState::Alarm, 0.0));
        assert_eq!(b.wait(600), "[MSG:Reset to continue]\r\n");
        assert!(b.m.snapshot().critical);
    }

    #[test]
    fn a_switch_still_pressed_at_reset_says_check_limits_and_its_release_alarms() {
        let mut b = Bench::new(SimOptions {
            settings: Settings::stock().with(21, 1.0).with(120, 1000.0),
            start: [-1.0, -100.0, -100.0],
            ..SimOptions::default()
        });
        b.send(b"$J=G91X5F500\n");
        b.wait(500);
        b.wait(600);
        assert_eq!(
            b.send(&[SOFT_RESET]),
            "\r\nGrbl 1.1h ['$' for help]\r\n[MSG:Check Limits]\r\n[MSG:'$H'|'$X' to unlock]\r\n"
        );
        assert_eq!(b.m.counters.check_limits, 1);
        assert_eq!(b.m.state, MachineState::Alarm);
        assert_eq!(b.send(b"$X\n"), "[MSG:Caution: Unlocked]\r\nok\r\n");
        // Off the switch: the pin change is a hard limit alarm on the stock firmware.
        assert_eq!(b.send(b"$J=G91X-2F500\n"), "ok\r\n");
        assert_eq!(b.wait(50), "ALARM:1\r\n");
        let s = b.m.snapshot();
        assert!(s.physical[0] < 0.0 && s.physical[0] > -0.01, "{s:?}");
        b.wait(600);
        // Released now: the next reset is a plain one.
        assert_eq!(
            b.send(&[SOFT_RESET]),
            "\r\nGrbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n"
        );
        assert_eq!(b.send(b"$X\n"), "[MSG:Caution: Unlocked]\r\nok\r\n");
        assert_eq!(b.send(b"$J=G91X-2F500\n"), "ok\r\n");
        b.wait(1000);
        assert_eq!(b.m.state, MachineState::Idle);
        assert!(b.m.counters.alarms == [1, 1], "{:?}", b.m.counters.alarms);
    }

    #[test]
    fn a_full_receive_buffer_drops_and_counts() {
        let mut b = Bench::stock();
        // Bytes arriving faster than the main loop reads them.
        let now = b.now();
        for _ in 0..130 {
            b.m.receive_byte(b'G', now);
        }
        assert_eq!(b.m.counters.overflowed_bytes, 3);
        assert_eq!(b.m.counters.max_rx_fill, RX_BUFFER_BYTES);
    }
}
