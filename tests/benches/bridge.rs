//! The loop across two hosts over pushq-bridge: two network namespaces joined by a veth
//! pair (tests' `pushq_e2e::netns`), each host under its own pushq-supervisor. Three parts,
//! each printed with its goal (issue 28) checked in the same run:
//! (a) frame -> command at 25 frames/s, measured by pushq-profile on the rig host;
//! (b) lock-step across hosts, frames/s (then a profiled stretch: where the time goes);
//! (c) the bridge's hop (iceoryx2 -> bridge -> Zenoh -> bridge -> iceoryx2) against a raw
//! `zenoh` put -> subscriber of the same 2672 bytes and a local iceoryx2 hop, interleaved.
//! `cargo bench -p pushq-e2e --bench bridge [-- SECONDS]` (SECONDS for (a) and (c), 30 by
//! default; (b) 10 + 10). Needs root (`ip netns`). The bench re-executes itself as (c)'s
//! two peers (env `PUSHQ_BRIDGE_BENCH_PEER`), one in each namespace.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, ChildStdout, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pushq_e2e::netns::{Hosts, LEARNER_IP, RIG_IP, bridge_process, rig_endpoint};
use pushq_e2e::{
    DomainProcesses, Supervised, bin, eventually, launch_process, unique_domain, wait_with_limit,
};
use pushq_messages::{
    Domain, Receiver, Sender, StateReceiver, Timestamps, TrackedState, monotonic_ns, waitset,
};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

const PEER_ENV: &str = "PUSHQ_BRIDGE_BENCH_PEER";
const GOAL_P50_MS: f64 = 1.5;
const GOAL_P99_MS: f64 = 5.0;
const GOAL_LOCKSTEP_FPS: f64 = 500.0;
const GOAL_HOP_RATIO: f64 = 1.2;
/// (c)'s raw Zenoh key; the bridges use `pushq/<rig>/state` on port 7447.
const RAW_KEY: &str = "bench/raw";
const RAW_PORT: u16 = 7448;
/// (c) sends one message of each case per 40 ms (25 a second each, as the pipeline's
/// states), the cases 13.3 ms apart.
const CYCLE: Duration = Duration::from_millis(40);
/// (c)'s first messages of each case are not counted (connections and caches warming).
const WARM_UP: usize = 25;

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

fn verdict(ok: bool) -> &'static str {
    if ok { "PASS" } else { "FAIL" }
}

/// The `q` quantile of sorted `v` (nearest rank below), in ms.
fn quantile_ms(v: &[u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q) as usize] as f64 / 1e6
}

/// The two hosts' supervisors: rig (`sim_args`, tracker, bridge listening) and learner
/// (bridge connecting, `learner run --fresh` + `learner_args`), up and linked.
fn start_pair(
    hosts: &Hosts,
    dir: &Path,
    sim_args: &[&str],
    learner_args: &[&str],
) -> (Supervised, Supervised) {
    let rig = Hosts::supervise(
        &hosts.rig,
        dir,
        "rig",
        &unique_domain("bbench-rig"),
        &[
            launch_process("sim", "pushq-sim", sim_args, &["pushq/frames"]),
            launch_process("tracker", "pushq-tracker", &[], &["pushq/state"]),
            bridge_process("state,motor", "command,stats", "listen", &[]),
        ]
        .concat(),
    );
    let out = dir.join("learner");
    let mut args = vec!["run", "--fresh", "--out", out.to_str().unwrap()];
    args.extend(learner_args);
    let learner = Hosts::supervise(
        &hosts.learner,
        dir,
        "learner",
        &unique_domain("bbench-lrn"),
        &[
            bridge_process("command,stats", "state,motor", "connect", &[]),
            launch_process("learner", "pushq-learner", &args, &[]),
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
    (rig, learner)
}

/// Ctrl-C to both supervisors (each must leave no process or file), then the domains'
/// 16-byte markers, which iceoryx2 never removes, go too.
fn stop_pair(rig: Supervised, learner: Supervised) {
    let domains = [rig.domain(), learner.domain()];
    learner.stop(libc::SIGINT);
    rig.stop(libc::SIGINT);
    for d in domains {
        let _ = d.purge_if_idle();
    }
}

/// pushq-profile on the rig host for `seconds`; its summary.json and samples.csv.
fn profile(hosts: &Hosts, domain: &str, seconds: f64, out: &Path) -> (serde_json::Value, String) {
    let mut p = Hosts::exec(&hosts.rig, bin("pushq-profile"))
        .args(["--domain", domain, "--quiet", "--duration"])
        .arg(format!("{seconds}"))
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start pushq-profile");
    let status = wait_with_limit(&mut p, Duration::from_secs_f64(seconds + 30.0));
    assert!(status.success(), "pushq-profile: {status}");
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let csv = std::fs::read_to_string(out.join("samples.csv")).expect("samples.csv");
    (serde_json::from_str(&summary).expect("summary.json"), csv)
}

/// (count, p50 ms, p99 ms) of stage `name` in a summary.json.
fn stage(summary: &serde_json::Value, name: &str) -> (u64, f64, f64) {
    let s = summary["stages"]
        .as_array()
        .and_then(|v| v.iter().find(|s| s["name"] == name))
        .unwrap_or_else(|| panic!("no stage {name} in summary.json"));
    let ms = |k: &str| s[k].as_f64().map_or(f64::NAN, |us| us / 1e3);
    (s["count"].as_u64().unwrap_or(0), ms("p50_us"), ms("p99_us"))
}

/// (frame_seq, captured, motor_received) of every chain in samples.csv (0 = not reached).
fn chains(csv: &str) -> Vec<(u64, u64, u64)> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).expect(n);
    let (f, c, m) = (
        col("frame_seq"),
        col("captured_ns"),
        col("motor_received_ns"),
    );
    lines
        .filter_map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let at = |i: usize| v.get(i).and_then(|x| x.parse::<u64>().ok()).unwrap_or(0);
            (at(f) > 0).then(|| (at(f), at(c), at(m)))
        })
        .collect()
}

/// captured -> motor_received of every chain, in ns, sorted: frame to command on the
/// rig's clock alone (both legs across the link), which stays true on two machines,
/// where learner_published is the other host's clock.
fn captured_to_motor(csv: &str) -> Vec<u64> {
    let mut v: Vec<u64> = chains(csv)
        .into_iter()
        .filter(|&(_, c, m)| c > 0 && m > c)
        .map(|(_, c, m)| m - c)
        .collect();
    v.sort_unstable();
    v
}

/// In lock-step, the sim's turn: a command's motor_received -> the next frame's
/// captured (the step, the render, the publish), in ns, sorted.
fn sim_turn(csv: &str) -> Vec<u64> {
    let by_seq: std::collections::HashMap<u64, (u64, u64)> = chains(csv)
        .into_iter()
        .map(|(f, c, m)| (f, (c, m)))
        .collect();
    let mut v: Vec<u64> = by_seq
        .iter()
        .filter_map(|(f, &(_, m))| {
            let (next, _) = by_seq.get(&(f + 1))?;
            (m > 0 && *next > m).then(|| next - m)
        })
        .collect();
    v.sort_unstable();
    v
}

fn print_stages(summary: &serde_json::Value) {
    for name in [
        "frames_transit",
        "tracker_compute",
        "state_transit",
        "learner_compute",
        "command_transit",
        "e2e_command",
    ] {
        let (n, p50, p99) = stage(summary, name);
        println!("    {name:<17} {n:>7} {p50:>9.3} {p99:>9.3}");
    }
}

/// (a): p50 and p99 of frame -> command (pushq-profile's e2e_command).
fn at_camera_pace(hosts: &Hosts, seconds: f64) -> (f64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let (rig, learner) = start_pair(
        hosts,
        dir.path(),
        &["--pace", "realtime", "--fps", "25"],
        &[],
    );
    std::thread::sleep(Duration::from_secs(3));
    let (summary, csv) = profile(hosts, rig.name(), seconds, &dir.path().join("profile"));
    let (n, p50, p99) = stage(&summary, "e2e_command");
    let rig_clock = captured_to_motor(&csv);
    println!(
        "(a) 25 frames/s, sim (GRBL stage) + tracker + bridge | bridge + learner run --fresh; \
         pushq-profile on the rig host for {seconds} s; load at end {}",
        load()
    );
    println!(
        "    {:<17} {:>7} {:>9} {:>9}",
        "stage", "count", "p50 ms", "p99 ms"
    );
    print_stages(&summary);
    println!(
        "    {:<17} {:>7} {:>9.3} {:>9.3}   (captured -> motor_received: rig clock only)",
        "frame->rig",
        rig_clock.len(),
        quantile_ms(&rig_clock, 0.5),
        quantile_ms(&rig_clock, 0.99)
    );
    assert!(
        n > 0,
        "no command measured\n{}\n{}",
        rig.log(),
        learner.log()
    );
    stop_pair(rig, learner);
    (p50, p99)
}

/// (b): frames/s in lock-step over `seconds`, then the same stretch profiled.
fn lock_step(hosts: &Hosts, seconds: f64) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let (rig, learner) = start_pair(hosts, dir.path(), &["--pace", "lockstep"], &["--frozen"]);
    let domain = rig.domain();
    let node = domain.node("bench").unwrap();
    let states = StateReceiver::new(&node).unwrap();
    let newest = |wait: bool| loop {
        if let Some(s) = states.latest().unwrap() {
            return s.frame_seq;
        }
        assert!(wait, "no state");
        std::thread::sleep(Duration::from_millis(1));
    };
    std::thread::sleep(Duration::from_secs(2));
    let (seq0, t0) = (newest(true), Instant::now());
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (seq1, t1) = (newest(true), Instant::now());
    let fps = (seq1 - seq0) as f64 / (t1 - t0).as_secs_f64();
    drop(states);
    drop(node);
    let (summary, csv) = profile(hosts, rig.name(), seconds, &dir.path().join("profile"));
    let turn = sim_turn(&csv);
    println!(
        "(b) lock-step, sim + tracker + bridge | bridge + learner run --fresh --frozen: \
         {fps:.0} frames/s over {seconds} s (frames {seq0}..{seq1}); load at end {}",
        load()
    );
    println!(
        "    then {seconds} s with pushq-profile on the rig host (it costs the loop < 5 %, \
         docs/performance.md):"
    );
    println!(
        "    {:<17} {:>7} {:>9} {:>9}",
        "stage", "count", "p50 ms", "p99 ms"
    );
    print_stages(&summary);
    println!(
        "    {:<17} {:>7} {:>9.3} {:>9.3}   (motor_received -> next frame's captured)",
        "sim turn",
        turn.len(),
        quantile_ms(&turn, 0.5),
        quantile_ms(&turn, 0.99)
    );
    stop_pair(rig, learner);
    fps
}

/// The Zenoh settings pushq-bridge's `BridgeConfig::zenoh` makes with its default lease
/// (peer, exactly these endpoints, no scouting), so the raw case differs only in what the
/// bridge adds.
fn zenoh_config(listen: &[String], connect: &[String]) -> zenoh::Config {
    let list = |v: &[String]| serde_json::to_string(v).unwrap();
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", list(connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("transport/link/tx/lease", "1000".into()),
        ("transport/link/tx/keep_alive", "4".into()),
        ("transport/unicast/open_timeout", "1000".into()),
        ("transport/unicast/accept_timeout", "1000".into()),
        (
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 250, period_increase_factor: 2}".into(),
        ),
    ] {
        c.insert_json5(k, &v)
            .unwrap_or_else(|e| panic!("zenoh {k}: {e}"));
    }
    c
}

/// Offset of `stamps.tracker_published` in a TrackedState's bytes: (c)'s send stamp.
const STAMP_AT: usize = std::mem::offset_of!(TrackedState, stamps)
    + std::mem::offset_of!(Timestamps, tracker_published);

/// A state with 10 balls, `seq`, stamped now, and its bytes (docs/messages.md's layout).
fn stamped(seq: u64) -> TrackedState {
    let mut s = TrackedState::empty(seq, Timestamps::NONE);
    s.ball_count = 10;
    for (i, b) in s.balls.iter_mut().take(10).enumerate() {
        b.id = i as u32;
        b.mm = [10.0 + 12.0 * i as f64, 50.0];
    }
    s.stamps.tracker_published = monotonic_ns();
    s
}

fn bytes_of(s: &TrackedState) -> Vec<u8> {
    // SAFETY: TrackedState is repr(C) without padding (docs/messages.md, asserted by
    // pushq-bridge's wire module); its bytes are all initialised.
    unsafe {
        std::slice::from_raw_parts(
            (s as *const TrackedState).cast::<u8>(),
            size_of::<TrackedState>(),
        )
    }
    .to_vec()
}

/// (c)'s sender, on the rig host: raw Zenoh (listening on RAW_PORT), a state into the rig
/// domain (bridge A carries it), a state into domain C (a local iceoryx2 hop), in turn,
/// from "go" on stdin for the given seconds.
fn peer_pub(domain_a: &str, domain_c: &str, seconds: f64) {
    let session = zenoh::open(zenoh_config(&[format!("tcp/{RIG_IP}:{RAW_PORT}")], &[]))
        .wait()
        .expect("zenoh session");
    let publisher = session
        .declare_publisher(RAW_KEY)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .expect("publisher");
    let (a, c) = (
        Domain::from_name(domain_a).unwrap(),
        Domain::from_name(domain_c).unwrap(),
    );
    let (node_a, node_c) = (a.node("bench-pub").unwrap(), c.node("bench-pub").unwrap());
    let (to_bridge, to_local) = (
        Sender::<TrackedState>::new(&node_a).unwrap(),
        Sender::<TrackedState>::new(&node_c).unwrap(),
    );
    println!("ready");
    let mut line = String::new();
    std::io::stdin().read_line(&mut line).unwrap();
    let start = Instant::now();
    let mut seq = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        for case in 0..3 {
            let due = start + CYCLE * seq as u32 + CYCLE * case / 3;
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let s = stamped(seq);
            match case {
                0 => publisher.put(bytes_of(&s)).wait().expect("put"),
                1 => to_bridge.send(s).expect("send"),
                _ => to_local.send(s).expect("send"),
            }
        }
        seq += 1;
    }
    println!("done {seq}");
    drop((to_bridge, to_local, node_a, node_c));
    session.close().wait().expect("close");
}

/// (c)'s receiver, on the learner host: raw Zenoh (connecting to the sender) stamped in its
/// callback; the bridge's states in domain B and the local ones in domain C woken by a
/// WaitSet, as a pushq process is. Prints `raw|bridge|local NS` lines on "stop".
fn peer_sub(domain_b: &str, domain_c: &str) {
    let session = zenoh::open(zenoh_config(&[], &[format!("tcp/{RIG_IP}:{RAW_PORT}")]))
        .wait()
        .expect("zenoh session");
    let raw = Arc::new(Mutex::new(Vec::<u64>::new()));
    let sink = raw.clone();
    let _sub = session
        .declare_subscriber(RAW_KEY)
        .callback(move |sample| {
            let now = monotonic_ns();
            let b = sample.payload().to_bytes();
            let sent = u64::from_ne_bytes(b[STAMP_AT..STAMP_AT + 8].try_into().unwrap());
            sink.lock().unwrap().push(now - sent);
        })
        .wait()
        .expect("subscriber");
    let (b, c) = (
        Domain::from_name(domain_b).unwrap(),
        Domain::from_name(domain_c).unwrap(),
    );
    let (node_b, node_c) = (b.node("bench-sub").unwrap(), c.node("bench-sub").unwrap());
    let (bridged, local) = (
        Receiver::<TrackedState>::new(&node_b).unwrap(),
        Receiver::<TrackedState>::new(&node_c).unwrap(),
    );
    while session.info().peers_zid().wait().next().is_none() {
        std::thread::sleep(Duration::from_millis(10));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::stdin().read_line(&mut line);
        flag.store(true, Ordering::Relaxed);
    });
    println!("ready");
    let ws = waitset().unwrap();
    let (gb, gc) = (bridged.attach(&ws).unwrap(), local.attach(&ws).unwrap());
    let tick = ws.attach_interval(Duration::from_millis(50)).unwrap();
    let (mut via_bridge, mut via_local) = (Vec::new(), Vec::new());
    pushq_messages::run(&ws, |id| -> Result<bool, pushq_messages::MessagesError> {
        for (guard, rx, out) in [
            (&gb, &bridged, &mut via_bridge),
            (&gc, &local, &mut via_local),
        ] {
            if id.has_event_from(guard) {
                rx.drain(|s| out.push(monotonic_ns() - s.stamps.tracker_published))?;
            }
        }
        Ok(!(id.has_event_from(&tick) && stop.load(Ordering::Relaxed)))
    })
    .unwrap();
    let mut out = std::io::stdout().lock();
    for (name, v) in [
        ("raw", raw.lock().unwrap().clone()),
        ("bridge", via_bridge),
        ("local", via_local),
    ] {
        for ns in v {
            writeln!(out, "{name} {ns}").unwrap();
        }
    }
}

/// A peer of (c): this bench again, on host `ns`.
fn spawn_peer(ns: &str, role: &str, args: &[&str]) -> (Child, ChildStdin, BufReader<ChildStdout>) {
    let mut child = Hosts::exec(ns, std::env::current_exe().unwrap())
        .args(args)
        .env(PEER_ENV, role)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start a peer");
    let stdin = child.stdin.take().unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready", "peer {role}");
    (child, stdin, stdout)
}

/// (c): one-way hop latencies in ns, sorted: (raw Zenoh, the bridge's, local iceoryx2).
fn hops(hosts: &Hosts, seconds: f64) -> [Vec<u64>; 3] {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        unique_domain("bbench-a"),
        unique_domain("bbench-b"),
        unique_domain("bbench-c"),
    );
    let endpoint = rig_endpoint();
    let mut bridges = Vec::new();
    for (ns, domain, args) in [
        (&hosts.rig, &a, ["--out", "state", "--listen"]),
        (&hosts.learner, &b, ["--in", "state", "--connect"]),
    ] {
        let mut d = DomainProcesses::new(domain);
        let log = std::fs::File::create(dir.path().join(format!("{domain}.log"))).unwrap();
        d.push(
            Hosts::exec(ns, bin("pushq-bridge"))
                .args(["--rig", "r1"])
                .args(args)
                .args([&endpoint, "--insecure"])
                .env("PUSHQ_DOMAIN", domain)
                .env("RUST_LOG", "info")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .expect("start pushq-bridge"),
        );
        bridges.push(d);
    }
    let learner_log = dir.path().join(format!("{b}.log"));
    assert!(
        eventually(Duration::from_secs(20), || std::fs::read_to_string(
            &learner_log
        )
        .unwrap_or_default()
        .contains("link up")),
        "bridges not linked"
    );
    let (mut publ, mut pub_in, mut pub_out) =
        spawn_peer(&hosts.rig, "pub", &[&a, &c, &format!("{seconds}")]);
    let (mut sub, mut sub_in, sub_out) = spawn_peer(&hosts.learner, "sub", &[&b, &c]);
    writeln!(pub_in, "go").unwrap();
    let mut line = String::new();
    pub_out.read_line(&mut line).unwrap();
    assert!(line.starts_with("done"), "pub: {line}");
    wait_with_limit(&mut publ, Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(500));
    writeln!(sub_in, "stop").unwrap();
    let mut got: [Vec<u64>; 3] = Default::default();
    for l in sub_out.lines() {
        let l = l.unwrap();
        let (name, ns) = l.split_once(' ').unwrap();
        let i = ["raw", "bridge", "local"]
            .iter()
            .position(|n| *n == name)
            .unwrap();
        got[i].push(ns.parse().unwrap());
    }
    let status = wait_with_limit(&mut sub, Duration::from_secs(10));
    assert!(status.success(), "sub: {status}");
    for d in bridges {
        assert!(d.stop().is_empty(), "bridge files left");
    }
    assert!(DomainProcesses::new(&c).stop().is_empty());
    for v in &mut got {
        let n = v.len().min(WARM_UP);
        v.drain(..n);
        v.sort_unstable();
    }
    got
}

fn main() {
    if let Ok(role) = std::env::var(PEER_ENV) {
        let args: Vec<String> = std::env::args().skip(1).collect();
        match role.as_str() {
            "pub" => peer_pub(&args[0], &args[1], args[2].parse().unwrap()),
            _ => peer_sub(&args[0], &args[1]),
        }
        return;
    }
    // SAFETY: geteuid has no preconditions.
    assert!(
        unsafe { libc::geteuid() } == 0,
        "the bridge bench needs root for ip netns and veth pairs"
    );
    let seconds = std::env::args()
        .skip(1)
        .find_map(|a| a.parse::<f64>().ok())
        .unwrap_or(30.0);
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "pushq-bridge across two network namespaces ({RIG_IP} <-> {LEARNER_IP}, veth), \
         {cpus} CPUs, load at start {}",
        load()
    );
    let hosts = Hosts::veth();
    let (p50, p99) = at_camera_pace(&hosts, seconds);
    let fps = lock_step(&hosts, 10.0);
    let [raw, bridged, local] = hops(&hosts, seconds);
    println!(
        "(c) one hop of a 2672-byte state, each case 25 a second, interleaved, {seconds} s; \
         load at end {}",
        load()
    );
    println!(
        "    {:<44} {:>7} {:>9} {:>9} {:>9}",
        "hop", "count", "p50 ms", "p99 ms", "mean ms"
    );
    for (name, v) in [
        ("raw zenoh put -> subscriber callback", &raw),
        ("bridge: iceoryx2 -> 2 bridges -> iceoryx2", &bridged),
        ("local iceoryx2 send -> WaitSet (one host)", &local),
    ] {
        let mean = v.iter().sum::<u64>() as f64 / v.len().max(1) as f64 / 1e6;
        println!(
            "    {name:<44} {:>7} {:>9.3} {:>9.3} {mean:>9.3}",
            v.len(),
            quantile_ms(v, 0.5),
            quantile_ms(v, 0.99)
        );
    }
    let ratio = quantile_ms(&bridged, 0.5) / quantile_ms(&raw, 0.5);
    println!();
    println!(
        "frame -> command p50 {p50:.3} ms   goal <= {GOAL_P50_MS} ms   {}",
        verdict(p50 <= GOAL_P50_MS)
    );
    println!(
        "frame -> command p99 {p99:.3} ms   goal <= {GOAL_P99_MS} ms   {}",
        verdict(p99 <= GOAL_P99_MS)
    );
    println!(
        "lock-step           {fps:.0} frames/s   goal >= {GOAL_LOCKSTEP_FPS}   {}",
        verdict(fps >= GOAL_LOCKSTEP_FPS)
    );
    println!(
        "bridge hop / raw    {ratio:.2} (p50)   goal <= {GOAL_HOP_RATIO}   {}",
        verdict(ratio <= GOAL_HOP_RATIO)
    );
}
