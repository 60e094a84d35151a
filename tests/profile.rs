//! pushq-profile against the real loop: sim (lock-step) -> tracker -> learner, each a
//! process in a domain of its own, with the profiler attached as a passive subscriber.
//! Its figures must agree with what the sim published, its JSON with its CSV, its PNG
//! must be a PNG, a stage slowed on purpose must show up in that stage only, and a
//! stalled profiler must not disturb the loop.

use pushq_e2e::{bin, command, eventually, signal, unique_domain, wait_with_limit};
use pushq_messages::Domain;
use serde_json::Value;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::Duration;

/// Only guards against hanging forever; no assertion depends on it.
const PATIENCE: Duration = Duration::from_secs(120);

const STAGES: [&str; 9] = [
    "frames_transit",
    "tracker_compute",
    "state_transit",
    "learner_compute",
    "command_transit",
    "motor_compute",
    "serial_transit",
    "e2e_command",
    "e2e_ack",
];

/// The stages inside capture -> command published, and inside capture -> acknowledged.
const UP_TO_COMMAND: [&str; 4] = [
    "frames_transit",
    "tracker_compute",
    "state_transit",
    "learner_compute",
];
const AFTER_COMMAND: [&str; 3] = ["command_transit", "motor_compute", "serial_transit"];

fn spawn(dir: &Path, name: &str, program: &str, args: &[String]) -> Child {
    let log = std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
    command(program)
        .args(args)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("start {program}: {e}"))
}

fn log(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default()
}

/// The profiler has subscribed (it logs this once its ports are open).
fn attached(dir: &Path) -> bool {
    log(dir, "profile").contains("profiling pushq/state")
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// `key=value` pairs of the sim's exit line.
fn sim_summary(text: &str) -> HashMap<String, u64> {
    let line = text
        .lines()
        .find(|l| l.contains("pushq-sim stopped"))
        .unwrap_or_else(|| panic!("no exit line in the sim's log:\n{text}"));
    line.split_whitespace()
        .filter_map(|kv| kv.split_once('='))
        .filter_map(|(k, v)| Some((k.to_string(), v.parse().ok()?)))
        .collect()
}

/// One profiled run: what the profiler wrote and what the sim said it did.
struct Profiled {
    dir: tempfile::TempDir,
    summary: Value,
    sim: HashMap<String, u64>,
}

impl Profiled {
    fn out(&self) -> PathBuf {
        self.dir.path().join("profile")
    }

    fn stage(&self, name: &str) -> &Value {
        self.summary["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap_or_else(|| panic!("no stage {name} in {}", self.summary))
    }

    fn figure(&self, stage: &str, field: &str) -> f64 {
        self.stage(stage)[field]
            .as_f64()
            .unwrap_or_else(|| panic!("{stage}.{field} missing: {}", self.stage(stage)))
    }

    fn count(&self, stage: &str) -> u64 {
        self.stage(stage)["count"].as_u64().unwrap()
    }

    fn logs(&self) -> String {
        ["profile", "learner", "tracker", "sim"]
            .iter()
            .map(|n| format!("--- {n}\n{}", log(self.dir.path(), n)))
            .collect()
    }
}

/// Profiler first (it must see frame 0), then learner, tracker and a lock-step sim of
/// `frames` frames; once the sim is done, SIGINT stops the profiler, then the rest.
fn profile_a_run(tag: &str, frames: u64, learner_extra: &[&str]) -> Profiled {
    profile_a_run_with(tag, frames, learner_extra, |_, _| {})
}

/// [`profile_a_run`], calling `meanwhile(dir, profiler)` once the sim is running.
fn profile_a_run_with(
    tag: &str,
    frames: u64,
    learner_extra: &[&str],
    meanwhile: impl FnOnce(&Path, &Child),
) -> Profiled {
    let dir = tempfile::tempdir().unwrap();
    let name = unique_domain(tag);
    let domain = Domain::from_name(&name).unwrap();
    let d = dir.path();
    let out = d.join("profile").display().to_string();
    let exists =
        |service: &str| eventually(PATIENCE, || domain.service_exists(service).unwrap_or(false));

    // A duration far beyond the run: SIGINT ends it, so the files cover the whole run.
    let mut profile = spawn(
        d,
        "profile",
        "pushq-profile",
        &strings(&["--domain", &name, "--duration", "600", "--out", &out]),
    );
    // The profiler waits for a live process in its domain before it attaches.
    let mut learner_args = strings(&["run", "--domain", &name, "--fresh", "--frozen", "--out"]);
    learner_args.push(d.join("learner").display().to_string());
    learner_args.extend(strings(learner_extra));
    let mut learner = spawn(d, "learner", "pushq-learner", &learner_args);
    // Only the learner opens pushq/stats, only the tracker (so far) pushq/frames.
    assert!(exists("pushq/stats"), "{}", log(d, "learner"));
    assert!(
        eventually(PATIENCE, || attached(d)),
        "{}",
        log(d, "profile")
    );
    let mut tracker = spawn(
        d,
        "tracker",
        "pushq-tracker",
        &strings(&["--domain", &name]),
    );
    assert!(exists("pushq/frames"), "{}", log(d, "tracker"));
    let frames_arg = frames.to_string();
    let mut sim = spawn(
        d,
        "sim",
        "pushq-sim",
        &strings(&[
            "--domain",
            &name,
            "--pace",
            "lockstep",
            "--objects",
            "3",
            "--frames",
            &frames_arg,
        ]),
    );
    meanwhile(d, &profile);
    let status = wait_with_limit(&mut sim, PATIENCE);
    assert!(status.success(), "sim: {status}\n{}", log(d, "sim"));

    signal(&profile, libc::SIGINT);
    let status = wait_with_limit(&mut profile, PATIENCE);
    assert!(status.success(), "profile: {status}\n{}", log(d, "profile"));
    for child in [&mut learner, &mut tracker] {
        signal(child, libc::SIGINT);
        let status = wait_with_limit(child, PATIENCE);
        assert!(
            status.success(),
            "{status}\n{}\n{}",
            log(d, "learner"),
            log(d, "tracker")
        );
    }
    assert_eq!(domain.leftovers(), Vec::<PathBuf>::new());
    domain.remove_marker().unwrap();

    let text = std::fs::read_to_string(d.join("profile/summary.json"))
        .unwrap_or_else(|e| panic!("summary.json: {e}\n{}", log(d, "profile")));
    let summary: Value = serde_json::from_str(&text).expect("summary.json is JSON");
    let sim = sim_summary(&log(d, "sim"));
    Profiled { dir, summary, sim }
}

/// The CSV as columns by header name (empty cell = `None`).
fn read_csv(path: &Path) -> (Vec<String>, Vec<HashMap<String, String>>) {
    let mut reader = csv::Reader::from_path(path).expect("samples.csv");
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let rows = reader
        .records()
        .map(|r| {
            let r = r.expect("a well-formed CSV row");
            header
                .iter()
                .cloned()
                .zip(r.iter().map(String::from))
                .collect()
        })
        .collect();
    (header, rows)
}

fn column(rows: &[HashMap<String, String>], name: &str) -> Vec<f64> {
    rows.iter()
        .filter_map(|r| {
            let cell = &r[name];
            (!cell.is_empty()).then(|| cell.parse::<f64>().expect(name))
        })
        .collect()
}

/// Nearest-rank percentile, as the profiler's histogram defines it.
fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// CRC-32 (IEEE) for checking PNG chunks.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Walks a PNG's chunks, checking each CRC, up to IEND; returns (width, height).
fn decode_png(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    let mut at = 8;
    let mut size = None;
    let mut idat = 0;
    loop {
        let len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let kind = &bytes[at + 4..at + 8];
        let data = &bytes[at + 8..at + 8 + len];
        let crc = u32::from_be_bytes(bytes[at + 8 + len..at + 12 + len].try_into().unwrap());
        assert_eq!(crc, crc32(&bytes[at + 4..at + 8 + len]), "chunk CRC");
        match kind {
            b"IHDR" => {
                size = Some((
                    u32::from_be_bytes(data[0..4].try_into().unwrap()),
                    u32::from_be_bytes(data[4..8].try_into().unwrap()),
                ))
            }
            b"IDAT" => idat += len,
            b"IEND" => break,
            _ => {}
        }
        at += 12 + len;
    }
    assert!(idat > 1000, "image data of {idat} bytes");
    size.expect("IHDR")
}

#[test]
fn figures_agree_with_the_sim_and_between_json_and_csv() {
    let p = profile_a_run("figures", 400, &[]);
    let s = &p.summary;
    let logs = p.logs();
    assert_eq!(s["stop"], "signal", "{s}");
    assert_eq!(s["version"], 3, "{s}");
    // The sim plays the motor open-loop: no verified stop.
    assert_eq!(s["stops"]["count"], 0, "{s}");
    assert_eq!(s["received"]["source_restarts"], 0, "{s}");
    assert_eq!(s["motor_reports_seen"], true, "{s}");
    let frames = p.sim["frames"];
    let reports = p.sim["reports"];
    assert_eq!(frames, 400);
    // One report per command, and a second (Completed) per move the sim made.
    assert_eq!(
        reports,
        p.sim["commands"] + p.sim["stale"] + p.sim["invalid"] + p.sim["completed"]
    );

    // Every stage measured, none beyond what the sim published.
    let chains = s["chains"].as_u64().unwrap();
    for stage in STAGES {
        let n = p.count(stage);
        assert!(n > 0 && n <= chains, "{stage}: {n} of {chains}\n{logs}");
    }
    let drops = &s["drops"];
    let tracker_dropped = drops["tracker_dropped_frames"].as_u64().unwrap();
    assert!(chains + tracker_dropped <= frames, "{s}");
    // Reports: all the sim sent but its Completed ones (which the profiler skips), less
    // gaps, less the few it sent just before exiting that the profiler had not read yet
    // (a publisher's unread samples go with it).
    let received = &s["received"];
    let got_reports = received["motor_reports"].as_u64().unwrap();
    let lost = drops["commands_lost_before_motor"].as_u64().unwrap();
    let first_reports = reports - p.sim["completed"];
    assert!(got_reports + lost <= first_reports, "{s}");
    assert!(got_reports + lost + 16 >= first_reports, "{s}\n{logs}");
    assert!(received["states"].as_u64().unwrap() <= frames);
    // The sim's reports are commanded (no watchdog), and the profiler reads no commands.
    assert_eq!(received["watchdog_stops"], 0, "{s}");
    assert!(received.get("commands").is_none(), "{s}");
    // States without a report, at most the frames the learner did not answer.
    let skipped = drops["learner_skipped_states"].as_u64().unwrap();
    assert!(skipped + p.sim["commands"] <= frames + 16, "{s}");

    // Each stage at most its end-to-end span.
    for (inner, outer) in UP_TO_COMMAND
        .iter()
        .map(|i| (*i, "e2e_command"))
        .chain(AFTER_COMMAND.iter().map(|i| (*i, "e2e_ack")))
        .chain([("e2e_command", "e2e_ack")])
    {
        for f in ["p50_us", "max_us"] {
            assert!(
                p.figure(inner, f) <= p.figure(outer, f) * 1.002,
                "{inner}.{f} {} > {outer}.{f} {}",
                p.figure(inner, f),
                p.figure(outer, f)
            );
        }
    }

    // The CSV: one row per chain, every span within its chain's end to end, and the
    // same counts and (within the histogram's 0.1 %) the same percentiles as the JSON.
    let (header, rows) = read_csv(&p.out().join("samples.csv"));
    assert_eq!(rows.len() as u64, chains);
    for stage in STAGES {
        assert!(header.contains(&format!("{stage}_us")), "{header:?}");
    }
    let seqs: Vec<u64> = rows
        .iter()
        .map(|r| r["frame_seq"].parse().unwrap())
        .collect();
    let (lo, hi) = (seqs.iter().min().unwrap(), seqs.iter().max().unwrap());
    assert_eq!(hi - lo + 1 - chains, tracker_dropped, "frame gaps");
    for r in &rows {
        let span = |n: &str| r[&format!("{n}_us")].parse::<f64>().ok();
        for (inner, outer) in UP_TO_COMMAND
            .iter()
            .map(|i| (*i, "e2e_command"))
            .chain(AFTER_COMMAND.iter().map(|i| (*i, "e2e_ack")))
        {
            if let (Some(a), Some(b)) = (span(inner), span(outer)) {
                assert!(
                    a <= b,
                    "frame {}: {inner} {a} > {outer} {b}",
                    r["frame_seq"]
                );
            }
        }
        if r["reached"] == "motor" {
            // The sim plays an instantaneous motor.
            assert_eq!(span("serial_transit"), Some(0.0));
        }
    }
    for stage in STAGES {
        let mut v = column(&rows, &format!("{stage}_us"));
        v.sort_by(f64::total_cmp);
        assert_eq!(v.len() as u64, p.count(stage), "{stage} count");
        for (q, f) in [(0.5, "p50_us"), (0.9, "p90_us"), (0.99, "p99_us")] {
            let (csv, json) = (nearest_rank(&v, q), p.figure(stage, f));
            assert!(
                json >= csv - 1e-6 && json <= csv * 1.001 + 0.002,
                "{stage}.{f}: json {json}, csv {csv}"
            );
        }
        let max = *v.last().unwrap();
        assert!(
            (p.figure(stage, "max_us") - max).abs() < 1e-6,
            "{stage}.max"
        );
    }

    // The plot, and the same plot redrawn from the CSV by the subcommand.
    assert_eq!(decode_png(&p.out().join("latency.png")), (1100, 700));
    let again = p.dir.path().join("again.png");
    let o = command("pushq-profile")
        .args(["plot", "--csv"])
        .arg(p.out().join("samples.csv"))
        .arg("--out")
        .arg(&again)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(decode_png(&again), (1100, 700));
    // The table went to stdout as plain lines (not a terminal).
    let table = log(p.dir.path(), "profile");
    assert!(table.contains("capture -> command"), "{table}");
    assert!(!table.contains('\u{1b}'), "no terminal escapes in a log");
}

#[test]
fn a_slowed_learner_shows_in_the_learner_compute_stage_only() {
    let p = profile_a_run("delay", 60, &["--test-delay-us", "3000"]);
    let logs = p.logs();
    let delay_us = 3000.0;
    let learner = p.figure("learner_compute", "p50_us");
    assert!(
        learner >= delay_us,
        "learner compute p50 {learner} µs\n{logs}"
    );
    assert!(p.figure("e2e_command", "p50_us") >= delay_us);
    for stage in STAGES {
        if stage == "learner_compute" || stage.starts_with("e2e") {
            continue;
        }
        let p50 = p.figure(stage, "p50_us");
        assert!(
            p50 < delay_us / 2.0,
            "{stage} p50 {p50} µs, though only the learner was slowed\n{}",
            p.summary
        );
    }
}

#[test]
fn a_duration_ends_the_profiler_by_itself_and_bad_input_is_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let name = unique_domain("idle");
    let out = dir.path().join("idle");
    // A domain with a live process (this test's node) but no frames.
    let domain = Domain::from_name(&name).unwrap();
    let node = domain.node("e2e-test").unwrap();
    let mut child = command("pushq-profile")
        .args(["--domain", &name, "--duration", "0.5", "--quiet", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_limit(&mut child, PATIENCE);
    assert!(status.success(), "{status}");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stop"], "duration");
    assert_eq!(summary["chains"], 0);
    assert!(summary["stages"][0]["p50_us"].is_null());
    assert_eq!(
        std::fs::read_to_string(out.join("samples.csv"))
            .unwrap()
            .lines()
            .count(),
        1,
        "header only"
    );
    decode_png(&out.join("latency.png"));
    drop(node);
    assert_eq!(domain.leftovers(), Vec::<PathBuf>::new());
    domain.remove_marker().unwrap();

    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "frame_seq,colour\n1,red\n").unwrap();
    let png = dir.path().join("bad.png");
    let o = command("pushq-profile")
        .args(["plot", "--csv"])
        .arg(&bad)
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("pushq-profile: error: ") && err.contains("bad.csv: line 1"),
        "{err}"
    );
    assert!(!png.exists());
    let o = command("pushq-profile")
        .args(["--duration=0"])
        .output()
        .unwrap();
    // A refused flag value: one line naming it, exit 2 (pushq_process::values).
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--duration"));
    assert!(bin("pushq-profile").exists());
}

#[test]
fn a_domain_without_a_pipeline_is_refused_after_a_short_wait() {
    let dir = tempfile::tempdir().unwrap();
    let name = unique_domain("typo");
    let out = dir.path().join("typo");
    let start = std::time::Instant::now();
    let o = command("pushq-profile")
        .args(["--domain", &name, "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let waited = start.elapsed();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with(&format!(
            "pushq-profile: error: domain {name}: no running pipeline (no other live process after 5 s); "
        )) && err.trim_end().ends_with("(check --domain)"),
        "{err}"
    );
    assert!(
        waited >= Duration::from_secs(5) && waited < PATIENCE,
        "{waited:?}"
    );
    assert!(!out.exists(), "nothing written");
    // A live domain is named among the running ones.
    let live = unique_domain("live");
    let node = Domain::from_name(&live).unwrap().node("e2e-test").unwrap();
    let o = command("pushq-profile")
        .args(["--domain", &name, "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("running domains: ") && err.contains(&live),
        "{err}"
    );
    drop(node);
    let d = Domain::from_name(&live).unwrap();
    assert_eq!(d.leftovers(), Vec::<PathBuf>::new());
    d.remove_marker().unwrap();
    let d = Domain::from_name(&name).unwrap();
    assert_eq!(d.leftovers(), Vec::<PathBuf>::new());
}

#[test]
fn a_restarted_sim_starts_a_new_epoch_and_nothing_is_discarded_as_late() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let name = unique_domain("restart");
    let domain = Domain::from_name(&name).unwrap();
    let out = d.join("profile").display().to_string();
    let mut others = pushq_e2e::DomainProcesses::new(&name);
    let mut learner_args = strings(&["run", "--domain", &name, "--fresh", "--frozen", "--out"]);
    learner_args.push(d.join("learner").display().to_string());
    others.push(spawn(d, "learner", "pushq-learner", &learner_args));
    let exists =
        |service: &str| eventually(PATIENCE, || domain.service_exists(service).unwrap_or(false));
    assert!(exists("pushq/stats"), "{}", log(d, "learner"));
    let mut profile = spawn(
        d,
        "profile",
        "pushq-profile",
        &strings(&["--domain", &name, "--out", &out]),
    );
    assert!(
        eventually(PATIENCE, || attached(d)),
        "{}",
        log(d, "profile")
    );
    others.push(spawn(
        d,
        "tracker",
        "pushq-tracker",
        &strings(&["--domain", &name]),
    ));
    assert!(exists("pushq/frames"), "{}", log(d, "tracker"));
    let sim_args = |frames: &str| {
        strings(&[
            "--domain",
            &name,
            "--pace",
            "lockstep",
            "--objects",
            "3",
            "--frames",
            frames,
        ])
    };
    // The first sim is killed mid-run, after a few thousand frames.
    let mut first = spawn(d, "sim", "pushq-sim", &sim_args("1000000"));
    assert!(
        eventually(PATIENCE, || states_in_table(&log(d, "profile")) > 3000),
        "{}",
        log(d, "profile")
    );
    signal(&first, libc::SIGKILL);
    wait_with_limit(&mut first, PATIENCE);
    // What the supervisor does before a restart: the dead sim's ports go.
    domain.cleanup_dead_nodes().unwrap();
    let before = states_in_table(&log(d, "profile"));
    // A new sim numbers its frames from 0 again.
    let mut second = spawn(d, "sim2", "pushq-sim", &sim_args("3000"));
    let status = wait_with_limit(&mut second, PATIENCE);
    assert!(status.success(), "sim: {status}\n{}", log(d, "sim2"));
    signal(&profile, libc::SIGINT);
    let status = wait_with_limit(&mut profile, PATIENCE);
    assert!(status.success(), "profile: {status}\n{}", log(d, "profile"));
    assert_eq!(others.stop(), Vec::<PathBuf>::new());

    let text = std::fs::read_to_string(d.join("profile/summary.json")).unwrap();
    let summary: Value = serde_json::from_str(&text).unwrap();
    let received = &summary["received"];
    assert_eq!(received["source_restarts"], 1, "{summary}");
    // At most what was in flight when the first sim died comes late.
    assert!(received["late"].as_u64().unwrap() <= 16, "{summary}");
    let sim2 = sim_summary(&log(d, "sim2"));
    let chains = summary["chains"].as_u64().unwrap();
    assert!(
        chains >= before + sim2["frames"] * 9 / 10,
        "{chains} chains: {before} states before the restart, {} frames after\n{summary}",
        sim2["frames"]
    );
    // The frames the second sim sent were not counted as a huge gap.
    let dropped = summary["drops"]["tracker_dropped_frames"].as_u64().unwrap();
    assert!(dropped < 300, "{summary}");
    assert!(log(d, "profile").contains("a new epoch of frame seqs"));
}

/// The latest "received: N states" of the profiler's table.
fn states_in_table(text: &str) -> u64 {
    text.lines()
        .rev()
        .find_map(|l| {
            let rest = l.split_once("received: ")?.1;
            rest.split_whitespace().next()?.parse().ok()
        })
        .unwrap_or(0)
}

#[test]
fn a_stalled_profiler_does_not_disturb_the_learner() {
    let frames = 30_000;
    let p = profile_a_run_with("stall", frames, &[], |d, profiler| {
        // Frames flow (the profiler's table counts states), then the profiler stops
        // reading for a second while the loop goes on.
        assert!(
            eventually(PATIENCE, || states_in_table(&log(d, "profile")) > 0),
            "no states in the profiler's table\n{}",
            log(d, "profile")
        );
        signal(profiler, libc::SIGSTOP);
        std::thread::sleep(Duration::from_secs(1));
        signal(profiler, libc::SIGCONT);
    });
    let logs = p.logs();
    let learner = log(p.dir.path(), "learner");
    for bad in ["not delivered", "queue is full", "Undelivered"] {
        assert!(!learner.contains(bad), "learner logged {bad:?}\n{logs}");
    }
    // The stall did overlap the loop: more frames went by unseen than a 16-deep queue
    // holds (twice, for the few reports a publisher takes along when it exits).
    let chains = p.summary["chains"].as_u64().unwrap();
    assert_eq!(p.sim["frames"], frames);
    assert!(
        chains + 32 <= frames,
        "{chains} chains of {frames} frames: the stall missed nothing\n{}",
        p.summary
    );
    // The profiler's losses are its own and the pipeline's figures stay sane.
    assert_eq!(p.summary["stop"], "signal");
    for stage in STAGES {
        assert!(p.count(stage) > 0, "{stage}\n{}", p.summary);
    }
}
