//! The state of one ball: its cell offset from the tool's cell on a regular grid over
//! the plane. On the default 193 × 144 grid there are 385 × 287 = 110,495 offsets, the
//! paper's count of relative positions.

use nalgebra::Point2;
use pushq_world::WorldConfig;
use serde::{Deserialize, Serialize};

/// Grid resolution: how many cells cover the plane along each axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridConfig {
    pub cells_x: u32,
    pub cells_y: u32,
}

impl Default for GridConfig {
    /// 193 × 144 cells: (2·193 − 1)(2·144 − 1) = 110,495 offsets, as in the paper.
    fn default() -> Self {
        GridConfig {
            cells_x: 193,
            cells_y: 144,
        }
    }
}

impl GridConfig {
    /// Number of distinct offsets, the number of rows of the Q table.
    pub fn states(&self) -> usize {
        (2 * self.cells_x as usize - 1) * (2 * self.cells_y as usize - 1)
    }
}

/// A ball's cell minus the tool's cell. `dx` in `[-(cells_x−1), cells_x−1]`, likewise `dy`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RelativeCell {
    pub dx: i32,
    pub dy: i32,
}

/// Row of the Q table for one relative cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StateIndex(pub u32);

impl StateIndex {
    pub fn get(self) -> usize {
        self.0 as usize
    }
}

/// The grid laid over a plane of a given size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    config: GridConfig,
    inv_cell_w: f64,
    inv_cell_h: f64,
}

impl Grid {
    pub fn new(config: GridConfig, world: &WorldConfig) -> Grid {
        Grid {
            config,
            inv_cell_w: config.cells_x as f64 / world.width.0,
            inv_cell_h: config.cells_y as f64 / world.height.0,
        }
    }

    pub fn config(&self) -> GridConfig {
        self.config
    }

    pub fn states(&self) -> usize {
        self.config.states()
    }

    /// Absolute cell of a point; points off the plane count in the nearest edge cell.
    #[inline]
    pub fn cell(&self, p: Point2<f64>) -> (i32, i32) {
        // Truncation equals floor here: the only points where they differ are left of
        // or above the plane, and those clamp to cell 0 either way. (`floor` is a libm
        // call on baseline x86-64 and cost 7 % of a training step.)
        let cx = (p.x * self.inv_cell_w) as i32;
        let cy = (p.y * self.inv_cell_h) as i32;
        (
            cx.clamp(0, self.config.cells_x as i32 - 1),
            cy.clamp(0, self.config.cells_y as i32 - 1),
        )
    }

    /// State of a ball at `ball` when the tool is at `tool`.
    #[inline]
    pub fn state(&self, ball: Point2<f64>, tool: Point2<f64>) -> StateIndex {
        self.state_from_tool_cell(ball, self.cell(tool))
    }

    /// [`Grid::state`] with the tool's cell computed once for all balls.
    #[inline]
    pub fn state_from_tool_cell(&self, ball: Point2<f64>, tool_cell: (i32, i32)) -> StateIndex {
        let (bx, by) = self.cell(ball);
        let mx = self.config.cells_x as i32 - 1;
        let my = self.config.cells_y as i32 - 1;
        // Both cells are in range, so the offset is too: no check needed.
        let col = (bx - tool_cell.0 + mx) as u32;
        let row = (by - tool_cell.1 + my) as u32;
        StateIndex(col * (2 * my + 1) as u32 + row)
    }

    /// The row a state most likely moves to when the tool moves by `(dx, dy)` cells
    /// (the ball's offset shifts the other way); `None` off the grid. A guess for
    /// prefetching, not a transition.
    #[inline]
    pub fn shifted(&self, s: StateIndex, tool_dx: i32, tool_dy: i32) -> Option<StateIndex> {
        let rows = 2 * self.config.cells_y as i64 - 1;
        let row = s.0 as i64 - tool_dx as i64 * rows - tool_dy as i64;
        (0..self.states() as i64)
            .contains(&row)
            .then_some(StateIndex(row as u32))
    }

    /// Cells of the grid per millimetre along x and y.
    pub fn cells_per_mm(&self) -> (f64, f64) {
        (self.inv_cell_w, self.inv_cell_h)
    }

    /// Row of an offset, or `None` if the offset cannot occur on this grid.
    pub fn encode(&self, rel: RelativeCell) -> Option<StateIndex> {
        let mx = self.config.cells_x as i32 - 1;
        let my = self.config.cells_y as i32 - 1;
        if rel.dx.abs() > mx || rel.dy.abs() > my {
            return None;
        }
        let rows = (2 * my + 1) as u32;
        Some(StateIndex(
            (rel.dx + mx) as u32 * rows + (rel.dy + my) as u32,
        ))
    }

    /// Offset of a row; the inverse of [`Grid::encode`].
    pub fn decode(&self, s: StateIndex) -> Option<RelativeCell> {
        if s.get() >= self.states() {
            return None;
        }
        let mx = self.config.cells_x as i32 - 1;
        let my = self.config.cells_y as i32 - 1;
        let rows = (2 * my + 1) as u32;
        Some(RelativeCell {
            dx: (s.0 / rows) as i32 - mx,
            dy: (s.0 % rows) as i32 - my,
        })
    }
}
