//! The rig options (`[world.rig]`): each dynamic shows, and goes if its parameter is 0;
//! a step as one call and as a stage's small moves end alike.

use pushq_world::{Action, Point, RigDynamics, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn rng(seed: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed)
}

fn cfg(rig: RigDynamics) -> WorldConfig {
    WorldConfig {
        rig: Some(rig),
        ..WorldConfig::default()
    }
}

/// A world with only the tool (no balls), magnet and tool at the centre.
fn bare(rig: RigDynamics) -> World {
    let c = cfg(rig);
    let centre = Point::new(c.width.0 / 2.0, c.height.0 / 2.0);
    World::from_parts(c, centre, centre, Vec::new()).unwrap()
}

/// Moves the magnet `dx`, `dy` mm in `n` equal pieces, as a stage's ticks do.
fn glide(w: &mut World, dx: f64, dy: f64, n: usize) {
    let to = w.magnet() + pushq_world::Vector::new(dx, dy);
    let from = w.magnet();
    for k in 1..=n {
        w.move_magnet_to(from + (to - from) * (k as f64 / n as f64), &mut rng(0));
    }
}

#[test]
fn a_neutral_rig_moves_the_tool_as_the_papers_world_along_an_axis() {
    let c = WorldConfig::default();
    let centre = Point::new(c.width.0 / 2.0, c.height.0 / 2.0);
    let mut paper = World::from_parts(c, centre, centre, Vec::new()).unwrap();
    let mut rig = bare(RigDynamics::default());
    let mut r = rng(3);
    for _ in 0..5_000 {
        let a = [Action::East, Action::West][r.random_range(0..2)];
        paper.step(a, &mut rng(0));
        rig.step(a, &mut rng(0));
        assert!((paper.tool() - rig.tool()).norm() < 1e-9);
    }
    // Off the axis the dead zone's drag depends on how finely the magnet's path is cut
    // (the paper's world cuts a step in two, the rig's in 22 or more): after turns the
    // tools drift apart by up to 0.9 mm (seed 3, 5,000 random actions).
}

#[test]
fn a_resting_tool_sticks_until_breakaway_then_slips() {
    let dz = WorldConfig::default().dead_zone.0;
    let mut w = bare(RigDynamics {
        breakaway: Some(dz + 1.0),
        ..Default::default()
    });
    let t0 = w.tool();
    glide(&mut w, dz + 0.9, 0.0, 90);
    assert_eq!(
        w.tool(),
        t0,
        "beyond the dead zone but within breakaway: stuck"
    );
    glide(&mut w, 0.2, 0.0, 20);
    // It broke away and slipped to the kinetic trail: a jump of about a millimetre.
    let trail = (w.carriage() - w.tool()).norm();
    assert!((trail - dz).abs() < 1e-6, "trail {trail}");
    assert!(w.tool().x - t0.x > 1.0);
    // Without static friction the same glide moves it at the dead zone already.
    let mut free = bare(RigDynamics::default());
    glide(&mut free, dz + 0.9, 0.0, 90);
    assert!((free.tool().x - t0.x - 0.9).abs() < 1e-6);
}

#[test]
fn a_sliding_tool_lags_by_lag_in_steady_motion_and_a_reversal_stops_it() {
    let dz = WorldConfig::default().dead_zone.0;
    let lag = 1.5;
    let mut w = bare(RigDynamics {
        lag,
        ..Default::default()
    });
    glide(&mut w, 30.0, 0.0, 900);
    let trail = (w.carriage() - w.tool()).norm();
    assert!((trail - (dz + lag)).abs() < 0.01, "trail {trail}");
    assert!(w.tool_sliding());
    // Halfway into the relaxation: after `lag` mm from breakaway the excess is 1/e of
    // its start on top of its steady value (here 0 → lag·(1 − 1/e)).
    let mut fresh = bare(RigDynamics {
        lag,
        ..Default::default()
    });
    glide(&mut fresh, dz + lag, 0.0, 200);
    let excess = (fresh.carriage() - fresh.tool()).norm() - dz;
    let expected = lag * (1.0 - (-1.0f64).exp());
    assert!((excess - expected).abs() < 0.02, "{excess} vs {expected}");
    glide(&mut w, -1.0, 0.0, 10);
    assert!(!w.tool_sliding() || (w.carriage() - w.tool()).norm() > dz);
    let held = w.tool();
    glide(&mut w, -2.0, 0.0, 20);
    assert_eq!(
        w.tool(),
        held,
        "after a reversal the carriage passes over the tool"
    );
}

#[test]
fn a_sliding_tool_overshoots_when_the_motion_ends() {
    let dz = WorldConfig::default().dead_zone.0;
    for (overshoot, lag) in [(0.0, 0.0), (0.8, 0.0), (0.8, 1.0)] {
        let mut w = bare(RigDynamics {
            overshoot,
            lag,
            ..Default::default()
        });
        for _ in 0..5 {
            w.step(Action::East, &mut rng(0));
        }
        let rest = (w.carriage() - w.tool()).norm();
        assert!((rest - (dz - overshoot)).abs() < 1e-9, "rest {rest}");
        assert!(!w.tool_sliding());
    }
}

#[test]
fn each_axis_has_its_gain() {
    let step = WorldConfig::default().step.0;
    let mut w = bare(RigDynamics {
        gain_x: 1.1,
        gain_y: 0.9,
        ..Default::default()
    });
    for a in [Action::SouthEast, Action::SouthEast] {
        w.step(a, &mut rng(0));
    }
    let t = w.tool();
    for _ in 0..6 {
        w.step(Action::SouthEast, &mut rng(0));
    }
    let d = w.tool() - t;
    assert!((d.x - 6.0 * 1.1 * step).abs() < 1e-9, "{d}");
    assert!((d.y - 6.0 * 0.9 * step).abs() < 1e-9, "{d}");
}

#[test]
fn backlash_delays_the_carriage_after_a_reversal_of_its_own_axis_only() {
    let b = 1.2;
    let mut w = bare(RigDynamics {
        backlash_x: b,
        ..Default::default()
    });
    glide(&mut w, 10.0, 0.0, 100);
    let c = w.carriage();
    assert!((w.magnet().x - c.x - b / 2.0).abs() < 1e-9);
    // Reversing x: the carriage stays for `b` mm of command, then follows.
    glide(&mut w, -(b - 0.05), 0.0, 50);
    assert_eq!(w.carriage().x, c.x);
    glide(&mut w, -0.5, 0.0, 50);
    assert!((w.carriage().x - (c.x - 0.45)).abs() < 1e-9);
    // y has no backlash: it follows at once, before and after the x reversal.
    let y = w.carriage().y;
    glide(&mut w, 0.0, 1.0, 10);
    assert!((w.carriage().y - y - 1.0).abs() < 1e-9);
    glide(&mut w, 0.0, -1.0, 10);
    assert!((w.carriage().y - y).abs() < 1e-9);
}

/// The tool pushing one ball east by one step; returns how far the ball went.
fn push_once(rig: RigDynamics, seed: u64) -> f64 {
    let c = cfg(rig);
    let reach = c.tool_radius() + c.ball_radius();
    let tool = Point::new(50.0, 50.0);
    let ball = Point::new(50.0 + reach + 0.1, 50.0);
    // The magnet one dead zone ahead of the tool: the tool slides at the first move.
    let magnet = tool + pushq_world::Vector::new(c.dead_zone.0, 0.0);
    let mut w = World::from_parts(c, magnet, tool, vec![ball]).unwrap();
    w.step(Action::East, &mut rng(seed));
    w.balls()[0].x - ball.x
}

#[test]
fn a_pushed_ball_slides_on_by_ball_slide_with_its_jitter() {
    let pushed = push_once(RigDynamics::default(), 0);
    assert!(pushed > 1.0, "the tool pushed the ball {pushed} mm");
    let slid = push_once(
        RigDynamics {
            ball_slide: 1.5,
            ..Default::default()
        },
        0,
    );
    assert!((slid - pushed - 1.5).abs() < 1e-9, "{slid} vs {pushed}");
    let slides: Vec<f64> = (0..200)
        .map(|s| {
            push_once(
                RigDynamics {
                    ball_slide: 1.5,
                    ball_slide_jitter: 0.5,
                    ..Default::default()
                },
                s,
            ) - pushed
        })
        .collect();
    let (lo, hi) = slides
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &s| {
            (l.min(s), h.max(s))
        });
    assert!(lo >= 0.75 - 1e-9 && hi <= 2.25 + 1e-9, "{lo}..{hi}");
    assert!(hi - lo > 1.2, "the jitter spreads the slides: {lo}..{hi}");
}

fn full_rig() -> RigDynamics {
    let dz = WorldConfig::default().dead_zone.0;
    RigDynamics {
        breakaway: Some(dz + 0.8),
        lag: 0.7,
        overshoot: 0.4,
        gain_x: 1.06,
        gain_y: 0.95,
        backlash_x: 0.5,
        backlash_y: 0.3,
        ball_slide: 0.8,
        ball_slide_jitter: 0.0,
    }
}

#[test]
fn a_step_as_one_call_or_as_twenty_stage_ticks_ends_alike() {
    let step = WorldConfig::default().step.0;
    let mut whole = bare(full_rig());
    let mut ticks = bare(full_rig());
    let mut r = rng(5);
    let mut worst: f64 = 0.0;
    for _ in 0..2_000 {
        let a = Action::ALL[r.random_range(0..8)];
        whole.step(a, &mut rng(0));
        let d = a.direction() * step;
        glide(&mut ticks, d.x, d.y, 20);
        ticks.settle(&mut rng(0));
        worst = worst.max((whole.tool() - ticks.tool()).norm());
        assert_eq!(whole.magnet(), ticks.magnet());
    }
    // The sub-step in which the tool breaks away differs (0.1 mm against 0.11 mm).
    assert!(worst < 0.1, "tool apart by up to {worst} mm");
    eprintln!("one call vs 20 ticks: {worst} mm");
    // And a push: the ball's end, slide included.
    let c = cfg(full_rig());
    let tool = Point::new(50.0, 50.0);
    let ball = Point::new(50.0 + c.tool_radius() + c.ball_radius() + 0.1, 50.0);
    let magnet = tool + pushq_world::Vector::new(c.dead_zone.0 + 0.8, 0.0);
    let mut one = World::from_parts(c.clone(), magnet, tool, vec![ball]).unwrap();
    let mut many = World::from_parts(c, magnet, tool, vec![ball]).unwrap();
    for _ in 0..3 {
        one.step(Action::East, &mut rng(0));
        glide(&mut many, step, 0.0, 20);
        many.settle(&mut rng(0));
    }
    assert!((one.balls()[0] - many.balls()[0]).norm() < 0.05);
}

#[test]
fn set_dynamics_changes_the_world_and_refuses_a_bad_one() {
    let mut w = bare(RigDynamics::default());
    let dz = w.config().dead_zone;
    let lagged = RigDynamics {
        lag: 1.0,
        ..Default::default()
    };
    w.set_dynamics(dz, Some(lagged)).unwrap();
    assert_eq!(w.config().rig, Some(lagged));
    let bad = RigDynamics {
        gain_x: 2.0,
        ..Default::default()
    };
    assert_eq!(
        w.set_dynamics(dz, Some(bad)).unwrap_err().field,
        "rig.gain_x"
    );
    assert_eq!(
        w.config().rig,
        Some(lagged),
        "a refused change leaves the world"
    );
}

#[test]
fn the_tool_reaches_every_edge_whatever_the_gain_and_backlash() {
    for g in [0.85, 1.15] {
        let mut w = bare(RigDynamics {
            gain_x: g,
            gain_y: g,
            backlash_x: 1.0,
            backlash_y: 1.0,
            ..Default::default()
        });
        let c = w.config().clone();
        let r = c.tool_radius();
        for (a, x, y) in [
            (Action::NorthWest, r, r),
            (Action::SouthEast, c.width.0 - r, c.height.0 - r),
        ] {
            for _ in 0..100 {
                w.step(a, &mut rng(0));
            }
            assert!((w.tool().x - x).abs() < 1e-9 && (w.tool().y - y).abs() < 1e-9);
        }
    }
}
