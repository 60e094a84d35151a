//! The learned policy as pictures: the value map (the best action's value of every
//! relative cell) and the greedy action of the cells around the tool, from a table and
//! its row layout. `pushq-learner policy` draws them to a PNG, `pushq-view` to Rerun.

use std::path::Path;

use crate::table_file::{self, META_FILE, TableError};
use crate::{Grid, QTable, RelativeCell, TableMeta};
use pushq_world::Action;

/// One relative cell's greedy action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Greedy {
    /// Ball cell minus tool cell.
    pub dx: i32,
    pub dy: i32,
    pub action: Action,
    /// The action's value.
    pub value: f64,
}

/// What the view draws of one table.
#[derive(Clone, Debug)]
pub struct Policy {
    pub meta: TableMeta,
    /// Columns: `dx` from `-(cells_x-1)` (left), rows: `dy` from `-(cells_y-1)` (top).
    pub width: u32,
    pub height: u32,
    /// Row-major, `width * height`: the highest action value of each relative cell.
    pub values: Vec<f64>,
    /// The greedy action of every visited cell (not all eight values 0) within the radius.
    pub field: Vec<Greedy>,
}

/// Reads the table of `dir` (`q.npy` checked against `meta.toml`) and computes its
/// pictures; `radius` bounds the greedy field (`-radius..=radius` on both axes).
pub fn load(dir: &Path, radius: i32) -> Result<Policy, TableError> {
    let meta = table_file::read_meta(&dir.join(META_FILE))?;
    let (table, meta) = table_file::load(dir, meta.grid)?;
    Ok(Policy::new(&table, meta, radius))
}

/// The `meta.toml` checksum of the table in `dir`, to see whether it changed.
pub fn checksum(dir: &Path) -> Option<String> {
    table_file::read_meta(&dir.join(META_FILE))
        .ok()
        .map(|m| m.table_sha256)
}

impl Policy {
    pub fn new(table: &QTable, meta: TableMeta, radius: i32) -> Policy {
        let grid = Grid::new(meta.grid, &meta.world);
        let mx = meta.grid.cells_x as i32 - 1;
        let my = meta.grid.cells_y as i32 - 1;
        let (width, height) = (2 * mx + 1, 2 * my + 1);
        let mut values = Vec::with_capacity((width * height) as usize);
        let mut field = Vec::new();
        for dy in -my..=my {
            for dx in -mx..=mx {
                let row = grid
                    .encode(RelativeCell { dx, dy })
                    .expect("every offset of the grid has a row");
                let (action, value) = best(table.row(row));
                values.push(value);
                let near = dx.abs() <= radius && dy.abs() <= radius;
                if near && table.row(row).iter().any(|&q| q != 0.0) {
                    field.push(Greedy {
                        dx,
                        dy,
                        action,
                        value,
                    });
                }
            }
        }
        Policy {
            meta,
            width: width as u32,
            height: height as u32,
            values,
            field,
        }
    }

    /// The value map as RGB bytes: blue (lowest) through white to red (highest), over
    /// the range of the values that are not 0 (unvisited cells are mid-grey).
    pub fn value_rgb(&self) -> Vec<u8> {
        let (lo, hi) = self
            .values
            .iter()
            .filter(|&&v| v != 0.0 && v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        let mut rgb = Vec::with_capacity(self.values.len() * 3);
        for &v in &self.values {
            rgb.extend_from_slice(&colour(v, lo, hi));
        }
        rgb
    }
}

/// Blue → white → red for `v` in `[lo, hi]`; grey for 0 (never updated) or no range.
pub fn colour(v: f64, lo: f64, hi: f64) -> [u8; 3] {
    if v == 0.0 || !v.is_finite() || hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return [128, 128, 128];
    }
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    let ramp = |x: f64| (255.0 * x).round() as u8;
    if t < 0.5 {
        let w = t * 2.0;
        [ramp(w), ramp(w), 255]
    } else {
        let w = (1.0 - t) * 2.0;
        [255, ramp(w), ramp(w)]
    }
}

/// The first action with the highest value, and that value.
fn best(row: &[f64; Action::COUNT]) -> (Action, f64) {
    let mut best = (Action::ALL[0], row[0]);
    for (a, &q) in Action::ALL.iter().zip(row.iter()).skip(1) {
        if q > best.1 {
            best = (*a, q);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Config, GridConfig};

    fn meta(grid: GridConfig) -> TableMeta {
        let config = Config {
            grid,
            ..Config::default()
        };
        TableMeta::for_config(&config, 0, 0)
    }

    #[test]
    fn the_field_and_value_map_follow_the_tables_rows() {
        let grid_config = GridConfig {
            cells_x: 5,
            cells_y: 4,
        };
        let meta = meta(grid_config);
        let grid = Grid::new(grid_config, &meta.world);
        let mut table = QTable::zeros(grid_config.states());
        // Ball one cell right of and two below the tool: push South-East.
        let row = grid.encode(RelativeCell { dx: 1, dy: 2 }).unwrap();
        table.set(row, Action::SouthEast, 3.0);
        table.set(row, Action::West, -1.0);
        let p = Policy::new(&table, meta, 2);
        assert_eq!((p.width, p.height), (9, 7));
        // dx = 1 is column 1 + 4, dy = 2 is row 2 + 3.
        assert_eq!(p.values[(2 + 3) * 9 + (1 + 4)], 3.0);
        assert_eq!(p.values.iter().filter(|&&v| v != 0.0).count(), 1);
        assert_eq!(
            p.field,
            vec![Greedy {
                dx: 1,
                dy: 2,
                action: Action::SouthEast,
                value: 3.0
            }]
        );
        let rgb = p.value_rgb();
        assert_eq!(rgb.len(), 9 * 7 * 3);
        assert_eq!(&rgb[0..3], &[128, 128, 128]);
    }

    #[test]
    fn the_colour_ramp_runs_blue_white_red() {
        assert_eq!(colour(0.0, -1.0, 1.0), [128, 128, 128]);
        assert_eq!(colour(-1.0, -1.0, 1.0), [0, 0, 255]);
        assert_eq!(colour(0.5, 0.5, 0.5), [128, 128, 128]);
        assert_eq!(colour(1.0, -1.0, 1.0), [255, 0, 0]);
        assert_eq!(colour(1e-9, -1.0, 1.0), [255, 255, 255]);
    }
}
