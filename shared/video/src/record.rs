//! `pushq-record`'s loop: every frame of `pushq/frames` to a lossless file (PNG sequence or
//! FFV1 .avi) on a writer thread, and per frame one CSV row per object joining the sim's
//! truth and the tracker's state by frame seq. Seq gaps (frames it never saw) are counted.
//! The motor reports (each carries its command's action) go to `commands.csv` and the
//! learner's stats to `stats.csv`, which a replay is compared with ([`crate::compare`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver as ChannelRx, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use opencv::core::{CV_8UC1, CV_8UC3, Mat, Size, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;
use pushq_messages::{
    Domain, DomainError, FrameReceiver, GroundTruth, LearningStats, LoopEnd, MessagesError,
    MotorReport, MotorReportReceiver, PixelFormat, StateReceiver, StatsReceiver, TrackedState,
    TruthReceiver, waitset,
};

use crate::{COMMANDS_CSV, FRAMES_CSV, STATS_CSV};

/// The CSV header of `frames.csv`: `frame` is the index of the image in the recording
/// (the PNG's number, the video frame), `seq` the pipeline's frame seq, `kind` tool or
/// ball, `truth_index` the sim's ball index, `track_id` the tracker's ball id, `flags` the
/// tracker's flags (`TrackedState::flags` on tool rows, `TrackedBall::flags` on ball rows;
/// empty when no state came for the frame), then the true and the tracked positions
/// (empty when unknown).
pub const CSV_HEADER: &str = "frame,seq,kind,truth_index,track_id,flags,truth_x_px,truth_y_px,truth_x_mm,truth_y_mm,x_px,y_px,x_mm,y_mm";

/// The CSV header of `commands.csv`: one row per motor report, `seq` the frame the
/// command was chosen on, `action` the command's action byte (0-7 an action index, 255
/// STOP), `outcome` the report's `MotorOutcome` byte.
pub const COMMANDS_HEADER: &str = "seq,command_seq,action,outcome";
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
    /// Frames copied out of shared memory waiting for the encoder (2 s at 25 fps by default).
    pub queue: usize,
    /// Warn when no frame came for this long.
    pub deadline: Duration,
    /// zlib level of PNG files, 0-9: 1 (the default) takes about 11 ms per 768×576 sim
    /// frame and halves the size; 0 about 5 ms (see benches/codec.rs).
    pub png_level: u8,
}

impl RecordOptions {
    pub fn new(out: PathBuf) -> RecordOptions {
        RecordOptions {
            out,
            format: RecordFormat::Png,
            frames: 0,
            fps: 25.0,
            queue: 50,
            deadline: Duration::from_secs(1),
            png_level: 1,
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
    /// Frames written.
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
    pub mean_encode_ns: u64,
    pub max_encode_ns: u64,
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
}

/// A frame copied out of shared memory for the writer thread.
struct Job {
    index: u64,
    width: u32,
    height: u32,
    channels: u32,
    pixels: Vec<u8>,
}

#[derive(Default)]
struct EncodeStats {
    frames: u64,
    ns_sum: u64,
    ns_max: u64,
}

/// Encodes frames in order; hands every buffer back for reuse.
fn writer_thread(
    dir: PathBuf,
    format: RecordFormat,
    fps: f64,
    png_level: u8,
    jobs: ChannelRx<Job>,
    spare: SyncSender<Vec<u8>>,
) -> Result<EncodeStats, RecordError> {
    let mut stats = EncodeStats::default();
    let mut video: Option<VideoWriter> = None;
    let params = Vector::<i32>::from_slice(&[
        imgcodecs::IMWRITE_PNG_COMPRESSION,
        i32::from(png_level.min(9)),
    ]);
    for job in jobs {
        let t0 = Instant::now();
        let typ = if job.channels == 1 { CV_8UC1 } else { CV_8UC3 };
        let bytes = job.pixels.as_slice();
        let cv_err = |path: &Path, e: opencv::Error| RecordError::Writer {
            path: path.into(),
            detail: format!("OpenCV: {e}"),
        };
        // SAFETY: `bytes` is height rows of width·channels bytes and outlives `mat`.
        let mat = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                job.height as i32,
                job.width as i32,
                typ,
                bytes.as_ptr().cast_mut().cast(),
                (job.width * job.channels) as usize,
            )
        }
        .map_err(|e| cv_err(&dir, e))?;
        match format {
            RecordFormat::Png => {
                let name = format!("frames_{:06}.png", job.index);
                let done = dir.join(&name);
                // A half-written image must never carry a frame's name.
                let tmp = dir.join(format!(".{name}.tmp.png"));
                if !imgcodecs::imwrite(&tmp, &mat, &params).map_err(|e| cv_err(&tmp, e))? {
                    return Err(RecordError::Writer {
                        path: tmp,
                        detail: "PNG encoder refused the frame".into(),
                    });
                }
                std::fs::rename(&tmp, &done).map_err(|e| RecordError::Io(done.clone(), e))?;
            }
            RecordFormat::Ffv1 => {
                let path = dir.join(AVI_FILE);
                if video.is_none() {
                    let fourcc =
                        VideoWriter::fourcc('F', 'F', 'V', '1').map_err(|e| cv_err(&path, e))?;
                    let w = VideoWriter::new(
                        &path,
                        fourcc,
                        fps,
                        Size::new(job.width as i32, job.height as i32),
                        job.channels != 1,
                    )
                    .map_err(|e| cv_err(&path, e))?;
                    if !w.is_opened().map_err(|e| cv_err(&path, e))? {
                        return Err(RecordError::Writer {
                            path,
                            detail: "OpenCV's FFmpeg writer cannot open FFV1 in .avi".into(),
                        });
                    }
                    video = Some(w);
                }
                let w = video.as_mut().expect("opened above");
                w.write(&mat).map_err(|e| cv_err(&path, e))?;
            }
        }
        let ns = t0.elapsed().as_nanos() as u64;
        stats.frames += 1;
        stats.ns_sum += ns;
        stats.ns_max = stats.ns_max.max(ns);
        let _ = spare.try_send(job.pixels);
    }
    if let Some(mut w) = video {
        // Writes the index: without it the .avi is not seekable.
        w.release().map_err(|e| RecordError::Writer {
            path: dir.join(AVI_FILE),
            detail: format!("OpenCV: {e}"),
        })?;
    }
    Ok(stats)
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
        if [FRAMES_CSV, COMMANDS_CSV, STATS_CSV, AVI_FILE].contains(&name.as_str())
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
        if !crate::compare::answers_command(r) {
            return;
        }
        let _ = writeln!(
            self.line,
            "{},{},{},{}",
            r.frame_seq, r.command_seq, r.action, r.outcome
        );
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
    let mut commands = 0;

    let csv_path = opts.out.join(FRAMES_CSV);
    let mut csv = File::create(&csv_path).map_err(|e| RecordError::Io(csv_path.clone(), e))?;
    writeln!(csv, "{CSV_HEADER}").map_err(|e| RecordError::Io(csv_path.clone(), e))?;
    let (job_tx, job_rx) = mpsc::sync_channel::<Job>(opts.queue.max(1));
    let (spare_tx, spare_rx) = mpsc::sync_channel::<Vec<u8>>(opts.queue.max(1) + 2);
    let writer: JoinHandle<Result<EncodeStats, RecordError>> = {
        let (dir, format, fps, level) = (opts.out.clone(), opts.format, opts.fps, opts.png_level);
        std::thread::Builder::new()
            .name("pushq-record-writer".into())
            .spawn(move || writer_thread(dir, format, fps, level, job_rx, spare_tx))
            .map_err(|e| RecordError::Io(opts.out.clone(), e))?
    };
    let mut job_tx = Some(job_tx);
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
        "recording pushq/frames, pushq/truth, pushq/state, pushq/motor, pushq/stats"
    );
    let mut limit_at: Option<Instant> = None;
    let mut stalled = false;

    let on_frame = |rec: &mut Recorder, tx: &SyncSender<Job>| -> Result<(), RecordError> {
        let Some(frame) = frames.latest()? else {
            return Ok(());
        };
        let h = *frame.header();
        if let Some(last) = rec.last_seq
            && h.seq > last + 1
        {
            rec.missed += h.seq - last - 1;
            tracing::debug!(from = last + 1, to = h.seq - 1, "frames missed");
        }
        rec.last_seq = Some(h.seq);
        rec.newest = rec.newest.max(h.seq);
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
        let mut pixels = spare_rx.try_recv().unwrap_or_default();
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
        match tx.try_send(job) {
            Ok(()) => {
                rec.entry(h.seq).index = Some(rec.next_index);
                rec.next_index += 1;
            }
            Err(TrySendError::Full(_)) => {
                rec.dropped += 1;
                tracing::warn!(seq = h.seq, "encoder queue full: frame not recorded");
            }
            // The writer stopped: its error is reported at join.
            Err(TrySendError::Disconnected(_)) => {
                return Err(RecordError::Writer {
                    path: opts.out.clone(),
                    detail: "writer stopped".into(),
                });
            }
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
            match (&job_tx, limit_at) {
                (Some(tx), None) => on_frame(&mut rec, tx)?,
                // Past the limit: consume the wake-up, keep no frame.
                _ => drop(frames.latest()?),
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
            job_tx = None;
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
    drop(job_tx);
    let flushed = rec.flush(true);
    let encoded = writer.join().unwrap_or_else(|_| {
        Err(RecordError::Writer {
            path: opts.out.clone(),
            detail: "writer thread panicked".into(),
        })
    });
    let end = match result {
        // The writer's own error says more than "writer stopped".
        Err(e) => return Err(encoded.err().unwrap_or(e)),
        Ok(end) => end,
    };
    let encoded = encoded?;
    flushed?;
    commands_csv.finish()?;
    stats_csv.finish()?;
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
        mean_encode_ns: encoded.ns_sum.checked_div(encoded.frames).unwrap_or(0),
        max_encode_ns: encoded.ns_max,
        stop,
    })
}
