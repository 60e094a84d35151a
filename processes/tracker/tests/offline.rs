//! `pushq-tracker offline` over a numbered image sequence with faults in it, as real files: an
//! unreadable file and a frame of another size are skipped with a warning naming them (or end
//! the run under `--strict`), and a gap in the numbering is reported, not taken for the end.

use std::path::Path;
use std::process::{Command, Output};

use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_world::{Millimetres, World, WorldConfig};
use rand::SeedableRng;

/// A realistic frame of the default world, `w × h`, as a binary PGM.
fn frame(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w, h);
    let world = World::new(cfg.clone(), &mut rand_pcg::Pcg64Mcg::seed_from_u64(seed)).unwrap();
    let scene = Scene {
        tool: Some(Disc {
            centre: world.tool(),
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: world.balls(),
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    let mut pixels = vec![0u8; w * h];
    Renderer::new(RenderConfig::realistic())
        .render(&model, &scene, &mut pixels, FrameLayout::packed(w, h))
        .unwrap();
    let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
    bytes.extend_from_slice(&pixels);
    bytes
}

fn offline(dir: &Path, extra: &[&str]) -> (Output, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pushq-tracker"))
        .args(["offline", "--input"])
        .arg(dir.join("f_%03d.pgm"))
        .arg("--out")
        .arg(dir.join("positions.csv"))
        .args(extra)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    (out, stderr)
}

/// Frames of the first column of the CSV, deduplicated in order.
fn frames_in(csv: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut v: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    v.dedup();
    v
}

#[test]
fn bad_frames_are_skipped_by_name_and_a_gap_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 0, 1, 2 good; 3 unreadable; 4 another size; 5 missing (a gap); 6, 7 good.
    for k in [0, 1, 2, 6, 7] {
        std::fs::write(d.join(format!("f_{k:03}.pgm")), frame(768, 576, k)).unwrap();
    }
    std::fs::write(d.join("f_003.pgm"), b"P5\n768 576\n255\nnot enough bytes").unwrap();
    std::fs::write(d.join("f_004.pgm"), frame(640, 480, 4)).unwrap();

    let (out, stderr) = offline(d, &[]);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("f_003.pgm: unreadable"), "{stderr}");
    assert!(
        stderr.contains("f_004.pgm: 640×480, the sequence's frames are 768×576"),
        "{stderr}"
    );
    assert!(
        stderr.contains("f_006.pgm: 1 frame(s) missing before it (numbers 5–5)"),
        "{stderr}"
    );
    // Every good frame was tracked, under its own number, past the gap.
    assert_eq!(frames_in(&d.join("positions.csv")), vec![0, 1, 2, 6, 7]);

    // --strict: the first bad frame ends the run, naming it, and leaves no CSV behind.
    std::fs::remove_file(d.join("positions.csv")).unwrap();
    let (out, stderr) = offline(d, &["--strict"]);
    assert!(!out.status.success());
    assert!(stderr.contains("f_003.pgm: unreadable"), "{stderr}");
    // (OpenCV's decoder prints its own line about the truncated file as well.)
    let errors: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("pushq-tracker: error:"))
        .collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(errors[0].contains("f_003.pgm: unreadable"), "{stderr}");
    assert!(!d.join("positions.csv").exists());

    // A reference frame of another size than the frames is refused, naming it.
    let mut small = b"P5\n640 480\n255\n".to_vec();
    small.extend(std::iter::repeat_n(128u8, 640 * 480));
    std::fs::write(d.join("small.pgm"), small).unwrap();
    let reference = d.join("small.pgm");
    let (out, stderr) = offline(d, &["--reference", reference.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        stderr.contains("small.pgm: 640×480, the frames are 768×576"),
        "{stderr}"
    );

    // A gap alone is fatal under --strict too.
    std::fs::remove_file(d.join("f_003.pgm")).unwrap();
    std::fs::remove_file(d.join("f_004.pgm")).unwrap();
    let (out, stderr) = offline(d, &["--strict"]);
    assert!(!out.status.success());
    assert!(
        stderr.contains("f_006.pgm: 3 frame(s) missing before it (numbers 3–5)"),
        "{stderr}"
    );
}
