//! The status window's figures: frame rate from `frame_seq`, newest balls and reward,
//! nearest-rank latency percentiles, the line printed when nothing arrived, and what it
//! says while a process is down.

use std::time::{Duration, Instant};

use pushq_launch::StatusWindow;
use pushq_messages::{
    LearningStats, MotorOutcome, MotorReport, Timestamps, TrackedBall, TrackedState,
};

fn state(seq: u64, balls: u32) -> TrackedState {
    let mut s = TrackedState::empty(seq, Timestamps::NONE);
    for id in 0..balls {
        s.push_ball(TrackedBall {
            id,
            ..Default::default()
        })
        .unwrap();
    }
    s
}

/// The report of a command published `latency` after its frame was captured (the
/// supervisor reads commands' stamps from their reports, never from pushq/command).
fn report(latency: Duration) -> MotorReport {
    let published = 1_000_000_000 + latency.as_nanos() as u64;
    let stamps = Timestamps {
        learner_published: published,
        motor_received: published,
        ..Timestamps::captured_at(1_000_000_000)
    };
    MotorReport::new(0, 0, stamps, MotorOutcome::DryRun)
}

#[test]
fn figures_of_one_interval() {
    let t0 = Instant::now();
    let mut w = StatusWindow::default();
    w.on_state(&state(10, 2), t0);
    w.on_state(&state(40, 3), t0 + Duration::from_secs(1));
    w.on_stats(&LearningStats {
        avg_reward: -0.25,
        window: 500,
        ..Default::default()
    });
    for ms in (1..=100).rev() {
        w.on_report(&report(Duration::from_millis(ms)));
    }
    // No learner stamp: a command, no latency.
    let unstamped = Timestamps {
        motor_received: 6,
        ..Timestamps::captured_at(5)
    };
    w.on_report(&MotorReport::new(0, 0, unstamped, MotorOutcome::DryRun));
    let s = w.finish(t0 + Duration::from_secs(1));
    assert_eq!(s.frames_per_s, Some(30.0));
    assert_eq!(s.balls, Some(3));
    assert_eq!(s.reward, Some((-0.25, 500)));
    assert_eq!(s.latency_p50, Some(Duration::from_millis(50)));
    assert_eq!(s.latency_p99, Some(Duration::from_millis(99)));
    assert_eq!(s.commands, 101);
    assert_eq!(
        s.to_string(),
        "30.0 frames/s, 3 balls tracked, avg reward -0.250 (window 500), \
         frame->command p50 50.00 ms p99 99.00 ms (101 commands), \
         no frame->ack latency (101 motor reports)"
    );

    // The next interval measures from the newest state and keeps balls and reward.
    w.on_state(&state(60, 3), t0 + Duration::from_secs(3));
    let s = w.finish(t0 + Duration::from_secs(3));
    assert_eq!(s.frames_per_s, Some(10.0));
    assert_eq!(s.reward, Some((-0.25, 500)));
    assert_eq!(s.latency_p50, None);
    assert_eq!(s.commands, 0);
}

#[test]
fn a_restarted_source_does_not_count_negative_frames() {
    let t0 = Instant::now();
    let mut w = StatusWindow::default();
    w.on_state(&state(500, 1), t0);
    w.on_state(&state(1, 1), t0 + Duration::from_secs(1));
    w.on_state(&state(21, 1), t0 + Duration::from_secs(2));
    assert_eq!(w.finish(t0).frames_per_s, Some(20.0));
}

#[test]
fn nothing_received() {
    let s = StatusWindow::default().finish(Instant::now());
    assert_eq!(
        s.to_string(),
        "no state, no stats, no frame->command latency (0 commands)"
    );
}

#[test]
fn a_reward_before_the_first_window_is_shown_as_unknown() {
    let mut w = StatusWindow::default();
    w.on_stats(&LearningStats {
        avg_reward: f64::NAN,
        window: 250,
        ..Default::default()
    });
    let line = w.finish(Instant::now()).to_string();
    assert!(
        line.contains("avg reward - (first 250-step window)"),
        "{line}"
    );
}

#[test]
fn without_new_states_no_ball_count_is_shown_and_a_down_process_is_named() {
    let t0 = Instant::now();
    let mut w = StatusWindow::default();
    w.on_state(&state(10, 10), t0);
    w.on_state(&state(60, 10), t0 + Duration::from_secs(2));
    w.on_stats(&LearningStats {
        avg_reward: 0.508,
        window: 250,
        ..Default::default()
    });
    assert!(
        w.finish(t0 + Duration::from_secs(2))
            .to_string()
            .starts_with(
                "25.0 frames/s, 10 balls tracked, avg reward 0.508 (window 250), no frame->command"
            )
    );
    // The tracker died: no state in the next interval, so no count of balls, and the
    // supervisor names the process that is down.
    let mut s = w.finish(t0 + Duration::from_millis(5200));
    assert_eq!((s.balls, s.frames_per_s), (None, None));
    s.down.push(pushq_launch::DownProcess {
        name: "tracker".into(),
        down_for: Duration::from_millis(2900),
        restart_in: Some(Duration::from_millis(1000)),
        restart: 4,
        max_restarts: 10,
    });
    assert_eq!(
        s.to_string(),
        "tracker down for 2.9 s (restart 4 of 10 in 1.0 s), no state for 3.2 s, \
         avg reward 0.508 (window 250), no frame->command latency (0 commands)"
    );
    s.down[0].restart_in = None;
    assert!(
        s.to_string()
            .starts_with("tracker down for 2.9 s (restart 4 of 10 starting), ")
    );

    // States in the interval, but none since the tracker died: no count either.
    w.on_state(&state(80, 10), t0 + Duration::from_millis(6000));
    let mut s = w.finish(t0 + Duration::from_millis(6500));
    assert_eq!(s.balls, Some(10));
    s.down.push(pushq_launch::DownProcess {
        name: "tracker".into(),
        down_for: Duration::from_millis(400),
        restart_in: None,
        restart: 5,
        max_restarts: 10,
    });
    assert!(
        s.to_string()
            .starts_with("tracker down for 0.4 s (restart 5 of 10 starting), no state for 0.5 s, "),
        "{s}"
    );
    // A process down whose outage the states outlived (not their source): counted.
    s.down[0].down_for = Duration::from_secs(3);
    assert!(s.to_string().contains(", 10 balls tracked, "), "{s}");
}

#[test]
fn commands_not_executed_or_unanswered_are_shown_when_there_are_any() {
    let mut w = StatusWindow::default();
    w.on_stats(&LearningStats {
        avg_reward: 0.508,
        window: 250,
        not_executed: 3,
        unanswered: 1,
        ..Default::default()
    });
    let line = w.finish(Instant::now()).to_string();
    assert!(
        line.contains(
            "avg reward 0.508 (window 250), 3 not executed, 1 unanswered, no frame->command"
        ),
        "{line}"
    );
    w.on_stats(&LearningStats {
        avg_reward: 0.5,
        window: 250,
        ..Default::default()
    });
    let line = w.finish(Instant::now()).to_string();
    assert!(
        !line.contains("executed") && !line.contains("unanswered"),
        "{line}"
    );
}
