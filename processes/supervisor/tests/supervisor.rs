//! The supervisor binary with real children (`/bin/sh` scripts): rejections exit 2 with one
//! line and start nothing, output is prefixed, restarts happen and are counted, a failure
//! stops the pipeline with a non-zero exit, and no child outlives SIGINT, SIGTERM or SIGKILL.

mod common;

use common::{Supervisor, alive, sh_process, until, write_launch};

#[test]
fn bad_launch_files_exit_2_with_one_line_and_start_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("started");
    let first = sh_process("first", &format!("touch {}", marker.display()), "");
    let cases: &[(&str, String, &str)] = &[
        (
            "unknown program",
            "[[process]]\nname = \"x\"\nprogram = \"pushq-no-such-program\"\n".into(),
            "process[1].program",
        ),
        (
            "missing field",
            "[[process]]\nname = \"x\"\n".into(),
            "process[1].program",
        ),
        (
            "wrong type",
            "[[process]]\nname = \"x\"\nprogram = \"sh\"\nbackoff_ms = \"fast\"\n".into(),
            "process[1].backoff_ms",
        ),
        (
            "bad path",
            "[[process]]\nname = \"x\"\nprogram = \"./no/such/dir/prog\"\n".into(),
            "process[1].program",
        ),
        (
            "duplicate name",
            "[[process]]\nname = \"first\"\nprogram = \"sh\"\n".into(),
            "process[1].name",
        ),
        (
            "restart value",
            "[[process]]\nname = \"x\"\nprogram = \"sh\"\nrestart = \"sometimes\"\n".into(),
            "process[1].restart",
        ),
    ];
    for (what, second, field) in cases {
        let path = write_launch(dir.path(), "bad.toml", &format!("{first}\n{second}"));
        let out = std::process::Command::new(common::SUPERVISOR)
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{what}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{what}: not one line: {stderr}");
        assert!(
            stderr.contains(&format!("{}:", path.display())),
            "{what}: no file: {stderr}"
        );
        assert!(
            stderr.contains(&format!(": {field}: ")),
            "{what}: no field {field}: {stderr}"
        );
        assert!(
            out.stdout.is_empty(),
            "{what}: printed {:?}",
            String::from_utf8_lossy(&out.stdout)
        );
        assert!(!marker.exists(), "{what}: a process was started");
    }
}

#[test]
fn the_default_launch_file_is_launch_sim_toml() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(common::SUPERVISOR)
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.starts_with("pushq-supervisor: launch/sim.toml: (file): cannot read"),
        "{stderr}"
    );
}

#[test]
fn child_output_is_prefixed_and_children_get_the_domain() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_launch(
        dir.path(),
        "demo.toml",
        &sh_process(
            "hello",
            "echo \"hi from $PUSHQ_DOMAIN\"; echo oops >&2; exec sleep 300",
            "",
        ),
    );
    let sup = Supervisor::start(&path);
    let domain = format!("demo-{}", sup.pid());
    sup.wait_for_err(&format!("[supervisor] domain {domain} "));
    sup.wait_for_out(&format!("[hello] hi from {domain}"));
    sup.wait_for_err("[hello] oops");
    let status = sup.terminate(libc::SIGTERM);
    assert_eq!(status.code(), Some(0));
}

#[test]
fn sigint_and_sigterm_stop_every_child_even_one_ignoring_sigint() {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        let dir = tempfile::tempdir().unwrap();
        let launch = format!(
            "grace_period_s = 0.3\n{}\n{}",
            sh_process("polite", "exec sleep 300", ""),
            sh_process("stubborn", "trap '' INT; echo trapped; exec sleep 300", "")
        );
        let path = write_launch(dir.path(), "stop.toml", &launch);
        let sup = Supervisor::start(&path);
        sup.wait_for_err("[supervisor] pipeline started");
        sup.wait_for_out("[stubborn] trapped");
        let pids = [sup.child_pid("polite"), sup.child_pid("stubborn")];
        assert!(pids.iter().all(|&p| alive(p)));
        let status = sup.terminate(signal);
        assert_eq!(status.code(), Some(0), "signal {signal}");
        for pid in pids {
            assert!(!alive(pid), "child {pid} left after signal {signal}");
        }
        let err = sup.stderr();
        assert!(
            err.contains("stubborn did not stop within 0.3 s of SIGINT: SIGKILL"),
            "{err}"
        );
        // Reverse start order.
        let stubborn_at = err.find("stopping stubborn").unwrap();
        let polite_at = err.find("stopping polite").unwrap();
        assert!(stubborn_at < polite_at, "{err}");
    }
}

#[test]
fn a_second_sigint_kills_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let launch = format!(
        "grace_period_s = 600\n{}",
        sh_process("stubborn", "trap '' INT; echo trapped; exec sleep 300", "")
    );
    let path = write_launch(dir.path(), "hurry.toml", &launch);
    let sup = Supervisor::start(&path);
    sup.wait_for_out("[stubborn] trapped");
    let pid = sup.child_pid("stubborn");
    sup.signal(libc::SIGINT);
    sup.wait_for_err("[supervisor] stopping stubborn");
    let status = sup.terminate(libc::SIGINT);
    assert_eq!(status.code(), Some(0));
    assert!(!alive(pid));
    assert!(
        sup.stderr()
            .contains("second termination signal (SIGINT): SIGKILL to every child")
    );
}

#[test]
fn sigkill_of_the_supervisor_kills_the_children() {
    let dir = tempfile::tempdir().unwrap();
    let launch = format!(
        "{}\n{}",
        sh_process("a", "exec sleep 300", ""),
        sh_process("b", "trap '' INT TERM; exec sleep 300", "")
    );
    let path = write_launch(dir.path(), "orphans.toml", &launch);
    let sup = Supervisor::start(&path);
    // Its status node fully created: a node killed half-way is not even "dead" to iceoryx2.
    sup.wait_for_err("[supervisor] status every ");
    let pids = [sup.child_pid("a"), sup.child_pid("b")];
    let status = sup.terminate(libc::SIGKILL);
    assert_eq!(common::killed_by(&status), Some(libc::SIGKILL));
    for pid in pids {
        until(
            &format!("child {pid} to die of the parent-death signal"),
            || !alive(pid),
        );
    }
    // The killed supervisor's own status node is dead, its files stay: the next start of a
    // supervisor removes them (its pid is in the auto name and it no longer runs).
    let domain = pushq_messages::Domain::from_name(&format!("orphans-{}", sup.pid())).unwrap();
    assert!(domain.marker().is_some() || domain.has_leftovers());
    let next = write_launch(dir.path(), "next.toml", &sh_process("c", "exit 0", ""));
    let second = Supervisor::start(&next);
    assert_eq!(second.wait().code(), Some(0), "{}", second.stderr());
    assert!(
        second.stderr().contains(&format!(
            "removed stale domain orphans-{} of a supervisor no longer running",
            sup.pid()
        )),
        "{}",
        second.stderr()
    );
    assert!(domain.leftovers().is_empty(), "{:?}", domain.leftovers());
    assert_eq!(domain.marker(), None);
}

/// `pushq-supervisor clean` removes a dead pipeline's domain and never a live one.
#[test]
fn clean_removes_dead_domains_only() {
    let dir = tempfile::tempdir().unwrap();
    let live = write_launch(
        dir.path(),
        "live.toml",
        &sh_process("a", "exec sleep 300", ""),
    );
    // A fixed name (no pid at its end): only `clean` may remove it, not another test's
    // supervisor starting meanwhile.
    let dead_name = format!("dead-{}-fixed", std::process::id());
    let dead = write_launch(
        dir.path(),
        "dead.toml",
        &format!(
            "domain = \"{dead_name}\"\n{}",
            sh_process("b", "exec sleep 300", "")
        ),
    );
    let live_sup = Supervisor::start(&live);
    live_sup.wait_for_err("[supervisor] status every ");
    let dead_sup = Supervisor::start(&dead);
    dead_sup.wait_for_err("[supervisor] status every ");
    dead_sup.terminate(libc::SIGKILL);
    let live_domain =
        pushq_messages::Domain::from_name(&format!("live-{}", live_sup.pid())).unwrap();
    let dead_domain = pushq_messages::Domain::from_name(&dead_name).unwrap();
    let before = live_domain.leftovers();
    assert!(!before.is_empty());
    // `clean` leaves files that changed within the last 2 s alone (a pipeline starting).
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pushq-supervisor"))
        .arg("clean")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(&format!("removed domain {dead_name}")),
        "{err}"
    );
    assert!(!err.contains(&format!("live-{}", live_sup.pid())), "{err}");
    assert!(dead_domain.leftovers().is_empty() && dead_domain.marker().is_none());
    assert_eq!(
        live_domain.leftovers(),
        before,
        "the live domain is untouched"
    );
    live_sup.signal(libc::SIGINT);
    assert_eq!(live_sup.wait().code(), Some(0), "{}", live_sup.stderr());
}

#[test]
fn on_failure_brings_a_killed_child_back_and_counts_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let launch = sh_process(
        "worker",
        "echo up; exec sleep 300",
        "restart = \"on-failure\"\nmax_restarts = 2\nbackoff_ms = 10\n",
    );
    let path = write_launch(dir.path(), "restart.toml", &launch);
    let sup = Supervisor::start(&path);
    sup.wait_for_err("[supervisor] pipeline started");
    let first = sup.child_pid("worker");
    unsafe { libc::kill(first as i32, libc::SIGKILL) };
    sup.wait_for_err("worker exited with signal 9 (SIGKILL); restarting in 10 ms (restart 1 of 2)");
    sup.wait_for_err("[supervisor] started worker (pid ");
    let second = sup.child_pid_after("worker", "after 1 restart(s)");
    assert_ne!(first, second);
    assert!(alive(second));
    unsafe { libc::kill(second as i32, libc::SIGKILL) };
    sup.wait_for_err("restarting in 20 ms (restart 2 of 2)");
    let third = sup.child_pid_after("worker", "after 2 restart(s)");
    unsafe { libc::kill(third as i32, libc::SIGKILL) };
    let status = sup.wait();
    assert_eq!(status.code(), Some(1));
    assert!(
        sup.stderr().contains(
            "[supervisor] worker exited with signal 9 (SIGKILL); restart = on-failure, 2 of 2 restarts used within 60 s: stopping the pipeline"
        ),
        "{}",
        sup.stderr()
    );
}

#[test]
fn a_never_restart_failure_stops_the_pipeline_with_a_non_zero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let launch = format!(
        "{}\n{}",
        sh_process("steady", "exec sleep 300", ""),
        sh_process("sim", "exit 101", "restart = \"never\"\n")
    );
    let path = write_launch(dir.path(), "fail.toml", &launch);
    let sup = Supervisor::start(&path);
    sup.wait_for_err("[supervisor] started steady (pid ");
    let steady = sup.child_pid("steady");
    let status = sup.wait();
    assert_eq!(status.code(), Some(1));
    assert!(
        sup.stderr().contains(
            "[supervisor] sim exited with status 101; restart = never: stopping the pipeline"
        ),
        "{}",
        sup.stderr()
    );
    assert!(!alive(steady));
}

#[test]
fn a_finished_run_exits_zero() {
    let dir = tempfile::tempdir().unwrap();
    let launch = sh_process("job", "echo done", "");
    let path = write_launch(dir.path(), "done.toml", &launch);
    let sup = Supervisor::start(&path);
    let status = sup.wait();
    assert_eq!(status.code(), Some(0), "{}", sup.stderr());
    assert!(sup.stdout().contains("[job] done"));
}

/// The CPU list and scheduling policy of a process, as the kernel reports them.
fn placement(pid: u32) -> (String, i32) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let cpus = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_string();
    (cpus, unsafe { libc::sched_getscheduler(pid as i32) })
}

fn rt_launch(dir: &std::path::Path) -> std::path::PathBuf {
    let last = pushq_launch::file::online_cpus().last().copied().unwrap();
    // The script starts a child of its own: what the program starts inherits the placement.
    let rt = sh_process(
        "rt",
        "sleep 300 & echo started; wait",
        &format!("cpus = [{last}]\npriority = 10\n"),
    );
    let plain = sh_process("plain", "exec sleep 300", "");
    write_launch(dir, "rt.toml", &format!("{rt}\n{plain}"))
}

fn grandchild(pid: u32) -> u32 {
    let mut found = 0;
    until("the script's sleep", || {
        let children =
            std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
        found = children
            .split_whitespace()
            .next()
            .and_then(|p| p.parse().ok())
            .unwrap_or(0);
        found != 0
    });
    found
}

#[test]
fn cpus_and_priority_are_applied_to_the_child_and_what_it_starts() {
    let dir = tempfile::tempdir().unwrap();
    let sup = Supervisor::start(&rt_launch(dir.path()));
    sup.wait_for_out("[rt] started");
    let last = pushq_launch::file::online_cpus().last().copied().unwrap();
    let rt = sup.child_pid("rt");
    assert_eq!(placement(rt), (last.to_string(), libc::SCHED_FIFO));
    assert_eq!(
        placement(grandchild(rt)),
        (last.to_string(), libc::SCHED_FIFO)
    );
    let (_, plain_policy) = placement(sup.child_pid("plain"));
    assert_eq!(plain_policy, libc::SCHED_OTHER);
    assert!(!sup.stderr().contains("not permitted"), "{}", sup.stderr());
    assert_eq!(sup.terminate(libc::SIGINT).code(), Some(0));
}

#[test]
fn a_refused_priority_warns_once_and_the_child_runs_normally() {
    let dir = tempfile::tempdir().unwrap();
    // Without CAP_SYS_NICE and with an rtprio limit of 0, SCHED_FIFO is refused (EPERM),
    // as for a user without real-time rights.
    let mut cmd = std::process::Command::new("setpriv");
    cmd.args([
        "--inh-caps=-sys_nice",
        "--bounding-set=-sys_nice",
        "prlimit",
        "--rtprio=0",
        "--",
    ])
    .arg(common::SUPERVISOR)
    .arg(rt_launch(dir.path()));
    let sup = Supervisor::start_command(cmd);
    sup.wait_for_out("[rt] started");
    let rt = sup.child_pid("rt");
    let last = pushq_launch::file::online_cpus().last().copied().unwrap();
    // Affinity needs no privilege: still applied.
    assert_eq!(placement(rt), (last.to_string(), libc::SCHED_OTHER));
    let err = sup.stderr();
    assert_eq!(err.matches("SCHED_FIFO not permitted").count(), 1, "{err}");
    assert!(
        err.contains("warn [supervisor] rt: priority = 10: SCHED_FIFO not permitted"),
        "{err}"
    );
    assert_eq!(sup.terminate(libc::SIGINT).code(), Some(0));
}
