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
