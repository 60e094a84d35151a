//! Bad input to the real binaries: each case exits non-zero with one line naming the file
//! or field and what was expected, before anything is trained or allocated.

use std::path::Path;

use pushq_e2e::{command, run, stderr};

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
         number of balls from 1 to 100000\n"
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
         number of steps from 1 to 1000000000000\n"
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

/// Every numeric flag of pushq-capture, pushq-profile, pushq-calibrate and pushq-tracker
/// with `-1`, `0`, `inf`, `nan`, `1e300` and `1e-300`: never a panic (exit 101), and a
/// refusal is one line naming the flag and its range. The other arguments make a run
/// that accepts the value end at once (a required argument left out, a domain name
/// that is not one, a file that does not exist).
#[test]
fn numeric_flags_refuse_absurd_values_by_name_and_never_panic() {
    let flags: [(&str, &[&str], &str); 12] = [
        ("pushq-capture", &[], "--fps"),
        ("pushq-capture", &[], "--frames"),
        ("pushq-capture", &[], "--lockstep-timeout-ms"),
        ("pushq-profile", &["--domain", "no.such"], "--duration"),
        ("pushq-profile", &["--domain", "no.such"], "--wait-s"),
        (
            "pushq-calibrate",
            &["reference", "--input", "none.png"],
            "--frames",
        ),
        ("pushq-calibrate", &["sim", "--out", "sim.toml"], "--width"),
        ("pushq-calibrate", &["sim", "--out", "sim.toml"], "--height"),
        ("pushq-tracker", &["--domain", "no.such"], "--deadline-ms"),
        ("pushq-tracker", &["--domain", "no.such"], "--frames"),
        ("pushq-tracker", &["offline"], "--opencv-threads"),
        ("pushq-tracker", &["check"], "--frames"),
    ];
    let dir = tempfile::tempdir().unwrap();
    let (mut refused, mut accepted) = (0, Vec::new());
    for (bin, before, flag) in flags {
        for value in ["-1", "0", "inf", "nan", "1e300", "1e-300"] {
            let mut args = before.to_vec();
            args.extend([flag, value]);
            let (code, err) = run_in(dir.path(), bin, &args);
            let what = format!("{bin} {}", args.join(" "));
            assert_ne!(code, Some(101), "{what}: panicked: {err}");
            assert_ne!(code, Some(0), "{what}: ran");
            let last = err.lines().last().unwrap_or_default();
            if err.contains(&format!("invalid value '{value}' for '{flag} ")) {
                assert_eq!(code, Some(2), "{what}: {err}");
                assert_eq!(err.lines().count(), 1, "{what}: not one line: {err}");
                assert!(err.contains(" from "), "{what}: no range in {err}");
                assert!(err.contains(&format!("found {value}")), "{what}: {err}");
                refused += 1;
            } else {
                // In range, so the run went on and stopped at the other argument.
                assert!(["0", "1e-300"].contains(&value), "{what}: accepted: {err}");
                assert!(!last.is_empty(), "{what}: no error line");
                accepted.push(what);
            }
        }
    }
    println!("{refused} of 72 refused by name; in range: {accepted:#?}");
}

/// Every number flag of `pushq-learner run` and `train`, given each of `-1`, `0`, `inf`,
/// `nan`, `1e300`, `1e-300`: never a panic (101) nor clap's `unexpected argument '-1'`;
/// one line, naming the flag, unless the value is in range (then the run goes on to the
/// table, which does not exist: that one line).
#[test]
fn the_learners_number_flags_refuse_out_of_range_values_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let values = ["-1", "0", "inf", "nan", "1e300", "1e-300"];
    // In range: ε, γ in [0, 1], α and the planning step in (0, 1], a priority ≥ 0.
    let accepted = [
        ("--epsilon", "0"),
        ("--epsilon", "1e-300"),
        ("--gamma", "0"),
        ("--gamma", "1e-300"),
        ("--alpha", "1e-300"),
        ("--seed", "0"),
        ("--settle-ms", "0"),
        ("--planning-steps", "0"),
        ("--planning-alpha", "1e-300"),
        ("--priority-threshold", "0"),
        ("--priority-threshold", "1e-300"),
        ("--priority-threshold", "1e300"),
        ("--priority-threshold", "inf"),
    ];
    let no_table = ["--domain", "no-such-pipeline", "--table", "no-such-table"];
    let init = ["--quiet", "--init", "no-such-table"];
    let cases: [(&str, &[&str], &[&str]); 4] = [
        (
            "run",
            &no_table,
            &[
                "--keep",
                "--epsilon",
                "--checkpoint-s",
                "--state-timeout-ms",
                "--seed",
                "--window",
                "--settle-ms",
                "--step-timeout-ms",
            ],
        ),
        (
            "run",
            &[&no_table[..], &["--method", "ps"]].concat(),
            &[
                "--model-outcomes",
                "--planning-steps",
                "--planning-alpha",
                "--queue-capacity",
                "--priority-threshold",
            ],
        ),
        (
            "train",
            &init,
            &[
                "--objects",
                "--steps",
                "--alpha",
                "--gamma",
                "--epsilon",
                "--seed",
            ],
        ),
        (
            "train",
            &[&init[..], &["--method", "ps"]].concat(),
            &[
                "--model-outcomes",
                "--planning-steps",
                "--planning-alpha",
                "--queue-capacity",
                "--priority-threshold",
            ],
        ),
    ];
    let mut refused = 0;
    for (sub, base, flags) in cases {
        for flag in flags {
            for value in values {
                let what = format!("{sub} {flag} {value}");
                let (code, err) = run_in(
                    dir.path(),
                    "pushq-learner",
                    &[&[sub], base, &[flag, value]].concat(),
                );
                assert!(matches!(code, Some(1 | 2)), "{what}: exit {code:?}: {err}");
                assert_eq!(err.lines().count(), 1, "{what}: not one line: {err}");
                assert!(!err.contains("unexpected argument"), "{what}: {err}");
                if accepted.contains(&(flag, value)) {
                    assert!(err.contains("no-such-table: No such file"), "{what}: {err}");
                } else {
                    refused += 1;
                    let lower = err.to_lowercase();
                    assert!(
                        err.contains(&format!("{flag} <")) || err.contains(&format!("{flag}: ")),
                        "{what}: the flag is not named: {err}"
                    );
                    assert!(
                        lower.contains(&format!("'{value}'"))
                            || lower.contains(&format!("got {value}"))
                            || lower.contains("got 1000000000"),
                        "{what}: the value is not named: {err}"
                    );
                    assert!(lower.contains("expected"), "{what}: no range: {err}");
                }
            }
        }
    }
    // 24 flags × 6 values; 22 of them in range (ε, the seed and the method's in both).
    assert_eq!(refused, 24 * 6 - 22);
}
