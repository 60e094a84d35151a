//! The tracker against the sim renderer's ground truth: centroid accuracy over random layouts,
//! no missed or phantom balls, stable identities over world steps, touching objects, calibration.

use nalgebra::{Matrix3, Point2};
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_vision::{BallId, Flags, TrackResult, Tracker, TrackerConfig};
use pushq_world::{Action, Millimetres, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const W: usize = 768;
const H: usize = 576;

struct Rig {
    cfg: WorldConfig,
    model: CameraModel,
    renderer: Renderer,
    tracker: Tracker,
    frame: Vec<u8>,
    layout: FrameLayout,
}

impl Rig {
    fn new(model: CameraModel) -> Rig {
        let cfg = WorldConfig {
            objects: 10,
            ..WorldConfig::default()
        };
        // Padded rows, as a camera driver might deliver them.
        let layout = FrameLayout {
            width: W,
            height: H,
            stride: W + 32,
        };
        Rig {
            tracker: Tracker::new(TrackerConfig::for_world(&cfg), model),
            renderer: Renderer::new(RenderConfig::default()),
            frame: vec![0; layout.min_len()],
            cfg,
            model,
            layout,
        }
    }

    fn sim() -> Rig {
        let cfg = WorldConfig::default();
        Rig::new(CameraModel::for_plane(cfg.width.0, cfg.height.0, W, H))
    }

    fn track(&mut self, tool: Point2<f64>, balls: &[Point2<f64>]) -> &TrackResult {
        let scene = Scene {
            tool: Some(Disc {
                centre: tool,
                radius: Millimetres(self.cfg.tool_radius()),
            }),
            balls,
            ball_radius: Millimetres(self.cfg.ball_radius()),
        };
        self.renderer
            .render(&self.model, &scene, &mut self.frame, self.layout)
            .unwrap();
        self.tracker
            .track(
                &self.frame,
                self.layout.width,
                self.layout.height,
                self.layout.stride,
            )
            .unwrap()
    }

    fn ball_radius_px(&self) -> f64 {
        self.cfg.ball_radius() / self.model.mm_per_px_at(Point2::new(70.0, 53.0)).x
    }

    /// Whether ball `i`'s whole disc (plus its anti-aliased rim) is inside the image.
    fn inside(&self, p: Point2<f64>) -> bool {
        let q = self.model.plane_to_pixel(p);
        let r = self.ball_radius_px() + 1.0;
        q.x - r >= 0.0 && q.y - r >= 0.0 && q.x + r <= (W - 1) as f64 && q.y + r <= (H - 1) as f64
    }
}

/// Every ball farther than a diameter + 2 px from every other ball and from the tool's rim.
fn apart(rig: &Rig, tool: Point2<f64>, balls: &[Point2<f64>]) -> bool {
    let px = |p| rig.model.plane_to_pixel(p);
    let d = 2.0 * rig.ball_radius_px() + 2.0;
    balls
        .iter()
        .enumerate()
        .all(|(i, &a)| balls[i + 1..].iter().all(|&b| (px(a) - px(b)).norm() > d))
        && balls.iter().all(|&b| {
            let gap_mm = (b - tool).norm() - rig.cfg.tool_radius() - rig.cfg.ball_radius();
            gap_mm > 2.0 * rig.model.mm_per_px_at(b).x
        })
}

fn nearest(result: &TrackResult, p: Point2<f64>) -> Option<(f64, usize)> {
    result
        .balls
        .iter()
        .enumerate()
        .map(|(k, b)| ((b.px - p).norm(), k))
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

#[test]
fn random_layouts_are_found_accurately_with_no_missed_or_phantom_balls() {
    for detect_scale in [0, 1] {
        let mut rig = Rig::sim();
        rig.tracker = Tracker::new(
            TrackerConfig {
                detect_scale,
                ..TrackerConfig::for_world(&rig.cfg)
            },
            rig.model,
        );
        random_layouts(rig, detect_scale);
    }
}

fn random_layouts(mut rig: Rig, detect_scale: usize) {
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let (mut tool_err, mut tool_n) = (0.0, 0);
    let (mut ball_err, mut ball_max, mut ball_n) = (0.0f64, 0.0f64, 0);
    let mut layouts_apart = 0;
    for _ in 0..200 {
        let world = World::new(rig.cfg.clone(), &mut rng).unwrap();
        let (tool, balls) = (world.tool(), world.balls().to_vec());
        let separated = apart(&rig, tool, &balls);
        let result = rig.track(tool, &balls).clone();
        let truth_tool = rig.model.plane_to_pixel(tool);
        let found = result.tool.expect("tool found");
        assert!(result.flags.contains(Flags::TOOL_FOUND));
        let e = (found.px - truth_tool).norm();
        assert!(e < 0.5, "tool error {e} px");
        tool_err += e;
        tool_n += 1;
        if separated {
            layouts_apart += 1;
            assert_eq!(
                result.balls.len(),
                balls.len(),
                "missed or phantom balls: {:?}",
                result.balls
            );
            assert!(!result.flags.contains(Flags::BALLS_MERGED));
        }
        for &b in &balls {
            let truth = rig.model.plane_to_pixel(b);
            let (e, k) = nearest(&result, truth).expect("some ball found");
            if separated {
                assert!(e < 1.0, "ball at {truth} matched {e} px away");
            }
            if separated && rig.inside(b) {
                assert!(!result.balls[k].flags.contains(Flags::AT_EDGE));
                ball_err += e;
                ball_max = ball_max.max(e);
                ball_n += 1;
            }
        }
    }
    let (tool_mean, ball_mean) = (tool_err / tool_n as f64, ball_err / ball_n as f64);
    eprintln!(
        "detect_scale {detect_scale}: centroid error over {tool_n} layouts ({layouts_apart} with all balls apart): tool mean {tool_mean:.4} px, \
         balls mean {ball_mean:.4} px max {ball_max:.4} px over {ball_n} balls"
    );
    assert!(layouts_apart > 100);
    assert!(tool_mean <= 0.2, "tool mean error {tool_mean}");
    assert!(ball_mean <= 0.2, "ball mean error {ball_mean}");
}

#[test]
fn identities_are_stable_over_world_steps() {
    let mut rig = Rig::sim();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut world = World::new(rig.cfg.clone(), &mut rng).unwrap();
    let mut previous: Vec<Option<BallId>> = vec![None; world.balls().len()];
    let (mut kept, mut checked, mut replaced_new) = (0, 0, 0);
    for step in 0..400 {
        // Mostly east, so balls get pushed, merged and re-placed at the right edge.
        let action = if rng.random::<f64>() < 0.5 {
            Action::East
        } else {
            Action::from_index(rng.random_range(0..8)).unwrap()
        };
        world.step(action, &mut rng);
        let (tool, balls) = (world.tool(), world.balls().to_vec());
        let separated = apart(&rig, tool, &balls);
        let result = rig.track(tool, &balls).clone();
        let mut ids = vec![None; balls.len()];
        for (i, &b) in balls.iter().enumerate() {
            if let Some((e, k)) = nearest(&result, rig.model.plane_to_pixel(b))
                && e < 1.5
            {
                ids[i] = Some(result.balls[k].id);
            }
        }
        for i in 0..balls.len() {
            if world.report().was_replaced(i) {
                if ids[i].is_some() && ids[i] != previous[i] {
                    replaced_new += 1;
                }
                assert!(
                    ids[i].is_none() || ids[i] != previous[i] || previous[i].is_none(),
                    "step {step}: re-placed ball {i} kept its id"
                );
            } else if separated && previous[i].is_some() && ids[i].is_some() {
                checked += 1;
                if ids[i] == previous[i] {
                    kept += 1;
                }
            }
        }
        if separated {
            let mut unique = ids.iter().flatten().collect::<Vec<_>>();
            unique.sort();
            unique.dedup();
            assert_eq!(
                unique.len(),
                balls.len(),
                "step {step}: ids not one per ball"
            );
        }
        previous = ids;
    }
    eprintln!(
        "ids kept {kept}/{checked} checks ({replaced_new} re-placed balls seen with new ids)"
    );
    assert!(checked > 1000);
    assert_eq!(kept, checked);
}

#[test]
fn a_ball_touching_the_tool_is_found_accurately() {
    let mut rig = Rig::sim();
    let cfg = rig.cfg.clone();
    let tool = Point2::new(60.3, 50.7);
    let d = cfg.tool_radius() + cfg.ball_radius();
    let mut worst: f64 = 0.0;
    for k in 0..8 {
        let a = k as f64 * std::f64::consts::FRAC_PI_4 + 0.1;
        let ball = tool + nalgebra::Vector2::new(a.cos(), a.sin()) * d;
        let result = rig.track(tool, &[ball, Point2::new(20.0, 20.0)]).clone();
        assert_eq!(result.balls.len(), 2);
        let (e, _) = nearest(&result, rig.model.plane_to_pixel(ball)).unwrap();
        let et = (result.tool.unwrap().px - rig.model.plane_to_pixel(tool)).norm();
        worst = worst.max(e).max(et);
        assert!(e < 0.3, "touching ball off by {e} px at angle {a}");
        assert!(et < 0.3, "tool next to a ball off by {et} px");
    }
    eprintln!("ball touching the tool: worst error {worst:.4} px");
}

#[test]
fn touching_balls_are_reported_merged_and_split() {
    let mut rig = Rig::sim();
    let d = 2.0 * rig.cfg.ball_radius();
    let a = Point2::new(40.0, 40.0);
    let b = a + nalgebra::Vector2::new(d * 0.8, d * 0.6);
    let c = Point2::new(100.0, 80.0);
    let result = rig.track(Point2::new(120.0, 20.0), &[a, b, c]).clone();
    assert!(result.flags.contains(Flags::BALLS_MERGED));
    assert_eq!(result.balls.len(), 3, "{:?}", result.balls);
    for p in [a, b] {
        let (e, k) = nearest(&result, rig.model.plane_to_pixel(p)).unwrap();
        assert!(e < 0.5, "split ball off by {e} px");
        assert!(result.balls[k].flags.contains(Flags::BALLS_MERGED));
        assert_eq!(result.balls[k].blob_count, 2);
    }
    let (_, k) = nearest(&result, rig.model.plane_to_pixel(c)).unwrap();
    assert!(!result.balls[k].flags.contains(Flags::BALLS_MERGED));
    assert_eq!(result.balls[k].blob_count, 1);
}

#[test]
fn millimetres_come_out_through_the_camera_model_also_with_a_homography() {
    let sim = Rig::sim().model;
    // The sim geometry, seen slightly rotated and in perspective.
    let tilt = Matrix3::new(0.999, -0.03, 3.0, 0.03, 0.999, -2.0, 2e-6, -3e-6, 1.0);
    let h = CameraModel::homography(tilt * sim.pixel_to_plane_matrix()).unwrap();
    for model in [sim, h] {
        let mut rig = Rig::new(model);
        let tool = Point2::new(30.2, 70.9);
        let balls = [
            Point2::new(50.5, 30.25),
            Point2::new(90.0, 60.0),
            Point2::new(110.7, 20.1),
        ];
        let result = rig.track(tool, &balls).clone();
        let t = result.tool.unwrap();
        assert!(
            (t.mm - tool).norm() < 0.04,
            "tool at {} mm, truth {tool}",
            t.mm
        );
        assert!((model.pixel_to_plane(t.px) - t.mm).norm() < 1e-9);
        for b in balls {
            let best = result
                .balls
                .iter()
                .map(|r| (r.mm - b).norm())
                .fold(f64::MAX, f64::min);
            assert!(best < 0.04, "ball {b} mm found {best} mm off");
        }
    }
}

#[test]
fn a_ball_vanishing_at_the_right_edge_and_reappearing_elsewhere_gets_a_new_id() {
    let mut rig = Rig::sim();
    let tool = Point2::new(70.0, 90.0);
    let edge = Point2::new(rig.cfg.width.0 - 1.0, 50.0);
    let other = Point2::new(30.0, 30.0);
    let first = rig.track(tool, &[edge, other]).clone();
    let edge_id = first.balls[nearest(&first, rig.model.plane_to_pixel(edge)).unwrap().1].id;
    assert!(
        first
            .balls
            .iter()
            .any(|b| b.id == edge_id && b.flags.contains(Flags::AT_EDGE))
    );
    let reappeared = Point2::new(60.0, 20.0);
    let second = rig.track(tool, &[other, reappeared]).clone();
    assert!(second.flags.contains(Flags::BALL_LOST));
    assert_eq!(second.lost, vec![edge_id]);
    let new = second.balls[nearest(&second, rig.model.plane_to_pixel(reappeared))
        .unwrap()
        .1];
    assert_ne!(new.id, edge_id);
    assert!(new.flags.contains(Flags::NEW));
    // Nor does it come back later near where it left.
    let third = rig
        .track(
            tool,
            &[other, reappeared, Point2::new(rig.cfg.width.0 - 2.0, 50.5)],
        )
        .clone();
    assert!(third.balls.iter().all(|b| b.id != edge_id));
}

#[test]
fn a_ball_pushed_off_the_right_edge_and_re_placed_gets_a_new_id() {
    let mut rig = Rig::sim();
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let w = rig.cfg.width.0;
    let start = vec![Point2::new(w - 8.0, 50.0), Point2::new(30.0, 30.0)];
    let tool = Point2::new(w - 13.0, 50.0);
    let mut world = World::from_parts(rig.cfg.clone(), tool, tool, start).unwrap();
    let first = rig.track(world.tool(), world.balls()).clone();
    let id = first.balls[nearest(&first, rig.model.plane_to_pixel(world.balls()[0]))
        .unwrap()
        .1]
        .id;
    for _ in 0..40 {
        let replaced = world.step(Action::East, &mut rng).was_replaced(0);
        let (tool, balls) = (world.tool(), world.balls().to_vec());
        let result = rig.track(tool, &balls).clone();
        let (e, k) = nearest(&result, rig.model.plane_to_pixel(balls[0])).unwrap();
        if replaced {
            assert!(e < 1.0);
            assert_ne!(result.balls[k].id, id, "re-placed ball kept its id");
            assert!(result.balls[k].flags.contains(Flags::NEW));
            return;
        }
        if rig.inside(balls[0]) {
            assert_eq!(
                result.balls[k].id, id,
                "pushed ball changed id before leaving"
            );
        }
    }
    panic!("the ball was never pushed off the plane");
}

#[test]
fn no_tool_in_view_and_empty_frames() {
    let mut rig = Rig::sim();
    let scene = Scene {
        tool: None,
        balls: &[],
        ball_radius: Millimetres(1.85),
    };
    rig.renderer
        .render(&rig.model, &scene, &mut rig.frame, rig.layout)
        .unwrap();
    let r = rig
        .tracker
        .track(&rig.frame, W, H, rig.layout.stride)
        .unwrap();
    assert!(r.tool.is_none() && r.balls.is_empty());
    assert!(!r.flags.contains(Flags::TOOL_FOUND));
    assert!(rig.tracker.track(&rig.frame[..100], W, H, W).is_err());
}
