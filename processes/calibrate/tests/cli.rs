//! `pushq-calibrate` as users run it: the written file is the mapping the tracker loads,
//! and bad reference files fail with one line naming the file and nothing written.

use std::path::Path;
use std::process::Command;

use nalgebra::{Matrix3, Point2, Vector3};
use pushq_camera::CameraModel;

fn calibrate(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pushq-calibrate"))
        .args(args)
        .output()
        .expect("pushq-calibrate runs")
}

#[derive(serde::Deserialize)]
struct CalibrationFile {
    camera: CameraModel,
}

fn load(path: &Path) -> CameraModel {
    let text = std::fs::read_to_string(path).unwrap();
    toml::from_str::<CalibrationFile>(&text).unwrap().camera
}

fn stderr_line(out: &std::process::Output) -> String {
    let text = String::from_utf8_lossy(&out.stderr).to_string();
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("pushq-calibrate: error:"))
        .collect();
    assert_eq!(lines.len(), 1, "stderr: {text}");
    lines[0].to_string()
}

#[test]
fn reference_points_give_the_camera_mapping_the_tracker_loads() {
    let dir = tempfile::tempdir().unwrap();
    // A slightly rotated and tilted camera over the slide.
    let h = Matrix3::new(0.184, 0.01, -2.5, -0.009, 0.186, 1.5, 1.0e-5, -2.0e-5, 1.0);
    let to_mm = |u: f64, v: f64| {
        let p = h * Vector3::new(u, v, 1.0);
        Point2::new(p.x / p.z, p.y / p.z)
    };
    let mut text = String::from("# marks on the slide\n");
    for (u, v) in [
        (40.0, 35.0),
        (720.0, 30.0),
        (730.0, 540.0),
        (35.0, 545.0),
        (380.0, 290.0),
    ] {
        let mm = to_mm(u, v);
        text += &format!("[[point]]\npx = [{u}, {v}]\nmm = [{}, {}]\n", mm.x, mm.y);
    }
    let reference = dir.path().join("reference.toml");
    std::fs::write(&reference, text).unwrap();
    let out_path = dir.path().join("runs/calibration.toml");
    let out = calibrate(&[
        "points",
        reference.to_str().unwrap(),
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let model = load(&out_path);
    for (u, v) in [(100.0, 100.0), (600.0, 450.0)] {
        let err = (model.pixel_to_plane(Point2::new(u, v)) - to_mm(u, v)).norm();
        assert!(err < 1e-6, "{err} mm off at ({u}, {v})");
    }
}

#[test]
fn sim_mode_writes_the_sims_exact_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("calibration.toml");
    let out = calibrate(&[
        "sim",
        "--width",
        "640",
        "--height",
        "480",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let world = pushq_world::WorldConfig::default();
    let expected = CameraModel::for_plane(world.width.0, world.height.0, 640, 480);
    let got = load(&out_path);
    for p in [
        Point2::new(0.0, 0.0),
        Point2::new(639.0, 479.0),
        Point2::new(200.5, 100.25),
    ] {
        assert!((got.pixel_to_plane(p) - expected.pixel_to_plane(p)).norm() < 1e-12);
    }
}

#[test]
fn bad_reference_files_fail_with_one_line_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("calibration.toml");
    let cases = [
        ("missing.toml", None, "missing.toml"),
        (
            "syntax.toml",
            Some("[[point]]\npx = [1, 2\n"),
            "syntax.toml: ",
        ),
        (
            "three.toml",
            Some(
                "[[point]]\npx=[0,0]\nmm=[0,0]\n[[point]]\npx=[9,0]\nmm=[1,0]\n[[point]]\npx=[0,9]\nmm=[0,1]\n",
            ),
            "at least 4 reference points, got 3",
        ),
        (
            "line.toml",
            Some(
                "[[point]]\npx=[0,0]\nmm=[0,0]\n[[point]]\npx=[9,0]\nmm=[1,0]\n[[point]]\npx=[18,0]\nmm=[2,0]\n[[point]]\npx=[27,0]\nmm=[3,0]\n",
            ),
            "degenerate",
        ),
    ];
    for (name, body, expect) in cases {
        let path = dir.path().join(name);
        if let Some(body) = body {
            std::fs::write(&path, body).unwrap();
        }
        let out = calibrate(&[
            "points",
            path.to_str().unwrap(),
            "--out",
            out_path.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(1), "{name}");
        let line = stderr_line(&out);
        assert!(line.contains(expect), "{name}: {line}");
        assert!(
            line.contains(name),
            "{name}: the line names the file: {line}"
        );
        assert!(!out_path.exists(), "{name}: nothing written");
    }
}
