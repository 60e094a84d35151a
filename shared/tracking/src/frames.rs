//! Frames for the offline modes: a numbered image sequence read file by file (so that a gap is
//! reported, not taken for the end, and an unreadable file is skipped with a warning naming
//! it; the sequence's size is the one most of its files have, the others are skipped under
//! one warning), or a video file through `pushq_video`.

use std::collections::BTreeMap;
use std::io::Read as _;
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
    Skipped(Skip),
}

/// Why a frame was skipped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Skip {
    /// Not the sequence's frame size.
    OtherSize,
    /// Unreadable, or pixels the tracker cannot use.
    Unusable,
}

/// Recorded frames, one at a time into a grey buffer of the sequence's frame size.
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
                Err(e @ SourceError::SizeChanged { .. }) if !strict => {
                    warn!("{e}; skipped (--strict makes this fatal)");
                    Ok(Some(Next::Skipped(Skip::OtherSize)))
                }
                Err(e @ SourceError::BadPixels { .. }) if !strict => {
                    warn!("{e}; skipped (--strict makes this fatal)");
                    Ok(Some(Next::Skipped(Skip::Unusable)))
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
    /// Per file: its header gave another size than the sequence's (skipped, warned once).
    other_size: Vec<bool>,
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
            other_size: vec![false; files.len()],
            files,
            next: 0,
            width: 0,
            height: 0,
            strict,
            seqs,
            decoded: Mat::default(),
        };
        // Every file's size (from its header where the format has one we read, else by
        // decoding it): the sequence's is the one most files have, so that one odd frame,
        // first or anywhere, costs that frame and not the others.
        let sizes: Vec<Option<(u32, u32)>> = (0..s.files.len())
            .map(|k| {
                header_size(&s.files[k].1).or_else(|| {
                    s.read(k)
                        .ok()
                        .map(|()| (s.decoded.cols() as u32, s.decoded.rows() as u32))
                })
            })
            .collect();
        let mut counts: BTreeMap<(u32, u32), usize> = BTreeMap::new();
        for size in sizes.iter().flatten() {
            *counts.entry(*size).or_default() += 1;
        }
        let known: usize = counts.values().sum();
        let Some((&(w, h), &most)) = counts.iter().max_by_key(|(_, n)| **n) else {
            return Err(TrackingError::Source(SourceError::NoFirstFrame {
                spec,
                expected: "at least one image OpenCV can read",
            }));
        };
        if 2 * most <= known {
            let mut by_count: Vec<_> = counts.iter().collect();
            by_count.sort_by(|a, b| b.1.cmp(a.1));
            let sizes = by_count
                .iter()
                .map(|((w, h), n)| format!("{n} of {w}×{h}"))
                .collect::<Vec<_>>()
                .join(", ");
            return Err(TrackingError::MixedSizes {
                input: spec.to_string(),
                sizes,
                known,
            });
        }
        (s.width, s.height) = (w, h);
        let mut odd = Vec::new();
        for (k, size) in sizes.iter().enumerate() {
            if let Some((ow, oh)) = *size
                && (ow, oh) != (w, h)
            {
                s.other_size[k] = true;
                odd.push((k, ow, oh));
            }
        }
        // One line for all of them: per file they would bury everything else. Under
        // --strict the first one reached ends the run, naming it.
        if !odd.is_empty() && !strict {
            let mut named: Vec<String> = odd
                .iter()
                .take(3)
                .map(|&(k, ow, oh)| format!("{} ({ow}×{oh})", file_name(&s.files[k].1)))
                .collect();
            if odd.len() > 3 {
                named.push(format!("and {} more", odd.len() - 3));
            }
            warn!(
                "{spec}: {} of {known} frames are not {w}×{h}, the size of the other {most}: {}; skipped (--strict makes this fatal)",
                odd.len(),
                named.join(", ")
            );
        }
        Ok(s)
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
        let (w, h) = (self.width, self.height);
        if self.other_size[self.next - 1] {
            if self.strict {
                let size =
                    header_size(&path).map_or(String::new(), |(ow, oh)| format!("{ow}×{oh}, "));
                return Err(TrackingError::BadFrame(format!(
                    "{}: {size}the sequence's frames are {w}×{h}",
                    path.display()
                )));
            }
            return Ok(Some(Next::Skipped(Skip::OtherSize)));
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
                Ok(Some(Next::Skipped(Skip::Unusable)))
            }
        }
    }
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Width and height from a PNG's IHDR or a PNM's (P1–P6) header, without decoding;
/// `None` for other formats or a header that does not parse (the decoder then decides).
fn header_size(path: &Path) -> Option<(u32, u32)> {
    let mut head = [0u8; 512];
    let mut file = std::fs::File::open(path).ok()?;
    let mut len = 0;
    while len < head.len() {
        match file.read(&mut head[len..]) {
            Ok(0) => break,
            Ok(n) => len += n,
            Err(_) => return None,
        }
    }
    parse_header(&head[..len])
}

fn parse_header(head: &[u8]) -> Option<(u32, u32)> {
    if head.len() >= 24 && head.starts_with(b"\x89PNG\r\n\x1a\n") && &head[12..16] == b"IHDR" {
        let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        return Some((be(&head[16..20]), be(&head[20..24])));
    }
    if head.len() < 3 || head[0] != b'P' || !(b'1'..=b'6').contains(&head[1]) {
        return None;
    }
    // Whitespace-separated fields after the magic; `#` starts a comment to the line's end.
    let mut fields = Vec::with_capacity(2);
    let mut rest = &head[2..];
    while fields.len() < 2 {
        match rest.first()? {
            b'#' => {
                let end = rest.iter().position(|&b| b == b'\n')?;
                rest = &rest[end..];
            }
            b if b.is_ascii_whitespace() => rest = &rest[1..],
            b if b.is_ascii_digit() => {
                let n = rest.iter().take_while(|b| b.is_ascii_digit()).count();
                // A number running into the end of what was read may be cut short.
                if n == rest.len() {
                    return None;
                }
                fields.push(std::str::from_utf8(&rest[..n]).ok()?.parse().ok()?);
                rest = &rest[n..];
            }
            _ => return None,
        }
    }
    Some((fields[0], fields[1]))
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
    use super::{parse_header, split_pattern};

    #[test]
    fn headers() {
        assert_eq!(parse_header(b"P5\n768 576\n255\n\0\0"), Some((768, 576)));
        assert_eq!(
            parse_header(b"P6 # made by hand\n 1280\t1024 255 "),
            Some((1280, 1024))
        );
        assert_eq!(parse_header(b"P5\n768 57"), None);
        assert_eq!(parse_header(b"GIF89a"), None);
        let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
        png.extend_from_slice(&768u32.to_be_bytes());
        png.extend_from_slice(&576u32.to_be_bytes());
        assert_eq!(parse_header(&png), Some((768, 576)));
    }

    #[test]
    fn patterns() {
        assert_eq!(split_pattern("frames_%06d.png"), Some(("frames_", ".png")));
        assert_eq!(split_pattern("%d.tif"), Some(("", ".tif")));
        assert_eq!(split_pattern("a%s.png"), None);
        assert_eq!(split_pattern("a%d%d.png"), None);
    }
}
