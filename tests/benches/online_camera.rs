//! Issue 16's long run without the pipeline's processes: the sim's realistic camera renders
//! each step, the real tracker finds the balls, and the online learner learns from what it
//! found, in one thread and in lock-step, as fast as the machine goes (≈ 3× the pipeline).
//!
//! `cargo bench -p pushq-e2e --bench online_camera -- TABLE_DIR OBJECTS FRAMES OUT_DIR`
//! starts from the table in TABLE_DIR, prints every 100 k frames the windowed reward
//! (2,500-frame windows) and the longest run of windows below half the first 100 k frames'
//! mean, and saves the final table to OUT_DIR for a frozen headless evaluation
//! (`pushq-learner train --init OUT_DIR --alpha 1e-9 …`, as in docs/performance.md).

use std::path::PathBuf;

use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_learning::{Agent, Config, Grid, OnlineConfig, OnlineLearner, SeenBall, table_file};
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::{Millimetres, World};
use rand::SeedableRng;

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let [table, objects, frames, out] = args.as_slice() else {
        eprintln!("usage: online_camera TABLE_DIR OBJECTS FRAMES OUT_DIR");
        std::process::exit(2);
    };
    let (objects, frames): (usize, u64) = (objects.parse().unwrap(), frames.parse().unwrap());
    let mut config = Config::default();
    config.world.objects = objects;
    let grid = Grid::new(config.grid, &config.world);
    let (q, mut meta) = table_file::load(&PathBuf::from(table), config.grid).unwrap();
    let mut learner = OnlineLearner::new(
        Agent::new(q, meta.agent),
        grid,
        config.reward,
        OnlineConfig::default(),
        config.world.clone(),
        2500,
        1,
    );
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    let mut world = World::new(config.world.clone(), &mut rng).unwrap();
    let (w, h) = (768, 576);
    let model = CameraModel::for_plane(config.world.width.0, config.world.height.0, w, h);
    let layout = FrameLayout::packed(w, h);
    let mut frame = vec![0u8; layout.min_len()];
    let mut renderer = Renderer::new(RenderConfig::profile("realistic").unwrap());
    let mut tracker = Tracker::new(TrackerConfig::for_world(&config.world), model);

    let start = std::time::Instant::now();
    let (mut windows, mut reference, mut low, mut longest_low, mut lost_tool) =
        (Vec::new(), None::<f64>, 0u64, 0u64, 0u64);
    let mut seen = Vec::new();
    for f in 1..=frames {
        let scene = Scene {
            tool: Some(Disc {
                centre: world.tool(),
                radius: Millimetres(config.world.tool_radius()),
            }),
            balls: world.balls(),
            ball_radius: Millimetres(config.world.ball_radius()),
        };
        renderer.render(&model, &scene, &mut frame, layout).unwrap();
        let found = tracker.track(&frame, w, h, w).unwrap();
        let Some(tool) = found.tool.as_ref().map(|t| t.mm) else {
            // As in the pipeline: no tool, no step (the command is STOP).
            learner.interrupt();
            lost_tool += 1;
            continue;
        };
        seen.clear();
        seen.extend(found.balls.iter().map(|b| SeenBall {
            id: b.id.0,
            at: Point2::new(b.mm.x, b.mm.y),
        }));
        let (action, point) = learner.observe(tool, &seen);
        world.step(action, &mut rng);
        if let Some(p) = point {
            windows.push(p.avg_reward);
            match reference {
                Some(r) if p.avg_reward < r / 2.0 => {
                    low += 1;
                    longest_low = longest_low.max(low);
                }
                Some(_) => low = 0,
                None if windows.len() == 40 => {
                    reference = Some(windows.iter().sum::<f64>() / 40.0);
                }
                None => {}
            }
        }
        if f % 100_000 == 0 {
            let last: Vec<f64> = windows.iter().rev().take(40).copied().collect();
            println!(
                "{f} frames, {:.0} s: last 100 k {:.3}, min window {:.3}, longest run below half of the first 100 k ({:.3}): {longest_low} windows, tool lost {lost_tool}",
                start.elapsed().as_secs_f64(),
                last.iter().sum::<f64>() / last.len().max(1) as f64,
                windows.iter().copied().fold(f64::MAX, f64::min),
                reference.unwrap_or(f64::NAN),
            );
        }
    }
    meta.steps += learner.steps();
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out).unwrap();
    table_file::save(&out, learner.agent().table(), &meta).unwrap();
    println!("saved {}", out.display());
}
