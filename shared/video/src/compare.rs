//! A replay compared with its recording, seq by seq: the replayed tracker's positions
//! against the recorded ones, the replayed commands against the recorded commands, and
//! the learner's windowed reward of both; written as comparison.json and comparison.csv.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use pushq_messages::{
    Domain, DomainError, LearningStats, LoopEnd, MessagesError, MotorReport, MotorReportReceiver,
    StateReceiver, StatsReceiver, TrackedState, waitset,
};
use serde::Serialize;

use crate::{COMMANDS_CSV, FRAMES_CSV, STATS_CSV};

/// The comparison's totals.
pub const COMPARISON_JSON: &str = "comparison.json";
/// One row per recorded frame with a tracked state.
pub const COMPARISON_CSV: &str = "comparison.csv";
/// The header of comparison.csv: errors in pixels, empty where nothing was compared;
/// actions as bytes (0-7 an action index, 255 STOP).
pub const COMPARISON_HEADER: &str = "seq,replayed,tool_error_px,balls_recorded,balls_matched,ball_mean_error_px,ball_max_error_px,action_recorded,action_replayed";
/// A recorded and a replayed ball further apart than this are different balls.
const MATCH_PX: f64 = 10.0;

#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("{path}: line {line}: {detail}")]
    Csv {
        path: PathBuf,
        line: usize,
        detail: String,
    },
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
}

/// The tracked tool and balls of one frame, pixels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Positions {
    pub tool: Option<[f64; 2]>,
    pub balls: Vec<[f64; 2]>,
}

impl Positions {
    fn of(s: &TrackedState) -> Positions {
        Positions {
            tool: s.tool().map(|t| t.px),
            balls: s.balls().iter().map(|b| b.px).collect(),
        }
    }
}

/// What a recording holds to compare with.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recorded {
    /// Frames in the recording.
    pub frames: u64,
    /// Seq -> positions, for the frames recorded with a tracked state.
    pub tracked: BTreeMap<u64, Positions>,
    /// Seq -> action byte; `None` for a recording without commands.csv (made before
    /// pushq-record wrote one).
    pub commands: Option<BTreeMap<u64, u8>>,
    /// The last windowed reward of stats.csv, with its window.
    pub reward: Option<(f64, u64)>,
}

/// A CSV file's header columns and rows.
struct Table {
    path: PathBuf,
    header: Vec<String>,
    rows: Vec<(usize, Vec<String>)>,
}

impl Table {
    /// `Ok(None)` when the file does not exist.
    fn read(path: &Path) -> Result<Option<Table>, CompareError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(CompareError::Io(path.into(), e)),
        };
        let mut lines = text.lines().enumerate();
        let header = lines
            .next()
            .map(|(_, h)| h.split(',').map(|c| c.trim().to_string()).collect())
            .unwrap_or_default();
        let rows = lines
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(n, l)| (n + 1, l.split(',').map(str::to_string).collect()))
            .collect();
        Ok(Some(Table {
            path: path.into(),
            header,
            rows,
        }))
    }

    fn col(&self, name: &str) -> Result<usize, CompareError> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| CompareError::Csv {
                path: self.path.clone(),
                line: 1,
                detail: format!("expected a `{name}` column, header is {:?}", self.header),
            })
    }

    /// Field `i` of a row parsed as `T`; `None` when empty.
    fn get<T: std::str::FromStr>(
        &self,
        line: usize,
        row: &[String],
        i: usize,
        name: &str,
    ) -> Result<Option<T>, CompareError> {
        match row.get(i).map(|f| f.trim()) {
            None | Some("") => Ok(None),
            Some(f) => f.parse().map(Some).map_err(|_| CompareError::Csv {
                path: self.path.clone(),
                line,
                detail: format!("`{name}` is {f:?}, not a number"),
            }),
        }
    }

    fn need<T: std::str::FromStr>(
        &self,
        line: usize,
        row: &[String],
        i: usize,
        name: &str,
    ) -> Result<T, CompareError> {
        self.get(line, row, i, name)?
            .ok_or_else(|| CompareError::Csv {
                path: self.path.clone(),
                line,
                detail: format!("`{name}` is empty"),
            })
    }
}

impl Recorded {
    /// Reads the frames.csv, commands.csv and stats.csv that pushq-record wrote in `dir`.
    pub fn load(dir: &Path) -> Result<Recorded, CompareError> {
        let path = dir.join(FRAMES_CSV);
        let Some(t) = Table::read(&path)? else {
            return Err(CompareError::Io(
                path,
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "not found (not a pushq-record recording?)",
                ),
            ));
        };
        let (fi, si, ki, fl) = (
            t.col("frame")?,
            t.col("seq")?,
            t.col("kind")?,
            t.col("flags")?,
        );
        let (xi, yi) = (t.col("x_px")?, t.col("y_px")?);
        let mut rec = Recorded::default();
        let mut frames = std::collections::BTreeSet::new();
        for (line, row) in &t.rows {
            let frame: u64 = t.need(*line, row, fi, "frame")?;
            let seq: u64 = t.need(*line, row, si, "seq")?;
            frames.insert(frame);
            let at = match (
                t.get(*line, row, xi, "x_px")?,
                t.get(*line, row, yi, "y_px")?,
            ) {
                (Some(x), Some(y)) => Some([x, y]),
                _ => None,
            };
            match row.get(ki).map(|k| k.trim()) {
                // The tool row's flags are empty when no state came for the frame.
                Some("tool") => {
                    if t.get::<u32>(*line, row, fl, "flags")?.is_some() {
                        rec.tracked.entry(seq).or_default().tool = at;
                    }
                }
                Some("ball") => {
                    if let Some(p) = at {
                        rec.tracked.entry(seq).or_default().balls.push(p);
                    }
                }
                other => {
                    return Err(CompareError::Csv {
                        path: t.path.clone(),
                        line: *line,
                        detail: format!("kind {other:?}, expected tool or ball"),
                    });
                }
            }
        }
        rec.frames = frames.len() as u64;
        if let Some(t) = Table::read(&dir.join(COMMANDS_CSV))? {
            let (si, ai) = (t.col("seq")?, t.col("action")?);
            let mut commands = BTreeMap::new();
            for (line, row) in &t.rows {
                commands.insert(
                    t.need(*line, row, si, "seq")?,
                    t.need(*line, row, ai, "action")?,
                );
            }
            rec.commands = Some(commands);
        }
        if let Some(t) = Table::read(&dir.join(STATS_CSV))? {
            let (ri, wi) = (t.col("avg_reward")?, t.col("window")?);
            for (line, row) in &t.rows {
                if let Some(r) = t.get::<f64>(*line, row, ri, "avg_reward")? {
                    rec.reward = Some((r, t.need(*line, row, wi, "window")?));
                }
            }
        }
        Ok(rec)
    }
}

/// What a replay produced, by frame seq.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Replayed {
    pub tracked: BTreeMap<u64, Positions>,
    pub commands: BTreeMap<u64, u8>,
    /// The last windowed reward, with its window.
    pub reward: Option<(f64, u64)>,
}

impl Replayed {
    pub fn on_state(&mut self, s: &TrackedState) {
        self.tracked.insert(s.frame_seq, Positions::of(s));
    }

    pub fn on_report(&mut self, r: &MotorReport) {
        if answers_command(r) {
            self.commands.insert(r.frame_seq, r.action);
        }
    }

    pub fn on_stats(&mut self, s: &LearningStats) {
        if s.avg_reward.is_finite() {
            self.reward = Some((s.avg_reward, s.window));
        }
    }
}

/// A report the learner's command caused; not the watchdog's own stop, which is no
/// decision of the learner (it carries only the motor's stamps), nor the second report
/// of a command whose motion ended.
pub(crate) fn answers_command(r: &MotorReport) -> bool {
    r.stamps.learner_published != 0 && !r.is_completion()
}

/// Mean and largest of some errors, pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Errors {
    pub compared: u64,
    pub mean_px: f64,
    pub max_px: f64,
}

impl Errors {
    fn of(e: &[f64]) -> Errors {
        Errors {
            compared: e.len() as u64,
            mean_px: if e.is_empty() {
                0.0
            } else {
                e.iter().sum::<f64>() / e.len() as f64
            },
            max_px: e.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// The totals of a comparison.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Comparison {
    /// Frames in the recording.
    pub frames_in_recording: u64,
    /// Recorded frames that had a tracked state.
    pub frames_tracked: u64,
    /// Of those, the ones the replay tracked too.
    pub frames_compared: u64,
    /// Recorded tracked frames without a replayed state.
    pub frames_missing: u64,
    /// Tool found in both, its position error.
    pub tool: Errors,
    /// Frames whose tool was found in one run only.
    pub tool_found_once: u64,
    /// Each recorded ball paired with the nearest replayed ball within 10 px.
    pub balls: Errors,
    /// Recorded balls no replayed ball was near.
    pub balls_unmatched: u64,
    /// Replayed balls no recorded ball was near.
    pub balls_extra: u64,
    /// `false`: the recording has no commands.csv and nothing below about commands is known.
    pub commands_in_recording: bool,
    /// Recorded commands of tracked frames.
    pub commands_recorded: u64,
    /// Of those, the ones the replay also decided.
    pub commands_compared: u64,
    pub commands_equal: u64,
    /// Recorded commands the replay has none for.
    pub commands_missing: u64,
    /// The learner's last windowed reward in the recorded run and in the replay.
    pub reward_recorded: Option<f64>,
    pub reward_replayed: Option<f64>,
    pub reward_window: Option<u64>,
}

impl Comparison {
    /// Share of the compared commands that were equal (1 when none were compared).
    pub fn commands_equal_share(&self) -> f64 {
        if self.commands_compared == 0 {
            1.0
        } else {
            self.commands_equal as f64 / self.commands_compared as f64
        }
    }

    /// The one-line summary.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "replay vs recording: {} of {} tracked frames compared ({} missing); tool error mean {:.3} max {:.3} px ({} found once); ball error mean {:.3} max {:.3} px over {} balls ({} unmatched, {} extra); ",
            self.frames_compared,
            self.frames_tracked,
            self.frames_missing,
            self.tool.mean_px,
            self.tool.max_px,
            self.tool_found_once,
            self.balls.mean_px,
            self.balls.max_px,
            self.balls.compared,
            self.balls_unmatched,
            self.balls_extra,
        );
        if self.commands_in_recording {
            let _ = write!(
                s,
                "commands {} of {} equal ({:.1} %, {} missing); ",
                self.commands_equal,
                self.commands_compared,
                100.0 * self.commands_equal_share(),
                self.commands_missing
            );
        } else {
            s.push_str("commands not in the recording; ");
        }
        let r = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let _ = write!(
            s,
            "reward {} recorded, {} replayed",
            r(self.reward_recorded),
            r(self.reward_replayed)
        );
        if let Some(w) = self.reward_window {
            let _ = write!(s, " (last window of {w} steps)");
        }
        s
    }
}

/// Greedy nearest pairs of `a` and `b` within `max`: (index in a, index in b, distance).
fn pairs(a: &[[f64; 2]], b: &[[f64; 2]], max: f64) -> Vec<(usize, usize, f64)> {
    let mut all: Vec<(f64, usize, usize)> = Vec::new();
    for (i, p) in a.iter().enumerate() {
        for (j, q) in b.iter().enumerate() {
            let d = dist(*p, *q);
            if d <= max {
                all.push((d, i, j));
            }
        }
    }
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let (mut used_a, mut used_b) = (vec![false; a.len()], vec![false; b.len()]);
    let mut out = Vec::new();
    for (d, i, j) in all {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            out.push((i, j, d));
        }
    }
    out
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Compares a replay with its recording; returns the totals and the rows of
/// comparison.csv.
pub fn compare(rec: &Recorded, rep: &Replayed) -> (Comparison, String) {
    let mut c = Comparison {
        frames_in_recording: rec.frames,
        frames_tracked: rec.tracked.len() as u64,
        commands_in_recording: rec.commands.is_some(),
        reward_recorded: rec.reward.map(|r| r.0),
        reward_replayed: rep.reward.map(|r| r.0),
        reward_window: rep.reward.or(rec.reward).map(|r| r.1),
        ..Comparison::default()
    };
    let mut csv = String::new();
    let (mut tool_errors, mut ball_errors) = (Vec::new(), Vec::new());
    let opt = |v: Option<String>| v.unwrap_or_default();
    for (seq, recorded) in &rec.tracked {
        let recorded_action = rec.commands.as_ref().and_then(|m| m.get(seq)).copied();
        let replayed_action = rep.commands.get(seq).copied();
        if let Some(a) = recorded_action {
            c.commands_recorded += 1;
            match replayed_action {
                Some(b) => {
                    c.commands_compared += 1;
                    c.commands_equal += u64::from(a == b);
                }
                None => c.commands_missing += 1,
            }
        }
        let actions = format!(
            "{},{}",
            opt(recorded_action.map(|a| a.to_string())),
            opt(replayed_action.map(|a| a.to_string()))
        );
        let Some(replayed) = rep.tracked.get(seq) else {
            c.frames_missing += 1;
            let _ = writeln!(csv, "{seq},0,,{},,,,{actions}", recorded.balls.len());
            continue;
        };
        c.frames_compared += 1;
        let tool = match (recorded.tool, replayed.tool) {
            (Some(a), Some(b)) => {
                tool_errors.push(dist(a, b));
                Some(dist(a, b))
            }
            (None, None) => None,
            _ => {
                c.tool_found_once += 1;
                None
            }
        };
        let matched = pairs(&recorded.balls, &replayed.balls, MATCH_PX);
        c.balls_unmatched += (recorded.balls.len() - matched.len()) as u64;
        c.balls_extra += (replayed.balls.len() - matched.len()) as u64;
        let errors: Vec<f64> = matched.iter().map(|m| m.2).collect();
        ball_errors.extend(&errors);
        let e = Errors::of(&errors);
        let (mean, max) = if errors.is_empty() {
            (String::new(), String::new())
        } else {
            (e.mean_px.to_string(), e.max_px.to_string())
        };
        let _ = writeln!(
            csv,
            "{seq},1,{},{},{},{mean},{max},{actions}",
            opt(tool.map(|t| t.to_string())),
            recorded.balls.len(),
            matched.len()
        );
    }
    c.tool = Errors::of(&tool_errors);
    c.balls = Errors::of(&ball_errors);
    (c, csv)
}

/// Writes comparison.json and comparison.csv into `dir` (created); returns their paths.
pub fn write(dir: &Path, c: &Comparison, rows: &str) -> Result<[PathBuf; 2], CompareError> {
    std::fs::create_dir_all(dir).map_err(|e| CompareError::Io(dir.into(), e))?;
    let json = dir.join(COMPARISON_JSON);
    let text = serde_json::to_string_pretty(c).expect("plain numbers serialise") + "\n";
    std::fs::write(&json, text).map_err(|e| CompareError::Io(json.clone(), e))?;
    let csv = dir.join(COMPARISON_CSV);
    std::fs::write(&csv, format!("{COMPARISON_HEADER}\n{rows}"))
        .map_err(|e| CompareError::Io(csv.clone(), e))?;
    Ok([json, csv])
}

/// Subscribes to the states, motor reports and stats of the replay in `domain` until
/// SIGINT / SIGTERM (the supervisor's stop at the end of the replay), then takes what is
/// still queued. Start it before the capture: frames it does not see are counted missing.
pub fn listen(domain: &Domain) -> Result<Replayed, CompareError> {
    let node = domain.node("pushq-record-compare")?;
    let states = StateReceiver::new(&node)?;
    let reports = MotorReportReceiver::new(&node)?;
    let stats = StatsReceiver::new(&node)?;
    let ws = waitset()?;
    let state_guard = states.attach(&ws)?;
    let report_guard = reports.attach(&ws)?;
    let stats_guard = stats.attach(&ws)?;
    let mut rep = Replayed::default();
    let drain = |rep: &mut Replayed| -> Result<(), MessagesError> {
        states.drain(|s| rep.on_state(s))?;
        reports.drain(|r| rep.on_report(r))?;
        stats.drain(|s| rep.on_stats(s))?;
        Ok(())
    };
    let end = pushq_messages::run(&ws, |id| -> Result<bool, MessagesError> {
        if id.has_event_from(&state_guard)
            || id.has_event_from(&report_guard)
            || id.has_event_from(&stats_guard)
        {
            drain(&mut rep)?;
        }
        Ok(true)
    })?;
    debug_assert_eq!(end, LoopEnd::Signal);
    drain(&mut rep)?;
    Ok(rep)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(tool: Option<[f64; 2]>, balls: &[[f64; 2]]) -> Positions {
        Positions {
            tool,
            balls: balls.to_vec(),
        }
    }

    #[test]
    fn a_recording_is_read_back_from_its_csv_files() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(FRAMES_CSV),
            format!(
                "{}\n0,10,tool,,,0,1,2,3,4,5.5,6.5,7,8\n0,10,ball,0,3,0,1,2,3,4,20,30,7,8\n\
                 1,11,tool,,,,1,2,3,4,,,,\n1,11,ball,0,,,1,2,3,4,,,,\n",
                crate::record::CSV_HEADER
            ),
        )
        .unwrap();
        std::fs::write(
            dir.path().join(COMMANDS_CSV),
            "seq,command_seq,action,outcome\n10,1,4,0\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join(STATS_CSV),
            "steps,avg_reward,window,epsilon,frozen\n5,,250,0,1\n300,0.5,250,0,1\n",
        )
        .unwrap();
        let r = Recorded::load(dir.path()).unwrap();
        assert_eq!(r.frames, 2);
        // Frame 1 had no state (empty flags): not tracked.
        assert_eq!(r.tracked.len(), 1);
        assert_eq!(r.tracked[&10], at(Some([5.5, 6.5]), &[[20.0, 30.0]]));
        assert_eq!(r.commands, Some(BTreeMap::from([(10, 4)])));
        assert_eq!(r.reward, Some((0.5, 250)));

        std::fs::write(dir.path().join(FRAMES_CSV), "frame,seq\nx,1\n").unwrap();
        let e = Recorded::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("line 1: expected a `kind` column, header is [\"frame\", \"seq\"]"),
            "{e}"
        );
        assert!(
            Recorded::load(&dir.path().join("none"))
                .unwrap_err()
                .to_string()
                .contains("not a pushq-record recording")
        );
    }

    #[test]
    fn errors_missing_frames_and_commands_are_counted() {
        let rec = Recorded {
            frames: 3,
            tracked: BTreeMap::from([
                (1, at(Some([0.0, 0.0]), &[[10.0, 10.0], [50.0, 50.0]])),
                (2, at(Some([1.0, 0.0]), &[[10.0, 10.0]])),
                (3, at(None, &[])),
            ]),
            commands: Some(BTreeMap::from([(1, 0), (2, 3), (3, 255)])),
            reward: Some((0.4, 250)),
        };
        let rep = Replayed {
            tracked: BTreeMap::from([
                (1, at(Some([0.0, 0.3]), &[[10.0, 10.1], [80.0, 80.0]])),
                (2, at(None, &[[10.0, 10.0]])),
            ]),
            commands: BTreeMap::from([(1, 0), (2, 4)]),
            reward: None,
        };
        let (c, csv) = compare(&rec, &rep);
        assert_eq!(
            (c.frames_tracked, c.frames_compared, c.frames_missing),
            (3, 2, 1)
        );
        assert_eq!(c.tool.compared, 1);
        assert!((c.tool.max_px - 0.3).abs() < 1e-9);
        assert_eq!(c.tool_found_once, 1);
        assert_eq!(
            (c.balls.compared, c.balls_unmatched, c.balls_extra),
            (2, 1, 1)
        );
        assert!((c.balls.max_px - 0.1).abs() < 1e-9);
        assert!((c.balls.mean_px - 0.05).abs() < 1e-9);
        assert_eq!(
            (
                c.commands_recorded,
                c.commands_compared,
                c.commands_equal,
                c.commands_missing
            ),
            (3, 2, 1, 1)
        );
        assert_eq!(csv.lines().count(), 3);
        assert!(csv.lines().nth(2).unwrap().starts_with("3,0,"));
        let line = c.summary();
        assert!(!line.contains('\n'));
        assert!(
            line.contains("2 of 3 tracked frames compared (1 missing)"),
            "{line}"
        );
        assert!(
            line.contains("commands 1 of 2 equal (50.0 %, 1 missing)"),
            "{line}"
        );
        assert!(
            line.ends_with("reward 0.400 recorded, - replayed (last window of 250 steps)"),
            "{line}"
        );
    }
}
