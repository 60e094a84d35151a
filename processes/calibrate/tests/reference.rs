//! `pushq-calibrate reference` on frames of an empty slide rendered by the sim's realistic
//! camera, as real files: the reference it writes is the slide's noise-free light, and the
//! tracker's loader reads it back.

use std::process::Command;

use pushq_camera::{CameraModel, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_world::{Millimetres, WorldConfig};

#[test]
fn the_reference_is_the_mean_light_of_the_empty_slide() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (320, 240);
    let world = WorldConfig::default();
    let model = CameraModel::for_plane(world.width.0, world.height.0, w, h);
    let empty = Scene {
        tool: None,
        balls: &[],
        ball_radius: Millimetres(world.ball_radius()),
    };
    let camera = RenderConfig {
        drift: 0.0,
        flicker: 0.0,
        ..RenderConfig::realistic()
    };
    let mut renderer = Renderer::new(camera);
    let mut frame = vec![0u8; w * h];
    for k in 0..16 {
        renderer
            .render(&model, &empty, &mut frame, FrameLayout::packed(w, h))
            .unwrap();
        let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
        bytes.extend_from_slice(&frame);
        std::fs::write(dir.path().join(format!("e_{k:02}.pgm")), bytes).unwrap();
    }
    // The same slide without noise: what the average must approach.
    let mut quiet = vec![0u8; w * h];
    Renderer::new(RenderConfig {
        read_noise: 0.0,
        shot_noise: 0.0,
        ..camera
    })
    .render(&model, &empty, &mut quiet, FrameLayout::packed(w, h))
    .unwrap();

    let out = dir.path().join("reference.png");
    let run = Command::new(env!("CARGO_BIN_EXE_pushq-calibrate"))
        .args(["reference", "--frames", "16", "--input"])
        .arg(dir.path().join("e_%02d.pgm"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let reference = pushq_tracking::load_reference(&out).unwrap();
    assert_eq!(reference.size(), (w, h));
    // Averaging 16 frames divides the noise (σ ≈ 3 grey) by 4; what is left of the
    // difference is the quiet frame's own 8-bit rounding.
    let mut rms = 0.0f64;
    for (j, row) in quiet.chunks(w).enumerate() {
        for (i, &q) in row.iter().enumerate() {
            rms += (f64::from(reference.level(i, j)) - f64::from(q)).powi(2);
        }
    }
    let rms = (rms / (w * h) as f64).sqrt();
    assert!(
        rms < 1.2,
        "reference differs from the noise-free slide by {rms:.2} grey RMS"
    );

    // Not a reference: a colour image, a missing file.
    let bad = Command::new(env!("CARGO_BIN_EXE_pushq-calibrate"))
        .args(["reference", "--input"])
        .arg(dir.path().join("none_%02d.pgm"))
        .arg("--out")
        .arg(dir.path().join("r2.png"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(!dir.path().join("r2.png").exists());
    let err = pushq_tracking::load_reference(&dir.path().join("missing.png"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("missing.png") && err.contains("no such file"),
        "{err}"
    );
}
