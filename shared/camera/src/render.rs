//! The simulator's camera: draws the tool (dark disc) and balls (light discs) on a grey, noisy
//! background directly into a caller's Grey8 buffer (e.g. a loaned shared-memory slice).
//!
//! Cost model: the background and noise come from a pre-generated noise texture copied row by row
//! from a random offset (a memcpy per frame); only pixels inside a disc's bounding box get per-pixel
//! work, and only pixels on a disc's rim get a coverage computed (see `draw_disc`). That coverage
//! is the only blur: each edge ramps over one pixel, which is what a 1-pixel box filter applied to
//! the ideal disc gives and close to a sharp lens on a real sensor. The coverage conserves area
//! and is symmetric, so the intensity-weighted centroid of a disc (relative to the background)
//! sits at `CameraModel::plane_to_pixel(centre)`.

use crate::model::CameraModel;
use nalgebra::{Point2, Vector2};
use pushq_world::Millimetres;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use thiserror::Error;

/// A grey level of an 8-bit image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grey(pub u8);

/// A frame buffer does not fit the layout it came with.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum RenderError {
    #[error("frame layout: stride {stride} is smaller than width {width}")]
    Stride { width: usize, stride: usize },
    #[error(
        "frame buffer: {len} bytes is too small for {width}×{height} with stride {stride} (need {need})"
    )]
    Buffer {
        len: usize,
        need: usize,
        width: usize,
        height: usize,
        stride: usize,
    },
}

/// Geometry of a Grey8 buffer: `height` rows of `width` pixels, row `j` starting at byte `j * stride`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameLayout {
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

impl FrameLayout {
    /// Rows without padding.
    pub const fn packed(width: usize, height: usize) -> FrameLayout {
        FrameLayout {
            width,
            height,
            stride: width,
        }
    }

    /// Bytes a buffer needs (the last row need not be padded).
    pub const fn min_len(&self) -> usize {
        if self.height == 0 {
            0
        } else {
            (self.height - 1) * self.stride + self.width
        }
    }

    /// Checks a buffer of `len` bytes against this layout.
    pub fn check(&self, len: usize) -> Result<(), RenderError> {
        if self.stride < self.width {
            return Err(RenderError::Stride {
                width: self.width,
                stride: self.stride,
            });
        }
        if len < self.min_len() {
            return Err(RenderError::Buffer {
                len,
                need: self.min_len(),
                width: self.width,
                height: self.height,
                stride: self.stride,
            });
        }
        Ok(())
    }
}

/// A disc on the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disc {
    pub centre: Point2<f64>,
    pub radius: Millimetres,
}

/// What the camera sees: the tool (if in view) and equal balls, all in plane millimetres.
#[derive(Clone, Copy, Debug)]
pub struct Scene<'a> {
    pub tool: Option<Disc>,
    pub balls: &'a [Point2<f64>],
    pub ball_radius: Millimetres,
}

/// Look of the simulated image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderConfig {
    pub background: Grey,
    pub tool: Grey,
    pub ball: Grey,
    /// Sensor noise: every pixel gets a uniform integer offset in `[-noise, +noise]` grey levels.
    pub noise: u8,
    pub seed: u64,
}

impl Default for RenderConfig {
    fn default() -> RenderConfig {
        RenderConfig {
            background: Grey(150),
            tool: Grey(40),
            ball: Grey(230),
            noise: 3,
            seed: 0x0070_7573_6871, // "pushq"
        }
    }
}

/// How many frames' worth of noise the texture holds; the random offset per frame ranges over all
/// but one of them, so consecutive frames see shifted, not identical, noise.
const TEXTURE_FRAMES: usize = 3;

/// Seeded, deterministic Grey8 renderer. Allocates only when the frame size grows.
pub struct Renderer {
    cfg: RenderConfig,
    rng: Pcg64Mcg,
    /// Background + noise, `TEXTURE_FRAMES × pixels` bytes for the current frame size.
    texture: Vec<u8>,
    texture_pixels: usize,
}

impl Renderer {
    pub fn new(cfg: RenderConfig) -> Renderer {
        Renderer {
            rng: Pcg64Mcg::seed_from_u64(cfg.seed),
            cfg,
            texture: Vec::new(),
            texture_pixels: 0,
        }
    }

    pub fn config(&self) -> &RenderConfig {
        &self.cfg
    }

    fn ensure_texture(&mut self, pixels: usize) {
        if self.texture_pixels >= pixels && !self.texture.is_empty() {
            return;
        }
        let bg = i32::from(self.cfg.background.0);
        let a = i32::from(self.cfg.noise);
        let len = pixels * TEXTURE_FRAMES;
        self.texture.clear();
        self.texture.reserve_exact(len);
        for _ in 0..len {
            let n = if a == 0 {
                0
            } else {
                self.rng.random_range(-a..=a)
            };
            self.texture.push((bg + n).clamp(0, 255) as u8);
        }
        self.texture_pixels = pixels;
    }

    /// Draws `scene` as seen through `model` into `frame` (Grey8, `layout`). Bytes between `width`
    /// and `stride` are left untouched. Discs partly or wholly outside the image are clipped.
    pub fn render(
        &mut self,
        model: &CameraModel,
        scene: &Scene<'_>,
        frame: &mut [u8],
        layout: FrameLayout,
    ) -> Result<(), RenderError> {
        layout.check(frame.len())?;
        let (w, h) = (layout.width, layout.height);
        if w == 0 || h == 0 {
            return Ok(());
        }
        self.ensure_texture(w * h);
        let max_offset = self.texture.len() - w * h;
        let offset = self.rng.random_range(0..=max_offset);
        let noise = &self.texture[offset..offset + w * h];
        for j in 0..h {
            frame[j * layout.stride..j * layout.stride + w]
                .copy_from_slice(&noise[j * w..(j + 1) * w]);
        }
        let bg = f32::from(self.cfg.background.0);
        if let Some(tool) = scene.tool {
            draw_disc(model, tool, self.cfg.tool, bg, noise, frame, layout);
        }
        for &centre in scene.balls {
            let disc = Disc {
                centre,
                radius: scene.ball_radius,
            };
            draw_disc(model, disc, self.cfg.ball, bg, noise, frame, layout);
        }
        Ok(())
    }
}

/// Composites one disc over what is already in `frame`. The disc's own noise is the texture's
/// deviation from the background, so noise stays the same per pixel whatever covers it.
///
/// Coverage is analytic: the model is linearised at the disc centre (exact for the affine form;
/// over a disc of a few tens of pixels a homography's curvature is negligible), the signed distance
/// `d` of a pixel centre to the rim is measured in pixels, and the pixel is covered
/// `clamp(½ − d, 0, 1)`, which is exact for a straight edge along a pixel row or column, conserves
/// the disc's area, and is symmetric about the centre, so centroids are unbiased.
fn draw_disc(
    model: &CameraModel,
    disc: Disc,
    level: Grey,
    bg: f32,
    noise: &[u8],
    frame: &mut [u8],
    layout: FrameLayout,
) {
    let r = disc.radius.get();
    if r.is_nan() || r <= 0.0 {
        return;
    }
    let c = model.plane_to_pixel(disc.centre);
    // Columns of the pixel -> mm Jacobian at the centre.
    let du = model.pixel_to_plane(c + Vector2::new(0.5, 0.0))
        - model.pixel_to_plane(c - Vector2::new(0.5, 0.0));
    let dv = model.pixel_to_plane(c + Vector2::new(0.0, 0.5))
        - model.pixel_to_plane(c - Vector2::new(0.0, 0.5));
    let min_scale = du.norm().min(dv.norm());
    let max_scale = du.norm().max(dv.norm());
    if min_scale.is_nan() || min_scale <= 0.0 {
        return;
    }
    // A pixel centre deeper than a pixel's half diagonal inside (or outside) the rim is wholly in
    // (or out); only the band between needs the distance computed.
    let half_diag = std::f64::consts::FRAC_1_SQRT_2 * max_scale;
    let inner2 = (r - half_diag).max(0.0).powi(2);
    let outer2 = (r + half_diag).powi(2);
    // Pixel offsets q reaching the outer band satisfy qᵀ M q ≤ outer², M = JᵀJ: an ellipse,
    // scanned row by row over its exact span.
    let (m00, m01, m11) = (du.norm_squared(), du.dot(&dv), dv.norm_squared());
    let det = m00 * m11 - m01 * m01;
    if det.is_nan() || det <= 0.0 {
        return;
    }
    let reach_y = (outer2 * m00 / det).sqrt();
    let reach_x = (outer2 * m11 / det).sqrt();
    let (w, h) = (layout.width as f64, layout.height as f64);
    if !(c.x + reach_x >= 0.0
        && c.y + reach_y >= 0.0
        && c.x - reach_x <= w - 1.0
        && c.y - reach_y <= h - 1.0)
    {
        return;
    }
    let j0 = (c.y - reach_y).ceil().max(0.0) as usize;
    let j1 = (c.y + reach_y).floor().min(h - 1.0) as usize;
    let delta = i16::from(level.0) - bg as i16;
    let level = f32::from(level.0);
    // Columns i with m00·qx² + 2·m01·qy·qx + m11·qy² ≤ radius², qx = i − c.x, as a float range.
    let span = |qy: f64, radius2: f64| {
        let half_b = m01 * qy;
        let d = half_b * half_b - m00 * (m11 * qy * qy - radius2);
        (d >= 0.0).then(|| {
            let root = d.sqrt();
            (c.x + (-half_b - root) / m00, c.x + (-half_b + root) / m00)
        })
    };
    let clip_lo = |x: f64| x.ceil().max(0.0) as usize;
    let clip_hi = |x: f64| x.floor().min(w - 1.0) as usize;
    for j in j0..=j1 {
        let row = j * layout.stride;
        let nrow = j * layout.width;
        let qy = j as f64 - c.y;
        let Some((lo, hi)) = span(qy, outer2) else {
            continue;
        };
        if hi < 0.0 || lo > w - 1.0 {
            continue;
        }
        let (i0, i1) = (clip_lo(lo), clip_hi(hi));
        if i1 < i0 {
            continue;
        }
        // Fully covered run: the pixel is the disc's level plus its noise, whatever was under it.
        let (k0, k1) = match span(qy, inner2) {
            Some((a, b)) if inner2 > 0.0 && b >= 0.0 && a <= w - 1.0 => {
                let (k0, k1) = (clip_lo(a).max(i0), clip_hi(b).min(i1));
                if k1 >= k0 {
                    (k0, k1 + 1)
                } else {
                    (i1 + 1, i1 + 1)
                }
            }
            _ => (i1 + 1, i1 + 1),
        };
        let out = &mut frame[row + k0.min(i1 + 1)..row + k1.min(i1 + 1)];
        let src = &noise[nrow + k0.min(i1 + 1)..nrow + k1.min(i1 + 1)];
        for (o, &n) in out.iter_mut().zip(src) {
            *o = (i16::from(n) + delta).clamp(0, 255) as u8;
        }
        for i in (i0..k0.min(i1 + 1)).chain(k1.min(i1 + 1)..=i1) {
            let qx = i as f64 - c.x;
            let d2 = (du * qx + dv * qy).norm_squared();
            let coverage = if d2 >= outer2 {
                continue;
            } else if d2 <= inner2 {
                1.0
            } else {
                let q = (qx * qx + qy * qy).sqrt();
                // Signed distance to the rim in pixels along this radius.
                let sd = q * (1.0 - r / d2.sqrt());
                let cov = (0.5 - sd).clamp(0.0, 1.0) as f32;
                if cov == 0.0 {
                    continue;
                }
                cov
            };
            let old = f32::from(frame[row + i]);
            let own = level + (f32::from(noise[nrow + i]) - bg);
            // `as u8` saturates, and + ½ rounds the non-negative values that remain.
            frame[row + i] = (old + (own - old) * coverage + 0.5) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 768;
    const H: usize = 576;

    fn model() -> CameraModel {
        CameraModel::for_plane(141.34, 106.0, W, H)
    }

    fn render(scene: &Scene<'_>, cfg: RenderConfig, layout: FrameLayout) -> Vec<u8> {
        let mut frame = vec![7u8; layout.min_len()];
        Renderer::new(cfg)
            .render(&model(), scene, &mut frame, layout)
            .unwrap();
        frame
    }

    /// Intensity-weighted centroid of |pixel − background| in a window.
    fn centroid(
        frame: &[u8],
        layout: FrameLayout,
        around: Point2<f64>,
        half: i64,
        bg: f64,
    ) -> (Point2<f64>, f64) {
        let (mut m0, mut mx, mut my) = (0.0, 0.0, 0.0);
        for j in
            (around.y as i64 - half).max(0)..=(around.y as i64 + half).min(layout.height as i64 - 1)
        {
            for i in (around.x as i64 - half).max(0)
                ..=(around.x as i64 + half).min(layout.width as i64 - 1)
            {
                let v = (f64::from(frame[j as usize * layout.stride + i as usize]) - bg).abs();
                m0 += v;
                mx += v * i as f64;
                my += v * j as f64;
            }
        }
        (Point2::new(mx / m0, my / m0), m0)
    }

    #[test]
    fn background_is_grey_with_bounded_noise_and_padding_untouched() {
        let layout = FrameLayout {
            width: W,
            height: H,
            stride: W + 16,
        };
        let scene = Scene {
            tool: None,
            balls: &[],
            ball_radius: Millimetres(1.85),
        };
        let f = render(&scene, RenderConfig::default(), layout);
        let mut sum = 0u64;
        let mut distinct = std::collections::HashSet::new();
        for j in 0..H {
            for i in 0..W {
                let v = f[j * layout.stride + i];
                assert!((147..=153).contains(&v), "pixel ({i}, {j}) = {v}");
                sum += u64::from(v);
                distinct.insert(v);
            }
            if j + 1 < H {
                assert!(
                    f[j * layout.stride + W..(j + 1) * layout.stride]
                        .iter()
                        .all(|&b| b == 7)
                );
            }
        }
        let mean = sum as f64 / (W * H) as f64;
        assert!((mean - 150.0).abs() < 0.05, "mean {mean}");
        assert_eq!(distinct.len(), 7, "noise should use all of ±3");
    }

    #[test]
    fn discs_have_their_levels_and_centroids_at_the_model_position() {
        let layout = FrameLayout::packed(W, H);
        let tool = Disc {
            centre: Point2::new(40.123, 60.456),
            radius: Millimetres(2.75),
        };
        let balls = [Point2::new(80.31, 20.77), Point2::new(100.05, 90.9)];
        let scene = Scene {
            tool: Some(tool),
            balls: &balls,
            ball_radius: Millimetres(1.85),
        };
        let cfg = RenderConfig {
            noise: 0,
            ..RenderConfig::default()
        };
        let f = render(&scene, cfg, layout);
        let m = model();
        let tp = m.plane_to_pixel(tool.centre);
        assert_eq!(f[tp.y.round() as usize * W + tp.x.round() as usize], 40);
        let (c, mass) = centroid(&f, layout, tp, 20, 150.0);
        assert!((c - tp).norm() < 0.02, "tool centroid {c} vs {tp}");
        // Mass = area × contrast: checks the coverage is an area, not a hard edge.
        let expect = m.disc_area_px(tool.centre, 2.75) * 110.0;
        assert!(
            (mass / expect - 1.0).abs() < 0.01,
            "mass {mass} vs {expect}"
        );
        for b in balls {
            let bp = m.plane_to_pixel(b);
            assert_eq!(f[bp.y.round() as usize * W + bp.x.round() as usize], 230);
            let (c, _) = centroid(&f, layout, bp, 15, 150.0);
            assert!((c - bp).norm() < 0.02, "ball centroid {c} vs {bp}");
        }
        // Edges are anti-aliased: some pixels lie strictly between background and ball.
        assert!(f.iter().any(|&v| v > 160 && v < 220));
    }

    #[test]
    fn seeded_and_deterministic_but_noise_changes_between_frames() {
        let layout = FrameLayout::packed(W, H);
        let balls = [Point2::new(10.0, 10.0)];
        let scene = Scene {
            tool: None,
            balls: &balls,
            ball_radius: Millimetres(1.85),
        };
        let mut a = Renderer::new(RenderConfig::default());
        let mut b = Renderer::new(RenderConfig::default());
        let (mut fa, mut fb) = (vec![0u8; W * H], vec![0u8; W * H]);
        a.render(&model(), &scene, &mut fa, layout).unwrap();
        b.render(&model(), &scene, &mut fb, layout).unwrap();
        assert_eq!(fa, fb);
        let first = fa.clone();
        a.render(&model(), &scene, &mut fa, layout).unwrap();
        assert_ne!(fa, first);
        let mut c = Renderer::new(RenderConfig {
            seed: 1,
            ..RenderConfig::default()
        });
        c.render(&model(), &scene, &mut fb, layout).unwrap();
        assert_ne!(fb, first);
    }

    #[test]
    fn discs_at_and_beyond_the_edge_are_clipped() {
        let layout = FrameLayout::packed(W, H);
        let balls = [
            Point2::new(141.0, 50.0),
            Point2::new(-1.0, -1.0),
            Point2::new(500.0, 500.0),
        ];
        let scene = Scene {
            tool: None,
            balls: &balls,
            ball_radius: Millimetres(1.85),
        };
        let f = render(
            &scene,
            RenderConfig {
                noise: 0,
                ..RenderConfig::default()
            },
            layout,
        );
        let p = model().plane_to_pixel(balls[0]);
        assert_eq!(f[p.y.round() as usize * W + W - 1], 230);
        assert_eq!(f[0], 230);
    }

    #[test]
    fn rejects_short_buffers_and_bad_strides() {
        let scene = Scene {
            tool: None,
            balls: &[],
            ball_radius: Millimetres(1.85),
        };
        let mut r = Renderer::new(RenderConfig::default());
        let mut buf = vec![0u8; 100];
        assert!(matches!(
            r.render(&model(), &scene, &mut buf, FrameLayout::packed(20, 20)),
            Err(RenderError::Buffer { need: 400, .. })
        ));
        assert!(matches!(
            r.render(
                &model(),
                &scene,
                &mut buf,
                FrameLayout {
                    width: 10,
                    height: 5,
                    stride: 5
                }
            ),
            Err(RenderError::Stride { .. })
        ));
    }
}
