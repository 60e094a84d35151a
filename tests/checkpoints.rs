//! The online learner's folder as a user relies on it: a table this run did not load is
//! never overwritten, checkpoints rotate beside the current table, the best one is kept
//! and `pushq-learner restore` brings it back; the learning curve continues the table's.

use pushq_e2e::{
    DomainProcesses, command, eventually, run, spawn_in_domain, stderr, unique_domain,
};
use std::path::Path;
use std::time::Duration;

fn trained(out: &Path) {
    let o = run(command("pushq-learner")
        .args(["train", "--quiet", "--steps", "200000", "--out"])
        .arg(out));
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn fresh_and_another_table_are_refused_over_a_trained_table() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("learner");
    trained(&out);
    let other = dir.path().join("other");
    trained(&other);
    let before = std::fs::read(out.join("q.npy")).unwrap();
    for extra in [vec!["--fresh"], vec!["--table", other.to_str().unwrap()]] {
        let o = run(command("pushq-learner")
            .args(["run", "--domain", "no-such-pipeline", "--out"])
            .arg(&out)
            .args(&extra));
        assert!(!o.status.success(), "{extra:?} ran");
        let err = stderr(&o);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains(&format!("{}: holds a table", out.join("q.npy").display()))
                && err.contains("--force"),
            "{err}"
        );
        assert_eq!(
            std::fs::read(out.join("q.npy")).unwrap(),
            before,
            "{extra:?}"
        );
    }
}

#[test]
fn an_online_run_keeps_checkpoints_and_its_best_which_restore_brings_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("learner");
    trained(&out);
    let domain = unique_domain("ckpt");
    let mut p = DomainProcesses::new(&domain);
    p.push(spawn_in_domain(
        "pushq-sim",
        &domain,
        &["--pace", "lockstep"],
        &dir.path().join("sim.log"),
    ));
    p.push(spawn_in_domain(
        "pushq-tracker",
        &domain,
        &[],
        &dir.path().join("tracker.log"),
    ));
    let out_s = out.to_str().unwrap();
    p.push(spawn_in_domain(
        "pushq-learner",
        &domain,
        &[
            "run",
            "--out",
            out_s,
            "--checkpoint-s",
            "0.3",
            "--window",
            "100",
            "--keep",
            "3",
        ],
        &dir.path().join("learner.log"),
    ));
    let kept = |d: &Path| std::fs::read_dir(d).map(|r| r.count()).unwrap_or(0);
    assert!(
        eventually(Duration::from_secs(60), || kept(&out.join("checkpoints"))
            >= 3
            && out.join("best/q.npy").exists()),
        "learner log:\n{}",
        std::fs::read_to_string(dir.path().join("learner.log")).unwrap_or_default()
    );
    std::thread::sleep(Duration::from_secs(1));
    let left = p.stop();
    assert!(left.is_empty(), "{left:?}");
    assert_eq!(kept(&out.join("checkpoints")), 3, "the last 3 only");
    // curve.csv: train's windows, then the online run's, steps counted on from the table's.
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    let steps: Vec<u64> = curve
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(curve.starts_with("step,avg_reward\n"), "{curve}");
    assert_eq!(curve.matches("step,").count(), 1, "one header: {curve}");
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{curve}");
    assert!(
        steps.iter().filter(|&&s| s > 200_000).count() >= 3,
        "online windows appended after the trained 200,000 steps: {curve}"
    );
    let best_meta = std::fs::read_to_string(out.join("best/meta.toml")).unwrap();
    assert!(best_meta.contains("score = "), "{best_meta}");

    let current = std::fs::read(out.join("q.npy")).unwrap();
    let best = std::fs::read(out.join("best/q.npy")).unwrap();
    let o = run(command("pushq-learner").args(["restore", "--out", out_s]));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(out.join("q.npy")).unwrap(),
        best,
        "best is current"
    );
    // The table it replaced is kept as a checkpoint: a restore can be undone.
    let replaced = std::fs::read_dir(out.join("checkpoints"))
        .unwrap()
        .flatten()
        .any(|e| std::fs::read(e.path().join("q.npy")).ok().as_deref() == Some(&current[..]));
    assert!(replaced, "the replaced table is among the checkpoints");
    // A missing checkpoint: one line, nothing changed.
    let o = run(command("pushq-learner").args(["restore", "--out", out_s, "--from", "12345"]));
    assert!(!o.status.success());
    assert_eq!(stderr(&o).lines().count(), 1, "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("q.npy")).unwrap(), best);
}
