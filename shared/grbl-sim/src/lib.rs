//! A GRBL 1.1 controller simulator on a pseudo-terminal: a thread answers on the master
//! side as GRBL 1.1 documents it, and a host (pushq-motor) opens the slave path as it
//! would open `/dev/ttyUSB0`. Tests read the simulated machine and trigger alarms here.
//!
//! Simulated, after GRBL 1.1's interface and jogging documents and its source:
//! - greeting `Grbl 1.1h ['$' for help]` at start and after a soft reset (0x18; during
//!   a jog the reset raises `ALARM:3`);
//! - a 127-byte serial receive buffer: bytes arriving while it is full are dropped (as
//!   GRBL's receive interrupt does) and counted in [`Counters::overflowed_bytes`];
//! - line reading like GRBL's: whitespace and control characters dropped, lower case
//!   upper-cased, `\n` or `\r` ends a line, more than 79 stored characters = `error:11`,
//!   an empty line = `ok`;
//! - `$J=` jog lines ([`jog::parse`], with GRBL's error codes; a jog without `F` is
//!   `error:22`) queued in a planner of [`SimOptions::planner_blocks`] blocks: a jog
//!   line meeting a full planner is held (no `ok`, no further reading) until a block
//!   frees, which is how a streaming host gets flow control;
//! - linear motion at the commanded feed (no acceleration), so `MPos` moves over time;
//! - real-time bytes handled on arrival, never buffered: `?` status report
//!   `<Idle|MPos:x,y,z|FS:f,0>` (`Jog`, `Alarm`, `Hold:0`; `WCO` every 10th report,
//!   `Ov` on the one after), `0x85` jog cancel (empties the planner, back to Idle;
//!   ignored unless jogging), `!` feed hold (cancels a jog; in Idle parks in `Hold:0`
//!   until `~`), other bytes >= 0x80 dropped;
//! - `ALARM:N` through [`GrblSim::trigger_alarm`]: motion stops, jog lines then answer
//!   `error:8` and G-code lines `error:9` until `$X`, which answers
//!   `[MSG:Caution: Unlocked]` and `ok`; for the critical alarms 1 and 2 (limits) GRBL
//!   first prints `[MSG:Reset to continue]` and reads no line until a soft reset
//!   (greeting, then `[MSG:'$H'|'$X' to unlock]`); `$H` answers `error:5` (no homing);
//! - `$$` (a few settings), `$I`, `$G`, `$`; other `$` lines `error:3`.
//!
//! Not simulated: G-code programs (a G-code line answers `error:20` when not locked),
//! acceleration and deceleration, soft limits, work offsets, the `Bf:` report field.

pub mod jog;

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

/// GRBL's greeting, sent on reset.
pub const GREETING: &str = "Grbl 1.1h ['$' for help]";
/// Usable bytes of GRBL's serial receive buffer (RX_BUFFER_SIZE 128, one slot unused).
pub const RX_BUFFER_BYTES: usize = 127;
/// GRBL's LINE_BUFFER_SIZE: a line may store at most 79 characters.
pub const LINE_BUFFER_SIZE: usize = 80;
/// Real-time bytes.
pub const STATUS_QUERY: u8 = b'?';
pub const JOG_CANCEL: u8 = 0x85;
pub const FEED_HOLD: u8 = b'!';
pub const CYCLE_START: u8 = b'~';
pub const SOFT_RESET: u8 = 0x18;

/// What the controller answers, for tests of a host's error paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Behaviour {
    /// GRBL 1.1.
    Normal,
    /// Reads everything, never writes a byte (a dead or wrong device).
    Silent,
    /// Answers every line and status query with noise (wrong baud rate, wrong device).
    Garbage,
    /// Answers every line with `error:N` (status queries are answered normally).
    ErrorEveryLine(u32),
    /// Like `Normal`, but each line's answer comes this much later (and the next line
    /// is not read before it), like a controller busy with something else.
    DelayOk(Duration),
}

/// Options of a simulator.
#[derive(Clone, Copy, Debug)]
pub struct SimOptions {
    pub behaviour: Behaviour,
    /// Send the greeting when started (a GRBL board resets when its port opens).
    pub greeting_on_start: bool,
    /// Planner blocks GRBL can queue (15 usable on an Uno).
    pub planner_blocks: usize,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            behaviour: Behaviour::Normal,
            greeting_on_start: true,
            planner_blocks: 15,
        }
    }
}

/// The machine state as a status report names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MachineState {
    Idle,
    Jog,
    Alarm,
    Hold,
}

impl MachineState {
    fn report_name(self) -> &'static str {
        match self {
            MachineState::Idle => "Idle",
            MachineState::Jog => "Jog",
            MachineState::Alarm => "Alarm",
            MachineState::Hold => "Hold:0",
        }
    }
}

/// The simulated machine at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot {
    pub state: MachineState,
    /// Machine position in mm (X, Y, Z).
    pub mpos: [f64; 3],
    /// Jogs in the planner, the running one included.
    pub planned_jogs: usize,
    /// Current feed in mm/min (0 when still).
    pub feed_mm_min: f64,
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
    pub jogs_accepted: u64,
    pub unlocks: u64,
    pub soft_resets: u64,
    /// Bytes dropped because the 127-byte receive buffer was full: a host that counts
    /// characters correctly never causes one.
    pub overflowed_bytes: u64,
    /// Most bytes ever waiting in the receive buffer.
    pub max_rx_fill: usize,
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
        master.set_timeout(Duration::from_millis(2))?;
        let mut machine = Machine::new(options);
        if options.greeting_on_start {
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
                .spawn(move || serve(master, &shared))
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

    /// Raises `ALARM:code`: motion stops and the machine stays locked until `$X`.
    /// Codes 1 and 2 (hard and soft limit) are GRBL's critical events: it also prints
    /// `[MSG:Reset to continue]` and processes no line (status reports still work)
    /// until a soft reset (0x18), after which it is in alarm as for other codes.
    pub fn trigger_alarm(&self, code: u32) {
        let mut m = self.lock();
        m.advance(Instant::now());
        m.enter_alarm(code);
        if matches!(code, 1 | 2) {
            m.emit("[MSG:Reset to continue]");
            m.critical = true;
        }
    }

    pub fn set_behaviour(&self, behaviour: Behaviour) {
        self.lock().options.behaviour = behaviour;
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

fn serve(mut master: TTYPort, shared: &Shared) {
    let mut buf = [0u8; 512];
    while !shared.stop.load(Ordering::SeqCst) {
        let got = match master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(2));
                0
            }
        };
        let out = {
            let mut m = shared
                .machine
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            let now = Instant::now();
            m.advance(now);
            for &b in &buf[..got] {
                m.receive_byte(b, now);
            }
            m.process_lines(now);
            std::mem::take(&mut m.out)
        };
        if !out.is_empty() {
            // A host that stopped reading fills the tty; the answer is then lost, as a
            // real controller's would be.
            let _ = master.write_all(&out);
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Motion {
    from: [f64; 3],
    to: [f64; 3],
    feed_mm_min: f64,
    start: Instant,
    duration: Duration,
}

#[derive(Debug)]
enum Pending {
    /// A jog waiting for a free planner block; answered `ok` once queued.
    Planner(jog::Jog),
    /// An answer to send at a later time.
    Delayed { text: String, at: Instant },
}

struct Machine {
    options: SimOptions,
    state: MachineState,
    pos: [f64; 3],
    active: Option<Motion>,
    queue: VecDeque<(jog::Jog, [f64; 3])>,
    planned_end: [f64; 3],
    rx: VecDeque<u8>,
    line: Vec<u8>,
    line_overflow: bool,
    pending: Option<Pending>,
    out: Vec<u8>,
    counters: Counters,
    reports: u64,
    /// After a critical alarm: nothing but `?` and 0x18 until a reset.
    critical: bool,
}

impl Machine {
    fn new(options: SimOptions) -> Machine {
        Machine {
            options,
            state: MachineState::Idle,
            pos: [0.0; 3],
            active: None,
            queue: VecDeque::new(),
            planned_end: [0.0; 3],
            rx: VecDeque::with_capacity(RX_BUFFER_BYTES),
            line: Vec::with_capacity(LINE_BUFFER_SIZE),
            line_overflow: false,
            pending: None,
            out: Vec::new(),
            counters: Counters::default(),
            reports: 0,
            critical: false,
        }
    }

    fn snapshot(&self) -> Snapshot {
        Snapshot {
            state: self.state,
            mpos: self.pos,
            planned_jogs: self.queue.len() + usize::from(self.active.is_some()),
            feed_mm_min: self.active.map_or(0.0, |m| m.feed_mm_min),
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
        self.emit(GREETING);
        if self.state == MachineState::Alarm {
            self.emit("[MSG:'$H'|'$X' to unlock]");
        }
    }

    fn garbage(&mut self) {
        self.out
            .extend_from_slice(b"\xf3\x9c~#@!\x01garbage 3f\xe0\r\n");
    }

    /// Moves the machine along its planned jogs up to `now`.
    fn advance(&mut self, now: Instant) {
        loop {
            match self.active {
                Some(m) => {
                    let end = m.start + m.duration;
                    if end <= now {
                        self.pos = m.to;
                        self.active = None;
                        self.start_next(end);
                    } else {
                        let f = (now - m.start).as_secs_f64() / m.duration.as_secs_f64();
                        for i in 0..3 {
                            self.pos[i] = m.from[i] + (m.to[i] - m.from[i]) * f;
                        }
                        return;
                    }
                }
                None => {
                    if !self.start_next(now) {
                        if self.state == MachineState::Jog {
                            self.state = MachineState::Idle;
                        }
                        return;
                    }
                }
            }
        }
    }

    /// Starts the next queued jog at `at`; false when the queue is empty.
    fn start_next(&mut self, at: Instant) -> bool {
        let Some((j, to)) = self.queue.pop_front() else {
            return false;
        };
        let from = self.pos;
        let dist = (0..3)
            .map(|i| (to[i] - from[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let mm_per_s = j.feed_mm_min / 60.0;
        let duration = if dist == 0.0 || mm_per_s <= 0.0 {
            Duration::ZERO
        } else {
            Duration::from_secs_f64(dist / mm_per_s)
        };
        self.active = Some(Motion {
            from,
            to,
            feed_mm_min: j.feed_mm_min,
            start: at,
            duration,
        });
        true
    }

    fn halt(&mut self) {
        self.active = None;
        self.queue.clear();
        self.planned_end = self.pos;
    }

    fn enter_alarm(&mut self, code: u32) {
        self.halt();
        // An alarm aborts a jog line waiting for the planner (GRBL resets): it is never
        // answered. A jog cancel does not (see `receive_byte`).
        if let Some(Pending::Planner(_)) = self.pending {
            self.pending = None;
        }
        self.state = MachineState::Alarm;
        self.emit(&format!("ALARM:{code}"));
    }

    fn receive_byte(&mut self, b: u8, now: Instant) {
        if self.critical && !matches!(b, STATUS_QUERY | SOFT_RESET) {
            // GRBL blocks everything but status reports and reset; its receive interrupt
            // still buffers the bytes, and the reset flushes them.
            if b < 0x80 && self.rx.len() < RX_BUFFER_BYTES {
                self.rx.push_back(b);
            }
            return;
        }
        match b {
            STATUS_QUERY => self.status_report(),
            JOG_CANCEL => {
                self.advance(now);
                if self.state == MachineState::Jog {
                    self.counters.jog_cancels += 1;
                    self.halt();
                    self.state = MachineState::Idle;
                } else {
                    self.counters.jog_cancels_ignored += 1;
                }
            }
            FEED_HOLD => {
                self.advance(now);
                match self.state {
                    // A feed hold during a jog cancels it (GRBL jogging docs).
                    MachineState::Jog => {
                        self.halt();
                        self.state = MachineState::Idle;
                    }
                    MachineState::Idle => self.state = MachineState::Hold,
                    _ => {}
                }
            }
            CYCLE_START => {
                if self.state == MachineState::Hold {
                    self.state = MachineState::Idle;
                }
            }
            SOFT_RESET => {
                self.advance(now);
                self.counters.soft_resets += 1;
                let moving = self.state == MachineState::Jog;
                self.halt();
                self.pending = None;
                self.rx.clear();
                self.line.clear();
                self.line_overflow = false;
                self.critical = false;
                if moving {
                    self.enter_alarm(3);
                } else if self.state != MachineState::Alarm {
                    self.state = MachineState::Idle;
                }
                self.greet();
            }
            // Other extended-ASCII real-time commands (overrides): GRBL never buffers them.
            0x80..=0xff => {}
            _ => {
                if self.rx.len() >= RX_BUFFER_BYTES {
                    self.counters.overflowed_bytes += 1;
                } else {
                    self.rx.push_back(b);
                    self.counters.max_rx_fill = self.counters.max_rx_fill.max(self.rx.len());
                }
            }
        }
    }

    fn status_report(&mut self) {
        self.counters.status_queries += 1;
        match self.options.behaviour {
            Behaviour::Silent => return,
            Behaviour::Garbage => return self.garbage(),
            _ => {}
        }
        let s = self.snapshot();
        let mut r = format!(
            "<{}|MPos:{:.3},{:.3},{:.3}|FS:{:.0},0",
            s.state.report_name(),
            s.mpos[0],
            s.mpos[1],
            s.mpos[2],
            s.feed_mm_min
        );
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
        if self.critical {
            return;
        }
        loop {
            match self.pending.take() {
                Some(Pending::Planner(j)) => {
                    if !self.plan(j) {
                        self.pending = Some(Pending::Planner(j));
                        return;
                    }
                    self.respond("ok".into(), now);
                    if self.pending.is_some() {
                        return;
                    }
                }
                Some(Pending::Delayed { text, at }) => {
                    if now < at {
                        self.pending = Some(Pending::Delayed { text, at });
                        return;
                    }
                    self.emit(&text);
                }
                None => {}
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
            Behaviour::ErrorEveryLine(n) => return self.emit(&format!("error:{n}")),
            Behaviour::Normal | Behaviour::DelayOk(_) => {}
        }
        let result = if overflow {
            Err(11)
        } else if line.is_empty() {
            Ok(())
        } else if let Some(words) = line.strip_prefix("$J=") {
            if !matches!(self.state, MachineState::Idle | MachineState::Jog) {
                Err(8)
            } else {
                match jog::parse(words) {
                    Err(n) => Err(n),
                    Ok(j) => {
                        if !self.plan(j) {
                            // Held until the planner has room: no answer yet.
                            self.pending = Some(Pending::Planner(j));
                            return;
                        }
                        Ok(())
                    }
                }
            }
        } else if let Some(cmd) = line.strip_prefix('$') {
            self.system_command(cmd)
        } else if matches!(self.state, MachineState::Alarm | MachineState::Jog) {
            Err(9)
        } else {
            Err(20)
        };
        let text = match result {
            Ok(()) => "ok".to_string(),
            Err(n) => format!("error:{n}"),
        };
        self.respond(text, now);
    }

    /// Queues a jog if the planner has room.
    fn plan(&mut self, j: jog::Jog) -> bool {
        if self.queue.len() + usize::from(self.active.is_some()) >= self.options.planner_blocks {
            return false;
        }
        let to = j.target(self.planned_end);
        self.planned_end = to;
        self.queue.push_back((j, to));
        self.state = MachineState::Jog;
        self.counters.jogs_accepted += 1;
        true
    }

    fn system_command(&mut self, cmd: &str) -> Result<(), u32> {
        match cmd {
            "X" => {
                if self.state == MachineState::Alarm {
                    self.emit("[MSG:Caution: Unlocked]");
                    self.state = MachineState::Idle;
                    self.counters.unlocks += 1;
                }
                Ok(())
            }
            // Homing is disabled ($22=0).
            "H" => Err(5),
            "" => {
                self.emit(
                    "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]",
                );
                Ok(())
            }
            "I" => {
                self.emit("[VER:1.1h.20190825:]");
                self.emit("[OPT:V,15,128]");
                Ok(())
            }
            "G" => {
                self.emit("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]");
                Ok(())
            }
            "$" => {
                if self.state == MachineState::Jog {
                    return Err(8);
                }
                for s in [
                    "$10=1",
                    "$13=0",
                    "$20=0",
                    "$21=0",
                    "$22=0",
                    "$110=5000.000",
                    "$111=5000.000",
                    "$120=500.000",
                    "$121=500.000",
                ] {
                    self.emit(s);
                }
                Ok(())
            }
            _ => Err(3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(m: &mut Machine, bytes: &[u8]) {
        let now = Instant::now();
        for &b in bytes {
            m.receive_byte(b, now);
        }
        m.process_lines(now);
    }

    fn out(m: &mut Machine) -> String {
        String::from_utf8_lossy(&std::mem::take(&mut m.out)).into_owned()
    }

    #[test]
    fn lines_are_answered_like_grbl() {
        let mut m = Machine::new(SimOptions::default());
        feed(&mut m, b"$J=G91 x1 F600\n");
        assert_eq!(out(&mut m), "ok\r\n");
        assert_eq!(m.state, MachineState::Jog);
        feed(&mut m, b"$J=G91X1\n\n$Q\nG0X1\n");
        assert_eq!(out(&mut m), "error:22\r\nok\r\nerror:3\r\nerror:9\r\n");
        let long = format!("$J=G91X{}F100\n", "1".repeat(80));
        feed(&mut m, long.as_bytes());
        assert_eq!(out(&mut m), "error:11\r\n");
    }

    #[test]
    fn alarm_locks_until_unlock() {
        let mut m = Machine::new(SimOptions::default());
        m.enter_alarm(2);
        assert_eq!(out(&mut m), "ALARM:2\r\n");
        feed(&mut m, b"$J=G91X1F100\n$X\n$J=G91X1F100\n");
        assert_eq!(
            out(&mut m),
            "error:8\r\n[MSG:Caution: Unlocked]\r\nok\r\nok\r\n"
        );
    }

    #[test]
    fn a_critical_alarm_needs_a_reset_before_unlock() {
        let mut m = Machine::new(SimOptions::default());
        m.enter_alarm(1);
        m.emit("[MSG:Reset to continue]");
        m.critical = true;
        out(&mut m);
        feed(&mut m, b"$X\n?");
        let report = out(&mut m);
        assert!(
            report.starts_with("<Alarm|MPos:"),
            "only the status report: {report}"
        );
        feed(&mut m, &[SOFT_RESET]);
        assert_eq!(
            out(&mut m),
            "\r\nGrbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n"
        );
        feed(&mut m, b"$X\n");
        assert_eq!(out(&mut m), "[MSG:Caution: Unlocked]\r\nok\r\n");
        assert_eq!(m.state, MachineState::Idle);
    }

    #[test]
    fn jog_cancel_is_ignored_while_idle_and_flushes_a_jog() {
        let mut m = Machine::new(SimOptions::default());
        feed(&mut m, &[JOG_CANCEL]);
        assert_eq!(m.counters.jog_cancels_ignored, 1);
        feed(&mut m, b"$J=G91X10F60\n$J=G91X10F60\n");
        assert_eq!(m.snapshot().planned_jogs, 2);
        feed(&mut m, &[JOG_CANCEL]);
        assert_eq!(m.counters.jog_cancels, 1);
        assert_eq!(m.snapshot().planned_jogs, 0);
        assert_eq!(m.state, MachineState::Idle);
    }

    #[test]
    fn a_full_receive_buffer_drops_and_counts() {
        let mut m = Machine::new(SimOptions::default());
        let now = Instant::now();
        for _ in 0..130 {
            m.receive_byte(b'G', now);
        }
        assert_eq!(m.counters.overflowed_bytes, 3);
        assert_eq!(m.counters.max_rx_fill, RX_BUFFER_BYTES);
    }

    #[test]
    fn a_full_planner_holds_the_answer() {
        let mut m = Machine::new(SimOptions {
            planner_blocks: 2,
            ..SimOptions::default()
        });
        feed(&mut m, b"$J=G91X1F1\n$J=G91X1F1\n$J=G91X1F1\n");
        assert_eq!(out(&mut m), "ok\r\nok\r\n");
        feed(&mut m, &[JOG_CANCEL]);
        // The held jog line was read before the cancel and is queued afterwards, as on
        // GRBL: the reason a host waits for every ok before sending 0x85.
        assert_eq!(out(&mut m), "ok\r\n");
        assert_eq!(m.snapshot().planned_jogs, 1);
        assert_eq!(m.state, MachineState::Jog);
    }
}
