//! The closed sim loop in lock-step, through the supervisor as a user runs it: frames/s
//! and frame → command latency (capture stamp to the learner's publish stamp) at
//! 768 × 576 with 10 balls. `cargo bench -p pushq-e2e --bench closed_loop [-- SECONDS]`.

use pushq_e2e::{command, signal, unique_domain, wait_with_limit};
use pushq_messages::{CommandReceiver, Domain};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn main() {
    let seconds: f64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(10.0);
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain("bench");
    let launch = dir.path().join("bench.toml");
    std::fs::write(
        &launch,
        format!(
            r#"domain = "{domain}"
status_interval_s = 5.0
[[process]]
name = "sim"
program = "pushq-sim"
args = ["--pace", "lockstep", "--width", "768", "--height", "576", "--objects", "10"]
ready = ["pushq/frames"]
[[process]]
name = "tracker"
program = "pushq-tracker"
ready = ["pushq/state"]
[[process]]
name = "learner"
program = "pushq-learner"
args = ["run", "--fresh", "--frozen", "--out", "{}"]
"#,
            dir.path().join("learner").display()
        ),
    )
    .unwrap();
    let mut supervisor = command("pushq-supervisor")
        .arg(&launch)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();

    let domain = Domain::from_name(&domain).unwrap();
    let node = loop {
        // The services exist once the pipeline is up; a node any earlier would create them.
        if domain.service_exists("pushq/command").unwrap_or(false) {
            break domain.node("bench").unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let commands = CommandReceiver::new(&node).unwrap();
    // Warm up: let every process reach its steady state.
    let warm = Instant::now();
    while warm.elapsed() < Duration::from_secs(2) {
        while commands.receive().unwrap().is_some() {}
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut latencies_us: Vec<f64> = Vec::new();
    let (mut first_seq, mut last_seq) = (None, 0);
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        while let Some(c) = commands.receive().unwrap() {
            first_seq.get_or_insert(c.frame_seq);
            last_seq = c.frame_seq;
            let s = c.stamps;
            if s.captured > 0 && s.learner_published >= s.captured {
                latencies_us.push((s.learner_published - s.captured) as f64 / 1e3);
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let elapsed = start.elapsed().as_secs_f64();
    drop(commands);
    drop(node);
    signal(&supervisor, libc::SIGINT);
    wait_with_limit(&mut supervisor, Duration::from_secs(20));

    latencies_us.sort_by(f64::total_cmp);
    let q = |p: f64| latencies_us[((latencies_us.len() - 1) as f64 * p) as usize];
    let frames = last_seq - first_seq.unwrap_or(last_seq);
    println!(
        "closed sim loop, lock-step, 768×576, 10 balls, {elapsed:.1} s measured after 2 s warm-up"
    );
    println!(
        "  frames/s                 {:>10.0}",
        frames as f64 / elapsed
    );
    println!("  frame → command p50      {:>10.3} ms", q(0.50) / 1e3);
    println!("  frame → command p99      {:>10.3} ms", q(0.99) / 1e3);
    println!("  frame → command max      {:>10.3} ms", q(1.0) / 1e3);
    println!("  commands sampled         {:>10}", latencies_us.len());
}
