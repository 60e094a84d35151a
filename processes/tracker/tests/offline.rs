//! `pushq-tracker offline` over a numbered image sequence with faults in it, as real files: an
//! unreadable file and frames of another size are skipped with a warning naming them (or end
//! the run under `--strict`), a gap in the numbering is reported, not taken for the end, and
//! the sequence's size is the one most of its frames have (PNGs written and read by OpenCV).

use std::path::Path;
use std::process::{Command, Output};

use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_world::{Millimetres, World, WorldConfig};
use rand::SeedableRng;

/// A realistic grey frame of the default world, `w × h`.
fn pixels(w: usize, h: usize, seed: u64) -> Vec<u8> {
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
    pixels
}

/// [`pixels`] as a binary PGM.
fn frame(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
    bytes.extend_from_slice(&pixels(w, h, seed));
    bytes
}

/// [`pixels`] written by OpenCV as `dir/f_NNN.png`.
fn png(dir: &Path, k: u64, w: usize, h: usize) {
    let px = pixels(w, h, k);
    let mat = Mat::new_rows_cols_with_data(h as i32, w as i32, &px).unwrap();
    let path = dir.join(format!("f_{k:03}.png"));
    assert!(imgcodecs::imwrite(path.to_str().unwrap(), &mat, &Vector::new()).unwrap());
}

fn offline(dir: &Path, extra: &[&str]) -> (Output, String) {
    offline_of(dir, "f_%03d.pgm", extra)
}

fn offline_of(dir: &Path, pattern: &str, extra: &[&str]) -> (Output, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pushq-tracker"))
        .args(["offline", "--input"])
        .arg(dir.join(pattern))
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
        stderr.contains(
            "f_%03d.pgm: 1 of 7 frames are not 768×576, the size of the other 6: f_004.pgm (640×480); skipped"
        ),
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

/// Warnings of a run's stderr (OpenCV's own lines left out).
fn warnings(stderr: &str) -> Vec<&str> {
    stderr.lines().filter(|l| l.contains("WARN")).collect()
}

#[test]
fn the_size_of_most_frames_is_the_sequences_and_the_others_are_skipped_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The first frame and one in the middle are of other sizes than the other 18.
    for k in 0..20 {
        match k {
            0 => png(d, k, 1280, 1024),
            10 => png(d, k, 640, 480),
            _ => png(d, k, 768, 576),
        }
    }
    let (out, stderr) = offline_of(d, "f_%03d.png", &[]);
    assert!(out.status.success(), "{stderr}");
    let csv = d.join("positions.csv");
    let expected: Vec<u64> = (1..20).filter(|k| *k != 10).collect();
    assert_eq!(frames_in(&csv), expected, "{stderr}");
    // One warning for both frames (none per frame), and the run's summary says how many.
    let w = warnings(&stderr);
    assert_eq!(w.len(), 2, "{stderr}");
    assert!(
        w[0].contains(
            "f_%03d.png: 2 of 20 frames are not 768×576, the size of the other 18: \
             f_000.png (1280×1024), f_010.png (640×480); skipped"
        ),
        "{stderr}"
    );
    assert!(
        w[1].contains("2 of 20 frames not tracked (2 not 768×576, 0 unreadable or untrackable)"),
        "{stderr}"
    );
    assert!(
        stderr.contains("frames=18") && stderr.contains("other_size=2"),
        "{stderr}"
    );

    // --strict: the first odd frame ends the run, naming it.
    std::fs::remove_file(&csv).unwrap();
    let (out, stderr) = offline_of(d, "f_%03d.png", &["--strict"]);
    assert!(!out.status.success());
    let last = stderr.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("pushq-tracker: error: ")
            && last.ends_with("f_000.png: 1280×1024, the sequence's frames are 768×576"),
        "{stderr}"
    );
    assert!(!csv.exists());

    // Half and half: no size is the sequence's, refused in one line, nothing written.
    for k in 20..38 {
        png(d, k, 1280, 1024);
    }
    let (out, stderr) = offline_of(d, "f_%03d.png", &[]);
    assert!(!out.status.success());
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("pushq-tracker: error: image sequence ")
            && stderr.contains(
                "f_%03d.png: no frame size is most of the frames (19 of 1280×1024, 18 of \
                 768×576, 1 of 640×480, of 38 read); expected more than half of one size"
            ),
        "{stderr}"
    );
    assert!(!csv.exists());
}
