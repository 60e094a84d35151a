//! The closed sim loop in lock-step, through the supervisor as a user runs it: frames/s and
//! frame → command latency (capture stamp to the learner's publish stamp) at 768 × 576 with 10
//! balls, repeated over several runs (median reported), with and without `pushq-profile` attached.
//! `cargo bench -p pushq-e2e --bench closed_loop [-- SECONDS [RUNS]] [--pin SPEC] [--no-profile]
//! [--poll-us N] [--keep-awake]]`
//!
//! `--pin` sets the CPU affinity of every thread of the pipeline's processes once they are up:
//! `sim=C,tracker=C,learner=C` with CPU numbers, `all=C` for all three, or `none` (leave it to
//! the scheduler). Default `all=1`: the lock-step chain then hands over on one CPU instead of
//! waking a halted vCPU at every hop, which measured 1.7–1.9× faster and far steadier on this
//! VM (docs/performance.md). Runs with and without the profiler alternate so drift hits both.

use pushq_e2e::{command, pids_in_domain, signal, unique_domain, wait_with_limit};
use pushq_messages::{CommandReceiver, Domain};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const WARM_UP: Duration = Duration::from_secs(2);
/// How often the bench drains its command queue (`--poll-us`). Commands queue 16 per subscriber
/// and the loop runs < 4,000 frames/s, so 2 ms never overflows; polling faster only steals CPU
/// from the loop.
const POLL: Duration = Duration::from_millis(2);
/// See the module docs: the whole chain on one CPU, the bench and the profiler on the other.
const DEFAULT_PIN: &str = "all=1";
const GOAL_FPS: f64 = 1_000.0;
const GOAL_P50_MS: f64 = 1.0;
const GOAL_P99_MS: f64 = 5.0;
/// The profiler may cost the loop at most this fraction of its frames/s.
const GOAL_PROFILE_COST: f64 = 0.05;

struct Options {
    seconds: f64,
    runs: usize,
    pin: Vec<(&'static str, usize)>,
    profile: bool,
    poll: Duration,
    keep_awake: bool,
}

fn options() -> Options {
    let mut numbers = Vec::new();
    let mut pin = parse_pin(DEFAULT_PIN);
    let mut profile = true;
    let mut poll = POLL;
    let mut keep_awake = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--pin" => {
                let spec = args.next().expect("--pin needs a value");
                pin = parse_pin(&spec);
            }
            "--no-profile" => profile = false,
            "--keep-awake" => keep_awake = true,
            "--poll-us" => {
                let us: u64 = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .expect("--poll-us needs microseconds");
                poll = Duration::from_micros(us);
            }
            _ => {
                if let Ok(n) = a.parse::<f64>() {
                    numbers.push(n);
                }
                // Anything else is cargo's (`--bench`).
            }
        }
    }
    Options {
        seconds: numbers.first().copied().unwrap_or(5.0),
        runs: numbers.get(1).map(|&n| n as usize).unwrap_or(5).max(1),
        pin,
        profile,
        poll,
        keep_awake,
    }
}

fn parse_pin(spec: &str) -> Vec<(&'static str, usize)> {
    if spec == "none" {
        return Vec::new();
    }
    let mut out = Vec::new();
    for part in spec.split(',') {
        let (who, cpu) = part.split_once('=').unwrap_or_else(|| {
            panic!("--pin {spec:?}: expected none or sim=C,tracker=C,learner=C")
        });
        let cpu: usize = cpu
            .parse()
            .unwrap_or_else(|_| panic!("--pin {spec:?}: {cpu:?} is not a CPU number"));
        let names: &[&'static str] = match who {
            "sim" => &["pushq-sim"],
            "tracker" => &["pushq-tracker"],
            "learner" => &["pushq-learner"],
            "all" => &["pushq-sim", "pushq-tracker", "pushq-learner"],
            _ => panic!("--pin {spec:?}: {who:?} is not sim, tracker, learner or all"),
        };
        out.extend(names.iter().map(|&n| (n, cpu)));
    }
    out
}

/// One SCHED_IDLE spinning thread per CPU: it runs only when nothing else wants that CPU, so
/// the (virtual) CPU never halts. Diagnoses how much of the loop's time is waking idle vCPUs.
fn keep_cpus_awake(
    stop: &'static std::sync::atomic::AtomicBool,
) -> Vec<std::thread::JoinHandle<()>> {
    // SAFETY: sysconf has no preconditions.
    let cpus = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
    (0..cpus)
        .map(|cpu| {
            std::thread::spawn(move || {
                // SAFETY: tid 0 = this thread; the param struct is only read.
                unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(cpu, &mut set);
                    libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set);
                    let param = libc::sched_param { sched_priority: 0 };
                    assert_eq!(libc::sched_setscheduler(0, libc::SCHED_IDLE, &param), 0);
                }
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            })
        })
        .collect()
}

/// Pins every thread of `pid` to `cpu` (sched_setaffinity is per thread).
fn pin_process(pid: u32, cpu: usize) {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return;
    };
    for t in tasks.flatten() {
        let Some(tid) = t.file_name().to_str().and_then(|s| s.parse::<i32>().ok()) else {
            continue;
        };
        // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_setaffinity only reads it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            let rc = libc::sched_setaffinity(tid, size_of::<libc::cpu_set_t>(), &set);
            assert_eq!(rc, 0, "sched_setaffinity({tid}, cpu {cpu})");
        }
    }
}

/// Jiffies of all CPUs from `/proc/stat`: (steal, busy, total). Steal is the hypervisor's share.
fn cpu_jiffies() -> (u64, u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let f: Vec<u64> = stat
        .lines()
        .next()
        .unwrap_or_default()
        .split_whitespace()
        .skip(1)
        .filter_map(|f| f.parse().ok())
        .collect();
    let at = |i: usize| f.get(i).copied().unwrap_or(0);
    // user nice system idle iowait irq softirq steal (guest time is inside user).
    let busy = at(0) + at(1) + at(2) + at(5) + at(6) + at(7);
    (at(7), busy, busy + at(3) + at(4))
}

/// CPU time (utime + stime, jiffies) of a process so far.
fn process_jiffies(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let rest: Vec<u64> = stat
        .rsplit(") ")
        .next()
        .unwrap_or_default()
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|f| f.parse().ok())
        .collect();
    rest.iter().sum()
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

/// Where the profiler would be if it is built (same directory as the other binaries).
fn profiler_path() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent()
        .and_then(|d| d.parent())
        .unwrap()
        .join("pushq-profile")
}

/// A child stopped with SIGINT (as a user's Ctrl-C) when the run ends or the bench panics, so a
/// failed run never leaves a pipeline running under the next one.
struct Stopper(Option<Child>);

impl Stopper {
    fn stop(&mut self) {
        if let Some(mut c) = self.0.take() {
            signal(&c, libc::SIGINT);
            wait_with_limit(&mut c, Duration::from_secs(20));
        }
    }
}

impl Drop for Stopper {
    fn drop(&mut self) {
        self.stop();
    }
}

struct Run {
    profiled: bool,
    fps: f64,
    /// Frames/s over each whole second of the measurement: spread inside one run.
    fps_min: f64,
    fps_max: f64,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    samples: usize,
    steal: f64,
    /// Share of both CPUs used by processes other than the bench, its pipeline and profiler:
    /// other helpers' builds and tests on this shared machine.
    others: f64,
    /// CPU used by the pipeline (sim, tracker, learner, supervisor) and by the profiler, in
    /// CPUs (1.0 = one core busy): the profiler's cost without the run-to-run noise.
    pipeline_cpu: f64,
    profiler_cpu: f64,
}

fn launch_file(dir: &Path, domain: &str) -> PathBuf {
    let launch = dir.join("bench.toml");
    std::fs::write(
        &launch,
        format!(
            r#"domain = "{domain}"
status_interval_s = 5.0
[[process]]
name = "sim"
program = "pushq-sim"
args = ["--pace", "lockstep", "--width", "768", "--height", "576", "--objects", "10"]
ready = ["pushq/frames"]
[[process]]
name = "tracker"
program = "pushq-tracker"
ready = ["pushq/state"]
[[process]]
name = "learner"
program = "pushq-learner"
args = ["run", "--fresh", "--frozen", "--out", "{}"]
"#,
            dir.join("learner").display()
        ),
    )
    .unwrap();
    launch
}

fn one_run(opts: &Options, profiled: bool) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let name = unique_domain("bench");
    let launch = launch_file(dir.path(), &name);
    let mut supervisor = Stopper(Some(
        command("pushq-supervisor")
            .arg(&launch)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    ));

    let domain = Domain::from_name(&name).unwrap();
    let node = loop {
        // The services exist once the pipeline is up; a node any earlier would create them.
        if domain.service_exists("pushq/command").unwrap_or(false) {
            break domain.node("bench").unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let commands = CommandReceiver::new(&node).unwrap();
    // The sim creates pushq/command (it subscribes to it): wait for all three processes.
    let pids = {
        let start = Instant::now();
        loop {
            let pids = pids_in_domain(&name);
            let up = ["pushq-sim", "pushq-tracker", "pushq-learner"]
                .iter()
                .all(|n| pids.iter().any(|(_, c)| c == n));
            if up {
                break pids;
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "pipeline not up after 30 s: {pids:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let mut ours = vec![std::process::id(), supervisor.0.as_ref().unwrap().id()];
    let bench_pid = std::process::id();
    for (pid, comm) in pids {
        ours.push(pid);
        if let Some(&(_, cpu)) = opts.pin.iter().find(|(n, _)| *n == comm) {
            pin_process(pid, cpu);
        }
    }
    let mut profiler = Stopper(profiled.then(|| {
        std::process::Command::new(profiler_path())
            .args(["--domain", &name, "--duration"])
            .arg(format!(
                "{}",
                (WARM_UP.as_secs_f64() + opts.seconds + 5.0).ceil()
            ))
            .arg("--out")
            .arg(dir.path().join("profile"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    }));
    let profiler_pid = profiler.0.as_ref().map(|p| p.id());
    ours.extend(profiler_pid);
    let ours_jiffies = || ours.iter().map(|&p| process_jiffies(p)).sum::<u64>();
    let pipeline_jiffies = || {
        ours.iter()
            .filter(|&&p| p != bench_pid && Some(p) != profiler_pid)
            .map(|&p| process_jiffies(p))
            .sum::<u64>()
    };
    let profiler_jiffies = || profiler_pid.map(process_jiffies).unwrap_or(0);
    // Warm up: let every process (and the profiler) reach its steady state.
    let warm = Instant::now();
    while warm.elapsed() < WARM_UP {
        while commands.receive().unwrap().is_some() {}
        std::thread::sleep(opts.poll);
    }
    let mut latencies_us: Vec<f64> = Vec::new();
    let (mut first_seq, mut last_seq) = (None, 0);
    let mut per_second = Vec::new();
    let mut second_start = (Instant::now(), None::<u64>);
    let (steal0, busy0, total0) = cpu_jiffies();
    let ours0 = ours_jiffies();
    let (pipe0, prof0) = (pipeline_jiffies(), profiler_jiffies());
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < opts.seconds {
        while let Some(c) = commands.receive().unwrap() {
            first_seq.get_or_insert(c.frame_seq);
            second_start.1.get_or_insert(c.frame_seq);
            last_seq = c.frame_seq;
            let s = c.stamps;
            if s.captured > 0 && s.learner_published >= s.captured {
                latencies_us.push((s.learner_published - s.captured) as f64 / 1e3);
            }
        }
        let t = second_start.0.elapsed().as_secs_f64();
        if t >= 1.0 {
            if let Some(seq0) = second_start.1 {
                per_second.push((last_seq - seq0) as f64 / t);
            }
            second_start = (Instant::now(), Some(last_seq));
        }
        std::thread::sleep(opts.poll);
    }
    let elapsed = start.elapsed().as_secs_f64();
    let (steal1, busy1, total1) = cpu_jiffies();
    let ours1 = ours_jiffies();
    let (pipe1, prof1) = (pipeline_jiffies(), profiler_jiffies());
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    drop(commands);
    drop(node);
    profiler.stop();
    supervisor.stop();
    let _ = domain.purge_if_idle();

    assert!(
        !latencies_us.is_empty(),
        "no command in {elapsed:.1} s: is the pipeline built (cargo build --release --bins)?"
    );
    latencies_us.sort_by(f64::total_cmp);
    let q = |p: f64| latencies_us[((latencies_us.len() - 1) as f64 * p) as usize] / 1e3;
    let frames = last_seq - first_seq.unwrap_or(last_seq);
    Run {
        profiled,
        fps: frames as f64 / elapsed,
        fps_min: per_second.iter().copied().fold(f64::INFINITY, f64::min),
        fps_max: per_second.iter().copied().fold(0.0, f64::max),
        p50_ms: q(0.50),
        p99_ms: q(0.99),
        max_ms: q(1.0),
        samples: latencies_us.len(),
        steal: (steal1 - steal0) as f64 / (total1 - total0).max(1) as f64,
        others: (busy1 - busy0).saturating_sub(ours1 - ours0) as f64
            / (total1 - total0).max(1) as f64,
        pipeline_cpu: (pipe1 - pipe0) as f64 / hz / elapsed,
        profiler_cpu: (prof1 - prof0) as f64 / hz / elapsed,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn verdict(ok: bool) -> &'static str {
    if ok { "PASS" } else { "FAIL" }
}

fn main() {
    let opts = options();
    let profile = opts.profile && profiler_path().exists();
    let pin = if opts.pin.is_empty() {
        "none".to_string()
    } else {
        opts.pin
            .iter()
            .map(|(n, c)| format!("{n}={c}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    println!(
        "closed sim loop, lock-step, 768×576, 10 balls: {} run(s) of {:.1} s after {:.0} s warm-up; pin {pin}; bench polls every {} µs; load average at start {}",
        opts.runs,
        opts.seconds,
        WARM_UP.as_secs_f64(),
        opts.poll.as_micros(),
        load_average()
    );
    if opts.profile && !profile {
        println!(
            "  profiler variant SKIPPED: {} is not built (cargo build --release -p pushq-profile)",
            profiler_path().display()
        );
    }
    println!(
        "{:>4} {:<9} {:>9} {:>17} {:>9} {:>9} {:>9} {:>8} {:>6}",
        "run",
        "profiler",
        "frames/s",
        "1 s min–max",
        "p50 ms",
        "p99 ms",
        "max ms",
        "samples",
        "steal"
    );
    static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    let spinners = if opts.keep_awake {
        println!("  --keep-awake: one SCHED_IDLE spinner per CPU (counted in neither column)");
        keep_cpus_awake(&STOP)
    } else {
        Vec::new()
    };
    let mut runs = Vec::new();
    for i in 0..opts.runs {
        for profiled in [false, true] {
            if profiled && !profile {
                continue;
            }
            let r = one_run(&opts, profiled);
            println!(
                "{:>4} {:<9} {:>9.0} {:>17} {:>9.3} {:>9.3} {:>9.3} {:>8} {:>5.1}% {:>6.0}% {:>8.2} {:>8}",
                i + 1,
                if r.profiled { "attached" } else { "-" },
                r.fps,
                format!("{:.0}–{:.0}", r.fps_min, r.fps_max),
                r.p50_ms,
                r.p99_ms,
                r.max_ms,
                r.samples,
                r.steal * 100.0,
                r.others * 100.0,
                r.pipeline_cpu,
                if r.profiled {
                    format!("{:.3}", r.profiler_cpu)
                } else {
                    "-".to_string()
                }
            );
            runs.push(r);
        }
    }
    STOP.store(true, std::sync::atomic::Ordering::Relaxed);
    for s in spinners {
        s.join().unwrap();
    }
    let pick = |profiled: bool, f: fn(&Run) -> f64| {
        median(
            runs.iter()
                .filter(|r| r.profiled == profiled)
                .map(f)
                .collect(),
        )
    };
    let fps = pick(false, |r| r.fps);
    let p50 = pick(false, |r| r.p50_ms);
    let p99 = pick(false, |r| r.p99_ms);
    let spread = |f: fn(&Run) -> f64| {
        let v: Vec<f64> = runs.iter().filter(|r| !r.profiled).map(f).collect();
        (
            v.iter().copied().fold(f64::INFINITY, f64::min),
            v.iter().copied().fold(0.0, f64::max),
        )
    };
    let (fmin, fmax) = spread(|r| r.fps);
    println!();
    println!("median of {} run(s) without the profiler:", opts.runs);
    println!(
        "  frames/s            {fps:>9.0}  (runs {fmin:.0}–{fmax:.0})   goal ≥ {GOAL_FPS:.0}    {}",
        verdict(fps >= GOAL_FPS)
    );
    println!(
        "  frame → command p50 {p50:>9.3} ms                   goal ≤ {GOAL_P50_MS} ms   {}",
        verdict(p50 <= GOAL_P50_MS)
    );
    println!(
        "  frame → command p99 {p99:>9.3} ms                   goal ≤ {GOAL_P99_MS} ms   {}",
        verdict(p99 <= GOAL_P99_MS)
    );
    if profile {
        let fps_p = pick(true, |r| r.fps);
        let change = fps_p / fps - 1.0;
        println!(
            "  with pushq-profile  {fps_p:>9.0} frames/s, p50 {:.3} ms, p99 {:.3} ms",
            pick(true, |r| r.p50_ms),
            pick(true, |r| r.p99_ms)
        );
        println!(
            "  profiler cost       {:>+8.1} %  frames/s (with / without − 1)   goal |change| < {:.0} %   {}",
            change * 100.0,
            GOAL_PROFILE_COST * 100.0,
            verdict(change.abs() < GOAL_PROFILE_COST)
        );
        let prof = pick(true, |r| r.profiler_cpu);
        let pipe = pick(true, |r| r.pipeline_cpu);
        println!(
            "  profiler CPU        {prof:>9.3} CPU = {:.1} % of the pipeline's {pipe:.2} CPU (median)",
            prof / pipe * 100.0
        );
    }
}
