//! The realistic camera behind `Renderer` when any effect of `RenderConfig` is on: light that
//! varies over the plane, defocus blur, shot and read noise, a tone curve, fixed-pattern noise,
//! exposure drift and flicker, and the slide's texture (see `RenderConfig` for each one's reason).
//!
//! Cost model: everything that does not move (illumination, texture, pixel gains, the noise-free
//! background and its noise level) is computed once per frame size. A frame is then one pass of
//! integer arithmetic over the background (fixed-point level × exposure + σ × a pre-generated
//! unit-normal noise texture read from a random offset) and a per-pixel float model only inside
//! the discs' blurred footprints.

use crate::model::CameraModel;
use crate::render::{Disc, FrameLayout, RenderConfig, to_linear};
use nalgebra::Vector2;
use rand::{Rng, RngCore};
use rand_pcg::Pcg64Mcg;

/// Frames' worth of noise in the texture (see `render::TEXTURE_FRAMES`).
const NOISE_FRAMES: usize = 3;
/// Unit-normal noise is stored as `N(0, 1) · NOISE_ONE` in an `i8`.
const NOISE_ONE: f32 = 16.0;
/// Background level fixed point: grey × 64 (the per-frame exposure scaling halves it to × 32).
const BASE_ONE: f32 = 64.0;
/// Background noise σ fixed point: grey × 8 (σ up to 31 grey levels).
const SIGMA_ONE: f32 = 8.0;
/// Tone-curve table resolution: linear signal steps of 1/32 grey level, up to 512.
const LUT_PER_LEVEL: f32 = 32.0;
const LUT_MAX: f32 = 512.0;
/// Edge-profile table resolution, entries per pixel of signed distance.
const PROFILE_PER_PX: f64 = 64.0;

pub(crate) struct Optics {
    width: usize,
    height: usize,
    /// Noise-free background output, grey × `BASE_ONE`.
    base: Vec<u16>,
    /// Background noise σ, grey × `SIGMA_ONE`.
    sigma: Vec<u8>,
    /// Linear background signal (illumination × texture × pixel gain × background).
    bg_lin: Vec<f32>,
    /// Illumination × pixel gain: what an object's linear level is multiplied by.
    gain: Vec<f32>,
    noise: Vec<i8>,
    /// Linear signal of pixels a disc already drew in frame `stamp[k]` (touching discs).
    lin: Vec<f32>,
    stamp: Vec<u32>,
    frame: u32,
    /// Linear signal -> output grey, and -> output noise σ.
    tone: Vec<f32>,
    tone_sigma: Vec<f32>,
    /// Blurred edge coverage by signed distance to the rim, from `-profile_reach` px.
    profile: Vec<f32>,
    profile_reach: f64,
}

impl Optics {
    pub fn new(cfg: &RenderConfig, width: usize, height: usize, rng: &mut Pcg64Mcg) -> Optics {
        let n = width * height;
        let gamma = cfg.gamma;
        let uniform = f64::from(cfg.noise);
        let read2 = cfg.read_noise.powi(2) + uniform * (uniform + 1.0) / 3.0;
        let s0 = to_linear(f64::from(cfg.background.0), gamma).max(1e-6);
        let shot2 = cfg.shot_noise.powi(2);
        let lut_len = (LUT_MAX * LUT_PER_LEVEL) as usize + 1;
        let mut tone = Vec::with_capacity(lut_len);
        let mut tone_sigma = Vec::with_capacity(lut_len);
        for k in 0..lut_len {
            let s = (k as f64 / f64::from(LUT_PER_LEVEL)).max(1e-3);
            let out = 255.0 * (s / 255.0).powf(gamma);
            tone.push(out as f32);
            let lin = (read2 + shot2 * s / s0).sqrt();
            tone_sigma.push((lin * gamma * out / s) as f32);
        }

        // Illumination: a linear gradient times a quadratic radial falloff.
        let (hx, hy) = (width as f64 / 2.0, height as f64 / 2.0);
        let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let (ca, sa) = {
            let a = cfg.gradient_angle_deg.to_radians();
            (a.cos(), a.sin())
        };
        let corner2 = hx * hx + hy * hy;
        // Slide texture: six plane waves of random direction, wavelengths 5–40 % of the width.
        let waves: Vec<(f64, f64, f64)> = (0..6)
            .map(|_| {
                let dir = rng.random_range(0.0..std::f64::consts::TAU);
                let k = std::f64::consts::TAU / (width as f64 * rng.random_range(0.05..0.4));
                (
                    k * dir.cos(),
                    k * dir.sin(),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        let wave_amp = cfg.texture / 3f64.sqrt();
        let mut base = Vec::with_capacity(n);
        let mut sigma = Vec::with_capacity(n);
        let mut bg_lin = Vec::with_capacity(n);
        let mut gain = Vec::with_capacity(n);
        let tone_of = |s: f64| {
            let k = ((s as f32 * LUT_PER_LEVEL) as usize).min(lut_len - 1);
            (tone[k], tone_sigma[k])
        };
        for j in 0..height {
            let dy = j as f64 - cy;
            for i in 0..width {
                let dx = i as f64 - cx;
                let light = (1.0 + cfg.gradient * (ca * dx / hx + sa * dy / hy))
                    * (1.0 - cfg.vignetting * (dx * dx + dy * dy) / corner2);
                let prnu = if cfg.fixed_pattern > 0.0 {
                    1.0 + cfg.fixed_pattern * normal(rng)
                } else {
                    1.0
                };
                let tex = if cfg.texture > 0.0 {
                    1.0 + wave_amp
                        * waves
                            .iter()
                            .map(|&(kx, ky, ph)| (kx * i as f64 + ky * j as f64 + ph).cos())
                            .sum::<f64>()
                } else {
                    1.0
                };
                let g = (light * prnu).max(0.0);
                let s = s0 * g * tex;
                let (out, sd) = tone_of(s);
                gain.push(g as f32);
                bg_lin.push(s as f32);
                base.push((out * BASE_ONE).round().clamp(0.0, 255.0 * BASE_ONE) as u16);
                sigma.push((sd * SIGMA_ONE).round().clamp(0.0, 255.0) as u8);
            }
        }
        let noise = (0..n * NOISE_FRAMES)
            .map(|_| {
                (normal(rng) as f32 * NOISE_ONE)
                    .round()
                    .clamp(-127.0, 127.0) as i8
            })
            .collect();

        // Edge profile: a straight edge blurred by the Gaussian PSF and integrated over the
        // pixel's width (the box that the flat renderer's coverage alone stands for).
        let sb = cfg.blur_px;
        let profile_reach = 0.5 + 4.0 * sb + 0.05;
        let len = (2.0 * profile_reach * PROFILE_PER_PX) as usize + 2;
        let profile = (0..len)
            .map(|k| {
                let d = k as f64 / PROFILE_PER_PX - profile_reach;
                if sb == 0.0 {
                    return (0.5 - d).clamp(0.0, 1.0) as f32;
                }
                let steps = 32;
                (0..steps)
                    .map(|s| {
                        let t = -0.5 + (s as f64 + 0.5) / steps as f64;
                        phi(-(d + t) / sb)
                    })
                    .sum::<f64>() as f32
                    / steps as f32
            })
            .collect();
        Optics {
            width,
            height,
            base,
            sigma,
            bg_lin,
            gain,
            noise,
            lin: vec![0.0; n],
            stamp: vec![u32::MAX; n],
            frame: 0,
            tone,
            tone_sigma,
            profile,
            profile_reach,
        }
    }

    pub fn fits(&self, width: usize, height: usize) -> bool {
        (self.width, self.height) == (width, height)
    }

    /// Starts a frame: draws the background at relative exposure `exposure`, returns the noise
    /// offset the discs must use too.
    pub fn background(
        &mut self,
        exposure: f64,
        gamma: f64,
        frame: &mut [u8],
        layout: FrameLayout,
        rng: &mut Pcg64Mcg,
    ) -> usize {
        let (w, h) = (self.width, self.height);
        self.frame = self.frame.wrapping_add(1);
        if self.frame == u32::MAX {
            self.stamp.fill(0);
            self.frame = 1;
        }
        let offset = rng.random_range(0..=self.noise.len() - w * h);
        // out ∝ signal^γ, so a global exposure factor scales the output by exposure^γ: a Q15
        // factor, applied as a 16-bit multiply-high (level × 64 × Q15 >> 16 = level × 32).
        let m = (exposure.max(0.0).powf(gamma) * 32768.0)
            .round()
            .min(65535.0) as u16;
        for j in 0..h {
            let row = &mut frame[j * layout.stride..j * layout.stride + w];
            let base = &self.base[j * w..(j + 1) * w];
            let sigma = &self.sigma[j * w..(j + 1) * w];
            let noise = &self.noise[offset + j * w..offset + (j + 1) * w];
            // 16-bit lanes throughout, so that baseline x86-64 (SSE2) vectorises the loop.
            for (((o, &b), &s), &n) in row.iter_mut().zip(base).zip(sigma).zip(noise) {
                let level = ((u32::from(b) * u32::from(m)) >> 16) as i16;
                // σ × 8 · N × 16 = 128 σN; / 4 = 32 σN, the level's scale (255 · 127 fits an i16).
                let dev = (i16::from(s) * i16::from(n)) >> 2;
                let v = level.saturating_add(dev).saturating_add(16) >> 5;
                *o = v.clamp(0, 255) as u8;
            }
        }
        offset
    }

    /// Draws one disc of linear level `level_lin` over what the frame holds, at exposure
    /// `exposure`, with the frame's noise (`offset` from [`Optics::background`]).
    #[allow(clippy::too_many_arguments)]
    pub fn disc(
        &mut self,
        model: &CameraModel,
        disc: Disc,
        level_lin: f32,
        exposure: f32,
        offset: usize,
        frame: &mut [u8],
        layout: FrameLayout,
    ) {
        let r = disc.radius.get();
        if r.is_nan() || r <= 0.0 {
            return;
        }
        let c = model.plane_to_pixel(disc.centre);
        let du = model.pixel_to_plane(c + Vector2::new(0.5, 0.0))
            - model.pixel_to_plane(c - Vector2::new(0.5, 0.0));
        let dv = model.pixel_to_plane(c + Vector2::new(0.0, 0.5))
            - model.pixel_to_plane(c - Vector2::new(0.0, 0.5));
        let min_scale = du.norm().min(dv.norm());
        if min_scale.is_nan() || min_scale <= 0.0 {
            return;
        }
        let reach = r / min_scale + self.profile_reach + 1.0;
        let (w, h) = (self.width as f64, self.height as f64);
        if c.x + reach < 0.0 || c.y + reach < 0.0 || c.x - reach > w - 1.0 || c.y - reach > h - 1.0
        {
            return;
        }
        let j0 = (c.y - reach).ceil().max(0.0) as usize;
        let j1 = (c.y + reach).floor().min(h - 1.0) as usize;
        let i0 = (c.x - reach).ceil().max(0.0) as usize;
        let i1 = (c.x + reach).floor().min(w - 1.0) as usize;
        let last = self.profile.len() - 1;
        // Pixels deeper inside than the profile's reach are wholly covered; beyond the rim by
        // more than it, untouched: only the band between needs the distance (two square roots).
        let reach_in = (r / max_scale(du, dv) - self.profile_reach).max(0.0);
        let inner2 = (reach_in * min_scale).powi(2);
        let outer2 = ((r / min_scale + self.profile_reach) * max_scale(du, dv)).powi(2);
        let level = level_lin * exposure;
        for j in j0..=j1 {
            let qy = j as f64 - c.y;
            let row = j * layout.stride;
            for i in i0..=i1 {
                let qx = i as f64 - c.x;
                let d2 = (du * qx + dv * qy).norm_squared();
                if d2 >= outer2 {
                    continue;
                }
                let cov = if d2 <= inner2 {
                    1.0
                } else {
                    let q = (qx * qx + qy * qy).sqrt();
                    let dist = d2.sqrt();
                    // Signed distance to the rim in pixels along this radius.
                    let sd = if dist > 0.0 {
                        (dist - r) * q / dist
                    } else {
                        -r / min_scale
                    };
                    let k = (sd + self.profile_reach) * PROFILE_PER_PX;
                    if k >= last as f64 {
                        continue;
                    }
                    if k <= 0.0 {
                        1.0
                    } else {
                        self.profile[k as usize]
                    }
                };
                if cov <= 0.0 {
                    continue;
                }
                let p = self.width * j + i;
                let old = if self.stamp[p] == self.frame {
                    self.lin[p]
                } else {
                    self.bg_lin[p] * exposure
                };
                let s = old + (self.gain[p] * level - old) * cov;
                self.lin[p] = s;
                self.stamp[p] = self.frame;
                let t = ((s * LUT_PER_LEVEL) as usize).min(self.tone.len() - 1);
                let n = f32::from(self.noise[offset + p]) / NOISE_ONE;
                let v = self.tone[t] + self.tone_sigma[t] * n;
                frame[row + i] = (v + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

fn max_scale(du: Vector2<f64>, dv: Vector2<f64>) -> f64 {
    du.norm().max(dv.norm())
}

/// A standard normal deviate (Box–Muller; speed does not matter, it runs once per frame size).
fn normal(rng: &mut Pcg64Mcg) -> f64 {
    let u1 = (f64::from(rng.next_u32()) + 1.0) / 4_294_967_297.0;
    let u2 = f64::from(rng.next_u32()) / 4_294_967_296.0;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The standard normal CDF (Abramowitz–Stegun 7.1.26 erf, |error| < 1.5·10⁻⁷).
fn phi(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}
