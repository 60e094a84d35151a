//! Tracker time per frame at three camera sizes with 10 and 50 balls, with OpenCV on one thread
//! and on its default thread count; plus findContours vs connectedComponentsWithStats on the same
//! ball mask, the choice the tracker's blob stage rests on.

use criterion::{Criterion, criterion_group, criterion_main};
use opencv::core::{Mat, Point, Vector};
use opencv::imgproc;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::{Millimetres, World, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use std::hint::black_box;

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
    Renderer::new(RenderConfig::default())
        .render(&model, &scene, &mut frame, FrameLayout::packed(w, h))
        .unwrap();
    (cfg, model, frame)
}

fn track(c: &mut Criterion) {
    let default_threads = opencv::core::get_num_threads().unwrap();
    for threads in [1, default_threads] {
        opencv::core::set_num_threads(threads).unwrap();
        for &(w, h) in &[(640, 480), (768, 576), (1280, 1024)] {
            for n in [10, 50] {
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
    opencv::core::set_num_threads(default_threads).unwrap();
}

fn blob_stage(c: &mut Criterion) {
    opencv::core::set_num_threads(1).unwrap();
    let (w, h) = (768, 576);
    let (_, _, frame) = frame(w, h, 10);
    let src = Mat::new_rows_cols_with_data(h as i32, w as i32, &frame).unwrap();
    let mut mask = Mat::default();
    imgproc::threshold(&src, &mut mask, 189.5, 255.0, imgproc::THRESH_BINARY).unwrap();
    let mut contours = Vector::<Vector<Point>>::new();
    c.bench_function("768x576 threshold only", |b| {
        b.iter(|| {
            imgproc::threshold(&src, &mut mask, 189.5, 255.0, imgproc::THRESH_BINARY).unwrap()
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
criterion_main!(benches);
