//! The status window's figures: frame rate from `frame_seq`, newest balls and reward,
//! nearest-rank latency percentiles, and the line printed when nothing arrived.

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
    let s = w.finish();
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
    let s = w.finish();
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
    assert_eq!(w.finish().frames_per_s, Some(20.0));
}

#[test]
fn nothing_received() {
    let s = StatusWindow::default().finish();
    assert_eq!(
        s.to_string(),
        "- frames/s, no state, no stats, no frame->command latency (0 commands)"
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
    let line = w.finish().to_string();
    assert!(
        line.contains("avg reward - (first 250-step window)"),
        "{line}"
    );
}
