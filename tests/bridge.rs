//! The loop across two hosts: two network namespaces joined by a veth pair, a rig host
//! (pushq-sim with its real-time GRBL stage, tracker, bridge; iceoryx2 domain A) and a
//! learner host (bridge, learner; domain B), each under its own pushq-supervisor. The loop
//! closes over Zenoh; the link is cut for 3 s (`ip link set down`) and restored, and the
//! loop must flow again within a second of its return. Needs root (`ip netns`).

use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use pushq_e2e::{
    DomainProcesses, bin, eventually, pids_in_domain, signal, spawn_in_domain, unique_domain,
    wait_with_limit,
};
use pushq_messages::{
    Domain, GroundTruth, LearningStats, MotorOutcome, MotorReport, Receiver, monotonic_ns,
};

const RIG_IP: &str = "10.77.0.1";
const LEARNER_IP: &str = "10.77.0.2";

/// Two namespaces and the veth between them, removed on drop.
struct Hosts {
    rig: String,
    learner: String,
    rig_dev: String,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Hosts {
    fn new() -> Hosts {
        let id = std::process::id();
        let h = Hosts {
            rig: format!("pq-rig-{id}"),
            learner: format!("pq-lrn-{id}"),
            rig_dev: format!("pqr{id}"),
        };
        let lrn_dev = format!("pql{id}");
        ip(&["netns", "add", &h.rig]);
        ip(&["netns", "add", &h.learner]);
        ip(&[
            "link", "add", &h.rig_dev, "type", "veth", "peer", "name", &lrn_dev,
        ]);
        ip(&["link", "set", &h.rig_dev, "netns", &h.rig]);
        ip(&["link", "set", &lrn_dev, "netns", &h.learner]);
        for (ns, dev, addr) in [
            (&h.rig, &h.rig_dev, RIG_IP),
            (&h.learner, &lrn_dev, LEARNER_IP),
        ] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        h
    }

    fn rig_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.rig, "link", "set", &self.rig_dev, state]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth pair with it.
        for ns in [&self.rig, &self.learner] {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
    }
}

/// One host's pushq-supervisor, run inside its namespace.
struct Host {
    domain: String,
    child: Child,
    log: std::path::PathBuf,
}

impl Host {
    fn start(ns: &str, dir: &Path, name: &str, domain: &str, processes: &str) -> Host {
        let file = dir.join(format!("{name}.toml"));
        std::fs::write(
            &file,
            format!("domain = \"{domain}\"\nstatus_interval_s = 1.0\n{processes}"),
        )
        .unwrap();
        let log = dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(bin("pushq-supervisor"))
            .arg(&file)
            .env("RUST_LOG", "info")
            .stdin(std::process::Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .expect("start ip netns exec pushq-supervisor");
        Host {
            domain: domain.to_string(),
            child,
            log,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn domain(&self) -> Domain {
        Domain::from_name(&self.domain).unwrap()
    }

    /// Ctrl-C, a clean exit, and no process or file of the domain left.
    fn stop(mut self) {
        signal(&self.child, libc::SIGINT);
        let status = wait_with_limit(&mut self.child, Duration::from_secs(20));
        assert!(
            status.success(),
            "supervisor exit {status}:\n{}",
            self.log()
        );
        assert!(
            eventually(Duration::from_secs(2), || pids_in_domain(&self.domain)
                .is_empty()),
            "processes left: {:?}",
            pids_in_domain(&self.domain)
        );
        let left = self.domain().leftovers();
        assert!(left.is_empty(), "iceoryx2 files left: {left:?}");
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn process(name: &str, program: &str, args: &[&str], ready: &[&str]) -> String {
    let q = |v: &[&str]| {
        v.iter()
            .map(|a| format!("{a:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "\n[[process]]\nname = \"{name}\"\nprogram = \"{}\"\nargs = [{}]\nready = [{}]\n",
        bin(program).display(),
        q(args),
        q(ready)
    )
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
    steps: u64,
}

impl Watch {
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
            self.steps = s.steps;
        }
    }

    fn completed(&self) -> usize {
        self.crossed
            .iter()
            .filter(|(_, r)| r.outcome() == Some(MotorOutcome::Completed))
            .count()
    }
}

#[test]
fn the_loop_crosses_two_hosts_and_flows_again_after_a_link_cut() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("SKIPPED: the bridge test needs root for ip netns and veth pairs");
        return;
    }
    let hosts = Hosts::new();
    let dir = tempfile::tempdir().unwrap();
    let (rig_domain, learner_domain) = (unique_domain("bridge-rig"), unique_domain("bridge-lrn"));
    let endpoint = format!("tcp/{RIG_IP}:7447");
    let rig = Host::start(
        &hosts.rig,
        dir.path(),
        "rig",
        &rig_domain,
        &[
            process(
                "sim",
                "pushq-sim",
                &["--pace", "realtime", "--fps", "25"],
                &["pushq/frames"],
            ),
            process("tracker", "pushq-tracker", &[], &["pushq/state"]),
            process(
                "bridge",
                "pushq-bridge",
                &[
                    "--rig",
                    "r1",
                    "--out",
                    "state,motor",
                    "--in",
                    "command,stats",
                    "--listen",
                    &endpoint,
                    "--insecure",
                    "--status-interval-s",
                    "1",
                ],
                &[],
            ),
        ]
        .concat(),
    );
    let learner_out = dir.path().join("learner");
    let learner = Host::start(
        &hosts.learner,
        dir.path(),
        "learner",
        &learner_domain,
        &[
            process(
                "bridge",
                "pushq-bridge",
                &[
                    "--rig",
                    "r1",
                    "--out",
                    "command,stats",
                    "--in",
                    "state,motor",
                    "--connect",
                    &endpoint,
                    "--insecure",
                    "--status-interval-s",
                    "1",
                ],
                &["pushq/state"],
            ),
            process(
                "learner",
                "pushq-learner",
                &["run", "--fresh", "--out", learner_out.to_str().unwrap()],
                &[],
            ),
        ]
        .concat(),
    );
    let (a, b) = (rig.domain(), learner.domain());
    assert!(
        eventually(Duration::from_secs(30), || {
            a.service_exists("pushq/frames").unwrap_or(false)
                && b.service_exists("pushq/command").unwrap_or(false)
        }),
        "pipelines did not start:\n{}\n{}",
        rig.log(),
        learner.log()
    );
    let (node_a, node_b) = (a.node("e2e-test").unwrap(), b.node("e2e-test").unwrap());
    let mut w = Watch {
        truth: Receiver::new(&node_a).unwrap(),
        reports: Receiver::new(&node_b).unwrap(),
        stats: Receiver::new(&node_b).unwrap(),
        magnet: Vec::new(),
        crossed: Vec::new(),
        steps: 0,
    };

    // The loop closes across the hosts: the rig's reports, second ones (Completed)
    // included, reach the learner, and the learner counts steps.
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(40) && (w.completed() < 25 || w.steps == 0) {
        w.poll_for(Duration::from_millis(50));
    }
    assert!(
        w.completed() >= 25 && w.steps > 0,
        "{} Completed reports crossed, {} learner steps in {:?}\nrig:\n{}\nlearner:\n{}",
        w.completed(),
        w.steps,
        start.elapsed(),
        rig.log(),
        learner.log()
    );
    let steps_before = w.steps;
    eprintln!(
        "loop closed: {} Completed reports crossed, {} steps, after {:?}",
        w.completed(),
        w.steps,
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
        w.steps > steps_before,
        "no learner step after the cut: {}",
        w.steps
    );
    let learner_log = learner.log();
    for line in ["link up: peer", "link down: peer"] {
        assert!(learner_log.contains(line), "no {line:?}:\n{learner_log}");
    }
    drop(w);
    drop((node_a, node_b));
    learner.stop();
    rig.stop();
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
