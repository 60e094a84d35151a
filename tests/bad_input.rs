//! Bad input to the real binaries: each case exits non-zero with one line naming the file
//! or field and what was expected, before anything is trained or allocated.

use std::path::Path;

use pushq_e2e::{command, run, stderr};
use sha2::{Digest, Sha256};

#[path = "bad_input_cases.rs"]
mod cases;
use cases::{CASES, Damage};

/// Runs `pushq-learner train ARGS` in `dir`; returns the exit code and stderr.
fn train(dir: &Path, args: &[&str]) -> (Option<i32>, String) {
    let mut cmd = command("pushq-learner");
    cmd.current_dir(dir).args(["train", "--quiet"]);
    if !args.contains(&"--out") {
        cmd.args(["--out", "out"]);
    }
    let out = run(cmd.args(args));
    (out.status.code(), stderr(&out))
}

/// Exit 1 and exactly one line, which contains every one of `expected`.
fn assert_one_line(what: &str, (code, err): (Option<i32>, String), expected: &[&str]) {
    assert_eq!(code, Some(1), "{what}: {err}");
    assert_eq!(err.lines().count(), 1, "{what}: not one line: {err}");
    for e in expected {
        assert!(err.contains(e), "{what}: no {e:?} in {err}");
    }
}

#[test]
fn bad_world_and_grid_configs_name_their_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "objects = 0",
            "[world]\nobjects = 0\n",
            "world.objects: expected at least 1 ball",
        ),
        (
            "a ball larger than the plane",
            "[world]\nball_diameter = 200.0\n",
            "world.ball_diameter: expected a ball smaller than the plane",
        ),
        (
            "a plane wider than any slide",
            "[world]\nwidth = 1e308\n",
            "world.width: a side from 0.01 to 1000 mm (a slide under a camera), got 1e308",
        ),
        (
            "a step longer than the plane",
            "[world]\nstep = 500\n",
            "world.step: a step from 0.01 mm to 1/10 of the plane's shorter side (10.6005 mm), got 500",
        ),
        (
            "a grid too large for memory",
            "[grid]\ncells_x = 100000\ncells_y = 100000\n",
            "grid: expected a table that fits in memory: 100000 × 100000 cells",
        ),
    ];
    for (what, toml, expected) in cases {
        std::fs::write(dir.path().join("bad.toml"), toml).unwrap();
        let got = train(dir.path(), &["--config", "bad.toml", "--steps", "10"]);
        assert_one_line(what, got, &["bad.toml: ", expected]);
        assert!(!dir.path().join("out").exists(), "{what}: wrote a table");
    }
    let (code, err) = train(dir.path(), &["--objects", "0", "--steps", "10"]);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(
        err,
        "pushq-learner: error: invalid value '0' for '--objects <OBJECTS>': expected a whole \
         number of balls from 1 to 100000, found 0\n"
    );
    let got = train(dir.path(), &["--objects", "5000", "--steps", "10"]);
    assert_one_line(
        "--objects 5000",
        got,
        &["--objects: discs covering at most 30 % of the plane, got 5000"],
    );
}

#[test]
fn zero_steps_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (code, err) = train(dir.path(), &["--steps", "0"]);
    assert_eq!(code, Some(2), "{err}");
    // clap's error line alone, without its usage hint.
    assert_eq!(
        err,
        "pushq-learner: error: invalid value '0' for '--steps <STEPS>': expected a whole \
         number of steps from 1 to 1000000000000, found 0\n"
    );
    assert!(!dir.path().join("out").exists());
}

#[test]
fn a_missing_file_prints_its_cause_once_and_a_directory_is_called_one() {
    let dir = tempfile::tempdir().unwrap();
    let (code, err) = train(dir.path(), &["--config", "nope.toml", "--steps", "10"]);
    assert_one_line(
        "missing config",
        (code, err.clone()),
        &["nope.toml: cannot read: "],
    );
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");

    std::fs::create_dir(dir.path().join("folder")).unwrap();
    let got = train(dir.path(), &["--config", "folder", "--steps", "10"]);
    assert_one_line("a directory", got, &["folder: cannot read: Is a directory"]);

    let (code, err) = train(dir.path(), &["--init", "folder", "--steps", "10"]);
    assert_one_line("no table", (code, err.clone()), &["folder/q.npy: "]);
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}

#[test]
fn a_table_of_another_shape_is_called_that_not_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let (code, err) = train(dir.path(), &["--steps", "2000"]);
    assert_eq!(code, Some(0), "{err}");
    // Rewrite the header's shape, keeping the data and its length.
    let npy = dir.path().join("out/q.npy");
    let bytes = std::fs::read(&npy).unwrap();
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).unwrap();
    let body = header.trim_end().replace("(110495, 8)", "(1000, 8)");
    let other = format!("{body:width$}\n", width = header_len - 1);
    assert_eq!(other.len(), header_len);
    let mut rewritten = bytes[..10].to_vec();
    rewritten.extend_from_slice(other.as_bytes());
    rewritten.extend_from_slice(&bytes[10 + header_len..]);
    std::fs::write(&npy, rewritten).unwrap();
    let got = train(
        dir.path(),
        &["--init", "out", "--steps", "10", "--out", "again"],
    );
    assert_one_line(
        "wrong shape",
        got,
        &["out/q.npy: shape (1000, 8), expected (110495, 8) for a 193×144 grid"],
    );
}

/// Runs pushq binary `name` with `args` in `dir`; returns the exit code and stderr.
fn run_in(dir: &Path, name: &str, args: &[&str]) -> (Option<i32>, String) {
    let out = run(command(name).current_dir(dir).args(args));
    (out.status.code(), stderr(&out))
}

#[test]
fn tracker_calibrate_and_profiler_print_an_io_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &[&str], &str); 3] = [
        (
            "pushq-tracker",
            &[
                "offline",
                "--input",
                "x.mp4",
                "--out",
                "o.csv",
                "--calibration",
                "nope.toml",
            ],
            "pushq-tracker: error: nope.toml: cannot read: ",
        ),
        (
            "pushq-calibrate",
            &["points", "nope.toml"],
            "pushq-calibrate: error: nope.toml: cannot read: ",
        ),
        (
            "pushq-profile",
            &["plot", "--csv", "nope.csv", "--out", "p.png"],
            "pushq-profile: error: nope.csv: cannot read: ",
        ),
    ];
    for (name, args, expected) in cases {
        let (code, err) = run_in(dir.path(), name, args);
        assert_one_line(name, (code, err.clone()), &[expected]);
        assert_eq!(
            err.matches("No such file or directory").count(),
            1,
            "{name}: {err}"
        );
    }

    // A calibration that cannot be written: four points that fit, and a file where the
    // output's folder should be. `points` logs its fit first; the error is the last line.
    let mut points = String::new();
    for (u, v) in [(0, 0), (100, 0), (0, 100), (100, 100)] {
        points += &format!("[[point]]\npx = [{u}.0, {v}.0]\nmm = [{u}.0, {v}.0]\n");
    }
    std::fs::write(dir.path().join("points.toml"), points).unwrap();
    std::fs::write(dir.path().join("file"), "").unwrap();
    let args = ["points", "points.toml", "--out", "file/sub/cal.toml"];
    let (code, err) = run_in(dir.path(), "pushq-calibrate", &args);
    assert_eq!(code, Some(1), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("pushq-calibrate: error: file/sub/cal.toml: cannot write: "),
        "{err}"
    );
    assert_eq!(err.matches("Not a directory").count(), 1, "{err}");
}

/// Launch files out of range or unsafe, refused by `pushq-supervisor` when read: exit 2,
/// one line naming the file, the field, the value and the range, nothing started and no
/// file of a domain left.
#[test]
fn launch_file_values_out_of_range_are_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("started");
    let first = format!(
        "[[process]]\nname = \"first\"\nprogram = \"sh\"\nargs = [\"-c\", \"touch {}\"]\n",
        marker.display()
    );
    let long = "s".repeat(300);
    let cases: [(&str, String, &str); 6] = [
        (
            "backoff_ms",
            "backoff_ms = 9223372036854775807\n".into(),
            "process[1].backoff_ms: expected 0 to 60000 ms, found 9223372036854775807",
        ),
        (
            "max_backoff_ms",
            "max_backoff_ms = 1e3\n".into(),
            "process[1].max_backoff_ms: ",
        ),
        (
            "max_restarts",
            "max_restarts = -1\n".into(),
            "process[1].max_restarts: expected 0 to 1000 restarts, found -1",
        ),
        (
            "healthy_after_s",
            "healthy_after_s = inf\n".into(),
            "process[1].healthy_after_s: expected a number of seconds from 0.01 to 86400, found inf",
        ),
        (
            "ready",
            format!("ready = [\"{long}\"]\n"),
            "process[1].ready: expected a service name of at most 255 bytes",
        ),
        (
            "program",
            "".into(),
            "a launch file may not start a supervisor",
        ),
    ];
    for (what, extra, expected) in cases {
        let program = if what == "program" {
            "pushq-supervisor"
        } else {
            "sh"
        };
        let text = format!("{first}\n[[process]]\nname = \"x\"\nprogram = \"{program}\"\n{extra}");
        let path = dir.path().join(format!("{what}.toml"));
        std::fs::write(&path, text).unwrap();
        let (code, err) = run_in(dir.path(), "pushq-supervisor", &[path.to_str().unwrap()]);
        assert_eq!(code, Some(2), "{what}: {err}");
        assert_eq!(err.lines().count(), 1, "{what}: not one line: {err}");
        assert!(
            err.contains(&format!("{}:", path.display())),
            "{what}: {err}"
        );
        assert!(err.contains(expected), "{what}: no {expected:?} in {err}");
        assert!(!marker.exists(), "{what}: a process was started");
    }
    // The top-level interval: 1e-6 s would print 10^6 status lines a second.
    let path = dir.path().join("interval.toml");
    std::fs::write(&path, format!("status_interval_s = 1e-6\n{first}")).unwrap();
    let (code, err) = run_in(dir.path(), "pushq-supervisor", &[path.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains(
            "status_interval_s: expected a number of seconds from 0.1 to 3600, found 1e-6"
        ),
        "{err}"
    );
    assert!(!marker.exists());
}

/// The six values every numeric flag is given.
const ABSURD: [&str; 6] = ["-1", "0", "inf", "nan", "1e300", "1e-300"];

/// One binary's part of the sweep: its numeric flags, each as (subcommand, the arguments
/// before the flag, the flag); the arguments make a run that accepts the value end at
/// once (a table, file or domain that does not exist). `other` lists its flags that take
/// a value that is not a number (checked by the case table of `bad_input_cases.rs`).
struct Sweep {
    bin: &'static str,
    numeric: &'static [(&'static str, &'static [&'static str], &'static str)],
    other: &'static [&'static str],
}

const NO_DOMAIN: &[&str] = &["--domain", "no.such"];
const CAL_WORLD: &[&str] = &["world", "--recording", "no-such-dir"];
const RUN: &[&str] = &[
    "run",
    "--domain",
    "no-such-pipeline",
    "--table",
    "no-such-table",
];
const RUN_PS: &[&str] = &[
    "run",
    "--domain",
    "no-such-pipeline",
    "--table",
    "no-such-table",
    "--method",
    "ps",
];
const TRAIN: &[&str] = &["train", "--quiet", "--init", "no-such-table"];
const TRAIN_PS: &[&str] = &[
    "train",
    "--quiet",
    "--init",
    "no-such-table",
    "--method",
    "ps",
];
const REPRODUCE: &[&str] = &["reproduce", "--quiet", "--config", "no-such.toml"];
const POLICY: &[&str] = &["policy", "--table", "no-such-table"];
const RECORD: &[&str] = &["--domain", "no.such", "--out", "rec"];
const COMPARE: &[&str] = &[
    "compare",
    "--domain",
    "no.such",
    "--recording",
    "no-such-dir",
];
const VIEW: &[&str] = &["--domain", "no.such", "--save", "v.rrd"];
const MOTOR: &[&str] = &["--domain", "no.such", "--dry-run"];
const METHOD_FLAGS: [&str; 5] = [
    "--model-outcomes",
    "--planning-steps",
    "--planning-alpha",
    "--queue-capacity",
    "--priority-threshold",
];

/// Every binary of processes/ with every numeric flag. A binary missing here, or a flag
/// its `--help` shows that is in neither list, fails the sweep.
const SWEEPS: &[Sweep] = &[
    Sweep {
        bin: "pushq-bridge",
        numeric: &[
            ("", NO_DOMAIN, "--lease-ms"),
            ("", NO_DOMAIN, "--max-command-age-ms"),
            ("", NO_DOMAIN, "--status-interval-s"),
        ],
        other: &[
            "--domain",
            "--rig",
            "--out",
            "--in",
            "--listen",
            "--connect",
            "--user",
            "--password-file",
            "--peers-file",
            "--tls-cert",
            "--tls-key",
            "--tls-ca",
        ],
    },
    Sweep {
        bin: "pushq-calibrate",
        numeric: &[
            (
                "reference",
                &["reference", "--input", "none.png"],
                "--frames",
            ),
            ("sim", &["sim", "--out", "sim.toml"], "--width"),
            ("sim", &["sim", "--out", "sim.toml"], "--height"),
            ("world", CAL_WORLD, "--bootstrap"),
            ("world", CAL_WORLD, "--first-s"),
            ("world", CAL_WORLD, "--fps"),
            ("world", CAL_WORLD, "--stage-feed"),
        ],
        other: &[
            "--recording",
            "--out",
            "--input",
            "--config",
            "--calibration",
            "--plane-mm",
            "--stage-set",
        ],
    },
    Sweep {
        bin: "pushq-capture",
        numeric: &[
            ("", &[], "--fps"),
            ("", &[], "--frames"),
            ("", &[], "--lockstep-timeout-ms"),
        ],
        other: &["--domain", "--source", "--pace", "--format"],
    },
    Sweep {
        bin: "pushq-learner",
        numeric: &[
            ("run", RUN, "--keep"),
            ("run", RUN, "--epsilon"),
            ("run", RUN, "--checkpoint-s"),
            ("run", RUN, "--state-timeout-ms"),
            ("run", RUN, "--settle-ms"),
            ("run", RUN, "--step-timeout-ms"),
            ("run", RUN, "--seed"),
            ("run", RUN, "--window"),
            ("run", RUN_PS, METHOD_FLAGS[0]),
            ("run", RUN_PS, METHOD_FLAGS[1]),
            ("run", RUN_PS, METHOD_FLAGS[2]),
            ("run", RUN_PS, METHOD_FLAGS[3]),
            ("run", RUN_PS, METHOD_FLAGS[4]),
            ("train", TRAIN, "--objects"),
            ("train", TRAIN, "--steps"),
            ("train", TRAIN, "--alpha"),
            ("train", TRAIN, "--gamma"),
            ("train", TRAIN, "--epsilon"),
            ("train", TRAIN, "--seed"),
            ("train", TRAIN_PS, METHOD_FLAGS[0]),
            ("train", TRAIN_PS, METHOD_FLAGS[1]),
            ("train", TRAIN_PS, METHOD_FLAGS[2]),
            ("train", TRAIN_PS, METHOD_FLAGS[3]),
            ("train", TRAIN_PS, METHOD_FLAGS[4]),
            ("reproduce", REPRODUCE, "--seeds"),
            ("policy", POLICY, "--radius"),
        ],
        other: &[
            "--domain",
            "--table",
            "--config",
            "--out",
            "--init",
            "--method",
            "--figures",
            "--from",
            "--rig-domain",
        ],
    },
    // pushq-motor and pushq-grbl-sim: their flags are their engineer's (issue 24); the
    // entries follow their `--help` as committed.
    Sweep {
        bin: "pushq-motor",
        numeric: &[
            ("", MOTOR, "--baud"),
            ("", MOTOR, "--step-mm"),
            ("", MOTOR, "--feed-mm-min"),
            ("", MOTOR, "--fps"),
            ("", MOTOR, "--deadline-ms"),
            ("", MOTOR, "--status-hz"),
            ("", MOTOR, "--ack-timeout-ms"),
            ("", MOTOR, "--bounds"),
        ],
        other: &["--domain", "--port", "--protocol", "--axes"],
    },
    Sweep {
        bin: "pushq-grbl-sim",
        numeric: &[
            ("", &[], "--error-every-jog"),
            ("", &[], "--delay-ok-ms"),
            ("", &[], "--run-race-every"),
            ("", &[], "--baud"),
        ],
        other: &["--set"],
    },
    Sweep {
        bin: "pushq-profile",
        numeric: &[("", NO_DOMAIN, "--duration"), ("", NO_DOMAIN, "--wait-s")],
        other: &["--domain", "--out", "--csv"],
    },
    Sweep {
        bin: "pushq-record",
        numeric: &[
            ("", RECORD, "--frames"),
            ("", RECORD, "--fps"),
            ("", RECORD, "--png-level"),
            ("", RECORD, "--encoders"),
            ("", RECORD, "--encoder-cpus"),
            ("", RECORD, "--queue"),
            ("", RECORD, "--wait-s"),
            ("compare", COMPARE, "--wait-s"),
        ],
        other: &["--domain", "--out", "--format", "--recording"],
    },
    Sweep {
        bin: "pushq-sim",
        numeric: &[
            ("", NO_DOMAIN, "--objects"),
            ("", NO_DOMAIN, "--seed"),
            ("", NO_DOMAIN, "--width"),
            ("", NO_DOMAIN, "--height"),
            ("", NO_DOMAIN, "--fps"),
            ("", NO_DOMAIN, "--command-timeout-ms"),
            ("", NO_DOMAIN, "--frames"),
            ("", NO_DOMAIN, "--stage-feed"),
            ("", NO_DOMAIN, "--camera-latency-ms"),
            ("", NO_DOMAIN, "--command-latency-ms"),
        ],
        other: &[
            "--domain",
            "--config",
            "--camera",
            "--pace",
            "--stage",
            "--grbl-link",
            "--stage-set",
            "--latency-from",
        ],
    },
    // No numeric flag: its numbers are a launch file's (the case table's launch cases).
    Sweep {
        bin: "pushq-supervisor",
        numeric: &[],
        other: &[],
    },
    Sweep {
        bin: "pushq-tracker",
        numeric: &[
            ("", NO_DOMAIN, "--opencv-threads"),
            ("", NO_DOMAIN, "--deadline-ms"),
            ("", NO_DOMAIN, "--frames"),
            ("live", &["live", "--domain", "no.such"], "--opencv-threads"),
            ("live", &["live", "--domain", "no.such"], "--deadline-ms"),
            ("live", &["live", "--domain", "no.such"], "--frames"),
            ("offline", &["offline"], "--opencv-threads"),
            ("check", &["check"], "--opencv-threads"),
            ("check", &["check"], "--frames"),
        ],
        other: &[
            "--domain",
            "--calibration",
            "--plane-mm",
            "--reference",
            "--input",
            "--out",
        ],
    },
    Sweep {
        bin: "pushq-view",
        numeric: &[
            ("", VIEW, "--web"),
            ("", VIEW, "--max-rate"),
            ("", VIEW, "--image-every"),
            ("", VIEW, "--downscale"),
            ("", VIEW, "--trail"),
            ("", VIEW, "--policy-every-s"),
            ("", VIEW, "--policy-radius"),
            ("", VIEW, "--queue"),
            ("", VIEW, "--duration-s"),
            ("", VIEW, "--wait-s"),
        ],
        other: &[
            "--domain",
            "--save",
            "--connect",
            "--bind",
            "--viewer",
            "--table",
        ],
    },
];

/// The binaries of the workspace's process crates (`[[bin]] name` of processes/*/Cargo.toml).
fn process_binaries() -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../processes");
    let mut bins = Vec::new();
    for entry in std::fs::read_dir(&root).expect("processes/") {
        let manifest = entry.expect("processes/ entry").path().join("Cargo.toml");
        let Ok(text) = std::fs::read_to_string(&manifest) else {
            continue;
        };
        let mut in_bin = false;
        for line in text.lines().map(str::trim) {
            if line.starts_with('[') {
                in_bin = line == "[[bin]]";
            } else if in_bin && let Some(name) = line.strip_prefix("name = ") {
                bins.push(name.trim_matches('"').to_string());
            }
        }
    }
    bins.sort();
    bins
}

/// The flags that take a value in `bin`'s `--help`, and in each subcommand's, as
/// (subcommand, flag); `""` is the top level.
fn value_flags(bin: &str) -> Vec<(String, String)> {
    let help = |args: &[&str]| {
        let out = run(command(bin).args(args).arg("--help"));
        assert!(out.status.success(), "{bin} {args:?} --help");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let top = help(&[]);
    let mut subs = vec![String::new()];
    let mut in_commands = false;
    for line in top.lines() {
        if line.starts_with("Commands:") {
            in_commands = true;
        } else if in_commands && line.starts_with("  ") && !line.starts_with("   ") {
            let name = line.split_whitespace().next().unwrap_or_default();
            if name != "help" {
                subs.push(name.to_string());
            }
        } else if !line.starts_with(' ') {
            in_commands = false;
        }
    }
    let mut flags = Vec::new();
    for sub in subs {
        let text = if sub.is_empty() {
            top.clone()
        } else {
            help(&[&sub])
        };
        for line in text.lines() {
            let tokens: Vec<&str> = line.split_whitespace().collect();
            let at = match tokens.first() {
                Some(t) if t.starts_with("--") => 0,
                Some(t) if t.len() == 3 && t.starts_with('-') && t.ends_with(',') => 1,
                _ => continue,
            };
            let (Some(flag), Some(value)) = (tokens.get(at), tokens.get(at + 1)) else {
                continue;
            };
            if flag.starts_with("--") && (value.starts_with('<') || value.starts_with("[<")) {
                flags.push((sub.clone(), flag.to_string()));
            }
        }
    }
    flags
}

/// Runs `bin ARGS` in `dir` for at most 10 s (a run that accepted its value and goes on
/// is stopped then: `None`); returns the exit code and stderr.
fn run_briefly(dir: &Path, bin: &str, args: &[&str]) -> (Option<Option<i32>>, String) {
    let log = dir.join("stderr.log");
    let mut child = command(bin)
        .current_dir(dir)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).expect("stderr log"))
        .spawn()
        .unwrap_or_else(|e| panic!("start {bin}: {e}"));
    let start = std::time::Instant::now();
    let code = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break Some(status.code());
        }
        if start.elapsed() > std::time::Duration::from_secs(10) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    (code, std::fs::read_to_string(&log).unwrap_or_default())
}

/// Every binary in processes/ (listed from the workspace, so a new one without an entry
/// fails) and every numeric flag of each (listed from its `--help`, so a new flag in
/// neither list fails), given each of `-1`, `0`, `inf`, `nan`, `1e300` and `1e-300`: no
/// exit code 101, no "panicked", and every refusal exactly one line on stderr naming the
/// flag and what was expected. `-1`, `inf`, `nan` and `1e300` are never in range.
#[test]
fn every_numeric_flag_of_every_binary_refuses_absurd_values_by_name() {
    let bins = process_binaries();
    let swept: Vec<&str> = SWEEPS.iter().map(|s| s.bin).collect();
    for bin in &bins {
        assert!(
            swept.contains(&bin.as_str()),
            "{bin}: a binary of processes/ without an entry in SWEEPS"
        );
    }
    let mut faults = Vec::new();
    for sweep in SWEEPS {
        assert!(
            bins.iter().any(|b| b == sweep.bin),
            "{}: no such binary",
            sweep.bin
        );
        for (sub, flag) in value_flags(sweep.bin) {
            let covered = sweep
                .numeric
                .iter()
                .any(|(s, _, f)| *s == sub && *f == flag);
            if !(covered || sweep.other.contains(&flag.as_str())) {
                faults.push(format!(
                    "{} {sub} {flag}: a flag with a value in neither the numeric nor the other list",
                    sweep.bin
                ));
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let (mut refused, mut accepted, mut cases) = (0, Vec::new(), 0);
    for sweep in SWEEPS {
        for (_, before, flag) in sweep.numeric {
            for value in ABSURD {
                cases += 1;
                let mut args = before.to_vec();
                args.extend([*flag, value]);
                let what = format!("{} {}", sweep.bin, args.join(" "));
                let (code, err) = run_briefly(dir.path(), sweep.bin, &args);
                let clap = err.contains(&format!("invalid value '{value}' for '{flag}"));
                let validated = err.contains(&format!("{flag}: "));
                let fault = if code == Some(Some(101)) || err.contains("panicked") {
                    Some("panicked")
                } else if err.contains("unexpected argument") {
                    Some("taken for a flag")
                } else if clap || validated {
                    refused += 1;
                    if code != Some(Some(if clap { 2 } else { 1 })) {
                        Some("refused with another exit code")
                    } else if err.lines().count() != 1 {
                        Some("not one line")
                    } else if !err.contains("expected") {
                        Some("no range")
                    } else if !err.starts_with(&format!("{}: ", sweep.bin)) {
                        Some("not prefixed with its binary")
                    } else {
                        None
                    }
                } else if !["0", "1e-300"].contains(&value) {
                    Some("accepted")
                } else if code == Some(Some(0)) {
                    Some("ran to the end")
                } else {
                    // In range: the run went on and stopped at the other arguments.
                    accepted.push(what.clone());
                    None
                };
                if let Some(fault) = fault {
                    faults.push(format!("{what}: {fault} (exit {code:?}): {err}"));
                }
            }
        }
    }
    println!(
        "{} binaries, {cases} cases: {refused} refused by name, {} in range: {accepted:#?}",
        SWEEPS.len(),
        accepted.len()
    );
    assert!(faults.is_empty(), "{}", faults.join("\n"));
}

/// Damages the copy of a trained table at `dir/t`.
fn damage(dir: &Path, how: Damage) {
    let (npy, meta) = (dir.join("t/q.npy"), dir.join("t/meta.toml"));
    let bytes = std::fs::read(&npy).unwrap();
    match how {
        Damage::Garbage => std::fs::write(&npy, vec![0x5a; bytes.len()]).unwrap(),
        Damage::Truncated => std::fs::write(&npy, &bytes[..bytes.len() / 2]).unwrap(),
        Damage::Empty => std::fs::write(&npy, b"").unwrap(),
        Damage::AllNan => {
            // The values after the header, every one NaN, and the checksum to match.
            let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            let mut nan = bytes[..10 + header_len].to_vec();
            while nan.len() < bytes.len() {
                nan.extend_from_slice(&f64::NAN.to_le_bytes());
            }
            let old = format!("{:x}", Sha256::digest(&bytes));
            let new = format!("{:x}", Sha256::digest(&nan));
            std::fs::write(&npy, nan).unwrap();
            let text = std::fs::read_to_string(&meta).unwrap();
            assert!(text.contains(&old), "meta.toml holds no table_sha256");
            std::fs::write(&meta, text.replace(&old, &new)).unwrap();
        }
        Damage::MetaGarbled => std::fs::write(&meta, "table_sha256 = [[\n").unwrap(),
        Damage::MetaMissing => std::fs::remove_file(&meta).unwrap(),
        Damage::NpyMissing => std::fs::remove_file(&npy).unwrap(),
    }
}

/// Copies the files of folder `from` into a new folder `to`.
fn copy_table(from: &Path, to: &Path) {
    std::fs::create_dir(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            std::fs::copy(&path, to.join(path.file_name().unwrap())).unwrap();
        }
    }
}

/// The case table of `bad_input_cases.rs` (at least 115 cases: flags, config fields,
/// launch-file fields, paths, garbled files, damaged tables): each exits non-zero with
/// exactly one line on stderr that names its flag, field or file, no exit code 101, no
/// "panicked", and no launch-file process started.
#[test]
fn every_case_of_the_bad_input_table_is_one_line_naming_its_field() {
    assert!(CASES.len() >= 115, "{} cases", CASES.len());
    let root = tempfile::tempdir().unwrap();
    // One trained table, copied and damaged by the table cases.
    let (code, err) = train(root.path(), &["--steps", "1000", "--out", "base"]);
    assert_eq!(code, Some(0), "{err}");
    let mut failures = Vec::new();
    for (i, case) in CASES.iter().enumerate() {
        let dir = root.path().join(format!("case{i}"));
        std::fs::create_dir(&dir).unwrap();
        for (name, text) in case.files {
            if let Some(folder) = name.strip_suffix('/') {
                std::fs::create_dir_all(dir.join(folder)).unwrap();
            } else {
                std::fs::write(dir.join(name), text.replace("{LONG}", &"s".repeat(300))).unwrap();
            }
        }
        if let Some(how) = case.table {
            copy_table(&root.path().join("base"), &dir.join("t"));
            damage(&dir, how);
        }
        let (code, err) = run_briefly(&dir, case.bin, case.args);
        let what = format!("{} ({} {})", case.what, case.bin, case.args.join(" "));
        let fault = if code == Some(Some(101)) || err.contains("panicked") {
            Some("panicked")
        } else if code.is_none() {
            Some("still running after 10 s")
        } else if code == Some(Some(0)) {
            Some("exit 0")
        } else if err.lines().count() != 1 {
            Some("not one line")
        } else if !err.contains(case.names) {
            Some("does not name it")
        } else if !err.starts_with(&format!("{}: ", case.bin)) {
            Some("not prefixed with its binary")
        } else if dir.join("started").exists() {
            Some("a process was started")
        } else {
            None
        };
        if let Some(fault) = fault {
            failures.push(format!(
                "{what}: {fault} ({:?} {:?}): {err}",
                case.names, code
            ));
        }
    }
    println!("{} cases, {} failed", CASES.len(), failures.len());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
