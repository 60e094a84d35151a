//! End-to-end tests of pushq-motor: the real binary over real iceoryx2 (a domain of its
//! own per test) driving the GRBL 1.1 simulator on a real pseudo-terminal; the
//! simulator runs in this test process and the motor opens its slave path.

use pushq_e2e::{
    command, eventually, signal, spawn_in_domain, stderr, unique_domain, wait_with_limit,
};
use pushq_grbl_sim::{Behaviour, GrblSim, MachineState, Settings, SimOptions};
use pushq_messages::{
    CommandSender, Domain, MotorCommand, MotorOutcome, MotorReport, MotorReportReceiver,
    Timestamps, monotonic_ns,
};
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// `pushq-motor`'s default step: the world's (the step tables are trained with).
fn step_mm() -> f64 {
    pushq_learning::Config::default().world.step.0
}
const LONG: Duration = Duration::from_secs(30);
/// The plane direction of each action byte (pushq_world::Action: y points down).
const DIRECTIONS: [(f64, f64); 8] = [
    (1.0, 0.0),
    (1.0, -1.0),
    (0.0, -1.0),
    (-1.0, -1.0),
    (-1.0, 0.0),
    (-1.0, 1.0),
    (0.0, 1.0),
    (1.0, 1.0),
];
/// Env var that turns `publisher_child` into a command publisher for that domain.
const PUBLISH_ENV: &str = "PUSHQ_MOTOR_E2E_PUBLISH";

fn sim(behaviour: Behaviour) -> GrblSim {
    // A well-tuned controller; the stock one has tests of its own.
    GrblSim::start(SimOptions {
        behaviour,
        settings: Settings::fast(),
        ..SimOptions::default()
    })
    .expect("pty pair")
}

struct Motor {
    domain: String,
    child: Child,
    log: PathBuf,
    _dir: tempfile::TempDir,
}

impl Motor {
    fn start(domain: &str, args: &[&str]) -> Motor {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("motor.log");
        let child = spawn_in_domain("pushq-motor", domain, args, &log);
        Motor {
            domain: domain.to_string(),
            child,
            log,
            _dir: dir,
        }
    }

    fn with_sim(sim: &GrblSim, extra: &[&str]) -> Motor {
        let domain = unique_domain("motor");
        let port = sim.path().display().to_string();
        let mut args = vec!["--port", port.as_str()];
        args.extend_from_slice(extra);
        let m = Motor::start(&domain, &args);
        m.wait_ready();
        m
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn domain(&self) -> Domain {
        Domain::from_name(&self.domain).unwrap()
    }

    /// The motor creates pushq/motor after subscribing to pushq/command.
    fn wait_ready(&self) {
        let d = self.domain();
        assert!(
            eventually(LONG, || d.service_exists("pushq/motor").unwrap_or(false)),
            "pushq-motor not ready; log:\n{}",
            self.log()
        );
    }

    fn interrupt(mut self) -> String {
        signal(&self.child, libc::SIGINT);
        let status = wait_with_limit(&mut self.child, LONG);
        let log = self.log();
        assert!(status.success(), "exit {status}; log:\n{log}");
        log
    }
}

impl Drop for Motor {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn command_msg(seq: u64, action: u8) -> MotorCommand {
    MotorCommand {
        frame_seq: 1000 + seq,
        command_seq: seq,
        stamps: Timestamps {
            learner_published: monotonic_ns(),
            ..Timestamps::captured_at(monotonic_ns())
        },
        action,
        reserved: [0; 7],
    }
}

/// The next report answering a command (end-of-motion reports skipped), waiting up to
/// `LONG`.
fn next_report(rx: &MotorReportReceiver, m: &Motor) -> MotorReport {
    loop {
        let r = next_any_report(rx, m);
        if !r.is_completion() {
            return r;
        }
    }
}

/// The next report, `Completed` ones included, waiting up to `LONG`.
fn next_any_report(rx: &MotorReportReceiver, m: &Motor) -> MotorReport {
    let start = Instant::now();
    while start.elapsed() < LONG {
        if let Some(r) = rx.receive().unwrap() {
            return *r;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("no MotorReport; log:\n{}", m.log());
}

fn idle(sim: &GrblSim) -> [f64; 3] {
    sim.wait_for(LONG, |s| s.state == MachineState::Idle)
        .expect("simulator back to Idle")
        .mpos
}

#[test]
fn commands_move_the_stage_and_reports_carry_the_serial_leg() {
    let sim = sim(Behaviour::Normal);
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "6000", "--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    for (seq, (dx, dy)) in DIRECTIONS.iter().enumerate() {
        let before = idle(&sim);
        let c = command_msg(seq as u64, seq as u8);
        tx.send(c).unwrap();
        let r = next_report(&rx, &m);
        assert_eq!((r.frame_seq, r.command_seq), (c.frame_seq, c.command_seq));
        assert_eq!(r.outcome(), Some(MotorOutcome::Moved), "log:\n{}", m.log());
        let s = r.stamps;
        assert_eq!(s.captured, c.stamps.captured, "stamps copied forward");
        assert!(s.learner_published <= s.motor_received, "{s:?}");
        assert!(s.motor_received <= s.serial_written, "{s:?}");
        assert!(s.serial_written <= s.acknowledged, "{s:?}");
        let after = idle(&sim);
        // Default axes x,-y: machine Y is minus plane y.
        let (mx, my) = (after[0] - before[0], after[1] - before[1]);
        assert!(
            (mx - dx * step_mm()).abs() < 2e-3,
            "action {seq}: X moved {mx}"
        );
        assert!(
            (my + dy * step_mm()).abs() < 2e-3,
            "action {seq}: Y moved {my}"
        );
    }
    // STOP: the stop polls until Idle, so its report carries the final position.
    tx.send(command_msg(8, MotorCommand::STOP)).unwrap();
    let r = next_report(&rx, &m);
    assert_eq!(r.outcome(), Some(MotorOutcome::Stopped));
    assert!(r.stamps.serial_written > 0 && r.stamps.acknowledged >= r.stamps.serial_written);
    let end = sim.snapshot().mpos;
    assert!((r.position_x_mm - end[0]).abs() < 2e-3, "{r:?} vs {end:?}");
    assert!((r.position_y_mm + end[1]).abs() < 2e-3, "{r:?} vs {end:?}");
    assert_eq!(r.stop_escalation, 1, "{r:?}");
    assert!(r.stop_distance_mm < 1e-3 && r.stop_ns > 0, "{r:?}");
    assert_stays_put(&sim, &r, &m);
    // An invalid action byte is skipped, and reported as such.
    tx.send(command_msg(9, 42)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Skipped));
    assert_eq!(sim.counters().overflowed_bytes, 0);
    drop((tx, rx, node));
    let domain = m.domain();
    let log = m.interrupt();
    assert!(log.contains("moved 8 (completed 8,"), "{log}");
    let left = domain.leftovers();
    assert!(left.is_empty(), "iceoryx2 files left: {left:?}");
}

#[test]
fn silence_stops_the_stage_once() {
    let sim = sim(Behaviour::Normal);
    // 10 mm/min: the one jog would run for ~9 s; the watchdog cancels it long before.
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "10", "--deadline-ms", "200"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 0)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    let stopped = sim
        .wait_for(LONG, |s| s.state == MachineState::Idle)
        .expect("stage stopped");
    assert_eq!(sim.counters().jog_cancels, 1, "log:\n{}", m.log());
    assert!(
        stopped.mpos[0] < step_mm(),
        "cancelled, not finished: {stopped:?}"
    );
    let r = next_report(&rx, &m);
    assert_eq!(r.outcome(), Some(MotorOutcome::Stopped));
    assert_eq!(
        r.command_seq, 0,
        "the watchdog reports under the last command"
    );
    assert_eq!(r.stamps.motor_received, 0);
    assert!(
        r.stop_distance_mm < step_mm() && r.stop_ns < 300_000_000,
        "{r:?}"
    );
    assert_stays_put(&sim, &r, &m);
    // Several more deadlines pass: no second stop.
    std::thread::sleep(Duration::from_millis(1200));
    let c = sim.counters();
    assert_eq!(c.jog_cancels + c.jog_cancels_ignored, 1, "{c:?}");
    assert!(rx.receive().unwrap().is_none());
    assert!(m.log().contains("no command for 200 ms"));
    drop((tx, rx, node));
    m.interrupt();
}

/// Not a test by itself: with `PUSHQ_MOTOR_E2E_PUBLISH=<domain>` it is the command
/// publisher process of `a_killed_publisher_stops_the_stage` (East every 40 ms until
/// killed).
#[test]
#[ignore]
fn publisher_child() {
    let Ok(domain) = std::env::var(PUBLISH_ENV) else {
        return;
    };
    let node = Domain::from_name(&domain)
        .unwrap()
        .node("e2e-publisher")
        .unwrap();
    let tx = CommandSender::new(&node).unwrap();
    for seq in 0.. {
        // A backed-up motor queue is fine here: the motor reports what it did.
        let _ = tx.send(command_msg(seq, 0));
        std::thread::sleep(Duration::from_millis(40));
    }
}

#[test]
fn a_killed_publisher_stops_the_stage() {
    let sim = sim(Behaviour::Normal);
    // 60 mm/min: a step takes ~1.5 s, commands come every 40 ms, so GRBL's planner holds
    // pushq's two jogs and keeps moving after the publisher is gone unless the motor
    // cancels. A 1 s watchdog: a publisher starved by a loaded machine must not trip it
    // early.
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "60", "--deadline-ms", "1000"]);
    // Reports queue up while the publisher runs (64 deep, the oldest dropped first).
    let node = m.domain().node("e2e-test").unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let mut publisher = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "publisher_child", "--ignored", "--nocapture"])
        .env(PUBLISH_ENV, &m.domain)
        .env("PUSHQ_DOMAIN", &m.domain)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    assert!(
        eventually(LONG, || sim.counters().jogs_accepted >= 3),
        "the publisher's commands did not reach the stage; log:\n{}",
        m.log()
    );
    // Killed right after a jog was accepted: ~1.5 s of it are left when the watchdog is
    // due (a stage that finished its jogs by itself would need no stop).
    let accepted = sim.counters().jogs_accepted;
    assert!(eventually(LONG, || sim.counters().jogs_accepted > accepted));
    let before = sim.counters();
    let stops = |c: &pushq_grbl_sim::Counters| c.jog_cancels + c.jog_cancels_ignored;
    publisher.kill().unwrap();
    publisher.wait().unwrap();
    let cancelled = eventually(LONG, || stops(&sim.counters()) > stops(&before));
    assert!(
        cancelled,
        "no stop after the publisher died; log:\n{}",
        m.log()
    );
    idle(&sim);
    assert!(m.log().contains("no command for 1000 ms"), "{}", m.log());
    let r = loop {
        let r = next_report(&rx, &m);
        if stopped(&r) {
            break r;
        }
    };
    assert_eq!(r.stamps.motor_received, 0, "the watchdog's stop: {r:?}");
    assert_stays_put(&sim, &r, &m);
    assert_eq!(sim.counters().overflowed_bytes, 0);
    drop((rx, node));
    m.interrupt();
}

#[test]
fn sigint_stops_the_stage_before_exiting() {
    let sim = sim(Behaviour::Normal);
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "10", "--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 2)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    assert_eq!(sim.snapshot().state, MachineState::Jog);
    drop((tx, rx, node));
    let domain = m.domain();
    let log = m.interrupt();
    // The cancel reached the controller while the motor still held the port.
    let s = sim.snapshot();
    assert_eq!(s.state, MachineState::Idle, "log:\n{log}");
    assert_eq!(sim.counters().jog_cancels, 1);
    assert!(s.mpos[1] < step_mm());
    assert!(log.contains("stage stopped"), "{log}");
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(sim.snapshot().mpos, s.mpos, "moved after the stop on exit");
    assert!(domain.leftovers().is_empty());
}

#[test]
fn dry_run_needs_no_port() {
    let domain = unique_domain("motor-dry");
    let m = Motor::start(&domain, &["--dry-run"]);
    m.wait_ready();
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    for seq in 0..3 {
        tx.send(command_msg(seq, seq as u8)).unwrap();
        let r = next_report(&rx, &m);
        assert_eq!(r.outcome(), Some(MotorOutcome::DryRun));
        assert_eq!(r.command_seq, seq);
        assert!(r.stamps.motor_received > 0);
        assert_eq!((r.stamps.serial_written, r.stamps.acknowledged), (0, 0));
        assert!(r.position_x_mm.is_nan());
    }
    drop((tx, rx, node));
    let log = m.interrupt();
    assert!(log.contains("dry run 3,"), "{log}");
}

/// Runs pushq-motor to its exit and returns (success, stderr).
fn run_to_exit(args: &[&str]) -> (bool, String) {
    let domain = unique_domain("motor-bad");
    let mut child = command("pushq-motor")
        .args(args)
        .env("PUSHQ_DOMAIN", &domain)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_limit(&mut child, LONG);
    let out = child.wait_with_output().unwrap();
    (status.success(), stderr(&out))
}

fn assert_one_error_line(err: &str, device: &str, expected: &str) {
    let errors: Vec<&str> = err.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(errors.len(), 1, "one error line, got:\n{err}");
    assert!(
        errors[0].starts_with("pushq-motor: error: ") && errors[0].contains(device),
        "{err}"
    );
    assert!(errors[0].contains(expected), "{err}");
}

#[test]
fn bad_ports_exit_with_one_line_naming_the_device() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("ttyUSB9").display().to_string();
    let (ok, err) = run_to_exit(&["--port", &missing]);
    assert!(!ok);
    assert_one_error_line(&err, &missing, "does not exist");

    let file = dir.path().join("capture.txt");
    std::fs::write(&file, b"not a tty").unwrap();
    let file = file.display().to_string();
    let (ok, err) = run_to_exit(&["--port", &file]);
    assert!(!ok);
    assert_one_error_line(&err, &file, "not a serial device");

    let silent = sim(Behaviour::Silent);
    let path = silent.path().display().to_string();
    let (ok, err) = run_to_exit(&["--port", &path, "--ack-timeout-ms", "300"]);
    assert!(!ok);
    assert_one_error_line(&err, &path, "no answer");

    let garbage = sim(Behaviour::Garbage);
    let path = garbage.path().display().to_string();
    let (ok, err) = run_to_exit(&["--port", &path]);
    assert!(!ok);
    assert_one_error_line(&err, &path, "expected a GRBL status report");
}

/// A controller speaking pushq's line protocol (pushq_stage::line): `OK` to every
/// `M dx dy` and `S`; records the requests.
struct LineController {
    path: String,
    requests: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    _slave: serialport::TTYPort,
}

impl LineController {
    fn start() -> LineController {
        use serialport::SerialPort;
        use std::io::{Read, Write};
        use std::sync::atomic::Ordering;
        let (mut master, slave) = serialport::TTYPort::pair().unwrap();
        master.set_timeout(Duration::from_millis(5)).unwrap();
        let path = slave.name().unwrap();
        let requests = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (r, s) = (requests.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let (mut line, mut buf) = (Vec::new(), [0u8; 64]);
            while !s.load(Ordering::SeqCst) {
                let n = master.read(&mut buf).unwrap_or(0);
                for &b in &buf[..n] {
                    if b != b'\n' {
                        line.push(b);
                        continue;
                    }
                    let text = String::from_utf8_lossy(&line).to_string();
                    line.clear();
                    let ok = text == "S" || text.starts_with("M ");
                    r.lock().unwrap().push(text);
                    let answer: &[u8] = if ok { b"OK\r\n" } else { b"ERR unknown\r\n" };
                    master.write_all(answer).unwrap();
                }
            }
        });
        LineController {
            path,
            requests,
            stop,
            thread: Some(thread),
            _slave: slave,
        }
    }

    fn requests(&self) -> Vec<String> {
        self.requests.lock().unwrap().clone()
    }
}

impl Drop for LineController {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn line_protocol_controller_is_driven_and_stopped() {
    let ctl = LineController::start();
    let domain = unique_domain("motor-line");
    let m = Motor::start(
        &domain,
        &[
            "--port",
            &ctl.path,
            "--protocol",
            "line",
            "--deadline-ms",
            "60000",
        ],
    );
    m.wait_ready();
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    // East, then North (plane y down: machine +Y with the default axes).
    for (seq, action) in [(0, 0u8), (1, 2u8)] {
        tx.send(command_msg(seq, action)).unwrap();
        let r = next_report(&rx, &m);
        assert_eq!(r.outcome(), Some(MotorOutcome::Moved), "log:\n{}", m.log());
        assert!(r.stamps.serial_written <= r.stamps.acknowledged);
        assert!(r.position_x_mm.is_nan(), "open loop: position unknown");
    }
    drop((tx, rx, node));
    m.interrupt();
    assert_eq!(
        ctl.requests(),
        ["S", "M 2.197 0.000", "M 0.000 2.197", "S"],
        "handshake stop, two moves, the stop on SIGINT"
    );
}

// ---- GRBL as the firmware behaves (issue 10) ----

fn sim_with(options: SimOptions) -> GrblSim {
    GrblSim::start(options).expect("pty pair")
}

/// Sends `action(seq)` every `period` in `domain` from a thread of its own until `stop`
/// is set; returns how many were sent.
fn publish(
    domain: &str,
    period: Duration,
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
    action: fn(u64) -> u8,
) -> std::thread::JoinHandle<u64> {
    let (domain, stop) = (domain.to_string(), stop.clone());
    std::thread::spawn(move || {
        let node = Domain::from_name(&domain)
            .unwrap()
            .node("e2e-publisher")
            .unwrap();
        let tx = CommandSender::new(&node).unwrap();
        let mut seq = 0;
        // A fixed schedule, as a camera keeps: sending time does not add up into drift.
        let t0 = Instant::now();
        while !stop.load(std::sync::atomic::Ordering::SeqCst) {
            // A full motor queue is the motor's to report: not an error here.
            let _ = tx.send(command_msg(seq, action(seq)));
            seq += 1;
            let next = t0 + period * seq as u32;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
        seq
    })
}

fn drain(rx: &MotorReportReceiver) -> Vec<MotorReport> {
    let mut got = Vec::new();
    while let Some(r) = rx.receive().unwrap() {
        got.push(*r);
    }
    got
}

/// The property every stop must have: once pushq reports it, the machine does not move
/// until the next command (none is sent here for 400 ms).
fn assert_stays_put(sim: &GrblSim, r: &MotorReport, m: &Motor) {
    let at = sim.snapshot();
    std::thread::sleep(Duration::from_millis(400));
    let later = sim.snapshot();
    assert_eq!(
        at.mpos,
        later.mpos,
        "moved after the reported stop {r:?}; log:\n{}",
        m.log()
    );
    assert!(
        matches!(at.state, MachineState::Idle | MachineState::Alarm),
        "{at:?}"
    );
}

fn stopped(r: &MotorReport) -> bool {
    r.outcome() == Some(MotorOutcome::Stopped)
}

#[test]
fn stock_settings_are_adapted_to_and_the_run_lasts() {
    let sim = sim_with(SimOptions::default());
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000"]);
    assert!(
        // The fastest a diagonal may run at $110=500: each axis at 500.
        m.log()
            .contains("adapted: feed 707 mm/min (asked 4661), $10=3 set"),
        "{}",
        m.log()
    );
    let node = m.domain().node("e2e-test").unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let publisher = publish(&m.domain, Duration::from_millis(40), &stop, |s| {
        (s % 8) as u8
    });
    let start = Instant::now();
    let mut reports = Vec::new();
    while start.elapsed() < Duration::from_secs(62) {
        std::thread::sleep(Duration::from_millis(200));
        reports.extend(drain(&rx));
    }
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let sent = publisher.join().unwrap();
    reports.extend(drain(&rx));
    let moved = reports
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Moved))
        .count();
    let busy = reports
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Skipped) && r.code > 0)
        .count();
    assert!(sent > 1000, "{sent}");
    assert!(moved > 30, "{moved} moved of {}", reports.len());
    assert!(
        busy > 0,
        "the stock machine cannot keep up: commands are skipped"
    );
    let c = sim.counters();
    assert_eq!((c.overflowed_bytes, c.held_lines), (0, 0), "{c:?}");
    assert!(
        c.lines
            .iter()
            .all(|l| !l.starts_with("$J=") || l.ends_with("F707"))
    );
    drop((rx, node));
    m.interrupt();
}

#[test]
fn strict_settings_refuse_stock_grbl_naming_the_settings() {
    let sim = sim_with(SimOptions::default());
    let path = sim.path().display().to_string();
    let (ok, err) = run_to_exit(&["--port", &path, "--strict-settings"]);
    assert!(!ok);
    assert_one_error_line(
        &err,
        &path,
        "$110=500 $111=500 (mm/min) and $120=10 $121=10",
    );
    // What a step from rest to rest in 36 ms needs: 4 s / t² and its peak speed.
    assert!(
        err.contains("set $110 and $111 to at least 7324 and $120 and $121 to at least 6781"),
        "{err}"
    );
}

#[test]
fn a_limit_alarm_mid_run_is_reset_and_unlocked() {
    // The carriage 3 mm from the X+ limit switch, hard limits on.
    let sim = sim_with(SimOptions {
        settings: Settings::fast().with(21, 1.0),
        start: [-3.0, -100.0, -100.0],
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000", "--unlock-on-alarm"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let mut outcomes = Vec::new();
    for seq in 0..4 {
        tx.send(command_msg(seq, 0)).unwrap();
        outcomes.push(next_report(&rx, &m).outcome());
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        sim.counters().alarms.contains(&1),
        "East into the switch: {outcomes:?}"
    );
    // West, away from the switch: the motor resets and unlocks. The switch is still
    // pressed after the reset ([MSG:Check Limits]), and leaving it is ALARM:1 once more
    // on the stock firmware (any pin change): recovered the same way, then it moves.
    let mut seq = 10;
    let off = |s: &pushq_grbl_sim::Snapshot| s.state == MachineState::Idle && s.physical[0] < -1.0;
    while !off(&sim.snapshot()) && seq < 16 {
        tx.send(command_msg(seq, 4)).unwrap();
        next_report(&rx, &m);
        seq += 1;
        sim.wait_for(Duration::from_millis(1500), off);
    }
    let s = sim.snapshot();
    assert!(
        off(&s),
        "not off the switch after {seq} commands: {s:?}; log:\n{}",
        m.log()
    );
    // Whole steps from the switch (the release alarm stopped within a ms of it: GRBL
    // runs each 10 ms segment at its average speed, so that ms covers up to 0.05 mm).
    assert!((s.physical[0] + step_mm()).abs() < 0.1, "{s:?}");
    let c = sim.counters();
    assert!(c.soft_resets >= 2 && c.unlocks >= 2, "{c:?}");
    // East into a pressed switch alarms again; the release once more.
    assert!(
        c.alarms.len() >= 2 && c.alarms.iter().all(|&a| a == 1) && c.check_limits >= 1,
        "{c:?}"
    );
    let log = m.log();
    assert!(log.contains("ALARM:1 (hard limit"), "{log}");
    assert!(log.contains("ms after ALARM:1"), "{log}");
    assert!(
        log.contains("[MSG:Check Limits]: a limit switch is still pressed"),
        "{log}"
    );
    drop((tx, rx, node));
    m.interrupt();
}

#[test]
fn a_limit_alarm_without_unlock_is_a_clear_stop_not_an_exit() {
    let sim = sim_with(SimOptions {
        settings: Settings::fast().with(21, 1.0),
        start: [-1.0, -100.0, -100.0],
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 0)).unwrap();
    next_report(&rx, &m);
    assert!(eventually(LONG, || sim.counters().alarms.contains(&1)));
    // Status polls go on through the alarm; the reset lets GRBL answer them again.
    std::thread::sleep(Duration::from_millis(1500));
    for seq in 1..4 {
        tx.send(command_msg(seq, 4)).unwrap();
        let r = next_report(&rx, &m);
        assert_eq!(r.outcome(), Some(MotorOutcome::Alarm), "log:\n{}", m.log());
        assert_eq!(r.code, 1);
    }
    let s = sim.snapshot();
    assert_eq!(s.state, MachineState::Alarm);
    assert!(!s.critical, "pushq sent the reset GRBL needs");
    assert_eq!(sim.counters().unlocks, 0);
    drop((tx, rx, node));
    let log = m.interrupt();
    assert!(
        log.contains("commands are not sent until it is cleared"),
        "{log}"
    );
}

#[test]
fn a_watchdog_stop_in_run_escalates_and_is_verified() {
    // Every jog runs in Run, where GRBL ignores the jog cancel.
    let sim = sim_with(SimOptions {
        settings: Settings::fast(),
        run_race_every: Some(1),
        ..SimOptions::default()
    });
    // 300 mm/min: a step lasts ~300 ms, longer than the 200 ms watchdog.
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "300", "--deadline-ms", "200"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 0)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    let r = next_report(&rx, &m);
    assert!(stopped(&r), "{r:?}; log:\n{}", m.log());
    assert_eq!(
        r.stop_escalation,
        2,
        "feed hold needed: {r:?}; log:\n{}",
        m.log()
    );
    assert!(r.stop_distance_mm < step_mm(), "{r:?}");
    assert!(r.stop_ns < 300_000_000, "{r:?}");
    assert_eq!(r.code, 0, "a hold at rest and a reset leave no alarm");
    let s = sim.snapshot();
    assert!(s.mpos[0] < step_mm() - 0.1, "cut short: {s:?}");
    assert!((r.position_x_mm - s.mpos[0]).abs() < 2e-3, "{r:?} {s:?}");
    assert_stays_put(&sim, &r, &m);
    let c = sim.counters();
    assert!(c.jog_cancels_ignored >= 1 && c.feed_holds >= 1, "{c:?}");
    assert!(c.alarms.is_empty(), "{c:?}");
    assert!(m.log().contains("sending feed hold (!)"), "{}", m.log());
    drop((tx, rx, node));
    m.interrupt();
}

#[test]
fn error_8_from_the_run_race_waits_for_idle_and_the_run_goes_on() {
    let sim = sim_with(SimOptions {
        settings: Settings::fast(),
        run_race_every: Some(3),
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "1500", "--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let publisher = publish(&m.domain, Duration::from_millis(40), &stop, |s| {
        (s % 8) as u8
    });
    assert!(eventually(LONG, || sim.counters().errors.contains(&8)));
    std::thread::sleep(Duration::from_secs(2));
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    publisher.join().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let reports = drain(&rx);
    let after_8 = reports
        .iter()
        .skip_while(|r| !(r.outcome() == Some(MotorOutcome::Rejected) && r.code == 8))
        .filter(|r| r.outcome() == Some(MotorOutcome::Moved))
        .count();
    assert!(
        after_8 > 5,
        "moves after error:8: {after_8}; log:\n{}",
        m.log()
    );
    assert!(
        reports
            .iter()
            .all(|r| r.outcome() != Some(MotorOutcome::Alarm)),
        "error:8 is not an alarm"
    );
    assert!(m.log().contains("waited"), "{}", m.log());
    drop((rx, node));
    m.interrupt();
}

#[test]
fn jogs_near_the_travel_bounds_never_cross_them() {
    let sim = sim(Behaviour::Normal);
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000", "--bounds", "-3,3,-2,2.5"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    // North-east (plane y up = machine +Y) ten times, then south-west ten times.
    let mut rejected = 0;
    for seq in 0..20u64 {
        let action = if seq < 10 { 1 } else { 5 };
        tx.send(command_msg(seq, action)).unwrap();
        let r = next_report(&rx, &m);
        if r.outcome() == Some(MotorOutcome::Rejected) {
            assert_eq!(r.code, 15);
            rejected += 1;
        }
        let s = idle(&sim);
        // GRBL's positions are whole steps; the sim's sums of moves carry float error.
        let eps = 1e-6;
        assert!(
            (-3.0 - eps..=3.0 + eps).contains(&s[0]) && (-2.0 - eps..=2.5 + eps).contains(&s[1]),
            "{s:?}"
        );
    }
    let s = sim.snapshot().mpos;
    assert!(
        (s[0] + 3.0).abs() < 1e-6 && (s[1] + 2.0).abs() < 1e-6,
        "at the corner: {s:?}"
    );
    assert!(rejected >= 2, "{rejected}");
    drop((tx, rx, node));
    m.interrupt();
}

#[test]
fn homing_bounds_the_travel_by_the_machine_space() {
    let sim = sim_with(SimOptions {
        settings: Settings::fast()
            .with(22, 1.0)
            .with(24, 600.0)
            .with(25, 6000.0),
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000", "--home"]);
    assert_eq!(sim.counters().homings, 1);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    // Homed at X-1 (pull-off): East would leave the travel.
    tx.send(command_msg(0, 0)).unwrap();
    let r = next_report(&rx, &m);
    assert_eq!(
        (r.outcome(), r.code),
        (Some(MotorOutcome::Rejected), 15),
        "log:\n{}",
        m.log()
    );
    tx.send(command_msg(1, 4)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    let s = idle(&sim);
    assert!((s[0] + 1.0 + step_mm()).abs() < 2e-3, "{s:?}");
    drop((tx, rx, node));
    m.interrupt();
}

#[test]
fn a_thousand_jogs_in_a_row_never_overflow_nor_wait_for_the_planner() {
    let sim = sim(Behaviour::Normal);
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let (mut moved, mut busy) = (0, 0);
    for seq in 0..1000u64 {
        // East then West, so the stage stays near its start.
        tx.send(command_msg(seq, if seq % 2 == 0 { 0 } else { 4 }))
            .unwrap();
        match next_report(&rx, &m).outcome() {
            Some(MotorOutcome::Moved) => moved += 1,
            Some(MotorOutcome::Skipped) => busy += 1,
            other => panic!("{other:?}; log:\n{}", m.log()),
        }
    }
    let c = sim.counters();
    assert_eq!(moved + busy, 1000);
    assert_eq!(c.jogs_accepted, moved);
    assert_eq!((c.overflowed_bytes, c.held_lines), (0, 0), "{c:?}");
    assert!(c.max_planned <= 2, "{c:?}");
    tx.send(command_msg(1000, MotorCommand::STOP)).unwrap();
    let r = next_report(&rx, &m);
    assert!(stopped(&r));
    assert_stays_put(&sim, &r, &m);
    drop((tx, rx, node));
    m.interrupt();
}

/// The profiler's summary.json after SIGINT.
fn profile_summary(
    mut profiler: Child,
    out: &std::path::Path,
    log: &std::path::Path,
) -> serde_json::Value {
    signal(&profiler, libc::SIGINT);
    let status = wait_with_limit(&mut profiler, LONG);
    let text = std::fs::read_to_string(log).unwrap_or_default();
    assert!(status.success(), "profiler: {status}\n{text}");
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("summary.json: {e}\n{text}"));
    serde_json::from_str(&summary).expect("summary.json is JSON")
}

#[test]
fn on_a_one_block_planner_no_line_waits_and_the_watchdog_stop_shows_in_the_profiler() {
    // A firmware built with a 1-block planner ($I says [OPT:V,1,128]): two jogs in the
    // controller, pushq's usual number, would leave the second line waiting for room.
    let sim = sim_with(SimOptions {
        planner_blocks: 1,
        settings: Settings::fast().with(10, 3.0),
        ..SimOptions::default()
    });
    // 200 mm/min: a step takes ~440 ms, commands come every 40 ms.
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "200", "--deadline-ms", "200"]);
    let dir = tempfile::tempdir().unwrap();
    let (out, plog) = (dir.path().join("profile"), dir.path().join("profile.log"));
    let out_arg = out.display().to_string();
    let profiler = spawn_in_domain(
        "pushq-profile",
        &m.domain,
        &["--out", &out_arg, "--quiet"],
        &plog,
    );
    assert!(
        eventually(LONG, || std::fs::read_to_string(&plog)
            .unwrap_or_default()
            .contains("profiling")),
        "{}",
        std::fs::read_to_string(&plog).unwrap_or_default()
    );
    let node = m.domain().node("e2e-test").unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let publisher = publish(&m.domain, Duration::from_millis(40), &stop, |s| {
        if s % 2 == 0 { 0 } else { 4 }
    });
    let mut reports = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(6) {
        std::thread::sleep(Duration::from_millis(100));
        reports.extend(drain(&rx));
    }
    // Stopped right after a jog was accepted: most of its 440 ms are left when the
    // watchdog is due (a stage that finished its jog by itself would need no stop).
    let accepted = sim.counters().jogs_accepted;
    assert!(eventually(LONG, || sim.counters().jogs_accepted > accepted));
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    publisher.join().unwrap();
    let r = loop {
        let r = next_report(&rx, &m);
        reports.push(r);
        if stopped(&r) {
            break r;
        }
    };
    assert_eq!(r.stamps.motor_received, 0, "the watchdog's stop: {r:?}");
    assert_eq!(r.stop_escalation, 1, "a jog cancel was enough: {r:?}");
    assert!(
        r.stop_distance_mm < step_mm() && r.stop_ns < 300_000_000,
        "{r:?}"
    );
    assert_stays_put(&sim, &r, &m);
    let moved = reports
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Moved))
        .count();
    let busy = reports
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Skipped) && r.code > 0)
        .count();
    assert!(
        moved > 10 && busy > 10,
        "moved {moved}, busy {busy}; log:\n{}",
        m.log()
    );
    let c = sim.counters();
    assert_eq!(
        (c.held_lines, c.max_planned),
        (0, 1),
        "no line waited: {c:?}"
    );
    assert_eq!(c.overflowed_bytes, 0);

    let summary = profile_summary(profiler, &out, &plog);
    let stops = &summary["stops"];
    assert_eq!(stops["count"], 1, "{summary}");
    assert_eq!(stops["jog_cancel"], 1, "{summary}");
    let listed = &stops["list"][0];
    assert_eq!(listed["watchdog"], true, "{listed}");
    assert_eq!(listed["escalation"], "jog_cancel", "{listed}");
    let mm = listed["distance_mm"].as_f64().unwrap();
    assert!((mm - r.stop_distance_mm).abs() < 1e-9, "{listed} vs {r:?}");
    let ms = listed["time_ms"].as_f64().unwrap();
    assert!(
        (ms - r.stop_ns as f64 / 1e6).abs() < 1e-6,
        "{listed} vs {r:?}"
    );
    assert_eq!(summary["received"]["watchdog_stops"], 1, "{summary}");
    drop((rx, node));
    let domain = m.domain();
    m.interrupt();
    // The profiler's node made this domain's marker outlive the test otherwise.
    assert!(domain.leftovers().is_empty());
    domain.remove_marker().unwrap();
}

#[test]
fn a_watchdog_stop_while_a_line_waits_for_planner_room_is_escalated_and_verified() {
    // A 2-block planner holds pushq's two jogs. A second sender on the port (as pushq's
    // old ack-timeout stop was) fills it and leaves a line waiting for room: after the
    // jog cancel GRBL plans that line to the target it was parsed with.
    let sim = sim_with(SimOptions {
        planner_blocks: 2,
        settings: Settings::fast(),
        ..SimOptions::default()
    });
    // 60 mm/min: the one jog lasts ~2.2 s, far beyond the 200 ms watchdog.
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "60", "--deadline-ms", "200"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 0)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    let mut other = std::fs::OpenOptions::new()
        .write(true)
        .open(sim.path())
        .unwrap();
    use std::io::Write;
    other.write_all(b"$J=G91X1F60\n$J=G91X1F60\n").unwrap();
    assert!(
        eventually(LONG, || sim.counters().held_lines == 1),
        "{:?}",
        sim.counters()
    );
    let r = next_report(&rx, &m);
    assert!(stopped(&r), "{r:?}; log:\n{}", m.log());
    assert_eq!(r.stamps.motor_received, 0, "the watchdog's stop: {r:?}");
    assert_eq!(
        r.stop_escalation, 2,
        "the waiting line moved on: feed hold {r:?}"
    );
    assert!(r.stop_distance_mm < step_mm(), "within one step: {r:?}");
    assert!(r.stop_ns < 300_000_000, "{r:?}");
    let s = sim.snapshot();
    assert!(s.mpos[0] < step_mm(), "not driven to the old target: {s:?}");
    assert!((r.position_x_mm - s.mpos[0]).abs() < 2e-3, "{r:?} {s:?}");
    assert_stays_put(&sim, &r, &m);
    let c = sim.counters();
    assert!(c.jog_cancels >= 1 && c.feed_holds >= 1, "{c:?}");
    assert!(c.alarms.is_empty(), "{c:?}");
    assert!(m.log().contains("sending feed hold (!)"), "{}", m.log());
    drop((tx, rx, node, other));
    m.interrupt();
}

// ---- GRBL at the firmware's timing (issue 24) ----

/// The settings docs/hardware.md recommends: a step from rest fits a 40 ms frame.
fn recommended() -> Settings {
    Settings::stock()
        .with(110, 6000.0)
        .with(111, 6000.0)
        .with(120, 10_000.0)
        .with(121, 10_000.0)
        .with(10, 3.0)
        .with(1, 255.0)
}

/// `monotonic_ns` of an `Instant` (both are CLOCK_MONOTONIC).
fn instant_ns(t: Instant) -> u64 {
    let (now, ns) = (Instant::now(), monotonic_ns());
    if t <= now {
        ns - (now - t).as_nanos() as u64
    } else {
        ns + (t - now).as_nanos() as u64
    }
}

#[test]
fn a_moved_jog_is_completed_once_the_stage_is_seen_at_rest() {
    let sim = sim_with(SimOptions {
        settings: recommended(),
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let mut delays = Vec::new();
    for seq in 0..20u64 {
        let c = command_msg(seq, (seq % 8) as u8);
        tx.send(c).unwrap();
        let moved = next_any_report(&rx, &m);
        assert_eq!(
            moved.outcome(),
            Some(MotorOutcome::Moved),
            "log:\n{}",
            m.log()
        );
        let done = next_any_report(&rx, &m);
        assert_eq!(done.outcome(), Some(MotorOutcome::Completed), "{done:?}");
        assert_eq!(
            (done.frame_seq, done.command_seq, done.action),
            (c.frame_seq, c.command_seq, c.action)
        );
        assert_eq!(done.stamps.serial_written, moved.stamps.serial_written);
        let end = sim.counters().motion_end.expect("the motion ended");
        let end_ns = instant_ns(end);
        // Seen at rest after the steps really ended, and where they ended.
        assert!(done.stamps.acknowledged > end_ns, "{done:?}");
        let at = sim.snapshot().mpos;
        assert!((done.position_x_mm - at[0]).abs() < 2e-3, "{done:?} {at:?}");
        assert!((done.position_y_mm + at[1]).abs() < 2e-3, "{done:?} {at:?}");
        delays.push((done.stamps.acknowledged - end_ns) as f64 / 1e6);
        // At most one jog in flight, as the learner sends them.
        std::thread::sleep(Duration::from_millis(5));
    }
    delays.sort_by(f64::total_cmp);
    println!(
        "end of motion -> Completed: median {:.1} ms, max {:.1} ms",
        delays[delays.len() / 2],
        delays[delays.len() - 1]
    );
    // A 10 ms poll and a ~4.5 ms report at 115200 baud: well under a frame.
    assert!(delays[delays.len() - 1] < 40.0, "{delays:?}");
    drop((tx, rx, node));
    let log = m.interrupt();
    assert!(log.contains("completed 20,"), "{log}");
}

#[test]
fn a_stopped_jog_gets_no_completed() {
    let sim = sim_with(SimOptions {
        settings: recommended(),
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "60", "--deadline-ms", "60000"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 0)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    std::thread::sleep(Duration::from_millis(200));
    tx.send(command_msg(1, MotorCommand::STOP)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Stopped));
    std::thread::sleep(Duration::from_millis(500));
    let after: Vec<_> = drain(&rx);
    assert!(after.is_empty(), "nothing after the stop: {after:?}");
    drop((tx, rx, node));
    let log = m.interrupt();
    assert!(log.contains("completed 0, cut short 1"), "{log}");
}

/// How long the one-command-per-frame stream runs: `PUSHQ_MOTOR_STREAM_S` seconds, 10 by
/// default (CI); issue 24 asks for 60 (docs/hardware.md has that run's figures).
fn stream_duration() -> Duration {
    let s = std::env::var("PUSHQ_MOTOR_STREAM_S").map_or(10, |v| {
        v.parse()
            .expect("PUSHQ_MOTOR_STREAM_S: a whole number of seconds")
    });
    Duration::from_secs(s)
}

#[test]
fn one_command_per_frame_moves_nearly_all_at_the_recommended_settings() {
    let sim = sim_with(SimOptions {
        settings: recommended(),
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000"]);
    assert!(!m.log().contains("adapted"), "{}", m.log());
    let node = m.domain().node("e2e-test").unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let start = idle(&sim);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    // Any action after any other (reversals included), as a learner may choose.
    let publisher = publish(&m.domain, Duration::from_millis(40), &stop, |s| {
        ((s.wrapping_mul(2_654_435_761) >> 7) % 8) as u8
    });
    let mut reports = Vec::new();
    let t0 = Instant::now();
    let duration = stream_duration();
    while t0.elapsed() < duration {
        std::thread::sleep(Duration::from_millis(100));
        reports.extend(drain(&rx));
    }
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let sent = publisher.join().unwrap();
    let rate = sent as f64 / t0.elapsed().as_secs_f64();
    let end = idle(&sim);
    std::thread::sleep(Duration::from_millis(300));
    reports.extend(drain(&rx));
    let answers: Vec<_> = reports.iter().filter(|r| !r.is_completion()).collect();
    let moved: Vec<_> = answers
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Moved))
        .collect();
    let skipped = answers
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Skipped))
        .count();
    let completed = reports.iter().filter(|r| r.is_completion()).count();
    println!(
        "{:.0} s at {rate:.2} commands/s: {sent} sent, {} answered: {} moved, {skipped} \
         skipped, {completed} completed",
        duration.as_secs_f64(),
        answers.len(),
        moved.len()
    );
    assert_eq!(answers.len() as u64, sent, "every command answered");
    // A skip only for a controller holding pushq's maximum of jogs (the code is how
    // many the fresh status report showed), never for one with room.
    for r in answers
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Skipped))
    {
        assert!(r.code >= 2, "skipped with {} jogs queued: {r:?}", r.code);
    }
    assert_eq!(completed, moved.len(), "every moved jog completed");
    assert!(
        moved.len() * 100 >= answers.len() * 95,
        "{} of {} moved; log:\n{}",
        moved.len(),
        answers.len(),
        m.log()
    );
    // The final position is the sum of the moved jogs (no bounds here).
    let (mut x, mut y) = (0.0, 0.0);
    for r in &moved {
        let (dx, dy) = DIRECTIONS[r.action as usize];
        x += dx * step_mm();
        y -= dy * step_mm();
    }
    assert!(
        (end[0] - start[0] - x).abs() < 0.01 && (end[1] - start[1] - y).abs() < 0.01,
        "at {end:?} from {start:?}, the moved jogs sum to ({x:.3}, {y:.3})"
    );
    let c = sim.counters();
    assert_eq!((c.overflowed_bytes, c.held_lines), (0, 0), "{c:?}");
    drop((rx, node));
    m.interrupt();
}

#[test]
fn a_grbl_0_9_controller_is_refused_in_one_line_within_a_second() {
    // With the greeting (a board that resets on open) and without (one that does not).
    for (greeting, found) in [(true, "Grbl 0.9j"), (false, "<Idle,MPos:")] {
        let old = sim_with(SimOptions {
            behaviour: Behaviour::Grbl09,
            greeting_on_start: greeting,
            ..SimOptions::default()
        });
        let path = old.path().display().to_string();
        let t0 = Instant::now();
        let (ok, err) = run_to_exit(&["--port", &path]);
        let took = t0.elapsed();
        assert!(!ok);
        assert_one_error_line(&err, &path, "not GRBL 1.1");
        assert!(err.contains(found), "names what it found: {err}");
        let c = old.counters();
        assert_eq!(c.feed_holds, 1, "stopped first with `!`: {c:?}");
        assert!(c.lines.is_empty(), "nothing else sent: {c:?}");
        println!("greeting {greeting}: refused in {took:?} (process start to exit)");
        assert!(took < Duration::from_secs(2), "{took:?}");
    }
}

#[test]
fn after_a_limit_alarm_the_reset_follows_the_message_and_jogs_resume_within_a_second() {
    // 3 mm from the X+ switch, hard limits on.
    let sim = sim_with(SimOptions {
        settings: recommended().with(21, 1.0),
        start: [-3.0, -100.0, -100.0],
        ..SimOptions::default()
    });
    let m = Motor::with_sim(&sim, &["--deadline-ms", "60000", "--unlock-on-alarm"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    // East into the switch, then West, one command per frame.
    let mut seq = 0;
    // A full command queue (the motor waits out the alarm) is the motor's to report.
    while !sim.counters().alarms.contains(&1) {
        assert!(seq < 100, "no alarm; log:\n{}", m.log());
        let _ = tx.send(command_msg(seq, 0));
        seq += 1;
        std::thread::sleep(Duration::from_millis(40));
    }
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(4) {
        let _ = tx.send(command_msg(seq, 4));
        seq += 1;
        std::thread::sleep(Duration::from_millis(40));
        drain(&rx);
    }
    let c = sim.counters();
    assert!(!c.critical_messages_at.is_empty(), "{c:?}");
    assert_eq!(
        c.forgotten_resets, 0,
        "no reset before [MSG:Reset to continue]: {c:?}"
    );
    assert!(
        !c.errors.iter().any(|e| matches!(e, 8 | 9)),
        "a jog reached the locked controller: {:?}",
        c.errors
    );
    for msg in &c.critical_messages_at {
        let next = c.jogs_at.iter().find(|t| *t > msg).expect("jogging again");
        let gap = *next - *msg;
        println!("[MSG:Reset to continue] -> next jog accepted: {gap:?}");
        assert!(gap < Duration::from_secs(1), "{gap:?}; log:\n{}", m.log());
    }
    let s = sim.snapshot();
    assert!(
        s.physical[0] < -1.0 && s.state != MachineState::Alarm,
        "{s:?}"
    );
    drop((tx, rx, node));
    let log = m.interrupt();
    assert!(log.contains("ms after ALARM:1"), "{log}");
}

#[test]
fn sigint_while_waiting_for_idle_after_error_8_stops_the_stage_and_exits_at_once() {
    // Every jog runs in Run: the next jog line meets error:8 and the motor waits for Idle
    // while the first one runs (10 mm/min: ~9 s), up to the ack timeout and more.
    let sim = sim_with(SimOptions {
        settings: Settings::fast(),
        run_race_every: Some(1),
        ..SimOptions::default()
    });
    let mut m = Motor::with_sim(
        &sim,
        &[
            "--feed-mm-min",
            "10",
            "--deadline-ms",
            "60000",
            "--ack-timeout-ms",
            "10000",
        ],
    );
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    tx.send(command_msg(0, 0)).unwrap();
    assert_eq!(next_report(&rx, &m).outcome(), Some(MotorOutcome::Moved));
    assert_eq!(sim.snapshot().state, MachineState::Run);
    tx.send(command_msg(1, 4)).unwrap();
    assert!(
        eventually(LONG, || sim.counters().errors.contains(&8)),
        "{:?}",
        sim.counters()
    );
    // Well inside the wait for Idle.
    std::thread::sleep(Duration::from_millis(300));
    let t0 = Instant::now();
    signal(&m.child, libc::SIGINT);
    let status = wait_with_limit(&mut m.child, LONG);
    let took = t0.elapsed();
    let log = m.log();
    println!("SIGINT during the wait for Idle -> exit: {took:?}");
    assert!(status.success(), "exit {status}; log:\n{log}");
    assert!(took < Duration::from_secs(1), "{took:?}; log:\n{log}");
    assert!(log.contains("SIGINT/SIGTERM after"), "{log}");
    assert!(log.contains("stage stopped"), "{log}");
    // Stopped verifiably (the hold in Run, then a reset at rest), not left running.
    let s = sim.snapshot();
    assert_eq!(s.state, MachineState::Idle, "{s:?}; log:\n{log}");
    assert!(s.mpos[0] < step_mm() - 0.1, "cut short: {s:?}");
    let c = sim.counters();
    assert!(c.feed_holds >= 1, "{c:?}");
    assert!(c.alarms.is_empty(), "{c:?}");
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(sim.snapshot().mpos, s.mpos, "moved after the stop on exit");
    let reports = drain(&rx);
    assert!(
        reports.iter().any(|r| r.command_seq == 1
            && r.outcome() == Some(MotorOutcome::Rejected)
            && r.code == 8),
        "the refused jog is reported: {reports:?}"
    );
}

#[test]
fn the_watchdog_counts_from_the_end_of_motion_and_leaves_a_stage_at_rest_alone() {
    let sim = sim_with(SimOptions {
        settings: recommended(),
        ..SimOptions::default()
    });
    // 900 mm/min: a 2.197 mm step takes ~150 ms; with the learner's wait after it (120 ms here)
    // commands come ~290 ms apart, more than the 200 ms deadline, but never 200 ms after
    // an end of motion.
    let m = Motor::with_sim(&sim, &["--feed-mm-min", "900", "--deadline-ms", "200"]);
    let node = m.domain().node("e2e-test").unwrap();
    let tx = CommandSender::new(&node).unwrap();
    let rx = MotorReportReceiver::new(&node).unwrap();
    let start = idle(&sim);
    let mut sent_at = Vec::new();
    for seq in 0..8u64 {
        let action = if seq % 2 == 0 { 0 } else { 4 };
        sent_at.push(Instant::now());
        tx.send(command_msg(seq, action)).unwrap();
        let moved = next_any_report(&rx, &m);
        assert_eq!(
            moved.outcome(),
            Some(MotorOutcome::Moved),
            "{moved:?}; log:\n{}",
            m.log()
        );
        let done = next_any_report(&rx, &m);
        assert_eq!(
            done.outcome(),
            Some(MotorOutcome::Completed),
            "{done:?}; log:\n{}",
            m.log()
        );
        std::thread::sleep(Duration::from_millis(120));
    }
    let gaps: Vec<_> = sent_at.windows(2).map(|w| w[1] - w[0]).collect();
    println!("command gaps: {gaps:?}");
    assert!(
        gaps.iter().all(|g| *g > Duration::from_millis(200)),
        "{gaps:?}"
    );
    // At rest with no command for 5 deadlines: nothing to stop.
    std::thread::sleep(Duration::from_millis(1000));
    let after = drain(&rx);
    assert!(after.is_empty(), "no stop of a stage at rest: {after:?}");
    let c = sim.counters();
    assert_eq!(
        c.jog_cancels + c.jog_cancels_ignored + c.feed_holds,
        0,
        "{c:?}"
    );
    assert!(
        (idle(&sim)[0] - start[0]).abs() < 1e-3,
        "four steps each way"
    );
    let log = m.interrupt();
    assert!(!log.contains("no command for"), "{log}");
    assert!(
        log.contains("completed 8,") && log.contains("0 watchdog stops"),
        "{log}"
    );
}

/// Every numeric flag of pushq-motor and pushq-grbl-sim with `-1`, `0`, `inf`, `nan`,
/// `1e300` and `1e-300` (issue 25 item 5): never a panic (101); a refusal is exit 2 and
/// one line naming the flag and its range. A value in range meets the other arguments,
/// which end the run at once (a domain name that is not one, an unknown setting).
#[test]
fn numeric_flags_of_the_motor_and_the_grbl_sim_refuse_absurd_values_by_name() {
    let flags: [(&str, &[&str], &str); 13] = [
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--baud",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--step-mm",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--feed-mm-min",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--fps",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--deadline-ms",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--status-hz",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--ack-timeout-ms",
        ),
        (
            "pushq-motor",
            &["--dry-run", "--domain", "no.such"],
            "--bounds",
        ),
        ("pushq-grbl-sim", &["--set", "999=1"], "--error-every-jog"),
        ("pushq-grbl-sim", &["--set", "999=1"], "--delay-ok-ms"),
        ("pushq-grbl-sim", &["--set", "999=1"], "--run-race-every"),
        ("pushq-grbl-sim", &["--set", "999=1"], "--baud"),
        ("pushq-grbl-sim", &[], "--set"),
    ];
    let (mut refused, mut accepted) = (0, Vec::new());
    for (bin, before, flag) in flags {
        for value in ["-1", "0", "inf", "nan", "1e300", "1e-300"] {
            let mut args = before.to_vec();
            args.extend([flag, value]);
            let out = command(bin)
                .args(&args)
                .stdin(Stdio::null())
                .output()
                .unwrap();
            let (code, err) = (out.status.code(), stderr(&out));
            let what = format!("{bin} {}", args.join(" "));
            assert_ne!(code, Some(101), "{what}: panicked: {err}");
            assert_ne!(code, Some(0), "{what}: ran");
            assert_eq!(err.lines().count(), 1, "{what}: not one line: {err}");
            if err.contains(&format!("invalid value '{value}' for '{flag} ")) {
                assert_eq!(code, Some(2), "{what}: {err}");
                // --bounds names its form, the number flags their range.
                assert!(
                    err.contains(" from ") || err.contains("XMIN,XMAX,YMIN,YMAX"),
                    "{what}: no range in {err}"
                );
                refused += 1;
            } else {
                // In range (--status-hz 0: no polls), so the run went on and stopped at
                // the other argument.
                assert_eq!(
                    (flag, value),
                    ("--status-hz", "0"),
                    "{what}: accepted: {err}"
                );
                accepted.push(what);
            }
        }
    }
    println!("{refused} of 78 refused by name; in range: {accepted:#?}");
    assert_eq!(refused, 77);
}

#[test]
fn sigint_during_the_handshake_is_not_fatal_and_the_exit_says_why() {
    // A silent device: the handshake polls `?` through a board's 2.5 s boot window.
    let sim = sim_with(SimOptions {
        behaviour: Behaviour::Silent,
        ..SimOptions::default()
    });
    let domain = unique_domain("motor-hs");
    let port = sim.path().display().to_string();
    let mut m = Motor::start(&domain, &["--port", &port]);
    std::thread::sleep(Duration::from_millis(500));
    signal(&m.child, libc::SIGINT);
    let status = wait_with_limit(&mut m.child, LONG);
    let log = m.log();
    // Caught (exit code, not death by signal 2) and one error line naming the device.
    assert!(status.code().is_some(), "killed by {status}; log:\n{log}");
    assert_one_error_line(&log, &port, "no answer");
}
