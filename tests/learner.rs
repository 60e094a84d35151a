//! `pushq-learner train` and `reproduce` as a user runs them: files written, tables
//! continued, Ctrl-C saving a whole table, bad tables refused with one-line errors.

use pushq_e2e::{command, run, signal, stderr, stdout, wait_with_limit};
use pushq_learning::GridConfig;
use pushq_learning::table_file;
use sha2::{Digest, Sha256};
use std::path::Path;
use std::time::Duration;

fn train(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut cmd = command("pushq-learner");
    cmd.args(["train", "--quiet", "--out"]).arg(out).args(extra);
    run(&mut cmd)
}

#[test]
fn train_writes_curve_table_and_meta() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = train(
        &out,
        &[
            "--steps",
            "200000",
            "--objects",
            "5",
            "--alpha",
            "0.2",
            "--seed",
            "4",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("200000 steps"), "{}", stdout(&o));

    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    let mut lines = curve.lines();
    assert_eq!(lines.next(), Some("step,avg_reward"));
    let rows: Vec<(u64, f64)> = lines
        .map(|l| {
            let (s, r) = l.split_once(',').unwrap();
            (s.parse().unwrap(), r.parse().unwrap())
        })
        .collect();
    assert_eq!(rows.len(), 100, "one row per 2,000-step window");
    assert_eq!(rows[0].0, 2_000);
    assert!(rows.iter().all(|&(_, r)| (0.0..=1.0).contains(&r)));

    let bytes = std::fs::read(out.join("q.npy")).unwrap();
    let meta = std::fs::read_to_string(out.join("meta.toml")).unwrap();
    let sha: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert!(
        meta.contains(&format!("table_sha256 = \"{sha}\"")),
        "{meta}"
    );
    for field in [
        "steps = 200000",
        "objects = 5",
        "seed = 4",
        "alpha = 0.2",
        "gamma = 0.5",
        "shape = [",
        "[world]",
        "[grid]",
    ] {
        assert!(meta.contains(field), "meta.toml lacks {field}: {meta}");
    }
    let (table, _) = table_file::load(&out, GridConfig::default()).unwrap();
    assert_eq!(table.states(), 110_495);
}

#[test]
fn init_continues_from_a_table() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    let second = dir.path().join("second");
    assert!(train(&first, &["--steps", "100000"]).status.success());
    let o = train(
        &second,
        &["--steps", "50000", "--init", first.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let meta = std::fs::read_to_string(second.join("meta.toml")).unwrap();
    assert!(meta.contains("steps = 150000"), "{meta}");
}

#[test]
fn ctrl_c_saves_a_whole_table_and_exits() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut child = command("pushq-learner")
        .args(["train", "--quiet", "--steps", "10000000000", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Let it train a while, then interrupt it as a terminal's Ctrl-C would.
    std::thread::sleep(Duration::from_millis(700));
    signal(&child, libc::SIGINT);
    let status = wait_with_limit(&mut child, Duration::from_secs(20));
    assert!(status.success(), "{status}");
    let (_, meta) = table_file::load(&out, GridConfig::default()).expect("a whole, valid table");
    assert!(
        meta.steps > 0 && meta.steps < 10_000_000_000,
        "{}",
        meta.steps
    );
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

fn refused(init: &Path, expect: &str) {
    let out = init.parent().unwrap().join("never");
    let o = train(&out, &["--steps", "1000", "--init", init.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains(expect), "expected '{expect}' in: {err}");
    assert!(!out.exists(), "nothing written on refusal");
}

#[test]
fn bad_tables_and_arguments_are_refused_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good");
    assert!(train(&good, &["--steps", "10000"]).status.success());
    let npy = std::fs::read(good.join("q.npy")).unwrap();
    let meta = std::fs::read_to_string(good.join("meta.toml")).unwrap();

    let case = |name: &str, npy_bytes: &[u8], meta_text: &str| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("q.npy"), npy_bytes).unwrap();
        std::fs::write(d.join("meta.toml"), meta_text).unwrap();
        d
    };
    let truncated = case("truncated", &npy[..npy.len() / 2], &meta);
    refused(&truncated, "truncated/q.npy: truncated:");

    let mut flipped = npy.clone();
    let n = flipped.len();
    flipped[n - 3] ^= 1;
    refused(&case("flipped", &flipped, &meta), "flipped/q.npy: sha256");

    let mut f4 = npy.clone();
    let at = f4.windows(3).position(|w| w == b"<f8").unwrap();
    f4[at..at + 3].copy_from_slice(b"<f4");
    refused(
        &case("dtype", &f4, &meta),
        "dtype/q.npy: dtype '<f4', expected '<f8'",
    );

    let other_grid = case(
        "grid",
        &npy,
        &meta.replace("cells_y = 144", "cells_y = 100"),
    );
    refused(
        &other_grid,
        "grid/meta.toml: grid 193×100, expected 193×144",
    );

    let o = train(&dir.path().join("x"), &["--alpha", "2"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--alpha: expected a value in (0, 1], got 2"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn reproduce_quick_writes_report_plots_and_csvs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("repro");
    let mut cmd = command("pushq-learner");
    cmd.args(["reproduce", "--quick", "--quiet", "--out"])
        .arg(&out);
    let o = run(&mut cmd);
    assert!(o.status.success(), "{}", stderr(&o));
    for fig in [
        "fig8",
        "fig9",
        "fig10",
        "fig11",
        "methods",
        "methods_curves",
    ] {
        let png = std::fs::read(out.join(format!("{fig}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{fig}.png is a PNG");
        let csv = std::fs::read_to_string(out.join(format!("{fig}.csv"))).unwrap();
        let mut rows = csv.lines();
        let cols = rows.next().unwrap().split(',').count();
        assert!(
            rows.all(|r| r.split(',').count() == cols),
            "{fig}.csv rectangular"
        );
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for heading in [
        "## Checks",
        "## Fig. 8",
        "## Fig. 9",
        "## Fig. 10",
        "## Fig. 11",
        "## Beyond the paper: q, dyna and ps",
    ] {
        assert!(report.contains(heading), "report lacks {heading}");
    }
    // Dyna-Q and prioritised sweeping learn within the quick run's 300 k steps at N = 10,
    // where q (Fig. 11's run) is still near a random walk's reward.
    let methods = std::fs::read_to_string(out.join("methods_curves.csv")).unwrap();
    let last: Vec<f64> = methods
        .lines()
        .last()
        .unwrap()
        .split(',')
        .skip(1)
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        last[0] < 0.15 && last[1] > 0.3 && last[2] > 0.3,
        "q, dyna, ps at 300 k steps: {last:?}"
    );
    // Even the quick run learns: its Fig. 8 plateau is far above a random walk's.
    let fig8 = std::fs::read_to_string(out.join("fig8.csv")).unwrap();
    let last: f64 = fig8
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(last > 0.3, "Fig. 8 plateau {last}");
}

#[test]
fn policy_draws_a_tables_value_map_and_greedy_field_to_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("table");
    let o = train(&table, &["--steps", "200000"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let png = dir.path().join("policy.png");
    let o = run(command("pushq-learner")
        .args(["policy", "--radius", "5", "--table"])
        .arg(&table)
        .arg("--out")
        .arg(&png));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("value map 385x287 cells"),
        "{}",
        stdout(&o)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // Width and height from the IHDR chunk: the map (2 px a cell) beside the field.
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    assert_eq!(
        (be(16), be(20)),
        (385 * 2 + 11 * 24 + 3 * 40, 287 * 2 + 2 * 40)
    );

    let o = run(command("pushq-learner")
        .args(["policy", "--table"])
        .arg(dir.path().join("nothing"))
        .arg("--out")
        .arg(dir.path().join("x.png")));
    assert!(!o.status.success());
    assert_eq!(stderr(&o).trim().lines().count(), 1, "{}", stderr(&o));
    assert!(!dir.path().join("x.png").exists());
}

#[test]
fn train_method_records_the_method_and_its_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let dyna = dir.path().join("dyna");
    let o = train(
        &dyna,
        &[
            "--steps",
            "20000",
            "--method",
            "dyna",
            "--model-outcomes",
            "4",
            "--planning-steps",
            "20",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    // 10 direct backups (N = 10) and 20 planned a step.
    assert!(
        stdout(&o).contains("method dyna, 30.0 backups/step"),
        "{}",
        stdout(&o)
    );
    let meta = std::fs::read_to_string(dyna.join("meta.toml")).unwrap();
    for field in ["kind = \"dyna\"", "planning_steps = 20", "outcomes = 4"] {
        assert!(meta.contains(field), "meta.toml lacks {field}: {meta}");
    }

    let ps = dir.path().join("ps");
    let o = train(
        &ps,
        &[
            "--steps",
            "10000",
            "--method",
            "ps",
            "--planning-steps",
            "10",
            "--queue-capacity",
            "1000",
            "--priority-threshold",
            "0.01",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let meta = std::fs::read_to_string(ps.join("meta.toml")).unwrap();
    for field in ["kind = \"ps\"", "queue_capacity = 1000", "threshold = 0.01"] {
        assert!(meta.contains(field), "meta.toml lacks {field}: {meta}");
    }
    // A dyna table continues as any table does, here with parallel Q-learning.
    let more = dir.path().join("more");
    let o = train(
        &more,
        &["--steps", "10000", "--init", dyna.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let meta = std::fs::read_to_string(more.join("meta.toml")).unwrap();
    assert!(
        meta.contains("kind = \"q\"") && meta.contains("steps = 30000"),
        "{meta}"
    );
}

#[test]
fn method_q_is_the_default_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    assert!(
        train(&a, &["--steps", "50000", "--seed", "2"])
            .status
            .success()
    );
    let o = train(&b, &["--steps", "50000", "--seed", "2", "--method", "q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for file in ["curve.csv", "q.npy"] {
        assert!(
            std::fs::read(a.join(file)).unwrap() == std::fs::read(b.join(file)).unwrap(),
            "{file} differs"
        );
    }
}

#[test]
fn a_method_parameter_the_method_lacks_is_refused_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    for (args, expect) in [
        (
            &["--planning-steps", "5"][..],
            "--planning-steps: not a parameter of --method q",
        ),
        (
            &["--method", "dyna", "--queue-capacity", "5"][..],
            "--queue-capacity: not a parameter of --method dyna",
        ),
        (
            &["--method", "dyna", "--model-outcomes", "0"][..],
            "'--model-outcomes <H>': expected a whole number of outcomes from 1 to 255",
        ),
    ] {
        let out = dir.path().join("x");
        let o = train(&out, &[&["--steps", "1000"], args].concat());
        assert!(!o.status.success());
        let err = stderr(&o);
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains(expect), "expected '{expect}' in: {err}");
        assert!(!out.exists(), "nothing written on refusal");
    }
}
