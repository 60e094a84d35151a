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

/// Names in `dir` that an unfinished save uses: temporary files and folders, and table
/// files waiting under their checksum's name.
fn in_flight(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && (n.ends_with(".tmp") || n.starts_with(".q-")))
        .collect()
}

/// What `pushq-learner restore` offers: the checkpoints it lists as loading.
fn offered(out: &Path) -> Vec<String> {
    let o = run(command("pushq-learner")
        .args(["restore", "--from", "999999999999", "--out"])
        .arg(out));
    assert!(!o.status.success());
    let err = stderr(&o);
    let list = err
        .split("kept checkpoints that load: ")
        .nth(1)
        .and_then(|rest| rest.split(')').next())
        .unwrap_or_else(|| panic!("no list in {err}"));
    list.split(", ")
        .filter(|s| *s != "none")
        .map(str::to_string)
        .collect()
}

/// `pushq-learner train --init TABLE --steps 1000` exits 0: the table loads.
fn loads(table: &Path, scratch: &Path) -> Result<(), String> {
    let o = run(command("pushq-learner")
        .args(["train", "--quiet", "--steps", "1000", "--init"])
        .arg(table)
        .arg("--out")
        .arg(scratch));
    match o.status.success() {
        true => Ok(()),
        false => Err(stderr(&o)),
    }
}

/// Kills in CI: each lands inside a checkpoint write (`PUSHQ_CHECKPOINT_KILLS` for more;
/// 20 were run for issue 25).
const KILLS: usize = 8;

#[test]
fn no_sigkill_inside_a_checkpoint_write_leaves_a_table_that_does_not_load() {
    let kills = std::env::var("PUSHQ_CHECKPOINT_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(KILLS);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("learner");
    trained(&out);
    let scratch = dir.path().join("scratch");
    let domain = unique_domain("kill");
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
    let log = dir.path().join("learner.log");
    let (best, rotated) = (out.join("best"), out.join("checkpoints"));
    // Where to wait for a save in flight: a checkpoint folder being written, then best/
    // and the current table (each a pending file, then its meta.toml).
    let watched = [rotated.clone(), best.clone(), out.clone()];
    let mut landed = [0usize; 3];
    for kill in 0..kills {
        let mut learner = spawn_in_domain(
            "pushq-learner",
            &domain,
            &[
                "run",
                "--out",
                out_s,
                "--checkpoint-s",
                "0.2",
                "--window",
                "50",
                "--keep",
                "3",
            ],
            &log,
        );
        // best/ is written only when a score beats the best so far: after 5 s without
        // one, any save in flight will do.
        let target = kill % watched.len();
        // A little later each round: inside the data, at the renames, after.
        let delay = Duration::from_micros((kill / watched.len()) as u64 * 700);
        let start = std::time::Instant::now();
        let mut hit = None;
        while hit.is_none() && start.elapsed() < Duration::from_secs(20) {
            let any = start.elapsed() > Duration::from_secs(5);
            hit = (0..watched.len())
                .filter(|&i| i == target || any)
                .find(|&i| !in_flight(&watched[i]).is_empty());
            if learner.try_wait().unwrap().is_some() {
                panic!(
                    "learner exited: {}",
                    std::fs::read_to_string(&log).unwrap_or_default()
                );
            }
        }
        std::thread::sleep(delay);
        learner.kill().unwrap();
        learner.wait().unwrap();
        let Some(hit) = hit else {
            panic!(
                "kill {kill}: no save in flight within 20 s: {}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        };
        landed[hit] += 1;
        // Loaded as found, before anything tidies up.
        loads(&out, &scratch).unwrap_or_else(|e| panic!("kill {kill}: current table: {e}"));
        if best.exists() {
            loads(&best, &scratch).unwrap_or_else(|e| panic!("kill {kill}: best/: {e}"));
        }
        // restore offers every checkpoint that is left, and each of them loads.
        let offered = offered(&out);
        let mut folders: Vec<String> = std::fs::read_dir(&rotated)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        folders.push("best".into());
        for name in &offered {
            assert!(folders.contains(name), "kill {kill}: {name} offered");
            let table = match name.as_str() {
                "best" => best.clone(),
                steps => rotated.join(steps),
            };
            loads(&table, &scratch).unwrap_or_else(|e| panic!("kill {kill}: {name}: {e}"));
        }
        folders.retain(|f| f != "best" || best.exists());
        folders.sort();
        let mut offered = offered;
        offered.sort();
        assert_eq!(
            folders, offered,
            "kill {kill}: what restore offers is all that is left"
        );
        for d in &watched {
            assert_eq!(
                in_flight(d),
                Vec::<String>::new(),
                "kill {kill}: left in {}",
                d.display()
            );
        }
    }
    eprintln!(
        "{kills} kills, waiting for saves in checkpoints/, best/, the current table: {landed:?}"
    );
    let left = p.stop();
    assert!(left.is_empty(), "{left:?}");
}

/// A small tmpfs mounted at a fresh folder (the tests run as root), unmounted when
/// dropped, a failed assertion included.
struct SmallDisk {
    at: std::path::PathBuf,
}

impl SmallDisk {
    fn mount(at: &Path, size: &str) -> SmallDisk {
        std::fs::create_dir_all(at).unwrap();
        let o = run(std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at));
        assert!(o.status.success(), "mount: {}", stderr(&o));
        SmallDisk { at: at.into() }
    }

    fn remount(&self, mode: &str) {
        let o = run(std::process::Command::new("mount")
            .args(["-o", &format!("remount,{mode}")])
            .arg(&self.at));
        assert!(o.status.success(), "remount {mode}: {}", stderr(&o));
    }

    /// Fills what is left of the disk with `file`.
    fn fill(&self, file: &Path) {
        use std::io::Write;
        let mut f = std::fs::File::create(file).unwrap();
        let block = vec![0u8; 64 * 1024];
        while f.write_all(&block).is_ok() {}
        // What is left is smaller than a block: take it byte by byte.
        while f.write_all(&block[..1]).is_ok() {}
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.at)
            .status();
    }
}

fn sha256(path: &Path) -> String {
    use sha2::Digest;
    let bytes = std::fs::read(path).unwrap();
    sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Lines of `log` that say a checkpoint was not saved.
fn unsaved(log: &Path) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("not saved, the last good table stays"))
        .map(str::to_string)
        .collect()
}

#[test]
fn a_full_or_read_only_disk_is_a_warning_per_checkpoint_and_the_last_table_stays() {
    let dir = tempfile::tempdir().unwrap();
    // A small grid (4,661 states, 0.3 MB a table) so that a 2 MB disk holds a table.
    let config = dir.path().join("small.toml");
    std::fs::write(&config, "[grid]\ncells_x = 40\ncells_y = 30\n").unwrap();
    let disk = SmallDisk::mount(&dir.path().join("disk"), "2m");
    let out = disk.at.join("learner");
    let o = run(command("pushq-learner")
        .args(["train", "--quiet", "--steps", "50000", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out));
    assert!(o.status.success(), "{}", stderr(&o));
    let filler = disk.at.join("filler");
    disk.fill(&filler);

    // train finds the full disk before training, in one line naming --out.
    let o = run(command("pushq-learner")
        .args(["train", "--quiet", "--steps", "100000000", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(disk.at.join("other")));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("--out: ")
            && err.contains("other: cannot write a table there (0.3 MB): No space left on device"),
        "{err}"
    );

    let domain = unique_domain("full");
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
    let log = dir.path().join("learner.log");
    let table = out.join("q.npy");
    let before = sha256(&table);
    let args = [
        "run",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--checkpoint-s",
        "0.2",
        "--window",
        "50",
        // Room for the checkpoints on 2 MB: 2 kept, best/, one being written.
        "--keep",
        "2",
    ];
    let mut learner = spawn_in_domain("pushq-learner", &domain, &args, &log);
    let learner_log = || std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        eventually(Duration::from_secs(30), || unsaved(&log).len() >= 3),
        "{}",
        learner_log()
    );
    assert!(learner.try_wait().unwrap().is_none(), "{}", learner_log());
    let warning = &unsaved(&log)[0];
    eprintln!("full disk: {warning}");
    assert!(
        warning.contains(&format!("{}: checkpoint at ", out.display()))
            && warning.contains("No space left on device"),
        "{warning}"
    );
    assert_eq!(sha256(&table), before, "the last good table is untouched");
    let no_leftovers = |why: &str| {
        for d in [out.clone(), out.join("checkpoints"), out.join("best")] {
            assert_eq!(
                in_flight(&d),
                Vec::<String>::new(),
                "{why}: in {}",
                d.display()
            );
        }
        for e in std::fs::read_dir(out.join("checkpoints"))
            .into_iter()
            .flatten()
            .flatten()
        {
            assert!(
                e.path().join("q.npy").exists(),
                "{why}: {} without a table",
                e.path().display()
            );
        }
    };
    no_leftovers("full");

    // Room again: the next checkpoint is saved.
    std::fs::remove_file(&filler).unwrap();
    assert!(
        eventually(Duration::from_secs(10), || sha256(&table) != before),
        "{}",
        learner_log()
    );
    let warned = unsaved(&log).len();
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(unsaved(&log).len(), warned, "no warning once saved");

    // Only the final save may fail the exit code: it succeeds, exit 0.
    pushq_e2e::signal(&learner, libc::SIGINT);
    let status = pushq_e2e::wait_with_limit(&mut learner, Duration::from_secs(10));
    assert!(status.success(), "{status:?}: {}", learner_log());
    no_leftovers("after the run");

    // Read-only (remounted while no file is open for writing): the same, and the final
    // save at exit is what fails the exit code.
    disk.remount("ro");
    let saved = sha256(&table);
    let log = dir.path().join("learner-ro.log");
    let mut learner = spawn_in_domain("pushq-learner", &domain, &args, &log);
    let learner_log = || std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        eventually(Duration::from_secs(30), || unsaved(&log).len() >= 2),
        "{}",
        learner_log()
    );
    assert!(learner.try_wait().unwrap().is_none(), "{}", learner_log());
    assert!(
        unsaved(&log)[0].contains("Read-only file system"),
        "{}",
        learner_log()
    );
    assert_eq!(sha256(&table), saved);
    let o = run(command("pushq-learner")
        .args(["train", "--quiet", "--steps", "1000", "--out"])
        .arg(disk.at.join("other")));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.lines().count() == 1
            && err.contains("--out: ")
            && err.contains("Read-only file system"),
        "{err}"
    );
    pushq_e2e::signal(&learner, libc::SIGINT);
    let status = pushq_e2e::wait_with_limit(&mut learner, Duration::from_secs(10));
    assert_eq!(status.code(), Some(1), "{}", learner_log());
    assert!(
        learner_log().contains("final checkpoint: "),
        "{}",
        learner_log()
    );
    disk.remount("rw");
    no_leftovers("read-only");
    let left = p.stop();
    assert!(left.is_empty(), "{left:?}");
}
