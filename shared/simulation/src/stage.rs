//! The sim's stage: how the magnet gets where a command sends it. [`StageModel::Instant`]
//! moves it a whole step at once (the paper's model, and lock-step's); the GRBL model
//! runs GRBL's planner (feed, acceleration, junction blending, a reversal from rest) in
//! real time, so frames catch the magnet midway and commands meet a moving stage; the
//! GRBL-pty model follows a simulated GRBL controller that the real pushq-motor drives.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use pushq_grbl_sim::motion::{DT, Planner};
use pushq_grbl_sim::settings::Settings;
use pushq_grbl_sim::{GrblSim, SimOptions};
use pushq_world::Point;

/// How the simulated stage moves.
#[derive(Clone, Debug, PartialEq)]
pub enum StageModel {
    /// A command's whole step happens when it arrives.
    Instant,
    /// GRBL's motion in real time, at `feed_mm_min` capped by the settings' rates.
    Grbl {
        settings: Settings,
        feed_mm_min: f64,
    },
    /// The magnet follows a GRBL 1.1 controller simulated on a pseudo-terminal (linked
    /// at `link`), which pushq-motor drives: the whole hardware path, in simulation.
    /// Machine (0, 0) is the plane's centre, machine X = plane x, machine Y = −plane y
    /// (pushq-motor's default `--axes x,-y`).
    GrblPty { link: PathBuf, settings: Settings },
}

impl StageModel {
    /// GRBL's planner holds 16 blocks, one always free (`BLOCK_BUFFER_SIZE - 1`).
    pub const PLANNER_BLOCKS: usize = 15;

    /// GRBL 1.1h's stock settings with docs/hardware.md's recommendation for the default
    /// step at 25 frames/s: `$110/$111 = 6000` mm/min, `$120/$121 = 10000` mm/s², `$10 = 3`
    /// (machine positions and `Bf:` in status reports), `$1 = 255` (no idle delay).
    pub fn recommended_settings() -> Settings {
        Settings::stock()
            .with(110, 6000.0)
            .with(111, 6000.0)
            .with(120, 10000.0)
            .with(121, 10000.0)
            .with(10, 3.0)
            .with(1, 255.0)
    }

    /// The recommended settings with `$N=V` changes (`--stage-set 120=1500`, as the sim
    /// and `pushq-calibrate world` take them), each checked as GRBL 1.1h checks it.
    pub fn recommended_settings_with(changes: &[String]) -> Result<Settings, StageSetError> {
        let mut settings = Self::recommended_settings();
        for spec in changes {
            let parsed = spec.split_once('=').and_then(|(n, v)| {
                Some((n.trim().parse::<u32>().ok()?, v.trim().parse::<f64>().ok()?))
            });
            let Some((n, v)) = parsed.filter(|(_, v)| v.is_finite()) else {
                return Err(StageSetError::Malformed(spec.clone()));
            };
            settings
                .store(n, v)
                .map_err(|code| StageSetError::Refused(spec.clone(), n, v, code))?;
        }
        Ok(settings)
    }
}

/// A `--stage-set` change that is not `N=V` or that GRBL 1.1h refuses.
#[derive(Debug, thiserror::Error)]
pub enum StageSetError {
    #[error("--stage-set {0:?}: expected N=V, e.g. 120=1500")]
    Malformed(String),
    #[error("--stage-set {0:?}: GRBL 1.1h refuses ${1}={2} (error:{3})")]
    Refused(String, u32, f64, u32),
}

/// GRBL's motion of the magnet in plane coordinates (mm, x right, y down), integrated
/// in the planner's 1 ms steps up to the time asked for.
#[derive(Debug)]
pub struct GrblMotion<T> {
    planner: Planner,
    settings: Settings,
    feed_mm_min: f64,
    /// Where the last planned block ends.
    planned_end: [f64; 3],
    /// CLOCK_MONOTONIC ns the motion has been integrated to.
    now_ns: u64,
    /// The token (the command) of each command whose motion has not ended, with the
    /// planner's [`Planner::blocks_done`] count at which it has, in the planner's order.
    in_flight: VecDeque<(T, u64)>,
    /// The `blocks_done` count the last planned block ends at.
    last_block: u64,
    /// The stop under way.
    stopping: Option<T>,
}

/// A command's motion ended at `at_ns` (CLOCK_MONOTONIC).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Completion<T> {
    pub token: T,
    pub at_ns: u64,
}

/// What [`GrblMotion::advance_to`] saw happen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event<T> {
    /// A planned command's block finished.
    Ended(Completion<T>),
    /// A stop brought the stage to rest.
    Stopped(Completion<T>),
}

/// Why a move was not planned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    /// The planner holds its maximum of blocks (the count).
    Busy(usize),
}

const DT_NS: u64 = (DT * 1e9) as u64;

impl<T: Copy> GrblMotion<T> {
    pub fn new(settings: Settings, feed_mm_min: f64, start: Point, now_ns: u64) -> Self {
        let mut planner = Planner::new(StageModel::PLANNER_BLOCKS);
        planner.pos = [start.x, start.y, 0.0];
        GrblMotion {
            planner,
            settings,
            feed_mm_min,
            planned_end: [start.x, start.y, 0.0],
            now_ns,
            in_flight: VecDeque::new(),
            last_block: 0,
            stopping: None,
        }
    }

    /// The magnet's position at the time integrated to.
    pub fn position(&self) -> Point {
        Point::new(self.planner.pos[0], self.planner.pos[1])
    }

    pub fn is_moving(&self) -> bool {
        self.planner.is_moving()
    }

    /// Commands whose motion has not ended.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Decelerates to rest along the path (GRBL's feed hold, then the jog cancel that
    /// flushes the planner): [`Event::Stopped`] comes when the stage is at rest, and the
    /// planned commands never complete.
    pub fn stop(&mut self, token: T) {
        self.planner.hold();
        self.stopping = Some(token);
    }

    /// A stop is under way: nothing more is planned until it ends.
    pub fn is_stopping(&self) -> bool {
        self.stopping.is_some()
    }

    /// Plans a line to `target` for `token`. A zero-length line (a jog into the travel
    /// limit) plans nothing: it completes at once, as GRBL answers it `ok` and moves not.
    pub fn push(&mut self, target: Point, token: T) -> Result<Option<Completion<T>>, Refused> {
        if self.planner.is_full() || self.stopping.is_some() {
            return Err(Refused::Busy(self.planner.len()));
        }
        let target = [target.x, target.y, 0.0];
        let before = self.planner.len();
        self.planner
            .push(self.planned_end, target, self.feed_mm_min, &self.settings);
        if self.planner.len() == before {
            return Ok(Some(Completion {
                token,
                at_ns: self.now_ns,
            }));
        }
        self.planned_end = target;
        self.last_block += 1;
        self.in_flight.push_back((token, self.last_block));
        Ok(None)
    }

    /// Where the last planned motion ends (the magnet's rest position if nothing more
    /// comes).
    pub fn planned_end(&self) -> Point {
        Point::new(self.planned_end[0], self.planned_end[1])
    }

    /// Integrates the motion up to `t_ns`, calling `seen` for every command whose
    /// block finished on the way and for a stop that came to rest, stamped with the end
    /// of the 1 ms step it happened in.
    pub fn advance_to(&mut self, t_ns: u64, mut seen: impl FnMut(Event<T>)) {
        loop {
            if let Some(token) = self.stopping
                && (self.planner.hold_complete() || self.planner.is_idle())
            {
                self.planner.clear();
                self.in_flight.clear();
                self.stopping = None;
                self.planned_end = self.planner.pos;
                self.last_block = self.planner.blocks_done();
                seen(Event::Stopped(Completion {
                    token,
                    at_ns: self.now_ns,
                }));
            }
            if self.in_flight.is_empty() {
                // At rest nothing changes: jump (the planner integrates nothing when empty).
                self.now_ns = self.now_ns.max(t_ns);
                return;
            }
            if self.now_ns + DT_NS > t_ns {
                return;
            }
            self.planner.step();
            self.now_ns += DT_NS;
            // A block leaves the planner when its last segment is prepared (GRBL's
            // segment buffer), up to 50 ms before that segment has run.
            while let Some(&(token, ends_at)) = self.in_flight.front() {
                if self.planner.blocks_done() < ends_at {
                    break;
                }
                self.in_flight.pop_front();
                seen(Event::Ended(Completion {
                    token,
                    at_ns: self.now_ns,
                }));
            }
        }
    }
}

/// A GRBL controller simulated on a pseudo-terminal, linked at a fixed path for
/// pushq-motor's `--port`; the magnet is wherever its machine position says.
pub struct FollowedGrbl {
    grbl: GrblSim,
    link: PathBuf,
    /// The plane position of machine (0, 0).
    origin: Point,
}

/// Why the followed controller could not start.
#[derive(Debug, thiserror::Error)]
pub enum FollowError {
    #[error("{0}")]
    Start(#[from] pushq_grbl_sim::SimError),
    #[error(
        "--grbl-link {0}: exists and is not a link to a pseudo-terminal; remove it or choose another path"
    )]
    NotALink(PathBuf),
    #[error("--grbl-link {path}: {source}")]
    Link {
        path: PathBuf,
        source: std::io::Error,
    },
}

impl FollowedGrbl {
    /// Starts the controller at `settings` and links its pty at `link` (replacing an
    /// old link left by an earlier run).
    pub fn start(link: &Path, settings: Settings, origin: Point) -> Result<Self, FollowError> {
        let grbl = GrblSim::start(SimOptions {
            settings,
            ..SimOptions::default()
        })?;
        match std::fs::symlink_metadata(link) {
            Ok(m) if m.file_type().is_symlink() => {
                std::fs::remove_file(link).map_err(|source| FollowError::Link {
                    path: link.to_path_buf(),
                    source,
                })?
            }
            Ok(_) => return Err(FollowError::NotALink(link.to_path_buf())),
            Err(_) => {}
        }
        std::os::unix::fs::symlink(grbl.path(), link).map_err(|source| FollowError::Link {
            path: link.to_path_buf(),
            source,
        })?;
        Ok(FollowedGrbl {
            grbl,
            link: link.to_path_buf(),
            origin,
        })
    }

    /// The pty the link points at.
    pub fn device(&self) -> &Path {
        self.grbl.path()
    }

    /// The magnet's plane position now: machine X = plane x, machine Y = −plane y.
    pub fn position(&self) -> Point {
        let m = self.grbl.snapshot().mpos;
        Point::new(self.origin.x + m[0], self.origin.y - m[1])
    }
}

impl Drop for FollowedGrbl {
    fn drop(&mut self) {
        // Only our own link: another run may have replaced it meanwhile.
        if std::fs::read_link(&self.link).is_ok_and(|t| t == self.grbl.path()) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn recommended() -> (Settings, f64) {
        // A slow stage, where a step from rest takes two frames.
        let s = Settings::stock()
            .with(110, 5000.0)
            .with(111, 5000.0)
            .with(120, 1500.0)
            .with(121, 1500.0);
        (s, 4661.0)
    }

    #[test]
    fn a_step_from_rest_takes_the_trapezoids_time_and_ends_where_asked() {
        let (s, f) = recommended();
        let mut m = GrblMotion::new(s, f, Point::new(50.0, 50.0), 0);
        assert_eq!(m.push(Point::new(52.197, 50.0), 1u32), Ok(None));
        let mut done = Vec::new();
        // 2 sqrt(d/a) = 2 sqrt(2.197 / 1500) = 76.5 ms (the feed, 77.7 mm/s, is never
        // reached: the peak is sqrt(d a) = 57.4 mm/s).
        m.advance_to(40 * MS, |e| done.push(e));
        assert!(done.is_empty());
        let mid = m.position().x;
        assert!(mid > 50.3 && mid < 51.9, "midway at 40 ms: {mid}");
        m.advance_to(200 * MS, |e| done.push(e));
        let [Event::Ended(end)] = done[..] else {
            panic!("{done:?}");
        };
        assert_eq!(end.token, 1);
        let at = end.at_ns as f64 / MS as f64;
        // GRBL integrates the profile in 1 ms pieces of 10 ms segments: within 10 %.
        assert!((at - 76.5).abs() <= 7.7, "ended at {at} ms");
        assert!((m.position().x - 52.197).abs() < 1e-9);
        assert!(!m.is_moving());
    }

    fn at(e: Event<u32>) -> u64 {
        match e {
            Event::Ended(c) | Event::Stopped(c) => c.at_ns,
        }
    }

    #[test]
    fn a_stop_decelerates_to_rest_and_its_commands_never_complete() {
        let (s, f) = recommended();
        let mut m = GrblMotion::new(s, f, Point::new(50.0, 50.0), 0);
        m.push(Point::new(100.0, 50.0), 1u32).unwrap();
        m.push(Point::new(120.0, 50.0), 2u32).unwrap();
        let mut seen = Vec::new();
        m.advance_to(300 * MS, |e| seen.push(e));
        m.stop(3);
        assert!(matches!(
            m.push(Point::new(60.0, 50.0), 4),
            Err(Refused::Busy(_))
        ));
        m.advance_to(600 * MS, |e| seen.push(e));
        let [Event::Stopped(stop)] = seen[..] else {
            panic!("{seen:?}");
        };
        assert_eq!(stop.token, 3);
        // v²/2a at 77.7 mm/s and 1500 mm/s² is 52 ms, after up to 50 ms of prepared
        // segments that run on first (GRBL's segment buffer).
        assert!(
            stop.at_ns > 340 * MS && stop.at_ns < 420 * MS,
            "{}",
            stop.at_ns / MS
        );
        assert!(!m.is_moving() && m.in_flight() == 0 && !m.is_stopping());
        assert!(m.position().x > 60.0 && m.position().x < 100.0);
    }

    /// The time of one step from rest, as this planner integrates it.
    fn one_step() -> u64 {
        let (s, f) = recommended();
        let mut m = GrblMotion::new(s, f, Point::new(50.0, 50.0), 0);
        m.push(Point::new(52.197, 50.0), 1u32).unwrap();
        let mut done = Vec::new();
        m.advance_to(500 * MS, |e| done.push(at(e)));
        done[0]
    }

    #[test]
    fn queued_collinear_steps_blend_and_a_reversal_starts_from_rest() {
        let (s, f) = recommended();
        let single = one_step();
        let mut m = GrblMotion::new(s.clone(), f, Point::new(50.0, 50.0), 0);
        m.push(Point::new(52.197, 50.0), 1u32).unwrap();
        m.push(Point::new(54.394, 50.0), 2u32).unwrap();
        let mut done = Vec::new();
        m.advance_to(500 * MS, |e| done.push(at(e)));
        // Blended: two steps take well under two rest-to-rest steps.
        assert!(
            done[1] * 10 < single * 19,
            "two blended steps {} ms, one {} ms",
            done[1] / MS,
            single / MS
        );

        let mut r = GrblMotion::new(s, f, Point::new(50.0, 50.0), 0);
        r.push(Point::new(52.197, 50.0), 1u32).unwrap();
        r.push(Point::new(50.0, 50.0), 2u32).unwrap();
        let mut back = Vec::new();
        r.advance_to(500 * MS, |e| back.push(at(e)));
        // A reversal passes through rest: each half is a whole trapezoid.
        assert!(
            back[1] * 10 >= single * 18,
            "reversal {} ms, one step {} ms",
            back[1] / MS,
            single / MS
        );
    }

    #[test]
    fn a_full_planner_refuses_and_a_null_move_completes_at_once() {
        let (s, f) = recommended();
        let mut m = GrblMotion::new(s, f, Point::new(10.0, 10.0), 0);
        for k in 0..StageModel::PLANNER_BLOCKS {
            m.push(Point::new(12.0 + 2.0 * k as f64, 10.0), k).unwrap();
        }
        assert_eq!(
            m.push(Point::new(100.0, 10.0), 99),
            Err(Refused::Busy(StageModel::PLANNER_BLOCKS))
        );
        let mut idle = GrblMotion::new(recommended().0, f, Point::new(10.0, 10.0), 5);
        assert_eq!(
            idle.push(Point::new(10.0, 10.0), 100),
            Ok(Some(Completion {
                token: 100,
                at_ns: 5
            }))
        );
    }
}
