//! The per-frame pipeline: wrap the caller's frame as a `Mat` without copying, estimate the
//! background illumination from the frame (`background`), average the frame down for detection,
//! compare it with threshold maps that follow the background (a contrast, not a grey level),
//! find outer contours, merge fragments, gate candidates by the area the calibration predicts,
//! measure each on the full-resolution frame against the local background (a centroid, then
//! for lone balls an edge fit, `fit`), split merged balls, convert to millimetres and link
//! identities.
//!
//! Detection runs on the frame averaged over `scale × scale` pixels (2 at 768 × 576): blob
//! finding costs in proportion to the pixels scanned and dominates the frame time, and the
//! averaging also divides the noise by `scale`, so thresholds can sit low without noise blobs.
//! All measurement is done on the full-resolution frame.

use crate::background::{Background, Reference};
use crate::blob::{Foreign, GreyView, Polarity, Window};
use crate::config::TrackerConfig;
use crate::fit::{EdgeModel, Flat, KeepOut};
use crate::link::Linker;
use crate::result::{BallId, Diagnostics, Flags, TrackResult, TrackedBall, TrackedBlob};
use nalgebra::Point2;
use opencv::core::{CV_8UC1, Mat, Point, Rect, Size, Vector};
use opencv::imgproc;
use opencv::prelude::{MatTraitConst, MatTraitConstManual};
use pushq_camera::{CameraModel, FrameLayout, RenderError};
use std::ffi::c_void;
use thiserror::Error;

/// A frame the tracker cannot read, or an OpenCV failure.
#[derive(Debug, Error)]
pub enum TrackError {
    #[error(transparent)]
    Frame(#[from] RenderError),
    #[error("frame: {width}×{height} exceeds OpenCV's image size limits")]
    TooLarge { width: usize, height: usize },
    /// OpenCV's message is the whole story: it is shown here, not again as a source.
    #[error("OpenCV: {0}")]
    OpenCv(opencv::Error),
    #[error(
        "reference frame is {rw}×{rh}, the frame {width}×{height}: capture it at the camera's size"
    )]
    ReferenceSize {
        rw: usize,
        rh: usize,
        width: usize,
        height: usize,
    },
}

impl From<opencv::Error> for TrackError {
    fn from(e: opencv::Error) -> TrackError {
        TrackError::OpenCv(e)
    }
}

/// Extra window radius around a blob's expected rim, in pixels: covers the anti-aliased edge
/// (pixel centres up to ≈0.7 px outside the rim) plus the error of the previous estimate; the
/// blur setting widens it further.
const RIM_MARGIN_PX: f64 = 1.2;
/// The same for the first pass, which starts from the coarse detection (off by up to a
/// detection pixel).
const FIRST_MARGIN_PX: f64 = 2.5;
/// Most balls one blob is split into; beyond it the area estimate is meaningless anyway.
const MAX_SPLIT: usize = 16;
/// Largest detection scale.
const MAX_SCALE: usize = 4;
/// Background blocks are this many ball diameters wide: large enough that balls cover a
/// minority of any block, small against the scale of the lighting's changes.
const BLOCK_DIAMETERS: f64 = 3.0;
/// A tool candidate's area must be within this range of the tool's expected area (a blob
/// at the image border may be smaller, down to `min_area_fraction`).
const TOOL_AREA: (f64, f64) = (0.5, 1.8);
/// Weights under this many noise σ (relative) count as background in a centroid: they add
/// only noise. Clipping a symmetric profile at a constant level keeps it symmetric.
const WEIGHT_FLOOR_SIGMAS: f32 = 2.5;

/// The tool's pixels a ball's edge fit leaves out reach this far beyond the edge model's
/// reach of its rim: its centroid's error and a blur larger than configured. Measured on balls
/// touching the tool (`tests/conditions/contact.rs`, realistic camera at 768 × 576): 0, 1 and
/// 2 px gave a bias towards the tool of +0.015, +0.011 and +0.007 px, at the same error.
const KEEP_OUT_MARGIN_PX: f64 = 1.0;

/// A disc's plateau is this many blur σ (the configured blur) inside its rim.
const PLATEAU_BLUR_SIGMAS: f64 = 2.5;

/// Two k-means partitions of a blob whose costs differ by less than this fraction fit it
/// equally well.
const SAME_FIT: f64 = 0.02;

/// A blob found at detection resolution, in full-frame pixels.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    /// Contour polygon area, frame pixels².
    area: f64,
    /// Contour centroid (bounding-box centre for degenerate contours).
    at: Point2<f64>,
    /// Bounding box in frame pixels.
    rect: Rect,
    /// The blob reaches the frame border.
    at_edge: bool,
    /// Mask pixels of the blob (detection pixels), one per fragment merged into it (up to 4):
    /// what tells its connected components from other blobs'.
    seeds: [Point; 4],
    fragments: u8,
}

/// A ball found in a blob of several.
#[derive(Clone, Copy, Debug)]
struct Part {
    px: Point2<f64>,
    flags: Flags,
    blob_count: u8,
}

/// Finds the tool and balls in Grey8 frames; see the crate docs.
pub struct Tracker {
    cfg: TrackerConfig,
    model: CameraModel,
    background: Background,
    reference: Option<Reference>,
    edge: EdgeModel,
    /// Detection image, and the half-size step towards it at scale 4.
    small: Mat,
    half: Mat,
    grid: Mat,
    map: Mat,
    mask: Mat,
    contours: Vector<Vector<Point>>,
    tools: Vec<Candidate>,
    balls: Vec<Candidate>,
    linker: Linker,
    result: TrackResult,
    diagnostics: Diagnostics,
    centres: Vec<Point2<f64>>,
    seeds: Vec<(f64, Point2<f64>)>,
    contrasts: Vec<f64>,
    /// Lone-ball candidates measured: index, centre, mass in ball areas.
    lone: Vec<(usize, Point2<f64>, f64)>,
    /// Merged candidates, balls found before splitting them, their parts (first pass and
    /// final) and one blob's foreign balls.
    merged: Vec<usize>,
    known: Vec<Point2<f64>>,
    parts: Vec<Part>,
    foreign: Vec<Point2<f64>>,
    axis_start: Vec<Point2<f64>>,
    /// Pixel contrasts of one plateau.
    scratch: Vec<f32>,
    /// The balls' contrast in the latest frame that had a lone ball.
    last_contrast: Option<f64>,
    /// Connected components of the ball mask over one split window.
    label_mat: Mat,
    labels: Vec<i32>,
    /// Detection scale of the latest frame.
    scale: usize,
    /// Relative noise σ of one frame pixel, and the weight floor derived from it.
    noise_rel: f32,
    ball_half: f32,
}

impl Tracker {
    pub fn new(cfg: TrackerConfig, model: CameraModel) -> Tracker {
        Tracker {
            linker: Linker::new(cfg.max_jump.get(), cfg.keep_lost_frames),
            cfg,
            model,
            background: Background::default(),
            reference: None,
            edge: EdgeModel::new(cfg.blur_px),
            small: Mat::default(),
            half: Mat::default(),
            grid: Mat::default(),
            map: Mat::default(),
            mask: Mat::default(),
            contours: Vector::new(),
            tools: Vec::new(),
            balls: Vec::new(),
            result: TrackResult::default(),
            diagnostics: Diagnostics::default(),
            centres: Vec::new(),
            seeds: Vec::new(),
            contrasts: Vec::new(),
            lone: Vec::new(),
            merged: Vec::new(),
            known: Vec::new(),
            parts: Vec::new(),
            foreign: Vec::new(),
            axis_start: Vec::new(),
            last_contrast: None,
            scratch: Vec::new(),
            label_mat: Mat::default(),
            labels: Vec::new(),
            scale: 1,
            noise_rel: 0.0,
            ball_half: 0.0,
        }
    }

    /// Measures against an empty-slide reference frame from now on (`None`: against each
    /// frame's own background estimate). Frames must then have the reference's size.
    pub fn set_reference(&mut self, reference: Option<Reference>) {
        self.reference = reference;
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// The latest result (empty before the first frame).
    pub fn result(&self) -> &TrackResult {
        &self.result
    }

    /// What the latest frame looked like to the tracker (for `pushq-tracker check`).
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }

    /// Ball radius in pixels at the image centre.
    fn ball_radius_px(&self, width: usize, height: usize) -> f64 {
        let c = Point2::new((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        self.expected(c, self.cfg.ball_radius.get()).0
    }

    /// Tracks one Grey8 frame of `height` rows of `width` pixels, row `j` at byte `j * stride`.
    /// The frame is read in place; nothing is copied.
    pub fn track(
        &mut self,
        frame: &[u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<&TrackResult, TrackError> {
        FrameLayout {
            width,
            height,
            stride,
        }
        .check(frame.len())?;
        if let Some(r) = &self.reference
            && r.size() != (width, height)
        {
            let (rw, rh) = r.size();
            return Err(TrackError::ReferenceSize {
                rw,
                rh,
                width,
                height,
            });
        }
        let too_large = || TrackError::TooLarge { width, height };
        let rows = i32::try_from(height).map_err(|_| too_large())?;
        let cols = i32::try_from(width).map_err(|_| too_large())?;
        self.result.tool = None;
        self.result.balls.clear();
        self.result.lost.clear();
        self.result.flags = Flags::empty();
        self.diagnostics = Diagnostics::default();
        if rows > 0 && cols > 0 {
            // SAFETY: the header's last row starts at (height − 1)·stride and is `width` bytes
            // long, inside `frame` (checked above); `frame` outlives `full`, which is dropped
            // at the end of this block, and `full` is only read (resize / compare source), so
            // the `*mut` cast never writes.
            let full = unsafe {
                Mat::new_rows_cols_with_data_unsafe(
                    rows,
                    cols,
                    CV_8UC1,
                    frame.as_ptr().cast::<c_void>().cast_mut(),
                    stride,
                )
            }?;
            let view = GreyView {
                data: frame,
                width,
                height,
                stride,
            };
            self.detect(&full, &view)?;
            self.result.tool = self.measure_tool(&view);
            self.measure_balls(&view);
        }
        if self.result.tool.is_some() {
            self.result.flags.insert(Flags::TOOL_FOUND);
        }
        if self
            .linker
            .link(&mut self.result.balls, &mut self.result.lost)
        {
            self.result.flags.insert(Flags::BALL_LOST);
        }
        self.result.balls.sort_unstable_by_key(|b| b.id);
        Ok(&self.result)
    }

    /// Background estimate, detection image, threshold maps, candidates.
    fn detect(&mut self, full: &Mat, view: &GreyView<'_>) -> Result<(), TrackError> {
        let (width, height) = (view.width, view.height);
        let radius = self.ball_radius_px(width, height);
        let scale = match self.cfg.detect_scale {
            0 => {
                let mut s = MAX_SCALE;
                while s > 1 && radius / (s as f64) < 4.0 {
                    s /= 2;
                }
                s
            }
            s => s.min(MAX_SCALE),
        };
        // A whole number of detection pixels per block, so threshold maps line up.
        let block =
            ((BLOCK_DIAMETERS * 2.0 * radius / scale as f64).round() as usize).max(4) * scale;
        self.background
            .estimate(view, block, self.reference.as_ref());
        let typical = self.background.typical();
        let sigma = self.background.sigma;
        self.noise_rel = (sigma / typical.max(1.0)) as f32;
        // Averaging scale² pixels divides the noise by `scale`.
        let det_noise = self.cfg.noise_sigmas * f64::from(self.noise_rel) / scale as f64;
        let light = self.cfg.ball_contrast.max(det_noise);
        let dark = self.cfg.tool_contrast.max(det_noise);
        let (lo, hi) = self.background.range();
        self.diagnostics = Diagnostics {
            background: typical,
            background_range: (lo, hi),
            noise_sigma: sigma,
            repaired_blocks: self.background.repaired,
            ball_threshold: light,
            tool_threshold: dark,
            detect_scale: scale,
            ..Diagnostics::default()
        };

        self.scale = scale;
        let (dw, dh) = ((width / scale) as i32, (height / scale) as i32);
        if dw == 0 || dh == 0 {
            self.tools.clear();
            self.balls.clear();
            return Ok(());
        }
        if scale > 1 {
            let src = full.roi(Rect::new(0, 0, dw * scale as i32, dh * scale as i32))?;
            // Halving by 2 × 2 area averages has OpenCV's fast SIMD path; a direct 4 × 4 does
            // not (tracking a 1280 × 1024 frame took 1.5 ms with it, 0.68 ms with two halvings).
            let half = Size::new(dw * scale as i32 / 2, dh * scale as i32 / 2);
            if scale == 4 {
                imgproc::resize(&src, &mut self.half, half, 0.0, 0.0, imgproc::INTER_AREA)?;
                imgproc::resize(
                    &self.half,
                    &mut self.small,
                    Size::new(dw, dh),
                    0.0,
                    0.0,
                    imgproc::INTER_AREA,
                )?;
            } else {
                imgproc::resize(&src, &mut self.small, half, 0.0, 0.0, imgproc::INTER_AREA)?;
            }
        }
        let small = std::mem::take(&mut self.small);
        let result = self.find_both(
            if scale == 1 { full } else { &small },
            scale,
            dw,
            dh,
            dark,
            light,
        );
        self.small = small;
        result
    }

    /// Thresholds `detect` against both maps and lists the candidates.
    fn find_both(
        &mut self,
        detect: &Mat,
        scale: usize,
        dw: i32,
        dh: i32,
        dark: f64,
        light: f64,
    ) -> Result<(), TrackError> {
        for (polarity, fraction) in [(Polarity::Dark, dark), (Polarity::Light, light)] {
            self.threshold_map(polarity, fraction, scale, dw, dh)?;
            let map = self.map.roi(Rect::new(0, 0, dw, dh))?;
            let op = match polarity {
                Polarity::Dark => opencv::core::CMP_LT,
                Polarity::Light => opencv::core::CMP_GT,
            };
            opencv::core::compare(detect, &map, &mut self.mask, op)?;
            let radius_mm = match polarity {
                Polarity::Dark => self.cfg.tool_radius.get(),
                Polarity::Light => self.cfg.ball_radius.get(),
            };
            let mut found = std::mem::take(match polarity {
                Polarity::Dark => &mut self.tools,
                Polarity::Light => &mut self.balls,
            });
            find(&self.mask, &mut self.contours, &mut found, scale)?;
            merge_fragments(&mut found, |at| self.expected(at, radius_mm).0);
            match polarity {
                Polarity::Dark => {
                    self.diagnostics.dark_candidates = found.len();
                    self.tools = found;
                }
                Polarity::Light => {
                    self.diagnostics.light_candidates = found.len();
                    self.balls = found;
                }
            }
        }
        Ok(())
    }

    /// `self.map` = the background grid × (1 ± `fraction`, or more in dim blocks), interpolated
    /// to detection size.
    fn threshold_map(
        &mut self,
        polarity: Polarity,
        fraction: f64,
        scale: usize,
        dw: i32,
        dh: i32,
    ) -> Result<(), TrackError> {
        let (nx, ny, block, levels) = self.background.grid();
        // The noise in grey levels is about the same everywhere, the level is not: where the
        // light is dim (vignetted corners) the same noise is a larger contrast, so each block's
        // threshold is at least `noise_sigmas` of its own relative noise.
        let floor = (self.cfg.noise_sigmas * self.background.sigma / scale as f64) as f32;
        let fraction = fraction as f32;
        let bytes: Vec<u8> = levels
            .iter()
            .map(|&l| {
                let f = fraction.max(floor / l.max(1.0));
                let t = match polarity {
                    Polarity::Dark => l * (1.0 - f),
                    Polarity::Light => l * (1.0 + f),
                };
                t.round().clamp(0.0, 255.0) as u8
            })
            .collect();
        self.grid = Mat::new_rows_cols_with_data(ny as i32, nx as i32, &bytes)?.try_clone()?;
        let per = (block / scale) as i32;
        let size = Size::new((nx as i32 * per).max(dw), (ny as i32 * per).max(dh));
        imgproc::resize(
            &self.grid,
            &mut self.map,
            size,
            0.0,
            0.0,
            imgproc::INTER_LINEAR,
        )?;
        Ok(())
    }

    /// Expected radius (px) and area (px²) of a disc of `radius_mm` seen near pixel `at`.
    fn expected(&self, at: Point2<f64>, radius_mm: f64) -> (f64, f64) {
        let mm = self.model.pixel_to_plane(at);
        let area = self.model.disc_area_px(mm, radius_mm);
        ((area / std::f64::consts::PI).sqrt(), area)
    }

    /// Weights below this are background noise: a number of noise σ relative to the local
    /// level (the noise in grey levels is about the same everywhere, the level is not).
    fn weight_floor(&self, bg: &crate::background::Local) -> f32 {
        WEIGHT_FLOOR_SIGMAS * self.noise_rel * self.background.typical() as f32 / bg.level as f32
    }

    /// Extra window radius a blurred rim needs.
    fn blur_margin(&self) -> f64 {
        2.0 * self.cfg.blur_px.max(0.0)
    }

    /// Refines a lone disc: contrast-weighted centroid against the local background, two
    /// passes, the second in a window re-centred on the first (the window must be centred
    /// for the clipped weights to stay symmetric).
    fn refine_disc(
        &self,
        view: &GreyView<'_>,
        at: Point2<f64>,
        radius_px: f64,
        polarity: Polarity,
        half: f32,
        foreign: &Foreign<'_>,
    ) -> Option<(Point2<f64>, f64, f64, f64)> {
        let bg = self.background.local(at.x, at.y);
        let floor = WEIGHT_FLOOR_SIGMAS
            * self.noise_rel
            * (bg.level as f32).recip()
            * self.background.typical() as f32;
        let blur = self.blur_margin();
        let mut c = view.disc_centroid(
            at,
            radius_px + FIRST_MARGIN_PX + blur,
            &bg,
            polarity,
            half,
            floor,
            foreign,
        )?;
        {
            let bg = self.background.local(c.at.x, c.at.y);
            c = view.disc_centroid(
                c.at,
                radius_px + RIM_MARGIN_PX + blur,
                &bg,
                polarity,
                half,
                floor,
                foreign,
            )?;
        }
        Some((c.at, c.area, c.mass, bg.level))
    }

    fn measure_tool(&mut self, view: &GreyView<'_>) -> Option<TrackedBlob> {
        let radius = self.cfg.tool_radius.get();
        // The tool is the dark blob whose size is nearest the tool's; a blob much larger (a
        // dark corner, a shadow) or smaller (dirt) is not the tool.
        let mut best: Option<(f64, Candidate)> = None;
        for c in &self.tools {
            let (radius_px, expect) = self.expected(c.at, radius);
            let ratio = c.area / expect;
            let lo = if c.at_edge {
                self.cfg.min_area_fraction
            } else {
                TOOL_AREA.0
            };
            let side = f64::from(c.rect.width.max(c.rect.height));
            let fits = (lo..=TOOL_AREA.1).contains(&ratio)
                && side <= 2.0 * (radius_px + self.blur_margin()) + 4.0 * MAX_SCALE as f64;
            let score = (ratio.ln()).abs();
            if fits && best.is_none_or(|b| score < b.0) {
                best = Some((score, *c));
            }
        }
        self.diagnostics.tool_candidates = usize::from(best.is_some());
        let (_, best) = best?;
        let (radius_px, _) = self.expected(best.at, radius);
        let half = (self.diagnostics.tool_threshold / 2.0) as f32;
        let (px, area_px, mass, _) = self.refine_disc(
            view,
            best.at,
            radius_px,
            Polarity::Dark,
            half,
            &Foreign::NONE,
        )?;
        let (_, expect) = self.expected(px, radius);
        self.diagnostics.tool_contrast = Some(-mass / expect);
        Some(TrackedBlob {
            px,
            mm: self.model.pixel_to_plane(px),
            area_px,
        })
    }

    /// The ball's shape at `px` for the edge fit: its radius along x (pixels) and the ratio
    /// of that to its radius along y, from the calibration (`radius_px` is the radius of a
    /// circle of the same area).
    fn shape(&self, px: Point2<f64>, radius_px: f64) -> (f64, f64) {
        let s = self.model.mm_per_px_at(self.model.pixel_to_plane(px));
        let aspect = s.y / s.x;
        (radius_px * aspect.sqrt(), aspect)
    }

    /// The tool's pixels a ball at `px` must not be fitted to: its disc grown by the edge
    /// model's reach and `KEEP_OUT_MARGIN_PX`; `None` when the ball's fit cannot reach them
    /// (its rim plus the model's reach, with the radius the fit may then grow by).
    fn tool_keep_out(&self, px: Point2<f64>, radius_px: f64) -> Option<KeepOut> {
        let tool = self.result.tool?;
        let (rt, _) = self.expected(tool.px, self.cfg.tool_radius.get());
        let reach = self.edge.reach();
        // The larger semi-axis, for pixels that are not square.
        let larger = |(rx, aspect): (f64, f64)| rx.max(rx / aspect);
        let radius = larger(self.shape(tool.px, rt)) + reach + KEEP_OUT_MARGIN_PX;
        let ball = larger(self.shape(px, radius_px)) * 1.15 + reach;
        ((tool.px - px).norm() < radius + ball).then_some(KeepOut {
            centre: tool.px,
            radius,
        })
    }

    fn measure_balls(&mut self, view: &GreyView<'_>) {
        let radius = self.cfg.ball_radius.get();
        // Lone-ball candidates are measured once; blobs of one ball's size also give the
        // balls' contrast in this frame: a blurred disc keeps its mass, so mass / area is the
        // contrast whatever the blur. Half of it is where a blurred rim crosses the true one:
        // the level for area counts.
        self.contrasts.clear();
        let mut lone = std::mem::take(&mut self.lone);
        lone.clear();
        for n in 0..self.balls.len() {
            let c = self.balls[n];
            let (radius_px, expect) = self.expected(c.at, radius);
            if c.area < self.cfg.min_area_fraction * expect {
                self.diagnostics.small_candidates += 1;
                continue;
            }
            if c.area > self.cfg.merged_area_fraction * expect {
                continue;
            }
            if let Some((px, _, mass, _)) =
                self.refine_disc(view, c.at, radius_px, Polarity::Light, 0.0, &Foreign::NONE)
            {
                // The contrast is the plateau's, inside the reach of the blur. Mass / area
                // read it 12 % low at 1.8 px blur and noise σ 9 (the blurred rim's tail under
                // the weight floor is clipped), and half of that as the count level put a ball
                // too many in clusters.
                if !c.at_edge
                    && (0.6..=1.3).contains(&(c.area / expect))
                    && let Some(p) = view.plateau(
                        px,
                        radius_px - PLATEAU_BLUR_SIGMAS * self.cfg.blur_px.max(0.5),
                        &self.background.local(px.x, px.y),
                        &mut self.scratch,
                    )
                {
                    self.contrasts.push(p);
                }
                // The centroid is the start; the edge fit the measurement.
                let bg = self.background.local(px.x, px.y);
                let flat = self.reference.as_ref().map(|r| Flat {
                    inv: &r.inv,
                    width: r.width,
                    scale: self.background.exposure.max(f32::EPSILON).recip(),
                });
                let px = self
                    .edge
                    .fit(
                        view,
                        px,
                        self.shape(px, radius_px),
                        &bg,
                        flat,
                        mass / expect,
                        &Foreign::NONE,
                        self.tool_keep_out(px, radius_px),
                    )
                    .filter(|p| (p - px).norm() < 1.0)
                    .unwrap_or(px);
                lone.push((n, px, mass / expect));
            }
        }
        // A lone ball with another blob's light in its windows (a neighbour under a millimetre
        // away; two of them pulled a ball 1.1 px): measured again without that light, now that
        // the neighbours' centres are known.
        for k in 0..lone.len() {
            let (n, px, _) = lone[k];
            let (radius_px, _) = self.expected(px, radius);
            let reach = radius_px + FIRST_MARGIN_PX + self.blur_margin() + 1.0;
            let near = |q: Point2<f64>| (q - px).norm() < reach + radius_px;
            let crowded = (0..self.balls.len()).any(|m| {
                m != n && {
                    let o = self.balls[m].rect;
                    f64::from(o.x) <= px.x + reach
                        && f64::from(o.x + o.width) >= px.x - reach
                        && f64::from(o.y) <= px.y + reach
                        && f64::from(o.y + o.height) >= px.y - reach
                }
            });
            if !crowded {
                continue;
            }
            let mut foreign = std::mem::take(&mut self.foreign);
            foreign.clear();
            foreign.extend(
                lone.iter()
                    .filter(|&&(m, q, _)| m != n && near(q))
                    .map(|&(_, q, _)| q),
            );
            let r = reach.ceil() as i64;
            let w = Window::around(
                view,
                px.x as i64 - r,
                px.y as i64 - r,
                2 * r + 1,
                2 * r + 1,
                0,
            );
            let (x0, y0, cols) = self.label_window(w).unwrap_or((0, 0, 0));
            if cols == 0 {
                self.labels.clear();
            }
            let own = self.own_labels(n, x0, y0, cols);
            let labels = std::mem::take(&mut self.labels);
            let theirs = Foreign {
                centres: &foreign,
                radius2: 0.0,
                labels: &labels,
                cols,
                x0,
                y0,
                scale: self.scale.max(1),
                own,
            };
            let c = self.balls[n];
            if let Some((p, _, mass, _)) =
                self.refine_disc(view, c.at, radius_px, Polarity::Light, 0.0, &theirs)
            {
                let bg = self.background.local(p.x, p.y);
                let flat = self.reference.as_ref().map(|r| Flat {
                    inv: &r.inv,
                    width: r.width,
                    scale: self.background.exposure.max(f32::EPSILON).recip(),
                });
                let (_, expect) = self.expected(p, radius);
                lone[k].1 = self
                    .edge
                    .fit(
                        view,
                        p,
                        self.shape(p, radius_px),
                        &bg,
                        flat,
                        mass / expect,
                        &theirs,
                        self.tool_keep_out(p, radius_px),
                    )
                    .filter(|q| (q - p).norm() < 1.0)
                    .unwrap_or(p);
            }
            self.foreign = foreign;
            self.labels = labels;
        }
        let contrast = if self.contrasts.is_empty() {
            // No lone ball to measure (every ball in a cluster): the last frame's contrast,
            // which the camera keeps; before any, assume the threshold sits at 40 % of it.
            self.last_contrast
                .or_else(|| self.cluster_contrast(view))
                .unwrap_or(self.diagnostics.ball_threshold * 2.5)
        } else {
            let m = self.contrasts.len() / 2;
            let c = *self.contrasts.select_nth_unstable_by(m, f64::total_cmp).1;
            self.last_contrast = Some(c);
            c
        };
        self.diagnostics.ball_contrast = (!self.contrasts.is_empty()).then_some(contrast);
        self.ball_half = (contrast / 2.0) as f32;
        for &(n, px, relative_mass) in &lone {
            // The disc's area in ball areas is its mass over the balls' contrast.
            if relative_mass >= self.cfg.min_area_fraction * contrast {
                let flags = if self.balls[n].at_edge {
                    Flags::AT_EDGE
                } else {
                    Flags::empty()
                };
                self.push_ball(px, flags, 1);
            }
        }
        self.lone = lone;
        // Blobs of several balls. A blob's window (its bounding box and a margin) can hold light
        // of balls outside the blob: a lone neighbour a fraction of a millimetre away, or one
        // in the empty corner of a diagonal pair's box. Their pixels are left to them: first
        // the lone balls measured above, then, for a blob near another merged blob, that
        // blob's balls from a first pass.
        let mut merged = std::mem::take(&mut self.merged);
        merged.clear();
        for n in 0..self.balls.len() {
            let c = self.balls[n];
            let (_, expect) = self.expected(c.at, radius);
            if c.area > self.cfg.merged_area_fraction * expect {
                merged.push(n);
            }
        }
        self.diagnostics.merged_candidates += merged.len();
        let mut known = std::mem::take(&mut self.known);
        known.clear();
        known.extend(self.result.balls.iter().map(|b| b.px));
        let mut parts = std::mem::take(&mut self.parts);
        parts.clear();
        for &n in &merged {
            self.split(view, n, &known, &mut parts);
        }
        for p in &parts {
            if p.flags.contains(Flags::BALLS_MERGED) {
                self.result.flags.insert(Flags::BALLS_MERGED);
            }
            self.push_ball(p.px, p.flags, p.blob_count);
        }
        self.merged = merged;
        self.known = known;
        self.parts = parts;
    }

    /// The balls' contrast from the largest blob when every ball is in a cluster and no frame
    /// has shown one alone: a blurred disc keeps its mass (contrast × area) and its area at
    /// half contrast, so the contrast is the fixed point of mass / (area at half of it),
    /// approached from a guess (each step cuts the error by about half at 2 px blur).
    fn cluster_contrast(&self, view: &GreyView<'_>) -> Option<f64> {
        let c = self.balls.iter().max_by(|a, b| a.area.total_cmp(&b.area))?;
        let w = window_around(view, c.rect, self.split_margin());
        let centre = Point2::new((w.i0 + w.i1) as f64 / 2.0, (w.j0 + w.j1) as f64 / 2.0);
        let bg = self.background.local(centre.x, centre.y);
        let mass = view.light_mass(w, &bg, self.weight_floor(&bg));
        let mut contrast = self.diagnostics.ball_threshold * 2.5;
        for _ in 0..8 {
            let area = view.count_light(w, &bg, (contrast / 2.0) as f32, &Foreign::NONE) as f64;
            if area <= 0.0 {
                return None;
            }
            contrast = mass / area;
        }
        (contrast.is_finite() && contrast > 0.0).then_some(contrast)
    }

    /// Connected components of the ball mask over `w` (frame pixels) into `self.labels`; returns
    /// the detection-pixel origin and width of the labelled area.
    fn label_window(&mut self, w: Window) -> Result<(usize, usize, usize), TrackError> {
        let s = self.scale.max(1);
        let (cols, rows) = (self.mask.cols() as usize, self.mask.rows() as usize);
        let (x0, y0) = (w.i0 / s, w.j0 / s);
        let (x1, y1) = (
            (w.i1 / s).min(cols.saturating_sub(1)),
            (w.j1 / s).min(rows.saturating_sub(1)),
        );
        self.labels.clear();
        if x1 < x0 || y1 < y0 {
            return Ok((x0, y0, 0));
        }
        let roi = self.mask.roi(Rect::new(
            x0 as i32,
            y0 as i32,
            (x1 - x0 + 1) as i32,
            (y1 - y0 + 1) as i32,
        ))?;
        imgproc::connected_components(&roi, &mut self.label_mat, 8, opencv::core::CV_32S)?;
        let width = x1 - x0 + 1;
        for y in 0..(y1 - y0 + 1) {
            self.labels
                .extend_from_slice(self.label_mat.at_row::<i32>(y as i32)?);
        }
        Ok((x0, y0, width))
    }

    /// The labels of candidate `n`'s own components in `self.labels` (see `label_window`).
    fn own_labels(&self, n: usize, x0: usize, y0: usize, cols: usize) -> [i32; 4] {
        let c = &self.balls[n];
        let mut own = [-1i32; 4];
        for (o, s) in own.iter_mut().zip(&c.seeds[..usize::from(c.fragments)]) {
            let (sx, sy) = (s.x as usize, s.y as usize);
            if cols > 0
                && sx >= x0
                && sy >= y0
                && sx - x0 < cols
                && let Some(&l) = self.labels.get((sy - y0) * cols + (sx - x0))
            {
                *o = l;
            }
        }
        own
    }

    /// Whether a ball centred at `p` may have light in candidate `n`'s split window.
    fn reaches(&self, n: usize, p: Point2<f64>) -> bool {
        let r = self.balls[n].rect;
        let reach = self.split_margin() as f64 + self.ball_radius_at(p) + 1.0;
        p.x >= f64::from(r.x) - reach
            && p.x <= f64::from(r.x + r.width - 1) + reach
            && p.y >= f64::from(r.y) - reach
            && p.y <= f64::from(r.y + r.height - 1) + reach
    }

    /// Ball radius in pixels at `p`.
    fn ball_radius_at(&self, p: Point2<f64>) -> f64 {
        self.expected(p, self.cfg.ball_radius.get()).0
    }

    /// Margin of a split window around the blob's bounding box: the blurred rim.
    fn split_margin(&self) -> i64 {
        2 + self.blur_margin().ceil() as i64
    }

    /// A blob larger than one ball (candidate `n`): count the balls it holds from its area at
    /// half the frame's ball contrast (independent of how bright the light is there) and split
    /// its light mass by k-means, seeded with earlier positions inside the blob when there are
    /// enough. Parts that turn out separated by more than a pixel are reported as lone balls.
    /// The window is the blob's bounding box and a margin, but only the blob's light is split:
    /// pixels other blobs were detected in, and light nearer a ball of `known` than to this
    /// blob's, are theirs (see `Foreign`). The balls go to `out`.
    fn split(&mut self, view: &GreyView<'_>, n: usize, known: &[Point2<f64>], out: &mut Vec<Part>) {
        let c = self.balls[n];
        let (radius_px, expect) = self.expected(c.at, self.cfg.ball_radius.get());
        let r = c.rect;
        let w = window_around(view, r, self.split_margin());
        let mut foreign = std::mem::take(&mut self.foreign);
        foreign.clear();
        foreign.extend(known.iter().copied().filter(|&p| self.reaches(n, p)));
        // Another candidate's pixels may be in the window: label the mask there (cheap, the
        // window is small) unless no other candidate's box comes near.
        let crowded = (0..self.balls.len()).any(|m| {
            m != n && {
                let o = self.balls[m].rect;
                let margin = self.split_margin() as i32;
                o.x <= r.x + r.width + margin
                    && o.x + o.width + margin >= r.x
                    && o.y <= r.y + r.height + margin
                    && o.y + o.height + margin >= r.y
            }
        });
        let (x0, y0, cols) = if crowded {
            self.label_window(w).unwrap_or((0, 0, 0))
        } else {
            self.labels.clear();
            (0, 0, 0)
        };
        if cols == 0 {
            self.labels.clear();
        }
        let own = self.own_labels(n, x0, y0, cols);
        let labels = std::mem::take(&mut self.labels);
        let edge = if c.at_edge {
            Flags::AT_EDGE
        } else {
            Flags::empty()
        };
        let centre = Point2::new((w.i0 + w.i1) as f64 / 2.0, (w.j0 + w.j1) as f64 / 2.0);
        let bg = self.background.local(centre.x, centre.y);
        let theirs = Foreign {
            centres: &foreign,
            radius2: (radius_px + 0.5).powi(2),
            labels: &labels,
            cols,
            x0,
            y0,
            scale: self.scale.max(1),
            own,
        };
        let count = view.count_light(w, &bg, self.ball_half, &theirs) as f64;
        let k = ((count / expect).round() as usize).clamp(1, MAX_SPLIT);
        if k == 1 {
            if let Some((px, area_px, _, _)) = self.refine_disc(
                view,
                c.at,
                radius_px,
                Polarity::Light,
                self.ball_half,
                &theirs,
            ) && area_px >= self.cfg.min_area_fraction * expect
            {
                out.push(Part {
                    px,
                    flags: edge,
                    blob_count: 1,
                });
            }
            self.foreign = foreign;
            self.labels = labels;
            return;
        }
        self.seeds.clear();
        let (lo_x, hi_x) = (
            f64::from(r.x) - radius_px,
            f64::from(r.x + r.width) + radius_px,
        );
        let (lo_y, hi_y) = (
            f64::from(r.y) - radius_px,
            f64::from(r.y + r.height) + radius_px,
        );
        for mm in self.linker.recent_positions() {
            let p = self.model.plane_to_pixel(mm);
            // A neighbour's earlier position is not a seed of this blob.
            let neighbour = foreign
                .iter()
                .any(|f| (f - p).norm_squared() < radius_px * radius_px);
            if (lo_x..=hi_x).contains(&p.x) && (lo_y..=hi_y).contains(&p.y) && !neighbour {
                self.seeds.push(((p - c.at).norm_squared(), p));
            }
        }
        let mut centres = std::mem::take(&mut self.centres);
        centres.clear();
        let floor = self.weight_floor(&bg);
        // Two balls: the long axis is the exact start. More: earlier positions keep a
        // cluster's partition (and so its identities) from flipping between frames.
        // The long axis, unless earlier positions are a better start: they are when the
        // cluster held still (they keep its partition, and so its identities, from flipping
        // between frames), not when a ball was just put back next to others or tracks were
        // lost, which ends k-means in a wrong partition (three balls found 10–26 px off). The
        // start whose partition fits the light better wins; a tie keeps the earlier positions.
        let mut axis_start = std::mem::take(&mut self.axis_start);
        axis_start.clear();
        if let Some((mean, axis, sd)) = view.principal_axis(w, &bg, floor, &theirs) {
            // Spread along the blob's long axis; for two touching discs ±sd is near their centres.
            let spread = sd * ((k - 1) as f64).sqrt();
            for n in 0..k {
                let t = -1.0 + 2.0 * n as f64 / (k - 1) as f64;
                axis_start.push(mean + axis * (t * spread));
            }
        }
        let cost_axis = if axis_start.is_empty() {
            f64::INFINITY
        } else {
            view.split_light(w, &bg, floor, &mut axis_start, &theirs, 20)
        };
        if k > 2 && self.seeds.len() >= k {
            self.seeds.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            centres.extend(self.seeds[..k].iter().map(|s| s.1));
            let cost = view.split_light(w, &bg, floor, &mut centres, &theirs, 20);
            if cost_axis < cost * (1.0 - SAME_FIT) {
                centres.clear();
                centres.extend_from_slice(&axis_start);
            }
        } else {
            centres.extend_from_slice(&axis_start);
        }
        self.axis_start = axis_start;
        // Each k-means centre is the contrast-weighted centroid of its own cell of the blob
        // (its pixels nearer it than any other centre): for parts separated by a gap, that
        // cell holds the whole disc and nothing of the neighbour's, as good as a lone ball's
        // measurement. Only parts closer than a diameter plus a pixel actually touch.
        let apart = 2.0 * radius_px + 1.0;
        for (m, &p) in centres.iter().enumerate() {
            let alone = centres
                .iter()
                .enumerate()
                .all(|(l, &q)| l == m || (q - p).norm() > apart);
            let (flags, blob_count) = if alone {
                (edge, 1)
            } else {
                (edge | Flags::BALLS_MERGED, k as u8)
            };
            out.push(Part {
                px: p,
                flags,
                blob_count,
            });
        }
        self.centres = centres;
        self.foreign = foreign;
        self.labels = labels;
    }

    fn push_ball(&mut self, px: Point2<f64>, flags: Flags, blob_count: u8) {
        self.result.balls.push(TrackedBall {
            id: BallId(u32::MAX),
            px,
            mm: self.model.pixel_to_plane(px),
            flags,
            blob_count,
        });
    }
}

/// Lists the outer contours of `mask` (detection pixels) as candidates in frame pixels.
fn find(
    mask: &Mat,
    contours: &mut Vector<Vector<Point>>,
    candidates: &mut Vec<Candidate>,
    scale: usize,
) -> Result<(), TrackError> {
    imgproc::find_contours(
        mask,
        contours,
        imgproc::RETR_EXTERNAL,
        imgproc::CHAIN_APPROX_SIMPLE,
        Point::default(),
    )?;
    let (cols, rows) = (mask.cols(), mask.rows());
    let s = scale as f64;
    // A detection pixel k covers frame pixels k·s … k·s + s − 1: its centre is k·s + (s − 1)/2.
    let to_frame = |v: f64| v * s + (s - 1.0) / 2.0;
    candidates.clear();
    for contour in contours.iter() {
        let m = imgproc::moments(&contour, false)?;
        let rect = imgproc::bounding_rect(&contour)?;
        let at = if m.m00 > 0.0 {
            Point2::new(m.m10 / m.m00, m.m01 / m.m00)
        } else {
            Point2::new(
                f64::from(rect.x) + f64::from(rect.width - 1) / 2.0,
                f64::from(rect.y) + f64::from(rect.height - 1) / 2.0,
            )
        };
        let at_edge = rect.x <= 0
            || rect.y <= 0
            || rect.x + rect.width >= cols
            || rect.y + rect.height >= rows;
        let si = scale as i32;
        // The contour polygon runs through boundary pixel centres: its area misses about half
        // the perimeter. Add it back so areas compare with disc areas.
        let perimeter = imgproc::arc_length(&contour, true)?;
        candidates.push(Candidate {
            area: (m.m00 + perimeter / 2.0 + 1.0) * s * s,
            at: Point2::new(to_frame(at.x), to_frame(at.y)),
            rect: Rect::new(rect.x * si, rect.y * si, rect.width * si, rect.height * si),
            at_edge,
            seeds: [contour.get(0)?; 4],
            fragments: 1,
        });
    }
    Ok(())
}

/// Merges blobs that are fragments of one disc: noise near the threshold can cut a rim into
/// pieces whose centroids lie closer together than a radius, which two distinct discs' never
/// do (touching discs are one blob, their centres a diameter apart).
fn merge_fragments(candidates: &mut Vec<Candidate>, radius_at: impl Fn(Point2<f64>) -> f64) {
    let mut n = 0;
    while n < candidates.len() {
        let mut m = n + 1;
        let mut merged = false;
        while m < candidates.len() {
            let (a, b) = (candidates[n], candidates[m]);
            if (a.at - b.at).norm() < radius_at(a.at) {
                let area = a.area + b.area;
                let at = Point2::from((a.at.coords * a.area + b.at.coords * b.area) / area);
                let x0 = a.rect.x.min(b.rect.x);
                let y0 = a.rect.y.min(b.rect.y);
                let x1 = (a.rect.x + a.rect.width).max(b.rect.x + b.rect.width);
                let y1 = (a.rect.y + a.rect.height).max(b.rect.y + b.rect.height);
                let mut seeds = a.seeds;
                let mut fragments = a.fragments;
                for &s in &b.seeds[..usize::from(b.fragments)] {
                    if usize::from(fragments) < seeds.len() {
                        seeds[usize::from(fragments)] = s;
                        fragments += 1;
                    }
                }
                candidates[n] = Candidate {
                    area,
                    at,
                    rect: Rect::new(x0, y0, x1 - x0, y1 - y0),
                    at_edge: a.at_edge || b.at_edge,
                    seeds,
                    fragments,
                };
                candidates.swap_remove(m);
                merged = true;
            } else {
                m += 1;
            }
        }
        if !merged {
            n += 1;
        }
    }
}

/// The blob's bounding rectangle grown by `margin` pixels, clipped to the frame.
fn window_around(view: &GreyView<'_>, r: Rect, margin: i64) -> Window {
    Window::around(
        view,
        r.x.into(),
        r.y.into(),
        r.width.into(),
        r.height.into(),
        margin,
    )
}

#[cfg(test)]
mod error_tests {
    use super::TrackError;
    use std::error::Error;

    #[test]
    fn an_opencv_failure_is_printed_once_in_a_chain() {
        let e = TrackError::from(opencv::Error::new(-215, "Assertion failed: size"));
        assert!(e.source().is_none(), "the message already holds the cause");
        assert_eq!(e.to_string().matches("Assertion failed").count(), 1, "{e}");
    }
}
