//! Invariants of the world: dead zone, pushing, no overlap, re-placement, determinism.

use pushq_world::{Action, EdgeRule, MAX_DEAD_ZONE_STEPS, Millimetres, Point, World, WorldConfig};

/// Steps a random walk may leave a ball untouched in 4·10⁶ steps at the largest dead
/// zone (4 steps of 2.2 mm). Measured over seeds 21–23: 62–101 k (63–71 k with the
/// centre rule); 1.4–2.8 M, balls parked by an edge, with the magnet held to the tool's
/// range as before (the tool then stays a dead zone short of every edge).
const PARKED_BOUND: u64 = 500_000;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn rng(seed: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed)
}

fn max_overlap(w: &World) -> f64 {
    let cfg = w.config();
    let mut worst: f64 = 0.0;
    for (i, a) in w.balls().iter().enumerate() {
        worst = worst.max(cfg.tool_radius() + cfg.ball_radius() - (a - w.tool()).norm());
        for b in &w.balls()[i + 1..] {
            worst = worst.max(2.0 * cfg.ball_radius() - (a - b).norm());
        }
    }
    worst
}

#[test]
fn nothing_overlaps_after_any_step() {
    // A crowded slide makes ball–ball chains common.
    let cfg = WorldConfig {
        objects: 40,
        ..WorldConfig::default()
    };
    let mut r = rng(7);
    let mut w = World::new(cfg, &mut r).unwrap();
    let mut contacts = 0;
    for _ in 0..200_000 {
        let a = Action::ALL[r.random_range(0..8)];
        w.step(a, &mut r);
        if (0..w.balls().len()).any(|i| w.report().displacement(i).norm() > 0.0) {
            contacts += 1;
        }
        assert!(max_overlap(&w) < 1e-6, "overlap {}", max_overlap(&w));
    }
    assert!(
        contacts > 1_000,
        "the walk should push balls often, pushed {contacts} times"
    );
}

#[test]
fn dead_zone_holds_the_tool_until_the_magnet_leaves_it() {
    let cfg = WorldConfig {
        step: Millimetres(1.0),
        dead_zone: Millimetres(1.5),
        ..WorldConfig::default()
    };
    let start = Point::new(50.0, 50.0);
    let far = vec![Point::new(120.0, 90.0)];
    let mut w = World::from_parts(cfg, start, start, far).unwrap();
    let mut r = rng(1);
    w.step(Action::East, &mut r);
    assert_eq!(
        w.tool(),
        start,
        "1 mm inside a 1.5 mm dead zone: the tool stays"
    );
    w.step(Action::East, &mut r);
    assert!(
        (w.tool().x - 50.5).abs() < 1e-12,
        "dragged to trail by 1.5 mm: {}",
        w.tool()
    );
    assert!((w.magnet().x - w.tool().x - 1.5).abs() < 1e-12);
    // Reversal: the magnet crosses back over the tool before the tool moves again.
    w.step(Action::West, &mut r);
    w.step(Action::West, &mut r);
    assert!(
        (w.tool().x - 50.5).abs() < 1e-12,
        "still inside after two reversal steps"
    );
    w.step(Action::West, &mut r);
    w.step(Action::West, &mut r);
    assert!(
        w.tool().x < 50.5,
        "dragged west once the magnet passed 1.5 mm beyond it"
    );
}

#[test]
fn tool_pushes_a_ball_and_the_ball_pushes_the_next() {
    let cfg = WorldConfig {
        dead_zone: Millimetres(0.0),
        ..WorldConfig::default()
    };
    let reach = cfg.tool_radius() + cfg.ball_radius();
    let d = 2.0 * cfg.ball_radius();
    let tool = Point::new(30.0, 50.0);
    let first = Point::new(30.0 + reach + 0.01, 50.0);
    let second = Point::new(first.x + d + 0.01, 50.0);
    let mut w = World::from_parts(cfg.clone(), tool, tool, vec![first, second]).unwrap();
    let mut r = rng(2);
    for _ in 0..5 {
        w.step(Action::East, &mut r);
    }
    let moved = 5.0 * cfg.step.0;
    assert!((w.tool().x - (30.0 + moved)).abs() < 1e-9);
    assert!(
        (w.balls()[0].x - (w.tool().x + reach)).abs() < 1e-6,
        "first ball in contact ahead of the tool"
    );
    assert!(
        (w.balls()[1].x - (w.balls()[0].x + d)).abs() < 1e-6,
        "second ball pushed by the first"
    );
    assert!(w.report().displacement(1).x > 0.0);
    assert!(
        (w.balls()[1].y - 50.0).abs() < 1e-9,
        "a head-on push stays on the line"
    );
}

#[test]
fn a_ball_pushed_off_the_plane_is_put_back_on_a_free_spot() {
    let cfg = WorldConfig {
        dead_zone: Millimetres(0.0),
        ..WorldConfig::default()
    };
    let reach = cfg.tool_radius() + cfg.ball_radius();
    let width = cfg.width.0;
    let tool = Point::new(width - cfg.tool_radius() - 3.0 * cfg.step.0, 40.0);
    let ball = Point::new(tool.x + reach, 40.0);
    let others = vec![ball, Point::new(20.0, 20.0), Point::new(60.0, 80.0)];
    let mut w = World::from_parts(cfg.clone(), tool, tool, others).unwrap();
    let mut r = rng(3);
    let mut replaced_at = None;
    for k in 0..10 {
        let rep = w.step(Action::East, &mut r);
        if rep.was_replaced(0) {
            assert!(
                rep.displacement(0).x > 0.0,
                "displacement is measured before re-placement"
            );
            replaced_at = Some(k);
            break;
        }
    }
    assert!(replaced_at.is_some(), "the ball left across the right edge");
    let end = w.report().end(0);
    assert!(
        end.x >= width - cfg.ball_radius() && end.x < width,
        "put back when its disc reached the edge, centre still on the plane: {end}"
    );
    let b = w.balls()[0];
    let r_ball = cfg.ball_radius();
    assert!(
        b.x >= r_ball && b.x <= width - r_ball && b.y >= r_ball && b.y <= cfg.height.0 - r_ball
    );
    assert!(max_overlap(&w) <= 0.0, "re-placed where it touches nothing");
}

#[test]
fn the_centre_rule_puts_a_ball_back_only_once_its_centre_is_off() {
    let cfg = WorldConfig {
        dead_zone: Millimetres(0.0),
        edge_rule: EdgeRule::Centre,
        ..WorldConfig::default()
    };
    let reach = cfg.tool_radius() + cfg.ball_radius();
    let tool = Point::new(cfg.width.0 - cfg.tool_radius() - 3.0 * cfg.step.0, 40.0);
    let ball = Point::new(tool.x + reach, 40.0);
    let mut w = World::from_parts(cfg.clone(), tool, tool, vec![ball]).unwrap();
    let mut r = rng(3);
    let mut overhung = false;
    for _ in 0..10 {
        if w.step(Action::East, &mut r).was_replaced(0) {
            assert!(
                w.report().end(0).x >= cfg.width.0,
                "put back with its centre off"
            );
            assert!(overhung, "it rested overhanging the edge first");
            return;
        }
        overhung |= w.balls()[0].x > cfg.width.0 - cfg.ball_radius();
    }
    panic!("the tool pushes the ball off the plane");
}

#[test]
fn the_tool_reaches_the_corner_of_its_range_and_never_leaves_the_plane() {
    let cfg = WorldConfig::default();
    let mut r = rng(4);
    let mut w = World::new(cfg.clone(), &mut r).unwrap();
    for _ in 0..2_000 {
        w.step(Action::NorthWest, &mut r);
    }
    let (t, m, r_tool) = (w.tool(), w.magnet(), cfg.tool_radius());
    let dz = cfg.dead_zone.0;
    assert!(
        (m.x - (r_tool - dz)).abs() < 1e-9 && (m.y - (r_tool - dz)).abs() < 1e-9,
        "the magnet goes a dead zone beyond the tool's range: {m}"
    );
    assert!(
        (t.x - r_tool).abs() < 1e-9 && (t.y - r_tool).abs() < 1e-9,
        "the tool is held in the corner by the edges, not a dead zone short: {t}"
    );
}

/// Runs a uniformly random policy and returns, over all balls, the longest stretch of
/// steps in which a ball neither moved nor was put back.
fn longest_parked(cfg: WorldConfig, steps: u64, seed: u64) -> u64 {
    let mut r = rng(seed);
    let mut w = World::new(cfg, &mut r).unwrap();
    let mut since = vec![0u64; w.balls().len()];
    let mut longest = 0;
    for _ in 0..steps {
        let a = Action::ALL[r.random_range(0..8)];
        let rep = w.step(a, &mut r);
        for (i, s) in since.iter_mut().enumerate() {
            if rep.was_replaced(i) || rep.displacement(i).norm() > 0.0 {
                *s = 0;
            } else {
                *s += 1;
                longest = longest.max(*s);
            }
        }
    }
    longest
}

#[test]
fn no_ball_stays_parked_with_the_largest_dead_zone() {
    // The largest dead zone makes the tool slowest and the corners hardest to reach.
    let base = WorldConfig::default();
    let cfg = WorldConfig {
        dead_zone: Millimetres(MAX_DEAD_ZONE_STEPS * base.step.0),
        ..base
    };
    let steps = 4_000_000;
    let longest = longest_parked(cfg, steps, 21);
    eprintln!("longest parked: {longest} of {steps} steps");
    assert!(
        longest < PARKED_BOUND,
        "a ball stayed untouched for {longest} of {steps} steps"
    );
}

#[test]
fn same_seed_same_world() {
    let run = |seed| {
        let mut r = rng(seed);
        let mut w = World::new(WorldConfig::default(), &mut r).unwrap();
        for _ in 0..50_000 {
            let a = Action::ALL[r.random_range(0..8)];
            w.step(a, &mut r);
        }
        (w.tool(), w.balls().to_vec())
    };
    assert_eq!(run(11), run(11));
    assert_ne!(run(11), run(12));
}

#[test]
fn impossible_worlds_are_rejected_naming_the_field() {
    let bad = WorldConfig {
        ball_diameter: Millimetres(-1.0),
        ..WorldConfig::default()
    };
    let e = World::new(bad, &mut rng(0)).unwrap_err();
    assert_eq!(e.field, "ball_diameter");
    assert!(
        e.to_string()
            .starts_with("world.ball_diameter: a positive length"),
        "{e}"
    );
    let crowded = WorldConfig {
        objects: 5_000,
        ..WorldConfig::default()
    };
    assert_eq!(
        World::new(crowded, &mut rng(0)).unwrap_err().field,
        "objects"
    );
}
