//! Every shipped launch file (launch/*.toml) loads with the real binaries, and each of its
//! processes accepts its arguments: `program ARGS --help` exits 0 only when clap parsed
//! every argument before `--help`, so a renamed or misspelt option fails here, not on a rig.
//! And launch/sim.toml as a user meets it: a tracker in a crash loop ends the run by its
//! budget within about a minute, and Ctrl-Z pauses each process, or all of them.

use std::path::Path;
use std::time::{Duration, Instant};

use pushq_e2e::bin;
use pushq_launch::{LaunchFile, ProgramLookup};

#[test]
fn every_launch_file_loads_and_its_arguments_parse() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let bins = bin("pushq-supervisor")
        .parent()
        .expect("target/release")
        .to_path_buf();
    let lookup = ProgramLookup::new(vec![bins], None);
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(root.join("launch")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let launch =
            LaunchFile::load(&path, &lookup).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for p in &launch.processes {
            let out = std::process::Command::new(&p.program)
                .args(&p.args)
                .arg("--help")
                .output()
                .unwrap_or_else(|e| panic!("{}: {}: {e}", path.display(), p.name));
            assert!(
                out.status.success(),
                "{}: process {:?}: {} {:?} is refused: {}",
                path.display(),
                p.name,
                p.program.display(),
                p.args,
                String::from_utf8_lossy(&out.stderr)
            );
        }
        checked.push(path.file_name().unwrap().to_string_lossy().to_string());
    }
    checked.sort();
    for expected in ["hardware.toml", "replay.toml", "sim.toml", "sim-fast.toml"] {
        assert!(checked.iter().any(|c| c == expected), "{checked:?}");
    }
}

/// `pushq-supervisor launch/sim.toml` as a user runs it (in a folder of its own, which its
/// learner's `runs/learner` goes into), its log in a file.
struct SimRun {
    child: std::process::Child,
    log: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl SimRun {
    /// With `own_group`, the supervisor leads a process group of its own under the test,
    /// as a shell starts a job: not orphaned, so SIGTSTP may stop it.
    fn start(own_group: bool) -> SimRun {
        use std::os::unix::process::CommandExt;
        let dir = tempfile::tempdir().unwrap();
        let launch = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/sim.toml");
        let log = dir.path().join("supervisor.log");
        let mut cmd = pushq_e2e::command("pushq-supervisor");
        cmd.arg(launch)
            .current_dir(dir.path())
            .env("RUST_LOG", "info")
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap());
        if own_group {
            cmd.process_group(0);
        }
        SimRun {
            child: cmd.spawn().unwrap(),
            log,
            _dir: dir,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn domain(&self) -> String {
        format!("sim-{}", self.child.id())
    }

    fn wait_for(&self, text: &str, limit: Duration) {
        assert!(
            pushq_e2e::eventually(limit, || self.log().contains(text)),
            "no {text:?} within {limit:?}:\n{}",
            self.log()
        );
    }

    /// Pids of every start of `name`, in order.
    fn starts(&self, name: &str) -> Vec<u32> {
        let needle = format!("[supervisor] started {name} (pid ");
        self.log()
            .lines()
            .filter_map(|l| l.split(&needle).nth(1)?.split(')').next()?.parse().ok())
            .collect()
    }

    fn signal(&self, sig: libc::c_int) {
        // SAFETY: kill(2) on our own child, not yet waited for.
        unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
    }

    /// Ctrl-C, and the exit code; the domain must be clean after.
    fn stop(mut self) -> Option<i32> {
        self.signal(libc::SIGINT);
        let status = pushq_e2e::wait_with_limit(&mut self.child, Duration::from_secs(30));
        assert!(self.log().contains("clean"), "{}", self.log());
        status.code()
    }
}

impl Drop for SimRun {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.signal(libc::SIGINT);
            let _ = pushq_e2e::wait_with_limit(&mut self.child, Duration::from_secs(30));
        }
    }
}

/// The state letter of `/proc/PID/stat` (R, S, T, …).
fn proc_state(pid: u32) -> char {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| stat.rsplit_once(") ")?.1.chars().next())
        .unwrap_or('?')
}

/// launch/sim.toml's tracker killed 1.5 s after each start, before its healthy_after_s:
/// every restart comes within the 5 s cap, the status line says the tracker is down (and
/// counts no balls then), and the run ends by its budget with the documented line within
/// about a minute.
#[test]
fn sim_toml_with_a_tracker_dying_every_1_5_s_ends_by_its_budget() {
    let mut run = SimRun::start(false);
    run.wait_for("[supervisor] pipeline started", Duration::from_secs(60));
    let started = Instant::now();
    let mut killed = 0;
    while run.child.try_wait().unwrap().is_none() {
        let starts = run.starts("tracker");
        if starts.len() > killed {
            std::thread::sleep(Duration::from_millis(1500));
            // SAFETY: kill(2) on a pid the supervisor started and reports.
            unsafe { libc::kill(*starts.last().unwrap() as libc::pid_t, libc::SIGKILL) };
            killed = starts.len();
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "{}",
            run.log()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let took = started.elapsed();
    let code = run.child.wait().unwrap().code();
    let log = run.log();
    assert_eq!(code, Some(1), "{log}");
    assert!(
        log.contains("[supervisor] tracker exited with signal 9 (SIGKILL); restart = on-failure, 10 of 10 restarts used"),
        "{log}"
    );
    let delays: Vec<u64> = log
        .lines()
        .filter_map(|l| {
            l.split("restarting in ")
                .nth(1)?
                .split(' ')
                .next()?
                .parse()
                .ok()
        })
        .collect();
    assert_eq!(delays.len(), 10, "{log}");
    assert!(delays.iter().all(|&ms| ms <= 5000), "{delays:?}");
    assert!(
        took < Duration::from_secs(75),
        "ended {took:?} after the start"
    );
    let down: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("[supervisor] status: tracker down for "))
        .collect();
    assert!(!down.is_empty(), "{log}");
    assert!(
        // A count only from states newer than the outage: those of the restarted tracker,
        // publishing before its readiness was seen.
        down.iter()
            .all(|l| !l.contains("balls tracked") || l.contains(" starting), ")),
        "{down:#?}"
    );
    assert!(
        down.iter().any(|l| l.contains(", no state for ")),
        "{down:#?}"
    );
    assert!(
        log.contains("domain sim-") && log.contains(" clean"),
        "{log}"
    );
    println!(
        "{} restarts, delays {delays:?} ms, ended {took:?} after the start; e.g. {}",
        killed - 1,
        down[down.len() / 2]
    );
}

/// Ctrl-Z of each process of launch/sim.toml (sim, tracker, learner: SIGTSTP as a terminal
/// sends it) and of the supervisor with everything under it: stopped (state T) while
/// paused, flowing again within 1 s of SIGCONT.
#[test]
fn sigtstp_pauses_each_process_of_sim_toml_and_sigcont_resumes_it() {
    use pushq_messages::{Domain, MotorReportReceiver, StateReceiver};
    let run = SimRun::start(true);
    run.wait_for("[supervisor] status every ", Duration::from_secs(60));
    let domain = Domain::from_name(&run.domain()).unwrap();
    let node = domain.node("e2e-pause").unwrap();
    let states = StateReceiver::new(&node).unwrap();
    // The sim reports every command it applied: the learner's flow, 25 a second.
    let stats = MotorReportReceiver::new(&node).unwrap();
    let flowing = |what: &str, limit: Duration| {
        let new = |n: usize| n > 0;
        let ok = pushq_e2e::eventually(limit, || match what {
            "learner" => new(stats.drain(|_| {}).unwrap()),
            _ => new(states.drain(|_| {}).unwrap()),
        });
        assert!(
            ok,
            "{what}: nothing within {limit:?} of SIGCONT:\n{}",
            run.log()
        );
    };
    flowing("sim", Duration::from_secs(30));
    flowing("learner", Duration::from_secs(30));
    let pids: Vec<(String, u32)> = ["sim", "tracker", "learner"]
        .iter()
        .map(|n| (n.to_string(), *run.starts(n).last().unwrap()))
        .collect();
    let mut took = Vec::new();
    for (name, pid) in &pids {
        // SAFETY: kill(2) on a pid the supervisor started and reports.
        unsafe { libc::kill(*pid as libc::pid_t, libc::SIGTSTP) };
        assert!(
            pushq_e2e::eventually(Duration::from_secs(1), || proc_state(*pid) == 'T'),
            "{name} not stopped by SIGTSTP: state {}",
            proc_state(*pid)
        );
        std::thread::sleep(Duration::from_millis(500));
        assert_eq!(proc_state(*pid), 'T', "{name}");
        let _ = (states.drain(|_| {}), stats.drain(|_| {}));
        std::thread::sleep(Duration::from_millis(200));
        // Its flow stopped: states for the sim and tracker, the learner's command reports.
        let (n_states, n_reports) = (states.drain(|_| {}).unwrap(), stats.drain(|_| {}).unwrap());
        let during = if name == "learner" {
            n_reports
        } else {
            n_states
        };
        assert_eq!(during, 0, "{name}: still flowing while paused");
        // SAFETY: as above.
        unsafe { libc::kill(*pid as libc::pid_t, libc::SIGCONT) };
        let resumed = Instant::now();
        flowing(name, Duration::from_secs(1));
        took.push((name.clone(), resumed.elapsed()));
    }
    // Ctrl-Z of the supervisor pauses the whole pipeline; `fg` (SIGCONT) resumes it.
    run.signal(libc::SIGTSTP);
    let all: Vec<u32> = std::iter::once(run.child.id())
        .chain(pids.iter().map(|(_, p)| *p))
        .collect();
    assert!(
        pushq_e2e::eventually(Duration::from_secs(1), || all
            .iter()
            .all(|&p| proc_state(p) == 'T')),
        "states {:?}",
        all.iter().map(|&p| proc_state(p)).collect::<Vec<_>>()
    );
    std::thread::sleep(Duration::from_millis(500));
    let _ = (states.drain(|_| {}), stats.drain(|_| {}));
    // Paused: nothing flows.
    std::thread::sleep(Duration::from_millis(300));
    let still = (states.drain(|_| {}).unwrap(), stats.drain(|_| {}).unwrap());
    assert_eq!(still, (0, 0), "states and reports while paused");
    run.signal(libc::SIGCONT);
    let resumed = Instant::now();
    flowing("pipeline", Duration::from_secs(1));
    flowing("learner", Duration::from_secs(1));
    took.push(("supervisor".into(), resumed.elapsed()));
    assert!(all.iter().all(|&p| proc_state(p) != 'T'));
    println!("flowing again after SIGCONT: {took:?}");
    drop((states, stats, node));
    assert_eq!(run.stop(), Some(0));
}
