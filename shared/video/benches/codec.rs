//! What recording and replaying cost per 768×576 sim frame, for the flat and the realistic
//! camera (whose sensor noise is what makes PNG slow): PNG encode with the recorder's
//! settings and the alternatives, FFV1 encode, and a capture's grab (PNG decode) +
//! conversion into a frame buffer. Prints each setting's compressed size once.
//! `cargo bench --release -p pushq-video --bench codec`

use criterion::{Criterion, criterion_group, criterion_main};
use opencv::core::{Mat, Size, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_messages::PixelFormat;
use pushq_video::{SourceSpec, VideoSource};
use pushq_world::{Millimetres, World, WorldConfig};
use rand::SeedableRng;

const W: usize = 768;
const H: usize = 576;

/// A frame of the default world (10 balls) through `camera`.
fn frame(camera: RenderConfig) -> Vec<u8> {
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, W, H);
    let world = World::new(cfg.clone(), &mut rand_pcg::Pcg64Mcg::seed_from_u64(1)).unwrap();
    let scene = Scene {
        tool: Some(Disc {
            centre: world.tool(),
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: world.balls(),
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    let mut px = vec![0u8; W * H];
    Renderer::new(camera)
        .render(&model, &scene, &mut px, FrameLayout::packed(W, H))
        .unwrap();
    px
}

fn bench(c: &mut Criterion) {
    for (camera, config) in [
        ("flat", RenderConfig::flat()),
        ("realistic", RenderConfig::realistic()),
    ] {
        let px = frame(config);
        let mat = Mat::new_rows_cols_with_data(H as i32, W as i32, &px).unwrap();
        let mut buf = Vector::<u8>::new();
        let level = |l: i32| vec![imgcodecs::IMWRITE_PNG_COMPRESSION, l];
        let settings: [(&str, Vec<i32>); 6] = [
            ("no params (OpenCV: SUB filter, level 1, RLE)", vec![]),
            ("level 0 (adaptive filters)", level(0)),
            ("level 1 (adaptive filters)", level(1)),
            (
                "level 1 rle (adaptive filters)",
                [level(1), vec![imgcodecs::IMWRITE_PNG_STRATEGY, 3]].concat(),
            ),
            (
                "level 1 huffman-only (adaptive filters)",
                [level(1), vec![imgcodecs::IMWRITE_PNG_STRATEGY, 2]].concat(),
            ),
            ("level 6 alone (adaptive filters)", level(6)),
        ];
        for (name, params) in settings {
            let params = Vector::from_slice(&params);
            imgcodecs::imencode(".png", &mat, &mut buf, &params).unwrap();
            eprintln!("{camera} png {name}: {} bytes", buf.len());
            c.bench_function(&format!("{camera}: png {name}"), |b| {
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
        let mut n = 0u64;
        c.bench_function(&format!("{camera}: ffv1 encode"), |b| {
            b.iter(|| {
                n += 1;
                writer.write(&mat).unwrap()
            })
        });
        drop(writer);
        let bytes = std::fs::metadata(&avi).unwrap().len();
        eprintln!("{camera} ffv1: {} bytes a frame", bytes / n.max(1));
    }

    let px = frame(RenderConfig::realistic());
    let mat = Mat::new_rows_cols_with_data(H as i32, W as i32, &px).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let params = Vector::<i32>::new();
    for i in 0..50 {
        let path = dir.path().join(format!("frames_{i:06}.png"));
        imgcodecs::imwrite(&path, &mat, &params).unwrap();
    }
    let spec = SourceSpec::parse(&format!("{}/frames_%06d.png", dir.path().display()));
    let mut source = VideoSource::open(&spec).unwrap();
    let mut out = vec![0u8; W * H];
    c.bench_function("realistic: capture png grab + grey8 conversion", |b| {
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
