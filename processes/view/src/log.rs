//! The logging side: turns the queued events into Rerun entities on the `frame`
//! timeline (a frame's `seq`, which every message caused by it carries), and the policy
//! thread that redraws the learner's table when a new checkpoint lands.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use pushq_latency::Stage;
use pushq_messages::{GroundTruth, LearningStats, MotorReport, TrackedState};
use rerun::datatypes::Rgba32;
use rerun::{
    Arrows2D, Color, Image, LineStrips2D, Points2D, RecordingStream, RecordingStreamResult,
    Scalars, TextLog,
};

use crate::ViewOptions;
use pushq_learning::policy::{self, Policy};

/// The timeline every entity is logged on.
pub const TIMELINE: &str = "frame";

const BALL: Color = Color(Rgba32::from_rgb(60, 220, 60));
const FLAGGED: Color = Color(Rgba32::from_rgb(255, 60, 60));
const TOOL: Color = Color(Rgba32::from_rgb(255, 200, 0));
const TRUTH: Color = Color(Rgba32::from_rgb(80, 160, 255));
const ACTION: Color = Color(Rgba32::from_rgb(255, 0, 255));

/// One thing the subscribing loop saw, owned, for the logging thread.
#[derive(Debug)]
pub enum Event {
    /// Pixels already shrunk to `width` × `height` (Grey8).
    Frame {
        seq: u64,
        width: u32,
        height: u32,
        pixels: Vec<u8>,
    },
    State(Box<TrackedState>),
    Truth(Box<GroundTruth>),
    Report(MotorReport),
    Stats(LearningStats),
    /// Once a second, at the newest frame seen.
    Rates {
        seq: u64,
        frames_per_s: f64,
        dropped: u64,
        missed: u64,
    },
}

/// The logging thread's state: what it needs to draw across messages.
pub struct Logger {
    rec: RecordingStream,
    /// Image pixels per frame pixel (1 / downscale).
    scale: f32,
    arrow_px: f32,
    trail: VecDeque<[f32; 2]>,
    trail_len: usize,
    /// The tool of the newest state, where the action arrow starts.
    tool: Option<[f32; 2]>,
    /// The frame the newest message belonged to: stats and rates have none of their own.
    seq: u64,
}

impl Logger {
    pub fn new(rec: RecordingStream, opts: &ViewOptions) -> Logger {
        Logger {
            rec,
            scale: 1.0 / opts.downscale.max(1) as f32,
            arrow_px: opts.arrow_px,
            trail: VecDeque::with_capacity(opts.trail + 1),
            trail_len: opts.trail,
            tool: None,
            seq: 0,
        }
    }

    fn at(&mut self, seq: u64) {
        self.seq = self.seq.max(seq);
        self.rec.set_time_sequence(TIMELINE, seq as i64);
    }

    fn px(&self, p: [f64; 2]) -> [f32; 2] {
        [p[0] as f32 * self.scale, p[1] as f32 * self.scale]
    }

    fn scalar(&self, path: &str, v: f64) -> RecordingStreamResult<()> {
        if v.is_finite() {
            self.rec.log(path, &Scalars::single(v))?;
        }
        Ok(())
    }

    pub fn handle(&mut self, event: Event) -> RecordingStreamResult<()> {
        match event {
            Event::Frame {
                seq,
                width,
                height,
                pixels,
            } => {
                self.at(seq);
                self.rec
                    .log("camera/image", &Image::from_l8(pixels, [width, height]))?;
            }
            Event::State(st) => self.state(&st)?,
            Event::Truth(t) => {
                self.at(t.frame_seq);
                let balls: Vec<[f32; 2]> = t.balls_px().iter().map(|&p| self.px(p)).collect();
                self.rec.log(
                    "camera/truth/balls",
                    &Points2D::new(balls).with_colors([TRUTH]).with_radii([2.0]),
                )?;
                self.rec.log(
                    "camera/truth/tool",
                    &Points2D::new([self.px(t.tool_px)])
                        .with_colors([TRUTH])
                        .with_radii([3.0]),
                )?;
            }
            Event::Report(r) => {
                self.at(r.frame_seq);
                self.action(&r)?;
                for stage in Stage::ALL {
                    if let Some(d) = stage.span(&r.stamps) {
                        self.scalar(
                            &format!("latency/{}_ms", stage.name()),
                            d.as_secs_f64() * 1e3,
                        )?;
                    }
                }
            }
            Event::Stats(st) => {
                let seq = self.seq;
                self.at(seq);
                self.scalar("learning/avg_reward", st.avg_reward)?;
                self.scalar("learning/epsilon", st.epsilon)?;
                self.scalar("learning/steps", st.steps as f64)?;
            }
            Event::Rates {
                seq,
                frames_per_s,
                dropped,
                missed,
            } => {
                self.at(seq);
                self.scalar("view/frames_per_s", frames_per_s)?;
                self.scalar("view/dropped", dropped as f64)?;
                self.scalar("view/missed_frames", missed as f64)?;
            }
        }
        Ok(())
    }

    /// The action arrow at the tool: the learner's chosen action, which the report
    /// carries from its command (the view does not subscribe to `pushq/command`).
    fn action(&mut self, r: &MotorReport) -> RecordingStreamResult<()> {
        let Some(origin) = self.tool else {
            return Ok(());
        };
        let Ok(action) = r.action() else {
            // An invalid action byte: the motor skipped it, nothing to draw.
            return Ok(());
        };
        let (vector, label) = match action {
            Some(a) => {
                let d = a.direction().normalize() * f64::from(self.arrow_px * self.scale);
                ([d.x as f32, d.y as f32], a.name())
            }
            None => ([0.0, 0.0], "stop"),
        };
        self.rec.log(
            "camera/action",
            &Arrows2D::from_vectors([vector])
                .with_origins([origin])
                .with_labels([label])
                .with_colors([ACTION])
                .with_radii([2.0]),
        )
    }

    fn state(&mut self, st: &TrackedState) -> RecordingStreamResult<()> {
        self.at(st.frame_seq);
        let balls = st.balls();
        let colours = balls
            .iter()
            .map(|b| if b.flags != 0 { FLAGGED } else { BALL });
        self.rec.log(
            "camera/balls",
            &Points2D::new(balls.iter().map(|b| self.px(b.px)))
                .with_labels(balls.iter().map(|b| b.id.to_string()))
                .with_colors(colours)
                .with_radii([4.0])
                .with_show_labels(true),
        )?;
        self.tool = st.tool().map(|t| self.px(t.px));
        if let Some(tool) = self.tool {
            self.trail.push_back(tool);
            if self.trail.len() > self.trail_len {
                self.trail.pop_front();
            }
            self.rec.log(
                "camera/tool",
                &Points2D::new([tool])
                    .with_labels(["tool"])
                    .with_colors([TOOL])
                    .with_radii([6.0]),
            )?;
            self.rec.log(
                "camera/trail",
                &LineStrips2D::new([self.trail.iter().copied().collect::<Vec<_>>()])
                    .with_colors([TOOL])
                    .with_radii([1.0]),
            )?;
        } else {
            self.rec.log("camera/tool", &rerun::Clear::flat())?;
        }
        let bit = |b: u32| f64::from(u8::from(st.flags & b != 0));
        self.scalar("tracking/balls", f64::from(st.ball_count))?;
        self.scalar("tracking/tool_found", bit(TrackedState::TOOL_FOUND))?;
        self.scalar("tracking/merged", bit(TrackedState::BALLS_MERGED))?;
        self.scalar("tracking/lost", bit(TrackedState::BALL_LOST))?;
        Ok(())
    }
}

/// Checks `dir`'s table every `every` and logs its policy when its checksum changed, at
/// the newest frame; returns how many it logged once `stop` is set.
pub fn policy_loop(
    rec: &RecordingStream,
    dir: &Path,
    every: Duration,
    radius: i32,
    seq: &AtomicU64,
    stop: &AtomicBool,
) -> u64 {
    let mut shown: Option<String> = None;
    let mut logged = 0;
    let mut next = Instant::now();
    let mut warned = false;
    while !stop.load(Ordering::Relaxed) {
        if Instant::now() < next {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        next = Instant::now() + every;
        let Some(sum) = policy::checksum(dir) else {
            continue;
        };
        if shown.as_ref() == Some(&sum) {
            continue;
        }
        match policy::load(dir, radius) {
            Ok(p) => {
                rec.set_time_sequence(TIMELINE, seq.load(Ordering::Relaxed) as i64);
                match log_policy(rec, &p, radius) {
                    Ok(()) => logged += 1,
                    Err(e) => tracing::warn!("rerun: policy: {e}"),
                }
                shown = Some(sum);
            }
            // A checkpoint being written shows a checksum mismatch: try again next time.
            Err(e) if !warned => {
                tracing::warn!("policy not drawn: {e}");
                warned = true;
            }
            Err(_) => {}
        }
    }
    logged
}

fn log_policy(rec: &RecordingStream, p: &Policy, radius: i32) -> RecordingStreamResult<()> {
    rec.log(
        "policy/value_map",
        &Image::from_rgb24(p.value_rgb(), [p.width, p.height]),
    )?;
    // The greedy field in its own space: cell (dx, dy) is centred at (dx, dy).
    let (origins, vectors): (Vec<[f32; 2]>, Vec<[f32; 2]>) = p
        .field
        .iter()
        .map(|g| {
            let d = g.action.direction().normalize() * 0.8;
            (
                [
                    g.dx as f32 - d.x as f32 / 2.0,
                    g.dy as f32 - d.y as f32 / 2.0,
                ],
                [d.x as f32, d.y as f32],
            )
        })
        .unzip();
    rec.log(
        "greedy_field/actions",
        &Arrows2D::from_vectors(vectors)
            .with_origins(origins)
            .with_colors([ACTION])
            .with_radii([0.06]),
    )?;
    let r = radius as f32;
    rec.log(
        "greedy_field/tool",
        &Points2D::new([[0.0, 0.0]])
            .with_labels(["tool"])
            .with_colors([TOOL])
            .with_radii([0.35]),
    )?;
    rec.log(
        "greedy_field/bounds",
        &LineStrips2D::new([[
            [-r - 0.5, -r - 0.5],
            [r + 0.5, -r - 0.5],
            [r + 0.5, r + 0.5],
            [-r - 0.5, r + 0.5],
            [-r - 0.5, -r - 0.5],
        ]])
        .with_colors([Color(Rgba32::from_rgb(128, 128, 128))]),
    )?;
    rec.log(
        "policy/table",
        &TextLog::new(format!(
            "table at {} steps, {} greedy cells within {radius} of the tool",
            p.meta.steps,
            p.field.len()
        )),
    )?;
    Ok(())
}
