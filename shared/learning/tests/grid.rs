//! The state encoding: the paper's 110,495 offsets, a bijection, and cell geometry.

use nalgebra::Point2;
use pushq_learning::{Grid, GridConfig, RelativeCell, StateIndex};
use pushq_world::WorldConfig;
use std::collections::HashSet;

#[test]
fn default_grid_has_the_papers_110495_states() {
    assert_eq!(GridConfig::default().states(), 110_495);
    assert_eq!(GridConfig::default().states(), 385 * 287);
}

#[test]
fn encoding_is_a_bijection_onto_the_rows() {
    let grid = Grid::new(GridConfig::default(), &WorldConfig::default());
    let mut seen = HashSet::new();
    for dx in -192..=192 {
        for dy in -143..=143 {
            let rel = RelativeCell { dx, dy };
            let s = grid.encode(rel).expect("in range");
            assert!(s.get() < grid.states());
            assert_eq!(grid.decode(s), Some(rel));
            assert!(seen.insert(s), "two offsets share row {s:?}");
        }
    }
    assert_eq!(seen.len(), 110_495);
    assert_eq!(grid.encode(RelativeCell { dx: 193, dy: 0 }), None);
    assert_eq!(grid.encode(RelativeCell { dx: 0, dy: -144 }), None);
    assert_eq!(grid.decode(StateIndex(110_495)), None);
}

#[test]
fn a_balls_state_is_its_cell_offset_from_the_tool() {
    let world = WorldConfig::default();
    let grid = Grid::new(GridConfig::default(), &world);
    let cell_w = world.width.0 / 193.0;
    let cell_h = world.height.0 / 144.0;
    let tool = Point2::new(10.5 * cell_w, 20.5 * cell_h);
    let ball = Point2::new(13.2 * cell_w, 18.9 * cell_h);
    let s = grid.state(ball, tool);
    assert_eq!(grid.decode(s), Some(RelativeCell { dx: 3, dy: -2 }));
    // Corners of the plane give the extreme offsets.
    let far = grid.state(
        Point2::new(world.width.0 - 1e-6, world.height.0 - 1e-6),
        Point2::new(0.0, 0.0),
    );
    assert_eq!(grid.decode(far), Some(RelativeCell { dx: 192, dy: 143 }));
    // A ball just off the plane counts in the edge cell.
    let off = grid.state(
        Point2::new(world.width.0 + 0.3, -0.2),
        Point2::new(0.0, world.height.0 - 1e-6),
    );
    assert_eq!(grid.decode(off), Some(RelativeCell { dx: 192, dy: -143 }));
}
