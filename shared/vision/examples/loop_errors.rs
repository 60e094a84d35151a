//! Tracked vs true ball positions in a World driven by random actions, rendered by the
//! realistic camera: error statistics by neighbourhood and the worst cases.
//! `cargo run --release -p pushq-vision --example loop_errors -- BALLS FRAMES [SEED] [BIAS]`
//! BIAS: an action index a random policy takes half the time (default 0 = East), or 8: a
//! pusher that goes behind a random ball and pushes it 5–60 mm (west half the time), which
//! builds the clusters a learner's pushing does. `DUMP=F` writes frame F and its truth (pixel
//! centres) to /tmp/frameF.pgm / .truth (for `examples/track_pgm`); `DEBUG=1` prints the
//! policy's state every 250 frames.

use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::{Action, Millimetres, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map_or(30, |s| s.parse().unwrap());
    let frames: usize = args.get(1).map_or(2000, |s| s.parse().unwrap());
    let seed: u64 = args.get(2).map_or(1, |s| s.parse().unwrap());
    let bias: usize = args.get(3).map_or(0, |s| s.parse().unwrap());
    let cfg = WorldConfig {
        objects: n,
        ..WorldConfig::default()
    };
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut world = World::new(cfg.clone(), &mut rng).unwrap();
    let (w, h) = (768, 576);
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w, h);
    let layout = FrameLayout::packed(w, h);
    let mut frame = vec![0u8; layout.min_len()];
    let mut renderer = Renderer::new(RenderConfig::profile("realistic").unwrap());
    let mut tracker = Tracker::new(TrackerConfig::for_world(&cfg), model);
    let rb = cfg.ball_radius();
    // bins: cluster size 1 (by min gap) .. ; (sum err, count, max)
    let mut bins: std::collections::BTreeMap<String, (f64, usize, f64)> = Default::default();
    let mut worst: Vec<(f64, String)> = Vec::new();
    let mut missed = 0usize;
    let mut plan: Vec<Point2<f64>> = Vec::new();
    for f in 0..frames {
        if bias < 8 {
            let a = if rng.random::<f64>() < 0.5 {
                Action::from_index(bias).unwrap()
            } else {
                Action::from_index(rng.random_range(0..8)).unwrap()
            };
            world.step(a, &mut rng);
        } else {
            // A pusher: go behind a random ball, push it (west half the time) some way.
            if plan.is_empty() {
                let b = world.balls()[rng.random_range(0..world.balls().len())];
                let ang: f64 = if rng.random::<f64>() < 0.5 {
                    std::f64::consts::PI + rng.random_range(-0.4..0.4)
                } else {
                    rng.random_range(0.0..std::f64::consts::TAU)
                };
                let d = nalgebra::Vector2::new(ang.cos(), ang.sin());
                let back = cfg.tool_radius() + rb + 2.0 + cfg.dead_zone.0;
                plan.push(b + d * rng.random_range(5.0..60.0));
                plan.push(b - d * back);
            }
            let t = *plan.last().unwrap();
            let tr = cfg.tool_radius();
            let target = Point2::new(
                t.x.clamp(tr, cfg.width.0 - tr),
                t.y.clamp(tr, cfg.height.0 - tr),
            );
            let m = world.magnet();
            let to = target - m;
            if to.norm() <= cfg.step.0 {
                world.move_magnet_to(target, &mut rng);
                plan.pop();
            } else {
                world.move_magnet_to(m + to * (cfg.step.0 / to.norm()), &mut rng);
            }
            if world.report().replaced_count() > 0 {
                plan.clear();
            }
        }
        let balls = world.balls().to_vec();
        let tool = world.tool();
        if std::env::var("DEBUG").is_ok() && f % 250 == 0 {
            let mut g = f64::MAX;
            for i in 0..balls.len() {
                for j in i + 1..balls.len() {
                    g = g.min((balls[i] - balls[j]).norm() - 2.0 * rb);
                }
            }
            eprintln!(
                "f {f} magnet {:?} tool {:?} plan {:?} min gap {g:.3}",
                world.magnet(),
                tool,
                plan.last()
            );
        }
        let scene = Scene {
            tool: Some(Disc {
                centre: tool,
                radius: Millimetres(cfg.tool_radius()),
            }),
            balls: &balls,
            ball_radius: Millimetres(rb),
        };
        renderer.render(&model, &scene, &mut frame, layout).unwrap();
        let found = tracker.track(&frame, w, h, w).unwrap().clone();
        if std::env::var("DUMP")
            .ok()
            .and_then(|d| d.parse::<usize>().ok())
            == Some(f)
        {
            let mut out = format!("P5\n{w} {h}\n255\n").into_bytes();
            out.extend_from_slice(&frame);
            std::fs::write(format!("/tmp/frame{f}.pgm"), out).unwrap();
            let truth: Vec<String> = balls
                .iter()
                .map(|b| {
                    let p = model.plane_to_pixel(*b);
                    format!("{:.3} {:.3}", p.x, p.y)
                })
                .collect();
            std::fs::write(format!("/tmp/frame{f}.truth"), truth.join("\n")).unwrap();
        }
        // clusters: gap < 1 mm
        let m = balls.len();
        let mut comp: Vec<usize> = (0..m).collect();
        fn root(c: &mut [usize], i: usize) -> usize {
            let mut i = i;
            while c[i] != i {
                c[i] = c[c[i]];
                i = c[i];
            }
            i
        }
        for i in 0..m {
            for j in i + 1..m {
                if (balls[i] - balls[j]).norm() - 2.0 * rb < 1.0 {
                    let (a, b) = (root(&mut comp, i), root(&mut comp, j));
                    comp[a] = b;
                }
            }
        }
        for i in 0..m {
            let b = balls[i];
            let gap = balls
                .iter()
                .enumerate()
                .filter(|&(k, _)| k != i)
                .map(|(_, o)| (o - b).norm() - 2.0 * rb)
                .fold(f64::MAX, f64::min);
            let r = root(&mut comp, i);
            let size = (0..m).filter(|&k| root(&mut comp, k) == r).count();
            let wall = (b.x - rb)
                .min(b.y - rb)
                .min(cfg.width.0 - rb - b.x)
                .min(cfg.height.0 - rb - b.y);
            let tool_gap = (b - tool).norm() - rb - cfg.tool_radius();
            let near = found
                .balls
                .iter()
                .map(|t| ((t.mm - b).norm(), t))
                .min_by(|x, y| x.0.total_cmp(&y.0));
            let Some((e, t)) = near else {
                missed += 1;
                continue;
            };
            if e > 3.0 {
                missed += 1;
            }
            let key = format!(
                "cluster {:>2}{} gap {} wall {}",
                size.min(5),
                if size >= 5 { "+" } else { " " },
                if gap < 0.05 {
                    "<0.05"
                } else if gap < 0.3 {
                    "<0.3 "
                } else if gap < 1.0 {
                    "<1   "
                } else {
                    ">=1  "
                },
                if wall < 1.0 { "<1 " } else { ">=1" }
            );
            let s = bins.entry(key).or_default();
            s.0 += e;
            s.1 += 1;
            s.2 = s.2.max(e);
            if e > 0.1 {
                worst.push((
                    e,
                    format!(
                        "frame {f}: true ({:.2}, {:.2}) seen ({:.2}, {:.2}) err {e:.3} mm; cluster {size}, gap {gap:.3}, wall {wall:.2}, tool gap {tool_gap:.1}, flags {:?} blob {} replaced {}",
                        b.x,
                        b.y,
                        t.mm.x,
                        t.mm.y,
                        t.flags,
                        t.blob_count,
                        world.report().was_replaced(i)
                    ) + &format!(
                        "\n    true near: {:?}\n    seen near: {:?}, tool ({:.2}, {:.2}) seen {:?}",
                        balls.iter().filter(|o| (*o - b).norm() < 9.0).map(|o| (format!("{:.2}", o.x), format!("{:.2}", o.y))).collect::<Vec<_>>(),
                        found.balls.iter().filter(|o| (o.mm - b).norm() < 9.0).map(|o| (format!("{:.2}", o.mm.x), format!("{:.2}", o.mm.y), o.blob_count, o.id.0)).collect::<Vec<_>>(),
                        tool.x, tool.y, found.tool.map(|t| (format!("{:.2}", t.mm.x), format!("{:.2}", t.mm.y)))
                    ),
                ));
            }
        }
    }
    println!("bin: mean err mm, count, max");
    for (k, (s, c, mx)) in &bins {
        println!("{k}: {:.4} {c} {:.3}", s / *c as f64, mx);
    }
    println!("missed/far {missed}");
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    println!("{} cases > 0.1 mm; worst:", worst.len());
    for (_, s) in worst.iter().take(40) {
        println!("{s}");
    }
}
