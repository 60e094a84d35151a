//! Frames for the offline modes: a numbered image sequence read file by file (so that a gap is
//! reported, not taken for the end, and one unreadable or odd-sized file is skipped with a
//! warning naming it), or a video file through `pushq_video`.

use std::path::{Path, PathBuf};

use opencv::core::{CV_8U, Mat};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use pushq_messages::PixelFormat;
use pushq_video::{SeqMap, SourceError, SourceSpec, VideoSource};
use tracing::warn;

use crate::TrackingError;

/// What the next call gave.
#[derive(Debug)]
pub enum Next {
    /// A frame, now in the caller's buffer, with its seq.
    Frame { seq: u64 },
    /// A frame that could not be used; the warning naming it is already logged.
    Skipped,
}

/// Recorded frames, one at a time into a grey buffer of the first frame's size.
pub enum Frames {
    Video(Box<VideoSource>),
    Sequence(Sequence),
}

impl Frames {
    /// Opens `spec` (a file or pattern, never a live source). With `strict`, a bad frame or a
    /// gap is an error instead of a warning.
    pub fn open(spec: &SourceSpec, strict: bool) -> Result<Frames, TrackingError> {
        match spec {
            SourceSpec::Sequence(pattern) => Ok(Frames::Sequence(Sequence::open(pattern, strict)?)),
            _ => Ok(Frames::Video(Box::new(VideoSource::open(spec)?))),
        }
    }

    pub fn size(&self) -> (u32, u32) {
        match self {
            Frames::Video(v) => (v.width(), v.height()),
            Frames::Sequence(s) => (s.width, s.height),
        }
    }

    pub fn has_sidecar(&self) -> bool {
        match self {
            Frames::Video(v) => v.has_sidecar(),
            Frames::Sequence(s) => s.seqs.is_some(),
        }
    }

    /// The next frame into `pixels` (`width × height` grey), `None` at the end.
    pub fn next_into(
        &mut self,
        pixels: &mut [u8],
        strict: bool,
    ) -> Result<Option<Next>, TrackingError> {
        match self {
            Frames::Sequence(s) => s.next_into(pixels),
            Frames::Video(v) => match v.next_into(PixelFormat::GREY8, pixels) {
                Ok(Some(g)) => Ok(Some(Next::Frame { seq: g.seq })),
                Ok(None) => Ok(None),
                Err(e @ (SourceError::SizeChanged { .. } | SourceError::BadPixels { .. }))
                    if !strict =>
                {
                    warn!("{e}; skipped (--strict makes this fatal)");
                    Ok(Some(Next::Skipped))
                }
                Err(e) => Err(e.into()),
            },
        }
    }
}

/// A numbered image sequence (`dir/frames_%06d.png`): every file of the folder that matches,
/// in number order.
pub struct Sequence {
    /// (number, path), sorted by number.
    files: Vec<(u64, PathBuf)>,
    next: usize,
    width: u32,
    height: u32,
    strict: bool,
    seqs: Option<SeqMap>,
    decoded: Mat,
}

impl Sequence {
    fn open(pattern: &Path, strict: bool) -> Result<Sequence, TrackingError> {
        let spec = SourceSpec::Sequence(pattern.to_owned());
        let bad = |expected: &'static str| {
            TrackingError::Source(SourceError::CannotOpen {
                spec: spec.clone(),
                expected,
            })
        };
        let name = pattern
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| bad("a file-name pattern such as frames_%06d.png"))?;
        let (prefix, suffix) =
            split_pattern(name).ok_or_else(|| bad("one %d or %0Nd in the file name"))?;
        let dir = pattern
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let entries = std::fs::read_dir(dir).map_err(|source| TrackingError::Read {
            path: dir.to_owned(),
            source,
        })?;
        let mut files: Vec<(u64, PathBuf)> = entries
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let n = e.file_name().into_string().ok()?;
                let digits = n.strip_prefix(prefix)?.strip_suffix(suffix)?;
                (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))
                    .then(|| Some((digits.parse().ok()?, e.path())))?
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(TrackingError::Source(SourceError::Missing(spec)));
        }
        let seqs = SeqMap::load_if_present(&dir.join(pushq_video::FRAMES_CSV))?;
        let mut s = Sequence {
            files,
            next: 0,
            width: 0,
            height: 0,
            strict,
            seqs,
            decoded: Mat::default(),
        };
        // The first readable frame sets the size.
        for k in 0..s.files.len() {
            match s.read(k) {
                Ok(()) => {
                    s.width = s.decoded.cols() as u32;
                    s.height = s.decoded.rows() as u32;
                    // Files before it were skipped (and said so) here already.
                    s.next = k;
                    return Ok(s);
                }
                Err(reason) if !strict => warn!("{reason}; skipped"),
                Err(reason) => return Err(TrackingError::BadFrame(reason)),
            }
        }
        Err(TrackingError::Source(SourceError::NoFirstFrame {
            spec,
            expected: "at least one image OpenCV can read",
        }))
    }

    /// Decodes file `k` into `self.decoded` as 8-bit grey, or says why it cannot.
    fn read(&mut self, k: usize) -> Result<(), String> {
        let path = &self.files[k].1;
        let shown = path.display();
        let m = imgcodecs::imread(path, imgcodecs::IMREAD_UNCHANGED)
            .map_err(|e| format!("{shown}: unreadable: {e}"))?;
        if m.empty() {
            return Err(format!(
                "{shown}: unreadable: not an image OpenCV can decode"
            ));
        }
        if m.depth() != CV_8U {
            return Err(format!(
                "{shown}: not 8-bit (expected 8-bit grey, BGR or BGRA)"
            ));
        }
        let code = match m.channels() {
            1 => None,
            3 => Some(imgproc::COLOR_BGR2GRAY),
            4 => Some(imgproc::COLOR_BGRA2GRAY),
            n => return Err(format!("{shown}: {n} channels, expected 1, 3 or 4")),
        };
        match code {
            Some(code) => imgproc::cvt_color(&m, &mut self.decoded, code, 0)
                .map_err(|e| format!("{shown}: {e}"))?,
            None => self.decoded = m,
        }
        Ok(())
    }

    fn next_into(&mut self, pixels: &mut [u8]) -> Result<Option<Next>, TrackingError> {
        let Some((number, path)) = self.files.get(self.next).cloned() else {
            return Ok(None);
        };
        let previous = self.next.checked_sub(1).map(|k| self.files[k].0);
        self.next += 1;
        if let Some(p) = previous
            && number > p + 1
        {
            let missing = number - p - 1;
            let reason = format!(
                "{}: {missing} frame(s) missing before it (numbers {}–{}): a gap in the sequence",
                path.display(),
                p + 1,
                number - 1
            );
            if self.strict {
                return Err(TrackingError::BadFrame(reason));
            }
            warn!("{reason}; going on");
        }
        let outcome = self.read(self.next - 1).and_then(|()| {
            let (w, h) = (self.decoded.cols() as u32, self.decoded.rows() as u32);
            if (w, h) != (self.width, self.height) {
                return Err(format!(
                    "{}: {w}×{h}, the sequence's frames are {}×{}",
                    path.display(),
                    self.width,
                    self.height
                ));
            }
            let bytes = self
                .decoded
                .data_bytes()
                .map_err(|e| format!("{}: {e}", path.display()))?;
            let row = w as usize;
            let step = self.decoded.step1(0).unwrap_or(row);
            for (j, out) in pixels.chunks_exact_mut(row).enumerate() {
                out.copy_from_slice(&bytes[j * step..j * step + row]);
            }
            Ok(())
        });
        match outcome {
            Ok(()) => {
                let seq = self.seqs.as_ref().map_or(number, |m| m.seq(number));
                Ok(Some(Next::Frame { seq }))
            }
            Err(reason) if self.strict => Err(TrackingError::BadFrame(reason)),
            Err(reason) => {
                warn!("{reason}; skipped (--strict makes this fatal)");
                Ok(Some(Next::Skipped))
            }
        }
    }
}

/// `frames_%06d.png` → (`frames_`, `.png`); `None` unless there is exactly one `%d` / `%0Nd`.
fn split_pattern(name: &str) -> Option<(&str, &str)> {
    let at = name.find('%')?;
    let rest = &name[at + 1..];
    let digits = rest.bytes().take_while(|b| b.is_ascii_digit()).count();
    let after = rest[digits..].strip_prefix('d')?;
    (!after.contains('%')).then_some((&name[..at], after))
}

#[cfg(test)]
mod tests {
    use super::split_pattern;

    #[test]
    fn patterns() {
        assert_eq!(split_pattern("frames_%06d.png"), Some(("frames_", ".png")));
        assert_eq!(split_pattern("%d.tif"), Some(("", ".tif")));
        assert_eq!(split_pattern("a%s.png"), None);
        assert_eq!(split_pattern("a%d%d.png"), None);
    }
}
