//! The online learner's guards: a sustained fall of the windowed reward below half the best
//! is caught after the documented number of windows, a healthy spread of windows never is;
//! a table whose positive values are being zeroed is caught at the checkpoint that shows it.

use pushq_learning::{Collapse, CollapseGuard, QTable, Zeroing, ZeroingGuard, positive_share};
use pushq_world::Action;

#[test]
fn a_sustained_fall_is_caught_after_the_windows_and_its_end_too() {
    let mut g = CollapseGuard::new(0.5, 20, Some(0.6));
    // Healthy windows between 0.32 and 0.79, as the pipeline's status line shows.
    for k in 0..1000 {
        let r = 0.32 + 0.47 * ((k * 37 % 100) as f64 / 100.0);
        assert_eq!(g.push(r), Collapse::Steady, "window {k}");
    }
    // Then 0.000: caught on the 20th window, once.
    for k in 1..=19 {
        assert_eq!(g.push(0.0), Collapse::Steady, "low window {k}");
    }
    match g.push(0.0) {
        Collapse::Started { threshold, best } => {
            assert!((best - 0.79).abs() < 0.01, "{best}");
            assert!((threshold - best / 2.0).abs() < 1e-12);
        }
        other => panic!("expected the collapse, got {other:?}"),
    }
    assert!(g.is_collapsed());
    assert_eq!(g.push(0.0), Collapse::Steady);
    assert_eq!(g.push(0.5), Collapse::Ended);
    assert!(!g.is_collapsed());
}

#[test]
fn without_a_reference_the_first_window_is_the_best_so_far() {
    let mut g = CollapseGuard::new(0.5, 3, None);
    assert_eq!(g.push(0.0), Collapse::Steady);
    // An empty table learns from 0: nothing to fall from until a window is positive.
    for _ in 0..10 {
        assert_eq!(g.push(0.0), Collapse::Steady);
    }
    g.push(0.4);
    g.push(0.1);
    g.push(0.1);
    assert!(matches!(g.push(0.1), Collapse::Started { .. }));
}

/// A table of 1,000 states with `positive` of its 8,000 values at 0.5, the rest 0.
fn table(positive: usize) -> QTable {
    let mut t = QTable::zeros(1000);
    for i in 0..positive {
        t.set(
            pushq_learning::StateIndex((i / 8) as u32),
            Action::ALL[i % 8],
            0.5,
        );
    }
    t
}

#[test]
fn zeroing_a_tenth_of_the_positive_values_is_caught_once_and_its_end_too() {
    let mut g = ZeroingGuard::new(ZeroingGuard::DEFAULT_FRACTION);
    assert_eq!(g.push(&table(4000)), Zeroing::Steady, "the start");
    assert!((positive_share(&table(4000)) - 0.5).abs() < 1e-12);
    // Learning adds values, or zeroes fewer than a tenth of them: nothing to say.
    for n in [4100, 3900, 3601] {
        assert_eq!(g.push(&table(n)), Zeroing::Steady, "{n} positive");
    }
    match g.push(&table(3599)) {
        Zeroing::Started {
            share,
            threshold,
            at_start,
        } => {
            assert!((at_start - 0.5).abs() < 1e-12);
            assert!((threshold - 0.45).abs() < 1e-12);
            assert!((share - 3599.0 / 8000.0).abs() < 1e-12);
        }
        other => panic!("expected the loss, got {other:?}"),
    }
    assert_eq!(g.push(&table(2000)), Zeroing::Steady, "said once");
    assert!(matches!(g.push(&table(3700)), Zeroing::Ended { .. }));
}
