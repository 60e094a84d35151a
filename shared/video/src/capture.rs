//! `pushq-capture`'s loop: grab from a [`VideoSource`], convert straight into a loaned
//! `pushq/frames` sample, stamp `captured`, publish, exactly as the sim does. Files can be
//! paced at their frame rate, as fast as possible, or in lock-step with the tracker.

use std::time::{Duration, Instant};

use pushq_messages::iceoryx2::prelude::{WaitSet, ipc};
use pushq_messages::{
    Domain, DomainError, FrameHeader, FrameSender, LoopEnd, MessagesError, PixelFormat,
    StateReceiver, Timestamps, monotonic_ns, signal_pending, waitset,
};

use crate::source::{Grabbed, SourceError, SourceSpec, VideoSource};

/// How frames are paced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// One frame every `1/fps` (a file replayed as it was filmed).
    Realtime { fps: f64 },
    /// As fast as frames decode; a live source delivers at its own rate this way.
    Fast,
    /// Frame k+1 goes out once the tracker's state for frame k arrived, so a replay
    /// reaches the tracker whole. Until the first answer, the frame is sent again every
    /// `timeout` (the tracker may not be subscribed yet); afterwards a frame left
    /// unanswered for `timeout` is counted and passed over.
    Lockstep { timeout: Duration },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaptureOptions {
    pub pace: Pace,
    /// At the end of a file, start again (seqs keep counting up).
    pub looping: bool,
    pub format: PixelFormat,
    /// Stop after this many frames (0 = the whole file, or until a signal).
    pub frames: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    EndOfFile,
    FrameLimit,
    /// SIGINT or SIGTERM.
    Signal,
}

/// What a run did, for the exit log and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaptureSummary {
    pub frames: u64,
    pub laps: u64,
    /// Lock-step: frames sent again before the tracker's first answer.
    pub resent: u64,
    /// Lock-step: frames the tracker did not answer within the timeout.
    pub unanswered: u64,
    /// Mean and worst time from the grab's start to the published frame (decode +
    /// conversion into shared memory + send; for a live source also the wait for it).
    pub mean_frame_ns: u64,
    pub max_frame_ns: u64,
    /// Mean time from the end of the grab (`captured`) to the published frame.
    pub mean_publish_ns: u64,
    pub stop: StopReason,
}

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
    #[error("--fps: expected a positive finite rate, got {0}")]
    BadFps(f64),
    #[error("lock-step timeout must be positive")]
    ZeroTimeout,
}

struct Loop<'a> {
    source: VideoSource,
    frames: &'a FrameSender,
    opts: CaptureOptions,
    /// Added to the source's seqs: grows by one lap's span per loop.
    seq_offset: u64,
    /// The source's own seq of its first frame.
    first_raw_seq: Option<u64>,
    /// The frame last published.
    current: Option<Grabbed>,
    current_seq: u64,
    published: u64,
    published_at: Instant,
    laps: u64,
    resent: u64,
    unanswered: u64,
    answered_once: bool,
    frame_ns_sum: u64,
    frame_ns_max: u64,
    publish_ns_sum: u64,
}

impl Loop<'_> {
    fn limit_reached(&self) -> bool {
        self.opts.frames != 0 && self.published >= self.opts.frames
    }

    fn header(&self, seq: u64, captured_ns: u64) -> FrameHeader {
        let bpp = self.opts.format.bytes_per_pixel().unwrap_or(1);
        FrameHeader {
            seq,
            stamps: Timestamps::captured_at(captured_ns),
            width: self.source.width(),
            height: self.source.height(),
            stride: self.source.width() * bpp,
            format: self.opts.format,
        }
    }

    /// Grabs the next frame, reopening the source at the end with `looping`.
    fn grab(&mut self) -> Result<Option<Grabbed>, CaptureError> {
        if let Some(g) = self.source.grab()? {
            return Ok(Some(g));
        }
        if !self.opts.looping || self.current.is_none() {
            return Ok(None);
        }
        let spec: SourceSpec = self.source.spec().clone();
        self.source = VideoSource::open(&spec)?;
        // The next lap's first frame follows the last one: seqs never repeat.
        self.seq_offset = self.current_seq + 1 - self.first_raw_seq.unwrap_or(0);
        self.laps += 1;
        tracing::debug!(lap = self.laps, "source reopened for the next lap");
        Ok(self.source.grab()?)
    }

    /// Publishes the next frame; `false` at the end of the source.
    fn publish_next(&mut self) -> Result<bool, CaptureError> {
        let start = monotonic_ns();
        let Some(g) = self.grab()? else {
            return Ok(false);
        };
        let seq = g.seq + self.seq_offset;
        self.first_raw_seq.get_or_insert(g.seq);
        let mut loan = self.frames.loan_frame(self.header(seq, g.captured_ns))?;
        self.source
            .convert_into(self.opts.format, loan.pixels_mut())?;
        loan.send()?;
        let sent = monotonic_ns();
        let ns = sent.saturating_sub(start);
        self.publish_ns_sum += sent.saturating_sub(g.captured_ns);
        self.frame_ns_sum += ns;
        self.frame_ns_max = self.frame_ns_max.max(ns);
        tracing::debug!(
            seq,
            index = g.index,
            frame_us = ns / 1000,
            "frame published"
        );
        self.current = Some(g);
        self.current_seq = seq;
        self.published += 1;
        self.published_at = Instant::now();
        Ok(true)
    }

    /// Sends the current frame once more (lock-step, before the tracker answered).
    fn resend(&mut self) -> Result<(), CaptureError> {
        let mut loan = self
            .frames
            .loan_frame(self.header(self.current_seq, monotonic_ns()))?;
        self.source
            .convert_into(self.opts.format, loan.pixels_mut())?;
        loan.send()?;
        self.resent += 1;
        self.published_at = Instant::now();
        Ok(())
    }

    fn summary(&self, stop: StopReason) -> CaptureSummary {
        CaptureSummary {
            frames: self.published,
            laps: self.laps,
            resent: self.resent,
            unanswered: self.unanswered,
            mean_frame_ns: self.frame_ns_sum.checked_div(self.published).unwrap_or(0),
            max_frame_ns: self.frame_ns_max,
            mean_publish_ns: self.publish_ns_sum.checked_div(self.published).unwrap_or(0),
            stop,
        }
    }
}

impl Loop<'_> {
    /// The next frame, unless the frame limit is reached (then `ended` says so): whether
    /// the loop goes on.
    fn advance(&mut self, ended: &mut StopReason) -> Result<bool, CaptureError> {
        if self.limit_reached() {
            *ended = StopReason::FrameLimit;
            return Ok(false);
        }
        self.publish_next()
    }
}

/// An early SIGINT must stop the loop cleanly, before the first frame.
fn early_stop(ws: &WaitSet<ipc::Service>) -> Option<StopReason> {
    signal_pending(ws).then_some(StopReason::Signal)
}

/// The stop of a loop that [`pushq_messages::run`] ended; `ended` is what a step's own
/// stop meant (end of file or frame limit).
fn stop_of(end: LoopEnd, ended: StopReason) -> StopReason {
    match end {
        LoopEnd::Signal => StopReason::Signal,
        LoopEnd::Stopped => ended,
    }
}

/// Publishes `source`'s frames on `pushq/frames` in `domain` until the end of the file,
/// the frame limit or a termination signal.
pub fn run(
    domain: &Domain,
    source: VideoSource,
    opts: &CaptureOptions,
) -> Result<CaptureSummary, CaptureError> {
    match opts.pace {
        Pace::Realtime { fps } if !(fps.is_finite() && fps > 0.0) => {
            return Err(CaptureError::BadFps(fps));
        }
        Pace::Lockstep { timeout } if timeout.is_zero() => return Err(CaptureError::ZeroTimeout),
        _ => {}
    }
    let node = domain.node("pushq-capture")?;
    let frames = FrameSender::new(&node, source.frame_bytes(opts.format)?)?;
    let states = match opts.pace {
        Pace::Lockstep { .. } => Some(StateReceiver::new(&node)?),
        _ => None,
    };
    let ws = waitset()?;
    let mut lp = Loop {
        source,
        frames: &frames,
        opts: *opts,
        seq_offset: 0,
        first_raw_seq: None,
        current: None,
        current_seq: 0,
        published: 0,
        published_at: Instant::now(),
        laps: 0,
        resent: 0,
        unanswered: 0,
        answered_once: false,
        frame_ns_sum: 0,
        frame_ns_max: 0,
        publish_ns_sum: 0,
    };
    let mut ended = StopReason::EndOfFile;

    match (opts.pace, &states) {
        (Pace::Lockstep { timeout }, Some(states)) => {
            let guard = states.attach_deadline(&ws, timeout)?;
            if let Some(stop) = early_stop(&ws) {
                return Ok(lp.summary(stop));
            }
            if !lp.publish_next()? {
                return Ok(lp.summary(StopReason::EndOfFile));
            }
            let end = pushq_messages::run(&ws, |id| -> Result<bool, CaptureError> {
                let mut answered = false;
                if id.has_event_from(&guard) {
                    let awaited = lp.current_seq;
                    states.drain(|s| answered |= s.frame_seq == awaited)?;
                }
                if !answered {
                    if lp.published_at.elapsed() < timeout {
                        return Ok(true);
                    }
                    if !lp.answered_once {
                        lp.resend()?;
                        return Ok(true);
                    }
                    lp.unanswered += 1;
                    tracing::warn!(
                        seq = lp.current_seq,
                        ?timeout,
                        "no tracked state for the frame in time; going on"
                    );
                }
                lp.answered_once |= answered;
                lp.advance(&mut ended)
            })?;
            Ok(lp.summary(stop_of(end, ended)))
        }
        (Pace::Realtime { fps }, _) => {
            let tick = ws
                .attach_interval(Duration::from_secs_f64(1.0 / fps))
                .map_err(|e| MessagesError::WaitSet(format!("attach interval: {e:?}")))?;
            if let Some(stop) = early_stop(&ws) {
                return Ok(lp.summary(stop));
            }
            if !lp.publish_next()? {
                return Ok(lp.summary(StopReason::EndOfFile));
            }
            let end = pushq_messages::run(&ws, |id| -> Result<bool, CaptureError> {
                if !id.has_event_from(&tick) {
                    return Ok(true);
                }
                lp.advance(&mut ended)
            })?;
            Ok(lp.summary(stop_of(end, ended)))
        }
        _ => {
            // Fast, or a live source that blocks in grab until its next frame: the
            // WaitSet is polled between frames only for the termination signals (it needs
            // an attachment to wait on at all: an interval that never fires in practice).
            let _idle = ws
                .attach_interval(Duration::from_secs(3600))
                .map_err(|e| MessagesError::WaitSet(format!("attach interval: {e:?}")))?;
            loop {
                if signal_pending(&ws) {
                    return Ok(lp.summary(StopReason::Signal));
                }
                if lp.limit_reached() {
                    return Ok(lp.summary(StopReason::FrameLimit));
                }
                if !lp.publish_next()? {
                    return Ok(lp.summary(StopReason::EndOfFile));
                }
            }
        }
    }
}
