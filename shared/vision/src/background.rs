//! The background-illumination estimate the tracker measures everything against: a coarse grid
//! of robust block levels computed from the frame itself (a flat field), interpolated bilinearly,
//! plus the frame's background noise. Lighting gradients, vignetting and exposure changes then
//! cancel in every contrast `pixel / background − 1`.

use crate::blob::GreyView;

/// Samples per block side (the block is sampled on a `SAMPLES × SAMPLES` lattice).
const SAMPLES: usize = 8;
/// A block whose level is this far (relative) from its neighbours' median is mostly covered by
/// objects (a cluster of balls, the tool) and takes the neighbours' level instead. Smooth
/// lighting changes far less between neighbouring blocks.
const OUTLIER: f64 = 0.2;

/// Block levels of one frame and what they say about the frame.
#[derive(Clone, Debug, Default)]
pub(crate) struct Background {
    /// Block side, frame pixels.
    block: usize,
    nx: usize,
    ny: usize,
    /// Level of each block (row-major), at the block's centre.
    level: Vec<f32>,
    /// Background noise: standard deviation in grey levels (robust, pooled over blocks).
    pub sigma: f64,
    /// Blocks replaced by their neighbours' level.
    pub repaired: usize,
    samples: Vec<u8>,
    spreads: Vec<f32>,
    scratch: Vec<f32>,
    /// With a reference frame: its block means (for `block`), and this frame's exposure
    /// relative to it.
    reference_levels: Vec<f32>,
    reference_block: usize,
    pub exposure: f32,
}

impl Background {
    /// Estimates the background of `view` with blocks of `block` pixels, from the frame alone
    /// or, given one, from an empty-slide `reference` of the same size scaled to this frame.
    pub fn estimate(&mut self, view: &GreyView<'_>, block: usize, reference: Option<&Reference>) {
        let block = block.max(SAMPLES);
        self.block = block;
        self.nx = view.width.div_ceil(block);
        self.ny = view.height.div_ceil(block);
        self.level.clear();
        self.spreads.clear();
        for by in 0..self.ny {
            let (j0, j1) = (by * block, ((by + 1) * block).min(view.height));
            for bx in 0..self.nx {
                let (i0, i1) = (bx * block, ((bx + 1) * block).min(view.width));
                self.samples.clear();
                for sj in 0..SAMPLES {
                    let j = j0 + (2 * sj + 1) * (j1 - j0) / (2 * SAMPLES);
                    let row = &view.data[j * view.stride..];
                    for si in 0..SAMPLES {
                        self.samples
                            .push(row[i0 + (2 * si + 1) * (i1 - i0) / (2 * SAMPLES)]);
                    }
                }
                let n = self.samples.len();
                let median = f32::from(*self.samples.select_nth_unstable(n / 2).1);
                // Spread: median absolute deviation, then the mean of the samples within 3
                // robust σ of the median (objects' pixels are far outside), which is less
                // noisy than the median and not pulled by a ball's few bright samples.
                self.scratch.clear();
                self.scratch
                    .extend(self.samples.iter().map(|&v| (f32::from(v) - median).abs()));
                let mad = *self.scratch.select_nth_unstable_by(n / 2, f32::total_cmp).1;
                let sd = (1.4826 * mad).max(0.5);
                let (mut sum, mut count) = (0.0f32, 0.0f32);
                for &v in &self.samples {
                    let v = f32::from(v);
                    if (v - median).abs() <= 3.0 * sd {
                        sum += v;
                        count += 1.0;
                    }
                }
                self.level
                    .push(if count > 0.0 { sum / count } else { median });
                self.spreads.push(sd);
            }
        }
        let n = self.spreads.len();
        self.sigma = if n > 0 {
            f64::from(*self.spreads.select_nth_unstable_by(n / 2, f32::total_cmp).1)
        } else {
            0.0
        };
        match reference {
            Some(r) => self.scale_reference(r, view),
            None => self.repair(),
        }
    }

    /// With a reference: the illumination's shape is the reference's, and this frame only
    /// scales it (exposure drift, flicker). The scale is the median ratio of the frame's block
    /// levels to the reference's, which the few blocks objects cover do not move.
    fn scale_reference(&mut self, r: &Reference, view: &GreyView<'_>) {
        let block = self.block;
        if self.reference_block != block || self.reference_levels.len() != self.level.len() {
            self.reference_levels.clear();
            for by in 0..self.ny {
                let (j0, j1) = (by * block, ((by + 1) * block).min(view.height));
                for bx in 0..self.nx {
                    let (i0, i1) = (bx * block, ((bx + 1) * block).min(view.width));
                    let mut sum = 0f64;
                    for j in j0..j1 {
                        sum += r.level[j * r.width + i0..j * r.width + i1]
                            .iter()
                            .map(|&v| f64::from(v))
                            .sum::<f64>();
                    }
                    let n = ((j1 - j0) * (i1 - i0)).max(1) as f64;
                    self.reference_levels.push((sum / n) as f32);
                }
            }
            self.reference_block = block;
        }
        self.scratch.clear();
        self.scratch.extend(
            self.level
                .iter()
                .zip(&self.reference_levels)
                .map(|(&l, &r)| l / r.max(1.0)),
        );
        let n = self.scratch.len();
        self.exposure = if n > 0 {
            *self.scratch.select_nth_unstable_by(n / 2, f32::total_cmp).1
        } else {
            1.0
        };
        for (l, &r) in self.level.iter_mut().zip(&self.reference_levels) {
            *l = r * self.exposure;
        }
        self.repaired = 0;
    }

    /// Replaces blocks that differ from the median of their neighbours by more than `OUTLIER`.
    fn repair(&mut self) {
        let (nx, ny) = (self.nx, self.ny);
        self.repaired = 0;
        if nx * ny < 4 {
            return;
        }
        let original = std::mem::take(&mut self.scratch);
        let mut original = original;
        original.clear();
        original.extend_from_slice(&self.level);
        let mut around = Vec::with_capacity(8);
        for by in 0..ny {
            for bx in 0..nx {
                around.clear();
                for y in by.saturating_sub(1)..=(by + 1).min(ny - 1) {
                    for x in bx.saturating_sub(1)..=(bx + 1).min(nx - 1) {
                        if (x, y) != (bx, by) {
                            around.push(original[y * nx + x]);
                        }
                    }
                }
                let m = around.len() / 2;
                let med = *around.select_nth_unstable_by(m, f32::total_cmp).1;
                let k = by * nx + bx;
                if (f64::from(original[k]) - f64::from(med)).abs() > OUTLIER * f64::from(med) {
                    self.level[k] = med;
                    self.repaired += 1;
                }
            }
        }
        self.scratch = original;
    }

    /// Interpolated background level at pixel `(x, y)`: bilinear between block centres, linear
    /// extrapolation beyond the outer ones (light keeps falling off towards the corners).
    pub fn at(&self, x: f64, y: f64) -> f64 {
        if self.level.is_empty() {
            return 0.0;
        }
        let b = self.block as f64;
        let axis = |p: f64, n: usize| -> (usize, usize, f64) {
            if n == 1 {
                return (0, 0, 0.0);
            }
            let t = (p + 0.5) / b - 0.5;
            let k = (t.floor().max(0.0) as usize).min(n - 2);
            (k, k + 1, t - k as f64)
        };
        let (x0, x1, tx) = axis(x, self.nx);
        let (y0, y1, ty) = axis(y, self.ny);
        let l = |x: usize, y: usize| f64::from(self.level[y * self.nx + x]);
        let top = l(x0, y0) + (l(x1, y0) - l(x0, y0)) * tx;
        let bottom = l(x0, y1) + (l(x1, y1) - l(x0, y1)) * tx;
        (top + (bottom - top) * ty).max(1.0)
    }

    /// Block grid: columns, rows, side in pixels and row-major levels (for threshold maps).
    pub fn grid(&self) -> (usize, usize, usize, &[f32]) {
        (self.nx, self.ny, self.block, &self.level)
    }

    /// Median block level (the frame's typical background).
    pub fn typical(&self) -> f64 {
        let mut v: Vec<f32> = self.level.clone();
        if v.is_empty() {
            return 0.0;
        }
        let m = v.len() / 2;
        f64::from(*v.select_nth_unstable_by(m, f32::total_cmp).1)
    }

    /// Range of the block levels: lowest and highest.
    pub fn range(&self) -> (f64, f64) {
        self.level
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), &v| {
                (lo.min(f64::from(v)), hi.max(f64::from(v)))
            })
    }

    /// The planar model of the background over a window centred at `(x, y)`, as the inverse
    /// level and its gradient (contrast weights are `pixel × inverse − 1`).
    pub fn local(&self, x: f64, y: f64) -> Local {
        let h = (self.block as f64 / 4.0).max(2.0);
        let b = self.at(x, y);
        let gx = (self.at(x + h, y) - self.at(x - h, y)) / (2.0 * h);
        let gy = (self.at(x, y + h) - self.at(x, y - h)) / (2.0 * h);
        let inv = 1.0 / b;
        Local {
            x,
            y,
            level: b,
            inv: inv as f32,
            dinv_dx: (-gx * inv * inv) as f32,
            dinv_dy: (-gy * inv * inv) as f32,
        }
    }
}

/// An empty-slide reference frame (e.g. the mean of many frames `pushq-calibrate reference`
/// captured): the illumination, the slide's texture and each pixel's gain, without objects.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    pub(crate) width: usize,
    pub(crate) height: usize,
    /// Grey level per pixel (fractional: an average).
    pub(crate) level: Vec<f32>,
    /// Its inverse, the per-pixel flat field the fit divides by.
    pub(crate) inv: Vec<f32>,
}

impl Reference {
    /// A reference from `width × height` grey levels, row-major; `None` if the sizes disagree
    /// or a level is not a positive finite number.
    pub fn new(width: usize, height: usize, level: Vec<f32>) -> Option<Reference> {
        if level.len() != width * height || !level.iter().all(|v| v.is_finite() && *v > 0.0) {
            return None;
        }
        let inv = level.iter().map(|&v| 1.0 / v.max(1.0)).collect();
        Some(Reference {
            width,
            height,
            level,
            inv,
        })
    }

    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The level of pixel `(i, j)`.
    pub fn level(&self, i: usize, j: usize) -> f32 {
        self.level[j * self.width + i]
    }
}

/// The background near one object, linearised: `1 / level` at `(x, y)` and its gradient.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Local {
    pub x: f64,
    pub y: f64,
    pub level: f64,
    pub inv: f32,
    pub dinv_dx: f32,
    pub dinv_dy: f32,
}

impl Local {
    /// `1 / level` at the start of row `j` (column `i`), and its step per column.
    #[inline]
    pub fn row(&self, i: usize, j: usize) -> (f32, f32) {
        let start = self.inv
            + self.dinv_dx * (i as f64 - self.x) as f32
            + self.dinv_dy * (j as f64 - self.y) as f32;
        (start, self.dinv_dx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_is_recovered_and_a_covered_block_repaired() {
        let (w, h) = (320, 240);
        let mut img: Vec<u8> = (0..w * h)
            .map(|k| {
                let (i, j) = ((k % w) as f64, (k / w) as f64);
                (100.0 + 0.1 * i + 0.05 * j).round() as u8
            })
            .collect();
        // A bright square covering one block.
        for j in 80..120 {
            for i in 80..120 {
                img[j * w + i] = 250;
            }
        }
        let view = GreyView {
            data: &img,
            width: w,
            height: h,
            stride: w,
        };
        let mut bg = Background::default();
        bg.estimate(&view, 40, None);
        assert!(bg.repaired >= 1);
        for (x, y) in [(0.0, 0.0), (120.0, 120.0), (319.0, 239.0), (200.0, 30.0)] {
            let expect = 100.0 + 0.1 * x + 0.05 * y;
            assert!(
                (bg.at(x, y) - expect).abs() < 1.0,
                "at ({x}, {y}): {} vs {expect}",
                bg.at(x, y)
            );
        }
        // The ramp within a block (4 grey levels) is all the spread there is.
        assert!(bg.sigma <= 2.0, "{}", bg.sigma);
    }
}
