//! A recording's `frames.csv` read back: which pipeline seq each recorded frame had, so a
//! replay publishes frames under the seqs of the live run.

use std::collections::BTreeMap;
use std::path::Path;

use crate::source::SourceError;

/// Frame index in the recording -> seq of the live run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SeqMap {
    seqs: BTreeMap<u64, u64>,
}

impl SeqMap {
    /// Reads the `frame` and `seq` columns of `path`; `Ok(None)` when there is no such file.
    pub fn load_if_present(path: &Path) -> Result<Option<SeqMap>, SourceError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(SourceError::Sidecar(
                    path.into(),
                    format!("cannot read: {e}"),
                ));
            }
        };
        SeqMap::parse(&text)
            .map(Some)
            .map_err(|m| SourceError::Sidecar(path.into(), m))
    }

    /// Parses CSV text with a header naming `frame` and `seq` columns.
    pub fn parse(text: &str) -> Result<SeqMap, String> {
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let col = |name: &str| {
            header
                .iter()
                .position(|h| h.trim() == name)
                .ok_or_else(|| format!("line 1: expected a `{name}` column, header is {header:?}"))
        };
        let (fi, si) = (col("frame")?, col("seq")?);
        let mut seqs = BTreeMap::new();
        for (n, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').collect();
            let num = |i: usize, name: &str| -> Result<u64, String> {
                fields
                    .get(i)
                    .and_then(|f| f.trim().parse().ok())
                    .ok_or_else(|| format!("line {}: `{name}` is not a frame number", n + 2))
            };
            seqs.insert(num(fi, "frame")?, num(si, "seq")?);
        }
        Ok(SeqMap { seqs })
    }

    /// The seq of frame `index`: recorded, or counted on from the last recorded frame
    /// before it (`index` itself before any).
    pub fn seq(&self, index: u64) -> u64 {
        match self.seqs.range(..=index).next_back() {
            Some((&i, &s)) => s + (index - i),
            None => index,
        }
    }

    pub fn len(&self) -> usize {
        self.seqs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.seqs.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_recorded_frames_and_counts_on_past_them() {
        let m = SeqMap::parse("frame,seq,kind\n0,17,tool\n0,17,ball\n1,19,tool\n").unwrap();
        assert_eq!((m.seq(0), m.seq(1), m.seq(2), m.seq(5)), (17, 19, 20, 23));
        assert!(SeqMap::parse("a,b\n").unwrap_err().contains("`frame`"));
        assert!(
            SeqMap::parse("frame,seq\nx,1\n")
                .unwrap_err()
                .contains("line 2")
        );
    }
}
