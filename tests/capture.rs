//! Recording and replay with the real processes: a live sim run recorded by pushq-record,
//! replayed by pushq-capture into a fresh pushq-tracker (same positions, seq by seq), the
//! offline tracker over the same images, bad sources, and launch/replay.toml end to end.

use pushq_e2e::{
    bin, command, eventually, pids_in_domain, signal, spawn_in_domain, spawn_supervisor,
    unique_domain, wait_with_limit,
};
use pushq_messages::{Domain, StateReceiver, TrackedBall, TrackedState};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Frames the shared recording holds.
const RECORDED: u64 = 300;
/// Replayed positions must equal the live ones this closely (pixels).
const SAME_PX: f64 = 0.1;
/// pushq/state ball flag: the ball came out of a blob of touching balls. Its split is
/// seeded from earlier tracks, so it depends on which frames the tracker saw before.
const BALL_MERGED: u32 = 1 << 1;

/// One tracked object of a frame in the recorder's frames.csv.
#[derive(Clone, Debug)]
struct LiveRow {
    frame: u64,
    kind: String,
    track_id: Option<u32>,
    /// Tracker flags; `None` on a tool row: no state came for the frame.
    flags: Option<u32>,
    tracked: Option<[f64; 2]>,
    truth: Option<[f64; 2]>,
}

/// Per seq the live tracker published a state for: the tracked tool and balls (pixels).
type Positions = HashMap<u64, (Option<[f64; 2]>, Vec<[f64; 2]>)>;

struct Recording {
    dir: tempfile::TempDir,
    rows: Vec<LiveRow>,
    /// Recorded frame index -> live seq.
    seqs: Vec<u64>,
}

impl Recording {
    fn folder(&self) -> PathBuf {
        self.dir.path().join("rec")
    }

    fn pattern(&self) -> String {
        format!("{}/frames_%06d.png", self.folder().display())
    }

    /// Tracked positions per seq: (tool, balls).
    fn tracked_by_seq(&self) -> Positions {
        let mut map = Positions::new();
        let tracked: std::collections::HashSet<u64> = self
            .rows
            .iter()
            .filter(|r| r.kind == "tool" && r.flags.is_some())
            .map(|r| r.frame)
            .collect();
        for r in self.rows.iter().filter(|r| tracked.contains(&r.frame)) {
            let e = map.entry(self.seqs[r.frame as usize]).or_default();
            match (r.kind.as_str(), r.tracked) {
                ("tool", t) => e.0 = t,
                ("ball", Some(p)) => e.1.push(p),
                _ => {}
            }
        }
        map
    }
}

fn opt_pair(rec: &csv::StringRecord, x: usize, y: usize) -> Option<[f64; 2]> {
    match (rec[x].parse(), rec[y].parse()) {
        (Ok(a), Ok(b)) => Some([a, b]),
        _ => None,
    }
}

fn read_live_csv(path: &Path) -> (Vec<LiveRow>, Vec<u64>) {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let headers = reader.headers().unwrap().clone();
    assert_eq!(
        headers.iter().collect::<Vec<_>>().join(","),
        "frame,seq,kind,truth_index,track_id,flags,truth_x_px,truth_y_px,truth_x_mm,truth_y_mm,x_px,y_px,x_mm,y_mm"
    );
    let (mut rows, mut seqs) = (Vec::new(), Vec::<u64>::new());
    for rec in reader.records() {
        let rec = rec.unwrap();
        let frame: u64 = rec[0].parse().unwrap();
        let seq: u64 = rec[1].parse().unwrap();
        if frame as usize == seqs.len() {
            seqs.push(seq);
        }
        assert_eq!(seqs[frame as usize], seq, "one seq per frame");
        rows.push(LiveRow {
            frame,
            kind: rec[2].to_string(),
            track_id: rec[4].parse().ok(),
            flags: rec[5].parse().ok(),
            truth: opt_pair(&rec, 6, 7),
            tracked: opt_pair(&rec, 10, 11),
        });
    }
    (rows, seqs)
}

fn wait_service(domain: &str, service: &str) {
    let d = Domain::from_name(domain).unwrap();
    assert!(
        eventually(Duration::from_secs(30), || d
            .service_exists(service)
            .unwrap_or(false)),
        "{service} never appeared in {domain}"
    );
}

fn stop(mut child: Child, name: &str, log: &Path) {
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

fn assert_domain_clean(domain: &str) {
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

/// A live sim run at camera pace (the learner moving the tool from an empty table),
/// tracked and recorded: made once, shared by the tests.
fn recording() -> &'static Recording {
    static REC: OnceLock<Recording> = OnceLock::new();
    REC.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let domain = unique_domain("rec");
        let log = |n: &str| dir.path().join(format!("{n}.log"));
        let tracker = spawn_in_domain("pushq-tracker", &domain, &[], &log("tracker"));
        wait_service(&domain, "pushq/state");
        let learner_out = dir.path().join("learner");
        let learner = spawn_in_domain(
            "pushq-learner",
            &domain,
            &["run", "--fresh", "--out", learner_out.to_str().unwrap()],
            &log("learner"),
        );
        wait_service(&domain, "pushq/stats");
        let rec_dir = dir.path().join("rec");
        let frames = RECORDED.to_string();
        let mut recorder = spawn_in_domain(
            "pushq-record",
            &domain,
            &["--out", rec_dir.to_str().unwrap(), "--frames", &frames],
            &log("record"),
        );
        wait_service(&domain, "pushq/truth");
        // The recorder subscribes to truth last: once truth exists it listens to all.
        std::thread::sleep(Duration::from_millis(200));
        let sim = spawn_in_domain(
            "pushq-sim",
            &domain,
            &["--pace", "realtime", "--fps", "25"],
            &log("sim"),
        );
        let status = wait_with_limit(&mut recorder, Duration::from_secs(120));
        let rec_log = std::fs::read_to_string(log("record")).unwrap();
        assert!(status.success(), "recorder: {rec_log}");
        assert!(rec_log.contains("stop=FrameLimit"), "{rec_log}");
        stop(sim, "sim", &log("sim"));
        stop(learner, "learner", &log("learner"));
        stop(tracker, "tracker", &log("tracker"));
        assert_domain_clean(&domain);

        let (rows, seqs) = read_live_csv(&rec_dir.join("frames.csv"));
        assert_eq!(seqs.len() as u64, RECORDED, "{rec_log}");
        for i in 0..RECORDED {
            assert!(
                rec_dir.join(format!("frames_{i:06}.png")).is_file(),
                "frame {i} missing"
            );
        }
        let leftovers: Vec<_> = std::fs::read_dir(&rec_dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp.png"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        // The recording is of a sim: frames have truth and a tracked tool. Under load the
        // live tracker may skip a frame (latest wins) and the recorder lose a truth (queue
        // of 4): rare, and such frames are left out of the comparisons.
        let tools: Vec<&LiveRow> = rows.iter().filter(|r| r.kind == "tool").collect();
        assert_eq!(tools.len() as u64, RECORDED);
        let partial: Vec<(u64, u64, bool, bool)> = tools
            .iter()
            .filter(|r| r.truth.is_none() || r.flags.is_none())
            .map(|r| {
                (
                    r.frame,
                    seqs[r.frame as usize],
                    r.truth.is_some(),
                    r.flags.is_some(),
                )
            })
            .collect();
        assert!(
            partial.len() as u64 <= RECORDED / 10,
            "frames without truth or state (frame, seq, truth, state): {partial:?}\n{rec_log}"
        );
        if !partial.is_empty() {
            eprintln!("recording: frames without truth or state: {partial:?}");
        }
        let found: Vec<([f64; 2], [f64; 2])> = tools
            .iter()
            .filter_map(|r| Some((r.truth?, r.tracked?)))
            .collect();
        assert!(
            found.len() as u64 >= RECORDED * 9 / 10,
            "tool found in {} frames",
            found.len()
        );
        for (t, s) in &found {
            assert!(dist(*t, *s) < 1.0, "tool tracked {} px off", dist(*t, *s));
        }
        // The tool moves (the learner's commands reach the sim).
        assert!(found.iter().any(|(_, s)| dist(*s, found[0].1) > 5.0));
        Recording { dir, rows, seqs }
    })
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Starts a tracker in a new domain, runs pushq-capture with `capture_args` there and
/// collects the tracker's states until the capture has exited.
fn replay(tag: &str, capture_args: &[&str]) -> (Output, Vec<TrackedState>) {
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain(tag);
    let tlog = dir.path().join("tracker.log");
    let tracker = spawn_in_domain("pushq-tracker", &domain, &[], &tlog);
    wait_service(&domain, "pushq/state");
    let d = Domain::from_name(&domain).unwrap();
    let node = d.node("e2e-replay").unwrap();
    let states = StateReceiver::new(&node).unwrap();
    let clog = dir.path().join("capture.log");
    let mut capture = spawn_in_domain("pushq-capture", &domain, capture_args, &clog);
    let mut got = Vec::new();
    let start = Instant::now();
    let status = loop {
        while let Some(s) = states.receive().unwrap() {
            got.push(*s);
        }
        if let Some(status) = capture.try_wait().unwrap() {
            break status;
        }
        assert!(
            start.elapsed() < Duration::from_secs(180),
            "capture still running"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    // States of the last frames may still be on their way.
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(500) {
        while let Some(s) = states.receive().unwrap() {
            got.push(*s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(states);
    drop(node);
    stop(tracker, "tracker", &tlog);
    assert_domain_clean(&domain);
    let output = Output {
        status,
        stdout: Vec::new(),
        stderr: std::fs::read(&clog).unwrap(),
    };
    (output, got)
}

/// Checks replayed states against the live positions of the same seqs; returns how many
/// frames were compared.
fn assert_same_positions(
    live: &Positions,
    replayed: &[TrackedState],
    seq_of: impl Fn(u64) -> u64,
) -> usize {
    let mut compared = 0;
    for s in replayed {
        let seq = seq_of(s.frame_seq);
        let Some((tool, balls)) = live.get(&seq) else {
            continue;
        };
        compared += 1;
        let rtool = s.tool().map(|t| t.px);
        match (tool, rtool) {
            (Some(a), Some(b)) => assert!(
                dist(*a, b) <= SAME_PX,
                "seq {seq}: tool {a:?} live, {b:?} replayed"
            ),
            (a, b) => assert_eq!(a.is_some(), b.is_some(), "seq {seq}: tool found once"),
        }
        let merged = s
            .balls()
            .iter()
            .any(|b: &TrackedBall| b.flags & BALL_MERGED != 0);
        if !merged {
            assert_eq!(balls.len(), s.balls().len(), "seq {seq}: ball count");
        }
        for b in s.balls().iter().filter(|b| b.flags & BALL_MERGED == 0) {
            let nearest = balls
                .iter()
                .map(|l| dist(*l, b.px))
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest <= SAME_PX,
                "seq {seq}: ball at {:?} replayed is {nearest} px from every live ball",
                b.px
            );
        }
    }
    compared
}

#[test]
fn a_replayed_recording_tracks_like_the_live_run() {
    let rec = recording();
    let live = rec.tracked_by_seq();
    let pattern = rec.pattern();
    let (out, states) = replay("replay", &["--source", &pattern, "--pace", "lockstep"]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("stop=EndOfFile"), "{log}");
    assert!(log.contains("sidecar=true"), "{log}");
    // Every replayed frame carries the seq it had live.
    assert!(states.iter().all(|s| rec.seqs.contains(&s.frame_seq)));
    let compared = assert_same_positions(&live, &states, |s| s);
    eprintln!("replay: {compared} of {RECORDED} frames compared with the live run");
    // The test's own subscriber may miss a few states on a loaded machine; not many.
    assert!(
        compared as u64 >= RECORDED * 8 / 10,
        "only {compared} of {RECORDED} frames compared; capture log:\n{log}"
    );
}

#[test]
fn an_image_sequence_without_sidecar_starts_at_seq_0() {
    let rec = recording();
    // The recording's first 40 images renamed from 1, as a camera tool might number them.
    let dir = tempfile::tempdir().unwrap();
    for i in 0..40u64 {
        std::fs::copy(
            rec.folder().join(format!("frames_{i:06}.png")),
            dir.path().join(format!("img_{:04}.png", i + 1)),
        )
        .unwrap();
    }
    let pattern = format!("{}/img_%04d.png", dir.path().display());
    let (out, states) = replay("seq", &["--source", &pattern, "--pace", "lockstep"]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("frames=40") && log.contains("sidecar=false"),
        "{log}"
    );
    assert!(states.iter().all(|s| s.frame_seq < 40), "0-based seqs");
    let live = rec.tracked_by_seq();
    let compared = assert_same_positions(&live, &states, |i| rec.seqs[i as usize]);
    assert!(compared >= 30, "{compared} frames compared; {log}");
}

#[test]
fn the_offline_tracker_writes_the_live_positions() {
    let rec = recording();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("positions.csv");
    let o = command("pushq-tracker")
        .args(["offline", "--input", &rec.pattern(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut reader = csv::Reader::from_path(&out).unwrap();
    assert_eq!(
        reader.headers().unwrap().iter().collect::<Vec<_>>(),
        ["frame", "id", "kind", "x_px", "y_px", "x_mm", "y_mm"]
    );
    // The offline tracker sees exactly the recorded frames, as the replay does; compare
    // with the live rows by (seq, kind, id).
    let mut live: HashMap<(u64, String, Option<u32>), [f64; 2]> = HashMap::new();
    for r in &rec.rows {
        if let Some(p) = r.tracked {
            live.insert((rec.seqs[r.frame as usize], r.kind.clone(), r.track_id), p);
        }
    }
    let (mut rows, mut same, mut frames) = (0, 0, std::collections::BTreeSet::new());
    for r in reader.records() {
        let r = r.unwrap();
        let frame: u64 = r[0].parse().unwrap();
        let id: Option<u32> = r[1].parse().ok();
        let kind = r[2].to_string();
        assert!(kind == "tool" || kind == "ball", "{kind}");
        assert_eq!(id.is_none(), kind == "tool", "only the tool has no id");
        let p = [r[3].parse::<f64>().unwrap(), r[4].parse::<f64>().unwrap()];
        let _mm: [f64; 2] = [r[5].parse().unwrap(), r[6].parse().unwrap()];
        rows += 1;
        frames.insert(frame);
        if let Some(l) = live.get(&(frame, kind, id))
            && dist(*l, p) <= SAME_PX
        {
            same += 1;
        }
    }
    assert_eq!(frames.len() as u64, RECORDED, "one or more rows per frame");
    assert!(
        frames.iter().all(|f| rec.seqs.contains(f)),
        "frames are live seqs"
    );
    let tracked = live.len();
    // Ids can only differ after a frame the live tracker saw but the recorder did not.
    assert!(
        same * 100 >= tracked * 99 && rows >= tracked * 99 / 100,
        "{same} of {tracked} live positions reproduced ({rows} rows)"
    );
}

/// One `pushq-capture:` error line naming `what`, non-zero exit.
fn assert_fails_naming(o: &Output, prefix: &str, what: &str) {
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with(prefix)).collect();
    assert_eq!(lines.len(), 1, "one error line: {err}");
    assert!(lines[0].contains(what), "{err}");
    assert_eq!(err.lines().count(), 1, "nothing but the error line: {err}");
}

#[test]
fn bad_sources_fail_with_one_line_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain("bad");
    let capture = |source: &str| {
        command("pushq-capture")
            .args(["--source", source, "--pace", "fast"])
            .env("PUSHQ_DOMAIN", &domain)
            .output()
            .unwrap()
    };
    let missing = dir.path().join("missing.avi");
    let o = capture(missing.to_str().unwrap());
    assert_fails_naming(&o, "pushq-capture:", "missing.avi: no such file");

    // Bytes that are no video at all, behind a video's name.
    let garbage = dir.path().join("garbage.avi");
    let noise: Vec<u8> = (0..200_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(&garbage, noise).unwrap();
    let o = capture(garbage.to_str().unwrap());
    assert_fails_naming(&o, "pushq-capture:", "garbage.avi");
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected a video file"));

    let empty = format!("{}/frames_%04d.png", dir.path().display());
    let o = capture(&empty);
    assert_fails_naming(&o, "pushq-capture:", "frames_%04d.png");
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected numbered images"));

    // No camera on this machine: index 7 does not open.
    let o = capture("7");
    assert_fails_naming(&o, "pushq-capture:", "camera 7");

    let o = command("pushq-tracker")
        .args(["offline", "--input"])
        .arg(&missing)
        .arg("--out")
        .arg(dir.path().join("p.csv"))
        .output()
        .unwrap();
    assert_fails_naming(&o, "pushq-tracker:", "missing.avi: no such file");
    assert!(!dir.path().join("p.csv").exists());
    assert!(!dir.path().join("p.csv.partial").exists());

    // Nothing was published, nothing is left.
    let d = Domain::from_name(&domain).unwrap();
    assert!(d.leftovers().is_empty(), "{:?}", d.leftovers());
    let _ = d.remove_marker();
}

#[test]
fn the_recorder_refuses_a_folder_holding_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("frames.csv"), "frame,seq\n").unwrap();
    let domain = unique_domain("recbusy");
    let o = command("pushq-record")
        .arg("--out")
        .arg(dir.path())
        .env("PUSHQ_DOMAIN", &domain)
        .output()
        .unwrap();
    assert_fails_naming(
        &o,
        "pushq-record:",
        "already holds a recording (frames.csv)",
    );
    let d = Domain::from_name(&domain).unwrap();
    assert!(d.leftovers().is_empty(), "{:?}", d.leftovers());
    let _ = d.remove_marker();
}

/// Whether pushq-motor is the real one (another part of the project writes it).
fn motor_has_dry_run() -> bool {
    let exe = std::env::current_exe().unwrap();
    let path = exe
        .parent()
        .and_then(|d| d.parent())
        .unwrap()
        .join("pushq-motor");
    if !path.exists() {
        return false;
    }
    let o = std::process::Command::new(bin("pushq-motor"))
        .arg("--help")
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout).contains("--dry-run")
}

#[test]
fn launch_replay_toml_runs_to_the_end_of_the_recording() {
    let rec = recording();
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("table");
    let o = command("pushq-learner")
        .args(["train", "--quiet", "--steps", "20000", "--out"])
        .arg(&table)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let shipped = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/replay.toml"),
    )
    .unwrap();
    let domain = unique_domain("launch");
    let mut text = shipped
        .replace("runs/recording", rec.folder().to_str().unwrap())
        .replace("runs/learner", table.to_str().unwrap())
        .replace("runs/replay", dir.path().join("replay").to_str().unwrap())
        .replace("domain = \"auto\"", &format!("domain = \"{domain}\""));
    assert_ne!(
        text, shipped,
        "replay.toml names runs/recording and runs/learner"
    );
    let with_motor = motor_has_dry_run();
    if !with_motor {
        // pushq-motor is still a stub: run the rest of the pipeline.
        eprintln!("pushq-motor not built or without --dry-run yet: replaying without the motor");
        let start = text
            .find("[[process]]\nname = \"motor\"")
            .expect("motor entry");
        let end = start + text[start..].find("\n\n").expect("blank line after it") + 2;
        text.replace_range(start..end, "");
    }
    let file = dir.path().join("replay.toml");
    std::fs::write(&file, &text).unwrap();
    let log = dir.path().join("supervisor.log");
    let mut sup = spawn_supervisor(&file, &log);
    let status = wait_with_limit(&mut sup, Duration::from_secs(180));
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "supervisor exit {status}; log:\n{text}");
    assert!(
        text.contains(&format!("frames={RECORDED}")) && text.contains("stop=EndOfFile"),
        "the capture replayed the whole recording; log:\n{text}"
    );
    assert!(
        text.contains("unanswered=0"),
        "every frame answered; log:\n{text}"
    );
    // The comparison with the recording (tests/replay.rs checks what it says).
    assert!(text.contains("[compare] replay vs recording: "), "{text}");
    assert!(dir.path().join("replay/comparison.json").is_file());
    if with_motor {
        // The dry-run motor ran to the end and stopped cleanly with the rest.
        assert!(
            text.contains("[motor]") && text.contains("motor stopped: status 0"),
            "{text}"
        );
    }
    assert!(eventually(Duration::from_secs(5), || pids_in_domain(
        &domain
    )
    .is_empty()));
    let d = Domain::from_name(&domain).unwrap();
    assert!(d.leftovers().is_empty(), "{:?}", d.leftovers());
}

#[test]
fn ctrl_c_finishes_an_ffv1_recording_that_replays_whole() {
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain("ffv1");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let out = dir.path().join("rec");
    // No tracker: rows carry truth only.
    let recorder = spawn_in_domain(
        "pushq-record",
        &domain,
        &["--out", out.to_str().unwrap(), "--format", "ffv1"],
        &log("record"),
    );
    wait_service(&domain, "pushq/truth");
    std::thread::sleep(Duration::from_millis(200));
    let sim = spawn_in_domain(
        "pushq-sim",
        &domain,
        &["--pace", "realtime", "--fps", "25"],
        &log("sim"),
    );
    let csv_path = out.join("frames.csv");
    assert!(
        eventually(Duration::from_secs(60), || std::fs::read_to_string(
            &csv_path
        )
        .map(|t| t.lines().filter(|l| l.contains(",tool,")).count() >= 40)
        .unwrap_or(false)),
        "no rows; {}",
        std::fs::read_to_string(log("record")).unwrap_or_default()
    );
    // The sim first: stopped the other way round, the recorder can hold a frame whose
    // truth the sim had not sent yet (seen once on a loaded machine).
    stop(sim, "sim", &log("sim"));
    stop(recorder, "recorder", &log("record"));
    assert_domain_clean(&domain);
    let rec_log = std::fs::read_to_string(log("record")).unwrap();
    assert!(rec_log.contains("stop=Signal"), "{rec_log}");

    let text = std::fs::read_to_string(&csv_path).unwrap();
    assert!(text.ends_with('\n'), "whole rows only");
    let (rows, seqs) = read_live_csv(&csv_path);
    assert!(
        rows.iter()
            .all(|r| r.truth.is_some() && r.tracked.is_none())
    );
    // The video holds exactly the frames the CSV lists, and decodes to the same positions.
    let positions = dir.path().join("positions.csv");
    let o = command("pushq-tracker")
        .args(["offline", "--input"])
        .arg(out.join("frames.avi"))
        .arg("--out")
        .arg(&positions)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut tools: HashMap<u64, [f64; 2]> = HashMap::new();
    for r in csv::Reader::from_path(&positions).unwrap().records() {
        let r = r.unwrap();
        if &r[2] == "tool" {
            tools.insert(
                r[0].parse().unwrap(),
                [r[3].parse().unwrap(), r[4].parse().unwrap()],
            );
        }
    }
    assert_eq!(tools.len(), seqs.len(), "one tool per recorded frame");
    for r in rows.iter().filter(|r| r.kind == "tool") {
        let tracked = tools[&seqs[r.frame as usize]];
        let truth = r.truth.unwrap();
        assert!(
            dist(tracked, truth) < 1.0,
            "frame {}: {tracked:?} vs truth {truth:?}",
            r.frame
        );
    }
}

#[test]
fn fast_and_realtime_paces_publish_a_file_and_exit_0_at_its_end() {
    let rec = recording();
    let pattern = rec.pattern();
    for (pace, extra) in [("fast", None), ("realtime", Some("100"))] {
        let domain = unique_domain(pace);
        let mut cmd = command("pushq-capture");
        cmd.args(["--source", &pattern, "--pace", pace, "--frames", "30"])
            .env("PUSHQ_DOMAIN", &domain);
        if let Some(fps) = extra {
            cmd.args(["--fps", fps]);
        }
        let o = cmd.output().unwrap();
        let log = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{pace}: {log}");
        assert!(
            log.contains("frames=30") && log.contains("stop=FrameLimit"),
            "{log}"
        );
        assert_domain_clean(&domain);
    }
    // With --loop the file starts again at its end, seqs counting on.
    let domain = unique_domain("loop");
    let frames = (RECORDED + 20).to_string();
    let o = command("pushq-capture")
        .args([
            "--source", &pattern, "--pace", "fast", "--loop", "--frames", &frames,
        ])
        .env("PUSHQ_DOMAIN", &domain)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    assert!(
        log.contains(&format!("frames={frames}")) && log.contains("laps=1"),
        "{log}"
    );
    assert_domain_clean(&domain);
}
