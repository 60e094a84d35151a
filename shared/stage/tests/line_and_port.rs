//! The line-protocol driver against a small line-protocol controller on a real
//! pseudo-terminal, and the port checks (missing device, regular file, FTDI timer).

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use pushq_stage::{MachineMove, MmPerMin, Outcome, Protocol, StageError, StageSpec};
use pushq_world::Millimetres;
use serialport::{SerialPort, TTYPort};

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Spec,
    Silent,
    Garbage,
}

/// A controller following the line protocol: moves within +-50 mm of the origin are
/// accepted, others refused; it records every request.
struct LineController {
    path: String,
    requests: Arc<Mutex<Vec<String>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _slave: TTYPort,
}

impl LineController {
    fn start(mode: Mode) -> LineController {
        let (mut master, slave) = TTYPort::pair().unwrap();
        master.set_timeout(Duration::from_millis(5)).unwrap();
        let path = slave.name().unwrap();
        let requests = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (requests, stop) = (Arc::clone(&requests), Arc::clone(&stop));
            std::thread::spawn(move || {
                let (mut line, mut pos) = (Vec::new(), [0.0f64; 2]);
                let mut buf = [0u8; 64];
                while !stop.load(Ordering::SeqCst) {
                    let n = master.read(&mut buf).unwrap_or(0);
                    for &b in &buf[..n] {
                        if b != b'\n' {
                            line.push(b);
                            continue;
                        }
                        let text = String::from_utf8_lossy(&line).trim_end().to_string();
                        line.clear();
                        requests.lock().unwrap().push(text.clone());
                        let answer = match mode {
                            Mode::Silent => continue,
                            Mode::Garbage => "@@#!~".to_string(),
                            Mode::Spec => answer(&text, &mut pos),
                        };
                        master
                            .write_all(format!("{answer}\r\n").as_bytes())
                            .unwrap();
                    }
                }
            })
        };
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

    fn spec(&self) -> StageSpec {
        StageSpec {
            feed: MmPerMin(1000.0),
            ack_timeout: Duration::from_millis(500),
            ..StageSpec::new(Some(self.path.clone().into()), Protocol::Line)
        }
    }
}

fn answer(text: &str, pos: &mut [f64; 2]) -> String {
    if text == "S" {
        return "OK".into();
    }
    let parts: Vec<&str> = text.split(' ').collect();
    match parts.as_slice() {
        ["M", dx, dy] => match (dx.parse::<f64>(), dy.parse::<f64>()) {
            (Ok(dx), Ok(dy)) => {
                let to = [pos[0] + dx, pos[1] + dy];
                if to.iter().any(|v| v.abs() > 50.0) {
                    "ERR out of travel".into()
                } else {
                    *pos = to;
                    "OK".into()
                }
            }
            _ => "ERR bad number".into(),
        },
        _ => "ERR unknown request".into(),
    }
}

impl Drop for LineController {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn mv(x: f64, y: f64) -> MachineMove {
    MachineMove {
        x: Millimetres(x),
        y: Millimetres(y),
    }
}

#[test]
fn line_protocol_moves_stops_and_reports_refusals() {
    let ctl = LineController::start(Mode::Spec);
    let mut stage = pushq_stage::open(&ctl.spec()).expect("handshake S -> OK");
    let ack = stage.jog(mv(1.4647, -1.4647)).unwrap();
    assert_eq!(ack.outcome, Outcome::Moved);
    assert!(ack.written_ns > 0 && ack.acknowledged_ns >= ack.written_ns);
    assert_eq!(
        stage.jog(mv(60.0, 0.0)).unwrap().outcome,
        Outcome::Rejected(0)
    );
    assert_eq!(stage.stop().unwrap().outcome, Outcome::Stopped);
    assert!(stage.position().is_none(), "open loop: no position");
    assert_eq!(
        ctl.requests(),
        ["S", "M 1.465 -1.465", "M 60.000 0.000", "S"]
    );
}

#[test]
fn line_protocol_silent_or_garbage_controller_is_a_clear_error() {
    let silent = LineController::start(Mode::Silent);
    let err = pushq_stage::open(&silent.spec()).err().expect("no answer");
    assert!(matches!(err, StageError::Timeout { .. }), "{err:?}");
    assert!(err.to_string().contains(&silent.path), "{err}");
    assert!(err.to_string().contains("OK or ERR"), "{err}");

    let garbage = LineController::start(Mode::Garbage);
    let err = pushq_stage::open(&garbage.spec()).err().expect("garbage");
    assert!(matches!(err, StageError::Unexpected { .. }), "{err:?}");
    assert!(err.to_string().contains("@@#!~"), "{err}");
}

fn open_error(path: &std::path::Path) -> String {
    let spec = StageSpec {
        feed: MmPerMin(1000.0),
        ack_timeout: Duration::from_millis(200),
        ..StageSpec::new(Some(path.to_path_buf()), Protocol::Grbl)
    };
    let err = pushq_stage::open(&spec).err().expect("must not open");
    assert!(matches!(err, StageError::Open { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains(&path.display().to_string()) && !msg.contains('\n'),
        "{msg}"
    );
    msg
}

#[test]
fn bad_ports_name_the_device_and_what_was_expected() {
    let dir = tempfile::tempdir().unwrap();
    let missing = open_error(&dir.path().join("ttyUSB9"));
    assert!(missing.contains("does not exist"), "{missing}");
    let file = dir.path().join("not-a-tty");
    std::fs::write(&file, b"").unwrap();
    assert!(open_error(&file).contains("regular file"));
    assert!(open_error(dir.path()).contains("directory"));
    // A character device that is no tty.
    let null = open_error(std::path::Path::new("/dev/null"));
    assert!(null.contains("not a tty"), "{null}");
}

#[test]
fn ftdi_latency_timer_is_found_through_symlinks() {
    let dir = tempfile::tempdir().unwrap();
    let dev = dir.path().join("ttyUSB3");
    std::fs::write(&dev, b"").unwrap();
    let link = dir.path().join("usb-FTDI_FT232R-if00-port0");
    std::os::unix::fs::symlink(&dev, &link).unwrap();
    let sysfs = dir.path().join("usb-serial");
    std::fs::create_dir_all(sysfs.join("ttyUSB3")).unwrap();
    std::fs::write(sysfs.join("ttyUSB3/latency_timer"), b"16\n").unwrap();
    let (file, timer) = pushq_stage::port::latency_timer(&link, &sysfs).expect("FTDI timer");
    assert_eq!(timer, Duration::from_millis(16));
    assert!(file.ends_with("ttyUSB3/latency_timer"));
    // Not an FTDI adapter: nothing to say.
    assert!(pushq_stage::port::latency_timer(&dev, &dir.path().join("none")).is_none());
}
