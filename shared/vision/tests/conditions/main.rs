//! The tracker with default settings and only the calibration, on frames of the realistic
//! camera model over the condition range of issue 9: gradient up to ±10 % in any direction,
//! vignetting up to 35 %, blur 0.8–2 px, noise σ 2–10 grey levels, background 100–170, gamma
//! 0.8–1.2, 640 × 480 to 1280 × 1024, 10 / 30 / 60 balls, touching balls. Each test draws its
//! conditions from a seed it prints: a fixed one by default, so that CI is repeatable;
//! `PUSHQ_SEED=random` draws a new one, `PUSHQ_SEED=N` replays one. The slide's static texture
//! and the sensor's fixed-pattern noise are drawn up to 0.5 % here: above that they are
//! structure at the balls' rims that no single-frame estimate can tell from a ball's edge, and
//! the test with an empty-slide reference frame covers them (up to 1.5 % and 1 %).

mod contact;

use nalgebra::{Point2, Vector2};
use pushq_camera::{CameraModel, Disc, FrameLayout, Grey, RenderConfig, Renderer, Scene};
use pushq_vision::{BallId, Flags, Reference, TrackResult, Tracker, TrackerConfig};
use pushq_world::{Action, Millimetres, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const SIZES: [(usize, usize); 4] = [(640, 480), (768, 576), (1024, 768), (1280, 1024)];
const BALLS: [usize; 3] = [10, 30, 60];

/// A seed these tests passed with (15:36 UTC, 2026-12-17).
const CI_SEED: u64 = 1_797_521_784_647_769_453;

fn seed(test: &str) -> u64 {
    let seed = match std::env::var("PUSHQ_SEED").ok().as_deref() {
        None => CI_SEED,
        Some("random") => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(1),
        Some(s) => s.parse().expect("PUSHQ_SEED: a number or \"random\""),
    };
    eprintln!("{test}: seed {seed} (replay with PUSHQ_SEED={seed})");
    seed
}

/// One camera condition drawn from the documented range.
fn condition(rng: &mut Pcg64Mcg) -> RenderConfig {
    let background = rng.random_range(100..=170u8);
    let sigma = rng.random_range(2.0..=10.0f64);
    // Split σ² between read and shot noise at random.
    let share = rng.random_range(0.0..=1.0f64);
    let ball = (f64::from(background) * rng.random_range(1.4..=1.6)).min(250.0);
    let tool = f64::from(background) * rng.random_range(0.2..=0.35);
    RenderConfig {
        background: Grey(background),
        ball: Grey(ball as u8),
        tool: Grey(tool as u8),
        noise: 0,
        seed: rng.random(),
        gradient: rng.random_range(0.0..=0.10),
        gradient_angle_deg: rng.random_range(0.0..360.0),
        vignetting: rng.random_range(0.0..=0.35),
        blur_px: rng.random_range(0.8..=2.0),
        read_noise: sigma * share.sqrt(),
        shot_noise: sigma * (1.0 - share).sqrt(),
        gamma: rng.random_range(0.8..=1.2),
        fixed_pattern: rng.random_range(0.0..=0.005),
        drift: rng.random_range(0.0..=0.03),
        drift_frames: 100.0,
        flicker: rng.random_range(0.0..=0.01),
        texture: rng.random_range(0.0..=0.005),
    }
}

fn describe(c: &RenderConfig, w: usize, h: usize, n: usize) -> String {
    format!(
        "{w}x{h} {n} balls, bg {} ball {} tool {}, gradient {:.3} at {:.0}°, vignetting {:.2}, \
         blur {:.2} px, noise σ {:.1} (read {:.1}, shot {:.1}), gamma {:.2}, fpn {:.3}, \
         drift {:.3}, flicker {:.3}, texture {:.3}",
        c.background.0,
        c.ball.0,
        c.tool.0,
        c.gradient,
        c.gradient_angle_deg,
        c.vignetting,
        c.blur_px,
        c.noise_sigma(f64::from(c.background.0)),
        c.read_noise,
        c.shot_noise,
        c.gamma,
        c.fixed_pattern,
        c.drift,
        c.flicker,
        c.texture
    )
}

struct Rig {
    world: WorldConfig,
    model: CameraModel,
    layout: FrameLayout,
    camera: RenderConfig,
    renderer: Renderer,
    tracker: Tracker,
    frame: Vec<u8>,
}

impl Rig {
    fn new(camera: RenderConfig, w: usize, h: usize, n: usize) -> Rig {
        let world = WorldConfig {
            objects: n,
            ..WorldConfig::default()
        };
        let model = CameraModel::for_plane(world.width.0, world.height.0, w, h);
        let layout = FrameLayout::packed(w, h);
        Rig {
            tracker: Tracker::new(TrackerConfig::for_world(&world), model),
            renderer: Renderer::new(camera),
            frame: vec![0; layout.min_len()],
            world,
            model,
            layout,
            camera,
        }
    }

    fn track(&mut self, tool: Option<Point2<f64>>, balls: &[Point2<f64>]) -> TrackResult {
        let scene = Scene {
            tool: tool.map(|centre| Disc {
                centre,
                radius: Millimetres(self.world.tool_radius()),
            }),
            balls,
            ball_radius: Millimetres(self.world.ball_radius()),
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
            .clone()
    }

    /// Gives the tracker an empty-slide reference: the mean of 16 frames without objects.
    fn use_reference(&mut self) {
        let (w, h) = (self.layout.width, self.layout.height);
        let mut sum = vec![0f32; w * h];
        for _ in 0..16 {
            let scene = Scene {
                tool: None,
                balls: &[],
                ball_radius: Millimetres(self.world.ball_radius()),
            };
            self.renderer
                .render(&self.model, &scene, &mut self.frame, self.layout)
                .unwrap();
            for (s, &v) in sum.iter_mut().zip(&self.frame) {
                *s += f32::from(v) / 16.0;
            }
        }
        self.tracker.set_reference(Reference::new(w, h, sum));
    }

    fn radius_px(&self) -> f64 {
        self.world.ball_radius() / self.model.mm_per_px_at(Point2::new(70.0, 53.0)).x
    }

    /// Whole disc inside the image, with a pixel to spare.
    fn inside(&self, p: Point2<f64>) -> bool {
        let q = self.model.plane_to_pixel(p);
        let r = self.radius_px() + 1.0 + 3.0 * self.camera.blur_px;
        let (w, h) = (self.layout.width as f64, self.layout.height as f64);
        q.x >= r && q.y >= r && q.x <= w - 1.0 - r && q.y <= h - 1.0 - r
    }

    /// The Cramér–Rao bound on the mean centre error (px) of a ball: the Fisher information of
    /// the noise-free image's derivative along x and y under the camera's noise (plus 8-bit
    /// quantisation), averaged over positions spread over the image, as the mean norm
    /// √(π/2)·σ of an efficient estimator's 2-D error.
    fn cramer_rao_floor(&self) -> f64 {
        let quiet = RenderConfig {
            read_noise: 0.0,
            shot_noise: 0.0,
            noise: 0,
            flicker: 0.0,
            drift: 0.0,
            ..self.camera
        };
        let (w, h) = (self.layout.width, self.layout.height);
        let plane = (self.world.width.0, self.world.height.0);
        let spots: Vec<Point2<f64>> = (0..4)
            .flat_map(|i| {
                (0..3).map(move |j| {
                    Point2::new(
                        plane.0 * (0.12 + 0.25 * f64::from(i)),
                        plane.1 * (0.17 + 0.33 * f64::from(j)),
                    )
                })
            })
            .collect();
        let delta = 0.05 * self.model.mm_per_px_at(spots[0]).x;
        let render = |shift: Vector2<f64>| {
            let balls: Vec<Point2<f64>> = spots.iter().map(|p| p + shift).collect();
            let mut f = vec![0u8; w * h];
            let mut lin = vec![0f64; w * h];
            // Average of many renders with tiny random offsets would be smoother; instead
            // render at 16 sub-shifts so 8-bit rounding averages out of the derivative.
            for k in 0..16 {
                let jitter = Vector2::new(f64::from(k) * 1e-3, 0.0);
                let b2: Vec<Point2<f64>> = balls.iter().map(|p| p + jitter).collect();
                let scene = Scene {
                    tool: None,
                    balls: &b2,
                    ball_radius: Millimetres(self.world.ball_radius()),
                };
                Renderer::new(RenderConfig {
                    read_noise: 0.7,
                    seed: self.camera.seed,
                    ..quiet
                })
                .render(&self.model, &scene, &mut f, FrameLayout::packed(w, h))
                .unwrap();
                for (a, &v) in lin.iter_mut().zip(&f) {
                    *a += f64::from(v) / 16.0;
                }
            }
            lin
        };
        let mut floors = Vec::new();
        let mm_per_px = self.model.mm_per_px_at(spots[0]);
        let mut info = vec![[0.0f64; 2]; spots.len()];
        for (axis, d) in [Vector2::new(delta, 0.0), Vector2::new(0.0, delta)]
            .into_iter()
            .enumerate()
        {
            let (plus, minus) = (render(d), render(-d));
            let step_px = 2.0 * d.norm() / if axis == 0 { mm_per_px.x } else { mm_per_px.y };
            for (s, p) in spots.iter().enumerate() {
                let c = self.model.plane_to_pixel(*p);
                let reach = (self.radius_px() + 4.0 * self.camera.blur_px + 3.0) as i64;
                for j in (c.y as i64 - reach).max(0)..=(c.y as i64 + reach).min(h as i64 - 1) {
                    for i in (c.x as i64 - reach).max(0)..=(c.x as i64 + reach).min(w as i64 - 1) {
                        let k = j as usize * w + i as usize;
                        let mu = (plus[k] + minus[k]) / 2.0;
                        let slope = (plus[k] - minus[k]) / step_px;
                        let var = self.camera.noise_sigma(mu).powi(2) + 1.0 / 12.0;
                        info[s][axis] += slope * slope / var;
                    }
                }
            }
        }
        for i in info {
            let sx = 1.0 / i[0].sqrt();
            let sy = 1.0 / i[1].sqrt();
            floors.push((std::f64::consts::PI / 2.0).sqrt() * ((sx * sx + sy * sy) / 2.0).sqrt());
        }
        floors.iter().sum::<f64>() / floors.len() as f64
    }
}

fn nearest(result: &TrackResult, p: Point2<f64>) -> Option<(f64, usize)> {
    result
        .balls
        .iter()
        .enumerate()
        .map(|(k, b)| ((b.px - p).norm(), k))
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

#[derive(Default)]
struct Tally {
    frames: usize,
    tool_found: usize,
    tool_wrong: usize,
    free: usize,
    missed: usize,
    phantoms: usize,
    switches: usize,
    err: f64,
    radial: f64,
}

/// Runs `frames` world steps under one condition; returns the tally.
fn run_condition(rig: &mut Rig, rng: &mut Pcg64Mcg, frames: usize) -> Tally {
    let mut world = World::new(rig.world.clone(), rng).unwrap();
    let mut t = Tally::default();
    let mut previous: Vec<Option<BallId>> = vec![None; world.balls().len()];
    let (w, h) = (rig.layout.width as f64, rig.layout.height as f64);
    let centre = Point2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let gap = 1.0; // mm: "free" balls are at least this far from any other object
    for _ in 0..frames {
        let action = if rng.random::<f64>() < 0.5 {
            Action::East
        } else {
            Action::from_index(rng.random_range(0..8)).unwrap()
        };
        world.step(action, rng);
        let (tool, balls) = (world.tool(), world.balls().to_vec());
        let result = rig.track(Some(tool), &balls);
        t.frames += 1;
        let truth_tool = rig.model.plane_to_pixel(tool);
        if let Some(found) = result.tool {
            t.tool_found += 1;
            if (found.px - truth_tool).norm() > 1.0 {
                t.tool_wrong += 1;
            }
        }
        let rb = rig.world.ball_radius();
        let free: Vec<bool> = balls
            .iter()
            .enumerate()
            .map(|(i, &b)| {
                rig.inside(b)
                    && (b - tool).norm() >= rig.world.tool_radius() + rb + gap
                    && balls
                        .iter()
                        .enumerate()
                        .all(|(k, &o)| k == i || (o - b).norm() >= 2.0 * rb + gap)
            })
            .collect();
        let mut ids = vec![None; balls.len()];
        for (i, &b) in balls.iter().enumerate() {
            let p = rig.model.plane_to_pixel(b);
            let hit = nearest(&result, p).filter(|&(e, _)| e < 1.0);
            if let Some((_, k)) = hit {
                ids[i] = Some(result.balls[k].id);
            }
            if !free[i] {
                continue;
            }
            t.free += 1;
            match hit {
                None => t.missed += 1,
                Some((e, k)) => {
                    let d = result.balls[k].px - p;
                    t.err += e;
                    let towards = centre - p;
                    if towards.norm() > 1.0 {
                        t.radial += d.dot(&towards.normalize());
                    }
                    if !world.report().was_replaced(i)
                        && previous[i].is_some()
                        && previous[i] != ids[i]
                    {
                        t.switches += 1;
                    }
                }
            }
        }
        // A phantom: a tracked ball far from every true ball.
        let r_px = rig.radius_px();
        for b in &result.balls {
            let close = balls
                .iter()
                .any(|&p| (rig.model.plane_to_pixel(p) - b.px).norm() < r_px);
            if !close {
                t.phantoms += 1;
            }
        }
        previous = ids;
    }
    t
}

#[test]
fn free_balls_and_the_tool_over_random_conditions() {
    free_balls("free_balls_and_the_tool", 9, false);
}

#[test]
fn free_balls_on_textured_slides_with_a_reference_frame() {
    free_balls("reference_frame", 4, true);
}

/// `cases` random conditions; with `reference`, on slides with texture 0.5–1.5 % and
/// fixed-pattern noise 0.5–1 %, tracked against an empty-slide reference frame.
fn free_balls(test: &str, cases: usize, reference: bool) {
    let mut rng = Pcg64Mcg::seed_from_u64(seed(test));
    let mut worst_ratio: f64 = 0.0;
    for case in 0..cases {
        let (w, h) = SIZES[rng.random_range(0..SIZES.len())];
        let n = BALLS[case % BALLS.len()];
        let mut camera = condition(&mut rng);
        if reference {
            camera.texture = rng.random_range(0.005..=0.015);
            camera.fixed_pattern = rng.random_range(0.005..=0.01);
        }
        let mut rig = Rig::new(camera, w, h, n);
        if reference {
            rig.use_reference();
        }
        let floor = rig.cramer_rao_floor();
        let t = run_condition(&mut rig, &mut rng, 40);
        let mean = t.err / (t.free - t.missed).max(1) as f64;
        let radial = t.radial / (t.free - t.missed).max(1) as f64;
        let tool_rate = t.tool_found as f64 / t.frames as f64;
        eprintln!(
            "case {case}: {}\n  tool {:.1} % ({} wrong), free balls {} (missed {}, phantoms {}, \
             id switches {}), mean error {mean:.4} px vs Cramér–Rao floor {floor:.4} px \
             ({:.2}×), radial bias {radial:+.4} px",
            describe(&camera, w, h, n),
            100.0 * tool_rate,
            t.tool_wrong,
            t.free,
            t.missed,
            t.phantoms,
            t.switches,
            mean / floor
        );
        worst_ratio = worst_ratio.max(mean / floor);
        assert!(tool_rate >= 0.995, "case {case}: tool found in {tool_rate}");
        assert_eq!(t.tool_wrong, 0, "case {case}: tool placed wrong");
        assert!(t.free > 100, "case {case}: too few free balls ({})", t.free);
        assert_eq!(t.missed, 0, "case {case}: free balls missed");
        assert_eq!(t.phantoms, 0, "case {case}: phantom balls");
        assert_eq!(t.switches, 0, "case {case}: identity switches");
        assert!(
            mean <= 2.0 * floor,
            "case {case}: mean error {mean} px > 2 × floor {floor} px"
        );
        assert!(radial.abs() <= 0.02, "case {case}: radial bias {radial} px");
    }
    eprintln!("worst mean error / floor: {worst_ratio:.2}");
}

#[test]
fn touching_balls_over_random_conditions() {
    let mut rng = Pcg64Mcg::seed_from_u64(seed("touching_balls"));
    for case in 0..6 {
        let (w, h) = SIZES[rng.random_range(0..SIZES.len())];
        let camera = condition(&mut rng);
        let mut rig = Rig::new(camera, w, h, 10);
        let d = 2.0 * rig.world.ball_radius();
        let (mut found, mut total, mut err) = (0, 0, 0.0);
        for _ in 0..20 {
            // Five touching pairs on a grid, random orientations, plus the tool.
            let mut balls = Vec::new();
            for k in 0..5 {
                let a = Point2::new(20.0 + 25.0 * f64::from(k), rng.random_range(20.0..80.0));
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                balls.push(a);
                balls.push(a + Vector2::new(angle.cos(), angle.sin()) * d);
            }
            let tool = Point2::new(rng.random_range(10.0..130.0), 97.0);
            let result = rig.track(Some(tool), &balls);
            for &b in &balls {
                total += 1;
                if let Some((e, _)) = nearest(&result, rig.model.plane_to_pixel(b))
                    && e < 1.0
                {
                    found += 1;
                    err += e;
                }
            }
        }
        let rate = f64::from(found) / f64::from(total);
        let mean = err / f64::from(found.max(1));
        eprintln!(
            "case {case}: {}\n  touching: found {:.1} % of {total}, mean error {mean:.4} px",
            describe(&camera, w, h, 10),
            100.0 * rate
        );
        assert!(rate >= 0.95, "case {case}: found {rate}");
        assert!(mean <= 0.3, "case {case}: mean error {mean} px");
    }
}

#[test]
fn a_frame_without_the_tool_is_flagged_not_filled_with_a_corner() {
    let mut rng = Pcg64Mcg::seed_from_u64(seed("no_tool"));
    for _ in 0..6 {
        let (w, h) = SIZES[rng.random_range(0..SIZES.len())];
        let camera = RenderConfig {
            vignetting: 0.35,
            ..condition(&mut rng)
        };
        let mut rig = Rig::new(camera, w, h, 10);
        let world = World::new(rig.world.clone(), &mut rng).unwrap();
        let result = rig.track(None, world.balls());
        assert!(
            result.tool.is_none(),
            "{}: {:?}",
            describe(&camera, w, h, 10),
            result.tool
        );
        assert!(!result.flags.contains(Flags::TOOL_FOUND));
    }
}

/// Balls in clusters of `sizes` balls, each ball 0–1 mm (gap drawn uniformly) from one
/// already placed, none overlapping; the first ball of every other cluster 0–1 mm from a wall,
/// clusters more than a millimetre (and four ball radii) apart.
fn clusters(rng: &mut Pcg64Mcg, world: &WorldConfig, sizes: &[usize]) -> Vec<Point2<f64>> {
    let r = world.ball_radius();
    let (pw, ph) = (world.width.0, world.height.0);
    let mut balls: Vec<Point2<f64>> = Vec::new();
    let on_plane = |p: Point2<f64>| p.x >= r && p.y >= r && p.x <= pw - r && p.y <= ph - r;
    let clear = |balls: &[Point2<f64>], p: Point2<f64>, gap: f64| {
        balls.iter().all(|b| (b - p).norm() >= 2.0 * r + gap)
    };
    for (c, &size) in sizes.iter().enumerate() {
        'cluster: for _ in 0..100 {
            let wall = r + rng.random_range(0.0..=1.0);
            let mut p = Point2::new(rng.random_range(r..pw - r), rng.random_range(r..ph - r));
            if c % 2 == 0 {
                match rng.random_range(0..4) {
                    0 => p.x = wall,
                    1 => p.x = pw - wall,
                    2 => p.y = wall,
                    _ => p.y = ph - wall,
                }
            }
            if !on_plane(p) || !clear(&balls, p, 1.0 + 4.0 * r) {
                continue;
            }
            let mut mine = vec![p];
            while mine.len() < size {
                let placed = (0..200).find_map(|_| {
                    let from = mine[rng.random_range(0..mine.len())];
                    let angle = rng.random_range(0.0..std::f64::consts::TAU);
                    let q = from
                        + Vector2::new(angle.cos(), angle.sin())
                            * (2.0 * r + rng.random_range(0.0..=1.0));
                    (on_plane(q) && clear(&mine, q, 0.0) && clear(&balls, q, 1.0)).then_some(q)
                });
                match placed {
                    Some(q) => mine.push(q),
                    None => continue 'cluster,
                }
            }
            balls.extend(mine);
            break;
        }
    }
    balls
}

/// Issue 9's closed-loop failure: resting balls in clusters were found 0.3–2 mm off (measured
/// with `examples/loop_errors`: 624 of 900 k ball positions over 0.1 mm, up to 2.8 mm, in
/// 30 k frames of 30 balls; none after the fix). The band the free-ball (≥ 1 mm apart) and
/// touching-pair tests miss: pairs and clusters of 3–5 balls with gaps of 0–1 mm, half of
/// them 0–1 mm from a wall, the tool 0–1 mm beside one cluster, a new layout every frame (as
/// when balls are put back). Bounds, per condition: the touching-ball test's (issue 9: mean
/// error ≤ 0.3 px), with "found" made strict, within 1 px (0.11–0.22 mm, a third of a learner
/// grid cell or less), for ≥ 98 % of the balls instead of 95 %; and on the loop's own camera
/// (the realistic profile at 768 × 576) every ball within 1 px. The 2 % allowed are the
/// hardest corner of the range (640 × 480, blur ≈ 1.8 px on an 8.4 px radius, noise σ ≈ 9):
/// blur fills 0–1 mm gaps there, and a cluster's area at half contrast can round to one ball
/// more or less.
#[test]
fn clusters_and_near_neighbours_by_walls_over_random_conditions() {
    let mut rng = Pcg64Mcg::seed_from_u64(seed("clusters"));
    let cases = 6;
    for case in 0..=cases {
        let loop_camera = case == cases;
        let ((w, h), camera) = if loop_camera {
            ((768, 576), RenderConfig::realistic())
        } else {
            (SIZES[rng.random_range(0..SIZES.len())], condition(&mut rng))
        };
        let mut rig = Rig::new(camera, w, h, 10);
        let (mut found, mut total, mut err, mut max): (usize, usize, f64, f64) = (0, 0, 0.0, 0.0);
        let mut worst = String::new();
        for frame in 0..20 {
            let balls = clusters(&mut rng, &rig.world, &[2, 3, 3, 4, 5, 3]);
            // The tool 0–1 mm from the first cluster's first ball.
            let (tr, rt) = (
                rig.world.tool_radius(),
                rig.world.tool_radius() + rig.world.ball_radius(),
            );
            let tool = (0..100)
                .map(|_| {
                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                    balls[0] + Vector2::new(a.cos(), a.sin()) * (rt + rng.random_range(0.0..=1.0))
                })
                .find(|t| {
                    t.x >= tr
                        && t.y >= tr
                        && t.x <= rig.world.width.0 - tr
                        && t.y <= rig.world.height.0 - tr
                        && balls.iter().all(|b| (b - t).norm() >= rt)
                });
            let result = rig.track(tool, &balls);
            for &b in &balls {
                total += 1;
                let e =
                    nearest(&result, rig.model.plane_to_pixel(b)).map_or(f64::INFINITY, |n| n.0);
                if e < 1.0 {
                    found += 1;
                    err += e;
                }
                if e > max {
                    max = e;
                    worst = format!("frame {frame}, ball at ({:.2}, {:.2}) mm", b.x, b.y);
                }
            }
        }
        let rate = found as f64 / total as f64;
        let mean = err / found.max(1) as f64;
        eprintln!(
            "case {case}{}: {}\n  clusters: {:.1} % of {total} within 1 px, mean error {mean:.4} px, \
             max {max:.3} px ({worst})",
            if loop_camera {
                " (the loop's camera)"
            } else {
                ""
            },
            describe(&camera, w, h, 10),
            100.0 * rate
        );
        if loop_camera {
            assert_eq!(found, total, "the loop's camera: {max} px off at {worst}");
        } else {
            assert!(rate >= 0.98, "case {case}: {rate} within 1 px");
        }
        assert!(mean <= 0.3, "case {case}: mean error {mean} px");
    }
}
