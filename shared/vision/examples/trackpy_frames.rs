//! The trackpy bench's 60 frames (`tests/benches/trackpy.rs`: 768 × 576, 10 balls, realistic
//! camera, seed 9, the world stepping between frames) tracked in process only, for profiling
//! and before/after timing without Python: REPEATS passes, a fresh tracker each, one OpenCV
//! thread; prints the median, p90 and mean ms/frame and the mean centre error against the
//! rendered truth (same matching as the bench).
//! `cargo run --release -p pushq-vision --example trackpy_frames -- [REPEATS]`

use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::{Action, Millimetres, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::time::Instant;

const W: usize = 768;
const H: usize = 576;
const FRAMES: usize = 60;

fn main() {
    let repeats: usize = std::env::args().nth(1).map_or(5, |s| s.parse().unwrap());
    let world_cfg = WorldConfig::default();
    let model = CameraModel::for_plane(world_cfg.width.0, world_cfg.height.0, W, H);
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let mut world = World::new(world_cfg.clone(), &mut rng).unwrap();
    let mut renderer = Renderer::new(RenderConfig::realistic());
    let layout = FrameLayout::packed(W, H);
    let mut frames = vec![0u8; FRAMES * W * H];
    let mut truth = Vec::new();
    for k in 0..FRAMES {
        let action = Action::from_index(rng.random_range(0..8)).unwrap();
        world.step(action, &mut rng);
        let scene = Scene {
            tool: Some(Disc {
                centre: world.tool(),
                radius: Millimetres(world_cfg.tool_radius()),
            }),
            balls: world.balls(),
            ball_radius: Millimetres(world_cfg.ball_radius()),
        };
        renderer
            .render(
                &model,
                &scene,
                &mut frames[k * W * H..(k + 1) * W * H],
                layout,
            )
            .unwrap();
        truth.push(
            world
                .balls()
                .iter()
                .map(|&b| model.plane_to_pixel(b))
                .collect::<Vec<_>>(),
        );
    }
    let r = world_cfg.ball_radius() / model.mm_per_px_at(Point2::new(70.0, 53.0)).x;

    opencv::core::set_num_threads(1).unwrap();
    let mut times = Vec::with_capacity(repeats * FRAMES);
    let (mut balls, mut found, mut err, mut phantoms) = (0usize, 0usize, 0f64, 0usize);
    for repeat in 0..repeats {
        let mut tracker = Tracker::new(TrackerConfig::for_world(&world_cfg), model);
        for (k, t) in truth.iter().enumerate() {
            let t0 = Instant::now();
            let result = tracker
                .track(&frames[k * W * H..(k + 1) * W * H], W, H, W)
                .unwrap();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            if repeat > 0 {
                continue;
            }
            let px: Vec<Point2<f64>> = result.balls.iter().map(|b| b.px).collect();
            for t in t {
                if t.x < r + 2.0
                    || t.y < r + 2.0
                    || t.x > W as f64 - r - 3.0
                    || t.y > H as f64 - r - 3.0
                {
                    continue;
                }
                balls += 1;
                let best = px.iter().map(|f| (f - t).norm()).fold(f64::MAX, f64::min);
                if best < r {
                    found += 1;
                    err += best;
                }
            }
            phantoms += px
                .iter()
                .filter(|f| t.iter().all(|q| (*f - q).norm() >= r))
                .count();
        }
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    times.sort_by(f64::total_cmp);
    println!(
        "{} calls: median {:.4} ms, p90 {:.4} ms, mean {mean:.4} ms; found {found}/{balls}, \
         mean error {:.5} px, {phantoms} phantoms",
        times.len(),
        times[times.len() / 2],
        times[times.len() * 9 / 10],
        err / found.max(1) as f64,
    );
}
