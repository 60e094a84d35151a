//! The NumPy `.npy` v1.0 format for a 2-D little-endian `float64` array, so that
//! `numpy.load("q.npy")` reads a table directly. Only what pushq writes is read back.

use thiserror::Error;

const MAGIC: &[u8] = b"\x93NUMPY";
/// NumPy pads the header so that the data starts on a 64-byte boundary.
const ALIGN: usize = 64;
/// The dtype pushq tables use.
pub const DTYPE: &str = "<f8";

/// Why bytes are not a `.npy` array pushq can read; each prints as one line.
#[derive(Debug, Error, PartialEq)]
pub enum NpyError {
    #[error("not a .npy file (no \\x93NUMPY magic)")]
    Magic,
    #[error("unsupported .npy version {0}.{1}, expected 1.0")]
    Version(u8, u8),
    #[error("truncated .npy header")]
    TruncatedHeader,
    #[error("unreadable .npy header: {0}")]
    Header(String),
    #[error("dtype '{0}', expected '{DTYPE}' (little-endian float64)")]
    Dtype(String),
    #[error("array stored in Fortran order, expected C order")]
    FortranOrder,
    #[error("shape {0:?}, expected a 2-D array")]
    Rank(Vec<usize>),
    #[error("truncated: {got} bytes of data, expected {expected} for shape ({rows}, {cols})")]
    Truncated {
        got: usize,
        expected: usize,
        rows: usize,
        cols: usize,
    },
    #[error("{extra} bytes after the data of shape ({rows}, {cols})")]
    Trailing {
        extra: usize,
        rows: usize,
        cols: usize,
    },
}

/// A `.npy` file's bytes for a C-order `(rows, cols)` float64 array.
pub fn encode(rows: usize, cols: usize, values: &[f64]) -> Vec<u8> {
    assert_eq!(values.len(), rows * cols, "values fill the shape");
    let mut header =
        format!("{{'descr': '{DTYPE}', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    let unpadded = MAGIC.len() + 2 + 2 + header.len() + 1;
    header.push_str(&" ".repeat(unpadded.next_multiple_of(ALIGN) - unpadded));
    header.push('\n');
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + header.len() + values.len() * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// What a `.npy` header says: the array's shape and where its data starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    pub rows: usize,
    pub cols: usize,
    /// Byte offset of the first value.
    pub data_start: usize,
}

impl Header {
    /// Bytes of data the shape needs; `None` when that overflows (no file can hold it).
    pub fn data_len(&self) -> Option<usize> {
        self.rows.checked_mul(self.cols)?.checked_mul(8)
    }
}

/// Reads and checks the header only, so that a caller can compare the shape with the one
/// it expects before looking at (or allocating for) the data.
pub fn header(bytes: &[u8]) -> Result<Header, NpyError> {
    if bytes.len() < MAGIC.len() + 4 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(
            if bytes.len() >= MAGIC.len() && &bytes[..MAGIC.len()] == MAGIC {
                NpyError::TruncatedHeader
            } else {
                NpyError::Magic
            },
        );
    }
    let (major, minor) = (bytes[6], bytes[7]);
    if (major, minor) != (1, 0) {
        return Err(NpyError::Version(major, minor));
    }
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let data_start = 10 + header_len;
    let header = bytes.get(10..data_start).ok_or(NpyError::TruncatedHeader)?;
    let header = std::str::from_utf8(header).map_err(|_| NpyError::Header("not ASCII".into()))?;

    let descr = dict_value(header, "descr")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    if descr != DTYPE {
        return Err(NpyError::Dtype(descr.escape_debug().to_string()));
    }
    match dict_value(header, "fortran_order")? {
        "False" => {}
        "True" => return Err(NpyError::FortranOrder),
        // Debug-quoted: the file's bytes must not break the one-line message.
        other => return Err(NpyError::Header(format!("fortran_order {other:?}"))),
    }
    let shape = parse_shape(header)?;
    let [rows, cols] = shape[..] else {
        return Err(NpyError::Rank(shape));
    };
    Ok(Header {
        rows,
        cols,
        data_start,
    })
}

/// The shape and values of a `.npy` float64 2-D array.
pub fn decode(bytes: &[u8]) -> Result<(usize, usize, Vec<f64>), NpyError> {
    let Header {
        rows,
        cols,
        data_start,
    } = header(bytes)?;
    let data = &bytes[data_start..];
    let expected = Header {
        rows,
        cols,
        data_start,
    }
    .data_len()
    .filter(|&n| n <= data.len());
    let Some(expected) = expected else {
        return Err(NpyError::Truncated {
            got: data.len(),
            expected: rows.saturating_mul(cols).saturating_mul(8),
            rows,
            cols,
        });
    };
    if data.len() > expected {
        return Err(NpyError::Trailing {
            extra: data.len() - expected,
            rows,
            cols,
        });
    }
    let values = data
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8")))
        .collect();
    Ok((rows, cols, values))
}

/// The raw text of `'key': value` in the header dict, up to the next top-level comma.
fn dict_value<'h>(header: &'h str, key: &str) -> Result<&'h str, NpyError> {
    let pattern = format!("'{key}':");
    let start = header
        .find(&pattern)
        .ok_or_else(|| NpyError::Header(format!("no '{key}'")))?
        + pattern.len();
    let rest = header[start..].trim_start();
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    Ok(rest[..end].trim())
}

fn parse_shape(header: &str) -> Result<Vec<usize>, NpyError> {
    let start = header
        .find("'shape':")
        .ok_or_else(|| NpyError::Header("no 'shape'".into()))?;
    let rest = &header[start..];
    let open = rest
        .find('(')
        .ok_or_else(|| NpyError::Header("shape is not a tuple".into()))?;
    // The `)` after the `(`: one before it (fuzzing found `'shape': 8), (`) is no tuple.
    let close = rest[open..]
        .find(')')
        .map(|i| open + i)
        .ok_or_else(|| NpyError::Header("shape is not a tuple".into()))?;
    rest[open + 1..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse()
                .map_err(|_| NpyError::Header(format!("shape entry {s:?}")))
        })
        .collect()
}
