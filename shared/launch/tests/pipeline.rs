//! The pipeline with real child processes (`/bin/sh` scripts): output attribution, the
//! domain variable, restart policies and their counts, reverse-order stop, SIGKILL after
//! the grace period, and no process left behind, grandchildren included.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pushq_launch::{
    DomainChoice, Ended, LaunchFile, LogSink, NoDomain, Pipeline, ProcessSpec, RestartPolicy,
    SignalWaiter, StartError, Stream,
};

type Lines = Arc<Mutex<Vec<(String, Stream, String)>>>;

fn collecting_sink() -> (LogSink, Lines) {
    let lines: Lines = Arc::default();
    let sink_lines = lines.clone();
    let sink: LogSink = Arc::new(move |name: &str, stream, line: &str| {
        sink_lines
            .lock()
            .unwrap()
            .push((name.to_string(), stream, line.to_string()));
    });
    (sink, lines)
}

fn sh(name: &str, script: &str, restart: RestartPolicy, max_restarts: u32) -> ProcessSpec {
    ProcessSpec {
        name: name.into(),
        program: PathBuf::from("/bin/sh"),
        args: vec!["-c".into(), script.into()],
        ready: vec![],
        ready_timeout: Duration::from_secs(10),
        restart,
        max_restarts,
        restart_window: Duration::from_secs(60),
        backoff: Duration::from_millis(1),
        max_backoff: Duration::from_secs(5),
        healthy_after: Duration::from_secs(10),
        cpus: vec![],
        priority: None,
    }
}

fn launch(processes: Vec<ProcessSpec>, grace: Duration) -> LaunchFile {
    LaunchFile {
        path: PathBuf::from("test.toml"),
        domain: DomainChoice::Named("test".into()),
        status_interval: Duration::from_secs(1),
        grace_period: grace,
        processes,
        bridge: None,
    }
}

/// Alive = exists and is not a zombie (a container's init may not reap orphans).
fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => false,
    }
}

/// Polls `cond` until it holds; panics after a generous bound instead of hanging.
fn until(what: &str, mut cond: impl FnMut() -> bool) {
    let give_up = Instant::now() + Duration::from_secs(30);
    while !cond() {
        assert!(Instant::now() < give_up, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn has_line(lines: &Lines, name: &str, stream: Stream, text: &str) -> bool {
    lines
        .lock()
        .unwrap()
        .iter()
        .any(|(n, s, l)| n == name && *s == stream && l == text)
}

/// Polls the pipeline until it ends.
fn until_ended(pipeline: &mut Pipeline) -> Ended {
    let mut ended = None;
    until("the pipeline to end", || match pipeline.poll(&NoDomain) {
        Ok(()) => false,
        Err(e) => {
            ended = Some(e);
            true
        }
    });
    ended.unwrap()
}

#[test]
fn output_lines_are_attributed_to_their_child_and_stream() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, lines) = collecting_sink();
    let file = launch(
        vec![
            sh(
                "alpha",
                "echo hi; echo oops >&2; printf 'no newline'; exec sleep 300",
                RestartPolicy::Never,
                0,
            ),
            sh(
                "beta",
                "echo \"domain=$PUSHQ_DOMAIN\"; exec sleep 300",
                RestartPolicy::Never,
                0,
            ),
        ],
        Duration::from_secs(5),
    );
    let mut pipeline = Pipeline::new(&file, "dom-1", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    until("beta's line", || {
        has_line(&lines, "beta", Stream::Stdout, "domain=dom-1")
    });
    until("alpha's lines", || {
        has_line(&lines, "alpha", Stream::Stdout, "hi")
            && has_line(&lines, "alpha", Stream::Stderr, "oops")
    });
    pipeline.stop(&signals);
    // The unterminated last line is delivered at end of file.
    assert!(has_line(&lines, "alpha", Stream::Stdout, "no newline"));
    assert!(!has_line(&lines, "beta", Stream::Stdout, "hi"));
}

#[test]
fn on_failure_restarts_a_killed_child_and_counts_restarts() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, _) = collecting_sink();
    let file = launch(
        vec![sh("worker", "exec sleep 300", RestartPolicy::OnFailure, 2)],
        Duration::from_secs(5),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    let mut pids = vec![pipeline.children()[0].pid().unwrap()];
    for restarts in 1..=2 {
        let old = *pids.last().unwrap();
        unsafe { libc::kill(old as i32, libc::SIGKILL) };
        until("the restart", || {
            pipeline.poll(&NoDomain).expect("restart expected");
            pipeline.children()[0].pid().is_some_and(|p| p != old)
        });
        assert_eq!(pipeline.children()[0].restarts(), restarts);
        assert!(!alive(old));
        pids.push(pipeline.children()[0].pid().unwrap());
    }
    unsafe { libc::kill(*pids.last().unwrap() as i32, libc::SIGKILL) };
    let ended = until_ended(&mut pipeline);
    assert_eq!(ended.name, "worker");
    assert_eq!(ended.exit.unwrap().signal(), Some(libc::SIGKILL));
    assert!(ended.is_failure());
    assert!(ended.reason.contains("2 of 2 restarts used"), "{ended}");
    pipeline.stop(&signals);
    assert!(pids.iter().all(|&p| !alive(p)));
}

#[test]
fn never_restart_failure_ends_the_pipeline() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, _) = collecting_sink();
    let file = launch(
        vec![
            sh("steady", "exec sleep 300", RestartPolicy::Never, 0),
            sh("sim", "exit 101", RestartPolicy::Never, 3),
        ],
        Duration::from_secs(5),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    let steady = pipeline.children()[0].pid().unwrap();
    let ended = until_ended(&mut pipeline);
    assert_eq!(
        ended.to_string(),
        "sim exited with status 101; restart = never: stopping the pipeline"
    );
    assert!(ended.is_failure());
    assert!(alive(steady));
    let report = pipeline.stop(&signals);
    assert!(
        report.killed.is_empty(),
        "steady stops on SIGINT: {report:?}"
    );
    assert!(!alive(steady));
}

#[test]
fn always_restarts_a_successful_exit_until_out_of_restarts() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, lines) = collecting_sink();
    let file = launch(
        vec![sh("once", "echo run; exit 0", RestartPolicy::Always, 2)],
        Duration::from_secs(1),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    let ended = until_ended(&mut pipeline);
    assert!(!ended.is_failure());
    assert_eq!(pipeline.children()[0].restarts(), 2);
    assert!(ended.reason.contains("2 of 2"), "{ended}");
    let runs = lines
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, _, l)| l == "run")
        .count();
    assert_eq!(runs, 3);
    pipeline.stop(&signals);
}

#[test]
fn on_failure_does_not_restart_a_successful_exit() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, _) = collecting_sink();
    let file = launch(
        vec![sh("done", "exit 0", RestartPolicy::OnFailure, 5)],
        Duration::from_secs(1),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    let ended = until_ended(&mut pipeline);
    assert!(!ended.is_failure());
    assert_eq!(ended.exit.unwrap().code(), Some(0));
    assert_eq!(pipeline.children()[0].restarts(), 0);
    pipeline.stop(&signals);
}

#[test]
fn stop_goes_in_reverse_order_and_kills_what_ignores_sigint() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, lines) = collecting_sink();
    let polite = "trap 'echo bye; exit 0' INT; echo up; while :; do sleep 0.05; done";
    let file = launch(
        vec![
            sh("first", polite, RestartPolicy::Never, 0),
            sh(
                "stubborn",
                "trap '' INT; echo up; exec sleep 300",
                RestartPolicy::Never,
                0,
            ),
            sh("last", polite, RestartPolicy::Never, 0),
        ],
        Duration::from_millis(300),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    // SIGINT before a script installed its trap would kill it instead of saying bye.
    until("every child to be up", || {
        ["first", "stubborn", "last"]
            .iter()
            .all(|n| has_line(&lines, n, Stream::Stdout, "up"))
    });
    let pids: Vec<u32> = pipeline
        .children()
        .iter()
        .map(|c| c.pid().unwrap())
        .collect();
    let report = pipeline.stop(&signals);
    assert_eq!(report.killed, ["stubborn"]);
    assert!(!report.hurried);
    let byes: Vec<String> = lines
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, _, l)| l == "bye")
        .map(|(n, _, _)| n.clone())
        .collect();
    assert_eq!(byes, ["last", "first"]);
    assert!(pids.iter().all(|&p| !alive(p)));
}

#[test]
fn stop_leaves_no_grandchild_behind() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, lines) = collecting_sink();
    let file = launch(
        vec![sh(
            "parent",
            "sleep 300 & echo \"grandchild $!\"; wait",
            RestartPolicy::Never,
            0,
        )],
        Duration::from_secs(5),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    pipeline.start(&NoDomain, &signals).unwrap();
    let mut grandchild = 0;
    until("the grandchild's pid", || {
        let lines = lines.lock().unwrap();
        if let Some((_, _, l)) = lines.iter().find(|(_, _, l)| l.starts_with("grandchild ")) {
            grandchild = l["grandchild ".len()..].parse().unwrap();
        }
        grandchild != 0
    });
    assert!(alive(grandchild));
    pipeline.stop(&signals);
    until("the grandchild to die", || !alive(grandchild));
}

#[test]
fn readiness_without_a_domain_fails_clearly() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, _) = collecting_sink();
    let mut spec = sh("sim", "exec sleep 300", RestartPolicy::Never, 0);
    spec.ready = vec!["pushq/frames".into()];
    let file = launch(
        vec![spec, sh("next", "exec sleep 300", RestartPolicy::Never, 0)],
        Duration::from_secs(5),
    );
    let mut pipeline = Pipeline::new(&file, "d", sink);
    let err = pipeline.start(&NoDomain, &signals).unwrap_err();
    assert!(matches!(err, StartError::ReadinessCheck { .. }), "{err}");
    assert!(err.to_string().contains("pushq/frames"), "{err}");
    let sim = pipeline.children()[0].pid().unwrap();
    assert!(
        pipeline.children()[1].pid().is_none(),
        "next must not start"
    );
    pipeline.stop(&signals);
    assert!(!alive(sim));
}

#[test]
fn a_program_that_cannot_start_is_a_spawn_error() {
    let signals = SignalWaiter::block_in_this_thread().unwrap();
    let (sink, _) = collecting_sink();
    let mut spec = sh("ghost", "", RestartPolicy::Never, 0);
    spec.program = PathBuf::from("/nonexistent/pushq-ghost");
    let file = launch(vec![spec], Duration::from_secs(1));
    let mut pipeline = Pipeline::new(&file, "d", sink);
    let err = pipeline.start(&NoDomain, &signals).unwrap_err();
    assert!(matches!(err, StartError::Spawn(_)), "{err}");
    assert!(err.to_string().contains("ghost"), "{err}");
}
