//! The online learner's collapse guard: a sustained fall below half the best is caught
//! after the documented number of windows, a healthy spread of windows never is.

use pushq_learning::{Collapse, CollapseGuard};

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
