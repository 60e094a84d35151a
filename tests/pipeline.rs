//! The closed sim loop as a user starts it: `pushq-supervisor` with a launch file runs
//! the real sim, tracker and learner processes over iceoryx2 in a domain of its own.

use pushq_e2e::{
    Supervised, bin, command, eventually, pids_in_domain, spawn_supervisor, unique_domain,
};
use pushq_messages::{
    CommandReceiver, Domain, GroundTruth, LearningStats, MotorOutcome, MotorReport,
    MotorReportReceiver, MotorReportSender, Receiver, StateReceiver, TrackedState,
};
use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

struct Pipeline {
    supervisor: Supervised,
    _dir: tempfile::TempDir,
}

/// Writes a launch file for sim (lock-step) + tracker + learner and starts the supervisor.
fn start(tag: &str, learner_args: &[&str], tracker_restart: &str) -> Pipeline {
    start_paced(tag, &["--pace", "lockstep"], learner_args, tracker_restart)
}

/// [`start`] with the sim's pace arguments given.
fn start_paced(
    tag: &str,
    sim_args: &[&str],
    learner_args: &[&str],
    tracker_restart: &str,
) -> Pipeline {
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain(tag);
    let mut args: Vec<String> = vec![
        "run".into(),
        "--out".into(),
        dir.path().join("learner").display().to_string(),
    ];
    args.extend(learner_args.iter().map(|s| s.to_string()));
    let quoted: Vec<String> = args.iter().map(|a| format!("{a:?}")).collect();
    let sim_quoted: Vec<String> = sim_args.iter().map(|a| format!("{a:?}")).collect();
    let launch = format!(
        r#"domain = "{domain}"
status_interval_s = 1.0
grace_period_s = 3.0

[[process]]
name = "sim"
program = "pushq-sim"
args = [{}]
ready = ["pushq/frames"]

[[process]]
name = "tracker"
program = "pushq-tracker"
args = []
ready = ["pushq/state"]
restart = "{tracker_restart}"
max_restarts = 10
restart_window_s = 60
backoff_ms = 200
healthy_after_s = 2

[[process]]
name = "learner"
program = "pushq-learner"
args = [{}]
"#,
        sim_quoted.join(", "),
        quoted.join(", ")
    );
    let file = dir.path().join("launch.toml");
    std::fs::write(&file, launch).unwrap();
    let log = dir.path().join("supervisor.log");
    Pipeline {
        supervisor: Supervised::new(spawn_supervisor(&file, &log), &domain, log),
        _dir: dir,
    }
}

impl Pipeline {
    fn log(&self) -> String {
        self.supervisor.log()
    }

    fn domain(&self) -> Domain {
        self.supervisor.domain()
    }

    fn name(&self) -> &str {
        self.supervisor.name()
    }

    /// The pid of this pipeline's process `program` (e.g. `pushq-tracker`).
    fn pid_of(&self, program: &str) -> u32 {
        pids_in_domain(self.name())
            .into_iter()
            // /proc's comm keeps 15 characters of the name.
            .find(|(_, n)| program.starts_with(n.as_str()))
            .unwrap_or_else(|| panic!("{program} not running; log:\n{}", self.log()))
            .0
    }

    /// Waits up to 10 s for a state newer than `after`: how long it took and the newest seq.
    fn states_back(&self, after: u64) -> (Duration, u64) {
        let since = Instant::now();
        let (seen, _) = watch(self, Duration::from_secs(10), false, |s, _| {
            s.iter().any(|s| s.frame_seq > after)
        });
        let newest = seen.iter().map(|s| s.frame_seq).max().unwrap_or(0);
        (since.elapsed(), newest)
    }

    /// Stops with `sig` and checks that nothing of the pipeline is left.
    fn stop(self, sig: libc::c_int) {
        self.supervisor.stop(sig);
    }
}

/// Collects tracked states (and, if asked, ground truth) until `enough` says so.
fn watch(
    p: &Pipeline,
    limit: Duration,
    with_truth: bool,
    mut enough: impl FnMut(&[TrackedState], &HashMap<u64, GroundTruth>) -> bool,
) -> (Vec<TrackedState>, HashMap<u64, GroundTruth>) {
    let domain = p.domain();
    let node = domain.node("e2e-test").unwrap();
    let states = StateReceiver::new(&node).unwrap();
    let truth = with_truth.then(|| Receiver::<GroundTruth>::new(&node).unwrap());
    let (mut seen, mut truths) = (Vec::new(), HashMap::new());
    let start = Instant::now();
    while start.elapsed() < limit && !enough(&seen, &truths) {
        while let Some(s) = states.receive().unwrap() {
            seen.push(*s);
        }
        if let Some(t) = &truth {
            while let Some(g) = t.receive().unwrap() {
                truths.insert(g.frame_seq, *g);
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    (seen, truths)
}

#[test]
fn frames_flow_tracking_matches_truth_and_commands_reach_the_sim() {
    let p = start("flow", &[], "never");
    let (states, truths) = watch(&p, Duration::from_secs(60), true, |s, t| {
        s.iter().filter(|s| t.contains_key(&s.frame_seq)).count() >= 1_000
    });
    let pairs: Vec<(&TrackedState, &GroundTruth)> = states
        .iter()
        .filter_map(|s| truths.get(&s.frame_seq).map(|t| (s, t)))
        .collect();
    assert!(
        pairs.len() >= 1_000,
        "only {} tracked frames with truth; log:\n{}",
        pairs.len(),
        p.log()
    );

    let (ball_r_px, tool_r_px) = (10.05, 14.95); // 3.7 mm and 5.5 mm discs at 0.184 mm/px
    let (mut errors, mut apart_frames) = (Vec::new(), 0);
    for (s, t) in &pairs {
        let tool = s.tool().expect("tool found in every frame");
        errors.push(dist(tool.px, t.tool_px));
        let truth_balls = &t.balls_px[..t.ball_count as usize];
        let apart = truth_balls.iter().enumerate().all(|(i, a)| {
            dist(*a, t.tool_px) > ball_r_px + tool_r_px + 2.0
                && truth_balls[i + 1..]
                    .iter()
                    .all(|b| dist(*a, *b) > 2.0 * ball_r_px + 2.0)
                && (a[0] > ball_r_px + 1.0
                    && a[0] < 767.0 - ball_r_px
                    && a[1] > ball_r_px + 1.0
                    && a[1] < 575.0 - ball_r_px)
        });
        if !apart {
            continue;
        }
        apart_frames += 1;
        assert_eq!(
            s.balls().len(),
            truth_balls.len(),
            "missed or phantom ball in frame {}",
            s.frame_seq
        );
        for b in truth_balls {
            let nearest = s
                .balls()
                .iter()
                .map(|x| dist(x.px, *b))
                .fold(f64::INFINITY, f64::min);
            assert!(nearest < 1.0, "ball at {b:?} tracked {nearest} px off");
            errors.push(nearest);
        }
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    assert!(
        apart_frames > 100,
        "{apart_frames} frames with every ball apart"
    );
    assert!(mean <= 0.2, "mean centroid error {mean} px");

    // The learner's commands reach the sim: the magnet moves, by whole steps.
    let magnets: Vec<[f64; 2]> = pairs.iter().map(|(_, t)| t.magnet_mm).collect();
    let moves = magnets
        .windows(2)
        .filter(|w| dist(w[0], w[1]) > 1e-9)
        .count();
    assert!(
        moves > pairs.len() / 2,
        "magnet moved in {moves} of {} frames",
        pairs.len()
    );
    let last = pairs.last().unwrap().0.stamps;
    assert!(last.captured > 0 && last.tracker_published >= last.tracker_received);
    p.stop(libc::SIGINT);
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// `pushq-learner train --quiet ARGS --out DIR`, which must succeed.
fn train(dir: &Path, args: &[&str]) {
    let o = command("pushq-learner")
        .args(["train", "--quiet"])
        .args(args)
        .arg("--out")
        .arg(dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The learner's newest stats, read until `enough` holds for them or `limit` passes.
fn last_stats(
    p: &Pipeline,
    limit: Duration,
    enough: impl Fn(&LearningStats) -> bool,
) -> Option<LearningStats> {
    let domain = p.domain();
    let node = domain.node("e2e-stats").unwrap();
    let stats = Receiver::<LearningStats>::new(&node).unwrap();
    let (mut last, start) = (None, Instant::now());
    while !last.as_ref().is_some_and(&enough) && start.elapsed() < limit {
        while let Some(s) = stats.receive().unwrap() {
            last = Some(*s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    last
}

fn headless_table(dir: &Path) -> f64 {
    train(dir, &["--steps", "3000000"]);
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let rewards: Vec<f64> = curve
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    let tail = &rewards[rewards.len() * 4 / 5..];
    tail.iter().sum::<f64>() / tail.len() as f64
}

#[test]
fn a_trained_table_pushes_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("table");
    let plateau = headless_table(&table);
    assert!(plateau > 0.4, "headless plateau {plateau}");
    let p = start(
        "trained",
        &["--table", table.to_str().unwrap(), "--frozen"],
        "never",
    );
    let domain = p.domain();
    let node = domain.node("e2e-stats").unwrap();
    let stats = Receiver::<LearningStats>::new(&node).unwrap();
    // Windows of 2,000 steps: keep one value per closed window, skip the first.
    let mut windows: HashMap<u64, f64> = HashMap::new();
    let start = Instant::now();
    while windows.len() < 6 && start.elapsed() < Duration::from_secs(90) {
        while let Some(s) = stats.receive().unwrap() {
            if s.steps >= 2 * s.window {
                windows.insert(s.steps / s.window, s.avg_reward);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(stats);
    drop(node);
    assert!(
        windows.len() >= 5,
        "only {} windows; log:\n{}",
        windows.len(),
        p.log()
    );
    let online = windows.values().sum::<f64>() / windows.len() as f64;
    assert!(
        online >= 0.8 * plateau,
        "pipeline {online:.3} vs headless plateau {plateau:.3}"
    );
    p.stop(libc::SIGTERM);
}

#[test]
fn ctrl_c_leaves_no_process_and_no_file() {
    let p = start("sigint", &[], "never");
    let (states, _) = watch(&p, Duration::from_secs(30), false, |s, _| s.len() >= 50);
    assert!(states.len() >= 50, "log:\n{}", p.log());
    let names: Vec<String> = pids_in_domain(p.name())
        .into_iter()
        .map(|(_, n)| n)
        .collect();
    for expected in ["pushq-sim", "pushq-tracker", "pushq-learner"] {
        assert!(
            names.iter().any(|n| expected.starts_with(n.as_str())),
            "{expected} not running: {names:?}"
        );
    }
    p.stop(libc::SIGINT);
}

#[test]
fn sigterm_leaves_no_process_and_no_file() {
    let p = start("sigterm", &[], "never");
    let (states, _) = watch(&p, Duration::from_secs(30), false, |s, _| s.len() >= 50);
    assert!(states.len() >= 50, "log:\n{}", p.log());
    p.stop(libc::SIGTERM);
}

/// SIGSTOP for 3 s, then SIGCONT (Ctrl-Z, then `fg`) of each process in turn, five rounds:
/// the resumed process goes on (a continued wait returns EINTR, which is no signal to stop),
/// and states flow again within a second (asserted: two, for a loaded machine).
fn pause_each_process(tag: &str, sim_args: &[&str]) {
    let p = start_paced(tag, sim_args, &[], "never");
    let (before, _) = watch(&p, Duration::from_secs(30), false, |s, _| s.len() >= 20);
    assert!(before.len() >= 20, "log:\n{}", p.log());
    let mut last_seq = before.last().unwrap().frame_seq;
    for (round, name) in
        (1..=5).flat_map(|r| ["pushq-sim", "pushq-tracker", "pushq-learner"].map(move |n| (r, n)))
    {
        let pid = p.pid_of(name);
        // SAFETY: kill(2) on a process this test's pipeline started.
        assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGSTOP) }, 0);
        std::thread::sleep(Duration::from_secs(3));
        assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGCONT) }, 0);
        let (back, newest) = p.states_back(last_seq);
        // The goal is 1 s; 2 s leaves room for a loaded CI machine.
        eprintln!("{name}, round {round}: states back {back:?} after SIGCONT");
        assert!(
            newest > last_seq && back < Duration::from_secs(2),
            "{name}, round {round}: states back after {back:?} (newest seq {newest}, before {last_seq}); log:\n{}",
            p.log()
        );
        assert!(
            pids_in_domain(p.name()).iter().any(|(q, _)| *q == pid),
            "{name} exited after SIGCONT (round {round}); log:\n{}",
            p.log()
        );
        let (more, _) = watch(&p, Duration::from_secs(10), false, |s, _| s.len() >= 10);
        last_seq = more.iter().map(|s| s.frame_seq).max().unwrap_or(newest);
    }
    p.stop(libc::SIGINT);
}

#[test]
fn a_paused_process_resumes_in_lockstep() {
    pause_each_process("pause-lock", &["--pace", "lockstep"]);
}

#[test]
fn a_paused_process_resumes_at_camera_pace() {
    pause_each_process("pause-cam", &["--pace", "realtime", "--fps", "25"]);
}

#[test]
fn a_killed_tracker_comes_back_and_the_loop_resumes() {
    let p = start("restart", &[], "on-failure");
    let (before, _) = watch(&p, Duration::from_secs(30), false, |s, _| s.len() >= 50);
    assert!(before.len() >= 50, "log:\n{}", p.log());
    let tracker = pids_in_domain(p.name())
        .into_iter()
        .find(|(_, n)| n.starts_with("pushq-tracker"))
        .expect("tracker running");
    // SAFETY: kill(2) on a process this test's pipeline started.
    assert_eq!(
        unsafe { libc::kill(tracker.0 as libc::pid_t, libc::SIGKILL) },
        0
    );
    let last_seq = before.last().unwrap().frame_seq;
    let (after, _) = watch(&p, Duration::from_secs(30), false, |s, _| {
        s.iter().filter(|s| s.frame_seq > last_seq).count() >= 50
    });
    assert!(
        after.iter().filter(|s| s.frame_seq > last_seq).count() >= 50,
        "loop did not resume; log:\n{}",
        p.log()
    );
    let new_tracker = pids_in_domain(p.name())
        .into_iter()
        .find(|(_, n)| n.starts_with("pushq-tracker"));
    assert!(new_tracker.is_some_and(|(pid, _)| pid != tracker.0));
    assert!(
        p.log().contains("restart"),
        "the supervisor says it restarted; log:\n{}",
        p.log()
    );
    p.stop(libc::SIGINT);
}

/// Six SIGKILLs 3 s apart, as the fault campaign did: each time the tracker is back and
/// states flow within a second (asserted: two, for a loaded machine) (the backoff starts over after a healthy run), and the
/// pipeline still runs after the sixth (the budget counts restarts within a window).
#[test]
fn a_tracker_killed_six_times_comes_back_fast_each_time() {
    // At camera pace: in lock-step the sim itself waits up to 1 s for a lost frame's answer.
    let mut p = start_paced(
        "restart6",
        &["--pace", "realtime", "--fps", "25"],
        &[],
        "on-failure",
    );
    let (before, _) = watch(&p, Duration::from_secs(30), false, |s, _| s.len() >= 20);
    assert!(before.len() >= 20, "log:\n{}", p.log());
    let mut last_seq = before.last().unwrap().frame_seq;
    for kill in 1..=6 {
        let pid = p.pid_of("pushq-tracker");
        // SAFETY: kill(2) on a process this test's pipeline started.
        assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) }, 0);
        let (back, newest) = p.states_back(last_seq + 1);
        // The goal is 1 s (≈ 0.5 s backoff + start); 2 s leaves room for a loaded CI machine.
        eprintln!("kill {kill}: states back after {back:?}");
        assert!(
            newest > last_seq + 1 && back < Duration::from_secs(2),
            "kill {kill}: states back after {back:?}; log:\n{}",
            p.log()
        );
        std::thread::sleep(Duration::from_secs(3).saturating_sub(back));
        let (more, _) = watch(&p, Duration::from_secs(5), false, |s, _| !s.is_empty());
        last_seq = more.iter().map(|s| s.frame_seq).max().unwrap_or(newest);
    }
    assert!(
        p.supervisor.running(),
        "the pipeline ended; log:\n{}",
        p.log()
    );
    p.stop(libc::SIGINT);
}

#[test]
fn a_table_for_another_grid_stops_the_pipeline_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("grid.toml");
    std::fs::write(&config, "[grid]\ncells_x = 100\ncells_y = 80\n").unwrap();
    let table = dir.path().join("small");
    let o = command("pushq-learner")
        .args(["train", "--quiet", "--steps", "2000", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&table)
        .output()
        .unwrap();
    assert!(o.status.success());
    let mut p = start("badgrid", &["--table", table.to_str().unwrap()], "never");
    let status = p.supervisor.wait(Duration::from_secs(30));
    assert!(!status.success());
    let log = p.log();
    assert!(
        log.contains("small/q.npy: shape (31641, 8), expected (110495, 8) for a 193×144 grid"),
        "log:\n{log}"
    );
    assert!(log.contains("learner exited"), "log:\n{log}");
    assert!(eventually(Duration::from_secs(2), || pids_in_domain(
        p.name()
    )
    .is_empty()));
    assert!(
        p.domain().leftovers().is_empty(),
        "{:?}",
        p.domain().leftovers()
    );
}

#[test]
fn a_second_frame_publisher_is_refused() {
    let p = start("twosims", &[], "never");
    let (states, _) = watch(&p, Duration::from_secs(30), false, |s, _| s.len() >= 10);
    assert!(states.len() >= 10, "log:\n{}", p.log());
    let o = std::process::Command::new(bin("pushq-sim"))
        .env("PUSHQ_DOMAIN", p.name())
        .args(["--pace", "lockstep"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    // Log lines aside, the failure is one line naming the service and the cause.
    let failure: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("pushq-sim:"))
        .collect();
    assert_eq!(failure.len(), 1, "one error line: {err}");
    assert!(
        failure[0].contains("pushq/frames") && failure[0].contains("publisher"),
        "{err}"
    );
    // The running pipeline is not disturbed.
    let (more, _) = watch(&p, Duration::from_secs(10), false, |s, _| s.len() >= 10);
    assert!(more.len() >= 10);
    p.stop(libc::SIGINT);
}

/// Issue 12 online: Dyna-Q in the pipeline learns from an empty table in tens of thousands
/// of frames, where parallel Q-learning headless has barely started (≈ 0.03 at 40 k steps).
#[test]
fn dyna_learns_in_the_pipeline_from_an_empty_table() {
    const FRAMES: u64 = 40_000;
    let dir = tempfile::tempdir().unwrap();
    let q = dir.path().join("q");
    train(&q, &["--steps", &FRAMES.to_string()]);
    let curve = std::fs::read_to_string(q.join("curve.csv")).unwrap();
    let headless_q: f64 = curve
        .lines()
        .last()
        .and_then(|l| l.split(',').nth(1))
        .unwrap()
        .parse()
        .unwrap();
    let p = start_paced(
        "dyna",
        &["--pace", "lockstep", "--camera", "flat"],
        &["--fresh", "--method", "dyna", "--window", "2000"],
        "never",
    );
    let last = last_stats(&p, Duration::from_secs(400), |s| s.steps >= FRAMES)
        .unwrap_or_else(|| panic!("no stats; log:\n{}", p.log()));
    let (steps, online) = (last.steps, last.avg_reward);
    assert!(
        steps >= FRAMES,
        "only {steps} frames in 400 s; log:\n{}",
        p.log()
    );
    assert!(
        p.log().contains("method=\"dyna\""),
        "the learner did not say it runs dyna; log:\n{}",
        p.log()
    );
    eprintln!(
        "online dyna {online:.3} after {steps} frames; headless q {headless_q:.3} after {FRAMES} steps"
    );
    assert!(
        online >= 0.15 && online > 3.0 * headless_q,
        "online dyna {online:.3} after {steps} frames vs headless q {headless_q:.3} after {FRAMES} steps"
    );
    p.stop(libc::SIGTERM);
}

/// A table trained headless with prioritised sweeping (its meta.toml says `ps`) loads and
/// acts frozen in the pipeline like any other.
#[test]
fn a_table_trained_with_ps_runs_frozen_in_the_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("ps");
    train(&table, &["--method", "ps", "--steps", "5000"]);
    let meta = std::fs::read_to_string(table.join("meta.toml")).unwrap();
    assert!(meta.contains("kind = \"ps\""), "{meta}");
    let before = std::fs::read(table.join("q.npy")).unwrap();
    let p = start(
        "ps-frozen",
        &["--table", table.to_str().unwrap(), "--frozen"],
        "never",
    );
    let last = last_stats(&p, Duration::from_secs(60), |s| s.steps >= 2000)
        .unwrap_or_else(|| panic!("no stats; log:\n{}", p.log()));
    assert!(
        last.steps >= 2000,
        "{} steps; log:\n{}",
        last.steps,
        p.log()
    );
    assert_eq!(last.frozen, 1);
    p.stop(libc::SIGTERM);
    assert_eq!(
        std::fs::read(table.join("q.npy")).unwrap(),
        before,
        "a frozen run changed the table"
    );
}

/// Reports of `pushq/motor` until `enough` holds for them or `limit` passes.
fn motor_reports(
    p: &Pipeline,
    limit: Duration,
    enough: impl Fn(&[MotorReport]) -> bool,
) -> Vec<MotorReport> {
    let domain = p.domain();
    let node = domain.node("e2e-reports").unwrap();
    let reports = MotorReportReceiver::new(&node).unwrap();
    let (mut seen, start) = (Vec::new(), Instant::now());
    while !enough(&seen) && start.elapsed() < limit {
        while let Some(r) = reports.receive().unwrap() {
            seen.push(*r);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    seen
}

/// At camera pace the sim's stage takes GRBL's time for a step (76 ms at the recommended
/// settings, about two frames): the learner sends the next command only once the last
/// one's motion has ended, on a frame captured after that, so no command meets a busy
/// stage, and frames catch the magnet midway.
#[test]
fn at_camera_pace_each_step_waits_for_the_stage_to_finish_its_motion() {
    let p = start_paced(
        "stagestep",
        &["--pace", "realtime", "--fps", "25", "--stage", "grbl"],
        &["--fresh", "--epsilon", "1"],
        "never",
    );
    let completed = |rs: &[MotorReport]| {
        rs.iter()
            .filter(|r| r.outcome() == Some(MotorOutcome::Completed))
            .count()
    };
    let domain = p.domain();
    let node = domain.node("e2e-truth").unwrap();
    let truths = Receiver::<GroundTruth>::new(&node).unwrap();
    let reports = motor_reports(&p, Duration::from_secs(30), |rs| completed(rs) >= 40);
    let mut magnets = Vec::new();
    while let Some(t) = truths.receive().unwrap() {
        magnets.push(t.magnet_mm);
    }
    assert!(completed(&reports) >= 40, "{reports:?}\nlog:\n{}", p.log());
    let skipped = reports
        .iter()
        .filter(|r| r.outcome() == Some(MotorOutcome::Skipped))
        .count();
    assert_eq!(skipped, 0, "commands met a busy stage: {reports:?}");
    // Each command: Moved, then Completed, then the next command's frame and decision.
    let mut rest_at: Option<u64> = None;
    let mut moved = 0;
    for r in &reports {
        match r.outcome() {
            Some(MotorOutcome::Moved) => {
                moved += 1;
                if let Some(rest) = rest_at.take() {
                    assert!(
                        r.stamps.captured >= rest && r.stamps.learner_published >= rest,
                        "command {} decided on a frame captured at {} ns, before the last \
                         motion ended at {rest} ns",
                        r.command_seq,
                        r.stamps.captured
                    );
                } else {
                    assert!(
                        moved == 1,
                        "command {} sent before the last one ended",
                        r.command_seq
                    );
                }
            }
            Some(MotorOutcome::Completed) => rest_at = Some(r.stamps.acknowledged),
            other => panic!("unexpected report {other:?}: {r:?}"),
        }
    }
    // Some frame caught the magnet between the rest positions of a step.
    let step = pushq_world::WorldConfig::default().step.get();
    let midway = magnets.windows(2).any(|w| {
        let d = dist(w[0], w[1]);
        d > 0.1 && d < step - 0.1
    });
    assert!(
        midway,
        "no frame between rest positions in {} frames",
        magnets.len()
    );
    // The supervisor checks that the domain's files are gone: close ours first.
    drop((truths, node));
    p.stop(libc::SIGINT);
}

/// Commands the motor reports not executed (here every one is answered `Skipped`, as a
/// busy stage answers) are never backed up: no step is learned until the stage executes
/// commands again, and then they are.
#[test]
fn commands_the_stage_did_not_execute_are_never_backed_up() {
    let p = start_paced(
        "notexec",
        &[
            "--pace",
            "realtime",
            "--fps",
            "25",
            "--stage",
            "instant",
            "--no-motor-report",
        ],
        &["--fresh"],
        "never",
    );
    let domain = p.domain();
    let node = domain.node("e2e-motor").unwrap();
    let commands = CommandReceiver::new(&node).unwrap();
    let reports = MotorReportSender::new(&node).unwrap();
    let stats = Receiver::<LearningStats>::new(&node).unwrap();
    let mut last: Option<LearningStats> = None;
    let mut answer =
        |outcome: MotorOutcome, limit: Duration, until: &dyn Fn(&LearningStats) -> bool| {
            let start = Instant::now();
            while start.elapsed() < limit && !last.as_ref().is_some_and(until) {
                commands
                    .drain(|c| {
                        let mut stamps = c.stamps;
                        stamps.motor_received = pushq_messages::monotonic_ns();
                        let mut r = MotorReport::answering(c, stamps, outcome);
                        if outcome == MotorOutcome::Skipped {
                            r.code = 2;
                            reports.send(r).unwrap();
                        } else {
                            stamps.acknowledged = stamps.motor_received;
                            let r = MotorReport::answering(c, stamps, MotorOutcome::Moved);
                            reports.send(r).unwrap();
                            let r = MotorReport::answering(c, stamps, MotorOutcome::Completed);
                            reports.send(r).unwrap();
                        }
                    })
                    .unwrap();
                while let Some(s) = stats.receive().unwrap() {
                    last = Some(*s);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            last
        };
    let skipped = answer(MotorOutcome::Skipped, Duration::from_secs(20), &|s| {
        s.not_executed >= 50
    })
    .unwrap_or_else(|| panic!("no stats; log:\n{}", p.log()));
    assert!(skipped.not_executed >= 50, "{skipped:?}; log:\n{}", p.log());
    assert_eq!(
        skipped.steps, 0,
        "steps backed up from skipped commands: {skipped:?}"
    );
    let base = skipped.not_executed;
    let executed = answer(MotorOutcome::Completed, Duration::from_secs(20), &|s| {
        s.steps >= 50
    })
    .unwrap();
    assert!(executed.steps >= 50, "{executed:?}");
    assert!(
        executed.not_executed <= base + 2,
        "executed commands counted as not executed: {executed:?} after {base}"
    );
    drop((stats, reports, commands, node));
    p.stop(libc::SIGINT);
}
