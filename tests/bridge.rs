//! The loop across two hosts: two network namespaces, a rig host (pushq-sim with its
//! real-time GRBL stage, tracker, bridge; iceoryx2 domain A) and a learner host (bridge,
//! learner; domain B), each under its own pushq-supervisor. Over a veth pair the loop
//! closes over Zenoh, the link is cut for 3 s (`ip link set down`) and must flow again
//! within a second of its return; over a link delaying every packet 5 ms ± 2 ms (a lab
//! network) the loop keeps its step rate; a Python Zenoh client on the learner host prints
//! the rig's states. Needs root (`ip netns`): without it they fail.

use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use pushq_e2e::netns::{Hosts, bridge_process, rig_endpoint};
use pushq_e2e::{
    DomainProcesses, Supervised, eventually, launch_process, python, spawn_in_domain,
    unique_domain, wait_with_limit,
};
use pushq_messages::iceoryx2::prelude::{Node as IoxNode, ipc};
use pushq_messages::{
    GroundTruth, LearningStats, MotorOutcome, MotorReport, Receiver, monotonic_ns,
};

type Node = IoxNode<ipc::Service>;

/// The namespace tests run one at a time: each is a whole pipeline on two hosts, and two
/// at once on 2 cores would measure each other.
static TWO_HOSTS: Mutex<()> = Mutex::new(());

fn two_hosts() -> std::sync::MutexGuard<'static, ()> {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    assert!(
        root,
        "the bridge tests need root for ip netns and veth pairs: run them as root"
    );
    TWO_HOSTS.lock().unwrap_or_else(|e| e.into_inner())
}

/// A bridge of the two hosts with a status line a second.
fn bridge(out: &str, inc: &str, way: &str) -> String {
    bridge_process(out, inc, way, &["--status-interval-s", "1"])
}

/// The rig host: sim at 25 frames/s with its GRBL stage, tracker, bridge listening.
fn start_rig(hosts: &Hosts, dir: &Path) -> Supervised {
    let rig = Hosts::supervise(
        &hosts.rig,
        dir,
        "rig",
        &unique_domain("bridge-rig"),
        &[
            launch_process(
                "sim",
                "pushq-sim",
                &["--pace", "realtime", "--fps", "25"],
                &["pushq/frames"],
            ),
            launch_process("tracker", "pushq-tracker", &[], &["pushq/state"]),
            bridge("state,motor", "command,stats", "listen"),
        ]
        .concat(),
    );
    let a = rig.domain();
    assert!(
        eventually(Duration::from_secs(30), || a
            .service_exists("pushq/frames")
            .unwrap_or(false)),
        "the rig did not start:\n{}",
        rig.log()
    );
    rig
}

/// [`start_rig`] and the learner host: bridge connecting, `pushq-learner run --fresh`.
fn start_both(hosts: &Hosts, dir: &Path) -> (Supervised, Supervised) {
    let rig = start_rig(hosts, dir);
    let learner_out = dir.join("learner");
    let learner = Hosts::supervise(
        &hosts.learner,
        dir,
        "learner",
        &unique_domain("bridge-lrn"),
        &[
            bridge("command,stats", "state,motor", "connect"),
            launch_process(
                "learner",
                "pushq-learner",
                &["run", "--fresh", "--out", learner_out.to_str().unwrap()],
                &[],
            ),
        ]
        .concat(),
    );
    let b = learner.domain();
    assert!(
        eventually(Duration::from_secs(30), || b
            .service_exists("pushq/command")
            .unwrap_or(false)),
        "the learner host did not start:\n{}",
        learner.log()
    );
    (rig, learner)
}

/// What the test sees of both domains, polled every 2 ms.
struct Watch {
    truth: Receiver<GroundTruth>,
    /// Reports as the learner host gets them (they crossed the link).
    reports: Receiver<MotorReport>,
    stats: Receiver<LearningStats>,
    /// (seen at, magnet position) of every truth on the rig.
    magnet: Vec<(Instant, [f64; 2])>,
    /// (seen at, report) on the learner host.
    crossed: Vec<(Instant, MotorReport)>,
    /// The learner's newest stats.
    last: LearningStats,
}

impl Watch {
    /// Watches the rig's domain and the learner host's.
    fn new(rig: &Node, learner: &Node) -> Watch {
        Watch {
            truth: Receiver::new(rig).unwrap(),
            reports: Receiver::new(learner).unwrap(),
            stats: Receiver::new(learner).unwrap(),
            magnet: Vec::new(),
            crossed: Vec::new(),
            last: LearningStats::default(),
        }
    }

    fn poll_for(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.poll();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn poll(&mut self) {
        let now = Instant::now();
        while let Some(t) = self.truth.receive().unwrap() {
            self.magnet.push((now, t.magnet_mm));
        }
        while let Some(r) = self.reports.receive().unwrap() {
            self.crossed.push((now, *r));
        }
        while let Some(s) = self.stats.receive().unwrap() {
            self.last = *s;
        }
    }

    fn completed(&self) -> usize {
        self.crossed
            .iter()
            .filter(|(_, r)| r.outcome() == Some(MotorOutcome::Completed))
            .count()
    }
}

/// The loop closes across the hosts: the rig's reports, second ones (Completed) included,
/// reach the learner, and the learner counts steps.
fn loop_closes(w: &mut Watch, rig: &Supervised, learner: &Supervised) {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(40) && (w.completed() < 25 || w.last.steps == 0) {
        w.poll_for(Duration::from_millis(50));
    }
    assert!(
        w.completed() >= 25 && w.last.steps > 0,
        "{} Completed reports crossed, {} learner steps in {:?}\nrig:\n{}\nlearner:\n{}",
        w.completed(),
        w.last.steps,
        start.elapsed(),
        rig.log(),
        learner.log()
    );
}

/// What the loop did over one stretch of time.
#[derive(Debug)]
struct Stretch {
    /// Frames the rig's sim showed (one truth each).
    frames: usize,
    steps: u64,
    unanswered: u64,
    /// One way across the link, from the reports' stamps (one machine, one clock):
    /// the state (tracker_published -> learner_received) and its command
    /// (learner_published -> motor_received), sorted.
    state_leg: Vec<Duration>,
    command_leg: Vec<Duration>,
}

impl Stretch {
    fn watch(w: &mut Watch, d: Duration) -> Stretch {
        let (frames, crossed, stats) = (w.magnet.len(), w.crossed.len(), w.last);
        w.poll_for(d);
        let leg = |a: u64, b: u64| (a != 0 && b >= a).then(|| Duration::from_nanos(b - a));
        let reports = &w.crossed[crossed..];
        let mut state_leg: Vec<Duration> = reports
            .iter()
            .filter_map(|(_, r)| leg(r.stamps.tracker_published, r.stamps.learner_received))
            .collect();
        let mut command_leg: Vec<Duration> = reports
            .iter()
            .filter_map(|(_, r)| leg(r.stamps.learner_published, r.stamps.motor_received))
            .collect();
        state_leg.sort();
        command_leg.sort();
        Stretch {
            frames: w.magnet.len() - frames,
            steps: w.last.steps - stats.steps,
            unanswered: w.last.unanswered - stats.unanswered,
            state_leg,
            command_leg,
        }
    }

    fn frames_per_step(&self) -> f64 {
        self.frames as f64 / self.steps.max(1) as f64
    }

    fn median(v: &[Duration]) -> Duration {
        v.get(v.len() / 2).copied().unwrap_or_default()
    }
}

#[test]
fn the_loop_crosses_two_hosts_and_flows_again_after_a_link_cut() {
    let _one = two_hosts();
    let hosts = Hosts::veth();
    let dir = tempfile::tempdir().unwrap();
    let (rig, learner) = start_both(&hosts, dir.path());
    let (a, b) = (rig.domain(), learner.domain());
    let (node_a, node_b) = (a.node("e2e-test").unwrap(), b.node("e2e-test").unwrap());
    let mut w = Watch::new(&node_a, &node_b);

    let start = Instant::now();
    loop_closes(&mut w, &rig, &learner);
    let steps_before = w.last.steps;
    eprintln!(
        "loop closed: {} Completed reports crossed, {} steps, after {:?}",
        w.completed(),
        w.last.steps,
        start.elapsed()
    );

    // Cut the link for 3 s.
    let cut = Instant::now();
    hosts.rig_link(false);
    w.poll_for(Duration::from_secs(3));
    let up = Instant::now();
    let up_ns = monotonic_ns();
    hosts.rig_link(true);

    // The stage stopped in the gap: its last move ended, and the magnet stood still
    // from then until the link came back.
    let during: Vec<&(Instant, [f64; 2])> = w
        .magnet
        .iter()
        .filter(|(t, _)| *t >= cut && *t < up)
        .collect();
    assert!(
        during.len() > 50,
        "the sim kept publishing truth: {}",
        during.len()
    );
    let last_move = during
        .windows(2)
        .filter(|p| p[0].1 != p[1].1)
        .map(|p| p[1].0)
        .max();
    let still_after = last_move.map_or(Duration::ZERO, |t| t - cut);
    assert!(
        still_after < Duration::from_millis(500),
        "the magnet still moved {still_after:?} after the cut"
    );
    let crossed_in_gap = w
        .crossed
        .iter()
        .filter(|(t, _)| *t > cut + Duration::from_millis(200) && *t < up)
        .count();
    assert_eq!(crossed_in_gap, 0, "reports crossed a link that was down");

    // The loop flows again: a command the learner published after the link's return was
    // executed on the rig and its report came back. (One machine: the learner's stamp
    // and this test's clock are the same CLOCK_MONOTONIC.)
    let limit = Duration::from_secs(10);
    let mut back = None;
    while up.elapsed() < limit && back.is_none() {
        w.poll_for(Duration::from_millis(5));
        back = w
            .crossed
            .iter()
            .find(|(_, r)| r.stamps.learner_published > up_ns)
            .map(|(t, _)| *t - up);
    }
    let back = back.unwrap_or_else(|| {
        panic!(
            "no command answered within {limit:?} of the link's return\nrig:\n{}\nlearner:\n{}",
            rig.log(),
            learner.log()
        )
    });
    eprintln!(
        "link cut 3 s: magnet still {still_after:?} after the cut; loop back {back:?} after \
         the link's return"
    );
    assert!(
        back < Duration::from_secs(1),
        "loop back only {back:?} after the link's return\nlearner:\n{}",
        learner.log()
    );
    w.poll_for(Duration::from_secs(3));
    assert!(
        w.last.steps > steps_before,
        "no learner step after the cut: {}",
        w.last.steps
    );
    let learner_log = learner.log();
    for line in ["link up: peer", "link down: peer"] {
        assert!(learner_log.contains(line), "no {line:?}:\n{learner_log}");
    }
    drop(w);
    drop((node_a, node_b));
    learner.stop(libc::SIGINT);
    rig.stop(libc::SIGINT);
}

/// A lab network instead of a veth: every packet both ways held 5 ms ± 2 ms (what `tc
/// netem delay 5ms 2ms` would do on each end, in order). The same pipeline runs 10 s with
/// no delay, then 10 s delayed: the delay is on both legs of every step, no command is
/// lost to it (none unanswered, which a stale refusal would also show), and the step rate
/// holds: each step's path grows by two legs of at most 7 ms, less than one 40 ms frame,
/// so a step may wait one more frame, no more.
#[test]
fn over_a_lab_network_of_5_ms_and_2_ms_jitter_the_loop_keeps_its_step_rate() {
    const MS: Duration = Duration::from_millis(1);
    let _one = two_hosts();
    let hosts = Hosts::delayed();
    let dir = tempfile::tempdir().unwrap();
    let (rig, learner) = start_both(&hosts, dir.path());
    let (a, b) = (rig.domain(), learner.domain());
    let (node_a, node_b) = (a.node("e2e-test").unwrap(), b.node("e2e-test").unwrap());
    let mut w = Watch::new(&node_a, &node_b);
    loop_closes(&mut w, &rig, &learner);

    let plain = Stretch::watch(&mut w, Duration::from_secs(10));
    hosts.set_delay(5 * MS, 2 * MS);
    w.poll_for(Duration::from_secs(1));
    let delayed = Stretch::watch(&mut w, Duration::from_secs(10));
    for (name, s) in [("no delay", &plain), ("5 ms ± 2 ms", &delayed)] {
        eprintln!(
            "{name}: {} frames, {} steps ({:.2} frames a step), {} unanswered; one way: \
             state {:?}..{:?} (median {:?}), command {:?}..{:?} (median {:?})",
            s.frames,
            s.steps,
            s.frames_per_step(),
            s.unanswered,
            s.state_leg.first().copied().unwrap_or_default(),
            s.state_leg.last().copied().unwrap_or_default(),
            Stretch::median(&s.state_leg),
            s.command_leg.first().copied().unwrap_or_default(),
            s.command_leg.last().copied().unwrap_or_default(),
            Stretch::median(&s.command_leg),
        );
    }
    let logs = || format!("rig:\n{}\nlearner:\n{}", rig.log(), learner.log());
    assert!(
        plain.steps >= 20 && delayed.steps >= 20,
        "steps {} then {} in 10 s\n{}",
        plain.steps,
        delayed.steps,
        logs()
    );
    // The delay line is in the path: every state and command crossed it, held at least
    // 5 - 2 ms (with no delay a leg is well under a millisecond).
    for (leg, v) in [
        ("state", &delayed.state_leg),
        ("command", &delayed.command_leg),
    ] {
        assert!(v.len() >= 20, "{leg}: {} reports with both stamps", v.len());
        assert!(v[0] >= 3 * MS, "{leg} leg {:?} < 3 ms: not delayed", v[0]);
    }
    assert!(hosts.packets_delayed() > 0);
    assert_eq!(
        (plain.unanswered, delayed.unanswered),
        (0, 0),
        "commands unanswered (lost, or refused as stale)\n{}",
        logs()
    );
    assert!(
        delayed.frames_per_step() <= plain.frames_per_step() + 1.25,
        "the step rate fell: {:.2} frames a step delayed, {:.2} without\n{}",
        delayed.frames_per_step(),
        plain.frames_per_step(),
        logs()
    );
    drop(w);
    drop((node_a, node_b));
    learner.stop(libc::SIGINT);
    rig.stop(libc::SIGINT);
}

/// python/zenoh_states.py, a Zenoh client written from docs/bridge.md (eclipse-zenoh from
/// PyPI in the venv), run on the learner host: it prints the rig's tracked states, decoded
/// with python/pushq.py, straight from the rig's bridge.
#[test]
fn a_python_zenoh_client_prints_the_rigs_tracked_states_from_the_other_host() {
    let _one = two_hosts();
    let hosts = Hosts::veth();
    let dir = tempfile::tempdir().unwrap();
    let rig = start_rig(&hosts, dir.path());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut client = Hosts::exec(&hosts.learner, python())
        .arg(root.join("python/zenoh_states.py"))
        .args(["--connect", &rig_endpoint(), "--rig", "r1", "--count", "25"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the Python client");
    let status = wait_with_limit(&mut client, Duration::from_secs(60));
    let out = client.wait_with_output().unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(status.success(), "{stderr}\nrig:\n{}", rig.log());
    // "frame_seq ball_count tool_found tool_x tool_y" then x y of each ball.
    let rows: Vec<Vec<f64>> = stdout
        .lines()
        .map(|l| l.split_whitespace().map(|w| w.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 25, "{stdout}");
    assert!(
        rows.windows(2).all(|p| p[1][0] > p[0][0]),
        "frame_seq increases: {stdout}"
    );
    // The sim's default world: 10 balls on a 141.34 x 106.005 mm slide, all tracked.
    let on_slide = |x: f64, y: f64| (-3.0..=144.4).contains(&x) && (-3.0..=109.0).contains(&y);
    for r in &rows {
        assert_eq!(r[1], 10.0, "10 balls: {r:?}");
        assert_eq!(r.len(), 5 + 2 * 10, "{r:?}");
        assert_eq!(r[2], 1.0, "tool found: {r:?}");
        for xy in r[3..].chunks(2) {
            assert!(on_slide(xy[0], xy[1]), "{xy:?} off the slide: {r:?}");
        }
        // Not a zeroed or garbled state: the balls are apart.
        assert!(
            r[5..].chunks(2).any(|xy| xy[0] != r[5] || xy[1] != r[6]),
            "{r:?}"
        );
    }
    rig.stop(libc::SIGINT);
}

/// Zenoh's user-password authentication: a peer with the password the rig's bridge lists
/// gets a link, a peer with a wrong one never does, and the rig's bridge runs on.
#[test]
fn a_peer_without_the_password_gets_no_link() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let rig_password = write("rig.pw", "rig-secret\n");
    let rig_peers = write("rig.peers", "learner:learner-secret\n");
    let good = write("good.pw", "learner-secret\n");
    let bad = write("bad.pw", "guessed\n");
    let learner_peers = write("learner.peers", "rig:rig-secret\n");
    let endpoint = format!("tcp/127.0.0.1:{}", 20_000 + std::process::id() % 20_000);
    let rig_domain = unique_domain("bridge-auth-rig");
    let mut rig = DomainProcesses::new(&rig_domain);
    let rig_log = dir.path().join("rig.log");
    rig.push(spawn_in_domain(
        "pushq-bridge",
        &rig_domain,
        &[
            "--out",
            "state",
            "--in",
            "command",
            "--listen",
            &endpoint,
            "--user",
            "rig",
            "--password-file",
            &rig_password,
            "--peers-file",
            &rig_peers,
        ],
        &rig_log,
    ));
    for (password, expect_link) in [(&bad, false), (&good, true)] {
        let domain = unique_domain("bridge-auth-lrn");
        let mut learner = DomainProcesses::new(&domain);
        let log = dir.path().join(format!("learner-{expect_link}.log"));
        learner.push(spawn_in_domain(
            "pushq-bridge",
            &domain,
            &[
                "--in",
                "state",
                "--out",
                "command",
                "--connect",
                &endpoint,
                "--user",
                "learner",
                "--password-file",
                password,
                "--peers-file",
                &learner_peers,
            ],
            &log,
        ));
        let linked = eventually(Duration::from_secs(4), || {
            std::fs::read_to_string(&log)
                .unwrap_or_default()
                .contains("link up: peer")
        });
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        assert_eq!(linked, expect_link, "password {password}:\n{text}");
        if !expect_link {
            assert!(text.contains("still trying"), "{text}");
        }
        assert!(learner.stop().is_empty());
    }
    let rig_text = std::fs::read_to_string(&rig_log).unwrap();
    assert_eq!(rig_text.matches("link up: peer").count(), 1, "{rig_text}");
    assert!(rig.stop().is_empty(), "{rig_text}");
}
