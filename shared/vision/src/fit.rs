//! The final sub-pixel step for a lone ball: a least-squares fit of a blurred-disc edge model to
//! the background-relative contrast around the rim (Gauss–Newton on the centre). Only rim pixels
//! carry position information; a centroid also sums the noise of every interior pixel, which
//! left it at up to 2.2× the Cramér–Rao floor on large, low-contrast balls, the fit near it.

use crate::background::Local;
use crate::blob::{Foreign, GreyView, ceil, floor};
use nalgebra::{Matrix2, Matrix3, Point2, Vector2, Vector3};

/// Gauss–Newton steps from the centroid at most (it converges in 2–3).
const ITERATIONS: usize = 4;
/// A step shorter than this ends the fit. When the configured blur is the camera's, Gauss–
/// Newton converges quadratically (the error after a step δ is of order δ² / radius); when it
/// is not, the step over- or undershoots in proportion: on the realistic camera (blur 1 px,
/// `blur_px` 1.5) each second step was 10–25 % of the first and opposite to it (the trackpy
/// bench's frames, 258 two-pass fits: mean 0.005 px, at most 0.012 px), so the error left
/// after a step under 0.02 px is about 0.004 px at most, below the lowest error floor the
/// tests draw (0.02 px). At 2·10⁻³ most balls took one more pass over the rim only to
/// confirm: 768 × 576, 10 balls went 0.587 → 0.418 ms a frame (`cargo bench -p pushq-vision
/// --bench track`, quiet machine), the condition tests' errors within ±0.0004 px of before.
const STEP_DONE_PX: f64 = 2e-2;
/// Table entries per pixel of signed distance to the rim.
const PER_PX: f32 = 32.0;
/// The model reaches this many blur σ either side of the rim; beyond it the edge is flat and
/// a pixel says nothing about the centre (and a neighbour there cannot pull it).
const REACH_SIGMAS: f64 = 3.0;

/// A reference frame's per-pixel inverse levels, and this frame's inverse exposure relative
/// to it.
#[derive(Clone, Copy)]
pub(crate) struct Flat<'a> {
    pub inv: &'a [f32],
    pub width: usize,
    pub scale: f32,
}

/// A disc of pixels the fit leaves out: the tool's, with the reach of its blurred rim and a
/// margin. Its dark edge over a ball's rim is not in the model; left in, it reads as the
/// ball's own rim falling off early on that side.
#[derive(Clone, Copy, Debug)]
pub(crate) struct KeepOut {
    pub centre: Point2<f64>,
    pub radius: f64,
}

/// A blurred straight edge: coverage `T(d) = Φ(−d / s)` at signed distance `d` (px, positive
/// outside) and its slope magnitude `φ(d / s) / s`, tabulated, with `s²` the lens blur² plus a
/// pixel's own box (1/12).
#[derive(Clone, Debug)]
pub(crate) struct EdgeModel {
    reach: f32,
    /// `[T(d), |T′(d)|]` per table entry.
    table: Vec<[f32; 2]>,
}

impl EdgeModel {
    pub fn new(blur_px: f64) -> EdgeModel {
        let s = (blur_px.max(0.0).powi(2) + 1.0 / 12.0).sqrt();
        let reach = (REACH_SIGMAS * s).max(1.0);
        let n = (2.0 * reach * f64::from(PER_PX)).ceil() as usize + 1;
        let table = (0..n)
            .map(|k| {
                let d = k as f64 / f64::from(PER_PX) - reach;
                let z = d / s;
                [
                    phi(-z) as f32,
                    ((-z * z / 2.0).exp() / (s * (std::f64::consts::TAU).sqrt())) as f32,
                ]
            })
            .collect();
        EdgeModel {
            reach: reach as f32,
            table,
        }
    }

    /// How far the model reaches either side of the rim, px.
    pub fn reach(&self) -> f64 {
        f64::from(self.reach)
    }

    /// Fits the centre of a light disc of radius `radius` px along x and `radius / aspect`
    /// along y (the camera's pixels need not be square) starting from `start`, over the pixels
    /// within the model's reach of the rim: Gauss–Newton steps on the centre from a first
    /// `contrast` (relative), re-estimated linearly in each; pixels that are `foreign` (a
    /// neighbour's) or in `keep_out` take no part. With a `keep_out` the radius is fitted too:
    /// the rim is then seen from one side more than the other, and a radius a fraction of a
    /// pixel off the apparent one (the tone curve moves a blurred rim's half-contrast point)
    /// would shift the centre by as much towards the missing side. Returns `None` when the rim
    /// holds too little signal or a step diverges.
    #[allow(clippy::too_many_arguments)]
    pub fn fit(
        &self,
        view: &GreyView<'_>,
        start: Point2<f64>,
        (radius, aspect): (f64, f64),
        bg: &Local,
        flat: Option<Flat<'_>>,
        contrast: f64,
        foreign: &Foreign<'_>,
        keep_out: Option<KeepOut>,
    ) -> Option<Point2<f64>> {
        // One copy of the pixel loop per background source, so that neither pays for the
        // other's test in every pixel. Against the reference's own pixel where there is one:
        // its texture and gain divide out; else the planar model of the background.
        match flat {
            Some(f) => self.fit_with(
                view,
                start,
                (radius, aspect),
                contrast,
                foreign,
                keep_out,
                |_, j| &f.inv[j * f.width..(j + 1) * f.width],
                |row: &&[f32], i, _| row[i] * f.scale,
            ),
            None => self.fit_with(
                view,
                start,
                (radius, aspect),
                contrast,
                foreign,
                keep_out,
                |i0, j| bg.row(i0, j),
                |&(inv0, dinv): &(f32, f32), _, n| inv0 + dinv * n as f32,
            ),
        }
    }

    /// `fit` with the background's inverse level at pixel `i` of row `j` given by
    /// `inv_at(&row_inv(i0, j), i, i − i0)`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn fit_with<R>(
        &self,
        view: &GreyView<'_>,
        start: Point2<f64>,
        (radius0, aspect): (f64, f64),
        contrast: f64,
        foreign: &Foreign<'_>,
        keep_out: Option<KeepOut>,
        row_inv: impl Fn(usize, usize) -> R,
        inv_at: impl Fn(&R, usize, usize) -> f32,
    ) -> Option<Point2<f64>> {
        let others = !foreign.is_none();
        // Rows are scaled by `aspect` so that the disc is a circle of `radius` (x pixels).
        let ky = aspect as f32;
        let (fit_radius, (ox, oy, ko2)) = match keep_out {
            Some(o) => (
                true,
                (
                    o.centre.x as f32,
                    o.centre.y as f32,
                    (o.radius * o.radius) as f32,
                ),
            ),
            None => (false, (0.0, 0.0, 0.0)),
        };
        let mut radius = radius0;
        let mut m = start;
        let mut contrast = contrast as f32;
        let reach = f64::from(self.reach);
        let last = self.table.len() - 1;
        for _ in 0..ITERATIONS {
            let outer = radius + reach;
            let inner = (radius - reach).max(0.0);
            let (outer2, inner2) = (outer * outer, inner * inner);
            let j0 = ceil(m.y - outer / aspect).max(0.0) as usize;
            let j1 = floor(m.y + outer / aspect).min(view.height as f64 - 1.0);
            let i0 = ceil(m.x - outer).max(0.0) as usize;
            let i1 = floor(m.x + outer).min(view.width as f64 - 1.0);
            if j1 < j0 as f64 || i1 < i0 as f64 {
                return None;
            }
            let (j1, i1) = (j1 as usize, i1 as usize);
            // Sums for the contrast (Σ cT, Σ T²) and for the centre step (Σ g²uuᵀ, Σ g u r).
            let mut sums = Sums::default();
            let (mx, my) = (m.x as f32, m.y as f32);
            let (outer2f, inner2f) = (outer2 as f32, inner2 as f32);
            let (rad, off) = (radius as f32, self.reach * PER_PX);
            for j in j0..=j1 {
                let dy = (j as f32 - my) * ky;
                let dy2 = dy * dy;
                let row = &view.data[j * view.stride..j * view.stride + view.width];
                let inv_row = row_inv(i0, j);
                // Only the row's span of the annulus (a pixel of slack each side; the test
                // below is exact): the square around it is half as large again.
                let (a, b) = {
                    let reach2 = outer2 - f64::from(dy2);
                    if reach2 <= 0.0 {
                        continue;
                    }
                    let span = reach2.sqrt() + 1.0;
                    (
                        (floor(m.x - span).max(i0 as f64)) as usize,
                        (ceil(m.x + span).min(i1 as f64)) as usize,
                    )
                };
                let hole = {
                    let in2 = inner2 - f64::from(dy2);
                    (in2 > 1.0).then(|| {
                        let span = in2.sqrt() - 1.0;
                        (
                            (ceil(m.x - span).max(a as f64)) as usize,
                            (floor(m.x + span).min(b as f64)) as usize,
                        )
                    })
                };
                let (left, right) = match hole {
                    Some((h0, h1)) if h1 > h0 => (a..h0, h1 + 1..b + 1),
                    _ => (a..b + 1, b + 1..b + 1),
                };
                for range in [left, right] {
                    for i in range {
                        let dx = i as f32 - mx;
                        let q2 = dx * dx + dy2;
                        // Also q² > 0 below: inner² ≥ 0.
                        if q2 >= outer2f || q2 <= inner2f {
                            continue;
                        }
                        // A neighbour's pixel: its light is no evidence of this rim.
                        if others && foreign.nearer(Point2::new(i as f64, j as f64), f64::from(q2))
                        {
                            continue;
                        }
                        if fit_radius && {
                            let (ex, ey) = (i as f32 - ox, j as f32 - oy);
                            ex * ex + ey * ey < ko2
                        } {
                            continue;
                        }
                        let q = q2.sqrt();
                        // Positive (q > radius − reach), and a cheaper conversion than to usize.
                        let k = ((q - rad) * PER_PX + off) as i32 as usize;
                        if k >= last {
                            continue;
                        }
                        let c = f32::from(row[i]) * inv_at(&inv_row, i, i - i0) - 1.0;
                        let [t, slope] = self.table[k];
                        // The slope along the unit vector (dx, dy) / q.
                        let gq = slope * contrast / q;
                        let (jx, jy) = (gq * dx, gq * dy * ky);
                        let r = c - contrast * t;
                        if fit_radius {
                            let jr = slope * contrast;
                            sums.hxr += jx * jr;
                            sums.hyr += jy * jr;
                            sums.hrr += jr * jr;
                            sums.br += jr * r;
                        }
                        sums.ct += c * t;
                        sums.tt += t * t;
                        sums.hxx += jx * jx;
                        sums.hxy += jx * jy;
                        sums.hyy += jy * jy;
                        sums.bx += jx * r;
                        sums.by += jy * r;
                        sums.pixels += 1;
                    }
                }
            }
            let Sums {
                ct,
                tt,
                hxx,
                hxy,
                hyy,
                bx,
                by,
                hxr,
                hyr,
                hrr,
                br,
                pixels,
            } = sums;
            if pixels < 8 || tt <= 0.0 {
                return None;
            }
            // The step used the previous contrast; the next one uses this pass's (it only
            // scales the step, to second order).
            contrast = (ct / tt).max(f32::EPSILON);
            let f = f64::from;
            let step = if fit_radius {
                let h = Matrix3::new(
                    f(hxx),
                    f(hxy),
                    f(hxr),
                    f(hxy),
                    f(hyy),
                    f(hyr),
                    f(hxr),
                    f(hyr),
                    f(hrr),
                );
                let s = h.try_inverse()? * Vector3::new(f(bx), f(by), f(br));
                radius += s.z;
                // The apparent radius is within a pixel or so of the expected one (15 %: the
                // keep-out test in the tracker allows for as much).
                if !s.z.is_finite() || (radius - radius0).abs() > 0.15 * radius0 {
                    return None;
                }
                Vector2::new(s.x, s.y)
            } else {
                let h = Matrix2::new(f(hxx), f(hxy), f(hxy), f(hyy));
                h.try_inverse()? * Vector2::new(f(bx), f(by))
            };
            if !step.iter().all(|v| v.is_finite()) || step.norm() > radius.max(2.0) {
                return None;
            }
            m += step;
            if step.norm() < STEP_DONE_PX {
                break;
            }
        }
        Some(m)
    }
}

/// One Gauss–Newton pass's sums over the rim.
#[derive(Default)]
struct Sums {
    ct: f32,
    tt: f32,
    hxx: f32,
    hxy: f32,
    hyy: f32,
    bx: f32,
    by: f32,
    /// The radius's terms, when it is fitted.
    hxr: f32,
    hyr: f32,
    hrr: f32,
    br: f32,
    pixels: u32,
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
