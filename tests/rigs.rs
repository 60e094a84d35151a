//! Several rigs, one table: two lock-step sim rigs, each in its own iceoryx2 domain under
//! one supervisor, and one `pushq-learner run --rig-domain A --rig-domain B`. Both rigs'
//! balls are pushed, and every ball transition of both rigs' steps is backed up into the
//! one table, which is checkpointed with the steps of both.

use pushq_e2e::{Supervised, spawn_supervisor, unique_domain};
use pushq_messages::{Domain, GroundTruth, Receiver};
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// The `key=value` fields of the learner's log line saying `what`, one map per line.
fn fields(log: &str, what: &str) -> Vec<HashMap<String, String>> {
    log.lines()
        .filter(|l| l.contains(what))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|w| w.split_once('='))
                .map(|(k, v)| (k.to_string(), v.trim_matches('"').to_string()))
                .collect()
        })
        .collect()
}

fn number(f: &HashMap<String, String>, key: &str) -> u64 {
    f.get(key)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in {f:?}"))
}

/// Whether some ball of `now` (not re-placed since `first`) is 1 mm or more from where
/// it was in `first`: the tool pushed it.
fn pushed(first: &GroundTruth, now: &GroundTruth, replaced: u64) -> bool {
    first
        .balls_mm()
        .iter()
        .zip(now.balls_mm())
        .enumerate()
        .any(|(i, (a, b))| {
            replaced & (1 << i) == 0
                && ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() >= 1.0
        })
}

#[test]
fn two_rigs_back_up_every_ball_transition_into_one_table() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = {
        let a = unique_domain("rigs");
        let b = format!("{a}-r2");
        (a, b)
    };
    let out = dir.path().join("table");
    let launch = format!(
        r#"domain = "{a}"
status_interval_s = 1.0
grace_period_s = 3.0

[[process]]
name = "sim1"
program = "pushq-sim"
args = ["--pace", "lockstep", "--camera", "flat", "--seed", "1"]
ready = ["pushq/frames"]

[[process]]
name = "tracker1"
program = "pushq-tracker"
ready = ["pushq/state"]

[[process]]
name = "sim2"
program = "pushq-sim"
args = ["--domain", "{b}", "--pace", "lockstep", "--camera", "flat", "--seed", "2"]

[[process]]
name = "tracker2"
program = "pushq-tracker"
args = ["--domain", "{b}"]

[[process]]
name = "learner"
program = "pushq-learner"
args = ["run", "--fresh", "--out", "{}", "--rig-domain", "{a}", "--rig-domain", "{b}"]
"#,
        out.display()
    );
    let file = dir.path().join("launch.toml");
    std::fs::write(&file, launch).unwrap();
    let log = dir.path().join("supervisor.log");
    let sup = Supervised::new(spawn_supervisor(&file, &log), &a, log);

    // Watch both rigs' worlds until each has run 2,000 frames and had a ball pushed.
    let doms = [
        Domain::from_name(&a).unwrap(),
        Domain::from_name(&b).unwrap(),
    ];
    let nodes: Vec<_> = doms.iter().map(|d| d.node("e2e-rigs").unwrap()).collect();
    let truths: Vec<_> = nodes
        .iter()
        .map(|n| Receiver::<GroundTruth>::new(n).unwrap())
        .collect();
    let mut first: [Option<GroundTruth>; 2] = [None, None];
    let (mut frames, mut moved, mut replaced) = ([0u64; 2], [false; 2], [0u64; 2]);
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120)
        && !(frames.iter().all(|&f| f >= 2000) && moved.iter().all(|&m| m))
    {
        for (r, t) in truths.iter().enumerate() {
            while let Some(g) = t.receive().unwrap() {
                frames[r] += 1;
                match &first[r] {
                    None => first[r] = Some(*g),
                    Some(f) => {
                        replaced[r] |= g.replaced;
                        moved[r] |= pushed(f, &g, replaced[r]);
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    drop(truths);
    drop(nodes);
    assert!(
        frames.iter().all(|&f| f >= 2000) && moved.iter().all(|&m| m),
        "frames {frames:?}, a ball pushed {moved:?} in 120 s; log:\n{}",
        sup.log()
    );
    sup.stop(libc::SIGINT);
    let log = std::fs::read_to_string(dir.path().join("supervisor.log")).unwrap();
    assert!(
        doms[1].leftovers().is_empty(),
        "rig 2's files left: {:?}",
        doms[1].leftovers()
    );

    // Each rig says what it gave the table; the table holds the sum.
    let rigs = fields(&log, "rig served");
    assert_eq!(rigs.len(), 2, "log:\n{log}");
    for (r, f) in rigs.iter().enumerate() {
        assert_eq!(f.get("domain").map(String::as_str), Some(doms[r].name()));
        assert!(
            number(f, "steps") >= 1000 && number(f, "rewarded") > 0,
            "rig {}: {f:?}",
            r + 1
        );
    }
    let saved = fields(&log, "table saved");
    let saved = saved
        .last()
        .unwrap_or_else(|| panic!("no table saved; log:\n{log}"));
    let steps: u64 = rigs.iter().map(|f| number(f, "steps")).sum();
    let transitions: u64 = rigs.iter().map(|f| number(f, "transitions")).sum();
    assert_eq!(number(saved, "steps"), steps, "{saved:?} vs {rigs:?}");
    // Parallel Q-learning backs up each ball transition once, whichever rig made it.
    assert_eq!(
        number(saved, "backups"),
        transitions,
        "{saved:?} vs {rigs:?}"
    );
    let meta = pushq_learning::table_file::read_meta(&out.join("meta.toml")).unwrap();
    assert_eq!(meta.steps, steps);
}
