//! What recording and replaying cost per 768×576 sim frame: PNG encode at levels 0 and 1,
//! FFV1 encode, and a capture's grab (PNG decode) + conversion into a frame buffer.
//! `cargo bench --release -p pushq-video --bench codec`

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point2;
use opencv::core::{CV_8UC1, Mat, Size, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_messages::PixelFormat;
use pushq_video::{SourceSpec, VideoSource};
use pushq_world::{Millimetres, WorldConfig};

const W: usize = 768;
const H: usize = 576;

fn frame() -> Vec<u8> {
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, W, H);
    let balls = [Point2::new(80.0, 30.0), Point2::new(100.0, 70.0)];
    let scene = Scene {
        tool: Some(Disc {
            centre: Point2::new(40.0, 60.0),
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: &balls,
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    let mut px = vec![0u8; W * H];
    Renderer::new(RenderConfig::default())
        .render(&model, &scene, &mut px, FrameLayout::packed(W, H))
        .unwrap();
    px
}

fn bench(c: &mut Criterion) {
    let px = frame();
    let mat = Mat::new_rows_cols_with_data(H as i32, W as i32, &px).unwrap();
    let mut buf = Vector::<u8>::new();
    for level in [0, 1] {
        let params = Vector::from_slice(&[imgcodecs::IMWRITE_PNG_COMPRESSION, level]);
        c.bench_function(&format!("png encode level {level}"), |b| {
            b.iter(|| imgcodecs::imencode(".png", &mat, &mut buf, &params).unwrap())
        });
    }
    let dir = tempfile::tempdir().unwrap();
    let avi = dir.path().join("b.avi");
    let mut writer = VideoWriter::new(
        &avi,
        VideoWriter::fourcc('F', 'F', 'V', '1').unwrap(),
        25.0,
        Size::new(W as i32, H as i32),
        false,
    )
    .unwrap();
    c.bench_function("ffv1 encode", |b| b.iter(|| writer.write(&mat).unwrap()));
    drop(writer);

    let params = Vector::from_slice(&[imgcodecs::IMWRITE_PNG_COMPRESSION, 1]);
    for i in 0..50 {
        let path = dir.path().join(format!("frames_{i:06}.png"));
        imgcodecs::imwrite(&path, &mat, &params).unwrap();
    }
    let _ = CV_8UC1;
    let spec = SourceSpec::parse(&format!("{}/frames_%06d.png", dir.path().display()));
    let mut source = VideoSource::open(&spec).unwrap();
    let mut out = vec![0u8; W * H];
    c.bench_function("capture png grab + grey8 conversion", |b| {
        b.iter(|| {
            if source
                .next_into(PixelFormat::GREY8, &mut out)
                .unwrap()
                .is_none()
            {
                source = VideoSource::open(&spec).unwrap();
            }
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
