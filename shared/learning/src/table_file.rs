//! A trained table on disk: `q.npy` (the values, readable by `numpy.load`) beside
//! `meta.toml` (what produced it and the file's SHA-256). Every file is written to a
//! temporary name and renamed, so an interruption never leaves a torn table. The online
//! learner's folder also keeps its last checkpoints and its best one ([`Checkpoints`]).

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
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TableError> {
    let io = |error| TableError::Io {
        path: path.into(),
        error,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        // The rename is durable once the folder itself is synced.
        std::fs::File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Saves `table` as `dir/q.npy` and `meta` (its checksum and shape filled in) as
/// `dir/meta.toml`. The table lands first: a crash between the two renames leaves a
/// checksum mismatch that loading reports, never a torn table.
pub fn save(dir: &Path, table: &QTable, meta: &TableMeta) -> Result<TableMeta, TableError> {
    let encoded = Encoded::new(table, meta, dir)?;
    encoded.write(dir)?;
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

    fn write(&self, dir: &Path) -> Result<(), TableError> {
        std::fs::create_dir_all(dir).map_err(|error| TableError::Io {
            path: dir.into(),
            error,
        })?;
        write_atomic(&dir.join(TABLE_FILE), &self.bytes)?;
        write_atomic(&dir.join(META_FILE), self.meta_text.as_bytes())
    }
}

/// Whether `dir` holds a table (its `q.npy`).
pub fn holds_table(dir: &Path) -> bool {
    dir.join(TABLE_FILE).exists()
}

/// An online learner's folder: the current table at the top (`DIR/q.npy`, what the next
/// run continues from), the last `keep` checkpoints in `DIR/checkpoints/<steps>/`, and the
/// best-scoring one in `DIR/best/`, which only a higher score replaces. A table that
/// collapses while learning thus never takes the good one with it.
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
        let best = std::fs::read_to_string(dir.join(BEST_DIR).join(META_FILE))
            .ok()
            .and_then(|t| toml::from_str::<TableMeta>(&t).ok())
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

    /// Saves `table` as the current table and as checkpoint `meta.steps`, drops the
    /// checkpoints beyond the last `keep`, and makes it `best/` when `meta.score` beats
    /// the best so far.
    pub fn save(&mut self, table: &QTable, meta: &TableMeta) -> Result<Saved, TableError> {
        let encoded = Encoded::new(table, meta, &self.dir)?;
        let rotated = self.dir.join(CHECKPOINTS_DIR);
        encoded.write(&rotated.join(meta.steps.to_string()))?;
        let new_best = match (meta.score, self.best) {
            (Some(s), Some(b)) => s > b,
            (Some(s), None) => s.is_finite(),
            (None, _) => false,
        };
        if new_best {
            encoded.write(&self.dir.join(BEST_DIR))?;
            self.best = meta.score;
        }
        encoded.write(&self.dir)?;
        for old in self.list().into_iter().rev().skip(self.keep) {
            let path = rotated.join(old.to_string());
            std::fs::remove_dir_all(&path).map_err(|error| TableError::Io { path, error })?;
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

    /// Makes the checkpoint in `from` (`best/`, `checkpoints/<steps>/` or any table
    /// folder) the current table, after checking that it loads on `grid`. The current
    /// table is kept as a checkpoint first, so a restore can itself be undone.
    pub fn restore(&self, from: &Path, grid: GridConfig) -> Result<TableMeta, TableError> {
        let (table, meta) = load(from, grid)?;
        if let Ok((current, current_meta)) = load(&self.dir, grid) {
            Encoded::new(&current, &current_meta, &self.dir)?.write(
                &self
                    .dir
                    .join(CHECKPOINTS_DIR)
                    .join(current_meta.steps.to_string()),
            )?;
        }
        Encoded::new(&table, &meta, &self.dir)?.write(&self.dir)?;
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
/// against the grid it will be used with.
pub fn load(path: &Path, grid: GridConfig) -> Result<(QTable, TableMeta), TableError> {
    let table_path = if path.is_dir() {
        path.join(TABLE_FILE)
    } else {
        path.to_path_buf()
    };
    let meta_path = table_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(META_FILE);
    let bytes = std::fs::read(&table_path).map_err(|error| TableError::Io {
        path: table_path.clone(),
        error,
    })?;
    let meta = read_meta(&meta_path)?;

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
    let got = sha256_hex(&bytes);
    if got != meta.table_sha256 {
        return Err(TableError::Checksum {
            path: table_path,
            got,
            expected: meta.table_sha256,
        });
    }
    let table = QTable::from_values(&values).expect("shape checked: whole rows");
    Ok((table, meta))
}
