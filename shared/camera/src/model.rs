//! `CameraModel`: the mapping between plane millimetres and image pixels, either the sim's
//! scale + offset or a calibrated 3×3 homography, loadable from a `[camera]` TOML table.
//!
//! # Pixel coordinate convention
//! A pixel position is `(u, v)`: `u` along a row (x, right), `v` down the columns (y, down), both
//! in pixels. The pixel in column `i`, row `j` covers the square `[i − ½, i + ½] × [j − ½, j + ½]`,
//! so its centre is exactly `(i, j)`. This is the convention of OpenCV's moments (`m10 / m00` sums
//! column indices), so a centroid computed by OpenCV on a rendered disc centred at plane point `p`
//! is directly comparable with `plane_to_pixel(p)`. Plane millimetres follow the image too:
//! x right, y down, origin at the top-left corner of the slide.

use nalgebra::{Matrix3, Point2, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A camera table that does not describe a usable mapping.
#[derive(Debug, Error, PartialEq)]
pub enum CalibrationError {
    #[error(
        "[camera]: expected either `mm_per_px` (+ optional `offset_mm`) or `homography`, not {0}"
    )]
    Form(&'static str),
    #[error("[camera] mm_per_px: expected positive finite scales, got {0:?}")]
    Scale([f64; 2]),
    #[error("[camera] {0}: expected finite numbers")]
    NotFinite(&'static str),
    #[error("[camera] homography: expected an invertible 3×3 matrix (determinant {0:e})")]
    Singular(f64),
}

/// How pixels map to millimetres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// `mm = offset_mm + mm_per_px ⊙ px` (per-axis scale, no rotation): the sim's own geometry.
    /// `offset_mm` is the plane position of the centre of pixel (0, 0).
    Affine {
        mm_per_px: Vector2<f64>,
        offset_mm: Vector2<f64>,
    },
    /// `mm ~ to_plane · (u, v, 1)` in homogeneous coordinates; `to_pixel` is its inverse.
    Homography {
        to_plane: Matrix3<f64>,
        to_pixel: Matrix3<f64>,
    },
}

/// The mapping between plane millimetres and image pixels (see the module docs for the convention).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "CameraTable", into = "CameraTable")]
pub struct CameraModel {
    projection: Projection,
}

impl CameraModel {
    /// The plane `width_mm × height_mm` fitted exactly into a `width_px × height_px` image: the plane's
    /// left edge lies on the left edge of pixel column 0 (u = −½), its right edge on the right edge
    /// of the last column (u = width_px − ½), likewise vertically. Scales may differ per axis.
    pub fn for_plane(
        width_mm: f64,
        height_mm: f64,
        width_px: usize,
        height_px: usize,
    ) -> CameraModel {
        let mm_per_px = Vector2::new(width_mm / width_px as f64, height_mm / height_px as f64);
        CameraModel {
            projection: Projection::Affine {
                mm_per_px,
                offset_mm: mm_per_px / 2.0,
            },
        }
    }

    /// Scale + offset form; see [`Projection::Affine`].
    pub fn affine(
        mm_per_px: Vector2<f64>,
        offset_mm: Vector2<f64>,
    ) -> Result<CameraModel, CalibrationError> {
        if !(mm_per_px.x.is_finite()
            && mm_per_px.y.is_finite()
            && mm_per_px.x > 0.0
            && mm_per_px.y > 0.0)
        {
            return Err(CalibrationError::Scale([mm_per_px.x, mm_per_px.y]));
        }
        if !(offset_mm.x.is_finite() && offset_mm.y.is_finite()) {
            return Err(CalibrationError::NotFinite("offset_mm"));
        }
        Ok(CameraModel {
            projection: Projection::Affine {
                mm_per_px,
                offset_mm,
            },
        })
    }

    /// Homography form from a pixel -> mm matrix.
    pub fn homography(to_plane: Matrix3<f64>) -> Result<CameraModel, CalibrationError> {
        if to_plane.iter().any(|x| !x.is_finite()) {
            return Err(CalibrationError::NotFinite("homography"));
        }
        let det = to_plane.determinant();
        let scale = to_plane.norm().powi(3);
        // Relative test: a calibration matrix can be scaled arbitrarily.
        if det.abs() <= 1e-12 * scale {
            return Err(CalibrationError::Singular(det));
        }
        let to_pixel = to_plane
            .try_inverse()
            .ok_or(CalibrationError::Singular(det))?;
        Ok(CameraModel {
            projection: Projection::Homography { to_plane, to_pixel },
        })
    }

    /// The same mapping as a homography (exactly equivalent for the affine form).
    pub fn to_homography(&self) -> CameraModel {
        match self.projection {
            Projection::Homography { .. } => *self,
            Projection::Affine { .. } => CameraModel::homography(self.pixel_to_plane_matrix())
                .expect("a valid affine model has an invertible matrix"),
        }
    }

    pub fn projection(&self) -> &Projection {
        &self.projection
    }

    /// The pixel -> mm matrix of either form.
    pub fn pixel_to_plane_matrix(&self) -> Matrix3<f64> {
        match self.projection {
            Projection::Affine {
                mm_per_px: s,
                offset_mm: o,
            } => Matrix3::new(s.x, 0.0, o.x, 0.0, s.y, o.y, 0.0, 0.0, 1.0),
            Projection::Homography { to_plane, .. } => to_plane,
        }
    }

    /// Where plane point `p_mm` appears in the image (pixel coordinates, see the module docs).
    #[inline]
    pub fn plane_to_pixel(&self, p_mm: Point2<f64>) -> Point2<f64> {
        match &self.projection {
            Projection::Affine {
                mm_per_px: s,
                offset_mm: o,
            } => Point2::new((p_mm.x - o.x) / s.x, (p_mm.y - o.y) / s.y),
            Projection::Homography { to_pixel, .. } => apply(to_pixel, p_mm),
        }
    }

    /// The plane point seen at pixel position `p_px`.
    #[inline]
    pub fn pixel_to_plane(&self, p_px: Point2<f64>) -> Point2<f64> {
        match &self.projection {
            Projection::Affine {
                mm_per_px: s,
                offset_mm: o,
            } => Point2::new(o.x + s.x * p_px.x, o.y + s.y * p_px.y),
            Projection::Homography { to_plane, .. } => apply(to_plane, p_px),
        }
    }

    /// Local pixel size near plane point `p_mm`, in mm along x and y of the image (for converting
    /// radii and areas; exact for the affine form, a finite-difference estimate for a homography).
    pub fn mm_per_px_at(&self, p_mm: Point2<f64>) -> Vector2<f64> {
        match &self.projection {
            Projection::Affine { mm_per_px, .. } => *mm_per_px,
            Projection::Homography { .. } => {
                let c = self.plane_to_pixel(p_mm);
                let dx = self.pixel_to_plane(c + Vector2::new(0.5, 0.0))
                    - self.pixel_to_plane(c - Vector2::new(0.5, 0.0));
                let dy = self.pixel_to_plane(c + Vector2::new(0.0, 0.5))
                    - self.pixel_to_plane(c - Vector2::new(0.0, 0.5));
                Vector2::new(dx.norm(), dy.norm())
            }
        }
    }

    /// Area in square pixels of a disc of radius `radius_mm` centred at `p_mm`.
    pub fn disc_area_px(&self, p_mm: Point2<f64>, radius_mm: f64) -> f64 {
        let s = self.mm_per_px_at(p_mm);
        std::f64::consts::PI * radius_mm * radius_mm / (s.x * s.y)
    }
}

#[inline]
fn apply(m: &Matrix3<f64>, p: Point2<f64>) -> Point2<f64> {
    let h = m * Vector3::new(p.x, p.y, 1.0);
    Point2::new(h.x / h.z, h.y / h.z)
}

/// A scale that TOML may give as one number (square pixels) or as `[x, y]`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(untagged)]
enum Scale {
    Uniform(f64),
    PerAxis([f64; 2]),
}

/// The `[camera]` / calibration TOML table as written by people and tools.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraTable {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mm_per_px: Option<Scale>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    offset_mm: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    homography: Option<[[f64; 3]; 3]>,
}

impl TryFrom<CameraTable> for CameraModel {
    type Error = CalibrationError;

    fn try_from(t: CameraTable) -> Result<CameraModel, CalibrationError> {
        match (t.mm_per_px, t.offset_mm, t.homography) {
            (Some(scale), offset, None) => {
                let s = match scale {
                    Scale::Uniform(s) => Vector2::new(s, s),
                    Scale::PerAxis([x, y]) => Vector2::new(x, y),
                };
                // Default offset: the plane origin on the outer corner of pixel (0, 0), as `for_plane`.
                let o = offset.map(Vector2::from).unwrap_or(s / 2.0);
                CameraModel::affine(s, o)
            }
            (None, None, Some(h)) => CameraModel::homography(Matrix3::from_row_slice(&h.concat())),
            (None, None, None) => Err(CalibrationError::Form("neither")),
            (None, Some(_), None) => Err(CalibrationError::Form("offset_mm without mm_per_px")),
            _ => Err(CalibrationError::Form("both")),
        }
    }
}

impl From<CameraModel> for CameraTable {
    fn from(m: CameraModel) -> CameraTable {
        match m.projection {
            Projection::Affine {
                mm_per_px: s,
                offset_mm: o,
            } => CameraTable {
                mm_per_px: Some(Scale::PerAxis([s.x, s.y])),
                offset_mm: Some([o.x, o.y]),
                homography: None,
            },
            Projection::Homography { to_plane: h, .. } => CameraTable {
                homography: Some([
                    [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
                    [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
                    [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
                ]),
                ..CameraTable::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Point2<f64>, b: Point2<f64>, tol: f64) -> bool {
        (a - b).norm() <= tol
    }

    #[test]
    fn for_plane_puts_plane_edges_on_image_edges() {
        let m = CameraModel::for_plane(141.34, 106.0, 768, 576);
        assert!(close(
            m.plane_to_pixel(Point2::new(0.0, 0.0)),
            Point2::new(-0.5, -0.5),
            1e-9
        ));
        assert!(close(
            m.plane_to_pixel(Point2::new(141.34, 106.0)),
            Point2::new(767.5, 575.5),
            1e-9
        ));
        // The plane centre is the image centre, halfway between the two middle pixels.
        assert!(close(
            m.plane_to_pixel(Point2::new(70.67, 53.0)),
            Point2::new(383.5, 287.5),
            1e-9
        ));
    }

    #[test]
    fn affine_round_trip() {
        let m = CameraModel::for_plane(141.34, 106.0, 768, 576);
        for &(x, y) in &[(0.0, 0.0), (12.3, 45.6), (141.34, 106.0), (-3.0, 200.0)] {
            let p = Point2::new(x, y);
            assert!(close(m.pixel_to_plane(m.plane_to_pixel(p)), p, 1e-9));
        }
    }

    #[test]
    fn homography_round_trip_and_perspective() {
        let h = Matrix3::new(0.18, 0.01, 2.0, -0.005, 0.19, 1.0, 1e-5, 2e-5, 1.0);
        let m = CameraModel::homography(h).unwrap();
        for &(u, v) in &[(0.0, 0.0), (100.5, 20.25), (767.0, 575.0)] {
            let p = Point2::new(u, v);
            assert!(close(m.plane_to_pixel(m.pixel_to_plane(p)), p, 1e-9));
        }
        // A true perspective term makes the pixel size vary across the image.
        let a = m.mm_per_px_at(m.pixel_to_plane(Point2::new(0.0, 0.0)));
        let b = m.mm_per_px_at(m.pixel_to_plane(Point2::new(700.0, 500.0)));
        assert!((a - b).norm() > 1e-3);
    }

    #[test]
    fn homography_built_from_affine_equals_affine() {
        let a = CameraModel::for_plane(141.34, 106.0, 768, 576);
        let h = a.to_homography();
        assert!(matches!(h.projection(), Projection::Homography { .. }));
        for i in 0..50 {
            let p = Point2::new(i as f64 * 3.1 - 5.0, i as f64 * 2.3 - 7.0);
            assert!(close(a.plane_to_pixel(p), h.plane_to_pixel(p), 1e-9));
            assert!(close(a.pixel_to_plane(p), h.pixel_to_plane(p), 1e-9));
        }
        let c = Point2::new(70.0, 50.0);
        assert!((a.mm_per_px_at(c) - h.mm_per_px_at(c)).norm() < 1e-9);
        assert!((a.disc_area_px(c, 1.85) - h.disc_area_px(c, 1.85)).abs() < 1e-6);
    }

    #[derive(Debug, Deserialize)]
    struct File {
        camera: CameraModel,
    }

    #[test]
    fn toml_affine_forms() {
        let f: File =
            toml::from_str("[camera]\nmm_per_px = 0.2\noffset_mm = [1.0, 2.0]\n").unwrap();
        assert!(close(
            f.camera.pixel_to_plane(Point2::new(10.0, 10.0)),
            Point2::new(3.0, 4.0),
            1e-12
        ));
        let f: File = toml::from_str("[camera]\nmm_per_px = [0.2, 0.25]\n").unwrap();
        assert!(close(
            f.camera.pixel_to_plane(Point2::new(0.0, 0.0)),
            Point2::new(0.1, 0.125),
            1e-12
        ));
        let round: File = toml::from_str(&format!(
            "[camera]\n{}",
            toml::to_string(&f.camera).unwrap()
        ))
        .unwrap();
        assert_eq!(round.camera, f.camera);
    }

    #[test]
    fn toml_homography_form() {
        let f: File = toml::from_str(
            "[camera]\nhomography = [[0.2, 0.0, 1.0], [0.0, 0.2, 2.0], [0.0, 0.0, 1.0]]\n",
        )
        .unwrap();
        assert!(close(
            f.camera.pixel_to_plane(Point2::new(10.0, 10.0)),
            Point2::new(3.0, 4.0),
            1e-12
        ));
        let round: File = toml::from_str(&format!(
            "[camera]\n{}",
            toml::to_string(&f.camera).unwrap()
        ))
        .unwrap();
        assert_eq!(round.camera, f.camera);
    }

    #[test]
    fn toml_rejects_bad_tables() {
        let bad = [
            "[camera]\n",
            "[camera]\noffset_mm = [1.0, 2.0]\n",
            "[camera]\nmm_per_px = -0.2\n",
            "[camera]\nmm_per_px = 0.2\nhomography = [[1.0,0.0,0.0],[0.0,1.0,0.0],[0.0,0.0,1.0]]\n",
            "[camera]\nhomography = [[1.0,2.0,3.0],[2.0,4.0,6.0],[0.0,0.0,1.0]]\n",
            "[camera]\nmm_per_pixel = 0.2\n",
        ];
        for text in bad {
            assert!(toml::from_str::<File>(text).is_err(), "accepted: {text}");
        }
        let err = toml::from_str::<File>(bad[4]).unwrap_err().to_string();
        assert!(err.contains("invertible"), "{err}");
    }
}
