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
//!
//! That is the `flat` profile. With any camera effect of `RenderConfig` on (the `realistic`
//! profile), rendering goes through `optics` instead: uneven light, blur, a noise model and a
//! tone curve, still straight into the caller's buffer.

use crate::model::CameraModel;
use crate::optics::Optics;
use nalgebra::{Point2, Vector2};
use pushq_world::Millimetres;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A grey level of an 8-bit image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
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

/// Look of the simulated image: object grey levels, and the camera effects a real sensor behind a
/// lens adds (all off in [`RenderConfig::flat`], typical values in [`RenderConfig::realistic`]).
/// Grey levels are what the camera outputs at the image centre (after gamma, before noise).
/// Loadable from TOML (`profile = "realistic"` plus any field, see [`RenderConfig::from_toml`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    pub background: Grey,
    pub tool: Grey,
    pub ball: Grey,
    /// Flat sensor noise: every pixel gets a uniform integer offset in `[-noise, +noise]` grey
    /// levels (the flat profile's only noise; with other effects on it adds to the read noise).
    pub noise: u8,
    pub seed: u64,
    /// Illumination gradient: the light source is off-axis, so the slide is lit more on one side.
    /// Relative change from the centre to the image edge along `gradient_angle_deg`, e.g. 0.08 for
    /// ±8 %.
    pub gradient: f64,
    /// Direction of increasing light, degrees from the +x (right) axis towards +y (down).
    pub gradient_angle_deg: f64,
    /// Radial vignetting: the lens passes less light off-axis (cos⁴ falloff, mechanical
    /// vignetting), modelled as `1 − vignetting · (r / r_corner)²`: 0.3 makes corners 30 % darker.
    pub vignetting: f64,
    /// Defocus and lens blur: standard deviation of a Gaussian point-spread function, in pixels
    /// (a defocused pillbox convolved with aberrations is close to a Gaussian).
    pub blur_px: f64,
    /// Read noise (amplifier, ADC), standard deviation in grey levels, the same at every level.
    pub read_noise: f64,
    /// Shot noise (photon counting, variance ∝ signal): standard deviation in grey levels at the
    /// background level of the image centre; it scales with √signal.
    pub shot_noise: f64,
    /// Sensor response `out = 255 · (signal / 255)^gamma` (camera or driver tone curve).
    pub gamma: f64,
    /// Fixed-pattern noise (photo-response non-uniformity): each pixel's gain differs from 1 by
    /// this standard deviation, the same in every frame.
    pub fixed_pattern: f64,
    /// Slow exposure drift (lamp warming up, auto-exposure hunting): relative amplitude of a
    /// sinusoid over `drift_frames` frames.
    pub drift: f64,
    pub drift_frames: f64,
    /// Lamp flicker aliased with the exposure: each frame's exposure is off by a uniform random
    /// fraction in `[-flicker, +flicker]`.
    pub flicker: f64,
    /// Slide texture (uneven coating, smudges, dust shadows on the glass): smooth relative
    /// variation of the background's transmission, standard deviation.
    pub texture: f64,
}

impl RenderConfig {
    /// pushq's original look: perfectly even light, sharp focus, uniform ±3 noise. Rendering is
    /// then a memcpy of a noise texture plus the discs.
    pub const fn flat() -> RenderConfig {
        RenderConfig {
            background: Grey(150),
            tool: Grey(40),
            ball: Grey(230),
            noise: 3,
            seed: 0x0070_7573_6871, // "pushq"
            gradient: 0.0,
            gradient_angle_deg: 0.0,
            vignetting: 0.0,
            blur_px: 0.0,
            read_noise: 0.0,
            shot_noise: 0.0,
            gamma: 1.0,
            fixed_pattern: 0.0,
            drift: 0.0,
            drift_frames: 250.0,
            flicker: 0.0,
            texture: 0.0,
        }
    }

    /// A camera over a glass slide as issue 9 measured one: background about 128 in the centre,
    /// ±8 % gradient, corners 30 % darker, 1 px blur, noise σ ≈ 3 grey levels, a mild tone
    /// curve, 0.5 % fixed pattern, 2 % drift over 10 s at 25 frames/s, 0.5 % flicker, 1 %
    /// slide texture.
    pub const fn realistic() -> RenderConfig {
        RenderConfig {
            background: Grey(128),
            tool: Grey(35),
            ball: Grey(200),
            noise: 0,
            seed: 0x0070_7573_6871,
            gradient: 0.08,
            gradient_angle_deg: 30.0,
            vignetting: 0.3,
            blur_px: 1.0,
            read_noise: 2.0,
            shot_noise: 2.2,
            gamma: 0.9,
            fixed_pattern: 0.005,
            drift: 0.02,
            drift_frames: 250.0,
            flicker: 0.005,
            texture: 0.01,
        }
    }

    /// A named profile: `flat` or `realistic`.
    pub fn profile(name: &str) -> Option<RenderConfig> {
        match name {
            "flat" => Some(RenderConfig::flat()),
            "realistic" => Some(RenderConfig::realistic()),
            _ => None,
        }
    }

    /// A camera TOML table: `profile = "flat" | "realistic"` (default flat) and any field of
    /// this struct overriding the profile's value.
    pub fn from_toml(text: &str) -> Result<RenderConfig, CameraConfigError> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| CameraConfigError::Toml(e.message().to_string()))?;
        let base = match table.remove("profile") {
            None => RenderConfig::flat(),
            Some(toml::Value::String(name)) => RenderConfig::profile(&name)
                .ok_or_else(|| CameraConfigError::Profile(name.clone()))?,
            Some(other) => return Err(CameraConfigError::Profile(other.to_string())),
        };
        let mut merged =
            toml::Table::try_from(base).map_err(|e| CameraConfigError::Toml(e.to_string()))?;
        merged.extend(table);
        let cfg: RenderConfig = merged
            .try_into()
            .map_err(|e: toml::de::Error| CameraConfigError::Toml(e.message().to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// `flat`, `realistic`, or the path of a TOML file for [`RenderConfig::from_toml`].
    pub fn from_spec(spec: &str) -> Result<RenderConfig, CameraConfigError> {
        if let Some(cfg) = RenderConfig::profile(spec) {
            return Ok(cfg);
        }
        let text = std::fs::read_to_string(spec).map_err(|e| CameraConfigError::Read {
            path: spec.to_string(),
            message: e.to_string(),
        })?;
        RenderConfig::from_toml(&text).map_err(|e| CameraConfigError::File {
            path: spec.to_string(),
            message: e.to_string(),
        })
    }

    /// Checks every effect is in its physical range.
    pub fn validate(&self) -> Result<(), CameraConfigError> {
        let checks: [(&'static str, f64, f64, f64); 11] = [
            ("gradient", self.gradient, 0.0, 0.9),
            ("vignetting", self.vignetting, 0.0, 0.9),
            ("blur_px", self.blur_px, 0.0, 10.0),
            ("read_noise", self.read_noise, 0.0, 30.0),
            ("shot_noise", self.shot_noise, 0.0, 30.0),
            ("gamma", self.gamma, 0.2, 5.0),
            ("fixed_pattern", self.fixed_pattern, 0.0, 0.2),
            ("drift", self.drift, 0.0, 0.5),
            ("drift_frames", self.drift_frames, 1.0, 1e9),
            ("flicker", self.flicker, 0.0, 0.5),
            ("texture", self.texture, 0.0, 0.2),
        ];
        for (field, v, lo, hi) in checks {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(CameraConfigError::Range { field, lo, hi, v });
            }
        }
        if !self.gradient_angle_deg.is_finite() {
            return Err(CameraConfigError::Range {
                field: "gradient_angle_deg",
                lo: f64::NEG_INFINITY,
                hi: f64::INFINITY,
                v: self.gradient_angle_deg,
            });
        }
        Ok(())
    }

    /// Whether every camera effect is off, so the fast flat renderer applies.
    pub fn is_flat(&self) -> bool {
        self.gradient == 0.0
            && self.vignetting == 0.0
            && self.blur_px == 0.0
            && self.read_noise == 0.0
            && self.shot_noise == 0.0
            && self.gamma == 1.0
            && self.fixed_pattern == 0.0
            && self.drift == 0.0
            && self.flicker == 0.0
            && self.texture == 0.0
    }

    /// Standard deviation of the temporal noise (grey levels) of a pixel whose noise-free output
    /// is `out`: read, shot and the flat uniform noise through the tone curve (quantisation not
    /// included). What a Cramér–Rao bound for this camera needs.
    pub fn noise_sigma(&self, out: f64) -> f64 {
        let uniform = f64::from(self.noise);
        let read2 = self.read_noise.powi(2) + uniform * (uniform + 1.0) / 3.0;
        if self.is_flat() {
            return read2.sqrt();
        }
        let s = to_linear(out, self.gamma);
        let s0 = to_linear(f64::from(self.background.0), self.gamma).max(1e-6);
        let lin = (read2 + self.shot_noise.powi(2) * s / s0).sqrt();
        // d out / d signal of the power law.
        let slope = if s > 0.0 { self.gamma * out / s } else { 1.0 };
        lin * slope
    }
}

/// Output grey level -> linear signal of the tone curve `out = 255 · (s / 255)^gamma`.
pub(crate) fn to_linear(out: f64, gamma: f64) -> f64 {
    255.0 * (out.max(0.0) / 255.0).powf(1.0 / gamma)
}

/// A camera profile or table that cannot be used.
#[derive(Debug, Error, PartialEq)]
pub enum CameraConfigError {
    #[error("camera: unknown profile {0:?} (expected \"flat\", \"realistic\" or a TOML file)")]
    Profile(String),
    #[error("camera: {0}")]
    Toml(String),
    #[error("camera {field}: expected {lo} to {hi}, got {v}")]
    Range {
        field: &'static str,
        lo: f64,
        hi: f64,
        v: f64,
    },
    #[error("{path}: cannot read: {message}")]
    Read { path: String, message: String },
    #[error("{path}: {message}")]
    File { path: String, message: String },
}

impl Default for RenderConfig {
    fn default() -> RenderConfig {
        RenderConfig::flat()
    }
}

/// How many frames' worth of noise the texture holds; the random offset per frame ranges over all
/// but one of them, so consecutive frames see shifted, not identical, noise.
const TEXTURE_FRAMES: usize = 3;

/// Seeded, deterministic Grey8 renderer. Allocates only when the frame size grows.
pub struct Renderer {
    cfg: RenderConfig,
    rng: Pcg64Mcg,
    /// The realistic camera's state for the current frame size (`None` while flat).
    optics: Option<Optics>,
    /// Frames rendered: the clock of the exposure drift.
    frames: u64,
    /// Background + noise, `TEXTURE_FRAMES × pixels` bytes for the current frame size.
    texture: Vec<u8>,
    texture_pixels: usize,
}

impl Renderer {
    pub fn new(cfg: RenderConfig) -> Renderer {
        Renderer {
            rng: Pcg64Mcg::seed_from_u64(cfg.seed),
            optics: None,
            frames: 0,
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
        self.frames += 1;
        if !self.cfg.is_flat() {
            self.render_optics(model, scene, frame, layout);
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

impl Renderer {
    /// The realistic path: see `optics`.
    fn render_optics(
        &mut self,
        model: &CameraModel,
        scene: &Scene<'_>,
        frame: &mut [u8],
        layout: FrameLayout,
    ) {
        let cfg = self.cfg;
        if !self
            .optics
            .as_ref()
            .is_some_and(|o| o.fits(layout.width, layout.height))
        {
            self.optics = Some(Optics::new(
                &cfg,
                layout.width,
                layout.height,
                &mut self.rng,
            ));
        }
        let drift = cfg.drift
            * (std::f64::consts::TAU * self.frames as f64 / cfg.drift_frames.max(1.0)).sin();
        let flicker = if cfg.flicker > 0.0 {
            self.rng.random_range(-cfg.flicker..=cfg.flicker)
        } else {
            0.0
        };
        let exposure = 1.0 + drift + flicker;
        let optics = self.optics.as_mut().expect("built above");
        let offset = optics.background(exposure, cfg.gamma, frame, layout, &mut self.rng);
        let lin = |g: Grey| to_linear(f64::from(g.0), cfg.gamma) as f32;
        if let Some(tool) = scene.tool {
            optics.disc(
                model,
                tool,
                lin(cfg.tool),
                exposure as f32,
                offset,
                frame,
                layout,
            );
        }
        for &centre in scene.balls {
            let disc = Disc {
                centre,
                radius: scene.ball_radius,
            };
            optics.disc(
                model,
                disc,
                lin(cfg.ball),
                exposure as f32,
                offset,
                frame,
                layout,
            );
        }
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
    use nalgebra::Vector2;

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

    fn realistic_quiet() -> RenderConfig {
        RenderConfig {
            read_noise: 0.0,
            shot_noise: 0.0,
            fixed_pattern: 0.0,
            drift: 0.0,
            flicker: 0.0,
            texture: 0.0,
            ..RenderConfig::realistic()
        }
    }

    #[test]
    fn realistic_light_falls_off_towards_the_corners_and_along_the_gradient() {
        let layout = FrameLayout::packed(W, H);
        let scene = Scene {
            tool: None,
            balls: &[],
            ball_radius: Millimetres(1.85),
        };
        let cfg = RenderConfig {
            gradient_angle_deg: 0.0,
            gamma: 1.0,
            ..realistic_quiet()
        };
        let f = render(&scene, cfg, layout);
        let at = |i: usize, j: usize| f64::from(f[j * W + i]);
        assert!(
            (at(W / 2, H / 2) - 128.0).abs() <= 1.0,
            "{}",
            at(W / 2, H / 2)
        );
        // Left and right edges on the centre row: ±8 % times the vignetting at that radius.
        let edge_vig = 1.0 - 0.3 * (384.0f64 * 384.0) / (384.0 * 384.0 + 288.0 * 288.0);
        assert!((at(W - 1, H / 2) - 128.0 * 1.08 * edge_vig).abs() <= 1.5);
        assert!((at(0, H / 2) - 128.0 * 0.92 * edge_vig).abs() <= 1.5);
        // Top-left corner: 30 % darker, and 8 % less light from the gradient.
        assert!((at(0, 0) - 128.0 * 0.7 * 0.92).abs() <= 1.5, "{}", at(0, 0));
    }

    #[test]
    fn realistic_noise_has_the_configured_sigma() {
        let layout = FrameLayout::packed(W, H);
        let scene = Scene {
            tool: None,
            balls: &[],
            ball_radius: Millimetres(1.85),
        };
        let cfg = RenderConfig {
            read_noise: 3.0,
            shot_noise: 4.0,
            gamma: 1.0,
            ..realistic_quiet()
        };
        let quiet = render(&scene, realistic_quiet_gamma1(), layout);
        let f = render(&scene, cfg, layout);
        // Centre patch: signal ≈ background, so σ² = 3² + 4².
        let (mut s, mut s2, mut n) = (0.0, 0.0, 0.0);
        for j in H / 2 - 40..H / 2 + 40 {
            for i in W / 2 - 40..W / 2 + 40 {
                let d = f64::from(f[j * W + i]) - f64::from(quiet[j * W + i]);
                s += d;
                s2 += d * d;
                n += 1.0;
            }
        }
        let sd = (s2 / n - (s / n).powi(2)).sqrt();
        assert!((sd - 5.0).abs() < 0.15, "σ {sd}");
        assert!((cfg.noise_sigma(128.0) - 5.0).abs() < 1e-9);
    }

    fn realistic_quiet_gamma1() -> RenderConfig {
        RenderConfig {
            gamma: 1.0,
            ..realistic_quiet()
        }
    }

    #[test]
    fn realistic_discs_are_blurred_and_centred_after_flat_fielding() {
        let layout = FrameLayout::packed(W, H);
        let cfg = RenderConfig {
            blur_px: 1.5,
            ..realistic_quiet()
        };
        // The model's flat field, unquantised (an 8-bit one has a sawtooth rounding error along
        // the gradient that biases a ratio by a few hundredths of a pixel).
        let flat_field = |i: usize, j: usize| {
            let (dx, dy) = (i as f64 - 383.5, j as f64 - 287.5);
            let a = 30f64.to_radians();
            let light = (1.0 + 0.08 * (a.cos() * dx / 384.0 + a.sin() * dy / 288.0))
                * (1.0 - 0.3 * (dx * dx + dy * dy) / (384.0f64.powi(2) + 288.0f64.powi(2)));
            128.0 * light.powf(0.9)
        };
        // Near a corner, where the light changes fastest.
        let balls = [
            Point2::new(8.37, 7.91),
            Point2::new(70.2, 53.1),
            Point2::new(100.5, 90.3),
        ];
        let scene = Scene {
            tool: None,
            balls: &balls,
            ball_radius: Millimetres(1.85),
        };
        // Read noise dithers the 8-bit rounding, which alone biases a noise-free edge by up to
        // a few hundredths of a pixel; 64 frames average it out.
        let mut r = Renderer::new(RenderConfig {
            read_noise: 1.0,
            ..cfg
        });
        let m = model();
        let mut sums = vec![Vector2::zeros(); balls.len()];
        let mut f = vec![0u8; W * H];
        for _ in 0..64 {
            r.render(&m, &scene, &mut f, layout).unwrap();
            for (b, sum) in balls.iter().zip(&mut sums) {
                let p = m.plane_to_pixel(*b);
                let (mut m0, mut mx, mut my) = (0.0, 0.0, 0.0);
                for j in p.y as usize - 20..=p.y as usize + 20 {
                    for i in p.x as usize - 20..=p.x as usize + 20 {
                        let c = f64::from(f[j * W + i]) / flat_field(i, j) - 1.0;
                        m0 += c;
                        mx += c * i as f64;
                        my += c * j as f64;
                    }
                }
                *sum += Vector2::new(mx / m0, my / m0) - p.coords;
            }
        }
        for (b, sum) in balls.iter().zip(&sums) {
            let e = (sum / 64.0).norm();
            assert!(e < 0.02, "flat-fielded centroid of {b} off by {e} px");
        }
        // Blur: the edge ramps over several pixels, not one.
        let p = m.plane_to_pixel(balls[1]);
        let row = &f[p.y.round() as usize * W..];
        let ramp = (p.x as usize..p.x as usize + 20)
            .filter(|&i| row[i] > 135 && row[i] < 190)
            .count();
        assert!(ramp >= 3, "edge ramp {ramp} px");
    }

    /// Mean of the centre patch of a frame and its pixels' relative deviations from `base`.
    fn centre_patch(f: &[u8], base: &[u8]) -> (f64, Vec<f64>) {
        let (mut sum, mut rel) = (0.0, Vec::new());
        for j in H / 2 - 40..H / 2 + 40 {
            for i in W / 2 - 40..W / 2 + 40 {
                sum += f64::from(f[j * W + i]);
                rel.push(f64::from(f[j * W + i]) / f64::from(base[j * W + i]).max(1.0) - 1.0);
            }
        }
        (sum / rel.len() as f64, rel)
    }

    fn sd(v: &[f64]) -> f64 {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn drift_and_flicker_change_the_exposure_and_the_static_patterns_stay() {
        let layout = FrameLayout::packed(W, H);
        let scene = Scene {
            tool: None,
            balls: &[],
            ball_radius: Millimetres(1.85),
        };
        let quiet = render(&scene, realistic_quiet_gamma1(), layout);
        let frames = |cfg: RenderConfig, n: usize| {
            let mut r = Renderer::new(cfg);
            (0..n)
                .map(|_| {
                    let mut f = vec![0u8; layout.min_len()];
                    r.render(&model(), &scene, &mut f, layout).unwrap();
                    f
                })
                .collect::<Vec<_>>()
        };
        let level = centre_patch(&quiet, &quiet).0;
        // Drift: a sinusoid of ±5 % over 40 frames.
        let drift = frames(
            RenderConfig {
                drift: 0.05,
                drift_frames: 40.0,
                ..realistic_quiet_gamma1()
            },
            40,
        );
        let means: Vec<f64> = drift
            .iter()
            .map(|f| centre_patch(f, &quiet).0 / level)
            .collect();
        let (lo, hi) = means
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &m| (a.min(m), b.max(m)));
        assert!(
            lo < 0.96 && lo > 0.94 && hi > 1.04 && hi < 1.06,
            "drift {lo}–{hi}"
        );
        // Flicker: each frame off by up to ±2 %, at random.
        let flicker = frames(
            RenderConfig {
                flicker: 0.02,
                ..realistic_quiet_gamma1()
            },
            40,
        );
        let means: Vec<f64> = flicker
            .iter()
            .map(|f| centre_patch(f, &quiet).0 / level)
            .collect();
        assert!(means.iter().all(|m| (m - 1.0).abs() <= 0.021), "{means:?}");
        assert!(sd(&means) > 0.005, "flicker σ {}", sd(&means));
        // Fixed-pattern noise and slide texture: the same in every frame, of the configured
        // spread; the texture smooth (neighbouring pixels alike), the pixel gains not.
        for (fixed_pattern, texture) in [(0.02, 0.0), (0.0, 0.02)] {
            let f = frames(
                RenderConfig {
                    fixed_pattern,
                    texture,
                    ..realistic_quiet_gamma1()
                },
                2,
            );
            assert_eq!(f[0], f[1], "static pattern changed between frames");
            let rel = centre_patch(&f[0], &quiet).1;
            let spread = sd(&rel);
            // The centre patch holds a part of the texture's longest waves only.
            let lowest = if texture > 0.0 { 0.005 } else { 0.015 };
            assert!(spread > lowest && spread < 0.025, "spread {spread}");
            let pairs: Vec<(f64, f64)> = rel.windows(2).map(|w| (w[0], w[1])).collect();
            let m = rel.iter().sum::<f64>() / rel.len() as f64;
            let corr = pairs.iter().map(|(a, b)| (a - m) * (b - m)).sum::<f64>()
                / (pairs.len() as f64 * spread * spread);
            if texture > 0.0 {
                assert!(corr > 0.8, "texture neighbour correlation {corr}");
            } else {
                assert!(corr.abs() < 0.2, "pixel gain neighbour correlation {corr}");
            }
        }
    }

    #[test]
    fn camera_tables_start_from_a_profile_and_refuse_bad_values() {
        let c = RenderConfig::from_toml("profile = \"realistic\"\nblur_px = 2.0\n").unwrap();
        assert_eq!(c.blur_px, 2.0);
        assert_eq!(c.vignetting, RenderConfig::realistic().vignetting);
        assert_eq!(RenderConfig::from_toml("").unwrap(), RenderConfig::flat());
        assert!(RenderConfig::flat().is_flat() && !RenderConfig::realistic().is_flat());
        let e = RenderConfig::from_toml("vignetting = 2.0\n").unwrap_err();
        assert!(e.to_string().contains("vignetting"), "{e}");
        assert!(RenderConfig::from_toml("profile = \"sharp\"\n").is_err());
        assert!(RenderConfig::from_toml("blurr_px = 1.0\n").is_err());
        assert!(RenderConfig::from_spec("/nonexistent/camera.toml").is_err());
    }
}
