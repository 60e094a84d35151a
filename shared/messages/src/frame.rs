//! Camera frames: a `#[repr(C)]` header (iceoryx2 user header) in front of a `[u8]`
//! pixel payload of `stride * height` bytes.

use iceoryx2::prelude::ZeroCopySend;

use crate::Timestamps;

/// How the pixel bytes are laid out. A `u32` newtype rather than a Rust enum so that
/// an unknown value written by a foreign client is a value to reject, not undefined
/// behaviour.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, ZeroCopySend)]
#[type_name("pushq::PixelFormat")]
pub struct PixelFormat(pub u32);

impl Default for PixelFormat {
    fn default() -> Self {
        PixelFormat::GREY8
    }
}

impl PixelFormat {
    /// One byte per pixel, 0 = black, 255 = white. The only format the pipeline uses.
    pub const GREY8: PixelFormat = PixelFormat(1);
    /// Reserved: three bytes per pixel in OpenCV's B, G, R order.
    pub const BGR8: PixelFormat = PixelFormat(2);

    /// Bytes per pixel, or `None` for a format this version does not know.
    pub const fn bytes_per_pixel(self) -> Option<u32> {
        match self.0 {
            1 => Some(1),
            2 => Some(3),
            _ => None,
        }
    }
}

/// The user header of every `pushq/frames` sample.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("pushq::FrameHeader")]
pub struct FrameHeader {
    /// Frame counter of the publisher, from 0, +1 per published frame. Every later
    /// message caused by this frame carries it as `frame_seq`.
    pub seq: u64,
    pub stamps: Timestamps,
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bytes from the start of one row to the start of the next (>= width * bytes per pixel).
    pub stride: u32,
    pub format: PixelFormat,
}

/// Why a frame header cannot describe its payload.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    #[error("frame header: unknown pixel format {0}, expected 1 (Grey8) or 2 (Bgr8)")]
    UnknownFormat(u32),
    #[error("frame header: stride {stride} is smaller than width {width} x {bpp} bytes")]
    StrideTooSmall { stride: u32, width: u32, bpp: u32 },
    #[error("frame header: {height} rows x stride {stride} = {expected} bytes, payload has {got}")]
    LengthMismatch {
        height: u32,
        stride: u32,
        expected: usize,
        got: usize,
    },
}

impl FrameHeader {
    /// A Grey8 header with a tight stride (`stride == width`).
    pub const fn grey8(seq: u64, stamps: Timestamps, width: u32, height: u32) -> FrameHeader {
        FrameHeader {
            seq,
            stamps,
            width,
            height,
            stride: width,
            format: PixelFormat::GREY8,
        }
    }

    /// Payload bytes this header describes: `stride * height`.
    pub const fn payload_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }

    /// Checks that the header is self-consistent and matches a payload of `len` bytes.
    pub fn check(&self, len: usize) -> Result<(), FrameError> {
        let bpp = self
            .format
            .bytes_per_pixel()
            .ok_or(FrameError::UnknownFormat(self.format.0))?;
        if (self.stride as u64) < self.width as u64 * bpp as u64 {
            return Err(FrameError::StrideTooSmall {
                stride: self.stride,
                width: self.width,
                bpp,
            });
        }
        if self.payload_len() != len {
            return Err(FrameError::LengthMismatch {
                height: self.height,
                stride: self.stride,
                expected: self.payload_len(),
                got: len,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(size_of::<PixelFormat>(), 4);
        assert_eq!(size_of::<FrameHeader>(), 88);
        assert_eq!(std::mem::align_of::<FrameHeader>(), 8);
        assert_eq!(offset_of!(FrameHeader, seq), 0);
        assert_eq!(offset_of!(FrameHeader, stamps), 8);
        assert_eq!(offset_of!(FrameHeader, width), 72);
        assert_eq!(offset_of!(FrameHeader, height), 76);
        assert_eq!(offset_of!(FrameHeader, stride), 80);
        assert_eq!(offset_of!(FrameHeader, format), 84);
    }

    #[test]
    fn check_rejects_inconsistent_headers() {
        let h = FrameHeader::grey8(0, Timestamps::NONE, 4, 3);
        assert_eq!(h.payload_len(), 12);
        assert_eq!(h.check(12), Ok(()));
        assert!(matches!(
            h.check(11),
            Err(FrameError::LengthMismatch { .. })
        ));
        let narrow = FrameHeader { stride: 3, ..h };
        assert!(matches!(
            narrow.check(9),
            Err(FrameError::StrideTooSmall { .. })
        ));
        let odd = FrameHeader {
            format: PixelFormat(9),
            ..h
        };
        assert_eq!(odd.check(12), Err(FrameError::UnknownFormat(9)));
        let bgr = FrameHeader {
            stride: 12,
            format: PixelFormat::BGR8,
            ..h
        };
        assert_eq!(bgr.check(36), Ok(()));
    }
}
