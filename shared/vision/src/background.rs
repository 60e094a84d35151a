//! The background-illumination estimate the tracker measures everything against: a coarse grid
//! of robust block levels computed from the frame itself (a flat field), interpolated bilinearly,
//! plus the frame's background noise. Lighting gradients, vignetting and exposure changes then
//! cancel in every contrast `pixel / background − 1`.

use crate::blob::GreyView;

/// Samples per block side (the block is sampled on a `SAMPLES × SAMPLES` lattice).
const SAMPLES: usize = 8;
// A block's histogram counts its samples in bytes.
const _: () = assert!(SAMPLES * SAMPLES <= u8::MAX as usize);
/// A block whose level is this far (relative) from what its neighbours predict (see `repair`)
/// is mostly covered by objects (a cluster of balls, the tool) and takes the prediction
/// instead. Smooth light departs from a straight line over three blocks by about 1 % (35 %
/// vignetting, the corner of a 640 × 480 frame) and a prediction's noise is 1–2 %; a clean
/// block replaced by mistake gets that prediction, as good. A border block under a
/// five-ball cluster read 6 % bright (contrast 0.34 measured for 0.49).
const OUTLIER: f64 = 0.05;
/// A block whose sample spread is within this many times the frame's noise is clean: most of
/// it is background, and a trimmed mean about its median is its level.
const CLEAN_SPREAD: f32 = 2.0;
/// Mean-shift steps towards a block's background mode.
const MODE_STEPS: usize = 3;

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
    /// Every block's samples, `SAMPLES²` per block, row-major blocks.
    all_samples: Vec<u8>,
    medians: Vec<f32>,
    spreads: Vec<f32>,
    /// Median block level, computed once per frame.
    typical: f64,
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
        self.medians.clear();
        self.all_samples.clear();
        // Grey levels are bytes: a block's median and median absolute deviation are read
        // off a histogram of its samples (the same order statistics `select_nth` gave, at a
        // fraction of the cost; the two selections were a fifth of a frame).
        let mut hist = [0u8; 256];
        let n = SAMPLES * SAMPLES;
        let rank = n / 2 + 1;
        let mut cols = [0usize; SAMPLES];
        for by in 0..self.ny {
            let (j0, j1) = (by * block, ((by + 1) * block).min(view.height));
            for bx in 0..self.nx {
                let (i0, i1) = (bx * block, ((bx + 1) * block).min(view.width));
                for (si, c) in cols.iter_mut().enumerate() {
                    *c = i0 + (2 * si + 1) * (i1 - i0) / (2 * SAMPLES);
                }
                let start = self.all_samples.len();
                for sj in 0..SAMPLES {
                    let j = j0 + (2 * sj + 1) * (j1 - j0) / (2 * SAMPLES);
                    let row = &view.data[j * view.stride..j * view.stride + view.width];
                    self.all_samples.extend(cols.iter().map(|&i| row[i]));
                }
                let samples = &self.all_samples[start..];
                let (mut lo, mut hi) = (u8::MAX, u8::MIN);
                for &v in samples {
                    hist[usize::from(v)] += 1;
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
                // The median: the smallest level with more than half the samples at or below.
                let (mut median, mut below) = (usize::from(lo), 0usize);
                loop {
                    below += usize::from(hist[median]);
                    if below >= rank || median >= usize::from(hi) {
                        break;
                    }
                    median += 1;
                }
                // Its deviation: the smallest distance holding as many samples around it.
                let (mut mad, mut within) = (0usize, usize::from(hist[median]));
                while within < rank {
                    mad += 1;
                    if let Some(&h) = hist.get(median + mad) {
                        within += usize::from(h);
                    }
                    if mad <= median {
                        within += usize::from(hist[median - mad]);
                    }
                }
                for &v in samples {
                    hist[usize::from(v)] = 0;
                }
                self.medians.push(median as f32);
                self.spreads.push((1.4826 * mad as f32).max(0.5));
            }
        }
        let n = self.spreads.len();
        self.sigma = if n > 0 {
            self.scratch.clear();
            self.scratch.extend_from_slice(&self.spreads);
            f64::from(*self.scratch.select_nth_unstable_by(n / 2, f32::total_cmp).1)
        } else {
            0.0
        };
        let sigma = self.sigma as f32;
        let per_block = SAMPLES * SAMPLES;
        for (k, samples) in self.all_samples.chunks_exact_mut(per_block).enumerate() {
            let (median, sd) = (self.medians[k], self.spreads[k]);
            // Where to start: the median while the background is a clear majority of the
            // samples; where objects cover so much of the block (a cluster of balls beside the
            // tool) that it is not, the median and its deviation fall between the populations
            // (a block 14 % too bright under a three-ball cluster miscounted it as two), but
            // the background is still the densest population at the frame's noise: the most
            // samples within ±3 σ of one another.
            let start = if sd <= CLEAN_SPREAD * sigma {
                median
            } else {
                densest_mean(samples, 3.0 * sigma.max(0.5)).unwrap_or(median)
            };
            // Then the mode: the mean of the samples within ±1.5 σ, re-centred. A mean within
            // ±3 deviations of the median took in the rims of balls covering part of the
            // block and read blocks 2 % bright, enough to miscount a cluster of five as four.
            let reach = 1.5 * sigma.max(0.5);
            let mut level = start;
            let mut bounds = None;
            for _ in 0..MODE_STEPS {
                let (mean, used) = trimmed_mean(samples, level, reach);
                level = mean;
                if bounds == Some(used) {
                    break;
                }
                bounds = Some(used);
            }
            self.level.push(level);
        }
        match reference {
            Some(r) => self.scale_reference(r, view),
            None => self.repair(),
        }
        self.typical = median_of(&self.level, &mut self.scratch);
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

    /// Replaces blocks that differ from what their neighbours predict by more than `OUTLIER`.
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
        let mut around = Vec::with_capacity(16);
        let at = |x: isize, y: isize| -> Option<f32> {
            (x >= 0 && y >= 0 && (x as usize) < nx && (y as usize) < ny)
                .then(|| original[y as usize * nx + x as usize])
        };
        for by in 0..ny {
            for bx in 0..nx {
                // What the smooth light predicts here from the neighbours: the mean of the two
                // either side and the straight extension of two on one side, in the eight
                // directions; their median. At a corner every neighbour is on the bright side
                // of the vignetting, so their plain median reads ≈ 10 % too bright, and a corner
                // block 87 % covered by a cluster, 33 % too bright, passed.
                around.clear();
                let (x, y) = (bx as isize, by as isize);
                for (dx, dy) in [
                    (1, 0),
                    (1, 1),
                    (0, 1),
                    (-1, 1),
                    (-1, 0),
                    (-1, -1),
                    (0, -1),
                    (1, -1),
                ] {
                    if let Some(a) = at(x + dx, y + dy) {
                        if let Some(b) = at(x + 2 * dx, y + 2 * dy) {
                            around.push(2.0 * a - b);
                        }
                        if (dx > 0 || (dx == 0 && dy > 0))
                            && let Some(b) = at(x - dx, y - dy)
                        {
                            around.push((a + b) / 2.0);
                        }
                    }
                }
                if around.is_empty() {
                    for yy in by.saturating_sub(1)..=(by + 1).min(ny - 1) {
                        for xx in bx.saturating_sub(1)..=(bx + 1).min(nx - 1) {
                            if (xx, yy) != (bx, by) {
                                around.push(original[yy * nx + xx]);
                            }
                        }
                    }
                }
                let m = around.len() / 2;
                let med = (*around.select_nth_unstable_by(m, f32::total_cmp).1).max(1.0);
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
        self.typical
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

/// Mean of the samples within `reach` of `centre`.
/// Also returns which grey levels that was, so that a repeat with the same can stop.
fn trimmed_mean(samples: &[u8], centre: f32, reach: f32) -> (f32, (i32, i32)) {
    // Integer bounds and sums: the same samples as |v − centre| ≤ reach, and a loop the
    // compiler vectorises (the float one was a chain of dependent adds, 15 % of a frame).
    let lo = (centre - reach).ceil() as i32;
    let hi = (centre + reach).floor() as i32;
    let (mut sum, mut count) = (0u32, 0u32);
    for &v in samples {
        let inside = u32::from((lo..=hi).contains(&i32::from(v)));
        sum += inside * u32::from(v);
        count += inside;
    }
    let mean = if count > 0 {
        sum as f32 / count as f32
    } else {
        centre
    };
    (mean, (lo, hi))
}

/// Mean of the largest set of samples spanning at most `2 · reach` grey levels (sorts them).
fn densest_mean(samples: &mut [u8], reach: f32) -> Option<f32> {
    samples.sort_unstable();
    let width = 2.0 * reach;
    let (mut best, mut best_n, mut lo) = (None, 0usize, 0usize);
    let (mut sum, mut lo_sum) = (0u32, 0u32);
    for (hi, &v) in samples.iter().enumerate() {
        sum += u32::from(v);
        while f32::from(v) - f32::from(samples[lo]) > width {
            lo_sum += u32::from(samples[lo]);
            lo += 1;
        }
        let n = hi + 1 - lo;
        if n > best_n {
            best_n = n;
            best = Some((sum - lo_sum) as f32 / n as f32);
        }
    }
    best
}

/// Median of `values` (0 when empty), using `scratch`.
fn median_of(values: &[f32], scratch: &mut Vec<f32>) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    scratch.clear();
    scratch.extend_from_slice(values);
    let m = scratch.len() / 2;
    f64::from(*scratch.select_nth_unstable_by(m, f32::total_cmp).1)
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
