//! The step reward on hand-made moves: the default pays a ball whose grid column
//! increases, measured before re-placement; the raw-motion rules stay as options.

use pushq_learning::{Grid, GridConfig, RewardRule};
use pushq_world::{Action, Millimetres, Point, World, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

fn grid() -> (Grid, f64) {
    let world = WorldConfig::default();
    let grid = Grid::new(GridConfig::default(), &world);
    (grid, world.width.0 / GridConfig::default().cells_x as f64)
}

#[test]
fn brushing_a_ball_within_its_cell_earns_nothing() {
    let (g, cell) = grid();
    let before = Point::new(100.2 * cell, 50.0);
    let after = before + nalgebra::Vector2::new(0.5 * cell, 0.3);
    assert_eq!(RewardRule::Cell.reward(&g, before, after), 0.0);
    assert_eq!(RewardRule::Rightward.reward(&g, before, after), 1.0);
}

#[test]
fn a_vertical_shove_earns_nothing_under_the_cell_and_cone_rules() {
    let (g, cell) = grid();
    let before = Point::new(100.3 * cell, 50.0);
    let after = Point::new(100.6 * cell, 48.5);
    assert_eq!(RewardRule::Cell.reward(&g, before, after), 0.0);
    let cone = RewardRule::Cone {
        half_angle_deg: 22.5,
    };
    assert_eq!(cone.reward(&g, before, after), 0.0);
    assert_eq!(RewardRule::Rightward.reward(&g, before, after), 1.0);
}

#[test]
fn a_one_cell_push_earns_one_and_a_push_back_nothing() {
    let (g, cell) = grid();
    let before = Point::new(100.5 * cell, 50.0);
    let after = Point::new(101.5 * cell, 50.0);
    assert_eq!(RewardRule::Cell.reward(&g, before, after), 1.0);
    assert_eq!(RewardRule::Cell.reward(&g, after, before), 0.0);
    // A diagonal push that changes the column pays too: the state's x increased.
    let diagonal = Point::new(101.5 * cell, 48.5);
    assert_eq!(RewardRule::Cell.reward(&g, before, diagonal), 1.0);
}

/// Pushes one ball with the tool along `action` until it is put back; returns the
/// reward its last step earned under `rule`.
fn reward_when_put_back(rule: RewardRule, ball: Point, tool: Point, action: Action) -> f64 {
    let cfg = WorldConfig {
        dead_zone: Millimetres(0.0),
        ..WorldConfig::default()
    };
    let g = Grid::new(GridConfig::default(), &cfg);
    let mut w = World::from_parts(cfg, tool, tool, vec![ball]).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    for _ in 0..20 {
        let rep = w.step(action, &mut rng);
        if rep.was_replaced(0) {
            return rule.reward(&g, rep.start(0), rep.end(0));
        }
    }
    panic!("the ball was never put back");
}

#[test]
fn a_ball_pushed_over_the_right_edge_earns_one_and_over_the_left_nothing() {
    let cfg = WorldConfig::default();
    let reach = cfg.tool_radius() + cfg.ball_radius();
    let (w, y) = (cfg.width.0, 40.0);
    let tool = Point::new(w - cfg.tool_radius() - 4.0 * cfg.step.0, y);
    let right = reward_when_put_back(
        RewardRule::Cell,
        Point::new(tool.x + reach, y),
        tool,
        Action::East,
    );
    assert_eq!(right, 1.0, "measured before re-placement");
    let tool = Point::new(cfg.tool_radius() + 4.0 * cfg.step.0, y);
    let left = reward_when_put_back(
        RewardRule::Cell,
        Point::new(tool.x - reach, y),
        tool,
        Action::West,
    );
    assert_eq!(
        left, 0.0,
        "wherever it is put back, a ball pushed left earns nothing"
    );
}
