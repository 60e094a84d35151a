//! Camera calibration: fits the pixel -> millimetre homography to reference points (the
//! normalised direct linear transform), reads the reference-point file and writes the
//! `[camera]` table the tracker loads.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point2, SMatrix, SymmetricEigen, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::{CalibrationError, CameraModel};

/// One reference point: where a known plane position appears in the image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub px: Point2<f64>,
    pub mm: Point2<f64>,
}

/// Why a calibration could not be computed, read or written. Each message is one line
/// saying what failed; the cause (an I/O error, the model's check) is the `source()`, not
/// repeated in the message, so a `{:#}` chain prints it once.
#[derive(Debug, Error)]
pub enum FitError {
    #[error("{path}: cannot read")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot write")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: point {index}: {field}: expected finite numbers")]
    NotFinite {
        path: PathBuf,
        index: usize,
        field: &'static str,
    },
    #[error("expected at least 4 reference points, got {0}")]
    TooFew(usize),
    #[error(
        "the reference points are degenerate (three or more on one line, or repeated): \
         no unique homography"
    )]
    Degenerate,
    #[error("the fitted homography is unusable")]
    Model(#[from] CalibrationError),
}

/// A fitted model and how well it explains its own points.
#[derive(Clone, Debug)]
pub struct Fit {
    pub model: CameraModel,
    /// Root-mean-square distance between each point's `mm` and the model's image of its `px`.
    pub rms_mm: f64,
    /// The same in pixels (each `mm` mapped back to the image).
    pub rms_px: f64,
    pub worst_px: f64,
}

/// Fits `mm ~ H · px` to at least four correspondences, no three collinear.
/// With exactly four the fit is exact; with more it is the algebraic least-squares fit of
/// Hartley's normalised DLT (good to a small fraction of a pixel for clicked points).
pub fn fit_homography(points: &[Correspondence]) -> Result<Fit, FitError> {
    if points.len() < 4 {
        return Err(FitError::TooFew(points.len()));
    }
    if all_collinear(points) {
        return Err(FitError::Degenerate);
    }
    // Normalising both sides makes the 9×9 system well conditioned for pixel-sized numbers.
    let (t_px, px) = normalise(points.iter().map(|c| c.px));
    let (t_mm, mm) = normalise(points.iter().map(|c| c.mm));
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (p, q) in px.iter().zip(&mm) {
        let rows = [
            [-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x],
            [0.0, 0.0, 0.0, -p.x, -p.y, -1.0, q.y * p.x, q.y * p.y, q.y],
        ];
        for r in rows {
            let v = SMatrix::<f64, 9, 1>::from_row_slice(&r);
            ata += v * v.transpose();
        }
    }
    let eigen = SymmetricEigen::new(ata);
    let (smallest, _) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("nine eigenvalues");
    let mut sorted: Vec<f64> = eigen.eigenvalues.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    // A second (near-)zero eigenvalue means a family of solutions: the points do not pin H down.
    if sorted[1] <= 1e-9 * sorted[8].max(f64::MIN_POSITIVE) {
        return Err(FitError::Degenerate);
    }
    let h = eigen.eigenvectors.column(smallest);
    let h_norm = Matrix3::from_row_slice(h.as_slice());
    let t_mm_inv = t_mm.try_inverse().ok_or(FitError::Degenerate)?;
    let mut to_plane = t_mm_inv * h_norm * t_px;
    // Scale so that h33 = 1 when possible: the written table is then readable by people.
    if to_plane[(2, 2)].abs() > 1e-12 {
        to_plane /= to_plane[(2, 2)];
    }
    let model = CameraModel::homography(to_plane)?;
    let (mut sum_mm, mut sum_px, mut worst_px) = (0.0, 0.0, 0.0f64);
    for c in points {
        let e_mm = (model.pixel_to_plane(c.px) - c.mm).norm();
        let e_px = (model.plane_to_pixel(c.mm) - c.px).norm();
        sum_mm += e_mm * e_mm;
        sum_px += e_px * e_px;
        worst_px = worst_px.max(e_px);
    }
    let n = points.len() as f64;
    Ok(Fit {
        model,
        rms_mm: (sum_mm / n).sqrt(),
        rms_px: (sum_px / n).sqrt(),
        worst_px,
    })
}

/// True when every point lies on one line (or all pixel positions coincide): the
/// eigenvalue test catches the subtler cases.
fn all_collinear(points: &[Correspondence]) -> bool {
    let collinear = |pts: &mut dyn Iterator<Item = Point2<f64>>| {
        let pts: Vec<Point2<f64>> = pts.collect();
        let a = pts[0];
        // The point farthest from the first spans the line, if there is one.
        let b = pts
            .iter()
            .copied()
            .max_by(|p, q| (p - a).norm().total_cmp(&(q - a).norm()))
            .expect("non-empty");
        let d = b - a;
        let len = d.norm();
        len <= f64::EPSILON
            || pts
                .iter()
                .all(|p| (d.x * (p.y - a.y) - d.y * (p.x - a.x)).abs() <= 1e-9 * len * len)
    };
    collinear(&mut points.iter().map(|c| c.px)) || collinear(&mut points.iter().map(|c| c.mm))
}

/// Translates the points' centroid to the origin and scales their mean distance to √2.
fn normalise(points: impl Iterator<Item = Point2<f64>>) -> (Matrix3<f64>, Vec<Point2<f64>>) {
    let pts: Vec<Point2<f64>> = points.collect();
    let n = pts.len() as f64;
    let c: Vector2<f64> = pts.iter().map(|p| p.coords).sum::<Vector2<f64>>() / n;
    let mean = pts.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / n;
    let s = if mean > 0.0 {
        std::f64::consts::SQRT_2 / mean
    } else {
        1.0
    };
    let t = Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0);
    let out = pts
        .iter()
        .map(|p| Point2::from((p.coords - c) * s))
        .collect();
    (t, out)
}

/// The reference-point file as people write it:
///
/// ```toml
/// [[point]]
/// px = [102.5, 88.0]   # where the mark appears in the image (pixel centre convention)
/// mm = [10.0, 10.0]    # where it is on the slide (x right, y down, origin top-left)
/// ```
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferenceFile {
    #[serde(default)]
    point: Vec<ReferencePoint>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferencePoint {
    px: [f64; 2],
    mm: [f64; 2],
}

/// Reads a reference-point file (see [`ReferenceFile`]'s format in the crate docs).
pub fn read_reference_points(path: &Path) -> Result<Vec<Correspondence>, FitError> {
    let text = std::fs::read_to_string(path).map_err(|source| FitError::Read {
        path: path.to_owned(),
        source,
    })?;
    let file: ReferenceFile = toml::from_str(&text).map_err(|e| FitError::Parse {
        path: path.to_owned(),
        message: one_line_toml_error(&text, &e),
    })?;
    file.point
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let bad = |field| FitError::NotFinite {
                path: path.to_owned(),
                index: i + 1,
                field,
            };
            if !p.px.iter().all(|x| x.is_finite()) {
                return Err(bad("px"));
            }
            if !p.mm.iter().all(|x| x.is_finite()) {
                return Err(bad("mm"));
            }
            Ok(Correspondence {
                px: Point2::from(p.px),
                mm: Point2::from(p.mm),
            })
        })
        .collect()
}

/// `LINE:COL: message` of a TOML error, on one line.
fn one_line_toml_error(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!("{line}:{col}: {msg}")
        }
        None => msg,
    }
}

/// The calibration file the tracker reads with `--calibration`.
#[derive(Serialize)]
struct CalibrationOut<'a> {
    camera: &'a CameraModel,
}

/// Writes `[camera]` for `model` to `path` atomically (a temporary file renamed into place),
/// with `comment` lines on top, so a crash never leaves a half-written calibration.
pub fn write_calibration(path: &Path, model: &CameraModel, comment: &str) -> Result<(), FitError> {
    let io = |source| FitError::Write {
        path: path.to_owned(),
        source,
    };
    let body = toml::to_string(&CalibrationOut { camera: model }).map_err(|e| FitError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    let mut text = String::new();
    for line in comment.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    text.push_str(&body);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn project(h: &Matrix3<f64>, p: Point2<f64>) -> Point2<f64> {
        let v = h * nalgebra::Vector3::new(p.x, p.y, 1.0);
        Point2::new(v.x / v.z, v.y / v.z)
    }

    /// A tilted camera: perspective terms that an affine model cannot express.
    fn tilted() -> Matrix3<f64> {
        Matrix3::new(0.19, 0.012, -3.0, -0.008, 0.185, 2.0, 2.0e-5, -1.5e-5, 1.0)
    }

    fn points_of(h: &Matrix3<f64>, px: &[(f64, f64)]) -> Vec<Correspondence> {
        px.iter()
            .map(|&(u, v)| {
                let px = Point2::new(u, v);
                Correspondence {
                    px,
                    mm: project(h, px),
                }
            })
            .collect()
    }

    #[test]
    fn four_points_recover_a_perspective_mapping_exactly() {
        let h = tilted();
        let pts = points_of(
            &h,
            &[(20.0, 30.0), (740.0, 25.0), (750.0, 560.0), (15.0, 550.0)],
        );
        let fit = fit_homography(&pts).unwrap();
        assert!(fit.rms_px < 1e-6, "rms {} px", fit.rms_px);
        for (u, v) in [(384.0, 288.0), (100.0, 500.0), (700.0, 100.0)] {
            let p = Point2::new(u, v);
            let err = (fit.model.pixel_to_plane(p) - project(&h, p)).norm();
            assert!(err < 1e-6, "{err} mm at {p}");
        }
    }

    #[test]
    fn noisy_points_give_a_least_squares_fit_with_a_small_residual() {
        let h = tilted();
        let mut pts = Vec::new();
        for i in 0..5 {
            for j in 0..4 {
                pts.push((30.0 + 170.0 * i as f64, 40.0 + 160.0 * j as f64));
            }
        }
        let mut pts = points_of(&h, &pts);
        // ±0.3 px of clicking error, deterministic.
        for (k, c) in pts.iter_mut().enumerate() {
            c.px.x += 0.3 * ((k * 7 % 5) as f64 - 2.0) / 2.0;
            c.px.y += 0.3 * ((k * 3 % 5) as f64 - 2.0) / 2.0;
        }
        let fit = fit_homography(&pts).unwrap();
        assert!(
            fit.rms_px > 0.01 && fit.rms_px < 0.5,
            "rms {} px",
            fit.rms_px
        );
        let centre = Point2::new(384.0, 288.0);
        assert!((fit.model.pixel_to_plane(centre) - project(&h, centre)).norm() < 0.05);
    }

    #[test]
    fn the_sim_geometry_is_recovered_from_its_own_corners() {
        let sim = CameraModel::for_plane(141.34, 106.005, 768, 576);
        let pts: Vec<Correspondence> = [
            (0.0, 0.0),
            (767.0, 0.0),
            (767.0, 575.0),
            (0.0, 575.0),
            (384.0, 288.0),
        ]
        .iter()
        .map(|&(u, v)| {
            let px = Point2::new(u, v);
            Correspondence {
                px,
                mm: sim.pixel_to_plane(px),
            }
        })
        .collect();
        let fit = fit_homography(&pts).unwrap();
        let p = Point2::new(70.0, 50.0);
        assert!((fit.model.plane_to_pixel(p) - sim.plane_to_pixel(p)).norm() < 1e-6);
    }

    #[test]
    fn too_few_or_collinear_points_are_refused() {
        let h = tilted();
        let three = points_of(&h, &[(0.0, 0.0), (100.0, 0.0), (0.0, 100.0)]);
        assert!(matches!(fit_homography(&three), Err(FitError::TooFew(3))));
        let line = points_of(
            &h,
            &[(0.0, 0.0), (100.0, 10.0), (200.0, 20.0), (300.0, 30.0)],
        );
        assert!(matches!(fit_homography(&line), Err(FitError::Degenerate)));
        // Three on a line plus one off it: a 1-parameter family fits, so no unique answer.
        let three_on_a_line =
            points_of(&h, &[(0.0, 0.0), (100.0, 0.0), (200.0, 0.0), (50.0, 300.0)]);
        assert!(matches!(
            fit_homography(&three_on_a_line),
            Err(FitError::Degenerate)
        ));
    }

    #[test]
    fn reference_files_are_read_and_bad_ones_named() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("ref.toml");
        std::fs::write(
            &good,
            "[[point]]\npx = [1.0, 2.0]\nmm = [3.0, 4.0]\n[[point]]\npx = [5, 6]\nmm = [7, 8]\n",
        )
        .unwrap();
        let pts = read_reference_points(&good).unwrap();
        assert_eq!(pts.len(), 2);
        assert_eq!(pts[1].mm, Point2::new(7.0, 8.0));

        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "[[point]]\npx = [1.0]\nmm = [3.0, 4.0]\n").unwrap();
        let msg = read_reference_points(&bad).unwrap_err().to_string();
        assert!(msg.starts_with(&format!("{}: 2:", bad.display())), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");

        let missing = dir.path().join("missing.toml");
        let err = read_reference_points(&missing).unwrap_err();
        // What failed in the message, why in the source: a `{:#}` chain prints it once.
        assert_eq!(
            err.to_string(),
            format!("{}: cannot read", missing.display())
        );
        let source = std::error::Error::source(&err).expect("the I/O error as source");
        assert!(source.to_string().contains("No such file"), "{source}");
    }

    #[test]
    fn a_written_calibration_loads_back_as_the_same_model() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/calibration.toml");
        let model = CameraModel::homography(tilted()).unwrap();
        write_calibration(&path, &model, "from a test\nsecond line").unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("# from a test\n# second line\n"), "{text}");
        #[derive(Deserialize)]
        struct F {
            camera: CameraModel,
        }
        let back: F = toml::from_str(&text).unwrap();
        let p = Point2::new(300.0, 200.0);
        assert!((back.camera.pixel_to_plane(p) - model.pixel_to_plane(p)).norm() < 1e-9);
        assert!(!path.with_extension("toml.tmp").exists());
    }
}
