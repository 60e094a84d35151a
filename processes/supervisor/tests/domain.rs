//! The supervisor with iceoryx2 children: readiness waits for services, the status line reads
//! state, stats and commands, a killed child's node is cleaned up before its restart, and
//! after a stop the domain has nothing left. The child is this test binary in helper mode.

mod common;

use std::time::Duration;

use common::{Supervisor, alive, sh_process, toml_str, until, write_launch};
use pushq_messages::{
    CommandSender, Domain, LearningStats, MotorCommand, MotorOutcome, MotorReport,
    MotorReportSender, StateSender, StatsSender, Timestamps, TrackedBall, TrackedState,
    monotonic_ns,
};

/// Tells the helper to be ready on its first start only (the value: a marker file).
const READY_ONCE_ENV: &str = "PUSHQ_TEST_READY_ONCE";

/// Latency between `captured` and `learner_published` in the helper's commands.
const HELPER_LATENCY: Duration = Duration::from_millis(2);

/// Helper mode, run by the supervisor as a child (`PUSHQ_DOMAIN` set): after a pause, so
/// readiness has something to wait for, publishes states (3 balls), stats, commands and
/// their motor reports (the status line reads the commands' stamps from those) every 10 ms
/// until SIGINT / SIGTERM.
#[test]
#[ignore = "helper child started by the other tests of this file"]
fn helper_publisher() {
    let Ok(name) = std::env::var("PUSHQ_DOMAIN") else {
        return;
    };
    // With a marker path set: ready only on the first start (the marker's absence),
    // after that a process that never creates its services.
    if let Ok(marker) = std::env::var(READY_ONCE_ENV) {
        if std::path::Path::new(&marker).exists() {
            println!("\nhelper never ready");
            std::thread::sleep(Duration::from_secs(300));
            return;
        }
        std::fs::write(&marker, b"").unwrap();
    }
    std::thread::sleep(Duration::from_millis(300));
    let domain = Domain::from_name(&name).unwrap();
    let node = domain.node("pushq-test-helper").unwrap();
    let states = StateSender::new(&node).unwrap();
    let stats = StatsSender::new(&node).unwrap();
    let commands = CommandSender::new(&node).unwrap();
    let reports = MotorReportSender::new(&node).unwrap();
    // On its own line: libtest has printed "test helper_publisher ... " without a newline.
    println!("\nhelper ready");
    let mut seq = 0u64;
    while node.wait(Duration::from_millis(10)).is_ok() {
        seq += 1;
        let now = monotonic_ns();
        let stamps = Timestamps {
            learner_published: now,
            motor_received: now,
            ..Timestamps::captured_at(now - HELPER_LATENCY.as_nanos() as u64)
        };
        let mut state = TrackedState::empty(seq, stamps);
        for id in 0..3 {
            state
                .push_ball(TrackedBall {
                    id,
                    ..Default::default()
                })
                .unwrap();
        }
        states.send(state).unwrap();
        stats
            .send(LearningStats {
                steps: seq,
                avg_reward: 0.5,
                window: 100,
                ..Default::default()
            })
            .unwrap();
        // A full queue of a slow subscriber is not this test's concern.
        let _ = commands.send(MotorCommand::new(seq, seq, stamps, None));
        reports
            .send(MotorReport::new(seq, seq, stamps, MotorOutcome::Stopped))
            .unwrap();
    }
    println!("helper stopping");
}

fn helper_process(name: &str, extra: &str) -> String {
    let exe = std::env::current_exe().unwrap();
    format!(
        "[[process]]\nname = \"{name}\"\nprogram = {}\nargs = [\"helper_publisher\", \"--exact\", \"--include-ignored\", \"--nocapture\", \"--test-threads=1\"]\n{extra}",
        toml_str(&exe.display().to_string())
    )
}

fn assert_domain_clean(name: &str) {
    let domain = Domain::from_name(name).unwrap();
    assert_eq!(domain.leftovers(), Vec::<std::path::PathBuf>::new());
    assert_eq!(
        domain.marker(),
        None,
        "an auto domain's marker is removed too"
    );
}

#[test]
fn readiness_waits_for_services_and_the_status_line_reads_them() {
    let dir = tempfile::tempdir().unwrap();
    let launch = format!(
        "status_interval_s = 0.3\n{}\n{}",
        helper_process(
            "pub",
            "ready = [\"pushq/state\", \"pushq/stats\", \"pushq/command\"]\n"
        ),
        sh_process("after", "echo after; exec sleep 300", "")
    );
    let path = write_launch(dir.path(), "ready.toml", &launch);
    let sup = Supervisor::start(&path);
    let domain = format!("ready-{}", sup.pid());
    sup.wait_for_err("[supervisor] started after (pid ");
    let err = sup.stderr();
    let ready_at = err
        .find("[supervisor] pub ready: pushq/state, pushq/stats, pushq/command")
        .expect(&err);
    assert!(ready_at < err.find("started after").unwrap(), "{err}");
    sup.wait_for_err(
        "3 balls tracked, avg reward 0.500 (window 100), frame->command p50 2.00 ms p99 2.00 ms",
    );
    let helper = sup.child_pid("pub");
    let status = sup.terminate(libc::SIGINT);
    assert_eq!(status.code(), Some(0), "{}", sup.stderr());
    assert!(!alive(helper));
    assert!(
        sup.stdout().contains("[pub] helper stopping"),
        "stopped by SIGINT, cleanly"
    );
    assert!(sup.stderr().contains(&format!("domain {domain} clean")));
    assert_domain_clean(&domain);
}

#[test]
fn a_readiness_timeout_stops_what_was_started() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("third-started");
    let launch = format!(
        "{}\n{}\n{}",
        sh_process("first", "exec sleep 300", ""),
        sh_process(
            "waiter",
            "exec sleep 300",
            "ready = [\"pushq/frames\"]\nready_timeout_s = 0.3\n"
        ),
        sh_process("third", &format!("touch {}", marker.display()), "")
    );
    let path = write_launch(dir.path(), "timeout.toml", &launch);
    let sup = Supervisor::start(&path);
    let status = sup.wait();
    assert_eq!(status.code(), Some(1));
    let err = sup.stderr();
    assert!(
        err.contains("[supervisor] waiter did not create pushq/frames within 0.3 s"),
        "{err}"
    );
    assert!(!alive(sup.child_pid("first")) && !alive(sup.child_pid("waiter")));
    assert!(
        !marker.exists(),
        "the process after the unready one must not start"
    );
}

#[test]
fn a_killed_child_is_cleaned_up_and_restarted_and_the_domain_ends_clean() {
    let dir = tempfile::tempdir().unwrap();
    let launch = helper_process(
        "pub",
        // One restart allowed: the replacement must get the dead helper's publisher slot
        // at the first attempt, which needs the supervisor to wait for any concurrent
        // cleanup of the dead node to finish before it restarts.
        "ready = [\"pushq/state\"]\nrestart = \"on-failure\"\nmax_restarts = 1\nbackoff_ms = 10\n",
    );
    let path = write_launch(dir.path(), "crash.toml", &launch);
    let sup = Supervisor::start(&path);
    let domain = format!("crash-{}", sup.pid());
    sup.wait_for_err("[supervisor] pipeline started");
    // Ready means pushq/state exists; the helper prints its line a moment later.
    until("the first helper to print that it is ready", || {
        sup.stdout().contains("helper ready")
    });
    let first = sup.child_pid("pub");
    unsafe { libc::kill(first as i32, libc::SIGKILL) };
    let second = sup.child_pid_after("pub", "after 1 restart(s)");
    // The dead helper's ports are reaped before the restart, by the supervisor's cleanup or
    // by iceoryx2 itself when the supervisor's subscribers notice the dead publisher.
    // The new helper could take the single state publisher slot of the dead one.
    let give_up = std::time::Instant::now() + Duration::from_secs(60);
    while sup.stdout().matches("helper ready").count() < 2 {
        assert!(
            std::time::Instant::now() < give_up,
            "the second helper never became ready; stdout:\n{}\nstderr:\n{}",
            sup.stdout(),
            sup.stderr()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = sup.terminate(libc::SIGTERM);
    assert_eq!(status.code(), Some(0), "{}", sup.stderr());
    assert!(!alive(second));
    assert_domain_clean(&domain);
}

#[test]
fn a_fixed_domain_keeps_its_marker_and_ends_clean() {
    let dir = tempfile::tempdir().unwrap();
    let name = format!("fixed-{}", std::process::id());
    let launch = format!(
        "domain = \"{name}\"\n{}",
        helper_process("pub", "ready = [\"pushq/command\"]\n")
    );
    let path = write_launch(dir.path(), "fixed.toml", &launch);
    let sup = Supervisor::start(&path);
    sup.wait_for_err(&format!("[supervisor] domain {name} (PUSHQ_DOMAIN={name})"));
    sup.wait_for_err("[supervisor] pipeline started");
    let status = sup.terminate(libc::SIGINT);
    assert_eq!(status.code(), Some(0), "{}", sup.stderr());
    let domain = Domain::from_name(&name).unwrap();
    assert!(domain.leftovers().is_empty(), "{:?}", domain.leftovers());
    // A fixed domain may be shared by later runs: the supervisor leaves its marker alone,
    // and `list` does not call the domain stale for it.
    assert!(domain.marker().is_some());
    let out = std::process::Command::new(common::SUPERVISOR)
        .arg("list")
        .output()
        .unwrap();
    let listing = String::from_utf8_lossy(&out.stdout);
    assert!(
        listing.contains(&format!(
            "domain {name}: stopped cleanly (only iceoryx2's marker is kept, for its next run)"
        )),
        "{listing}"
    );
    assert!(domain.remove_marker().unwrap());
}

/// Milliseconds in `[supervisor] NAME ready again after restart N (MS ms)`.
fn ready_again_ms(err: &str, name: &str, restart: u32) -> Option<u64> {
    let needle = format!("[supervisor] {name} ready again after restart {restart} (");
    let at = err.find(&needle)? + needle.len();
    err[at..].split(' ').next()?.parse().ok()
}

#[test]
fn readiness_is_checked_after_every_restart() {
    let dir = tempfile::tempdir().unwrap();
    // The status monitor keeps pushq/state open while the helper is dead, so the service
    // exists all along: only the restarted helper's own node having it open is readiness.
    let launch = format!(
        "status_interval_s = 0.3\n{}",
        helper_process(
            "pub",
            "ready = [\"pushq/state\"]\nrestart = \"on-failure\"\nmax_restarts = 5\nbackoff_ms = 10\nhealthy_after_s = 0.1\n",
        )
    );
    let path = write_launch(dir.path(), "again.toml", &launch);
    let sup = Supervisor::start(&path);
    let domain = format!("again-{}", sup.pid());
    sup.wait_for_err("[supervisor] pipeline started");
    for restart in 1..=2 {
        let pid = sup.child_pid("pub");
        until("the helper to publish", || {
            sup.stdout().matches("helper ready").count() == restart as usize
        });
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        until(&format!("readiness after restart {restart}"), || {
            ready_again_ms(&sup.stderr(), "pub", restart).is_some()
        });
        let err = sup.stderr();
        let ms = ready_again_ms(&err, "pub", restart).unwrap();
        // The helper waits 300 ms before it opens its services: a check that took the
        // surviving service for readiness would say so at once.
        assert!(
            ms >= 300,
            "ready after {ms} ms, before the helper opened pushq/state: {err}"
        );
        println!("restart {restart}: ready again after {ms} ms");
    }
    // Stopped only once it has opened all its services: a process stopped while it
    // creates one leaves files iceoryx2 cannot remove.
    until("the last helper to publish", || {
        sup.stdout().matches("helper ready").count() == 3
    });
    let status = sup.terminate(libc::SIGINT);
    assert_eq!(status.code(), Some(0), "{}", sup.stderr());
    assert_domain_clean(&domain);
}

#[test]
fn a_restart_that_never_becomes_ready_is_killed_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("ready-once");
    let launch = format!(
        "status_interval_s = 0.3\n{}",
        helper_process(
            "pub",
            "ready = [\"pushq/state\"]\nready_timeout_s = 0.8\nrestart = \"on-failure\"\nmax_restarts = 1\nbackoff_ms = 10\n",
        )
    );
    let path = write_launch(dir.path(), "never.toml", &launch);
    let sup = Supervisor::start_with(&path, &[(READY_ONCE_ENV, marker.to_str().unwrap())]);
    let domain = format!("never-{}", sup.pid());
    sup.wait_for_err("[supervisor] pipeline started");
    until("the helper to publish", || {
        sup.stdout().contains("helper ready")
    });
    let first = sup.child_pid("pub");
    unsafe { libc::kill(first as i32, libc::SIGKILL) };
    let second = sup.child_pid_after("pub", "after 1 restart(s)");
    // The restarted helper never opens pushq/state: killed at its timeout, and with the
    // one restart used the pipeline ends as failed.
    let status = sup.wait();
    assert_eq!(status.code(), Some(1), "{}", sup.stderr());
    let err = sup.stderr();
    assert!(
        err.contains("pub did not create pushq/state within 0.8 s of its restart: SIGKILL"),
        "{err}"
    );
    assert!(err.contains("1 of 1 restarts used"), "{err}");
    assert!(!alive(second));
    assert!(sup.stdout().contains("helper never ready"));
    assert_domain_clean(&domain);
}
