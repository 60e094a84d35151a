//! Sub-pixel measurement of blobs on the grey frame itself: intensity-weighted centroids (more
//! precise than binary moments, because edge pixels weigh by how much of the object they cover),
//! local background estimates, and the k-means split of a blob holding several touching balls.

use crate::background::Local;
use nalgebra::{Point2, Vector2};

/// Lanes of the vectorised sums.
const LANES: usize = 8;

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
    /// crosses the true rim). Pixels that are `foreign` (a neighbour's) weigh nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn disc_centroid(
        &self,
        centre: Point2<f64>,
        radius: f64,
        bg: &Local,
        polarity: Polarity,
        half: f32,
        weight_floor: f32,
        foreign: &Foreign<'_>,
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
            if foreign.is_none() {
                // Eight lanes of sums, so that the loop vectorises (one chain of dependent
                // adds per sum made this the second largest cost of a frame).
                let (mut s, mut x, mut m) = ([0f32; LANES], [0f32; LANES], [0u32; LANES]);
                let mut chunks = row.chunks_exact(LANES);
                for (q, chunk) in chunks.by_ref().enumerate() {
                    for l in 0..LANES {
                        let k = (q * LANES + l) as f32;
                        let c = sign * (f32::from(chunk[l]) * (inv0 + dinv * k) - 1.0);
                        let c = if c > weight_floor { c } else { 0.0 };
                        s[l] += c;
                        x[l] += c * k;
                        m[l] += u32::from(c > half);
                    }
                }
                let base = row.len() - chunks.remainder().len();
                for (l, &v) in chunks.remainder().iter().enumerate() {
                    let k = (base + l) as f32;
                    let c = sign * (f32::from(v) * (inv0 + dinv * k) - 1.0);
                    let c = if c > weight_floor { c } else { 0.0 };
                    s[l] += c;
                    x[l] += c * k;
                    m[l] += u32::from(c > half);
                }
                rs = s.iter().sum();
                rx = x.iter().sum();
                n = m.iter().sum();
            } else {
                for (k, &v) in row.iter().enumerate() {
                    let inv = inv0 + dinv * k as f32;
                    let c = sign * (f32::from(v) * inv - 1.0);
                    let c = if c > weight_floor { c } else { 0.0 };
                    let c = if c > 0.0 && {
                        let p = Point2::new((a + k) as f64, j as f64);
                        foreign.nearer(p, (p - centre).norm_squared())
                    } {
                        0.0
                    } else {
                        c
                    };
                    rs += c;
                    rx += c * k as f32;
                    n += u32::from(c > half);
                }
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

    /// Pixels in `w` brighter than the background by more than `half` contrast, other than
    /// `foreign` balls' own.
    pub fn count_light(&self, w: Window, bg: &Local, half: f32, foreign: &Foreign<'_>) -> usize {
        (w.j0..=w.j1)
            .map(|j| {
                let (inv0, dinv) = bg.row(w.i0, j);
                self.row(j)[w.i0..=w.i1]
                    .iter()
                    .enumerate()
                    .filter(|&(k, &v)| {
                        f32::from(v) * (inv0 + dinv * k as f32) - 1.0 > half
                            && !foreign.covers(Point2::new((w.i0 + k) as f64, j as f64))
                    })
                    .count()
            })
            .sum()
    }

    /// Median contrast of the pixels within `radius` of `centre` (`None` under 8 pixels): a
    /// disc's plateau, where blur has not reached, is its contrast.
    pub fn plateau(
        &self,
        centre: Point2<f64>,
        radius: f64,
        bg: &Local,
        scratch: &mut Vec<f32>,
    ) -> Option<f64> {
        scratch.clear();
        let r2 = radius * radius;
        let j0 = (centre.y - radius).ceil().max(0.0) as usize;
        let j1 = (centre.y + radius).floor().min(self.height as f64 - 1.0);
        if j1 < j0 as f64 {
            return None;
        }
        for j in j0..=j1 as usize {
            let dy = j as f64 - centre.y;
            let span2 = r2 - dy * dy;
            if span2 < 0.0 {
                continue;
            }
            let span = span2.sqrt();
            let a = ceil(centre.x - span).max(0.0) as usize;
            let b = floor(centre.x + span).min(self.width as f64 - 1.0);
            if b < a as f64 {
                continue;
            }
            let (inv0, dinv) = bg.row(a, j);
            for (k, &v) in self.row(j)[a..=b as usize].iter().enumerate() {
                scratch.push(f32::from(v) * (inv0 + dinv * k as f32) - 1.0);
            }
        }
        if scratch.len() < 8 {
            return None;
        }
        let m = scratch.len() / 2;
        Some(f64::from(
            *scratch.select_nth_unstable_by(m, f32::total_cmp).1,
        ))
    }

    /// Light mass in `w`: the sum of the contrasts above `weight_floor`.
    pub fn light_mass(&self, w: Window, bg: &Local, weight_floor: f32) -> f64 {
        (w.j0..=w.j1)
            .map(|j| {
                let (inv0, dinv) = bg.row(w.i0, j);
                self.row(j)[w.i0..=w.i1]
                    .iter()
                    .enumerate()
                    .map(|(k, &v)| {
                        let c = f32::from(v) * (inv0 + dinv * k as f32) - 1.0;
                        if c > weight_floor { f64::from(c) } else { 0.0 }
                    })
                    .sum::<f64>()
            })
            .sum()
    }

    /// Splits the light mass in `w` among `centres.len()` balls by weighted k-means (Lloyd). For
    /// two equal touching discs the partition converges to their common tangent, so each centre
    /// lands on its disc's centre. Weights are contrasts to the local background, so the split
    /// does not depend on how bright the light is there. `centres` holds the initial guesses
    /// and receives the result. Pixels nearer a `foreign` ball's centre than to every one of
    /// `centres` are that ball's and take no part: it is a centre that does not move. Returns
    /// the weighted sum of squared distances of the last partition (to compare starts).
    pub fn split_light(
        &self,
        w: Window,
        bg: &Local,
        weight_floor: f32,
        centres: &mut [Point2<f64>],
        foreign: &Foreign<'_>,
        iterations: usize,
    ) -> f64 {
        let k = centres.len();
        if k == 0 {
            return 0.0;
        }
        let mut sums = vec![(0.0f64, 0.0f64, 0.0f64); k];
        let mut cost = 0.0;
        for _ in 0..iterations {
            sums.iter_mut().for_each(|s| *s = (0.0, 0.0, 0.0));
            cost = 0.0;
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
                    let (nearest, d2) = (0..k)
                        .map(|a| (a, (centres[a] - p).norm_squared()))
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .unwrap_or((0, 0.0));
                    if foreign.nearer(p, d2) {
                        continue;
                    }
                    cost += c * d2;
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
        cost
    }

    /// Weighted mean and principal axis (unit vector, standard deviation along it) of the light
    /// mass in `w`, other than `foreign` balls' own: the initial guess for splitting a blob
    /// when no earlier positions fit.
    pub fn principal_axis(
        &self,
        w: Window,
        bg: &Local,
        weight_floor: f32,
        foreign: &Foreign<'_>,
    ) -> Option<(Point2<f64>, Vector2<f64>, f64)> {
        let (mut m0, mut mx, mut my, mut mxx, mut myy, mut mxy) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
        for j in w.j0..=w.j1 {
            let r = &self.row(j)[w.i0..=w.i1];
            let (inv0, dinv) = bg.row(w.i0, j);
            for (n, (i, &v)) in (w.i0..).zip(r).enumerate() {
                let c = f32::from(v) * (inv0 + dinv * n as f32) - 1.0;
                let (x, y) = (i as f64, j as f64);
                let c = if c > weight_floor && !foreign.covers(Point2::new(x, y)) {
                    f64::from(c)
                } else {
                    0.0
                };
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
pub(crate) fn ceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x { t + 1.0 } else { t }
}

#[inline]
pub(crate) fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// What in a blob's window is not the blob's: other blobs' detected pixels, and the light of
/// balls already measured near it (a neighbour a fraction of a millimetre away, or one in the
/// empty corner of a diagonal pair's bounding box). A measured ball's light is cut from the
/// blob's by the Voronoi property of equal discs that do not overlap: every point of a disc is
/// at least as near its own centre as any other disc's centre, so its blurred rim below the
/// detection threshold, which no blob holds, goes to it too.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Foreign<'a> {
    /// Centres of balls measured outside the blob.
    pub centres: &'a [Point2<f64>],
    /// Squared radius of such a ball's own light (its radius plus half a pixel): what the
    /// blob's pixel counts leave out before the blob's own centres are known.
    pub radius2: f64,
    /// Connected-component labels of the detection mask over the window (row-major, `cols`
    /// wide, detection pixel `(x0, y0)` first, `scale` frame pixels per detection pixel), and
    /// the blob's own labels; 0 is the background.
    pub labels: &'a [i32],
    pub cols: usize,
    pub x0: usize,
    pub y0: usize,
    pub scale: usize,
    pub own: [i32; 4],
}

impl Foreign<'_> {
    pub const NONE: Foreign<'static> = Foreign {
        centres: &[],
        radius2: 0.0,
        labels: &[],
        cols: 0,
        x0: 0,
        y0: 0,
        scale: 1,
        own: [0; 4],
    };

    /// Whether frame pixel `p` was detected as part of another blob.
    /// Nothing to leave out.
    #[inline]
    pub fn is_none(&self) -> bool {
        self.labels.is_empty() && self.centres.is_empty()
    }

    #[inline]
    fn in_other_blob(&self, p: Point2<f64>) -> bool {
        if self.labels.is_empty() {
            return false;
        }
        let (x, y) = (p.x as usize / self.scale, p.y as usize / self.scale);
        if x < self.x0 || y < self.y0 {
            return false;
        }
        let (x, y) = (x - self.x0, y - self.y0);
        if x >= self.cols {
            return false;
        }
        match self.labels.get(y * self.cols + x) {
            Some(&l) => l != 0 && !self.own.contains(&l),
            None => false,
        }
    }

    #[inline]
    fn covers(&self, p: Point2<f64>) -> bool {
        self.in_other_blob(p)
            || self
                .centres
                .iter()
                .any(|c| (c - p).norm_squared() < self.radius2)
    }

    /// Whether `p` is another's: another blob's, or nearer a measured ball's centre than `d2`
    /// (squared).
    #[inline]
    pub fn nearer(&self, p: Point2<f64>, d2: f64) -> bool {
        self.in_other_blob(p) || self.centres.iter().any(|c| (c - p).norm_squared() < d2)
    }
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
                &Foreign::NONE,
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
        let none = Foreign::NONE;
        let (mean, axis, sd) = v.principal_axis(w, &bg, 0.0, &none).unwrap();
        let mut c = [mean - axis * sd, mean + axis * sd];
        v.split_light(w, &bg, 0.0, &mut c, &none, 30);
        c.sort_by(|p, q| p.x.total_cmp(&q.x));
        assert!((c[0] - a).norm() < 0.1 && (c[1] - b).norm() < 0.1, "{c:?}");
        let area = v.count_light(w, &bg, 0.5, &none) as f64;
        assert!((area / (2.0 * std::f64::consts::PI * r * r) - 1.0).abs() < 0.05);
    }
}
