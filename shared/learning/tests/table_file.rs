//! Table files: a save/load round trip, and every way a table is refused.

use pushq_learning::table_file::{self, META_FILE, TABLE_FILE, TableError, TableMeta};
use pushq_learning::{AgentParams, GridConfig, MethodConfig, QTable, RewardRule, StateIndex};
use pushq_world::{Action, WorldConfig};
use std::path::Path;

fn meta() -> TableMeta {
    TableMeta {
        pushq_version: "test".into(),
        steps: 42,
        objects: 10,
        seed: 7,
        dtype: String::new(),
        shape: [0, 0],
        table_sha256: String::new(),
        grid: GridConfig::default(),
        agent: AgentParams::default(),
        method: MethodConfig::default(),
        reward: RewardRule::default(),
        world: WorldConfig::default(),
        score: None,
    }
}

fn saved_table(dir: &Path) -> QTable {
    let mut table = QTable::zeros(GridConfig::default().states());
    table.set(StateIndex(12_345), Action::SouthEast, 0.625);
    table.set(StateIndex(110_494), Action::East, 1e-300);
    table_file::save(dir, &table, &meta()).unwrap();
    table
}

#[test]
fn save_then_load_gives_the_same_table_and_meta() {
    let dir = tempfile::tempdir().unwrap();
    let table = saved_table(dir.path());
    let (loaded, m) = table_file::load(dir.path(), GridConfig::default()).unwrap();
    assert_eq!(loaded, table);
    assert_eq!(m.steps, 42);
    assert_eq!(m.shape, [110_495, 8]);
    assert_eq!(m.dtype, "<f8");
    // Loading by the file's path works as well as by its folder.
    let (again, _) = table_file::load(&dir.path().join(TABLE_FILE), GridConfig::default()).unwrap();
    assert_eq!(again, table);
    // The header is the one numpy writes: data starts on a 64-byte boundary.
    let bytes = std::fs::read(dir.path().join(TABLE_FILE)).unwrap();
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + header_len) % 64, 0);
    assert_eq!(bytes.len(), 10 + header_len + 110_495 * 8 * 8);
    assert!(
        std::str::from_utf8(&bytes[10..10 + header_len])
            .unwrap()
            .contains("'shape': (110495, 8)")
    );
    // No temporary file is left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

fn load_err(dir: &Path) -> String {
    let e: TableError = table_file::load(dir, GridConfig::default()).unwrap_err();
    let text = e.to_string();
    assert!(!text.contains('\n'), "one line: {text}");
    text
}

#[test]
fn a_table_for_another_grid_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved_table(dir.path());
    let other = GridConfig {
        cells_x: 100,
        cells_y: 80,
    };
    let e = table_file::load(dir.path(), other).unwrap_err().to_string();
    assert!(
        e.contains("q.npy: shape (110495, 8), expected (31641, 8) for a 100×80 grid"),
        "{e}"
    );

    // Same shape, but meta.toml says another grid (e.g. 144×193 swapped).
    let meta_path = dir.path().join(META_FILE);
    let text = std::fs::read_to_string(&meta_path).unwrap();
    std::fs::write(&meta_path, text.replace("cells_x = 193", "cells_x = 194")).unwrap();
    let e = load_err(dir.path());
    assert!(
        e.contains("meta.toml: grid 194×144, expected 193×144"),
        "{e}"
    );
}

#[test]
fn wrong_dtype_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved_table(dir.path());
    let path = dir.path().join(TABLE_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    let at = bytes.windows(3).position(|w| w == b"<f8").unwrap();
    bytes[at..at + 3].copy_from_slice(b"<f4");
    std::fs::write(&path, bytes).unwrap();
    let e = load_err(dir.path());
    assert!(e.contains("q.npy: dtype '<f4', expected '<f8'"), "{e}");
}

#[test]
fn a_truncated_table_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved_table(dir.path());
    let path = dir.path().join(TABLE_FILE);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 1000]).unwrap();
    let e = load_err(dir.path());
    assert!(
        e.contains("q.npy: truncated: 7070680 bytes of data, expected 7071680"),
        "{e}"
    );
    std::fs::write(&path, &bytes[..5]).unwrap();
    assert!(load_err(dir.path()).contains("not a .npy file"));
}

#[test]
fn a_changed_table_fails_its_checksum() {
    let dir = tempfile::tempdir().unwrap();
    saved_table(dir.path());
    let path = dir.path().join(TABLE_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&path, bytes).unwrap();
    let e = load_err(dir.path());
    assert!(
        e.contains("q.npy: sha256") && e.contains("does not match table_sha256"),
        "{e}"
    );
}

#[test]
fn a_table_without_its_meta_or_a_missing_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved_table(dir.path());
    std::fs::remove_file(dir.path().join(META_FILE)).unwrap();
    assert!(load_err(dir.path()).contains("meta.toml: missing"));
    let e = load_err(&dir.path().join("nothing-here"));
    assert!(
        e.contains("nothing-here") && e.contains("No such file"),
        "{e}"
    );
}

fn table_with(v: f64) -> QTable {
    let mut table = QTable::zeros(GridConfig::default().states());
    table.set(StateIndex(7), Action::East, v);
    table
}

fn value_in(dir: &Path) -> f64 {
    let (t, _) = table_file::load(dir, GridConfig::default()).unwrap();
    t.get(StateIndex(7), Action::East)
}

#[test]
fn checkpoints_rotate_and_only_a_better_score_replaces_the_best() {
    use table_file::{BEST_DIR, CHECKPOINTS_DIR, Checkpoints};
    let dir = tempfile::tempdir().unwrap();
    let mut cp = Checkpoints::open(dir.path(), 3);
    // Scores rise, then collapse to 0 (an online table gone bad).
    for (steps, score) in [(10, 0.4), (20, 0.6), (30, 0.5), (40, 0.0), (50, 0.0)] {
        let m = TableMeta {
            steps,
            score: Some(score),
            ..meta()
        };
        cp.save(&table_with(steps as f64), &m).unwrap();
    }
    assert_eq!(cp.list(), vec![30, 40, 50], "the last 3 kept");
    assert!(!dir.path().join(CHECKPOINTS_DIR).join("10").exists());
    assert_eq!(
        value_in(dir.path()),
        50.0,
        "the current table is the newest"
    );
    assert_eq!(
        value_in(&dir.path().join(BEST_DIR)),
        20.0,
        "best: score 0.6"
    );
    assert_eq!(cp.best(), Some(0.6));
    // A new run reads the best score back and keeps comparing against it.
    let mut again = Checkpoints::open(dir.path(), 3);
    assert_eq!(again.best(), Some(0.6));
    let m = TableMeta {
        steps: 60,
        score: Some(0.55),
        ..meta()
    };
    assert!(!again.save(&table_with(60.0), &m).unwrap().new_best);
    assert_eq!(value_in(&dir.path().join(BEST_DIR)), 20.0);
    // Restoring the best makes it current and keeps the collapsed one as a checkpoint.
    let restored = again
        .restore(&dir.path().join(BEST_DIR), GridConfig::default())
        .unwrap();
    assert_eq!(restored.steps, 20);
    assert_eq!(value_in(dir.path()), 20.0);
    assert_eq!(value_in(&dir.path().join(CHECKPOINTS_DIR).join("60")), 60.0);
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut n: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    n.sort();
    n
}

#[test]
fn a_save_committed_before_its_last_rename_loads_as_the_new_table() {
    // The folder as a kill between the two renames of a save leaves it: meta.toml of
    // the new table, q.npy of the old one, the new table under its checksum's name.
    let dir = tempfile::tempdir().unwrap();
    let (old, new) = (dir.path().join("old"), dir.path().join("new"));
    table_file::save(&old, &table_with(1.0), &meta()).unwrap();
    let new_meta = table_file::save(&new, &table_with(2.0), &meta()).unwrap();
    let torn = dir.path().join("torn");
    std::fs::create_dir(&torn).unwrap();
    std::fs::copy(old.join(TABLE_FILE), torn.join(TABLE_FILE)).unwrap();
    std::fs::copy(new.join(META_FILE), torn.join(META_FILE)).unwrap();
    let pending = format!(".q-{}.npy", new_meta.table_sha256);
    std::fs::copy(new.join(TABLE_FILE), torn.join(&pending)).unwrap();
    assert_eq!(value_in(&torn), 2.0);
    assert!(table_file::loads(&torn));
    // The next start finishes the save: the file gets its name.
    let done = table_file::tidy_folder(&torn);
    assert_eq!(done.len(), 1, "{done:?}");
    assert_eq!(names(&torn), [META_FILE, TABLE_FILE]);
    assert_eq!(value_in(&torn), 2.0);
    // The first save into a folder, interrupted the same way: no q.npy at all yet.
    let first = dir.path().join("first");
    std::fs::create_dir(&first).unwrap();
    std::fs::copy(new.join(META_FILE), first.join(META_FILE)).unwrap();
    std::fs::copy(new.join(TABLE_FILE), first.join(&pending)).unwrap();
    assert!(table_file::holds_table(&first));
    assert_eq!(value_in(&first), 2.0);
}

#[test]
fn leftovers_of_an_interrupted_save_are_ignored_then_removed() {
    let dir = tempfile::tempdir().unwrap();
    table_file::save(dir.path(), &table_with(1.0), &meta()).unwrap();
    // Killed before the commit: a pending table no meta.toml names, a half meta.toml,
    // and what the writes of earlier versions left.
    let junk = [
        ".q-0123456789abcdef.npy",
        ".meta.toml.4242.tmp",
        ".q.npy.4242.tmp",
    ];
    for name in junk {
        std::fs::write(dir.path().join(name), b"half").unwrap();
    }
    assert_eq!(value_in(dir.path()), 1.0);
    let done = table_file::tidy_folder(dir.path());
    assert_eq!(done.len(), 3, "{done:?}");
    assert_eq!(names(dir.path()), [META_FILE, TABLE_FILE]);
    // A save removes them too.
    std::fs::write(dir.path().join(junk[0]), b"half").unwrap();
    table_file::save(dir.path(), &table_with(3.0), &meta()).unwrap();
    assert_eq!(names(dir.path()), [META_FILE, TABLE_FILE]);
    assert_eq!(value_in(dir.path()), 3.0);
}

#[test]
fn tidy_removes_half_checkpoints_and_loadable_lists_only_those_that_load() {
    use table_file::{CHECKPOINTS_DIR, Checkpoints};
    let dir = tempfile::tempdir().unwrap();
    let mut cp = Checkpoints::open(dir.path(), 5);
    for steps in [10, 20, 30] {
        let m = TableMeta { steps, ..meta() };
        cp.save(&table_with(steps as f64), &m).unwrap();
    }
    let rotated = dir.path().join(CHECKPOINTS_DIR);
    // A half-written folder, a removal cut short, an empty folder, a torn checkpoint.
    std::fs::create_dir(rotated.join(".40.999.tmp")).unwrap();
    std::fs::create_dir(rotated.join(".5.old.tmp")).unwrap();
    std::fs::create_dir(rotated.join("50")).unwrap();
    let torn = rotated.join("20").join(TABLE_FILE);
    let mut bytes = std::fs::read(&torn).unwrap();
    bytes.truncate(bytes.len() - 8);
    // A new file, not the shared inode: the other tables stay whole.
    std::fs::remove_file(&torn).unwrap();
    std::fs::write(&torn, bytes).unwrap();
    assert_eq!(cp.list(), vec![10, 20, 30, 50]);
    assert_eq!(cp.loadable(), vec![10, 30]);
    let done = cp.tidy();
    assert_eq!(done.len(), 3, "{done:?}");
    assert_eq!(names(&rotated), ["10", "20", "30"]);
    assert_eq!(cp.loadable(), vec![10, 30]);
    assert_eq!(value_in(dir.path()), 30.0);
}

#[test]
fn the_current_table_best_and_a_checkpoint_share_one_file() {
    use std::os::unix::fs::MetadataExt;
    use table_file::{BEST_DIR, CHECKPOINTS_DIR, Checkpoints};
    let dir = tempfile::tempdir().unwrap();
    let mut cp = Checkpoints::open(dir.path(), 2);
    let m = TableMeta {
        steps: 10,
        score: Some(0.5),
        ..meta()
    };
    assert!(cp.save(&table_with(1.0), &m).unwrap().new_best);
    let inode = |p: &Path| std::fs::metadata(p.join(TABLE_FILE)).unwrap().ino();
    let checkpoint = dir.path().join(CHECKPOINTS_DIR).join("10");
    assert_eq!(inode(dir.path()), inode(&checkpoint));
    assert_eq!(inode(&dir.path().join(BEST_DIR)), inode(&checkpoint));
    // Rotating the checkpoint out leaves the other two whole.
    for steps in [20, 30] {
        let m = TableMeta { steps, ..meta() };
        cp.save(&table_with(steps as f64), &m).unwrap();
    }
    assert!(!checkpoint.exists());
    assert_eq!(value_in(&dir.path().join(BEST_DIR)), 1.0);
    assert_eq!(value_in(dir.path()), 30.0);
}

#[test]
fn a_table_with_values_that_are_not_finite_is_neither_loaded_nor_saved() {
    let dir = tempfile::tempdir().unwrap();
    // All NaN, with a matching checksum: only the values are wrong.
    let states = GridConfig::default().states();
    let bytes = pushq_learning::npy::encode(states, 8, &vec![f64::NAN; states * 8]);
    let m = TableMeta {
        dtype: "<f8".into(),
        shape: [states, 8],
        table_sha256: table_file::sha256_hex(&bytes),
        ..meta()
    };
    std::fs::write(dir.path().join(TABLE_FILE), &bytes).unwrap();
    std::fs::write(dir.path().join(META_FILE), toml::to_string(&m).unwrap()).unwrap();
    let e = load_err(dir.path());
    assert!(
        e.contains(
            "q.npy: 883960 of 883960 values are not finite (the first, row 0 action 0, is NaN)"
        ),
        "{e}"
    );
    let out = dir.path().join("out");
    let e = table_file::save(&out, &table_with(f64::INFINITY), &meta())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(
            "out/q.npy: 1 of 883960 values are not finite (the first, row 7 action 0, is inf)"
        ),
        "{e}"
    );
    assert!(!out.exists(), "nothing written");
}

#[test]
fn an_unwritable_folder_is_found_before_training() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("file"), b"").unwrap();
    let e = table_file::check_writable(&dir.path().join("file/out"), 1000)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("file/out: cannot write a table there (0.0 MB): "),
        "{e}"
    );
    table_file::check_writable(&dir.path().join("ok"), 1000).unwrap();
    assert!(
        names(&dir.path().join("ok")).is_empty(),
        "the probe is removed"
    );
}
