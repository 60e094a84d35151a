//! The empty-slide reference frame: captured by averaging frames of a slide without tool or
//! balls (`pushq-calibrate reference`), refused when the tracker sees either in the average,
//! stored as a 16-bit grey PNG of level × 256, and read back for the tracker, which then
//! measures every contrast against it.

use std::path::Path;

use opencv::core::{CV_8U, CV_16U, CV_16UC1, Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use pushq_messages::PixelFormat;
use pushq_video::{SourceSpec, VideoSource};
use pushq_vision::{Reference, TrackResult, Tracker, TrackerConfig};

use crate::{Calibration, TrackingError};

/// 16-bit levels per grey level in the stored PNG.
const LEVEL_ONE: f64 = 256.0;

/// What a capture measured.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceSummary {
    pub frames: u64,
    pub width: u32,
    pub height: u32,
    /// Darkest and brightest pixel of the average, and its mean.
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    /// What the empty-slide check saw and `allow_objects` let through, as
    /// [`TrackingError::NotEmpty`] words it.
    pub objects: Option<String>,
}

/// How a capture makes sure the slide was empty: the tracker itself runs on the average,
/// against the average's own smoothed background, at the sizes the calibration predicts.
#[derive(Clone, Debug)]
pub struct EmptySlideCheck {
    pub calibration: Calibration,
    pub tracker: TrackerConfig,
    /// Write the reference even when a ball or the tool is seen (the summary says what).
    pub allow_objects: bool,
}

/// Most object positions one refusal lists.
const LISTED_SPOTS: usize = 5;

/// Averages `frames` frames of `input` (a camera, file or sequence, as `pushq-capture
/// --source`) into a reference frame, checks it with `check`, and writes it to `out`
/// (written aside, then renamed): a refused capture leaves `out` as it was.
pub fn capture_reference(
    input: &str,
    frames: u64,
    out: &Path,
    check: &EmptySlideCheck,
) -> Result<ReferenceSummary, TrackingError> {
    let spec = SourceSpec::parse(input);
    let mut source = VideoSource::open(&spec)?;
    let (w, h) = (source.width() as usize, source.height() as usize);
    let mut pixels = vec![0u8; w * h];
    let mut sum = vec![0u32; w * h];
    let mut n = 0u64;
    while n < frames.max(1) && source.next_into(PixelFormat::GREY8, &mut pixels)?.is_some() {
        for (s, &p) in sum.iter_mut().zip(&pixels) {
            *s += u32::from(p);
        }
        n += 1;
    }
    let levels: Vec<u16> = sum
        .iter()
        .map(|&s| (f64::from(s) / n as f64 * LEVEL_ONE).round().min(65535.0) as u16)
        .collect();
    let average: Vec<u8> = levels
        .iter()
        .map(|&v| (f64::from(v) / LEVEL_ONE).round().min(255.0) as u8)
        .collect();
    let mut tracker = Tracker::new(check.tracker, check.calibration.model(w, h));
    let seen = tracker
        .track(&average, w, h, w)
        .map_err(|e| TrackingError::Reference {
            path: out.to_owned(),
            message: format!("looking for objects in the average of {input}: {e}"),
        })?;
    let objects = objects_seen(seen).map(|spots| format!("{spots} in {}", averaged(n)));
    if let Some(spots) = &objects
        && !check.allow_objects
    {
        return Err(TrackingError::NotEmpty {
            input: input.to_owned(),
            spots: spots.clone(),
            out: out.to_owned(),
        });
    }
    let mat = Mat::new_rows_cols_with_data(h as i32, w as i32, &levels)
        .and_then(|m| m.try_clone())
        .map_err(|e| cv(out, e))?;
    debug_assert_eq!(mat.typ(), CV_16UC1);
    let partial = out.with_extension("partial.png");
    let written = imgcodecs::imwrite(&partial, &mat, &Vector::new()).map_err(|e| cv(out, e))?;
    if !written {
        return Err(TrackingError::Write {
            path: partial,
            source: std::io::Error::other("OpenCV could not write the PNG"),
        });
    }
    std::fs::rename(&partial, out).map_err(|source| {
        let _ = std::fs::remove_file(&partial);
        TrackingError::Write {
            path: out.to_owned(),
            source,
        }
    })?;
    let grey = levels.iter().map(|&v| f64::from(v) / LEVEL_ONE);
    let (min, max, total) = grey.fold((f64::MAX, f64::MIN, 0.0), |(lo, hi, t), v| {
        (lo.min(v), hi.max(v), t + v)
    });
    Ok(ReferenceSummary {
        frames: n,
        width: w as u32,
        height: h as u32,
        min,
        max,
        mean: total / (w * h).max(1) as f64,
        objects,
    })
}

/// "the frame" or "the average of N frames".
fn averaged(frames: u64) -> String {
    if frames == 1 {
        "the frame".into()
    } else {
        format!("the average of {frames} frames")
    }
}

/// What the tracker found, as "2 ball-sized bright spots at (x, y), (x, y) px and a tool-sized
/// dark spot at (x, y) px"; `None` when it found nothing.
fn objects_seen(result: &TrackResult) -> Option<String> {
    let at = |p: nalgebra::Point2<f64>| format!("({:.0}, {:.0})", p.x, p.y);
    let mut parts = Vec::new();
    if !result.balls.is_empty() {
        let n = result.balls.len();
        let mut list: Vec<String> = result
            .balls
            .iter()
            .take(LISTED_SPOTS)
            .map(|b| at(b.px))
            .collect();
        if n > LISTED_SPOTS {
            list.push("…".into());
        }
        parts.push(format!(
            "{n} ball-sized bright spot{} at {} px",
            if n == 1 { "" } else { "s" },
            list.join(", ")
        ));
    }
    if let Some(tool) = &result.tool {
        parts.push(format!("a tool-sized dark spot at {} px", at(tool.px)));
    }
    (!parts.is_empty()).then(|| parts.join(" and "))
}

/// Reads a reference frame: a grey PNG (or any image OpenCV reads) of 16 bits (level × 256,
/// as `capture_reference` writes) or 8 bits.
pub fn load_reference(path: &Path) -> Result<Reference, TrackingError> {
    let bad = |message: String| TrackingError::Reference {
        path: path.to_owned(),
        message,
    };
    if !path.is_file() {
        return Err(bad("no such file".into()));
    }
    let m = imgcodecs::imread(path, imgcodecs::IMREAD_UNCHANGED).map_err(|e| bad(e.to_string()))?;
    if m.empty() {
        return Err(bad("not an image OpenCV can decode".into()));
    }
    if m.channels() != 1 {
        return Err(bad(format!(
            "{} channels, expected one grey channel (as pushq-calibrate reference writes)",
            m.channels()
        )));
    }
    let (w, h) = (m.cols() as usize, m.rows() as usize);
    let mut level = Vec::with_capacity(w * h);
    for j in 0..h as i32 {
        match m.depth() {
            CV_16U => level.extend(
                m.at_row::<u16>(j)
                    .map_err(|e| bad(e.to_string()))?
                    .iter()
                    .map(|&v| (f64::from(v) / LEVEL_ONE) as f32),
            ),
            CV_8U => level.extend(
                m.at_row::<u8>(j)
                    .map_err(|e| bad(e.to_string()))?
                    .iter()
                    .map(|&v| f32::from(v)),
            ),
            _ => return Err(bad("expected 8- or 16-bit pixels".into())),
        }
    }
    Reference::new(w, h, level).ok_or_else(|| {
        bad("a pixel is black (0): the reference must show the lit, empty slide".into())
    })
}

fn cv(path: &Path, e: opencv::Error) -> TrackingError {
    TrackingError::Reference {
        path: path.to_owned(),
        message: e.to_string(),
    }
}
