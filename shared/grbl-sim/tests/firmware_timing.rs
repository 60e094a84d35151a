//! The simulator keeps time like GRBL 1.1h on these points, each of which hid a pushq
//! defect from the tests before the simulator had it: the step segment buffer, the `$1`
//! idle delay, byte time on the serial line, `FS` as the firmware reports it, the alarm
//! message's real delay, and G-code motion in `Run`. Driven over the real pty, as a host
//! does; each test uses only what the simulator offered before, so each failed on it.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use pushq_grbl_sim::{GrblSim, MachineState, Settings, SimOptions};
use serialport::SerialPort;

const WAIT: Duration = Duration::from_secs(10);

fn start(settings: Settings) -> GrblSim {
    GrblSim::start(SimOptions {
        settings,
        greeting_on_start: false,
        ..SimOptions::default()
    })
    .expect("pty pair")
}

/// The host side: writes bytes, reads lines with the time each one was complete.
struct Host {
    port: Box<dyn SerialPort>,
    partial: Vec<u8>,
}

impl Host {
    fn open(sim: &GrblSim) -> Host {
        let port = serialport::new(sim.path().to_str().unwrap(), 115_200)
            .timeout(Duration::from_millis(1))
            .open()
            .expect("open the pty");
        Host {
            port,
            partial: Vec::new(),
        }
    }

    fn write(&mut self, bytes: &[u8]) -> Instant {
        self.port.write_all(bytes).unwrap();
        Instant::now()
    }

    /// The next complete line and when it was read, or `None` after `limit`.
    fn line(&mut self, limit: Duration) -> Option<(String, Instant)> {
        let start = Instant::now();
        let mut b = [0u8; 1];
        while start.elapsed() < limit {
            match self.port.read(&mut b) {
                Ok(1) if b[0] == b'\n' => {
                    let t = String::from_utf8_lossy(&self.partial).trim().to_string();
                    self.partial.clear();
                    return Some((t, Instant::now()));
                }
                Ok(1) => self.partial.push(b[0]),
                _ => {}
            }
        }
        None
    }

    /// Reads until a line starting with `prefix`.
    fn until(&mut self, prefix: &str) -> (String, Instant) {
        loop {
            let (l, t) = self.line(WAIT).unwrap_or_else(|| panic!("no {prefix:?}"));
            if l.starts_with(prefix) {
                return (l, t);
            }
        }
    }

    fn status(&mut self) -> String {
        self.write(b"?");
        self.until("<").0
    }
}

fn field<'a>(status: &'a str, key: &str) -> &'a str {
    status
        .trim_matches(['<', '>'])
        .split('|')
        .find_map(|f| f.strip_prefix(key))
        .unwrap_or_else(|| panic!("{key} in {status}"))
}

#[test]
fn a_jog_cancel_runs_the_prepared_segments_before_decelerating() {
    // The first rig's settings: 4661 mm/min (77.7 mm/s) at 1500 mm/s².
    let sim = start(Settings::stock().with(110, 5000.0).with(120, 1500.0));
    let mut host = Host::open(&sim);
    host.write(b"$J=G91X40F4661\n");
    host.until("ok");
    sim.wait_for(WAIT, |s| s.feed_mm_min > 4600.0)
        .expect("at full feed");
    let at = sim.snapshot().mpos[0];
    host.write(&[0x85]);
    let end = sim
        .wait_for(WAIT, |s| s.state == MachineState::Idle)
        .unwrap()
        .mpos[0];
    let v: f64 = 4661.0 / 60.0;
    let decel = v * v / (2.0 * 1500.0);
    // 4-5 segments of 10 ms are prepared at any time: 31-39 mm/s·s of latency.
    let d = end - at;
    assert!(
        d > decel + v * 0.03 && d < decel + v * 0.06,
        "stopped {d:.3} mm after the cancel; deceleration alone is {decel:.3} mm"
    );
}

#[test]
fn the_stepper_idle_delay_stalls_the_main_loop_when_motion_ends() {
    for (lock_ms, stalled) in [(25.0, true), (255.0, false)] {
        let sim = start(Settings::fast().with(1, lock_ms));
        let mut host = Host::open(&sim);
        host.write(b"$J=G91X2F6000\n");
        host.until("ok");
        // The moment the steps end (polled every 0.2 ms), ask for the parser state.
        let start = Instant::now();
        while sim.snapshot().mpos[0] < 2.0 - 1e-9 {
            assert!(start.elapsed() < WAIT);
            std::thread::sleep(Duration::from_micros(200));
        }
        let sent = host.write(b"$G\n");
        let (_, ok) = host.until("ok");
        let took = ok - sent;
        if stalled {
            assert!(
                took > Duration::from_millis(15),
                "$1={lock_ms}: `ok` {took:?} after the end of motion, expected the ~25 ms stall"
            );
        } else {
            assert!(took < Duration::from_millis(12), "$1=255: {took:?}");
        }
    }
}

#[test]
fn answers_take_byte_time_at_the_baud_rate() {
    let sim = start(Settings::stock());
    let mut host = Host::open(&sim);
    let sent = host.write(b"$$\n");
    let mut bytes = 0;
    let done = loop {
        let (l, t) = host.line(WAIT).expect("the settings");
        bytes += l.len() + 2;
        if l == "ok" {
            break t;
        }
    };
    // 10 bits a byte at 115200 baud, the line in as well as the answer out.
    let wire = Duration::from_secs_f64((bytes + 4) as f64 * 10.0 / 115_200.0);
    assert!(
        done - sent >= wire,
        "{bytes} bytes answered in {:?}, faster than the wire's {wire:?}",
        done - sent
    );
    let sent = host.write(b"?");
    let (status, t) = host.until("<");
    let wire = Duration::from_secs_f64((status.len() + 3) as f64 * 10.0 / 115_200.0);
    assert!(t - sent >= wire, "{status}: {:?} < {wire:?}", t - sent);
}

#[test]
fn fs_reads_zero_while_the_last_prepared_segments_still_move() {
    let sim = start(Settings::stock().with(120, 1000.0));
    let mut host = Host::open(&sim);
    // 2 mm at 500 mm/min: 250 ms, of which the last 40-50 ms are prepared early.
    host.write(b"$J=G91X2F500\n");
    host.until("ok");
    let mut zero_while_moving = None;
    let start = Instant::now();
    loop {
        let s = host.status();
        if s.starts_with("<Idle") || start.elapsed() > WAIT {
            break;
        }
        let x: f64 = field(&s, "MPos:")
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        // Near the end (not at the start, where a jog is still at rest).
        if field(&s, "FS:").starts_with("0,") && x > 1.0 && x < 2.0 - 0.01 {
            zero_while_moving = Some(s.clone());
        }
    }
    assert!(
        zero_while_moving.is_some(),
        "no report with FS:0 short of the target while jogging"
    );
}

#[test]
fn the_alarm_message_comes_524_to_552_ms_after_the_alarm() {
    let sim = start(Settings::stock());
    let mut host = Host::open(&sim);
    host.write(b"?");
    host.until("<");
    sim.trigger_alarm(1);
    let (_, alarm) = host.until("ALARM:1");
    let (_, msg) = host.until("[MSG:Reset to continue]");
    let gap = msg - alarm;
    // The message's own 25 bytes take 2.2 ms on the wire.
    assert!(
        gap >= Duration::from_millis(520) && gap <= Duration::from_millis(560),
        "{gap:?}"
    );
}

#[test]
fn gcode_motion_runs_in_run_where_a_jog_is_refused() {
    let sim = start(Settings::fast());
    let mut host = Host::open(&sim);
    host.write(b"G91 G1 X20 F300\n");
    assert_eq!(host.line(WAIT).unwrap().0, "ok");
    assert!(host.status().starts_with("<Run|"));
    assert_eq!(sim.snapshot().state, MachineState::Run);
    host.write(b"$J=G91X1F300\n");
    assert_eq!(host.line(WAIT).unwrap().0, "error:8");
    // A jog cancel is ignored in Run; a feed hold stops it.
    host.write(&[0x85]);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(sim.snapshot().state, MachineState::Run);
    host.write(b"!");
    let held = sim.wait_for(WAIT, |s| {
        s.state == MachineState::Hold && s.feed_mm_min == 0.0
    });
    assert!(held.is_some(), "{:?}", sim.snapshot());
}
