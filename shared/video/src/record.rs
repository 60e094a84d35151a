//! `pushq-record`'s loop: every frame of `pushq/frames` to a lossless file (PNG sequence or
//! FFV1 .avi) through [`crate::encode`]'s threads, and per frame one CSV row per object
//! joining the sim's truth and the tracker's state by frame seq. Seq gaps (frames it never
//! saw) and frames the encoders could not take are counted.
//! The motor reports (each carries its command's action and stamps, `Completed` ones
//! included) go to `commands.csv`, each frame's capture stamp to `frame_stamps.csv` and
//! the learner's stats to `stats.csv`, which a replay is compared with ([`crate::compare`]).
//! With [`RecordOptions::images`] off only the CSVs are written (identification reads
//! nothing else).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pushq_messages::{
    Domain, DomainError, FrameReceiver, GroundTruth, LearningStats, LoopEnd, MessagesError,
    MotorReport, MotorReportReceiver, PixelFormat, StateReceiver, StatsReceiver, TrackedState,
    TruthReceiver, waitset,
};

use crate::encode::{EncodeStats, EncoderSetup, Encoders, Job};
use crate::{COMMANDS_CSV, FRAME_STAMPS_CSV, FRAMES_CSV, STATS_CSV};

/// The CSV header of `frames.csv`: `frame` is the index of the image in the recording
/// (the PNG's number, the video frame), `seq` the pipeline's frame seq, `kind` tool or
/// ball, `truth_index` the sim's ball index, `track_id` the tracker's ball id, `flags` the
/// tracker's flags (`TrackedState::flags` on tool rows, `TrackedBall::flags` on ball rows;
/// empty when no state came for the frame), then the true and the tracked positions
/// (empty when unknown).
pub const CSV_HEADER: &str = "frame,seq,kind,truth_index,track_id,flags,truth_x_px,truth_y_px,truth_x_mm,truth_y_mm,x_px,y_px,x_mm,y_mm";

/// The CSV header of `commands.csv`: one row per motor report that answers a learner's
/// command (a `Moved` command's `Completed` report is a second row), `seq` the frame the
/// command was chosen on, `action` the command's action byte (0-7 an action index, 255
/// STOP), `outcome` the report's `MotorOutcome` byte; then the report's stamps
/// (CLOCK_MONOTONIC ns, empty where 0): the frame's capture, the motor's receipt and
/// `acknowledged` (the controller's `ok`; for `Completed`, when the stage was seen at
/// rest), and the stage position it reported, mm (empty when unknown).
pub const COMMANDS_HEADER: &str =
    "seq,command_seq,action,outcome,captured_ns,motor_received_ns,acknowledged_ns,x_mm,y_mm";
/// The header of `commands.csv` before the stamps (identification still reads it).
pub const COMMANDS_HEADER_V1: &str = "seq,command_seq,action,outcome";
/// The CSV header of `frame_stamps.csv`: every frame received, its seq and capture stamp
/// (CLOCK_MONOTONIC ns: exposure end, or the sim's render time).
pub const FRAME_STAMPS_HEADER: &str = "seq,captured_ns";
/// The CSV header of `stats.csv`: one row per `pushq/stats` message (`avg_reward` empty
/// until the learner's first window closed).
pub const STATS_HEADER: &str = "steps,avg_reward,window,epsilon,frozen";

/// Image file names of a PNG recording (OpenCV's image-sequence pattern).
pub const PNG_PATTERN: &str = "frames_%06d.png";
/// The video of an FFV1 recording.
pub const AVI_FILE: &str = "frames.avi";

/// A tracked ball and a true ball further apart than this are different balls.
const MATCH_PX: f64 = 10.0;
/// A frame whose state has not come after this many newer frames is written without it.
const JOIN_LAG: u64 = 50;
/// After the frame limit, how long to wait for the last frames' states.
const LIMIT_GRACE: Duration = Duration::from_secs(2);

/// How frames are stored; both are lossless.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordFormat {
    /// `frames_%06d.png`.
    Png,
    /// `frames.avi`, FFV1 through OpenCV's FFmpeg writer.
    Ffv1,
}

#[derive(Clone, Debug, PartialEq)]
pub struct RecordOptions {
    pub out: PathBuf,
    pub format: RecordFormat,
    /// Stop after this many recorded frames (0 = until a signal).
    pub frames: u64,
    /// Frame rate written into an FFV1 file's header.
    pub fps: f64,
    /// Frames copied out of shared memory waiting for the encoders (10 s at 25 fps by
    /// default, 110 MB of 768×576 grey): what a busy machine's stall must fit in.
    pub queue: usize,
    /// Warn when no frame came for this long.
    pub deadline: Duration,
    /// zlib level of PNG files, 0-9 (see [`crate::encode::png_params`] and benches/codec.rs).
    pub png_level: u8,
    /// PNG encoder threads (FFV1 has one).
    pub encoders: usize,
    /// CPUs the encoder threads run on (empty = any): the CPUs the pipeline's launch file
    /// leaves free.
    pub encoder_cpus: Vec<usize>,
    /// Write the images; `false` writes the CSVs only (`frame` then numbers the frames
    /// counted, of which no image exists).
    pub images: bool,
}

impl RecordOptions {
    pub fn new(out: PathBuf) -> RecordOptions {
        RecordOptions {
            out,
            format: RecordFormat::Png,
            frames: 0,
            fps: 25.0,
            queue: 250,
            deadline: Duration::from_secs(1),
            png_level: 1,
            encoders: 2,
            encoder_cpus: Vec::new(),
            images: true,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    FrameLimit,
    /// SIGINT or SIGTERM.
    Signal,
}

/// What a recording holds and what it missed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordSummary {
    /// Frames written (counted, with `images` off).
    pub frames: u64,
    /// Frames never received: gaps in the seqs of received frames.
    pub missed: u64,
    /// Frames received but dropped because the encoder queue was full.
    pub dropped: u64,
    /// CSV rows written.
    pub rows: u64,
    /// Motor reports written to commands.csv.
    pub commands: u64,
    /// Recorded frames written without a tracked state (tracker skipped or late).
    pub untracked: u64,
    /// Encode and write times of the frames written.
    pub encode: EncodeStats,
    /// Most frames waiting for or in the encoders at once.
    pub max_queue: u64,
    pub stop: StopReason,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("{0}: already holds a recording ({1}); expected an empty or new folder")]
    NotEmpty(PathBuf, String),
    #[error("{path}: {detail}")]
    Writer { path: PathBuf, detail: String },
    #[error("frame {seq}: {detail}")]
    Frame { seq: u64, detail: String },
    #[error("--encoder-cpus {cpus:?}: {detail}")]
    Cpus { cpus: Vec<usize>, detail: String },
}

/// What is known about one frame seq so far.
#[derive(Default)]
struct Entry {
    /// Index in the recording, if the frame was recorded.
    index: Option<u64>,
    truth: Option<Box<GroundTruth>>,
    state: Option<Box<TrackedState>>,
}

fn fmt_opt(out: &mut String, v: Option<[f64; 2]>) {
    match v {
        Some([x, y]) => {
            let _ = write!(out, ",{x},{y}");
        }
        None => out.push_str(",,"),
    }
}

/// The CSV rows of one recorded frame: the tool, then each true ball with the tracked
/// ball nearest to it, then tracked balls no true ball is near.
fn rows_of(index: u64, seq: u64, e: &Entry, out: &mut String) -> u64 {
    let mut rows = 0;
    let truth = e.truth.as_deref();
    let state = e.state.as_deref();
    let mut row = |kind: &str,
                   ti: Option<usize>,
                   id: Option<u32>,
                   flags: Option<u32>,
                   t: Option<([f64; 2], [f64; 2])>,
                   s: Option<([f64; 2], [f64; 2])>| {
        let _ = write!(out, "{index},{seq},{kind},");
        if let Some(i) = ti {
            let _ = write!(out, "{i}");
        }
        out.push(',');
        if let Some(id) = id {
            let _ = write!(out, "{id}");
        }
        out.push(',');
        if let Some(f) = flags {
            let _ = write!(out, "{f}");
        }
        fmt_opt(out, t.map(|t| t.0));
        fmt_opt(out, t.map(|t| t.1));
        fmt_opt(out, s.map(|s| s.0));
        fmt_opt(out, s.map(|s| s.1));
        out.push('\n');
        rows += 1;
    };
    row(
        "tool",
        None,
        None,
        state.map(|s| s.flags),
        truth.map(|t| (t.tool_px, t.tool_mm)),
        state.and_then(|s| s.tool()).map(|p| (p.px, p.mm)),
    );
    let tracked = state.map_or(&[][..], |s| s.balls());
    let mut used = vec![false; tracked.len()];
    if let Some(t) = truth {
        // Greedy nearest pairs: closest (truth, tracked) first.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (i, b) in t.balls_px().iter().enumerate() {
            for (j, s) in tracked.iter().enumerate() {
                let d = ((b[0] - s.px[0]).powi(2) + (b[1] - s.px[1]).powi(2)).sqrt();
                if d <= MATCH_PX {
                    pairs.push((d, i, j));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut partner = vec![None; t.balls_px().len()];
        for (_, i, j) in pairs {
            if partner[i].is_none() && !used[j] {
                partner[i] = Some(j);
                used[j] = true;
            }
        }
        for (i, (px, mm)) in t.balls_px().iter().zip(t.balls_mm()).enumerate() {
            let s = partner[i].map(|j| &tracked[j]);
            row(
                "ball",
                Some(i),
                s.map(|s| s.id),
                s.map(|s| s.flags),
                Some((*px, *mm)),
                s.map(|s| (s.px, s.mm)),
            );
        }
    }
    for (j, s) in tracked.iter().enumerate() {
        if !used[j] {
            row(
                "ball",
                None,
                Some(s.id),
                Some(s.flags),
                None,
                Some((s.px, s.mm)),
            );
        }
    }
    rows
}

/// Refuses a folder that already holds a recording, so two runs never mix.
fn prepare_dir(dir: &Path) -> Result<(), RecordError> {
    std::fs::create_dir_all(dir).map_err(|e| RecordError::Io(dir.into(), e))?;
    let entries = std::fs::read_dir(dir).map_err(|e| RecordError::Io(dir.into(), e))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if [
            FRAMES_CSV,
            COMMANDS_CSV,
            FRAME_STAMPS_CSV,
            STATS_CSV,
            AVI_FILE,
        ]
        .contains(&name.as_str())
            || name.starts_with("frames_")
        {
            return Err(RecordError::NotEmpty(dir.into(), name));
        }
    }
    Ok(())
}

/// An appended CSV file of whole rows.
struct SideCsv {
    file: File,
    path: PathBuf,
    line: String,
}

impl SideCsv {
    fn create(path: PathBuf, header: &str) -> Result<SideCsv, RecordError> {
        let mut file = File::create(&path).map_err(|e| RecordError::Io(path.clone(), e))?;
        writeln!(file, "{header}").map_err(|e| RecordError::Io(path.clone(), e))?;
        Ok(SideCsv {
            file,
            path,
            line: String::new(),
        })
    }

    fn report(&mut self, r: &MotorReport) {
        // The watchdog's own stop answers no command.
        if r.stamps.learner_published == 0 {
            return;
        }
        let _ = write!(
            self.line,
            "{},{},{},{}",
            r.frame_seq, r.command_seq, r.action, r.outcome
        );
        for ns in [
            r.stamps.captured,
            r.stamps.motor_received,
            r.stamps.acknowledged,
        ] {
            self.line.push(',');
            if ns != 0 {
                let _ = write!(self.line, "{ns}");
            }
        }
        let at = [r.position_x_mm, r.position_y_mm];
        fmt_opt(
            &mut self.line,
            at.iter().all(|v| v.is_finite()).then_some(at),
        );
        self.line.push('\n');
    }

    fn frame(&mut self, seq: u64, captured_ns: u64) {
        let _ = writeln!(self.line, "{seq},{captured_ns}");
    }

    fn stats(&mut self, s: &LearningStats) {
        let reward = if s.avg_reward.is_finite() {
            s.avg_reward.to_string()
        } else {
            String::new()
        };
        let _ = writeln!(
            self.line,
            "{},{reward},{},{},{}",
            s.steps, s.window, s.epsilon, s.frozen
        );
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        if !self.line.is_empty() {
            self.file
                .write_all(self.line.as_bytes())
                .map_err(|e| RecordError::Io(self.path.clone(), e))?;
            self.line.clear();
        }
        Ok(())
    }

    fn finish(mut self) -> Result<(), RecordError> {
        self.flush()?;
        self.file
            .sync_all()
            .map_err(|e| RecordError::Io(self.path.clone(), e))
    }
}

struct Recorder {
    csv: File,
    csv_path: PathBuf,
    entries: BTreeMap<u64, Entry>,
    truth_seen: bool,
    newest: u64,
    last_seq: Option<u64>,
    next_index: u64,
    missed: u64,
    dropped: u64,
    rows: u64,
    untracked: u64,
    line: String,
}

impl Recorder {
    fn entry(&mut self, seq: u64) -> &mut Entry {
        self.entries.entry(seq).or_default()
    }

    /// Writes (or forgets, if never recorded) entries from the oldest on while they are
    /// complete or too old to wait for; everything when `all`.
    fn flush(&mut self, all: bool) -> Result<(), RecordError> {
        self.line.clear();
        while let Some((&seq, e)) = self.entries.first_key_value() {
            let complete = e.state.is_some() && (e.truth.is_some() || !self.truth_seen);
            let stale = seq + JOIN_LAG < self.newest;
            if !(all || complete || stale) {
                break;
            }
            let e = self.entries.pop_first().expect("present").1;
            if let Some(index) = e.index {
                self.untracked += u64::from(e.state.is_none());
                self.rows += rows_of(index, seq, &e, &mut self.line);
            }
        }
        if !self.line.is_empty() {
            // One write per batch of whole rows: an interrupted run never ends mid-row.
            self.csv
                .write_all(self.line.as_bytes())
                .map_err(|e| RecordError::Io(self.csv_path.clone(), e))?;
        }
        Ok(())
    }

    fn pending_recorded(&self) -> bool {
        self.entries.values().any(|e| e.index.is_some())
    }
}

/// Records `pushq/frames`, `pushq/truth` and `pushq/state` of `domain` into `opts.out`
/// (and `pushq/motor`, `pushq/stats` into commands.csv, stats.csv) until the frame limit
/// or SIGINT / SIGTERM; finishes every queued frame before returning.
pub fn run(domain: &Domain, opts: &RecordOptions) -> Result<RecordSummary, RecordError> {
    crate::encode::check_cpus(&opts.encoder_cpus)?;
    prepare_dir(&opts.out)?;
    let node = domain.node("pushq-record")?;
    let frames = FrameReceiver::new(&node)?;
    let states = StateReceiver::new(&node)?;
    let truths = TruthReceiver::new(&node)?;
    let reports = MotorReportReceiver::new(&node)?;
    let stats = StatsReceiver::new(&node)?;
    let ws = waitset()?;
    let frame_guard = frames.attach_deadline(&ws, opts.deadline)?;
    let state_guard = states.attach(&ws)?;
    let truth_guard = truths.attach(&ws)?;
    let report_guard = reports.attach(&ws)?;
    let stats_guard = stats.attach(&ws)?;
    let mut commands_csv = SideCsv::create(opts.out.join(COMMANDS_CSV), COMMANDS_HEADER)?;
    let mut stats_csv = SideCsv::create(opts.out.join(STATS_CSV), STATS_HEADER)?;
    let mut stamps_csv = SideCsv::create(opts.out.join(FRAME_STAMPS_CSV), FRAME_STAMPS_HEADER)?;
    let mut commands = 0;

    let csv_path = opts.out.join(FRAMES_CSV);
    let mut csv = File::create(&csv_path).map_err(|e| RecordError::Io(csv_path.clone(), e))?;
    writeln!(csv, "{CSV_HEADER}").map_err(|e| RecordError::Io(csv_path.clone(), e))?;
    let mut encoders = match opts.images {
        true => Some(Encoders::start(&EncoderSetup {
            dir: opts.out.clone(),
            format: opts.format,
            fps: opts.fps,
            png_level: opts.png_level,
            threads: opts.encoders,
            cpus: opts.encoder_cpus.clone(),
            queue: opts.queue,
        })?),
        false => None,
    };
    let mut pace = Pace::default();
    let mut rec = Recorder {
        csv,
        csv_path,
        entries: BTreeMap::new(),
        truth_seen: false,
        newest: 0,
        last_seq: None,
        next_index: 0,
        missed: 0,
        dropped: 0,
        rows: 0,
        untracked: 0,
        line: String::new(),
    };
    tracing::info!(
        out = %opts.out.display(),
        format = ?opts.format,
        encoders = encoders.as_ref().map_or(0, |e| e.thread_count),
        cpus = ?opts.encoder_cpus,
        queue = opts.queue,
        "recording pushq/frames, pushq/truth, pushq/state, pushq/motor, pushq/stats"
    );
    let mut limit_at: Option<Instant> = None;
    let mut stalled = false;

    let on_frame = |rec: &mut Recorder,
                    enc: Option<&mut Encoders>,
                    stamps_csv: &mut SideCsv|
     -> Result<(), RecordError> {
        let Some(frame) = frames.latest()? else {
            return Ok(());
        };
        let h = *frame.header();
        stamps_csv.frame(h.seq, h.stamps.captured);
        if let Some(last) = rec.last_seq
            && h.seq > last + 1
        {
            rec.missed += h.seq - last - 1;
            tracing::debug!(from = last + 1, to = h.seq - 1, "frames missed");
        }
        rec.last_seq = Some(h.seq);
        rec.newest = rec.newest.max(h.seq);
        let Some(enc) = enc else {
            // No images: the frame is counted and its rows written.
            rec.entry(h.seq).index = Some(rec.next_index);
            rec.next_index += 1;
            return Ok(());
        };
        let channels = match h.format {
            PixelFormat::GREY8 => 1,
            PixelFormat::BGR8 => 3,
            f => {
                return Err(RecordError::Frame {
                    seq: h.seq,
                    detail: format!("unknown pixel format {}", f.0),
                });
            }
        };
        let row_bytes = h.width as usize * channels as usize;
        let mut pixels = enc.buffer();
        pixels.clear();
        for y in 0..h.height {
            pixels.extend_from_slice(&frame.row(y)[..row_bytes]);
        }
        drop(frame);
        let job = Job {
            index: rec.next_index,
            width: h.width,
            height: h.height,
            channels,
            pixels,
        };
        if enc.send(job)? {
            rec.entry(h.seq).index = Some(rec.next_index);
            rec.next_index += 1;
        } else {
            rec.dropped += 1;
            tracing::warn!(
                seq = h.seq,
                queue = opts.queue,
                "encoder queue full: frame not recorded"
            );
        }
        Ok(())
    };

    let result = pushq_messages::run(&ws, |id| -> Result<bool, RecordError> {
        if id.has_event_from(&truth_guard) {
            let mut got = Vec::new();
            truths.drain(|t| got.push(Box::new(*t)))?;
            for t in got {
                rec.truth_seen = true;
                let seq = t.frame_seq;
                rec.entry(seq).truth = Some(t);
            }
        }
        if id.has_event_from(&state_guard) {
            let mut got = Vec::new();
            states.drain(|s| got.push(Box::new(*s)))?;
            for s in got {
                let seq = s.frame_seq;
                rec.entry(seq).state = Some(s);
            }
        }
        if id.has_event_from(&report_guard) {
            reports.drain(|r| {
                commands += u64::from(crate::compare::answers_command(r));
                commands_csv.report(r);
            })?;
            commands_csv.flush()?;
        }
        if id.has_event_from(&stats_guard) {
            stats.drain(|s| stats_csv.stats(s))?;
            stats_csv.flush()?;
        }
        if id.has_event_from(&frame_guard) || id.has_missed_deadline(&frame_guard) {
            match limit_at {
                None => {
                    on_frame(&mut rec, encoders.as_mut(), &mut stamps_csv)?;
                    stamps_csv.flush()?;
                    if let Some(enc) = &encoders {
                        pace.frame(enc, opts);
                    }
                }
                // Past the limit: consume the wake-up, keep no frame.
                Some(_) => drop(frames.latest()?),
            }
            if id.has_missed_deadline(&frame_guard) && !stalled {
                tracing::warn!("recorder: no frame within the deadline");
                stalled = true;
            } else if id.has_event_from(&frame_guard) {
                stalled = false;
            }
        }
        if limit_at.is_none() && opts.frames != 0 && rec.next_index >= opts.frames {
            limit_at = Some(Instant::now());
            if let Some(enc) = &mut encoders {
                enc.close();
            }
        }
        rec.flush(false)?;
        if let Some(at) = limit_at
            && (!rec.pending_recorded() || at.elapsed() > LIMIT_GRACE)
        {
            return Ok(false);
        }
        Ok(true)
    });
    // Whatever stopped the loop, finish the files: queued frames, every known row.
    let max_queue = encoders.as_ref().map_or(0, |e| e.max_depth);
    let flushed = rec.flush(true);
    let encoded = match encoders {
        Some(enc) => enc.finish(),
        None => Ok(EncodeStats {
            frames: rec.next_index,
            ..EncodeStats::default()
        }),
    };
    let end = match result {
        // The encoder's own error says more than "encoder stopped".
        Err(e) => return Err(encoded.err().unwrap_or(e)),
        Ok(end) => end,
    };
    let encoded = encoded?;
    flushed?;
    commands_csv.finish()?;
    stats_csv.finish()?;
    stamps_csv.finish()?;
    rec.csv
        .sync_all()
        .map_err(|e| RecordError::Io(rec.csv_path.clone(), e))?;
    let stop = match end {
        LoopEnd::Signal => StopReason::Signal,
        LoopEnd::Stopped => StopReason::FrameLimit,
    };
    Ok(RecordSummary {
        frames: encoded.frames,
        missed: rec.missed,
        dropped: rec.dropped,
        rows: rec.rows,
        commands,
        untracked: rec.untracked,
        encode: encoded,
        max_queue,
        stop,
    })
}

/// The first second of frames against what the encoders did meanwhile: whether they can
/// keep up, said once, at the start.
#[derive(Default)]
struct Pace {
    first: Option<Instant>,
    frames: u64,
    judged: bool,
}

/// Encoders must keep up with this many times the incoming rate: the machine's other work
/// (the pipeline, a build) takes its share too.
const HEADROOM: f64 = 1.5;
/// Frames encoded before their time a frame is judged.
const JUDGE_AFTER: u64 = 10;

impl Pace {
    fn frame(&mut self, enc: &Encoders, opts: &RecordOptions) {
        let first = *self.first.get_or_insert_with(Instant::now);
        self.frames += 1;
        let elapsed = first.elapsed().as_secs_f64();
        let done = enc.stats();
        if self.judged || elapsed < 1.0 || done.frames < JUDGE_AFTER {
            return;
        }
        self.judged = true;
        let rate = (self.frames - 1) as f64 / elapsed;
        let ms = done.mean_frame_ns() as f64 / 1e6;
        let threads = enc.thread_count;
        let capacity = threads as f64 * 1e3 / ms.max(1e-3);
        let what = match opts.format {
            RecordFormat::Png => format!("PNG level {}", opts.png_level),
            RecordFormat::Ffv1 => "FFV1".to_string(),
        };
        let said = format!(
            "{what}: {ms:.1} ms a frame on {threads} encoder thread(s), at most {capacity:.0} frames/s, for {rate:.1} frames/s coming in"
        );
        if capacity < rate {
            tracing::warn!(
                "{said}: the recorder cannot keep up and will drop frames once its queue of {} is full; give it more --encoders, idle CPUs (--encoder-cpus) or a lower frame rate",
                opts.queue
            );
        } else if capacity < HEADROOM * rate {
            tracing::warn!(
                "{said}: under {HEADROOM}x the rate, frames will be dropped when the machine is busy; give it more --encoders or idle CPUs (--encoder-cpus)"
            );
        } else {
            tracing::info!("{said}: keeps up");
        }
    }
}
