//! The profiler's files: `summary.json` (per stage counts and percentiles in µs, losses)
//! and `samples.csv` (one row per frame chain: every stamp and every stage's span), and
//! reading that CSV back for the plot.

use std::io::{self, BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use pushq_messages::MotorOutcome;

use crate::collect::{ChainRow, Collector, PipelineDrops, ProfilerMissed, Received, Stops};
use crate::histogram::Percentiles;
use crate::stage::{Stage, StageKind, Stamp};

/// Version of the JSON layout; bumped on incompatible changes. 2: no `pushq/command`
/// subscription (`received.commands` and `profiler_missed.commands`/`motor_reports` gone,
/// `received.watchdog_stops` new), the losses after the tracker `null` without reports.
/// 3: `stops` (the verified stops' escalations, distances and times).
pub const SUMMARY_VERSION: u32 = 3;

/// Why a profiler file could not be read or written: one line naming the file; an I/O
/// cause is the `source()`, not repeated in the message, so a `{:#}` chain prints it once.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: cannot read")]
    Read { path: PathBuf, source: io::Error },
    #[error("{path}: cannot write")]
    Write { path: PathBuf, source: io::Error },
    #[error("{path}: line {line}: {message}")]
    Csv {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Plot { path: PathBuf, message: String },
}

pub(crate) fn read_err(path: &Path) -> impl FnOnce(io::Error) -> ReportError + '_ {
    move |source| ReportError::Read {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn write_err(path: &Path) -> impl FnOnce(io::Error) -> ReportError + '_ {
    move |source| ReportError::Write {
        path: path.to_path_buf(),
        source,
    }
}

/// One stage in `summary.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StageSummary {
    /// [`Stage::name`], also the CSV column `<name>_us`.
    pub name: &'static str,
    /// `"captured -> tracker_received"`.
    pub span: String,
    pub kind: StageKind,
    #[serde(flatten)]
    pub figures: Percentiles,
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Summary {
    pub version: u32,
    pub domain: String,
    /// Seconds the profiler listened.
    pub duration_s: f64,
    /// Why it stopped: `duration`, or `signal` (SIGINT or SIGTERM: iceoryx2 does not say which).
    pub stop: String,
    pub received: Received,
    /// Whether any motor report came. Without (sim `--no-motor-report` and no
    /// pushq-motor) only the tracker-side stages have figures.
    pub motor_reports_seen: bool,
    /// Frame chains (CSV rows).
    pub chains: u64,
    pub stages: Vec<StageSummary>,
    pub drops: PipelineDrops,
    /// The profiler's own losses, not the pipeline's.
    pub profiler_missed: ProfilerMissed,
    /// Verified stops from the motor reports (watchdog and commanded).
    pub stops: Stops,
}

impl Summary {
    pub fn of(collector: &Collector, domain: &str, duration: Duration, stop: &str) -> Summary {
        Summary {
            version: SUMMARY_VERSION,
            domain: domain.to_string(),
            duration_s: duration.as_secs_f64(),
            stop: stop.to_string(),
            received: collector.received(),
            motor_reports_seen: collector.has_reports(),
            chains: collector.chains(),
            stages: Stage::ALL
                .iter()
                .map(|&stage| StageSummary {
                    name: stage.name(),
                    span: stage.span_label(),
                    kind: stage.kind(),
                    figures: collector.histogram(stage).percentiles(),
                })
                .collect(),
            drops: collector.drops(),
            profiler_missed: collector.missed(),
            stops: collector.stops().clone(),
        }
    }

    pub fn write(&self, path: &Path) -> Result<(), ReportError> {
        let mut text = serde_json::to_string_pretty(self).map_err(|e| ReportError::Write {
            path: path.to_path_buf(),
            source: io::Error::other(e),
        })?;
        text.push('\n');
        std::fs::write(path, text).map_err(write_err(path))
    }
}

/// The CSV header: `frame_seq,reached,command_seq,outcome`, then `<stamp>_ns` for the
/// eight stamps, then `<stage>_us` for the nine stages. Empty cell = not reached.
pub fn csv_header() -> String {
    let mut cols: Vec<String> = ["frame_seq", "reached", "command_seq", "outcome"]
        .map(String::from)
        .to_vec();
    cols.extend(Stamp::ALL.iter().map(|s| format!("{}_ns", s.name())));
    cols.extend(Stage::ALL.iter().map(|s| format!("{}_us", s.name())));
    cols.join(",")
}

fn outcome_name(byte: u8) -> String {
    match MotorOutcome::from_u8(byte) {
        Some(o) => format!("{o:?}").to_lowercase(),
        None => format!("invalid_{byte}"),
    }
}

/// One CSV line (without the newline). Spans are µs with three decimals: exact ns.
pub fn csv_line(row: &ChainRow) -> String {
    use std::fmt::Write as _;
    let mut line = String::with_capacity(256);
    let _ = write!(line, "{},{},", row.frame_seq, row.reached.name());
    if let Some(c) = row.command_seq {
        let _ = write!(line, "{c}");
    }
    line.push(',');
    if let Some(o) = row.outcome {
        line.push_str(&outcome_name(o));
    }
    for stamp in Stamp::ALL {
        line.push(',');
        let ns = stamp.get(&row.stamps);
        if ns != 0 {
            let _ = write!(line, "{ns}");
        }
    }
    for stage in Stage::ALL {
        line.push(',');
        if let Some(span) = row.span(stage) {
            let ns = span.as_nanos();
            let _ = write!(line, "{}.{:03}", ns / 1000, ns % 1000);
        }
    }
    line
}

/// `samples.csv` written as chains close, so a long run does not keep them in memory.
pub struct CsvWriter {
    path: PathBuf,
    out: io::BufWriter<std::fs::File>,
}

impl CsvWriter {
    pub fn create(path: &Path) -> Result<CsvWriter, ReportError> {
        let file = std::fs::File::create(path).map_err(write_err(path))?;
        let mut out = io::BufWriter::new(file);
        writeln!(out, "{}", csv_header()).map_err(write_err(path))?;
        Ok(CsvWriter {
            path: path.to_path_buf(),
            out,
        })
    }

    pub fn write(&mut self, rows: &[ChainRow]) -> Result<(), ReportError> {
        for row in rows {
            writeln!(self.out, "{}", csv_line(row)).map_err(write_err(&self.path))?;
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), ReportError> {
        self.out.flush().map_err(write_err(&self.path))
    }
}

/// Every stage's spans as read back from a `samples.csv`, in µs, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageSamples {
    pub spans_us: Vec<(Stage, Vec<f64>)>,
}

impl StageSamples {
    pub fn of(&self, stage: Stage) -> &[f64] {
        self.spans_us
            .iter()
            .find(|(s, _)| *s == stage)
            .map_or(&[], |(_, v)| v.as_slice())
    }
}

/// Reads the `<stage>_us` columns of a CSV written by [`CsvWriter`] (other columns
/// are ignored, so a CSV with only some stage columns works too).
pub fn read_csv(path: &Path) -> Result<StageSamples, ReportError> {
    let file = std::fs::File::open(path).map_err(read_err(path))?;
    let mut lines = io::BufReader::new(file).lines();
    let bad = |line: usize, message: String| ReportError::Csv {
        path: path.to_path_buf(),
        line,
        message,
    };
    let header = match lines.next() {
        Some(h) => h.map_err(read_err(path))?,
        None => return Err(bad(1, "empty file, expected a header line".into())),
    };
    let columns: Vec<(usize, Stage)> = header
        .split(',')
        .enumerate()
        .filter_map(|(i, name)| {
            let stage = Stage::from_name(name.trim().strip_suffix("_us")?)?;
            Some((i, stage))
        })
        .collect();
    if columns.is_empty() {
        return Err(bad(
            1,
            "no stage column (expected e.g. learner_compute_us; see pushq-profile's samples.csv)"
                .into(),
        ));
    }
    let mut spans: Vec<(Stage, Vec<f64>)> = columns.iter().map(|&(_, s)| (s, Vec::new())).collect();
    for (n, line) in lines.enumerate() {
        let line = line.map_err(read_err(path))?;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        for (k, &(i, stage)) in columns.iter().enumerate() {
            let cell = cells.get(i).map_or("", |c| c.trim());
            if cell.is_empty() {
                continue;
            }
            let v: f64 = cell.parse().map_err(|_| {
                bad(
                    n + 2,
                    format!(
                        "column {}_us: expected microseconds, got {cell:?}",
                        stage.name()
                    ),
                )
            })?;
            spans[k].1.push(v);
        }
    }
    Ok(StageSamples { spans_us: spans })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collect::Reached;
    use pushq_messages::Timestamps;

    #[test]
    fn a_row_round_trips_through_the_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("samples.csv");
        let stamps = Timestamps {
            tracker_received: 1_000_000 + 52_345,
            tracker_published: 1_000_000 + 300_000,
            ..Timestamps::captured_at(1_000_000)
        };
        let rows = [
            ChainRow {
                frame_seq: 4,
                reached: Reached::State,
                command_seq: None,
                outcome: None,
                stamps,
            },
            ChainRow {
                frame_seq: 5,
                reached: Reached::Motor,
                command_seq: Some(2),
                outcome: Some(MotorOutcome::Moved as u8),
                stamps: Timestamps {
                    tracker_received: 1_000_007,
                    ..Timestamps::captured_at(1_000_000)
                },
            },
        ];
        let mut w = CsvWriter::create(&path).unwrap();
        w.write(&rows).unwrap();
        w.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0].split(',').count(), 4 + 8 + 9);
        assert_eq!(lines[1].split(',').count(), 4 + 8 + 9);
        assert!(lines[1].starts_with("4,state,,,1000000,1052345,1300000,"));
        assert!(lines[2].starts_with("5,motor,2,moved,"));
        let back = read_csv(&path).unwrap();
        assert_eq!(back.of(Stage::FramesTransit), [52.345, 0.007]);
        assert_eq!(back.of(Stage::TrackerCompute), [247.655]);
        assert!(back.of(Stage::LearnerCompute).is_empty());
    }

    #[test]
    fn a_csv_without_stage_columns_is_refused_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.csv");
        std::fs::write(&path, "a,b\n1,2\n").unwrap();
        let e = read_csv(&path).unwrap_err().to_string();
        assert!(e.contains("x.csv: line 1: no stage column"), "{e}");
        std::fs::write(&path, "frame_seq,learner_compute_us\n1,2.5\n2,fast\n").unwrap();
        let e = read_csv(&path).unwrap_err().to_string();
        assert!(e.contains("line 3: column learner_compute_us"), "{e}");

        // What failed in the message, why in the source: a `{:#}` chain prints it once.
        let missing = dir.path().join("missing.csv");
        let err = read_csv(&missing).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("{}: cannot read", missing.display())
        );
        let source = std::error::Error::source(&err).expect("the I/O error as source");
        assert!(source.to_string().contains("No such file"), "{source}");
    }
}
