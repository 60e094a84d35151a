//! The supervisor binary with real children (`/bin/sh` scripts): rejections exit 2 with one
//! line and start nothing, output is prefixed, restarts happen and are counted, their delay
//! is capped and a crash loop ends the run, a failure stops the pipeline with a non-zero
//! exit, Ctrl-Z pauses everything and SIGCONT resumes it, one Ctrl-C delivered twice is
//! one, and no child outlives SIGINT, SIGTERM or SIGKILL.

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
    // Later than a duplicate of the first could come.
    std::thread::sleep(pushq_launch::SAME_REQUEST + std::time::Duration::from_millis(100));
    let status = sup.terminate(libc::SIGINT);
    assert_eq!(status.code(), Some(0));
    assert!(!alive(pid));
    assert!(
        sup.stderr()
            .contains("second termination signal (SIGINT): SIGKILL to every child")
    );
}

/// A child that takes 0.5 s to stop after SIGINT: a second SIGINT taken for a second
/// Ctrl-C would SIGKILL it before.
fn slow_to_stop() -> String {
    format!(
        "grace_period_s = 30\n{}",
        sh_process(
            "slow",
            "trap 'sleep 0.5; echo stopped politely; exit 0' INT; echo trapped; while :; do sleep 0.05; done",
            "",
        )
    )
}

#[test]
fn two_sigints_within_a_moment_are_one_ctrl_c() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_launch(dir.path(), "twice.toml", &slow_to_stop());
    let sup = Supervisor::start(&path);
    sup.wait_for_out("[slow] trapped");
    sup.wait_for_err("[supervisor] status every ");
    // The second once the first was read (two pending at once would merge into one).
    let first = std::time::Instant::now();
    sup.signal(libc::SIGINT);
    sup.wait_for_err("[supervisor] SIGINT received");
    let gap = first.elapsed();
    sup.signal(libc::SIGINT);
    assert!(gap < pushq_launch::SAME_REQUEST, "{gap:?} between the two");
    assert_eq!(sup.wait().code(), Some(0), "{}", sup.stderr());
    let err = sup.stderr();
    assert!(
        err.contains("SIGINT again within 200 ms: the same request, not a second one"),
        "{err}"
    );
    assert!(!err.contains("second termination signal"), "{err}");
    assert!(sup.stdout().contains("[slow] stopped politely"), "{err}");
}

/// GNU timeout signals the supervisor and then its own process group, the supervisor in it.
#[test]
fn timeout_s_int_stops_the_pipeline_gracefully() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_launch(dir.path(), "timed.toml", &slow_to_stop());
    let mut cmd = std::process::Command::new("timeout");
    cmd.args(["-s", "INT", "1.5"])
        .arg(common::SUPERVISOR)
        .arg(&path);
    let sup = Supervisor::start_command(cmd);
    // timeout exits with 124 when it had to signal; the supervisor stopped cleanly.
    assert_eq!(sup.wait().code(), Some(124), "{}", sup.stderr());
    let err = sup.stderr();
    assert!(
        err.contains("[supervisor] SIGINT received: stopping the pipeline"),
        "{err}"
    );
    assert!(!err.contains("second termination signal"), "{err}");
    assert!(!err.contains("SIGKILL"), "{err}");
    assert!(sup.stdout().contains("[slow] stopped politely"), "{err}");
    assert!(err.contains("[supervisor] slow stopped: status 0"), "{err}");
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
    let dead_files = dead_domain.leftovers().len() + usize::from(dead_domain.marker().is_some());
    assert!(dead_files > 1, "{:?}", dead_domain.leftovers());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pushq-supervisor"))
        .arg("clean")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // Every file counted, also those iceoryx2's dead-node cleanup removed first.
    assert!(
        err.contains(&format!("removed domain {dead_name}: {dead_files} file(s)")),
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

/// The state letter of `/proc/PID/stat` (R, S, T, Z, …).
fn state(pid: u32) -> char {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    stat.rsplit_once(") ")
        .and_then(|(_, rest)| rest.chars().next())
        .unwrap_or('?')
}

#[test]
fn sigtstp_pauses_the_supervisor_and_its_children_and_sigcont_resumes_them() {
    let dir = tempfile::tempdir().unwrap();
    let launch = format!(
        "{}\n{}",
        sh_process("ticker", "while :; do echo tick; sleep 0.05; done", ""),
        sh_process("quiet", "exec sleep 300", "")
    );
    let path = write_launch(dir.path(), "pause.toml", &launch);
    // A process group of its own under this test: a job as a shell starts it, in a group
    // that is not orphaned, so the kernel lets SIGTSTP stop it.
    let mut cmd = std::process::Command::new(common::SUPERVISOR);
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    cmd.arg(&path);
    let sup = Supervisor::start_command(cmd);
    sup.wait_for_err("[supervisor] status every ");
    sup.wait_for_out("[ticker] tick");
    let pids = [sup.pid(), sup.child_pid("ticker"), sup.child_pid("quiet")];
    for round in 1..=2 {
        sup.signal(libc::SIGTSTP);
        until(&format!("every process stopped (round {round})"), || {
            pids.iter().all(|&p| state(p) == 'T')
        });
        // Paused: no tick comes while stopped.
        let ticks = sup.stdout().matches("tick").count();
        std::thread::sleep(std::time::Duration::from_millis(300));
        assert_eq!(sup.stdout().matches("tick").count(), ticks);
        assert!(pids.iter().all(|&p| state(p) == 'T'));

        sup.signal(libc::SIGCONT);
        let resumed = std::time::Instant::now();
        until("the ticks to come again", || {
            sup.stdout().matches("tick").count() > ticks + 2
        });
        assert!(
            resumed.elapsed() < std::time::Duration::from_secs(1),
            "flowing again {:?} after SIGCONT",
            resumed.elapsed()
        );
        assert!(pids.iter().all(|&p| state(p) != 'T'));
    }
    let err = sup.stderr();
    assert_eq!(err.matches("SIGTSTP: pipeline paused").count(), 2, "{err}");
    assert!(err.contains("pipeline resumed after "), "{err}");
    assert_eq!(sup.terminate(libc::SIGINT).code(), Some(0), "{err}");
}

/// Milliseconds of every `restarting in N ms` line.
fn restart_delays(err: &str) -> Vec<u64> {
    err.lines()
        .filter_map(|l| l.split("restarting in ").nth(1))
        .filter_map(|rest| rest.split(' ').next()?.parse().ok())
        .collect()
}

/// The tracker settings of launch/sim.toml, and a process dying 1.5 s after each start,
/// before healthy_after_s: the delays stop doubling at the 5 s cap and the 10 restarts run
/// out within about a minute, with the documented line (they used to double to minutes).
#[test]
fn a_crash_loop_is_retried_within_the_cap_and_ends_by_its_budget() {
    let dir = tempfile::tempdir().unwrap();
    let launch = format!(
        "status_interval_s = 2.0\n{}\n{}",
        sh_process("steady", "exec sleep 300", ""),
        sh_process(
            "tracker",
            "sleep 1.5; exit 1",
            "restart = \"on-failure\"\nmax_restarts = 10\nrestart_window_s = 60\nbackoff_ms = 500\nhealthy_after_s = 2\n",
        )
    );
    let path = write_launch(dir.path(), "loop.toml", &launch);
    let start = std::time::Instant::now();
    let sup = Supervisor::start(&path);
    let status = sup.wait();
    let took = start.elapsed();
    let err = sup.stderr();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("[supervisor] tracker exited with status 1; restart = on-failure, 10 of 10 restarts used"),
        "{err}"
    );
    let delays = restart_delays(&err);
    assert_eq!(
        delays,
        [500, 1000, 2000, 4000, 5000, 5000, 5000, 5000, 5000, 5000],
        "{err}"
    );
    assert!(
        took < std::time::Duration::from_secs(70),
        "ended after {took:?}"
    );
    // While it is down, the status line says so, and for how long.
    assert!(
        err.contains("[supervisor] status: tracker down for "),
        "{err}"
    );
    println!("crash loop of 10 restarts ended after {took:?}");
}
