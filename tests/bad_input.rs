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
    let got = train(dir.path(), &["--objects", "0", "--steps", "10"]);
    assert_one_line("--objects 0", got, &["--objects: expected at least 1 ball"]);
}

#[test]
fn zero_steps_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (code, err) = train(dir.path(), &["--steps", "0"]);
    assert_eq!(code, Some(2), "{err}");
    // clap's error line, then its usual hint.
    assert_eq!(
        err.lines().next().unwrap(),
        "error: invalid value '0' for '--steps <STEPS>': expected at least 1 step"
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
