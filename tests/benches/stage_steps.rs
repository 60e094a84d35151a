//! A launch file's pipeline as a rig would be judged: run it for SECONDS and count what
//! reached the stage and what the balls did. Issue 23's measure of the sim-to-rig gap.
//!
//! `cargo bench -p pushq-e2e --bench stage_steps -- LAUNCH_FILE SECONDS [--frozen]`
//! starts `pushq-supervisor` on a copy of LAUNCH_FILE in a domain of its own (the
//! learner `--frozen` if asked), and prints one line: frames, steps and steps/s, the
//! motor reports by outcome, the learner's windows (reward of the paper's "column
//! increased" rule), and the balls delivered over the right edge per minute (from the
//! sim's truth: a ball re-placed after it was last within a ball and a diagonal step of
//! the right edge). A run of two minutes or more also prints each minute's balls and
//! mean window reward, the measure of a table adapting online.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use pushq_e2e::{signal, spawn_supervisor, unique_domain, wait_with_limit};
use pushq_learning::left_over_edge;
use pushq_messages::{
    Domain, GroundTruth, LearningStats, MotorReport, MotorReportReceiver, Receiver,
};

/// Time for the pipeline's first frame (a cold start pre-trains nothing here).
const START: Duration = Duration::from_secs(60);

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let (file, seconds, frozen) = match args.as_slice() {
        [f, s] => (f, s, false),
        [f, s, flag] if flag == "--frozen" => (f, s, true),
        _ => {
            eprintln!("usage: stage_steps LAUNCH_FILE SECONDS [--frozen]");
            std::process::exit(2);
        }
    };
    let seconds: f64 = seconds.parse().expect("SECONDS: a number");
    let text = std::fs::read_to_string(file).expect("read the launch file");
    let domain = unique_domain("stagesteps");
    let mut launch = text.replace("domain = \"auto\"", &format!("domain = \"{domain}\""));
    if frozen {
        launch = launch.replace("args = [\"run\",", "args = [\"run\", \"--frozen\",");
    }
    // The copy sits beside the original: a program with a `/` is relative to it.
    let copy = std::path::Path::new(file).with_file_name(format!(".{domain}.toml"));
    std::fs::write(&copy, launch).unwrap();
    let log = std::env::temp_dir().join(format!("{domain}.log"));
    let mut sup = spawn_supervisor(&copy, &log);

    let d = Domain::from_name(&domain).unwrap();
    let node = d.node("stage-steps-bench").unwrap();
    let truths = Receiver::<GroundTruth>::new(&node).unwrap();
    let reports = MotorReportReceiver::new(&node).unwrap();
    let stats = Receiver::<LearningStats>::new(&node).unwrap();
    let world = pushq_world::WorldConfig::default();

    let (mut last_truth, mut frames, mut delivered) = (None::<GroundTruth>, 0u64, 0u64);
    let mut outcomes: BTreeMap<String, u64> = BTreeMap::new();
    let (mut first_stats, mut last_stats) = (None::<LearningStats>, None::<LearningStats>);
    let mut windows: Vec<f64> = Vec::new();
    // Per minute since the first frame: balls delivered, and the windows closed.
    let mut minutes: Vec<(u64, Vec<f64>)> = Vec::new();
    let minute = |started: Option<Instant>| {
        started.map_or(0, |s: Instant| (s.elapsed().as_secs() / 60) as usize)
    };
    let mut started: Option<Instant> = None;
    let begun = Instant::now();
    let limit = Duration::from_secs_f64(seconds);
    while started.is_none_or(|s| s.elapsed() < limit) {
        while let Some(t) = truths.receive().unwrap() {
            started.get_or_insert_with(Instant::now);
            frames += 1;
            if let Some(prev) = &last_truth {
                for (i, b) in prev.balls_mm().iter().enumerate() {
                    let at = pushq_world::Point::new(b[0], b[1]);
                    if t.was_replaced(i) && left_over_edge(&world, at) == Some(true) {
                        delivered += 1;
                        let m = minute(started);
                        minutes.resize_with(minutes.len().max(m + 1), Default::default);
                        minutes[m].0 += 1;
                    }
                }
            }
            last_truth = Some(*t);
        }
        while let Some(r) = reports.receive().unwrap() {
            let r: &MotorReport = &r;
            let name = r
                .outcome()
                .map_or("invalid".to_string(), |o| format!("{o:?}"));
            *outcomes.entry(name).or_default() += 1;
        }
        while let Some(s) = stats.receive().unwrap() {
            if started.is_some() {
                first_stats.get_or_insert(*s);
            }
            if s.avg_reward.is_finite()
                && last_stats.is_none_or(|l| l.avg_reward.to_bits() != s.avg_reward.to_bits())
            {
                windows.push(s.avg_reward);
                if started.is_some() {
                    let m = minute(started);
                    minutes.resize_with(minutes.len().max(m + 1), Default::default);
                    minutes[m].1.push(s.avg_reward);
                }
            }
            last_stats = Some(*s);
        }
        std::thread::sleep(Duration::from_millis(2));
        // Still waiting for the first frame: the supervisor's log says why if none comes.
        if started.is_none() && (sup.try_wait().unwrap().is_some() || begun.elapsed() > START) {
            let _ = sup.kill();
            panic!("no frame; log:\n{}", std::fs::read_to_string(&log).unwrap());
        }
    }
    let elapsed = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
    // The supervisor checks at exit that the domain's files are gone: close ours first.
    drop((truths, reports, stats, node));
    signal(&sup, libc::SIGINT);
    let status = wait_with_limit(&mut sup, Duration::from_secs(20));
    let _ = std::fs::remove_file(&copy);
    let (s0, s1) = (
        first_stats.unwrap_or_default(),
        last_stats.unwrap_or_default(),
    );
    let steps = s1.steps.saturating_sub(s0.steps);
    let mean = |w: &[f64]| w.iter().sum::<f64>() / w.len().max(1) as f64;
    println!(
        "{file}{}: {elapsed:.0} s, {frames} frames ({:.1}/s), {steps} steps ({:.2}/s), \
         reports {outcomes:?}, not executed {}, unanswered {}, reward windows {} mean {:.3} \
         (window {}), delivered {delivered} ({:.1}/min); supervisor {status}",
        if frozen { " (frozen)" } else { "" },
        frames as f64 / elapsed,
        steps as f64 / elapsed,
        s1.not_executed - s0.not_executed,
        s1.unanswered - s0.unanswered,
        windows.len(),
        mean(&windows),
        s1.window,
        delivered as f64 * 60.0 / elapsed
    );
    if elapsed >= 120.0 {
        for (m, (balls, w)) in minutes.iter().enumerate() {
            println!(
                "  minute {}: delivered {balls}, reward windows {} mean {:.3}",
                m + 1,
                w.len(),
                mean(w)
            );
        }
    }
}
