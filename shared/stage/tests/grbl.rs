//! The GRBL driver against the GRBL 1.1 simulator over a real pseudo-terminal.

use std::time::Duration;

use pushq_grbl_sim::{Behaviour, GrblSim, MachineState, Settings, SimOptions};
use pushq_stage::{AxisMap, MmPerMin, Outcome, Protocol, Stage, StageError, StageSpec};
use pushq_world::{Action, Millimetres};

const STEP: Millimetres = Millimetres(1.4647);
const WAIT: Duration = Duration::from_secs(20);

fn sim(behaviour: Behaviour) -> GrblSim {
    // A well-tuned controller; the stock one has tests of its own.
    GrblSim::start(SimOptions {
        behaviour,
        settings: Settings::fast(),
        ..SimOptions::default()
    })
    .expect("pty pair")
}

fn spec(sim: &GrblSim, feed: f64, ack_ms: u64, unlock: bool) -> StageSpec {
    StageSpec {
        feed: MmPerMin(feed),
        ack_timeout: Duration::from_millis(ack_ms),
        unlock_on_alarm: unlock,
        ..StageSpec::new(Some(sim.path().to_path_buf()), Protocol::Grbl)
    }
}

fn open(sim: &GrblSim, feed: f64, unlock: bool) -> Box<dyn Stage> {
    pushq_stage::open(&spec(sim, feed, 2000, unlock)).expect("stage connects to the simulator")
}

/// The property of every stop pushq reports: the machine does not move afterwards
/// (no command is sent here for 300 ms).
fn assert_stays_put(sim: &GrblSim) {
    let at = sim.snapshot();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        sim.snapshot().mpos,
        at.mpos,
        "moved after a reported stop: {at:?}"
    );
}

fn idle(sim: &GrblSim) -> [f64; 3] {
    sim.wait_for(WAIT, |s| s.state == MachineState::Idle)
        .expect("simulator back to Idle")
        .mpos
}

#[test]
fn each_action_moves_the_machine_one_step_the_right_way() {
    let sim = sim(Behaviour::Normal);
    let mut stage = open(&sim, 6000.0, false);
    let axes = AxisMap::default();
    for action in Action::ALL {
        let before = idle(&sim);
        let mv = axes.action_move(action, STEP);
        let ack = stage.jog(mv).unwrap();
        assert_eq!(ack.outcome, Outcome::Moved, "{action}");
        assert!(ack.written_ns > 0 && ack.acknowledged_ns >= ack.written_ns);
        let after = idle(&sim);
        let d = action.direction();
        // Default axes: machine X = plane x, machine Y = -plane y.
        let want = [d.x * STEP.0, -d.y * STEP.0];
        for axis in 0..2 {
            let got = after[axis] - before[axis];
            assert!(
                (got - want[axis]).abs() < 2e-3,
                "{action}: axis {axis} moved {got}, expected {}",
                want[axis]
            );
        }
    }
    // The driver's position (from `?`) follows the simulator.
    stage.poll_status().unwrap();
    let p = stage.position().expect("GRBL reports MPos");
    let s = sim.snapshot();
    assert!((p.x.0 - s.mpos[0]).abs() < 2e-3 && (p.y.0 - s.mpos[1]).abs() < 2e-3);
    let c = sim.counters();
    assert_eq!(c.jogs_accepted, 8);
    let jogs: Vec<&String> = c.lines.iter().filter(|l| l.starts_with("$J=")).collect();
    assert_eq!(jogs.len(), 8);
    assert!(jogs.iter().all(|l| l.starts_with("$J=G91G21X")), "{jogs:?}");
    assert_eq!(c.overflowed_bytes, 0);
    assert!(c.max_rx_fill <= 80, "at most one line unacknowledged");
}

#[test]
fn stop_cancels_a_running_jog_and_waits_for_idle() {
    let sim = sim(Behaviour::Normal);
    // 60 mm/min: a 10 mm jog would run for 10 s.
    let mut stage = open(&sim, 60.0, false);
    let ack = stage.jog(AxisMap::default().to_machine(10.0, 0.0)).unwrap();
    assert_eq!(ack.outcome, Outcome::Moved);
    assert_eq!(sim.snapshot().state, MachineState::Jog);
    let stop = stage.stop().unwrap();
    assert_eq!(stop.outcome, Outcome::Stopped);
    assert!(stop.acknowledged_ns >= stop.written_ns);
    let s = sim.snapshot();
    assert_eq!(s.state, MachineState::Idle, "Idle when stop() returns");
    assert_eq!(s.planned_jogs, 0);
    assert_eq!(sim.counters().jog_cancels, 1);
    std::thread::sleep(Duration::from_millis(100));
    let later = sim.snapshot();
    assert_eq!(later.mpos, s.mpos, "no motion after the stop");
    assert!(s.mpos[0] < 10.0);
    // A stop while still is harmless: GRBL ignores 0x85 in Idle.
    assert_eq!(stage.stop().unwrap().outcome, Outcome::Stopped);
    assert_stays_put(&sim);
    assert_eq!(sim.counters().jog_cancels_ignored, 1);
}

#[test]
fn connecting_to_a_jogging_controller_cancels_the_jog() {
    let sim = sim(Behaviour::Normal);
    {
        let mut first = open(&sim, 60.0, false);
        first.jog(AxisMap::default().to_machine(10.0, 0.0)).unwrap();
        // Dropped without a stop, as after a crash.
    }
    assert_eq!(sim.snapshot().state, MachineState::Jog);
    let _second = open(&sim, 60.0, false);
    assert_eq!(sim.snapshot().state, MachineState::Idle);
    assert_eq!(sim.counters().jog_cancels, 1);
}

#[test]
fn alarm_is_reported_and_nothing_is_sent_without_unlock() {
    let sim = sim(Behaviour::Normal);
    let mut stage = open(&sim, 6000.0, false);
    let mv = AxisMap::default().action_move(Action::East, STEP);
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Moved);
    let at = idle(&sim);
    sim.trigger_alarm(1);
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Alarm(1));
    let lines = sim.counters().lines.len();
    for _ in 0..3 {
        let ack = stage.jog(mv).unwrap();
        assert_eq!(ack.outcome, Outcome::Alarm(1));
        assert_eq!(ack.written_ns, 0, "not sent while locked");
    }
    assert_eq!(sim.counters().lines.len(), lines);
    assert_eq!(sim.counters().unlocks, 0);
    assert_eq!(sim.snapshot().mpos, at);
    assert_eq!(sim.snapshot().state, MachineState::Alarm);
}

#[test]
fn alarm_with_unlock_recovers() {
    let sim = sim(Behaviour::Normal);
    let mut stage = open(&sim, 6000.0, true);
    let mv = AxisMap::default().action_move(Action::North, STEP);
    sim.trigger_alarm(2);
    // The command meeting the alarm reports it...
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Alarm(2));
    // ...the next one unlocks with $X and moves.
    let before = sim.snapshot().mpos;
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Moved);
    let after = idle(&sim);
    assert!((after[1] - before[1] - STEP.0).abs() < 2e-3);
    let c = sim.counters();
    assert_eq!(c.unlocks, 1);
    // ALARM:2 (soft limit) is critical: GRBL reads no line before a soft reset.
    assert_eq!(c.soft_resets, 1);
    assert!(c.lines.contains(&"$X".to_string()));
}

#[test]
fn a_non_critical_alarm_is_unlocked_without_a_reset() {
    let sim = sim(Behaviour::Normal);
    let mut stage = open(&sim, 6000.0, true);
    let mv = AxisMap::default().action_move(Action::SouthWest, STEP);
    // Homing fail: $X alone unlocks.
    sim.trigger_alarm(9);
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Alarm(9));
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Moved);
    let c = sim.counters();
    assert_eq!((c.unlocks, c.soft_resets), (1, 0));
}

#[test]
fn alarm_at_connect_is_unlocked_only_when_allowed() {
    let sim = sim(Behaviour::Normal);
    sim.trigger_alarm(3);
    let mut locked = open(&sim, 6000.0, false);
    let mv = AxisMap::default().action_move(Action::West, STEP);
    assert_eq!(locked.jog(mv).unwrap().outcome, Outcome::Alarm(3));
    drop(locked);
    let mut unlocked = open(&sim, 6000.0, true);
    assert_eq!(sim.counters().unlocks, 1);
    assert_eq!(unlocked.jog(mv).unwrap().outcome, Outcome::Moved);
}

#[test]
fn silent_controller_times_out_with_one_line() {
    let sim = sim(Behaviour::Silent);
    let err = match pushq_stage::open(&spec(&sim, 6000.0, 200, false)) {
        Err(e) => e,
        Ok(_) => panic!("a silent controller must not connect"),
    };
    assert!(matches!(err, StageError::Timeout { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(&sim.path().display().to_string()), "{msg}");
    assert!(msg.contains("no answer") && !msg.contains('\n'), "{msg}");
    // It did ask, more than once, through the boot window.
    assert!(sim.counters().status_queries >= 2);
}

#[test]
fn controller_going_silent_mid_run_times_out() {
    let sim = sim(Behaviour::Normal);
    let mut stage =
        pushq_stage::open(&spec(&sim, 6000.0, 300, false)).expect("connects while answering");
    sim.set_behaviour(Behaviour::Silent);
    let mv = AxisMap::default().action_move(Action::East, STEP);
    let err = stage.jog(mv).unwrap_err();
    assert!(matches!(err, StageError::Timeout { .. }), "{err:?}");
    assert!(err.to_string().contains("ok or error:N"), "{err}");
}

#[test]
fn delayed_ok_is_waited_for_within_the_timeout() {
    let sim = sim(Behaviour::DelayOk(Duration::from_millis(300)));
    let mut stage = open(&sim, 6000.0, false);
    let mv = AxisMap::default().action_move(Action::South, STEP);
    let ack = stage.jog(mv).unwrap();
    assert_eq!(ack.outcome, Outcome::Moved);
    assert!(ack.acknowledged_ns - ack.written_ns >= 250_000_000);
}

#[test]
fn garbage_is_a_clear_error() {
    let sim = sim(Behaviour::Garbage);
    let err = match pushq_stage::open(&spec(&sim, 6000.0, 500, false)) {
        Err(e) => e,
        Ok(_) => panic!("garbage must not pass for GRBL"),
    };
    assert!(matches!(err, StageError::Unexpected { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(&sim.path().display().to_string()), "{msg}");
    assert!(msg.contains("expected a GRBL status report"), "{msg}");
}

#[test]
fn an_error_that_means_not_understood_is_fatal() {
    let sim = sim(Behaviour::ErrorEveryJog(20));
    let mut stage = open(&sim, 6000.0, false);
    let err = stage
        .jog(AxisMap::default().action_move(Action::East, STEP))
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, StageError::Refused { code: 20, .. }),
        "{err:?}"
    );
    assert!(
        msg.contains("error:20") && msg.contains("$J=G91 G21"),
        "{msg}"
    );
}

#[test]
fn travel_exceeded_is_reported_and_the_run_continues() {
    let sim = sim(Behaviour::ErrorEveryJog(15));
    let mut stage = open(&sim, 6000.0, false);
    let mv = AxisMap::default().action_move(Action::East, STEP);
    for _ in 0..3 {
        assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Rejected(15));
    }
}

#[test]
fn error_9_without_an_alarm_is_a_refusal_not_an_alarm_and_the_run_continues() {
    // Issue 24: error:9 (G-code lock) was reported as Alarm(0), logged at DEBUG only.
    let sim = sim(Behaviour::ErrorEveryJog(9));
    let mut stage = open(&sim, 6000.0, false);
    let mv = AxisMap::default().action_move(Action::East, STEP);
    for _ in 0..3 {
        assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Rejected(9));
    }
    sim.set_behaviour(Behaviour::Normal);
    assert_eq!(stage.jog(mv).unwrap().outcome, Outcome::Moved);
}

#[test]
fn many_commands_never_overflow_the_receive_buffer_nor_wait_for_the_planner() {
    let sim = sim(Behaviour::Normal);
    let mut stage = open(&sim, 60_000.0, false);
    let axes = AxisMap::default();
    let (mut moved, mut busy) = (0, 0);
    let mut i = 0;
    while moved < 200 {
        let a = Action::ALL[i % 8];
        match stage.jog(axes.action_move(a, STEP)).unwrap().outcome {
            Outcome::Moved => {
                moved += 1;
                i += 1;
            }
            Outcome::Busy(n) => {
                assert_eq!(n as usize, pushq_stage::grbl::MAX_JOGS_IN_CONTROLLER);
                busy += 1;
                std::thread::sleep(Duration::from_millis(5));
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(stage.stop().unwrap().outcome, Outcome::Stopped);
    assert_stays_put(&sim);
    let c = sim.counters();
    assert_eq!(c.jogs_accepted, 200);
    assert_eq!(c.overflowed_bytes, 0);
    assert_eq!(c.held_lines, 0, "no jog line waited for planner room");
    assert!(
        c.max_planned <= pushq_stage::grbl::MAX_JOGS_IN_CONTROLLER,
        "{c:?}"
    );
    assert!(busy > 0, "jogs sent back to back meet a busy stage");
}

#[test]
fn a_stop_while_a_line_waits_for_planner_room_is_escalated_and_verified() {
    // A second writer on the port (as pushq's old ack-timeout stop left it) fills a
    // 2-block planner and leaves a third jog line waiting for room: GRBL plans that line
    // after the jog cancel, to the target it had before (X3).
    let sim = GrblSim::start(SimOptions {
        planner_blocks: 2,
        settings: Settings::fast(),
        ..SimOptions::default()
    })
    .expect("pty pair");
    let mut stage = open(&sim, 60.0, false);
    let mut other = std::fs::OpenOptions::new()
        .write(true)
        .open(sim.path())
        .unwrap();
    use std::io::Write;
    other
        .write_all(b"$J=G91X1F60\n$J=G91X1F60\n$J=G91X1F60\n")
        .unwrap();
    assert!(
        sim.wait_for(WAIT, |s| s.planned_jogs == 2 && s.mpos[0] > 0.05)
            .is_some()
    );
    let ack = stage.stop().unwrap();
    let stop = ack.stop.expect("a verified stop");
    assert_eq!(ack.outcome, Outcome::Stopped);
    assert_eq!(
        stop.escalation,
        pushq_stage::Escalation::FeedHold,
        "{stop:?}"
    );
    assert!(stop.distance_mm < STEP.0, "{stop:?}");
    assert!(stop.duration < Duration::from_millis(300), "{stop:?}");
    let at = sim.snapshot();
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(sim.snapshot().mpos, at.mpos, "stays put after the stop");
    assert!(at.mpos[0] < 1.5, "not driven to the old target X3: {at:?}");
    assert_eq!(sim.counters().held_lines, 1);
}

/// 20 stops at full feed (F4661, the issue's) at `$120 = 1500` and `10000`: each verified
/// by the jog cancel or a feed hold, never a reset in motion, never an alarm, within the
/// reach GRBL's segment buffer explains. Prints the figures docs/hardware.md tables
/// (`cargo test --release -p pushq-stage --test grbl stops_at_full_feed -- --nocapture`).
#[test]
fn stops_at_full_feed_respect_the_segment_latency() {
    let feed: f64 = 4661.0;
    for accel in [1500.0, 10_000.0] {
        let sim = GrblSim::start(SimOptions {
            settings: Settings::stock()
                .with(110, 5000.0)
                .with(111, 5000.0)
                .with(120, accel)
                .with(121, accel)
                .with(10, 3.0)
                .with(1, 255.0),
            ..SimOptions::default()
        })
        .expect("pty pair");
        let mut stage = open(&sim, feed, false);
        let (mut dist, mut time, mut worst) =
            (Vec::new(), Vec::new(), pushq_stage::Escalation::JogCancel);
        for round in 0..20 {
            let dx = if round % 2 == 0 { 20.0 } else { -20.0 };
            assert_eq!(
                stage
                    .jog(AxisMap::default().to_machine(dx, 0.0))
                    .unwrap()
                    .outcome,
                Outcome::Moved
            );
            sim.wait_for(WAIT, |s| s.feed_mm_min > feed - 1.0)
                .expect("at full feed");
            let ack = stage.stop().unwrap();
            let s = ack.stop.expect("a verified stop");
            assert!(s.escalation <= pushq_stage::Escalation::FeedHold, "{s:?}");
            assert_eq!(s.alarm, None, "{s:?}");
            assert_stays_put(&sim);
            worst = worst.max(s.escalation);
            dist.push(s.distance_mm);
            time.push(s.duration.as_secs_f64() * 1000.0);
        }
        let c = sim.counters();
        assert!(c.alarms.is_empty() && c.soft_resets == 0, "{c:?}");
        let v = feed / 60.0;
        let (lo, hi) = (
            v * 0.04 + v * v / (2.0 * accel),
            v * 0.05 + v * v / (2.0 * accel),
        );
        let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        println!(
            "$120={accel}: 20 stops at F{feed}: distance mean {:.3} max {:.3} mm (segments + \
             v²/2a: {lo:.3}-{hi:.3}), time mean {:.0} max {:.0} ms, worst {worst:?}",
            mean(&dist),
            max(&dist),
            mean(&time),
            max(&time),
        );
        assert!(max(&dist) < hi + 0.3, "{dist:?}");
    }
}
