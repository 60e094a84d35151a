//! `pushq-tracker check` on frames of the sim's realistic camera: what it reports, and the
//! setting it names when the balls' contrast is marginal.

use std::process::Command;

use pushq_camera::{CameraModel, Disc, FrameLayout, Grey, RenderConfig, Renderer, Scene};
use pushq_world::{Millimetres, World, WorldConfig};
use rand::SeedableRng;

/// Writes `frames` frames of `camera` as binary PGMs (`f_00.pgm`, …) into `dir`.
fn write_frames(dir: &std::path::Path, camera: RenderConfig, frames: usize) {
    let (w, h) = (768, 576);
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w, h);
    let world = World::new(cfg.clone(), &mut rand_pcg::Pcg64Mcg::seed_from_u64(4)).unwrap();
    let scene = Scene {
        tool: Some(Disc {
            centre: world.tool(),
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: world.balls(),
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    let mut renderer = Renderer::new(camera);
    let mut frame = vec![0u8; w * h];
    for k in 0..frames {
        renderer
            .render(&model, &scene, &mut frame, FrameLayout::packed(w, h))
            .unwrap();
        let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
        bytes.extend_from_slice(&frame);
        std::fs::write(dir.join(format!("f_{k:02}.pgm")), bytes).unwrap();
    }
}

fn check(dir: &std::path::Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_pushq-tracker"))
        .args(["check", "--input"])
        .arg(dir.join("f_%02d.pgm"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "exit {:?}: {}{stdout}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn a_good_camera_has_margin_and_a_faint_one_is_told_what_to_change() {
    let dir = tempfile::tempdir().unwrap();
    write_frames(dir.path(), RenderConfig::realistic(), 5);
    let report = check(dir.path());
    assert!(report.contains("5 frames of 768×576 checked"), "{report}");
    assert!(report.contains("tool in 5 of 5 frames"), "{report}");
    assert!(report.contains("nothing to change"), "{report}");
    assert!(report.contains("background: "), "{report}");

    let faint = tempfile::tempdir().unwrap();
    write_frames(
        faint.path(),
        RenderConfig {
            ball: Grey(152),
            ..RenderConfig::realistic()
        },
        5,
    );
    let report = check(faint.path());
    assert!(report.contains("advice: balls are only"), "{report}");
    assert!(report.contains("`ball_contrast = 0.0"), "{report}");
}
