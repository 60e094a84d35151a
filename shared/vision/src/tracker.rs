//! The per-frame pipeline: wrap the caller's frame as a `Mat` without copying, subsample it for
//! detection, threshold dark (tool) and light (ball) pixels into a reused scratch mask, find outer
//! contours, measure each blob at full resolution on the grey frame, split merged balls, convert
//! to millimetres and link identities.
//!
//! Detection runs on every `detect_step`-th row (2 by default) through a strided `Mat` header,
//! so subsampling costs nothing: blob finding costs in proportion to the pixels scanned and
//! dominates the frame time, while a ball stays about ten detection rows high. All measurement
//! is then done on the full-resolution frame.

use crate::blob::{GreyView, Polarity, Window};
use crate::config::TrackerConfig;
use crate::link::Linker;
use crate::result::{BallId, Flags, TrackResult, TrackedBall, TrackedBlob};
use nalgebra::Point2;
use opencv::core::{CV_8UC1, Mat, Point, Rect, Vector};
use opencv::imgproc;
use opencv::prelude::MatTraitConst;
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
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Extra window radius around a blob's expected rim, in pixels: covers the anti-aliased edge
/// (pixel centres up to ≈0.7 px outside the rim) plus the error of the previous estimate.
const RIM_MARGIN_PX: f64 = 1.2;
/// The same for the first pass, which starts from the coarse detection (off by up to a
/// detection pixel).
const FIRST_MARGIN_PX: f64 = 2.5;
/// Most balls one blob is split into; beyond it the area estimate is meaningless anyway.
const MAX_SPLIT: usize = 16;
/// Largest subsampling step accepted.
const MAX_STEP: usize = 4;

/// A blob found at detection resolution, in full-frame pixels.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    /// Contour polygon area (≈ pixel count minus half the perimeter), frame pixels².
    area: f64,
    /// Contour centroid (bounding-box centre for degenerate contours).
    at: Point2<f64>,
    /// Bounding box, grown to cover the frame pixels the detection pixels stand for.
    rect: Rect,
    /// The blob reaches the frame border.
    at_edge: bool,
}

/// Finds the tool and balls in Grey8 frames; see the crate docs.
pub struct Tracker {
    cfg: TrackerConfig,
    model: CameraModel,
    mask: Mat,
    contours: Vector<Vector<Point>>,
    tools: Vec<Candidate>,
    balls: Vec<Candidate>,
    linker: Linker,
    result: TrackResult,
    scratch: Vec<u8>,
    centres: Vec<Point2<f64>>,
    seeds: Vec<(f64, Point2<f64>)>,
}

impl Tracker {
    pub fn new(cfg: TrackerConfig, model: CameraModel) -> Tracker {
        Tracker {
            linker: Linker::new(cfg.max_jump.get(), cfg.keep_lost_frames),
            cfg,
            model,
            mask: Mat::default(),
            contours: Vector::new(),
            tools: Vec::new(),
            balls: Vec::new(),
            result: TrackResult::default(),
            scratch: Vec::new(),
            centres: Vec::new(),
            seeds: Vec::new(),
        }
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
        let too_large = || TrackError::TooLarge { width, height };
        let rows = i32::try_from(height).map_err(|_| too_large())?;
        let cols = i32::try_from(width).map_err(|_| too_large())?;
        self.result.tool = None;
        self.result.balls.clear();
        self.result.lost.clear();
        self.result.flags = Flags::empty();
        let step = self.cfg.detect_step.clamp(1, MAX_STEP);
        let detect_rows = (rows - 1) / step as i32 + 1;
        if rows > 0 && cols > 0 {
            // Detection sees rows 0, step, 2·step, … through a header whose row step is
            // `step` rows: subsampling without touching a pixel.
            // SAFETY: the header's last row starts at (detect_rows − 1)·step·stride ≤
            // (height − 1)·stride and is `width` bytes long, inside `frame` (checked above);
            // `frame` outlives `detect`, which is dropped at the end of this block, and
            // `detect` is only read (threshold source), so the `*mut` cast never writes.
            let detect = unsafe {
                Mat::new_rows_cols_with_data_unsafe(
                    detect_rows,
                    cols,
                    CV_8UC1,
                    frame.as_ptr().cast::<c_void>().cast_mut(),
                    stride * step,
                )
            }?;
            let detect = &detect;
            let view = GreyView {
                data: frame,
                width,
                height,
                stride,
            };
            find(
                detect,
                &mut self.mask,
                &mut self.contours,
                &mut self.tools,
                &self.cfg,
                Polarity::Dark,
                step,
                view,
            )?;
            find(
                detect,
                &mut self.mask,
                &mut self.contours,
                &mut self.balls,
                &self.cfg,
                Polarity::Light,
                step,
                view,
            )?;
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

    /// Expected radius (px) and area (px²) of a disc of `radius_mm` seen near pixel `at`.
    fn expected(&self, at: Point2<f64>, radius_mm: f64) -> (f64, f64) {
        let mm = self.model.pixel_to_plane(at);
        let area = self.model.disc_area_px(mm, radius_mm);
        ((area / std::f64::consts::PI).sqrt(), area)
    }

    /// Refines a lone disc: local background from the box around its blob, then two passes of
    /// intensity-weighted centroid, the second in a window re-centred on the first.
    fn refine_disc(
        &mut self,
        view: &GreyView<'_>,
        c: &Candidate,
        radius_px: f64,
        polarity: Polarity,
    ) -> Option<(Point2<f64>, f64)> {
        let margin = FIRST_MARGIN_PX.ceil() as i64 + 1;
        let r = c.rect;
        let w = window_around(view, r, margin);
        let bg = view.border_median(w, &mut self.scratch);
        let threshold = match polarity {
            Polarity::Dark => self.cfg.tool_threshold,
            Polarity::Light => self.cfg.ball_threshold,
        };
        let first =
            view.disc_centroid(c.at, radius_px + FIRST_MARGIN_PX, bg, polarity, threshold)?;
        let second =
            view.disc_centroid(first.at, radius_px + RIM_MARGIN_PX, bg, polarity, threshold)?;
        Some((second.at, second.area))
    }

    fn measure_tool(&mut self, view: &GreyView<'_>) -> Option<TrackedBlob> {
        let radius = self.cfg.tool_radius.get();
        // The tool is the largest dark blob of plausible size.
        let mut best: Option<Candidate> = None;
        for c in &self.tools {
            let (_, expect) = self.expected(c.at, radius);
            if c.area >= self.cfg.min_area_fraction * expect && best.is_none_or(|b| c.area > b.area)
            {
                best = Some(*c);
            }
        }
        let best = best?;
        let (radius_px, _) = self.expected(best.at, radius);
        self.refine_disc(view, &best, radius_px, Polarity::Dark)
            .map(|(px, area_px)| TrackedBlob {
                px,
                mm: self.model.pixel_to_plane(px),
                area_px,
            })
    }

    fn measure_balls(&mut self, view: &GreyView<'_>) {
        let radius = self.cfg.ball_radius.get();
        for n in 0..self.balls.len() {
            let c = self.balls[n];
            let (radius_px, expect) = self.expected(c.at, radius);
            if c.area < self.cfg.min_area_fraction * expect
                && f64::from(c.rect.width.max(c.rect.height)) <= radius_px
            {
                continue;
            }
            if c.area <= self.cfg.merged_area_fraction * expect {
                self.lone_ball(view, &c, radius_px, expect);
            } else {
                self.split(view, &c, radius_px, expect);
            }
        }
    }

    fn lone_ball(&mut self, view: &GreyView<'_>, c: &Candidate, radius_px: f64, expect: f64) {
        if let Some((px, area_px)) = self.refine_disc(view, c, radius_px, Polarity::Light)
            && area_px >= self.cfg.min_area_fraction * expect
        {
            let flags = if c.at_edge {
                Flags::AT_EDGE
            } else {
                Flags::empty()
            };
            self.push_ball(px, flags, 1);
        }
    }

    /// A blob larger than one ball: estimate how many balls it holds from its full-resolution
    /// area and split its light mass by k-means, seeded with earlier positions inside the blob
    /// when there are enough. Parts that turn out separated by more than a pixel (subsampling
    /// can bridge a narrow gap) are measured as lone balls instead.
    fn split(&mut self, view: &GreyView<'_>, c: &Candidate, radius_px: f64, expect: f64) {
        let r = c.rect;
        let w = window_around(view, r, 2);
        let count = view.count(w, Polarity::Light, self.cfg.ball_threshold) as f64;
        let k = ((count / expect).round() as usize).clamp(1, MAX_SPLIT);
        if k == 1 {
            self.lone_ball(view, c, radius_px, expect);
            return;
        }
        let bg = view.border_median(w, &mut self.scratch);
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
            if (lo_x..=hi_x).contains(&p.x) && (lo_y..=hi_y).contains(&p.y) {
                self.seeds.push(((p - c.at).norm_squared(), p));
            }
        }
        let mut centres = std::mem::take(&mut self.centres);
        centres.clear();
        if self.seeds.len() >= k {
            self.seeds.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            centres.extend(self.seeds[..k].iter().map(|s| s.1));
        } else if let Some((mean, axis, sd)) = view.principal_axis(w, bg) {
            // Spread along the blob's long axis; for two touching discs ±sd is near their centres.
            let spread = sd * ((k - 1) as f64).sqrt();
            for n in 0..k {
                let t = -1.0 + 2.0 * n as f64 / (k - 1) as f64;
                centres.push(mean + axis * (t * spread));
            }
        }
        view.split_light(w, bg, &mut centres, 20);
        let apart = 2.0 * radius_px + 1.0;
        let mut any_merged = false;
        for (n, &p) in centres.iter().enumerate() {
            let alone = centres
                .iter()
                .enumerate()
                .all(|(m, &q)| m == n || (q - p).norm() > apart);
            if alone {
                let part = Candidate { at: p, ..*c };
                if let Some((px, _)) = self.refine_disc(view, &part, radius_px, Polarity::Light) {
                    let flags = if c.at_edge {
                        Flags::AT_EDGE
                    } else {
                        Flags::empty()
                    };
                    self.push_ball(px, flags, 1);
                }
            } else {
                any_merged = true;
                let mut flags = Flags::BALLS_MERGED;
                if c.at_edge {
                    flags.insert(Flags::AT_EDGE);
                }
                self.push_ball(p, flags, k as u8);
            }
        }
        if any_merged {
            self.result.flags.insert(Flags::BALLS_MERGED);
        }
        self.centres = centres;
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

/// Thresholds the detection image into `mask` and lists its blobs' outer contours as candidates
/// in frame pixels.
#[allow(clippy::too_many_arguments)]
fn find(
    detect: &Mat,
    mask: &mut Mat,
    contours: &mut Vector<Vector<Point>>,
    candidates: &mut Vec<Candidate>,
    cfg: &TrackerConfig,
    polarity: Polarity,
    step: usize,
    view: GreyView<'_>,
) -> Result<(), TrackError> {
    match polarity {
        // Dark: mask = pixel <= tool_threshold.
        Polarity::Dark => imgproc::threshold(
            detect,
            mask,
            f64::from(cfg.tool_threshold),
            255.0,
            imgproc::THRESH_BINARY_INV,
        )?,
        // Light: mask = pixel >= ball_threshold, i.e. pixel > ball_threshold − ½.
        Polarity::Light => imgproc::threshold(
            detect,
            mask,
            f64::from(cfg.ball_threshold) - 0.5,
            255.0,
            imgproc::THRESH_BINARY,
        )?,
    };
    imgproc::find_contours(
        mask,
        contours,
        imgproc::RETR_EXTERNAL,
        imgproc::CHAIN_APPROX_SIMPLE,
        Point::default(),
    )?;
    let (cols, rows) = (mask.cols(), mask.rows());
    let (s, si) = (step as f64, step as i32);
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
        // A detection row stands for the `step` frame rows from its own onwards; the blob's
        // true extent reaches up to a step beyond its sampled rows on each side.
        let full = Rect::new(
            rect.x,
            rect.y * si - (si - 1),
            rect.width,
            rect.height * si + 2 * (si - 1),
        );
        let at_edge = rect.x <= 0
            || rect.y <= 0
            || rect.x + rect.width >= cols
            || rect.y + rect.height >= rows
            || (full.y + full.height) as usize >= view.height;
        candidates.push(Candidate {
            area: m.m00 * s,
            at: Point2::new(at.x, at.y * s),
            rect: full,
            at_edge,
        });
    }
    Ok(())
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
