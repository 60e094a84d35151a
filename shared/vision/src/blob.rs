//! Sub-pixel measurement of blobs on the grey frame itself: intensity-weighted centroids (more
//! precise than binary moments, because edge pixels weigh by how much of the object they cover),
//! local background estimates, and the k-means split of a blob holding several touching balls.

use crate::background::Local;
use nalgebra::{Point2, Vector2};

/// A read-only Grey8 image with a row stride.
#[derive(Clone, Copy)]
pub(crate) struct GreyView<'a> {
    pub data: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

/// Light objects (balls) weigh by how much brighter than the background a pixel is, dark ones
/// (the tool) by how much darker; the other kind then weighs nothing, which keeps a ball touching
/// the tool out of the tool's centroid and vice versa.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Polarity {
    Light,
    Dark,
}

/// Axis-aligned pixel window, inclusive bounds, already clipped to the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Window {
    pub i0: usize,
    pub j0: usize,
    pub i1: usize,
    pub j1: usize,
}

impl Window {
    /// The rectangle `[x, x + w) × [y, y + h)` grown by `margin`, clipped to `view`.
    pub fn around(view: &GreyView<'_>, x: i64, y: i64, w: i64, h: i64, margin: i64) -> Window {
        let clip = |v: i64, hi: usize| v.clamp(0, hi as i64 - 1) as usize;
        Window {
            i0: clip(x - margin, view.width),
            j0: clip(y - margin, view.height),
            i1: clip(x + w - 1 + margin, view.width),
            j1: clip(y + h - 1 + margin, view.height),
        }
    }
}

impl GreyView<'_> {
    #[inline]
    fn row(&self, j: usize) -> &[u8] {
        &self.data[j * self.stride..j * self.stride + self.width]
    }

    /// Contrast-weighted centroid of the pixels within `radius` of `centre`: each pixel weighs
    /// its contrast to the local background (`pixel / background − 1`, or its negative for dark
    /// objects), clipped at zero. Dividing by the background, rather than subtracting one level,
    /// is what removes the lighting: under a gradient or vignetting both the object and the
    /// background are scaled by the same light, so the weights stay symmetric about the centre.
    /// Weights up to `weight_floor` count as zero (pure background noise). Also returns how many
    /// pixels exceed `half` contrast (the object's area at half contrast, where a blurred edge
    /// crosses the true rim).
    pub fn disc_centroid(
        &self,
        centre: Point2<f64>,
        radius: f64,
        bg: &Local,
        polarity: Polarity,
        half: f32,
        weight_floor: f32,
    ) -> Option<Centroid> {
        let j0 = (centre.y - radius).ceil().max(0.0) as usize;
        let j1 = ((centre.y + radius).floor()).min(self.height as f64 - 1.0);
        let i0f = (centre.x - radius).ceil().max(0.0);
        let i1f = (centre.x + radius).floor().min(self.width as f64 - 1.0);
        if j1 < j0 as f64 || i1f < i0f {
            return None;
        }
        let (j1, i0, i1) = (j1 as usize, i0f as usize, i1f as usize);
        let r2 = radius * radius;
        let sign = match polarity {
            Polarity::Light => 1.0f32,
            Polarity::Dark => -1.0f32,
        };
        let (mut m0, mut mx, mut my) = (0f64, 0f64, 0f64);
        let mut area = 0u32;
        for j in j0..=j1 {
            let dy = j as f64 - centre.y;
            let span2 = r2 - dy * dy;
            if span2 < 0.0 {
                continue;
            }
            let span = span2.sqrt();
            let a = (ceil(centre.x - span).max(0.0) as usize).max(i0);
            let b = (floor(centre.x + span).max(0.0) as usize).min(i1);
            if b < a {
                continue;
            }
            let row = &self.row(j)[a..=b];
            let (inv0, dinv) = bg.row(a, j);
            let (mut rs, mut rx, mut n) = (0f32, 0f32, 0u32);
            for (k, &v) in row.iter().enumerate() {
                let inv = inv0 + dinv * k as f32;
                let c = sign * (f32::from(v) * inv - 1.0);
                let c = if c > weight_floor { c } else { 0.0 };
                rs += c;
                rx += c * k as f32;
                n += u32::from(c > half);
            }
            area += n;
            m0 += f64::from(rs);
            mx += f64::from(rx) + f64::from(rs) * a as f64;
            my += f64::from(rs) * j as f64;
        }
        (m0 > 0.0).then(|| Centroid {
            at: Point2::new(mx / m0, my / m0),
            mass: m0,
            area: f64::from(area),
        })
    }

    /// Pixels in `w` brighter than the background by more than `half` contrast.
    pub fn count_light(&self, w: Window, bg: &Local, half: f32) -> usize {
        (w.j0..=w.j1)
            .map(|j| {
                let (inv0, dinv) = bg.row(w.i0, j);
                self.row(j)[w.i0..=w.i1]
                    .iter()
                    .enumerate()
                    .filter(|&(k, &v)| f32::from(v) * (inv0 + dinv * k as f32) - 1.0 > half)
                    .count()
            })
            .sum()
    }

    /// Splits the light mass in `w` among `centres.len()` balls by weighted k-means (Lloyd). For
    /// two equal touching discs the partition converges to their common tangent, so each centre
    /// lands on its disc's centre. Weights are contrasts to the local background, so the split
    /// does not depend on how bright the light is there. `centres` holds the initial guesses
    /// and receives the result.
    pub fn split_light(
        &self,
        w: Window,
        bg: &Local,
        weight_floor: f32,
        centres: &mut [Point2<f64>],
        iterations: usize,
    ) {
        let k = centres.len();
        if k == 0 {
            return;
        }
        let mut sums = vec![(0.0f64, 0.0f64, 0.0f64); k];
        for _ in 0..iterations {
            sums.iter_mut().for_each(|s| *s = (0.0, 0.0, 0.0));
            for j in w.j0..=w.j1 {
                let r = &self.row(j)[w.i0..=w.i1];
                let (inv0, dinv) = bg.row(w.i0, j);
                for (n, (i, &v)) in (w.i0..).zip(r).enumerate() {
                    let c = f32::from(v) * (inv0 + dinv * n as f32) - 1.0;
                    if c <= weight_floor {
                        continue;
                    }
                    let c = f64::from(c);
                    let p = Point2::new(i as f64, j as f64);
                    let nearest = (0..k)
                        .min_by(|&a, &b| {
                            (centres[a] - p)
                                .norm_squared()
                                .total_cmp(&(centres[b] - p).norm_squared())
                        })
                        .unwrap_or(0);
                    let s = &mut sums[nearest];
                    s.0 += c;
                    s.1 += c * p.x;
                    s.2 += c * p.y;
                }
            }
            let mut moved = 0.0f64;
            for (c, s) in centres.iter_mut().zip(&sums) {
                if s.0 > 0.0 {
                    let n = Point2::new(s.1 / s.0, s.2 / s.0);
                    moved = moved.max((n - *c).norm());
                    *c = n;
                }
            }
            if moved < 1e-3 {
                break;
            }
        }
    }

    /// Weighted mean and principal axis (unit vector, standard deviation along it) of the light
    /// mass in `w`: the initial guess for splitting a blob when no earlier positions fit.
    pub fn principal_axis(
        &self,
        w: Window,
        bg: &Local,
        weight_floor: f32,
    ) -> Option<(Point2<f64>, Vector2<f64>, f64)> {
        let (mut m0, mut mx, mut my, mut mxx, mut myy, mut mxy) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
        for j in w.j0..=w.j1 {
            let r = &self.row(j)[w.i0..=w.i1];
            let (inv0, dinv) = bg.row(w.i0, j);
            for (n, (i, &v)) in (w.i0..).zip(r).enumerate() {
                let c = f32::from(v) * (inv0 + dinv * n as f32) - 1.0;
                let c = if c > weight_floor { f64::from(c) } else { 0.0 };
                let (x, y) = (i as f64, j as f64);
                m0 += c;
                mx += c * x;
                my += c * y;
                mxx += c * x * x;
                myy += c * y * y;
                mxy += c * x * y;
            }
        }
        if m0 <= 0.0 {
            return None;
        }
        let (cx, cy) = (mx / m0, my / m0);
        let (sxx, syy, sxy) = (mxx / m0 - cx * cx, myy / m0 - cy * cy, mxy / m0 - cx * cy);
        // Largest eigenvalue of the 2×2 covariance and its eigenvector.
        let half_trace = (sxx + syy) / 2.0;
        let l = half_trace + ((sxx - syy).powi(2) / 4.0 + sxy * sxy).sqrt();
        let v = if sxy.abs() > 1e-12 {
            Vector2::new(l - syy, sxy)
        } else if sxx >= syy {
            Vector2::new(1.0, 0.0)
        } else {
            Vector2::new(0.0, 1.0)
        };
        Some((Point2::new(cx, cy), v.normalize(), l.max(0.0).sqrt()))
    }
}

/// `f64::ceil` / `floor` without the libm call the baseline x86-64 target makes of them (they
/// ran per row); exact for the pixel-range magnitudes used here.
#[inline]
fn ceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x { t + 1.0 } else { t }
}

#[inline]
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// An intensity-weighted centroid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Centroid {
    pub at: Point2<f64>,
    /// Sum of weights (relative contrast × covered area).
    pub mass: f64,
    /// Pixels above half contrast.
    pub area: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hard-edged light disc of radius `r` at `c` on background 100 (contrast 100), supersampled.
    fn disc_image(w: usize, h: usize, discs: &[(Point2<f64>, f64)]) -> Vec<u8> {
        let mut img = vec![100u8; w * h];
        for j in 0..h {
            for i in 0..w {
                let mut cov = 0.0f64;
                for s in 0..64 {
                    let p = Point2::new(
                        i as f64 - 0.4375 + (s % 8) as f64 / 8.0,
                        j as f64 - 0.4375 + (s / 8) as f64 / 8.0,
                    );
                    if discs.iter().any(|&(c, r)| (p - c).norm() < r) {
                        cov += 1.0 / 64.0;
                    }
                }
                img[j * w + i] = (100.0 + 100.0 * cov).round() as u8;
            }
        }
        img
    }

    fn flat(level: f64) -> Local {
        Local {
            x: 0.0,
            y: 0.0,
            level,
            inv: (1.0 / level) as f32,
            dinv_dx: 0.0,
            dinv_dy: 0.0,
        }
    }

    #[test]
    fn disc_centroid_is_sub_pixel() {
        let c = Point2::new(20.3, 17.8);
        let img = disc_image(40, 40, &[(c, 6.0)]);
        let v = GreyView {
            data: &img,
            width: 40,
            height: 40,
            stride: 40,
        };
        let got = v
            .disc_centroid(
                Point2::new(20.0, 18.0),
                7.5,
                &flat(100.0),
                Polarity::Light,
                0.5,
                0.0,
            )
            .unwrap();
        assert!((got.at - c).norm() < 0.02, "{:?}", got.at);
        assert!(
            (got.area / (std::f64::consts::PI * 36.0) - 1.0).abs() < 0.05,
            "{}",
            got.area
        );
        // Mass: relative contrast 1 over the disc's area.
        assert!((got.mass / (std::f64::consts::PI * 36.0) - 1.0).abs() < 0.02);
    }

    #[test]
    fn split_finds_two_touching_discs() {
        let (a, b) = (Point2::new(15.2, 20.1), Point2::new(27.0, 22.4));
        let r = (b - a).norm() / 2.0;
        let img = disc_image(45, 45, &[(a, r), (b, r)]);
        let v = GreyView {
            data: &img,
            width: 45,
            height: 45,
            stride: 45,
        };
        let w = Window {
            i0: 0,
            j0: 0,
            i1: 44,
            j1: 44,
        };
        let bg = flat(100.0);
        let (mean, axis, sd) = v.principal_axis(w, &bg, 0.0).unwrap();
        let mut c = [mean - axis * sd, mean + axis * sd];
        v.split_light(w, &bg, 0.0, &mut c, 30);
        c.sort_by(|p, q| p.x.total_cmp(&q.x));
        assert!((c[0] - a).norm() < 0.1 && (c[1] - b).norm() < 0.1, "{c:?}");
        let area = v.count_light(w, &bg, 0.5) as f64;
        assert!((area / (2.0 * std::f64::consts::PI * r * r) - 1.0).abs() < 0.05);
    }
}
