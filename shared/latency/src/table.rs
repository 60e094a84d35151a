//! The live table: one line per stage with count and p50 / p90 / p99 / max, then the
//! losses. Plain text; the caller decides whether to redraw it in place (a terminal)
//! or to append it (a log).

use std::fmt::Write as _;
use std::time::Duration;

use crate::collect::Collector;
use crate::stage::Stage;

fn ms(v: Option<f64>) -> String {
    match v {
        Some(us) => format!("{:.3}", us / 1e3),
        None => "-".into(),
    }
}

/// The table for `collector`'s figures so far, `elapsed` after the start.
pub fn render(collector: &Collector, domain: &str, elapsed: Duration) -> String {
    let r = collector.received();
    let mut t = String::new();
    let _ = writeln!(
        t,
        "pushq-profile  domain {domain}  {:.0} s  received: {} states, {} motor reports ({} watchdog stops)",
        elapsed.as_secs_f64(),
        r.states,
        r.motor_reports,
        r.watchdog_stops
    );
    let _ = writeln!(
        t,
        "{:<18} {:<38} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "stage (ms)", "span", "count", "p50", "p90", "p99", "max"
    );
    for stage in Stage::ALL {
        let p = collector.histogram(stage).percentiles();
        let _ = writeln!(
            t,
            "{:<18} {:<38} {:>9} {:>9} {:>9} {:>9} {:>9}",
            stage.title(),
            stage.span_label(),
            p.count,
            ms(p.p50_us),
            ms(p.p90_us),
            ms(p.p99_us),
            ms(p.max_us)
        );
    }
    let d = collector.drops();
    match (d.learner_skipped_states, d.commands_lost_before_motor) {
        (Some(skipped), Some(lost)) => {
            let _ = writeln!(
                t,
                "pipeline losses: tracker dropped {} frames, {skipped} states got no motor report (learner skipped them or their command was lost), {lost} commands lost before the motor",
                d.tracker_dropped_frames
            );
        }
        _ => {
            let _ = writeln!(
                t,
                "pipeline losses: tracker dropped {} frames; NO MOTOR REPORTS on pushq/motor (sim --no-motor-report, no pushq-motor?): only the tracker-side stages are measured, learner/motor stages and losses unknown",
                d.tracker_dropped_frames
            );
        }
    }
    let st = collector.stops();
    if st.count > 0 {
        let mm = st.max_distance_mm.map_or("-".into(), |d| format!("{d:.3}"));
        let _ = writeln!(
            t,
            "stops: {} verified ({} jog cancel, {} feed hold, {} soft reset), longest {mm} mm, slowest {:.0} ms",
            st.count,
            st.jog_cancel,
            st.feed_hold,
            st.soft_reset,
            st.max_time_ms.unwrap_or(0.0)
        );
    }
    let _ = writeln!(
        t,
        "profiler's own misses (not the pipeline's): {} states",
        collector.missed().states
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use pushq_messages::{Timestamps, TrackedState};

    #[test]
    fn one_line_per_stage_with_dashes_for_unmeasured_ones() {
        let mut c = Collector::new();
        let stamps = Timestamps {
            tracker_received: 1_000_000 + 52_000,
            tracker_published: 1_000_000 + 300_000,
            ..Timestamps::captured_at(1_000_000)
        };
        c.on_state(&TrackedState::empty(1, stamps), 0);
        let text = render(&c, "d1", Duration::from_secs(3));
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2 + Stage::ALL.len() + 2, "{text}");
        assert!(
            lines[0].contains("domain d1  3 s  received: 1 states"),
            "{text}"
        );
        let frames = lines[2];
        assert!(frames.starts_with("frames transit"), "{frames}");
        assert!(frames.contains("captured -> tracker_received"), "{frames}");
        assert!(frames.contains(" 0.052 "), "{frames}");
        let learner = lines[2 + Stage::LearnerCompute.index()];
        assert!(learner.trim_end().ends_with('-'), "{learner}");
        assert!(
            lines[lines.len() - 2].contains("NO MOTOR REPORTS"),
            "{text}"
        );
        assert!(!text.contains("stops:"), "no stop, no stop line\n{text}");
    }

    #[test]
    fn verified_stops_show_their_escalation_distance_and_time() {
        use pushq_messages::{MotorOutcome, MotorReport};
        let mut c = Collector::new();
        for (escalation, mm, ms) in [(1u8, 0.25, 40u64), (2, 1.5, 180)] {
            let mut r = MotorReport::new(3, 3, Timestamps::NONE, MotorOutcome::Stopped);
            r.stop_escalation = escalation;
            r.stop_distance_mm = mm;
            r.stop_ns = ms * 1_000_000;
            c.on_report(&r, 0);
        }
        let text = render(&c, "d1", Duration::from_secs(3));
        assert!(
            text.contains(
                "stops: 2 verified (1 jog cancel, 1 feed hold, 0 soft reset), longest 1.500 mm, slowest 180 ms"
            ),
            "{text}"
        );
    }
}
