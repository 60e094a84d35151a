//! Tracker time per frame on frames of the realistic camera model at three camera sizes with 10
//! and 50 balls, with OpenCV on one thread (and at 768 × 576 with three balls touching the tool),
//! and on its default thread count; plus findContours vs connectedComponentsWithStats on the same
//! ball mask, the choice the tracker's blob stage rests on. Ends with one summary table (median
//! and p99 of single calls, measured again in the same run) and the goal: ≤ 0.5 ms per frame at
//! 768 × 576 with 10 balls on the tracker's default single OpenCV thread.
//! `cargo bench -p pushq-vision --bench track`

use criterion::{Criterion, criterion_group};
use opencv::core::{Mat, Point, Vector};
use opencv::imgproc;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::{Millimetres, World, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use std::hint::black_box;
use std::time::Instant;

const SIZES: [(usize, usize); 3] = [(640, 480), (768, 576), (1280, 1024)];
const BALLS: [usize; 2] = [10, 50];
/// Issue 5's goal for the tracker at the paper's camera size with N = 10.
const GOAL_MS: f64 = 0.5;

fn frame(w: usize, h: usize, n: usize) -> (WorldConfig, CameraModel, Vec<u8>) {
    let cfg = WorldConfig {
        objects: n,
        ..WorldConfig::default()
    };
    let world = World::new(cfg.clone(), &mut Pcg64Mcg::seed_from_u64(1)).unwrap();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w, h);
    let scene = Scene {
        tool: Some(Disc {
            centre: world.tool(),
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: world.balls(),
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    let mut frame = vec![0; w * h];
    Renderer::new(RenderConfig::realistic())
        .render(&model, &scene, &mut frame, FrameLayout::packed(w, h))
        .unwrap();
    (cfg, model, frame)
}

/// A 768 × 576 frame of the realistic camera with the tool at the plane's centre, three balls
/// touching it 120° apart and seven free balls: what the tracker does for the balls it pushes.
fn touching_frame() -> (WorldConfig, CameraModel, Vec<u8>) {
    let (w, h) = (768, 576);
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w, h);
    let tool = nalgebra::Point2::new(cfg.width.0 / 2.0, cfg.height.0 / 2.0);
    let d = cfg.tool_radius() + cfg.ball_radius();
    let mut balls: Vec<_> = [30.0f64, 150.0, 270.0]
        .iter()
        .map(|a| tool + nalgebra::Vector2::new(a.to_radians().cos(), a.to_radians().sin()) * d)
        .collect();
    balls.extend((0..7).map(|k| nalgebra::Point2::new(12.0 + 19.0 * f64::from(k), 12.0)));
    let scene = Scene {
        tool: Some(Disc {
            centre: tool,
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: &balls,
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    let mut frame = vec![0; w * h];
    Renderer::new(RenderConfig::realistic())
        .render(&model, &scene, &mut frame, FrameLayout::packed(w, h))
        .unwrap();
    (cfg, model, frame)
}

fn track(c: &mut Criterion) {
    let default_threads = opencv::core::get_num_threads().unwrap();
    for threads in [1, default_threads] {
        opencv::core::set_num_threads(threads).unwrap();
        for &(w, h) in &SIZES {
            for n in BALLS {
                let (cfg, model, frame) = frame(w, h, n);
                let mut tracker = Tracker::new(TrackerConfig::for_world(&cfg), model);
                assert_eq!(tracker.track(&frame, w, h, w).unwrap().balls.len(), n);
                c.bench_function(
                    &format!("track {w}x{h} {n} balls, {threads} OpenCV threads"),
                    |b| {
                        b.iter(|| {
                            tracker
                                .track(black_box(&frame), w, h, w)
                                .unwrap()
                                .balls
                                .len()
                        })
                    },
                );
            }
        }
    }
    opencv::core::set_num_threads(1).unwrap();
    let (cfg, model, frame) = touching_frame();
    let mut tracker = Tracker::new(TrackerConfig::for_world(&cfg), model);
    assert_eq!(
        tracker.track(&frame, 768, 576, 768).unwrap().balls.len(),
        10
    );
    c.bench_function(
        "track 768x576 10 balls, 3 touching the tool, 1 OpenCV threads",
        |b| {
            b.iter(|| {
                tracker
                    .track(black_box(&frame), 768, 576, 768)
                    .unwrap()
                    .balls
                    .len()
            })
        },
    );
    opencv::core::set_num_threads(default_threads).unwrap();
}

fn blob_stage(c: &mut Criterion) {
    opencv::core::set_num_threads(1).unwrap();
    let (w, h) = (768, 576);
    let (_, _, frame) = frame(w, h, 10);
    let src = Mat::new_rows_cols_with_data(h as i32, w as i32, &frame).unwrap();
    let mut mask = Mat::default();
    imgproc::threshold(&src, &mut mask, 160.0, 255.0, imgproc::THRESH_BINARY).unwrap();
    let mut contours = Vector::<Vector<Point>>::new();
    c.bench_function("768x576 threshold only", |b| {
        b.iter(|| {
            imgproc::threshold(&src, &mut mask, 160.0, 255.0, imgproc::THRESH_BINARY).unwrap()
        })
    });
    c.bench_function("768x576 findContours external", |b| {
        b.iter(|| {
            imgproc::find_contours(
                &mask,
                &mut contours,
                imgproc::RETR_EXTERNAL,
                imgproc::CHAIN_APPROX_SIMPLE,
                Point::default(),
            )
            .unwrap();
            contours.len()
        })
    });
    let (mut labels, mut stats, mut centroids) = (Mat::default(), Mat::default(), Mat::default());
    c.bench_function("768x576 connectedComponentsWithStats BBDT", |b| {
        b.iter(|| {
            imgproc::connected_components_with_stats_with_algorithm(
                &mask,
                &mut labels,
                &mut stats,
                &mut centroids,
                8,
                opencv::core::CV_32S,
                imgproc::CCL_BBDT,
            )
            .unwrap()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(std::time::Duration::from_secs(2));
    targets = track, blob_stage
}
/// Median and p99 of `calls` single tracker calls, in milliseconds.
fn time_calls(
    (cfg, model, frame): (WorldConfig, CameraModel, Vec<u8>),
    w: usize,
    h: usize,
    calls: usize,
) -> (f64, f64) {
    let mut tracker = Tracker::new(TrackerConfig::for_world(&cfg), model);
    for _ in 0..50 {
        black_box(
            tracker
                .track(black_box(&frame), w, h, w)
                .unwrap()
                .balls
                .len(),
        );
    }
    let mut ms: Vec<f64> = (0..calls)
        .map(|_| {
            let t = Instant::now();
            black_box(
                tracker
                    .track(black_box(&frame), w, h, w)
                    .unwrap()
                    .balls
                    .len(),
            );
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    (ms[calls / 2], ms[calls * 99 / 100])
}

fn summary(default_threads: i32) {
    println!();
    println!("tracker time per frame, ms (median / p99 of 400 single calls, same run)");
    println!(
        "{:<11} {:>5} {:>17} {:>17}",
        "frame",
        "balls",
        "1 OpenCV thread",
        format!("{default_threads} OpenCV threads")
    );
    let mut goal = None;
    for &(w, h) in &SIZES {
        for n in BALLS {
            let mut cells = Vec::new();
            for threads in [1, default_threads] {
                opencv::core::set_num_threads(threads).unwrap();
                let (p50, p99) = time_calls(frame(w, h, n), w, h, 400);
                if threads == 1 && (w, h, n) == (768, 576, 10) {
                    goal = Some(p50);
                }
                cells.push(format!("{p50:.3} / {p99:.3}"));
            }
            println!(
                "{:<11} {n:>5} {:>17} {:>17}",
                format!("{w}x{h}"),
                cells[0],
                cells[1]
            );
        }
    }
    opencv::core::set_num_threads(1).unwrap();
    let (p50, p99) = time_calls(touching_frame(), 768, 576, 400);
    println!(
        "{:<11} {:>5} {:>17}   (3 of them touching the tool)",
        "768x576",
        10,
        format!("{p50:.3} / {p99:.3}")
    );
    opencv::core::set_num_threads(default_threads).unwrap();
    let goal = goal.unwrap();
    println!(
        "goal: 768x576, 10 balls, 1 thread, median {goal:.3} ms <= {GOAL_MS} ms: {}",
        if goal <= GOAL_MS { "PASS" } else { "FAIL" }
    );
}

fn main() {
    // Before the benches: the blob-stage bench leaves OpenCV on one thread.
    let default_threads = opencv::core::get_num_threads().unwrap();
    // What criterion_main! expands to, plus the summary table.
    benches();
    Criterion::default().configure_from_args().final_summary();
    summary(default_threads);
}
