//! A `pushq-record` recording read back for identification: the tracked tool and balls
//! (and the sim's true tool, when there is one) per frame seq from `frames.csv`, each
//! frame's capture stamp from `frame_stamps.csv`, and the motor's reports of each command
//! (with their stamps and stage positions) from `commands.csv`. The images are not read.
//! Recordings made before pushq-record wrote stamps (no `frame_stamps.csv`, a 4-column
//! `commands.csv`) still load, without stamps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pushq_messages::MotorOutcome;
use pushq_world::{Action, Point};
use thiserror::Error;

/// The frames' CSV of a recording (as `pushq_video::FRAMES_CSV`).
pub const FRAMES_CSV: &str = "frames.csv";
/// The commands' CSV of a recording (as `pushq_video::COMMANDS_CSV`).
pub const COMMANDS_CSV: &str = "commands.csv";
/// The frames' capture stamps of a recording (as `pushq_video::FRAME_STAMPS_CSV`).
pub const FRAME_STAMPS_CSV: &str = "frame_stamps.csv";

/// A recording that cannot be identified from; prints as one line naming the file.
#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{}: cannot read ({error}); expected a pushq-record recording folder holding frames.csv and commands.csv", path.display())]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}:{line}: {detail}", path.display())]
    Csv {
        path: PathBuf,
        line: usize,
        detail: String,
    },
    #[error("{}: {detail}", path.display())]
    TooShort { path: PathBuf, detail: String },
}

/// What one frame showed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// The tracker's tool position, mm; `None` when the tool was not tracked.
    pub tool: Option<Point>,
    /// The sim's true tool position, mm (empty columns on a rig).
    pub truth_tool: Option<Point>,
    /// The tracked balls: tracker id and position, mm.
    pub balls: Vec<(u32, Point)>,
    /// The frame's capture stamp, CLOCK_MONOTONIC ns (`None` in an old recording).
    pub captured_ns: Option<u64>,
}

/// One command as the motor reported it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// Seq of the frame the command was chosen on.
    pub seq: u64,
    pub command_seq: u64,
    /// `None` for STOP.
    pub action: Option<Action>,
    /// `None` for an outcome byte this build does not know.
    pub outcome: Option<MotorOutcome>,
    /// The report's `acknowledged` stamp, ns: the controller's `ok` (the motion's start)
    /// for `Moved`, the stage seen at rest for `Completed`. `None` in an old recording.
    pub acknowledged_ns: Option<u64>,
    /// The stage position the report gave, mm (for `Completed`: where it came to rest).
    pub position: Option<Point>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recording {
    /// Frame seq -> what it showed.
    pub frames: BTreeMap<u64, Frame>,
    /// In `command_seq` order.
    pub commands: Vec<Command>,
}

/// A CSV file as header and numbered lines.
struct Table {
    path: PathBuf,
    header: Vec<String>,
    text: String,
}

impl Table {
    fn read(path: PathBuf) -> Result<Table, RecordingError> {
        let text = std::fs::read_to_string(&path).map_err(|error| RecordingError::Read {
            path: path.clone(),
            error,
        })?;
        let header = text
            .lines()
            .next()
            .unwrap_or("")
            .split(',')
            .map(|c| c.trim().to_string())
            .collect();
        Ok(Table { path, header, text })
    }

    fn col(&self, name: &str) -> Result<usize, RecordingError> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| RecordingError::Csv {
                path: self.path.clone(),
                line: 1,
                detail: format!("expected a `{name}` column, header is {:?}", self.header),
            })
    }

    fn error(&self, line: usize, detail: String) -> RecordingError {
        RecordingError::Csv {
            path: self.path.clone(),
            line,
            detail,
        }
    }

    /// The rows after the header, with their 1-based line numbers.
    fn rows(&self) -> impl Iterator<Item = (usize, Vec<&str>)> {
        self.text
            .lines()
            .enumerate()
            .skip(1)
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(n, l)| (n + 1, l.split(',').map(str::trim).collect()))
    }

    /// Field `i` parsed; `None` when empty.
    fn get<T: std::str::FromStr>(
        &self,
        line: usize,
        row: &[&str],
        i: usize,
        name: &str,
    ) -> Result<Option<T>, RecordingError> {
        match row.get(i).copied() {
            None => Err(self.error(
                line,
                format!("expected {} fields, got {}", self.header.len(), row.len()),
            )),
            Some("") => Ok(None),
            Some(f) => f
                .parse()
                .map(Some)
                .map_err(|_| self.error(line, format!("`{name}` is {f:?}, expected a number"))),
        }
    }

    fn need<T: std::str::FromStr>(
        &self,
        line: usize,
        row: &[&str],
        i: usize,
        name: &str,
    ) -> Result<T, RecordingError> {
        self.get(line, row, i, name)?
            .ok_or_else(|| self.error(line, format!("`{name}` is empty, expected a number")))
    }

    fn point(
        &self,
        line: usize,
        row: &[&str],
        (xi, yi): (usize, usize),
        names: (&str, &str),
    ) -> Result<Option<Point>, RecordingError> {
        let x: Option<f64> = self.get(line, row, xi, names.0)?;
        let y: Option<f64> = self.get(line, row, yi, names.1)?;
        match (x, y) {
            (Some(x), Some(y)) if x.is_finite() && y.is_finite() => Ok(Some(Point::new(x, y))),
            (None, None) => Ok(None),
            _ => Err(self.error(
                line,
                format!(
                    "`{}`/`{}` are not both finite or both empty",
                    names.0, names.1
                ),
            )),
        }
    }
}

impl Recording {
    /// The first `frames` frame seqs of the recording and the commands chosen on them:
    /// how well a shorter recording would have done.
    pub fn first(&self, frames: u64) -> Recording {
        let Some(&start) = self.frames.keys().next() else {
            return self.clone();
        };
        let end = start.saturating_add(frames);
        Recording {
            frames: self
                .frames
                .range(..end)
                .map(|(k, f)| (*k, f.clone()))
                .collect(),
            commands: self
                .commands
                .iter()
                .filter(|c| c.seq < end)
                .copied()
                .collect(),
        }
    }

    /// Reads `dir/frames.csv` and `dir/commands.csv`.
    pub fn load(dir: &Path) -> Result<Recording, RecordingError> {
        let mut rec = Recording::default();
        let t = Table::read(dir.join(FRAMES_CSV))?;
        let (si, ki, fl) = (t.col("seq")?, t.col("kind")?, t.col("flags")?);
        let idi = t.col("track_id")?;
        let tracked = (t.col("x_mm")?, t.col("y_mm")?);
        let truth = (t.col("truth_x_mm")?, t.col("truth_y_mm")?);
        for (line, row) in t.rows() {
            let seq: u64 = t.need(line, &row, si, "seq")?;
            match row.get(ki).copied() {
                Some("tool") => {
                    let f = rec.frames.entry(seq).or_default();
                    // Empty flags: no tracked state came for the frame.
                    if t.get::<u32>(line, &row, fl, "flags")?.is_some() {
                        f.tool = t.point(line, &row, tracked, ("x_mm", "y_mm"))?;
                    }
                    f.truth_tool = t.point(line, &row, truth, ("truth_x_mm", "truth_y_mm"))?;
                }
                Some("ball") => {
                    let id: Option<u32> = t.get(line, &row, idi, "track_id")?;
                    if let (Some(id), Some(p)) =
                        (id, t.point(line, &row, tracked, ("x_mm", "y_mm"))?)
                    {
                        rec.frames.entry(seq).or_default().balls.push((id, p));
                    }
                }
                other => {
                    return Err(t.error(line, format!("kind {other:?}, expected tool or ball")));
                }
            }
        }
        let t = Table::read(dir.join(COMMANDS_CSV))?;
        let (si, ci, ai, oi) = (
            t.col("seq")?,
            t.col("command_seq")?,
            t.col("action")?,
            t.col("outcome")?,
        );
        // Old recordings have neither stamps nor positions: both or none of the columns.
        let stamped = t.header.len() > 4;
        let (ki, xy) = if stamped {
            (
                Some(t.col("acknowledged_ns")?),
                Some((t.col("x_mm")?, t.col("y_mm")?)),
            )
        } else {
            (None, None)
        };
        for (line, row) in t.rows() {
            let action: u8 = t.need(line, &row, ai, "action")?;
            let action = match action {
                255 => None,
                a => Some(Action::from_index(a.into()).ok_or_else(|| {
                    t.error(line, format!("action {a}, expected 0-7 or 255 (STOP)"))
                })?),
            };
            rec.commands.push(Command {
                seq: t.need(line, &row, si, "seq")?,
                command_seq: t.need(line, &row, ci, "command_seq")?,
                action,
                outcome: MotorOutcome::from_u8(t.need(line, &row, oi, "outcome")?),
                acknowledged_ns: match ki {
                    Some(i) => t.get(line, &row, i, "acknowledged_ns")?,
                    None => None,
                },
                position: match xy {
                    Some(xy) => t.point(line, &row, xy, ("x_mm", "y_mm"))?,
                    None => None,
                },
            });
        }
        // A command's reports in the order they came (`Moved`, then `Completed`).
        rec.commands.sort_by_key(|c| c.command_seq);
        let path = dir.join(FRAME_STAMPS_CSV);
        if path.exists() {
            let t = Table::read(path)?;
            let (si, ci) = (t.col("seq")?, t.col("captured_ns")?);
            for (line, row) in t.rows() {
                let seq: u64 = t.need(line, &row, si, "seq")?;
                if let Some(f) = rec.frames.get_mut(&seq) {
                    f.captured_ns = t.get(line, &row, ci, "captured_ns")?.filter(|ns| *ns != 0);
                }
            }
        }
        Ok(rec)
    }

    /// Whether the recording has what the rig fit needs: the commands' stamps and stage
    /// positions and the frames' capture stamps (pushq-record since issue 23 item 4).
    pub fn stamped(&self) -> bool {
        self.commands
            .iter()
            .any(|c| c.acknowledged_ns.is_some() && c.position.is_some())
            && self.frames.values().any(|f| f.captured_ns.is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, frames: &str, commands: &str) {
        std::fs::write(dir.join(FRAMES_CSV), frames).unwrap();
        std::fs::write(dir.join(COMMANDS_CSV), commands).unwrap();
    }

    const HEADER: &str = "frame,seq,kind,truth_index,track_id,flags,truth_x_px,truth_y_px,truth_x_mm,truth_y_mm,x_px,y_px,x_mm,y_mm\n";

    #[test]
    fn reads_tool_rows_and_commands() {
        let dir = tempfile::tempdir().unwrap();
        let frames = format!(
            "{HEADER}0,7,tool,,,0,1,2,10,20,1,2,10.5,20.5\n0,7,ball,0,3,0,5,5,1,1,5,5,1,1\n1,8,tool,,,,1,2,11,20,,,,\n"
        );
        write(
            dir.path(),
            &frames,
            "seq,command_seq,action,outcome\n7,1,2,0\n8,2,255,1\n",
        );
        let r = Recording::load(dir.path()).unwrap();
        assert_eq!(r.frames[&7].tool, Some(Point::new(10.5, 20.5)));
        assert_eq!(r.frames[&7].truth_tool, Some(Point::new(10.0, 20.0)));
        assert_eq!(r.frames[&8].tool, None, "no state came for frame 8");
        assert_eq!(r.commands[0].action, Some(Action::North));
        assert_eq!(r.commands[0].outcome, Some(MotorOutcome::Moved));
        assert_eq!(r.commands[1].action, None);
    }

    #[test]
    fn names_the_file_and_what_was_expected() {
        let dir = tempfile::tempdir().unwrap();
        let e = Recording::load(&dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope/frames.csv: cannot read"), "{e}");
        assert!(
            e.contains("expected a pushq-record recording folder"),
            "{e}"
        );
        write(dir.path(), "frame,seq\n", "");
        let e = Recording::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("frames.csv:1: expected a `kind` column, header is [\"frame\", \"seq\"]"),
            "{e}"
        );
        write(
            dir.path(),
            &format!("{HEADER}0,x,tool,,,0,1,2,10,20,1,2,10,20\n"),
            "",
        );
        let e = Recording::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("frames.csv:2: `seq` is \"x\", expected a number"),
            "{e}"
        );
        write(
            dir.path(),
            &format!("{HEADER}0,1,tool,,,0,1,2,10,20,1,2,10,20\n"),
            "seq,command_seq,action,outcome\n1,1,9,0\n",
        );
        let e = Recording::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("commands.csv:2: action 9, expected 0-7 or 255 (STOP)"),
            "{e}"
        );
        write(
            dir.path(),
            &format!("{HEADER}0,1,tool,,,0,1,2\n"),
            "seq,command_seq,action,outcome\n",
        );
        let e = Recording::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("frames.csv:2: expected 14 fields, got 8"),
            "{e}"
        );
    }
}
