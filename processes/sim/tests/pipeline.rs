//! Runs the real `pushq-sim` binary in unique domains and plays tracker + learner
//! from the test: frames and truth flow, commands move the tool, signals end it
//! cleanly, a second sim is refused.

use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use pushq_messages::iceoryx2::prelude::*;
use pushq_messages::*;
use pushq_world::{Action, WorldConfig};

const SIM: &str = env!("CARGO_BIN_EXE_pushq-sim");
const WIDTH: u32 = 192;
const HEIGHT: u32 = 144;
/// Only guards against hanging forever; no assertion depends on it.
const PATIENCE: Duration = Duration::from_secs(60);

fn unique_domain(tag: &str) -> Domain {
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    Domain::from_name(&format!("sim{}-{n}-{tag}", std::process::id())).unwrap()
}

fn spawn_sim(domain: &Domain, extra: &[&str]) -> Child {
    Command::new(SIM)
        .args([
            "--domain",
            domain.name(),
            "--width",
            "192",
            "--height",
            "144",
        ])
        .args(["--objects", "3", "--seed", "11"])
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: plain kill(2) on a child we spawned and have not reaped yet.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, sig) }, 0);
}

fn wait_exit(mut child: Child) -> (std::process::ExitStatus, String) {
    let out = std::mem::take(&mut child.stderr);
    let status = child.wait().unwrap();
    let mut text = String::new();
    if let Some(mut e) = out {
        use std::io::Read;
        e.read_to_string(&mut text).unwrap();
    }
    (status, text)
}

fn assert_clean(domain: &Domain) {
    assert_eq!(domain.leftovers(), Vec::<std::path::PathBuf>::new());
    domain.remove_marker().unwrap();
}

/// The test's side of the pipeline: reads frames and truth, answers with commands.
struct Driver {
    frames: FrameReceiver,
    truth: TruthReceiver,
    commands: CommandSender,
    ws: WaitSet<ipc::Service>,
    command_seq: u64,
}

/// What the driver saw of one frame.
struct Seen {
    seq: u64,
    truth: GroundTruth,
    tool_pixel: u8,
    mean: f64,
}

impl Driver {
    fn new(node: &Node<ipc::Service>) -> Driver {
        Driver {
            frames: FrameReceiver::new(node).unwrap(),
            truth: TruthReceiver::new(node).unwrap(),
            commands: CommandSender::new(node).unwrap(),
            ws: waitset().unwrap(),
            command_seq: 0,
        }
    }

    /// Waits for the next frame and the truth with the same seq.
    fn next(&self) -> Seen {
        let start = Instant::now();
        let guard = self.frames.attach(&self.ws).unwrap();
        let truth_guard = self.truth.attach(&self.ws).unwrap();
        let mut frame: Option<(u64, Vec<u8>)> = None;
        let mut truths = Vec::new();
        loop {
            assert!(start.elapsed() < PATIENCE, "no frame from pushq-sim");
            self.ws
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&guard)
                            && let Some(f) = self.frames.latest().unwrap()
                        {
                            assert_eq!(f.header().width, WIDTH);
                            assert_eq!(f.header().height, HEIGHT);
                            assert_ne!(f.header().stamps.captured, 0);
                            frame = Some((f.header().seq, f.pixels().to_vec()));
                        }
                        if id.has_event_from(&truth_guard) {
                            self.truth.drain(|t| truths.push(*t)).unwrap();
                        }
                        CallbackProgression::Continue
                    },
                    Duration::from_secs(1),
                )
                .unwrap();
            if let Some((seq, pixels)) = &frame
                && let Some(t) = truths.iter().find(|t| t.frame_seq == *seq)
            {
                let (u, v) = (t.tool_px[0].round() as usize, t.tool_px[1].round() as usize);
                let mean = pixels.iter().map(|p| *p as f64).sum::<f64>() / pixels.len() as f64;
                return Seen {
                    seq: *seq,
                    truth: *t,
                    tool_pixel: pixels[v * WIDTH as usize + u],
                    mean,
                };
            }
        }
    }

    fn answer(&mut self, seen: &Seen, action: Action) {
        let cmd = MotorCommand::new(seen.seq, self.command_seq, seen.truth.stamps, Some(action));
        self.command_seq += 1;
        self.commands.send(cmd).unwrap();
    }
}

#[test]
fn lockstep_frames_flow_commands_move_the_tool_and_sigint_exits_cleanly() {
    let domain = unique_domain("lock");
    let step = WorldConfig::default().step.get();
    // Subscribers first, so frame 0 is not missed; a long timeout so that no frame is
    // republished while the test answers (only a hang would make it matter).
    let node = domain.node("test-driver").unwrap();
    let mut driver = Driver::new(&node);
    let sim = spawn_sim(
        &domain,
        &["--pace", "lockstep", "--command-timeout-ms", "20000"],
    );

    let first = driver.next();
    assert_eq!(first.seq, 0);
    // Head for the far side so no wall stops the tool.
    let (action, dir) = if first.truth.tool_mm[0] < WorldConfig::default().width.get() / 2.0 {
        (Action::East, 1.0)
    } else {
        (Action::West, -1.0)
    };
    let mut seen = vec![first];
    for k in 0..12u64 {
        driver.answer(seen.last().unwrap(), action);
        let next = driver.next();
        assert_eq!(next.seq, k + 1, "lock-step: one frame per command");
        seen.push(next);
    }
    for s in &seen {
        // The realistic camera: background 128 in the centre, up to 30 % darker at the corners.
        assert!(s.mean > 90.0, "background around 115, got mean {}", s.mean);
        assert!(
            (s.tool_pixel as f64) < s.mean - 60.0,
            "frame {}: tool pixel {} not darker than mean {}",
            s.seq,
            s.tool_pixel,
            s.mean
        );
        assert_eq!(s.truth.ball_count, 3);
    }
    // The first move only takes up the dead zone (all of it when the dead zone is one
    // step, the default since f2a132f); after it every command drags the tool by exactly
    // one step.
    let x: Vec<f64> = seen.iter().map(|s| s.truth.tool_mm[0]).collect();
    assert!(dir * (x[1] - x[0]) >= 0.0);
    for k in 2..x.len() {
        let dx = x[k] - x[k - 1];
        assert!(
            (dx - dir * step).abs() < 1e-6,
            "frame {k}: tool moved {dx}, step {step}"
        );
        assert_eq!(seen[k].truth.tool_mm[1], seen[0].truth.tool_mm[1]);
    }

    signal(&sim, libc::SIGINT);
    let (status, stderr) = wait_exit(sim);
    assert!(status.success(), "pushq-sim exit {status:?}: {stderr}");
    drop(driver);
    drop(node);
    assert_clean(&domain);
}

#[test]
fn frames_limit_stops_lockstep_after_the_last_answer_and_realtime_by_itself() {
    let domain = unique_domain("limit");
    {
        let node = domain.node("test-driver").unwrap();
        let mut driver = Driver::new(&node);
        let sim = spawn_sim(
            &domain,
            &[
                "--pace",
                "lockstep",
                "--command-timeout-ms",
                "20000",
                "--frames",
                "4",
            ],
        );
        for k in 0..4 {
            let s = driver.next();
            assert_eq!(s.seq, k);
            driver.answer(&s, Action::South);
        }
        let (status, stderr) = wait_exit(sim);
        assert!(status.success(), "pushq-sim exit {status:?}: {stderr}");
        assert!(
            driver.frames.latest().unwrap().is_none(),
            "no frame after the 4th"
        );
    }
    assert_clean(&domain);

    // Real time needs nobody listening.
    let sim = spawn_sim(
        &domain,
        &["--pace", "realtime", "--fps", "50", "--frames", "3"],
    );
    let (status, stderr) = wait_exit(sim);
    assert!(status.success(), "pushq-sim exit {status:?}: {stderr}");
    assert_clean(&domain);
}

/// Reports until `n` came (or, with `n` = 0, whatever is queued), by `command_seq`.
/// Read while the sim runs: samples not yet received when their publisher exits are gone.
fn reports_of(reports: &MotorReportReceiver, n: usize) -> Vec<MotorReport> {
    let mut got = Vec::new();
    let start = Instant::now();
    loop {
        reports.drain(|r| got.push(*r)).unwrap();
        if got.len() >= n {
            break;
        }
        assert!(start.elapsed() < PATIENCE, "only {} reports", got.len());
        std::thread::sleep(Duration::from_millis(5));
    }
    got.sort_by_key(|r| r.command_seq);
    got
}

#[test]
fn the_sim_reports_every_command_as_the_motor_would_unless_told_not_to() {
    let domain = unique_domain("report");
    {
        let node = domain.node("test-driver").unwrap();
        let mut driver = Driver::new(&node);
        let reports = MotorReportReceiver::new(&node).unwrap();
        let sim = spawn_sim(
            &domain,
            &["--pace", "lockstep", "--command-timeout-ms", "20000"],
        );
        let f0 = driver.next();
        driver.answer(&f0, Action::South);
        let f1 = driver.next();
        // A command for a frame the sim is not waiting for: reported as skipped.
        let stale = MotorCommand::new(99, driver.command_seq, f0.truth.stamps, None);
        driver.command_seq += 1;
        driver.commands.send(stale).unwrap();
        let stop = MotorCommand::new(f1.seq, driver.command_seq, f1.truth.stamps, None);
        driver.command_seq += 1;
        driver.commands.send(stop).unwrap();
        let f2 = driver.next();
        driver.answer(&f2, Action::North);
        let got = reports_of(&reports, 6);
        signal(&sim, libc::SIGINT);
        let (status, stderr) = wait_exit(sim);
        assert!(status.success(), "pushq-sim exit {status:?}: {stderr}");

        let summary: Vec<_> = got
            .iter()
            .map(|r| (r.command_seq, r.frame_seq, r.outcome()))
            .collect();
        assert_eq!(
            summary,
            [
                // The instant stage ends a move's motion as it makes it.
                (0, 0, Some(MotorOutcome::Moved)),
                (0, 0, Some(MotorOutcome::Completed)),
                (1, 99, Some(MotorOutcome::Skipped)),
                (2, 1, Some(MotorOutcome::Stopped)),
                (3, 2, Some(MotorOutcome::Moved)),
                (3, 2, Some(MotorOutcome::Completed)),
            ]
        );
        for r in &got {
            let s = r.stamps;
            assert_ne!(s.captured, 0);
            assert!(s.motor_received >= s.captured, "{s:?}");
            if r.outcome() == Some(MotorOutcome::Skipped) {
                assert_eq!((s.serial_written, s.acknowledged), (0, 0));
            } else {
                // The simulated motor is instantaneous.
                assert_eq!(s.serial_written, s.motor_received);
                assert_eq!(s.acknowledged, s.motor_received);
            }
        }
        // The position is the magnet's after the move: what the next frame shows.
        assert_eq!(
            [got[0].position_x_mm, got[0].position_y_mm],
            f1.truth.magnet_mm
        );
        assert_eq!(
            [got[2].position_x_mm, got[2].position_y_mm],
            f2.truth.magnet_mm
        );
    }
    assert_clean(&domain);

    {
        let node = domain.node("test-driver").unwrap();
        let mut driver = Driver::new(&node);
        let reports = MotorReportReceiver::new(&node).unwrap();
        let sim = spawn_sim(
            &domain,
            &[
                "--pace",
                "lockstep",
                "--command-timeout-ms",
                "20000",
                "--no-motor-report",
            ],
        );
        let f0 = driver.next();
        driver.answer(&f0, Action::East);
        // Frame 1 is rendered after the answer was applied: a report would be out by now,
        // and the sim is still running (waiting for frame 1's answer).
        driver.next();
        let queued = reports_of(&reports, 0);
        signal(&sim, libc::SIGINT);
        let (status, stderr) = wait_exit(sim);
        assert!(status.success(), "pushq-sim exit {status:?}: {stderr}");
        assert!(queued.is_empty(), "--no-motor-report: {queued:?}");
    }
    assert_clean(&domain);
}

#[test]
fn a_second_sim_in_the_same_domain_fails_with_one_line_and_sigterm_exits_cleanly() {
    let domain = unique_domain("twice");
    let node = domain.node("test-driver").unwrap();
    let driver = Driver::new(&node);
    let first = spawn_sim(&domain, &["--pace", "realtime", "--fps", "25"]);
    // A frame means the sim is in its loop, with its signal handlers installed.
    driver.next();

    let second = Command::new(SIM)
        .args([
            "--domain",
            domain.name(),
            "--width",
            "192",
            "--height",
            "144",
        ])
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    assert!(!second.status.success());
    let stderr = String::from_utf8(second.stderr).unwrap();
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line expected, got: {stderr}");
    assert!(
        lines[0].contains("pushq/frames") && lines[0].contains("publisher"),
        "{stderr}"
    );

    signal(&first, libc::SIGTERM);
    let (status, stderr) = wait_exit(first);
    drop(driver);
    drop(node);
    assert!(
        status.success(),
        "first pushq-sim exit {status:?}: {stderr}"
    );
    assert_clean(&domain);
}

/// Runs the sim with `args`, which it must refuse: a usage or run error (exit 1 or 2)
/// and one line on stderr, which is returned.
fn refused(args: &[&str]) -> String {
    let out = Command::new(SIM)
        .args(args)
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    assert!(
        matches!(out.status.code(), Some(1 | 2)),
        "{args:?}: {out:?}"
    );
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
    stderr
}

#[test]
fn bad_arguments_fail_with_one_line() {
    let e = refused(&["--domain", "no.dots", "--frames", "1"]);
    assert!(e.contains("no.dots"), "{e}");
    let e = refused(&["--domain", "x", "--objects", "65", "--frames", "1"]);
    assert!(e.contains("--objects") && e.contains("0 to 64"), "{e}");
}

#[test]
fn a_late_camera_shows_the_stage_late_and_a_late_command_reaches_it_late() {
    const CAMERA_MS: u64 = 200;
    const COMMAND_MS: u64 = 100;
    let domain = unique_domain("latency");
    {
        let node = domain.node("test-driver").unwrap();
        let mut driver = Driver::new(&node);
        let reports = MotorReportReceiver::new(&node).unwrap();
        let sim = spawn_sim(
            &domain,
            &[
                "--pace",
                "realtime",
                "--stage",
                "instant",
                "--camera-latency-ms",
                &CAMERA_MS.to_string(),
                "--command-latency-ms",
                &COMMAND_MS.to_string(),
            ],
        );
        // Past the camera's latency, so the frames show a world that has existed.
        let mut f0 = driver.next();
        while driver.next().seq < f0.seq + 10 {}
        f0 = driver.next();
        let action = if f0.truth.magnet_mm[0] < 70.0 {
            Action::East
        } else {
            Action::West
        };
        driver.answer(&f0, action);
        let got = reports_of(&reports, 2);
        let ack = got[0].stamps.acknowledged;
        let mut seen = Vec::new();
        loop {
            let s = driver.next();
            let captured = s.truth.stamps.captured;
            seen.push((captured, s.truth.magnet_mm));
            if captured > ack + 2 * CAMERA_MS * 1_000_000 {
                break;
            }
        }
        signal(&sim, libc::SIGINT);
        let (status, stderr) = wait_exit(sim);
        assert!(status.success(), "pushq-sim exit {status:?}: {stderr}");

        let outcomes: Vec<_> = got.iter().map(|r| r.outcome()).collect();
        assert_eq!(
            outcomes,
            [Some(MotorOutcome::Moved), Some(MotorOutcome::Completed)]
        );
        let s = got[0].stamps;
        assert!(
            s.acknowledged >= s.motor_received + COMMAND_MS * 1_000_000,
            "the command reached the stage {} ms after it was received",
            (s.acknowledged - s.motor_received) as f64 / 1e6
        );
        let moved_to = [got[0].position_x_mm, got[0].position_y_mm];
        assert_ne!(moved_to, f0.truth.magnet_mm);
        let shown_ms = |c: u64| (c as f64 - ack as f64) / 1e6;
        for (captured, magnet) in &seen {
            if *captured < ack + CAMERA_MS * 1_000_000 {
                assert_eq!(
                    *magnet,
                    f0.truth.magnet_mm,
                    "a frame captured {} ms after the move shows it",
                    shown_ms(*captured)
                );
            }
        }
        let first = seen.iter().find(|(_, m)| *m == moved_to);
        let Some((captured, _)) = first else {
            panic!("no frame shows the move: {seen:?}");
        };
        assert!(
            shown_ms(*captured) >= CAMERA_MS as f64,
            "{}",
            shown_ms(*captured)
        );
    }
    assert_clean(&domain);
}

#[test]
fn latencies_need_real_time_and_a_summary_that_measured_the_motor() {
    let run = |extra: &[&str]| {
        let mut args = vec!["--domain", "latency-refused", "--frames", "1"];
        args.extend_from_slice(extra);
        refused(&args)
    };
    let e = run(&["--pace", "lockstep", "--camera-latency-ms", "40"]);
    assert!(e.contains("need --pace realtime"), "{e}");
    let e = run(&["--camera-latency-ms", "2001"]);
    assert!(
        e.contains("--camera-latency-ms") && e.contains("0 to 2000"),
        "{e}"
    );
    let e = run(&["--latency-from", "/nonexistent/summary.json"]);
    assert!(e.contains("/nonexistent/summary.json"), "{e}");
}
