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

/// Lighting conditions over the range the tracker is tested on (issue 9): gradient up to
/// ±10 % in any direction, vignetting up to 35 %, noise σ up to 10, background 100–170,
/// gamma 0.8–1.2, slide texture, blur.
fn conditions() -> Vec<(&'static str, RenderConfig)> {
    let base = RenderConfig {
        drift: 0.0,
        flicker: 0.0,
        ..RenderConfig::realistic()
    };
    vec![
        ("realistic", base),
        (
            "dim, steep, noisy",
            RenderConfig {
                background: pushq_camera::Grey(100),
                ball: pushq_camera::Grey(160),
                tool: pushq_camera::Grey(30),
                gradient: 0.10,
                gradient_angle_deg: 200.0,
                vignetting: 0.35,
                read_noise: 10.0,
                shot_noise: 2.0,
                gamma: 1.2,
                blur_px: 2.0,
                texture: 0.02,
                seed: 7,
                ..base
            },
        ),
        (
            "bright, flickering",
            RenderConfig {
                background: pushq_camera::Grey(170),
                ball: pushq_camera::Grey(240),
                tool: pushq_camera::Grey(45),
                gradient: 0.10,
                gradient_angle_deg: 95.0,
                vignetting: 0.35,
                read_noise: 6.0,
                gamma: 0.8,
                blur_px: 0.8,
                flicker: 0.01,
                drift: 0.02,
                seed: 11,
                ..base
            },
        ),
    ]
}

/// Renders `n` frames of `scene` into `dir/{prefix}_NN.pgm` and returns the pattern.
fn render_frames(
    dir: &std::path::Path,
    prefix: &str,
    camera: RenderConfig,
    (model, w, h): (&CameraModel, usize, usize),
    scene: &Scene<'_>,
    n: usize,
) -> std::path::PathBuf {
    let mut renderer = Renderer::new(camera);
    let mut frame = vec![0u8; w * h];
    for k in 0..n {
        renderer
            .render(model, scene, &mut frame, FrameLayout::packed(w, h))
            .unwrap();
        let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
        bytes.extend_from_slice(&frame);
        std::fs::write(dir.join(format!("{prefix}_{k:02}.pgm")), bytes).unwrap();
    }
    dir.join(format!("{prefix}_%02d.pgm"))
}

fn capture(
    pattern: &std::path::Path,
    frames: usize,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pushq-calibrate"))
        .args(["reference", "--frames", &frames.to_string(), "--input"])
        .arg(pattern)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// Files in `dir` other than the rendered frames.
fn written(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.ends_with(".pgm"))
        .collect();
    names.sort();
    names
}

#[test]
fn a_slide_with_a_ball_or_the_tool_in_view_is_refused_and_nothing_written() {
    let (w, h) = (640, 480);
    let world = WorldConfig::default();
    let model = CameraModel::for_plane(world.width.0, world.height.0, w, h);
    let radius = Millimetres(world.ball_radius());
    // One ball near a vignetted corner, where the light is lowest; the tool alone mid-frame
    // and, separately, half out of view at the left edge.
    let ball = [nalgebra::Point2::new(12.0, world.height.0 - 10.0)];
    let tool = |x: f64, y: f64| pushq_camera::Disc {
        centre: nalgebra::Point2::new(x, y),
        radius: Millimetres(world.tool_radius()),
    };
    let scenes = [
        (
            "empty",
            Scene {
                tool: None,
                balls: &[],
                ball_radius: radius,
            },
        ),
        (
            "ball",
            Scene {
                tool: None,
                balls: &ball,
                ball_radius: radius,
            },
        ),
        (
            "tool",
            Scene {
                tool: Some(tool(80.0, 40.0)),
                balls: &[],
                ball_radius: radius,
            },
        ),
        (
            "tool_at_edge",
            Scene {
                tool: Some(tool(0.5, 60.0)),
                balls: &[],
                ball_radius: radius,
            },
        ),
    ];
    for (name, camera) in conditions() {
        for (kind, scene) in &scenes {
            // 8 frames, and a single frame (the full noise, σ up to 10).
            for frames in [8, 1] {
                let dir = tempfile::tempdir().unwrap();
                let pattern =
                    render_frames(dir.path(), kind, camera, (&model, w, h), scene, frames);
                let out = dir.path().join("reference.png");
                let run = capture(&pattern, frames, &out, &[]);
                let stderr = String::from_utf8_lossy(&run.stderr);
                eprintln!("{name}, {kind}, {frames} frames: {stderr}");
                if *kind == "empty" {
                    assert!(run.status.success(), "{name}, {frames} frames: {stderr}");
                    assert_eq!(written(dir.path()), ["reference.png"]);
                    continue;
                }
                assert!(
                    !run.status.success(),
                    "{name}, {kind}, {frames} frames: accepted"
                );
                let line = stderr.trim();
                assert!(!line.contains('\n'), "not one line: {line}");
                assert!(
                    line.contains(&format!("{kind}_%02d.pgm"))
                        && line.contains("clear the slide")
                        && line.contains("--allow-objects"),
                    "{line}"
                );
                let expect = if *kind == "ball" {
                    "1 ball-sized bright spot at ("
                } else {
                    "a tool-sized dark spot at ("
                };
                assert!(line.contains(expect), "{name}, {frames} frames: {line}");
                assert!(written(dir.path()).is_empty(), "{:?}", written(dir.path()));
            }
        }
    }
    // The ball's position is the one reported.
    let dir = tempfile::tempdir().unwrap();
    let pattern = render_frames(
        dir.path(),
        "ball",
        conditions()[0].1,
        (&model, w, h),
        &scenes[1].1,
        4,
    );
    let run = capture(&pattern, 4, &dir.path().join("r.png"), &[]);
    let p = model.plane_to_pixel(ball[0]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains(&format!("({:.0}, {:.0}) px", p.x, p.y)),
        "ball at {p:?}: {stderr}"
    );
}

#[test]
fn a_refusal_leaves_an_existing_reference_as_it_was_and_allow_objects_overrides() {
    let (w, h) = (640, 480);
    let world = WorldConfig::default();
    let model = CameraModel::for_plane(world.width.0, world.height.0, w, h);
    let radius = Millimetres(world.ball_radius());
    let camera = conditions()[1].1;
    let dir = tempfile::tempdir().unwrap();
    let empty = Scene {
        tool: None,
        balls: &[],
        ball_radius: radius,
    };
    let out = dir.path().join("reference.png");
    let pattern = render_frames(dir.path(), "empty", camera, (&model, w, h), &empty, 8);
    let run = capture(&pattern, 8, &out, &[]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let before = std::fs::read(&out).unwrap();

    // Three balls and the tool: refused, the reference byte for byte as it was.
    let balls = [
        nalgebra::Point2::new(30.0, 30.0),
        nalgebra::Point2::new(70.0, 50.0),
        nalgebra::Point2::new(120.0, 90.0),
    ];
    let busy = Scene {
        tool: Some(pushq_camera::Disc {
            centre: nalgebra::Point2::new(50.0, 80.0),
            radius: Millimetres(world.tool_radius()),
        }),
        balls: &balls,
        ball_radius: radius,
    };
    let pattern = render_frames(dir.path(), "busy", camera, (&model, w, h), &busy, 8);
    let run = capture(&pattern, 8, &out, &[]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains("3 ball-sized bright spots at (")
            && stderr.contains(" px and a tool-sized dark spot at ("),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(&out).unwrap(),
        before,
        "the reference was changed"
    );
    assert_eq!(written(dir.path()), ["reference.png"]);

    // --allow-objects writes it, with the same finding as a warning.
    let run = capture(&pattern, 8, &out, &["--allow-objects"]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("3 ball-sized bright spots"), "{stderr}");
    assert_ne!(std::fs::read(&out).unwrap(), before);
    assert_eq!(written(dir.path()), ["reference.png"]);
}
