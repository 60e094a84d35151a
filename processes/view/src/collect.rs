//! The subscribing side: one WaitSet loop that drains every service but `pushq/command`
//! (whose queue never overwrites, so a stalled subscriber would make the learner's sends
//! fail) and copies what it logs into a bounded queue for the logging thread, never
//! waiting on it. A full queue drops the event and counts it.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, TrySendError};
use std::time::{Duration, Instant};

use pushq_messages::{
    Domain, Frame, FrameReceiver, LoopEnd, MotorReportReceiver, StateReceiver, StatsReceiver,
    TruthReceiver, waitset,
};

use crate::ViewError;
use crate::ViewOptions;
use crate::log::{Event, Logger};

/// What one [`run`] saw and logged.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ViewSummary {
    /// Frames received (every one counts, logged or not; at most one per poll).
    pub frames: u64,
    /// Frames the pipeline published that this view never received (gaps in `seq`).
    pub missed: u64,
    /// Images queued for logging (every `image_every`-th logged frame).
    pub images: u64,
    /// States, motor reports, stats and truths received.
    pub messages: u64,
    /// Events dropped because the logging thread was behind.
    pub dropped: u64,
    /// Policy pictures logged.
    pub policies: u64,
    pub stop: Option<LoopEnd>,
}

/// Subscribes to every service of `domain` (but `pushq/command`) and logs to `rec` until SIGINT / SIGTERM or
/// `opts.duration`; then flushes `rec`.
pub fn run(
    domain: &Domain,
    rec: rerun::RecordingStream,
    opts: &ViewOptions,
) -> Result<ViewSummary, ViewError> {
    let node = domain.node("pushq-view")?;
    let frames = FrameReceiver::new(&node)?;
    let states = StateReceiver::new(&node)?;
    let reports = MotorReportReceiver::new(&node)?;
    let stats = StatsReceiver::new(&node)?;
    let truths = TruthReceiver::new(&node)?;
    let ws = waitset()?;
    // One wake-up every POLL drains everything, as the profiler does: waking per message
    // would cost the machine thousands of wake-ups a second in a lock-step loop.
    let tick = ws
        .attach_interval(POLL)
        .map_err(|e| pushq_messages::MessagesError::WaitSet(format!("attach interval: {e:?}")))?;

    let latest_seq = Arc::new(AtomicU64::new(0));
    let (tx, rx) = mpsc::sync_channel::<Event>(opts.queue.max(1));
    let mut logger = Logger::new(rec.clone(), opts);
    let log_thread = std::thread::Builder::new()
        .name("rerun-log".into())
        .spawn(move || -> Result<(), String> {
            for event in rx {
                logger.handle(event).map_err(|e| e.to_string())?;
            }
            Ok(())
        })
        .map_err(|e| ViewError::Logger(e.to_string()))?;
    let stop_policy = Arc::new(AtomicBool::new(false));
    let policy_thread = opts.table.clone().map(|dir| {
        let (rec, seq, stop) = (rec.clone(), latest_seq.clone(), stop_policy.clone());
        let (every, radius) = (opts.policy_every, opts.policy_radius);
        std::thread::spawn(move || crate::log::policy_loop(&rec, &dir, every, radius, &seq, &stop))
    });

    let mut s = ViewSummary::default();
    let mut last_seq: Option<u64> = None;
    let start = Instant::now();
    let mut window = (Instant::now(), 0u64);
    let mut chosen = Chosen::new(opts.max_rate);
    let mut alive = true;
    // False once the logging thread has ended (it failed; its error is returned below).
    let send = |s: &mut ViewSummary, event: Event| match tx.try_send(event) {
        Ok(()) => true,
        Err(TrySendError::Full(_)) => {
            s.dropped += 1;
            true
        }
        Err(TrySendError::Disconnected(_)) => false,
    };

    let result = pushq_messages::run(&ws, |id| -> Result<bool, ViewError> {
        if !id.has_event_from(&tick) {
            return Ok(true);
        }
        let mut events = Vec::new();
        if let Some(frame) = frames.latest()? {
            let seq = frame.header().seq;
            if let Some(prev) = last_seq {
                s.missed += seq.saturating_sub(prev + 1);
            }
            last_seq = Some(seq);
            latest_seq.store(seq, Ordering::Relaxed);
            s.frames += 1;
            window.1 += 1;
            if let Some(n) = chosen.choose(seq)
                && n % opts.image_every.max(1) == 0
            {
                s.images += 1;
                events.push(image_event(&frame, opts.downscale.max(1)));
            }
        }
        s.messages += states.drain(|m| {
            if chosen.has(m.frame_seq) {
                events.push(Event::State(Box::new(*m)));
            }
        })? as u64;
        s.messages += truths.drain(|m| {
            if chosen.has(m.frame_seq) {
                events.push(Event::Truth(Box::new(*m)));
            }
        })? as u64;
        s.messages += reports.drain(|m| {
            if chosen.has(m.frame_seq) {
                events.push(Event::Report(*m));
            }
        })? as u64;
        s.messages += stats.drain(|m| events.push(Event::Stats(*m)))? as u64;
        if window.0.elapsed() >= Duration::from_secs(1) {
            let elapsed = window.0.elapsed().as_secs_f64();
            events.push(Event::Rates {
                seq: last_seq.unwrap_or(0),
                frames_per_s: window.1 as f64 / elapsed,
                dropped: s.dropped,
                missed: s.missed,
            });
            window = (Instant::now(), 0);
        }
        for e in events {
            alive &= send(&mut s, e);
        }
        Ok(alive && opts.duration.is_none_or(|d| start.elapsed() < d))
    });
    drop(tx);
    stop_policy.store(true, Ordering::Relaxed);
    let logged = log_thread
        .join()
        .map_err(|_| ViewError::Logger("panicked".into()))?;
    if let Some(t) = policy_thread {
        s.policies = t
            .join()
            .map_err(|_| ViewError::Logger("policy thread panicked".into()))?;
    }
    s.stop = Some(result?);
    logged.map_err(ViewError::Rerun)?;
    rec.flush_blocking()
        .map_err(|e| ViewError::Rerun(e.to_string()))?;
    Ok(s)
}

/// How often the loop drains every service: the queues hold 16 states, 64 reports and
/// 4 truths, so even 3,000 frames/s lose no message of a frame that is logged.
const POLL: Duration = Duration::from_millis(2);

/// The frames logged: at most `max_rate` a second (every frame at camera pace; a
/// sample of a lock-step loop, whose thousands of frames/s no viewer could take), with
/// their state, truth and motor report. Remembers the last few chosen `seq`s.
struct Chosen {
    period: Duration,
    last: Option<Instant>,
    recent: VecDeque<u64>,
    count: u64,
}

impl Chosen {
    fn new(max_rate: f64) -> Chosen {
        Chosen {
            period: Duration::from_secs_f64(1.0 / max_rate.max(0.1)),
            last: None,
            recent: VecDeque::with_capacity(9),
            count: 0,
        }
    }

    /// Chooses frame `seq` if the rate allows; returns its number among those chosen.
    fn choose(&mut self, seq: u64) -> Option<u64> {
        let now = Instant::now();
        // A little slack: a frame arriving a bit early at exactly max_rate still counts.
        if self
            .last
            .is_some_and(|t| now - t < self.period.mul_f64(0.8))
        {
            return None;
        }
        self.last = Some(now);
        if self.recent.len() == 8 {
            self.recent.pop_front();
        }
        self.recent.push_back(seq);
        self.count += 1;
        Some(self.count - 1)
    }

    fn has(&self, seq: u64) -> bool {
        self.recent.contains(&seq)
    }
}

/// The frame's pixels, shrunk by `k` (mean of each k×k block), as one owned event.
fn image_event(frame: &Frame, k: u32) -> Event {
    let h = frame.header();
    let (w, rows) = (h.width / k, h.height / k);
    let mut pixels = Vec::with_capacity((w * rows) as usize);
    if k == 1 {
        for y in 0..h.height {
            pixels.extend_from_slice(&frame.row(y)[..h.width as usize]);
        }
    } else {
        let mut sums = vec![0u32; w as usize];
        for by in 0..rows {
            sums.iter_mut().for_each(|v| *v = 0);
            for y in by * k..(by + 1) * k {
                let row = frame.row(y);
                for (x, sum) in sums.iter_mut().enumerate() {
                    let start = x * k as usize;
                    *sum += row[start..start + k as usize]
                        .iter()
                        .map(|&p| p as u32)
                        .sum::<u32>();
                }
            }
            let n = k * k;
            pixels.extend(sums.iter().map(|&v| (v / n) as u8));
        }
    }
    Event::Frame {
        seq: h.seq,
        width: w,
        height: rows,
        pixels,
    }
}
