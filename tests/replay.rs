//! A replay that answers: a live sim run acting greedily on a trained table is recorded
//! by pushq-record (frames, tracked positions, commands, stats), replayed through the
//! shipped launch/replay.toml, and its `pushq-record compare` summary must say that the
//! replayed positions and commands are the recorded ones.

use pushq_e2e::{
    command, eventually, pids_in_domain, signal, spawn_in_domain, unique_domain, wait_with_limit,
};
use pushq_messages::Domain;
use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

/// Frames recorded.
const RECORDED: u64 = 150;
/// Replayed positions must equal the recorded ones this closely (pixels), as in
/// tests/capture.rs.
const SAME_PX: f64 = 0.1;
/// Reward window of both learners: a short recording closes a few.
const WINDOW: &str = "50";

fn wait_service(domain: &str, service: &str) {
    let d = Domain::from_name(domain).unwrap();
    assert!(
        eventually(Duration::from_secs(30), || d
            .service_exists(service)
            .unwrap_or(false)),
        "{service} never appeared in {domain}"
    );
}

fn stop(mut child: std::process::Child, name: &str, log: &Path) {
    if child.try_wait().unwrap().is_none() {
        signal(&child, libc::SIGINT);
    }
    let status = wait_with_limit(&mut child, Duration::from_secs(20));
    assert!(
        status.success(),
        "{name} exit {status}: {}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
}

fn assert_domain_gone(domain: &str) {
    assert!(
        eventually(Duration::from_secs(5), || pids_in_domain(domain).is_empty()),
        "processes left: {:?}",
        pids_in_domain(domain)
    );
    let d = Domain::from_name(domain).unwrap();
    let _ = d.cleanup_dead_nodes();
    assert!(
        eventually(Duration::from_secs(5), || d.leftovers().is_empty()),
        "iceoryx2 files left: {:?}",
        d.leftovers()
    );
    let _ = d.remove_marker();
}

/// Records a camera-paced sim run whose frozen, greedy learner acts on `table`.
fn record(dir: &Path, table: &Path) -> std::path::PathBuf {
    let domain = unique_domain("recgreedy");
    let log = |n: &str| dir.join(format!("{n}.log"));
    let tracker = spawn_in_domain("pushq-tracker", &domain, &[], &log("tracker"));
    wait_service(&domain, "pushq/state");
    let learner_out = dir.join("learner");
    let learner = spawn_in_domain(
        "pushq-learner",
        &domain,
        &[
            "run",
            "--frozen",
            "--epsilon",
            "0",
            "--window",
            WINDOW,
            "--table",
            table.to_str().unwrap(),
            "--out",
            learner_out.to_str().unwrap(),
        ],
        &log("learner"),
    );
    wait_service(&domain, "pushq/stats");
    let rec = dir.join("rec");
    let frames = RECORDED.to_string();
    let mut recorder = spawn_in_domain(
        "pushq-record",
        &domain,
        &["--out", rec.to_str().unwrap(), "--frames", &frames],
        &log("record"),
    );
    wait_service(&domain, "pushq/motor");
    std::thread::sleep(Duration::from_millis(200));
    let sim = spawn_in_domain(
        "pushq-sim",
        &domain,
        // The replay's dry-run motor ends each step at once (DryRun), so the recorded
        // run must step every frame too, to compare command for command: an instant
        // stage (the GRBL stage, the default, takes a step about every other frame).
        &["--pace", "realtime", "--fps", "25", "--stage", "instant"],
        &log("sim"),
    );
    let status = wait_with_limit(&mut recorder, Duration::from_secs(120));
    let rec_log = std::fs::read_to_string(log("record")).unwrap();
    assert!(status.success(), "recorder: {rec_log}");
    stop(sim, "sim", &log("sim"));
    stop(learner, "learner", &log("learner"));
    stop(tracker, "tracker", &log("tracker"));
    assert_domain_gone(&domain);
    let commands = std::fs::read_to_string(rec.join("commands.csv")).unwrap();
    assert_eq!(
        commands.lines().next(),
        Some(
            "seq,command_seq,action,outcome,captured_ns,motor_received_ns,acknowledged_ns,x_mm,y_mm"
        )
    );
    assert!(
        commands.lines().count() as u64 > RECORDED * 9 / 10,
        "{} command rows\n{rec_log}",
        commands.lines().count()
    );
    // Commands that are all alike would match whatever the replay tracked.
    let actions: std::collections::BTreeSet<&str> = commands
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(2))
        .collect();
    eprintln!("recorded actions: {actions:?}");
    assert!(actions.len() >= 2, "{actions:?}");
    rec
}

#[test]
fn a_replay_of_a_greedy_run_matches_its_recording() {
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("table");
    let o = command("pushq-learner")
        .args(["train", "--quiet", "--steps", "1500000", "--out"])
        .arg(&table)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = record(dir.path(), &table);

    let shipped = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/replay.toml"),
    )
    .unwrap();
    let domain = unique_domain("replaycmp");
    let out = dir.path().join("replay");
    let greedy = "\"--epsilon\", \"0\"";
    assert!(
        shipped.contains(greedy),
        "replay.toml's learner acts greedily"
    );
    let text = shipped
        .replace("runs/recording", rec.to_str().unwrap())
        .replace("runs/learner", table.to_str().unwrap())
        .replace("runs/replay", out.to_str().unwrap())
        .replace(greedy, &format!("{greedy}, \"--window\", \"{WINDOW}\""))
        .replace("domain = \"auto\"", &format!("domain = \"{domain}\""));
    let file = dir.path().join("replay.toml");
    std::fs::write(&file, &text).unwrap();
    let log = dir.path().join("supervisor.log");
    let sink = std::fs::File::create(&log).unwrap();
    let mut sup = command("pushq-supervisor")
        .arg(&file)
        .env("RUST_LOG", "info")
        .stdout(sink.try_clone().unwrap())
        .stderr(sink)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let status = wait_with_limit(&mut sup, Duration::from_secs(180));
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "supervisor exit {status}; log:\n{text}");
    assert_domain_gone(&domain);

    // The one-line summary, forwarded by the supervisor.
    let summaries: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("replay vs recording: "))
        .collect();
    assert_eq!(summaries.len(), 1, "{text}");
    eprintln!("{}", summaries[0]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("comparison.json")).unwrap())
            .unwrap();
    let n = |k: &str| json[k].as_u64().unwrap_or_else(|| panic!("{k}: {json}"));
    let px = |k: &str, f: &str| json[k][f].as_f64().unwrap();
    assert_eq!(n("frames_in_recording"), RECORDED, "{json}");
    let tracked = n("frames_tracked");
    assert!(tracked >= RECORDED * 9 / 10, "{json}");
    // Lock-step: the replay tracks every frame.
    assert_eq!(n("frames_missing"), 0, "{json}\n{text}");
    assert_eq!(n("frames_compared"), tracked, "{json}");
    assert!(px("tool", "max_px") <= SAME_PX, "{json}");
    assert_eq!(n("tool_found_once"), 0, "{json}");
    assert!(px("balls", "mean_px") <= SAME_PX / 10.0, "{json}");
    // A ball split out of a blob of touching balls is seeded from earlier tracks, which
    // the replay's fresh tracker did not see (tests/capture.rs): the odd frame may differ.
    let rows = std::fs::read_to_string(out.join("comparison.csv")).unwrap();
    let off = rows
        .lines()
        .skip(1)
        .filter(|l| {
            l.split(',')
                .nth(6)
                .and_then(|m| m.parse::<f64>().ok())
                .is_some_and(|m| m > SAME_PX)
        })
        .count() as u64;
    assert!(
        off * 20 <= tracked,
        "{off} frames with a ball off by > {SAME_PX} px\n{rows}"
    );
    assert!(
        n("balls_unmatched") * 100 <= px("balls", "compared") as u64,
        "{json}"
    );
    // The greedy learner on the same positions chooses the same actions.
    let compared = n("commands_compared");
    assert!(compared >= tracked * 9 / 10, "{json}");
    assert!(
        n("commands_equal") * 100 >= compared * 95,
        "{json}\n{}",
        summaries[0]
    );
    assert!(json["reward_recorded"].as_f64().is_some(), "{json}");
    assert!(json["reward_replayed"].as_f64().is_some(), "{json}");
}
