//! Where frames come from: a `--source` spec (camera index, `/dev/videoN`, video file,
//! image-sequence pattern, GStreamer pipeline) opened with OpenCV's `VideoCapture`, and
//! each grabbed frame converted straight into a caller's buffer (a shared-memory loan).

use std::ffi::c_void;
use std::fmt;
use std::path::{Path, PathBuf};

use opencv::core::{CV_8U, CV_8UC1, CV_8UC3, Mat};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use pushq_messages::PixelFormat;

use crate::sidecar::SeqMap;

/// What `--source` names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SourceSpec {
    /// A camera by OpenCV index (`0` = `/dev/video0` with V4L2).
    Camera(i32),
    /// A V4L2 device node.
    Device(PathBuf),
    /// A video file (FFV1 .avi, .mkv, .mp4, ...).
    File(PathBuf),
    /// An image sequence, `dir/frames_%06d.png`: numbered from 0 or 1, ending at the first gap.
    Sequence(PathBuf),
    /// A GStreamer pipeline ending in `appsink`.
    Gstreamer(String),
}

impl SourceSpec {
    /// Classifies `text`: a `!` makes a GStreamer pipeline, digits a camera index,
    /// `/dev/` a device, a `%` an image-sequence pattern, anything else a video file.
    pub fn parse(text: &str) -> SourceSpec {
        let t = text.trim();
        if t.contains('!') {
            SourceSpec::Gstreamer(t.to_string())
        } else if !t.is_empty() && t.chars().all(|c| c.is_ascii_digit()) {
            SourceSpec::Camera(t.parse().unwrap_or(i32::MAX))
        } else if t.starts_with("/dev/") {
            SourceSpec::Device(PathBuf::from(t))
        } else if t.contains('%') {
            SourceSpec::Sequence(PathBuf::from(t))
        } else {
            SourceSpec::File(PathBuf::from(t))
        }
    }

    /// Live sources set their own pace; files can be replayed at any pace.
    pub fn is_live(&self) -> bool {
        matches!(
            self,
            SourceSpec::Camera(_) | SourceSpec::Device(_) | SourceSpec::Gstreamer(_)
        )
    }

    /// The folder a recording's sidecar `frames.csv` would be in.
    fn folder(&self) -> Option<&Path> {
        match self {
            SourceSpec::File(p) | SourceSpec::Sequence(p) => Some(
                p.parent()
                    .filter(|d| !d.as_os_str().is_empty())
                    .unwrap_or(Path::new(".")),
            ),
            _ => None,
        }
    }
}

impl fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceSpec::Camera(i) => write!(f, "camera {i}"),
            SourceSpec::Device(p) => write!(f, "device {}", p.display()),
            SourceSpec::File(p) => write!(f, "video file {}", p.display()),
            SourceSpec::Sequence(p) => write!(f, "image sequence {}", p.display()),
            SourceSpec::Gstreamer(s) => write!(f, "GStreamer pipeline `{s}`"),
        }
    }
}

/// Why a source cannot deliver frames. Each names the source and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{0}: no such file")]
    Missing(SourceSpec),
    #[error(
        "{0}: is a directory, expected a video file or an image-sequence pattern such as DIR/%06d.png"
    )]
    Directory(SourceSpec),
    #[error("{spec}: cannot open: {expected}")]
    CannotOpen {
        spec: SourceSpec,
        expected: &'static str,
    },
    #[error("{spec}: opened but no first frame: {expected}")]
    NoFirstFrame {
        spec: SourceSpec,
        expected: &'static str,
    },
    #[error("{spec}: frame {index} is {got}, expected 8-bit grey, BGR or BGRA")]
    BadPixels {
        spec: SourceSpec,
        index: u64,
        got: String,
    },
    #[error("{spec}: frame {index} is {got_w}×{got_h}, the first was {w}×{h}")]
    SizeChanged {
        spec: SourceSpec,
        index: u64,
        w: u32,
        h: u32,
        got_w: u32,
        got_h: u32,
    },
    #[error("pixel format {0}: expected grey8 (1) or bgr8 (2)")]
    Format(u32),
    #[error("{spec}: frame of {w}×{h} does not fit a buffer of {len} bytes")]
    Buffer {
        spec: SourceSpec,
        w: u32,
        h: u32,
        len: usize,
    },
    #[error("{0}: sidecar: {1}")]
    Sidecar(PathBuf, String),
    #[error("{spec}: OpenCV: {error}")]
    OpenCv {
        spec: SourceSpec,
        error: opencv::Error,
    },
}

/// An open source, positioned after its first frame (already decoded and waiting).
pub struct VideoSource {
    spec: SourceSpec,
    cap: VideoCapture,
    /// The decoder's last frame; OpenCV reuses its buffer frame to frame.
    decoded: Mat,
    /// `decoded` holds a frame not yet handed out (the first, read at open to learn the size).
    pending: bool,
    width: u32,
    height: u32,
    fps: Option<f64>,
    /// Frames handed out since open (index of the next one in the file).
    index: u64,
    /// Frame index -> seq of the recording, when a sidecar was found.
    seqs: Option<SeqMap>,
}

/// One frame delivered by [`VideoSource::next_into`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grabbed {
    /// Index of the frame in the file (0 = first), or frames grabbed from a live source.
    pub index: u64,
    /// The recording's seq for this frame (sidecar), else `index`.
    pub seq: u64,
    /// `monotonic_ns()` right after the grab returned.
    pub captured_ns: u64,
}

impl fmt::Debug for VideoSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("VideoSource")
            .field("spec", &self.spec)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("fps", &self.fps)
            .field("index", &self.index)
            .finish()
    }
}

fn cv(spec: &SourceSpec) -> impl Fn(opencv::Error) -> SourceError + '_ {
    move |error| SourceError::OpenCv {
        spec: spec.clone(),
        error,
    }
}

/// What a source of this kind must be, for error lines.
fn expectation(spec: &SourceSpec) -> &'static str {
    match spec {
        SourceSpec::Camera(_) | SourceSpec::Device(_) => {
            "expected a V4L2 camera (is /dev/videoN there and free?)"
        }
        SourceSpec::File(_) => "expected a video file OpenCV's FFmpeg backend can decode",
        SourceSpec::Sequence(_) => {
            "expected numbered images (a printf pattern such as frames_%06d.png, first number 0 or 1)"
        }
        SourceSpec::Gstreamer(_) => "expected a GStreamer pipeline ending in appsink",
    }
}

impl VideoSource {
    /// Opens `spec` and decodes its first frame, so that a source which opens but yields
    /// nothing (a corrupt file) fails here. A file's or sequence's folder may hold a
    /// recording's `frames.csv`: then frames carry the recorded seqs.
    pub fn open(spec: &SourceSpec) -> Result<VideoSource, SourceError> {
        // OpenCV's own warnings would add lines to the one-line errors below.
        let _ = opencv::core::set_log_level(opencv::core::LogLevel::LOG_LEVEL_ERROR);
        let cap = match spec {
            SourceSpec::Camera(i) => VideoCapture::new(*i, videoio::CAP_V4L2),
            SourceSpec::Device(p) => VideoCapture::from_file(p, videoio::CAP_V4L2),
            SourceSpec::File(p) => {
                if p.is_dir() {
                    return Err(SourceError::Directory(spec.clone()));
                }
                if !p.is_file() {
                    return Err(SourceError::Missing(spec.clone()));
                }
                VideoCapture::from_file(p, videoio::CAP_FFMPEG)
            }
            SourceSpec::Sequence(p) => VideoCapture::from_file(p, videoio::CAP_IMAGES),
            SourceSpec::Gstreamer(s) => VideoCapture::from_file(s, videoio::CAP_GSTREAMER),
        };
        let cannot_open = || SourceError::CannotOpen {
            spec: spec.clone(),
            expected: expectation(spec),
        };
        // Some backends throw where others return a closed capture: both mean "cannot open".
        let mut cap = cap.map_err(|_| cannot_open())?;
        if !cap.is_opened().map_err(cv(spec))? {
            return Err(cannot_open());
        }
        let mut decoded = Mat::default();
        let got = cap.read(&mut decoded).unwrap_or(false);
        if !got || decoded.empty() {
            return Err(SourceError::NoFirstFrame {
                spec: spec.clone(),
                expected: expectation(spec),
            });
        }
        // OpenCV's image-sequence reader reports 1 fps whatever the images were.
        let fps = cap
            .get(videoio::CAP_PROP_FPS)
            .ok()
            .filter(|f| f.is_finite() && *f > 0.0 && *f < 10_000.0)
            .filter(|_| !matches!(spec, SourceSpec::Sequence(_)));
        let seqs = match spec.folder() {
            Some(dir) => SeqMap::load_if_present(&dir.join(crate::FRAMES_CSV))?,
            None => None,
        };
        let source = VideoSource {
            spec: spec.clone(),
            cap,
            width: decoded.cols() as u32,
            height: decoded.rows() as u32,
            decoded,
            pending: true,
            fps,
            index: 0,
            seqs,
        };
        source.check_pixels()?;
        Ok(source)
    }

    pub fn spec(&self) -> &SourceSpec {
        &self.spec
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// The frame rate the file or device reports, if it reports a plausible one.
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// Whether frames carry seqs from a recording's sidecar CSV.
    pub fn has_sidecar(&self) -> bool {
        self.seqs.is_some()
    }

    /// Bytes of one frame in `format` with a tight stride.
    pub fn frame_bytes(&self, format: PixelFormat) -> Result<usize, SourceError> {
        let bpp = format
            .bytes_per_pixel()
            .ok_or(SourceError::Format(format.0))?;
        Ok(self.width as usize * self.height as usize * bpp as usize)
    }

    fn check_pixels(&self) -> Result<(), SourceError> {
        let (w, h) = (self.decoded.cols() as u32, self.decoded.rows() as u32);
        if (w, h) != (self.width, self.height) {
            return Err(SourceError::SizeChanged {
                spec: self.spec.clone(),
                index: self.index,
                w: self.width,
                h: self.height,
                got_w: w,
                got_h: h,
            });
        }
        let ch = self.decoded.channels();
        if self.decoded.depth() != CV_8U || !matches!(ch, 1 | 3 | 4) {
            return Err(SourceError::BadPixels {
                spec: self.spec.clone(),
                index: self.index,
                got: format!(
                    "{} with {ch} channel(s)",
                    opencv::core::depth_to_string(self.decoded.depth()).unwrap_or_default()
                ),
            });
        }
        Ok(())
    }

    /// Grabs the next frame (`None` at the end of a file) without converting it yet.
    pub fn grab(&mut self) -> Result<Option<Grabbed>, SourceError> {
        if !self.pending {
            let got = self.cap.grab().map_err(cv(&self.spec))?;
            if !got {
                return Ok(None);
            }
            let captured_ns = pushq_messages::monotonic_ns();
            if !self
                .cap
                .retrieve(&mut self.decoded, 0)
                .map_err(cv(&self.spec))?
                || self.decoded.empty()
            {
                return Ok(None);
            }
            self.check_pixels()?;
            return Ok(Some(self.advance(captured_ns)));
        }
        self.pending = false;
        Ok(Some(self.advance(pushq_messages::monotonic_ns())))
    }

    fn advance(&mut self, captured_ns: u64) -> Grabbed {
        let index = self.index;
        self.index += 1;
        let seq = self.seqs.as_ref().map_or(index, |m| m.seq(index));
        Grabbed {
            index,
            seq,
            captured_ns,
        }
    }

    /// Converts the last grabbed frame into `out` (`width × height` pixels of `format`,
    /// tight stride): one pass over the pixels, written where `out` lies (shared memory).
    pub fn convert_into(&self, format: PixelFormat, out: &mut [u8]) -> Result<(), SourceError> {
        let bpp = format
            .bytes_per_pixel()
            .ok_or(SourceError::Format(format.0))? as usize;
        let (w, h) = (self.width as usize, self.height as usize);
        if out.len() != w * h * bpp {
            return Err(SourceError::Buffer {
                spec: self.spec.clone(),
                w: self.width,
                h: self.height,
                len: out.len(),
            });
        }
        let typ = if bpp == 1 { CV_8UC1 } else { CV_8UC3 };
        let ptr = out.as_mut_ptr();
        // SAFETY: `out` is exactly h rows of w·bpp bytes (checked above) and outlives
        // `dst`, which is dropped at the end of this function.
        let mut dst = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                h as i32,
                w as i32,
                typ,
                ptr.cast::<c_void>(),
                w * bpp,
            )
        }
        .map_err(cv(&self.spec))?;
        let code = match (self.decoded.channels(), bpp) {
            (1, 1) | (3, 3) => None,
            (3, 1) => Some(imgproc::COLOR_BGR2GRAY),
            (4, 1) => Some(imgproc::COLOR_BGRA2GRAY),
            (1, 3) => Some(imgproc::COLOR_GRAY2BGR),
            (4, 3) => Some(imgproc::COLOR_BGRA2BGR),
            _ => unreachable!("channels checked at grab"),
        };
        match code {
            Some(code) => imgproc::cvt_color(&self.decoded, &mut dst, code, 0),
            None => self.decoded.copy_to(&mut dst),
        }
        .map_err(cv(&self.spec))?;
        // A destination of the wrong shape would make OpenCV allocate a new buffer and
        // leave `out` untouched: that must never pass silently.
        assert_eq!(
            dst.data(),
            ptr.cast_const(),
            "OpenCV reallocated the loaned frame"
        );
        Ok(())
    }

    /// Grabs and converts in one call; `None` at the end of a file.
    pub fn next_into(
        &mut self,
        format: PixelFormat,
        out: &mut [u8],
    ) -> Result<Option<Grabbed>, SourceError> {
        let Some(g) = self.grab()? else {
            return Ok(None);
        };
        self.convert_into(format, out)?;
        Ok(Some(g))
    }
}
