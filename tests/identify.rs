//! The world identified from a recording (issue 23 item 4): the camera-paced sim pipeline
//! (GRBL stage, tracker, a learner acting at random) runs a world whose step and dead zone
//! differ from the default and from each other, `pushq-record` records it, and
//! `pushq-calibrate world` must recover each hidden parameter within 10 % from the
//! recording alone (the tracked tool and the motor reports; the sim's truth is not read).
//! The fitted config must load in `pushq-learner train --config`. Bad recordings: one
//! line naming the file, exit 2.
//!
//! `PUSHQ_IDENTIFY_MINUTES=5` records 5 minutes instead of the default 1.5 and also
//! fits its first 1 and 2 minutes (how much recording is enough; docs/identify.md).

use pushq_e2e::{
    command, eventually, pids_in_domain, run, signal, spawn_in_domain, spawn_supervisor, stderr,
    stdout, unique_domain, wait_with_limit,
};
use std::path::Path;
use std::time::Duration;

/// The hidden world: a shorter step than the default 2.197 mm and a dead zone of
/// 1.5 steps (the default is 1), so neither default would pass.
const STEP_MM: f64 = 1.8;
const DEAD_ZONE_MM: f64 = 2.7;
const FPS: f64 = 25.0;
/// The issue's bound on each parameter's error.
const TOLERANCE: f64 = 0.10;

fn minutes() -> f64 {
    std::env::var("PUSHQ_IDENTIFY_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(1.5)
}

/// `name = value ± u mm (n steps)` lines of pushq-calibrate world's stdout.
fn estimate(out: &str, name: &str) -> f64 {
    let line = out
        .lines()
        .find(|l| l.starts_with(&format!("{name} = ")))
        .unwrap_or_else(|| panic!("no {name} line in:\n{out}"));
    line[name.len() + 3..]
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{line}"))
}

/// Runs sim + tracker + learner (random actions) under the supervisor with the hidden
/// world, and records `frames` frames of it into `rec`.
fn record(dir: &Path, rec: &Path, frames: u64) {
    let hidden = dir.join("hidden.toml");
    std::fs::write(
        &hidden,
        format!("[world]\nstep = {STEP_MM}\ndead_zone = {DEAD_ZONE_MM}\n"),
    )
    .unwrap();
    let domain = unique_domain("identify");
    let launch = format!(
        r#"domain = "{domain}"
status_interval_s = 5.0
grace_period_s = 3.0

[[process]]
name = "sim"
program = "pushq-sim"
args = ["--pace", "realtime", "--fps", "{FPS}", "--stage", "grbl", "--config", {hidden:?}]
ready = ["pushq/frames"]

[[process]]
name = "tracker"
program = "pushq-tracker"
args = []
ready = ["pushq/state"]

[[process]]
name = "learner"
program = "pushq-learner"
args = ["run", "--fresh", "--epsilon", "1", "--out", {learner:?}]
"#,
        learner = dir.join("learner").display().to_string(),
        hidden = hidden.display().to_string(),
    );
    let file = dir.join("launch.toml");
    std::fs::write(&file, launch).unwrap();
    let log = dir.join("supervisor.log");
    let mut supervisor = spawn_supervisor(&file, &log);
    let rec_log = dir.join("record.log");
    let mut recorder = spawn_in_domain(
        "pushq-record",
        &domain,
        &[
            "--out",
            rec.to_str().unwrap(),
            "--frames",
            &frames.to_string(),
            "--wait-s",
            "30",
        ],
        &rec_log,
    );
    let limit = Duration::from_secs_f64(frames as f64 / FPS + 120.0);
    let status = wait_with_limit(&mut recorder, limit);
    let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    signal(&supervisor, libc::SIGINT);
    let sup = wait_with_limit(&mut supervisor, Duration::from_secs(30));
    assert!(status.success(), "recorder: {}", read(&rec_log));
    assert!(sup.success(), "supervisor: {}", read(&log));
    assert!(
        eventually(Duration::from_secs(5), || pids_in_domain(&domain)
            .is_empty()),
        "processes left: {:?}",
        pids_in_domain(&domain)
    );
    eprintln!(
        "recorder: {}",
        read(&rec_log).lines().last().unwrap_or_default()
    );
}

fn calibrate(rec: &Path, out: &Path, extra: &[&str]) -> String {
    let o = run(command("pushq-calibrate")
        .args(["world", "--recording", rec.to_str().unwrap()])
        .args(["--out", out.to_str().unwrap()])
        .args(extra));
    assert!(o.status.success(), "pushq-calibrate world: {}", stderr(&o));
    stdout(&o)
}

#[test]
fn hidden_step_and_dead_zone_are_recovered_from_a_recorded_sim_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let minutes = minutes();
    record(dir.path(), &rec, (minutes * 60.0 * FPS) as u64);
    let mut lengths = vec![minutes];
    if minutes >= 5.0 {
        lengths.extend([1.0, 2.0]);
    }
    for m in lengths {
        let out = dir.path().join(format!("world-{m}.toml"));
        let first = format!("{}", m * 60.0);
        let printed = calibrate(&rec, &out, &["--first-s", &first]);
        eprintln!("--- first {m} min:\n{printed}");
        for (name, hidden) in [
            ("step_x", STEP_MM),
            ("step_y", STEP_MM),
            ("dead_zone", DEAD_ZONE_MM),
        ] {
            let got = estimate(&printed, name);
            let err = (got - hidden).abs() / hidden;
            eprintln!(
                "{m} min: {name} {got:.4} vs {hidden} ({:.2} %)",
                100.0 * err
            );
            if m == minutes {
                assert!(
                    err <= TOLERANCE,
                    "{name}: {got} vs hidden {hidden}\n{printed}"
                );
            }
        }
    }
    // The fitted world is a config pushq-learner trains in.
    let world = dir.path().join(format!("world-{minutes}.toml"));
    let text = std::fs::read_to_string(&world).unwrap();
    assert!(text.contains("[world]"), "{text}");
    let o = run(command("pushq-learner").args([
        "train",
        "--config",
        world.to_str().unwrap(),
        "--steps",
        "2000",
        "--quiet",
        "--out",
        dir.path().join("train").to_str().unwrap(),
    ]));
    assert!(o.status.success(), "train --config: {}", stderr(&o));
    let fitted = pushq_learning::Config::load(&world).unwrap().world;
    let meta = std::fs::read_to_string(dir.path().join("train/meta.toml")).unwrap();
    for line in [
        format!("step = {}", fitted.step.0),
        format!("dead_zone = {}", fitted.dead_zone.0),
    ] {
        assert!(
            meta.contains(&line),
            "train's meta.toml lacks {line:?}:\n{meta}"
        );
    }
}

#[test]
fn a_missing_or_garbled_recording_is_one_line_naming_the_file_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("world.toml");
    let check = |rec: &Path, wanted: &str| {
        let o = run(command("pushq-calibrate").args([
            "world",
            "--recording",
            rec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]));
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(wanted), "expected {wanted:?} in {err}");
        assert!(!out.exists(), "a config was written for a bad recording");
    };
    check(
        &dir.path().join("nothing"),
        "nothing/frames.csv: cannot read",
    );
    let rec = dir.path().join("rec");
    std::fs::create_dir(&rec).unwrap();
    std::fs::write(rec.join("frames.csv"), "frame,seq,kind\n0,0,tool\n").unwrap();
    check(&rec, "rec/frames.csv:1: expected a `flags` column");
    std::fs::write(
        rec.join("frames.csv"),
        "frame,seq,kind,truth_index,track_id,flags,truth_x_px,truth_y_px,truth_x_mm,truth_y_mm,x_px,y_px,x_mm,y_mm\n0,0,tool,,,0,1,1,1,1,1,1,1,1\n",
    )
    .unwrap();
    check(&rec, "rec/commands.csv: cannot read");
    std::fs::write(
        rec.join("commands.csv"),
        "seq,command_seq,action,outcome\n0,0,4,x\n",
    )
    .unwrap();
    check(
        &rec,
        "rec/commands.csv:2: `outcome` is \"x\", expected a number",
    );
    std::fs::write(
        rec.join("commands.csv"),
        "seq,command_seq,action,outcome\n0,0,4,0\n",
    )
    .unwrap();
    check(&rec, "rec/commands.csv: 0 executed steps");
}
