//! A trained table on disk: `q.npy` (the values, readable by `numpy.load`) beside
//! `meta.toml` (what produced it and the file's SHA-256). A folder changes from one
//! complete table to the next in one atomic step, the rename of its `meta.toml` (see
//! `Encoded::commit`), so no kill leaves a torn table. The online learner's folder also
//! keeps its last checkpoints and its best one ([`Checkpoints`]).

use crate::agent::QTable;
use crate::npy::{self, NpyError};
use crate::{AgentParams, GridConfig, MethodConfig, RewardRule};
use pushq_world::{Action, WorldConfig};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

pub const TABLE_FILE: &str = "q.npy";
pub const META_FILE: &str = "meta.toml";
/// `DIR/checkpoints/<steps>/`: the last checkpoints of an online learner, newest kept.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// `DIR/best/`: the checkpoint with the highest score so far; only a better one replaces it.
pub const BEST_DIR: &str = "best";

/// Everything needed to reuse or reproduce a table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableMeta {
    pub pushq_version: String,
    /// Steps trained into this table, counting those of any table it continued from.
    pub steps: u64,
    pub objects: usize,
    pub seed: u64,
    pub dtype: String,
    pub shape: [usize; 2],
    /// SHA-256 of the whole `q.npy` file, as `sha256sum q.npy` prints it.
    pub table_sha256: String,
    pub grid: GridConfig,
    pub agent: AgentParams,
    /// The method that trained the table; tables from before methods existed were `q`.
    #[serde(default)]
    pub method: MethodConfig,
    pub reward: RewardRule,
    pub world: WorldConfig,
    /// Online checkpoints: the windowed average reward the table earned just before it
    /// was saved (what `best/` is chosen by). Absent for headless tables.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
}

impl TableMeta {
    /// The meta of a table trained `steps` steps under `config`; [`save`] fills in the
    /// dtype, shape and checksum.
    pub fn for_config(config: &crate::Config, steps: u64, seed: u64) -> TableMeta {
        TableMeta {
            pushq_version: env!("CARGO_PKG_VERSION").into(),
            steps,
            objects: config.world.objects,
            seed,
            dtype: npy::DTYPE.into(),
            shape: [config.grid.states(), Action::COUNT],
            table_sha256: String::new(),
            grid: config.grid,
            agent: config.agent,
            method: config.method,
            reward: config.reward,
            world: config.world.clone(),
            score: None,
        }
    }
}

/// A table that cannot be saved or loaded; each variant prints as one line naming the file.
#[derive(Debug, Error)]
pub enum TableError {
    /// The cause is part of the message, not a `source()`: printed once in `{:#}` chains.
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: missing; a table is loaded with the meta.toml written beside it", path.display())]
    MissingMeta { path: PathBuf },
    #[error("{}: {message}", path.display())]
    Meta { path: PathBuf, message: String },
    #[error("{}: {error}", path.display())]
    Npy { path: PathBuf, error: NpyError },
    #[error("{}: shape ({}, {}), expected ({}, {}) for a {}×{} grid", path.display(), got.0, got.1, expected.0, expected.1, grid.cells_x, grid.cells_y)]
    Shape {
        path: PathBuf,
        got: (usize, usize),
        expected: (usize, usize),
        grid: GridConfig,
    },
    #[error("{}: grid {}×{}, expected {}×{}", path.display(), got.cells_x, got.cells_y, expected.cells_x, expected.cells_y)]
    Grid {
        path: PathBuf,
        got: GridConfig,
        expected: GridConfig,
    },
    #[error("{}: sha256 {got} does not match table_sha256 {expected} in meta.toml (file changed or torn)", path.display())]
    Checksum {
        path: PathBuf,
        got: String,
        expected: String,
    },
    #[error("{}: {count} of {total} values are not finite (the first, row {row} action {action}, is {value}); a table holds finite values", path.display())]
    NotFinite {
        path: PathBuf,
        count: usize,
        total: usize,
        row: usize,
        action: usize,
        value: f64,
    },
    #[error("{}: cannot write a table there ({:.1} MB): {error}", dir.display(), *bytes as f64 / 1e6)]
    NotWritable {
        dir: PathBuf,
        bytes: usize,
        error: std::io::Error,
    },
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TableError> {
    let io = |error| TableError::Io {
        path: path.into(),
        error,
    };
    let dir = parent_of(path);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}{TMP_SUFFIX}", std::process::id()));
    let result = (|| {
        write_synced(&tmp, bytes)?;
        std::fs::rename(&tmp, path)?;
        // The rename is durable once the folder itself is synced.
        sync_dir(dir)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

/// Every temporary name pushq writes ends so: whatever is left of an interrupted write.
const TMP_SUFFIX: &str = ".tmp";

fn parent_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Where a table file waits in `dir` until the `meta.toml` naming its checksum is in
/// place. Named by the checksum: only the one that `meta.toml` names is ever the table,
/// any other is what an interrupted write left.
fn pending_path(dir: &Path, sha256: &str) -> PathBuf {
    dir.join(format!(".q-{sha256}.npy"))
}

/// Saves `table` as `dir/q.npy` and `meta` (its checksum and shape filled in) as
/// `dir/meta.toml`, in one atomic step (see `Encoded::commit`): a kill at any moment leaves
/// either the old table or the new one, both loadable.
pub fn save(dir: &Path, table: &QTable, meta: &TableMeta) -> Result<TableMeta, TableError> {
    let encoded = Encoded::new(table, meta, dir)?;
    std::fs::create_dir_all(dir).map_err(|error| TableError::Io {
        path: dir.into(),
        error,
    })?;
    encoded.commit(dir, None)?;
    Ok(encoded.meta)
}

/// A table's two files in memory, written as often as needed.
struct Encoded {
    bytes: Vec<u8>,
    meta: TableMeta,
    meta_text: String,
}

impl Encoded {
    fn new(table: &QTable, meta: &TableMeta, dir: &Path) -> Result<Encoded, TableError> {
        // Never write a table that would not load.
        check_finite(table.values(), &dir.join(TABLE_FILE))?;
        let bytes = npy::encode(table.states(), Action::COUNT, table.values());
        let mut meta = meta.clone();
        meta.dtype = npy::DTYPE.into();
        meta.shape = [table.states(), Action::COUNT];
        meta.table_sha256 = sha256_hex(&bytes);
        let meta_text = toml::to_string(&meta).map_err(|e| TableError::Meta {
            path: dir.join(META_FILE),
            message: e.to_string(),
        })?;
        Ok(Encoded {
            bytes,
            meta,
            meta_text,
        })
    }

    /// Writes the table file to `path` and syncs it; a hard link of `copy_of` (a synced
    /// file of the same bytes) where the file system allows, so that the current table,
    /// `best/` and a checkpoint share one copy on disk.
    fn stage(&self, path: &Path, copy_of: Option<&Path>) -> std::io::Result<()> {
        let _ = std::fs::remove_file(path);
        if let Some(source) = copy_of
            && std::fs::hard_link(source, path).is_ok()
        {
            return Ok(());
        }
        write_synced(path, &self.bytes)
    }

    /// Replaces the table in the existing folder `dir` in one atomic step: the new table
    /// file is written and synced under its checksum's name ([`pending_path`]), then
    /// `meta.toml` is replaced by a rename. That rename is the commit: before it the old
    /// `meta.toml` names the old `q.npy`, after it the new one names the pending file,
    /// which [`load`] reads until the last rename gives it the name `q.npy`.
    fn commit(&self, dir: &Path, copy_of: Option<&Path>) -> Result<(), TableError> {
        let pending = pending_path(dir, &self.meta.table_sha256);
        let staged = self
            .stage(&pending, copy_of)
            .map_err(|error| TableError::Io {
                path: pending.clone(),
                error,
            });
        if let Err(e) =
            staged.and_then(|()| write_atomic(&dir.join(META_FILE), self.meta_text.as_bytes()))
        {
            let _ = std::fs::remove_file(&pending);
            return Err(e);
        }
        let table_path = dir.join(TABLE_FILE);
        std::fs::rename(&pending, &table_path)
            .and_then(|()| sync_dir(dir))
            .map_err(|error| TableError::Io {
                path: table_path,
                error,
            })?;
        tidy_folder(dir);
        Ok(())
    }

    /// Writes the table to folder `dir`: a folder that does not exist yet appears whole
    /// (written under a temporary name, synced, renamed), one that exists is replaced by
    /// [`Encoded::commit`].
    fn place(&self, dir: &Path, copy_of: Option<&Path>) -> Result<(), TableError> {
        if dir.exists() {
            return self.commit(dir, copy_of);
        }
        let parent = parent_of(dir);
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = parent.join(format!(".{name}.{}{TMP_SUFFIX}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let result = (|| {
            std::fs::create_dir_all(parent).map_err(|e| (parent.to_path_buf(), e))?;
            std::fs::create_dir(&tmp).map_err(|e| (tmp.clone(), e))?;
            let table = tmp.join(TABLE_FILE);
            self.stage(&table, copy_of).map_err(|e| (table, e))?;
            let meta = tmp.join(META_FILE);
            write_synced(&meta, self.meta_text.as_bytes()).map_err(|e| (meta, e))?;
            sync_dir(&tmp).map_err(|e| (tmp.clone(), e))?;
            std::fs::rename(&tmp, dir).map_err(|e| (dir.to_path_buf(), e))?;
            sync_dir(parent).map_err(|e| (parent.to_path_buf(), e))
        })();
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        result.map_err(|(path, error)| TableError::Io { path, error })
    }
}

/// Refuses values that are NaN or infinite: no backup makes them, and one such value
/// spreads through every backup that reads it.
fn check_finite(values: &[f64], path: &Path) -> Result<(), TableError> {
    let Some(first) = values.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    Err(TableError::NotFinite {
        path: path.into(),
        count: values.iter().filter(|v| !v.is_finite()).count(),
        total: values.len(),
        row: first / Action::COUNT,
        action: first % Action::COUNT,
        value: values[first],
    })
}

/// Finishes or removes what an interrupted write left in the table folder `dir`: the
/// pending table file that `meta.toml` names gets its name `q.npy` (the write was
/// committed), other pending files and temporary files are removed. Best effort: returns
/// what it did, one line each.
pub fn tidy_folder(dir: &Path) -> Vec<String> {
    let mut done = Vec::new();
    let committed = read_meta(&dir.join(META_FILE))
        .ok()
        .map(|m| pending_path(dir, &m.table_sha256));
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_pending = name.starts_with(".q-") && name.ends_with(".npy");
        if !(is_pending || (name.starts_with('.') && name.ends_with(TMP_SUFFIX))) {
            continue;
        }
        if committed.as_ref() == Some(&path) {
            if std::fs::rename(&path, dir.join(TABLE_FILE)).is_ok() {
                let _ = sync_dir(dir);
                done.push(format!(
                    "{}: finished an interrupted save (the table meta.toml names)",
                    dir.join(TABLE_FILE).display()
                ));
            }
        } else if remove_any(&path).is_ok() {
            done.push(format!(
                "{}: removed (left by an interrupted save)",
                path.display()
            ));
        }
    }
    done
}

fn remove_any(path: &Path) -> std::io::Result<()> {
    if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    }
}

/// Whether `dir` holds a table, whole or torn (its `q.npy` or its `meta.toml`).
pub fn holds_table(dir: &Path) -> bool {
    dir.join(TABLE_FILE).exists() || dir.join(META_FILE).exists()
}

/// Whether `dir` holds a table that loads (whatever grid it was saved for).
pub fn loads(dir: &Path) -> bool {
    read_meta(&dir.join(META_FILE)).is_ok_and(|m| load(dir, m.grid).is_ok())
}

/// Checks that a table of `bytes` bytes can be written to `dir` (created if missing) by
/// writing a file that large there and removing it: a full or read-only disk is found
/// before hours of training, not after.
pub fn check_writable(dir: &Path, bytes: usize) -> Result<(), TableError> {
    let probe = dir.join(format!(".write-check.{}{TMP_SUFFIX}", std::process::id()));
    let existed = dir.exists();
    let result = std::fs::create_dir_all(dir).and_then(|()| {
        let written = std::fs::File::create(&probe)
            .and_then(|mut f| f.write_all(&vec![0; bytes]).and_then(|()| f.sync_all()));
        let _ = std::fs::remove_file(&probe);
        written
    });
    if result.is_err() && !existed {
        // Only an empty folder this check made itself.
        let _ = std::fs::remove_dir(dir);
    }
    result.map_err(|error| TableError::NotWritable {
        dir: dir.into(),
        bytes,
        error,
    })
}

/// The bytes of a table's `q.npy` on `grid` (what [`check_writable`] asks room for).
pub fn table_bytes(grid: GridConfig) -> usize {
    npy::encode(0, Action::COUNT, &[]).len() + grid.states() * Action::COUNT * 8
}

/// An online learner's folder: the current table at the top (`DIR/q.npy`, what the next
/// run continues from), the last `keep` checkpoints in `DIR/checkpoints/<steps>/`, and the
/// best-scoring one in `DIR/best/`, which only a higher score replaces. A table that
/// collapses while learning thus never takes the good one with it. Each of them changes
/// in one atomic step (`Encoded::place`), so no kill leaves one that does not load.
pub struct Checkpoints {
    dir: PathBuf,
    keep: usize,
    best: Option<f64>,
}

/// What one [`Checkpoints::save`] wrote.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Saved {
    /// The score beat the best so far: `DIR/best/` is this table now.
    pub new_best: bool,
    /// The best score so far (this one's, if it is the best).
    pub best: Option<f64>,
}

impl Checkpoints {
    /// Checkpoints in `dir`, keeping the last `keep` (at least 1). The best score so far is
    /// read from `DIR/best/meta.toml`, if there is one.
    pub fn open(dir: &Path, keep: usize) -> Checkpoints {
        let best = read_meta(&dir.join(BEST_DIR).join(META_FILE))
            .ok()
            .and_then(|m| m.score);
        Checkpoints {
            dir: dir.to_path_buf(),
            keep: keep.max(1),
            best,
        }
    }

    /// The best score so far.
    pub fn best(&self) -> Option<f64> {
        self.best
    }

    /// Finishes or removes what interrupted saves left (see [`tidy_folder`]) in the
    /// current table, `best/` and every checkpoint, removes half-written folders and
    /// checkpoint folders that hold no table. Best effort; one line per thing done.
    pub fn tidy(&self) -> Vec<String> {
        let rotated = self.dir.join(CHECKPOINTS_DIR);
        let mut done = tidy_folder(&self.dir);
        done.extend(tidy_folder(&self.dir.join(BEST_DIR)));
        for entry in std::fs::read_dir(&rotated).into_iter().flatten().flatten() {
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                if remove_any(&path).is_ok() {
                    done.push(format!(
                        "{}: removed (left by an interrupted save)",
                        path.display()
                    ));
                }
                continue;
            }
            done.extend(tidy_folder(&path));
            if name.parse::<u64>().is_ok()
                && !holds_table(&path)
                && std::fs::remove_dir_all(&path).is_ok()
            {
                done.push(format!(
                    "{}: removed (a checkpoint folder without a table)",
                    path.display()
                ));
            }
        }
        done
    }

    /// Saves `table` as checkpoint `meta.steps`, then as `best/` when `meta.score` beats
    /// the best so far, then as the current table, and drops the checkpoints beyond the
    /// last `keep`. Each is complete before the next starts: a failure (a full disk)
    /// leaves every table as it was or as this one, never torn.
    pub fn save(&mut self, table: &QTable, meta: &TableMeta) -> Result<Saved, TableError> {
        let encoded = Encoded::new(table, meta, &self.dir)?;
        let rotated = self.dir.join(CHECKPOINTS_DIR);
        let checkpoint = rotated.join(meta.steps.to_string());
        encoded.place(&checkpoint, None)?;
        let copy = checkpoint.join(TABLE_FILE);
        let new_best = match (meta.score, self.best) {
            (Some(s), Some(b)) => s > b,
            (Some(s), None) => s.is_finite(),
            (None, _) => false,
        };
        if new_best {
            encoded.place(&self.dir.join(BEST_DIR), Some(&copy))?;
            self.best = meta.score;
        }
        encoded.commit(&self.dir, Some(&copy))?;
        let old = self.list().into_iter().rev().filter(|&s| s != meta.steps);
        for steps in old.skip(self.keep.saturating_sub(1)) {
            // Out of the listing in one rename first: a kill while removing leaves a
            // dot-named folder that the next start removes, not a half checkpoint.
            let path = rotated.join(steps.to_string());
            let doomed = rotated.join(format!(".{steps}.old{TMP_SUFFIX}"));
            std::fs::rename(&path, &doomed)
                .and_then(|()| std::fs::remove_dir_all(&doomed))
                .map_err(|error| TableError::Io { path, error })?;
        }
        Ok(Saved {
            new_best,
            best: self.best,
        })
    }

    /// The steps of the checkpoints kept, oldest first.
    pub fn list(&self) -> Vec<u64> {
        let mut steps: Vec<u64> = std::fs::read_dir(self.dir.join(CHECKPOINTS_DIR))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.parse().ok())
            .collect();
        steps.sort_unstable();
        steps
    }

    /// The steps of the checkpoints that load, oldest first (each is read and checked).
    pub fn loadable(&self) -> Vec<u64> {
        let rotated = self.dir.join(CHECKPOINTS_DIR);
        self.list()
            .into_iter()
            .filter(|s| loads(&rotated.join(s.to_string())))
            .collect()
    }

    /// Makes the checkpoint in `from` (`best/`, `checkpoints/<steps>/` or any table
    /// folder) the current table, after checking that it loads on `grid`. The current
    /// table is kept as a checkpoint first, so a restore can itself be undone.
    pub fn restore(&self, from: &Path, grid: GridConfig) -> Result<TableMeta, TableError> {
        let (table, meta) = load(from, grid)?;
        if let Ok((current, current_meta)) = load(&self.dir, grid) {
            let kept = self
                .dir
                .join(CHECKPOINTS_DIR)
                .join(current_meta.steps.to_string());
            Encoded::new(&current, &current_meta, &self.dir)?.place(&kept, None)?;
        }
        std::fs::create_dir_all(&self.dir).map_err(|error| TableError::Io {
            path: self.dir.clone(),
            error,
        })?;
        Encoded::new(&table, &meta, &self.dir)?.commit(&self.dir, None)?;
        Ok(meta)
    }
}

/// Reads a `meta.toml` alone (e.g. to learn which grid a table was saved with).
pub fn read_meta(meta_path: &Path) -> Result<TableMeta, TableError> {
    if !meta_path.exists() {
        return Err(TableError::MissingMeta {
            path: meta_path.into(),
        });
    }
    let meta_text = std::fs::read_to_string(meta_path).map_err(|error| TableError::Io {
        path: meta_path.into(),
        error,
    })?;
    toml::from_str(&meta_text).map_err(|e| TableError::Meta {
        path: meta_path.into(),
        message: e.message().replace('\n', " "),
    })
}

/// Loads a table saved by [`save`] from its folder or its `q.npy` path, and checks it
/// against the grid it will be used with. Where a save was committed but its last rename
/// not yet made, the pending file `meta.toml` names is the table.
pub fn load(path: &Path, grid: GridConfig) -> Result<(QTable, TableMeta), TableError> {
    match load_once(path, grid) {
        // A save may have committed between reading one file and the other: once more.
        Err(TableError::Checksum { .. }) => load_once(path, grid),
        result => result,
    }
}

fn load_once(path: &Path, grid: GridConfig) -> Result<(QTable, TableMeta), TableError> {
    let table_path = if path.is_dir() {
        path.join(TABLE_FILE)
    } else {
        path.to_path_buf()
    };
    let dir = parent_of(&table_path);
    let meta_path = dir.join(META_FILE);
    let read_pending = |meta: &TableMeta| std::fs::read(pending_path(dir, &meta.table_sha256));
    let meta = read_meta(&meta_path);
    let bytes = match std::fs::read(&table_path) {
        Ok(bytes) => bytes,
        Err(error) => match meta.as_ref().ok().map(read_pending) {
            Some(Ok(pending)) => pending,
            _ => {
                return Err(TableError::Io {
                    path: table_path,
                    error,
                });
            }
        },
    };
    let meta = meta?;
    let mut got = sha256_hex(&bytes);
    let mut bytes = bytes;
    if got != meta.table_sha256
        && let Ok(pending) = read_pending(&meta)
        && sha256_hex(&pending) == meta.table_sha256
    {
        got = meta.table_sha256.clone();
        bytes = pending;
    }

    let npy_error = |error| TableError::Npy {
        path: table_path.clone(),
        error,
    };
    // The shape first: a header of another grid is that, not a truncated file.
    let header = npy::header(&bytes).map_err(npy_error)?;
    let expected = (grid.states(), Action::COUNT);
    if (header.rows, header.cols) != expected {
        return Err(TableError::Shape {
            path: table_path,
            got: (header.rows, header.cols),
            expected,
            grid,
        });
    }
    let (_, _, values) = npy::decode(&bytes).map_err(npy_error)?;
    if meta.grid != grid {
        return Err(TableError::Grid {
            path: meta_path,
            got: meta.grid,
            expected: grid,
        });
    }
    if got != meta.table_sha256 {
        return Err(TableError::Checksum {
            path: table_path,
            got,
            expected: meta.table_sha256,
        });
    }
    check_finite(&values, &table_path)?;
    let table = QTable::from_values(&values).expect("shape checked: whole rows");
    Ok((table, meta))
}
