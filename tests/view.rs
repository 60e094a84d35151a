//! pushq-view end to end: a real sim + tracker + learner, the view saving an `.rrd`, and
//! the file read back with Rerun's own Python SDK (the venv `launch/test` creates) and
//! compared with what the test itself received on `pushq/state` and with the table.
//! Also the refusals of a domain with no pipeline (pushq-view, pushq-record), and the web
//! viewer pushq-view starts: on loopback unless `--web-bind` opens it, gone when pushq-view
//! ends, however it ends (`ss -ltnp`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pushq_e2e::{
    DomainProcesses, command, eventually, run, signal, spawn_in_domain, stderr, unique_domain,
    wait_with_limit,
};
use pushq_messages::{Domain, StateReceiver};

/// The venv `launch/test` creates (iceoryx2 and rerun-sdk); PUSHQ_PYTHON overrides it.
fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("PUSHQ_PYTHON") {
        return p.into();
    }
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python");
    assert!(
        py.exists(),
        "{} missing: run ./launch/test (it creates the venv with rerun-sdk==0.36.3)",
        py.display()
    );
    py
}

/// The venv's viewer binary (`rerun` of rerun-sdk 0.36.3, next to [`python`]).
fn rerun_bin() -> PathBuf {
    python().with_file_name("rerun")
}

/// Reads an .rrd with the Rerun SDK and prints, as JSON, what each entity holds per frame.
const READ_RRD: &str = r#"
import json, sys
import numpy as np
import rerun as rr

out = {"images": {}, "balls": {}, "actions": [], "scalars": {}, "value_maps": [],
       "greedy": []}
for ch in rr.experimental.RrdReader(sys.argv[1]).stream():
    rb = ch.to_record_batch()
    cols = {n: rb.column(n).to_pylist() for n in rb.schema.names
            if n not in ("log_time", "rerun.controls.RowId")}
    path = ch.entity_path
    frames = cols.get("frame", [])
    if path == "/camera/image":
        for f, fmt in zip(frames, cols["Image:format"]):
            out["images"][f] = [fmt[0]["width"], fmt[0]["height"]]
    elif path == "/camera/balls":
        for f, pos, ids in zip(frames, cols["Points2D:positions"], cols["Points2D:labels"]):
            out["balls"][f] = [[int(i), p[0], p[1]] for i, p in zip(ids, pos)]
    elif path == "/camera/action":
        out["actions"] += [l[0] for l in cols["Arrows2D:labels"]]
    elif path.startswith(("/learning/", "/latency/", "/tracking/", "/view/")):
        out["scalars"][path] = out["scalars"].get(path, 0) + len(cols["Scalars:scalars"])
    elif path == "/policy/value_map":
        out["value_maps"] += [[f[0]["width"], f[0]["height"]] for f in cols["Image:format"]]
    elif path == "/greedy_field/actions":
        for origins, vectors in zip(cols["Arrows2D:origins"], cols["Arrows2D:vectors"]):
            out["greedy"].append([[o[0] + v[0] / 2, o[1] + v[1] / 2, v[0], v[1]]
                                  for o, v in zip(origins, vectors)])
print(json.dumps(out))
"#;

/// Checks the greedy arrows against the table with docs/table.md's row layout.
const CHECK_TABLE: &str = r#"
import json, sys
import numpy as np

q = np.load(sys.argv[1])
arrows = json.loads(sys.stdin.read())
dirs = {(1, 0): 0, (1, -1): 1, (0, -1): 2, (-1, -1): 3, (-1, 0): 4, (-1, 1): 5, (0, 1): 6,
        (1, 1): 7}
checked = 0
for x, y, vx, vy in arrows:
    dx, dy = round(x), round(y)
    row = q[(dx + 192) * 287 + (dy + 143)]
    action = dirs[(int(np.sign(round(vx, 3))), int(np.sign(round(vy, 3))))]
    assert row[action] == row.max(), (dx, dy, action, row)
    checked += 1
print(checked)
"#;

fn wait_service(domain: &str, service: &str) {
    let d = Domain::from_name(domain).unwrap();
    assert!(
        eventually(Duration::from_secs(30), || d
            .service_exists(service)
            .unwrap_or(false)),
        "{service} never appeared in {domain}"
    );
}

/// Per frame seq, the (id, px) of every tracked ball the test received.
type SeenBalls = BTreeMap<u64, Vec<(u32, [f64; 2])>>;

/// Every state of `domain` by frame: (id, px) of each ball, until `stop`.
fn watch_states(domain: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<SeenBalls> {
    let domain = Domain::from_name(domain).unwrap();
    std::thread::spawn(move || {
        let node = domain.node("view-test").unwrap();
        let states = StateReceiver::new(&node).unwrap();
        let mut seen = BTreeMap::new();
        while !stop.load(Ordering::Relaxed) {
            states
                .drain(|s| {
                    let balls = s.balls().iter().map(|b| (b.id, b.px)).collect();
                    seen.insert(s.frame_seq, balls);
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        seen
    })
}

fn json(out: &[u8]) -> serde_json::Value {
    serde_json::from_slice(out).unwrap_or_else(|e| {
        panic!("{e}: {}", String::from_utf8_lossy(out));
    })
}

#[test]
fn the_saved_view_holds_the_image_balls_actions_scalars_and_policy() {
    let dir = tempfile::tempdir().unwrap();
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let table = dir.path().join("table");
    let o = run(command("pushq-learner").args([
        "train",
        "--quiet",
        "--steps",
        "300000",
        "--out",
        table.to_str().unwrap(),
    ]));
    assert!(o.status.success(), "{}", stderr(&o));

    let domain = unique_domain("view");
    let mut pipeline = DomainProcesses::new(&domain);
    pipeline.push(spawn_in_domain(
        "pushq-sim",
        &domain,
        &["--pace", "realtime", "--fps", "25"],
        &log("sim"),
    ));
    wait_service(&domain, "pushq/frames");
    pipeline.push(spawn_in_domain(
        "pushq-tracker",
        &domain,
        &[],
        &log("tracker"),
    ));
    wait_service(&domain, "pushq/state");
    // Frozen: the table the view draws is the file the check below reads.
    let learner_args = ["run", "--frozen", "--window", "25", "--out"];
    let mut args: Vec<&str> = learner_args.to_vec();
    args.push(table.to_str().unwrap());
    pipeline.push(spawn_in_domain(
        "pushq-learner",
        &domain,
        &args,
        &log("learner"),
    ));
    wait_service(&domain, "pushq/command");

    let stop = Arc::new(AtomicBool::new(false));
    let watcher = watch_states(&domain, stop.clone());
    let rrd = dir.path().join("view.rrd");
    let mut view = spawn_in_domain(
        "pushq-view",
        &domain,
        &[
            "--save",
            rrd.to_str().unwrap(),
            "--duration-s",
            "8",
            "--table",
            table.to_str().unwrap(),
            "--policy-every-s",
            "1",
        ],
        &log("view"),
    );
    let status = wait_with_limit(&mut view, Duration::from_secs(90));
    let view_log = std::fs::read_to_string(log("view")).unwrap();
    assert!(status.success(), "pushq-view: {view_log}");
    stop.store(true, Ordering::Relaxed);
    let states = watcher.join().unwrap();
    let left = pipeline.stop();
    assert!(left.is_empty(), "files of domain {domain} left: {left:?}");
    assert!(view_log.contains("pushq-view stopped"), "{view_log}");

    let script = dir.path().join("read_rrd.py");
    std::fs::write(&script, READ_RRD).unwrap();
    let o = run(Command::new(python()).arg(&script).arg(&rrd));
    assert!(o.status.success(), "{}", stderr(&o));
    let got = json(&o.stdout);

    // Images: every frame at half size (the sim's 768 x 576).
    let images = got["images"].as_object().unwrap();
    assert!(images.len() >= 50, "{} images; {view_log}", images.len());
    assert!(
        images.values().all(|d| d == &serde_json::json!([384, 288])),
        "{images:?}"
    );

    // Balls: on the frame the tracker measured them, with its ids, at half the pixels.
    let balls = got["balls"].as_object().unwrap();
    let mut matched = 0;
    for (frame, logged) in balls {
        let seq: u64 = frame.parse().unwrap();
        let Some(tracked) = states.get(&seq) else {
            continue;
        };
        let logged = logged.as_array().unwrap();
        assert_eq!(logged.len(), tracked.len(), "frame {seq}");
        for (l, (id, px)) in logged.iter().zip(tracked) {
            assert_eq!(l[0].as_u64(), Some(u64::from(*id)), "frame {seq}: {l}");
            for k in 0..2 {
                let v = l[k + 1].as_f64().unwrap();
                assert!((v - px[k] / 2.0).abs() < 1e-3, "frame {seq}: {l} vs {px:?}");
            }
        }
        matched += 1;
    }
    let first = balls
        .keys()
        .filter_map(|k| k.parse::<u64>().ok())
        .min()
        .unwrap();
    let last = balls
        .keys()
        .filter_map(|k| k.parse::<u64>().ok())
        .max()
        .unwrap();
    let in_window = states.range(first..=last).count();
    assert!(
        matched * 10 >= in_window * 9,
        "{matched} of the {in_window} states of frames {first}..={last} logged; {view_log}"
    );

    // Actions: one arrow per motor report once a tool was seen, named by the chosen action.
    let actions: Vec<&str> = got["actions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    assert!(actions.len() >= 50, "{} arrows", actions.len());
    let names = ["E", "NE", "N", "NW", "W", "SW", "S", "SE", "stop"];
    assert!(actions.iter().all(|a| names.contains(a)), "{actions:?}");
    assert!(actions.iter().any(|a| *a != "stop"), "{actions:?}");

    // Scalars.
    let scalars = got["scalars"].as_object().unwrap();
    for path in [
        "/learning/avg_reward",
        "/learning/epsilon",
        "/learning/steps",
        "/tracking/balls",
        "/tracking/lost",
        "/view/frames_per_s",
        "/view/dropped",
        "/latency/tracker_compute_ms",
        "/latency/e2e_command_ms",
    ] {
        assert!(
            scalars.get(path).and_then(|v| v.as_u64()).unwrap_or(0) > 0,
            "{path} missing: {scalars:?}"
        );
    }

    // Policy: the whole value map, and a greedy field that agrees with the table.
    let maps = got["value_maps"].as_array().unwrap();
    assert!(!maps.is_empty(), "no value map; {view_log}");
    assert!(
        maps.iter().all(|m| m == &serde_json::json!([385, 287])),
        "{maps:?}"
    );
    let greedy = got["greedy"].as_array().unwrap();
    let field = greedy.last().unwrap();
    assert!(field.as_array().unwrap().len() > 50, "{field}");
    let check = dir.path().join("check_table.py");
    std::fs::write(&check, CHECK_TABLE).unwrap();
    let mut py = Command::new(python())
        .arg(&check)
        .arg(table.join("q.npy"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    py.stdin
        .take()
        .unwrap()
        .write_all(field.to_string().as_bytes())
        .unwrap();
    let o = py.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn the_view_refuses_a_domain_with_no_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain("viewnone");
    let rrd = dir.path().join("view.rrd");
    let o = run(command("pushq-view")
        .args(["--save", rrd.to_str().unwrap(), "--wait-s", "1"])
        .env("PUSHQ_DOMAIN", &domain));
    assert!(!o.status.success());
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with(&format!(
            "pushq-view: error: domain {domain}: no running pipeline"
        )),
        "{err}"
    );
    assert!(!rrd.exists(), "an empty recording was written");
    let d = Domain::from_name(&domain).unwrap();
    assert!(d.leftovers().is_empty(), "{:?}", d.leftovers());
    let _ = d.remove_marker();
}

#[test]
fn the_recorder_refuses_a_domain_with_no_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let domain = unique_domain("recnone");
    let out = dir.path().join("rec");
    let o = run(command("pushq-record")
        .args(["--out", out.to_str().unwrap(), "--wait-s", "1"])
        .env("PUSHQ_DOMAIN", &domain));
    assert!(!o.status.success());
    let err = stderr(&o);
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.starts_with(&format!(
            "pushq-record: error: domain {domain}: no running pipeline"
        )),
        "{err}"
    );
    assert!(!out.exists(), "an empty recording was left");
    let d = Domain::from_name(&domain).unwrap();
    assert!(
        eventually(Duration::from_secs(2), || d.leftovers().is_empty()),
        "{:?}",
        d.leftovers()
    );
    let _ = d.remove_marker();
}

/// Listening TCP sockets (`ss -ltnpH`): (local address, port, pids holding it).
fn listeners() -> Vec<(String, u16, Vec<u32>)> {
    let o = run(Command::new("ss").args(["-ltnpH"]));
    assert!(o.status.success(), "ss: {}", stderr(&o));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| {
            let local = l.split_whitespace().nth(3)?;
            let (addr, port) = local.rsplit_once(':')?;
            let pids = l
                .split("pid=")
                .skip(1)
                .filter_map(|p| p.split(',').next()?.parse().ok())
                .collect();
            Some((addr.to_string(), port.parse().ok()?, pids))
        })
        .collect()
}

/// The process group of `pid`, from /proc (None once it is gone).
fn pgid_of(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command's `)`: state, ppid, pgrp.
    stat.rsplit(") ").next()?.split(' ').nth(2)?.parse().ok()
}

/// Whether a process of group `pgid` is alive (zombies included until reaped).
fn group_alive(pgid: u32) -> bool {
    // SAFETY: kill(2) with signal 0 only checks for existence.
    unsafe { libc::killpg(pgid as libc::pid_t, 0) == 0 }
}

/// Two free consecutive ports on loopback (the web page and the viewer's gRPC proxy).
fn free_ports() -> u16 {
    for _ in 0..100 {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let p = l.local_addr().unwrap().port();
        if p < u16::MAX && std::net::TcpListener::bind(("0.0.0.0", p + 1)).is_ok() {
            return p;
        }
    }
    panic!("no two free consecutive ports");
}

/// A child killed and reaped if the test fails while it runs (its viewer then ends with it).
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The viewer's process group, from the line pushq-view logs when it starts it.
fn viewer_pgid(log: &Path) -> Option<u32> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().find(|l| l.contains("web viewer on"))?;
    line.split("pgid=")
        .nth(1)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[test]
fn web_viewers_listen_on_loopback_and_end_with_the_view() {
    let dir = tempfile::tempdir().unwrap();
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let domain = unique_domain("viewweb");
    let mut pipeline = DomainProcesses::new(&domain);
    pipeline.push(spawn_in_domain(
        "pushq-sim",
        &domain,
        &["--pace", "realtime", "--fps", "25"],
        &log("sim"),
    ));
    wait_service(&domain, "pushq/frames");

    // (how pushq-view ends, extra arguments, the address its viewer must listen on)
    let rounds: [(libc::c_int, &[&str], &str); 4] = [
        (libc::SIGINT, &[], "127.0.0.1"),
        (libc::SIGTERM, &[], "127.0.0.1"),
        // Killed outright: the viewer's parent-death signal ends it.
        (libc::SIGKILL, &[], "127.0.0.1"),
        // Opened on purpose.
        (libc::SIGINT, &["--web-bind", "0.0.0.0"], "0.0.0.0"),
    ];
    for (n, (sig, extra, want)) in rounds.iter().enumerate() {
        let port = free_ports();
        let view_log = log(&format!("view{n}"));
        let mut args = vec!["--web".to_string(), port.to_string()];
        args.extend(["--viewer".to_string(), rerun_bin().display().to_string()]);
        args.extend(["--table", "none"].map(String::from));
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let mut view = KillOnDrop(spawn_in_domain("pushq-view", &domain, &args, &view_log));
        let text = || std::fs::read_to_string(&view_log).unwrap_or_default();
        let mut pgid = None;
        assert!(
            eventually(Duration::from_secs(30), || {
                pgid = pgid.or_else(|| viewer_pgid(&view_log));
                let ports: Vec<u16> = listeners()
                    .into_iter()
                    .filter(|(_, _, pids)| {
                        pids.iter().any(|p| pgid.is_some() && pgid_of(*p) == pgid)
                    })
                    .map(|(_, p, _)| p)
                    .collect();
                ports.contains(&port) && ports.contains(&(port + 1))
            }),
            "round {n}: the viewer never listened on {port} and {}: {}",
            port + 1,
            text()
        );
        let pgid = pgid.unwrap();
        // Every socket the viewer's processes listen on, on the address asked for only.
        let mine: Vec<(String, u16)> = listeners()
            .into_iter()
            .filter(|(_, _, pids)| pids.iter().any(|p| pgid_of(*p) == Some(pgid)))
            .map(|(a, p, _)| (a, p))
            .collect();
        assert!(
            mine.iter().all(|(a, _)| a == want),
            "round {n}: listeners {mine:?}, expected all on {want}"
        );
        signal(&view.0, *sig);
        let status = wait_with_limit(&mut view.0, Duration::from_secs(20));
        if *sig != libc::SIGKILL {
            assert!(
                status.success(),
                "round {n}: pushq-view {status}: {}",
                text()
            );
        }
        assert!(
            eventually(Duration::from_secs(10), || !group_alive(pgid)),
            "round {n}: the viewer (process group {pgid}) outlived pushq-view"
        );
        let left: Vec<_> = listeners()
            .into_iter()
            .filter(|(_, p, _)| *p == port || *p == port + 1)
            .collect();
        assert!(left.is_empty(), "round {n}: still listening: {left:?}");
    }
    let left = pipeline.stop();
    assert!(left.is_empty(), "files of domain {domain} left: {left:?}");
}
