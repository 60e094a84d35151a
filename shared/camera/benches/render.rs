//! Time to render one simulated Grey8 frame (background + noise, tool, balls), with the flat
//! camera (a noise-texture copy) and the realistic one (lighting, blur, noise model, tone curve).

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_world::Millimetres;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    for &(w, h, n) in &[
        (640, 480, 10),
        (768, 576, 10),
        (768, 576, 50),
        (1280, 1024, 10),
    ] {
        let model = CameraModel::for_plane(141.34, 106.0, w, h);
        let balls: Vec<Point2<f64>> = (0..n)
            .map(|k| Point2::new(10.0 + (k % 10) as f64 * 12.3, 10.0 + (k / 10) as f64 * 18.7))
            .collect();
        let scene = Scene {
            tool: Some(Disc {
                centre: Point2::new(70.0, 95.0),
                radius: Millimetres(2.75),
            }),
            balls: &balls,
            ball_radius: Millimetres(1.85),
        };
        let layout = FrameLayout::packed(w, h);
        let mut frame = vec![0u8; layout.min_len()];
        for (name, cfg) in [
            ("flat", RenderConfig::flat()),
            ("realistic", RenderConfig::realistic()),
        ] {
            let mut r = Renderer::new(cfg);
            c.bench_function(&format!("render {name} {w}x{h} {n} balls"), |b| {
                b.iter(|| {
                    r.render(&model, black_box(&scene), black_box(&mut frame), layout)
                        .unwrap()
                })
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
