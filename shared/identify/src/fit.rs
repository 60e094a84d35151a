//! The fit's entry point and the paper-world fit. A stamped recording (pushq-record since
//! issue 23 item 4) goes to the rig fit ([`crate::motion`]); an older one gets the
//! paper-world fit here: the executed steps replayed through pushq's own world model
//! (`pushq_world::World`), one step at a time from the tracked tool position, the step per
//! axis and the dead zone chosen that make the replay's tool land where the tracker saw it.
//! The magnet is never seen: its offset from the tool is carried from step to step by the
//! model itself. Uncertainty: a block bootstrap over steps (re-weighted blocks of
//! consecutive steps, so the carried offset stays intact).

use pushq_messages::MotorOutcome;
use pushq_world::{Action, Point, Vector, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::Serialize;

use crate::nelder_mead::minimise;
use crate::{Recording, RecordingError};

/// An executed command and what the tracker saw of it.
#[derive(Clone, Debug, PartialEq)]
pub struct StepEvent {
    /// Seq of the frame the command was chosen on: the tool before the step.
    pub seq: u64,
    /// Seq of the frame the next command was chosen on: the learner acts on the first
    /// state captured after the motion ended, so this frame shows the step's outcome.
    pub next_seq: u64,
    pub action: Action,
    pub before: Option<Point>,
    pub after: Option<Point>,
}

/// The executed steps of `rec` (`Moved` commands followed by another command), with the
/// tracked tool (`truth`: the sim's true tool instead, to measure the fit alone).
pub fn steps_of(rec: &Recording, truth: bool) -> Vec<StepEvent> {
    let tool = |seq: u64| {
        rec.frames
            .get(&seq)
            .and_then(|f| if truth { f.truth_tool } else { f.tool })
    };
    let mut steps = Vec::new();
    for (i, c) in rec.commands.iter().enumerate() {
        let (Some(action), Some(MotorOutcome::Moved)) = (c.action, c.outcome) else {
            continue;
        };
        let Some(next) = rec.commands[i + 1..].iter().find(|n| n.seq > c.seq) else {
            continue;
        };
        steps.push(StepEvent {
            seq: c.seq,
            next_seq: next.seq,
            action,
            before: tool(c.seq),
            after: tool(next.seq),
        });
    }
    steps
}

/// How the fit runs.
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// The world the recording's rig is assumed to share except for the fitted
    /// parameters (plane, tool and ball sizes, ball count).
    pub base: WorldConfig,
    /// Bootstrap resamples for the uncertainties.
    pub bootstrap: usize,
    /// Consecutive steps per bootstrap block.
    pub block: usize,
    pub seed: u64,
    /// The camera's frame rate, to give the motion delay in ms.
    pub fps: f64,
    /// Fit to the sim's true tool positions instead of the tracked ones.
    pub truth: bool,
    /// The stage's motion (GRBL settings and jog feed): with it a stamped recording gets
    /// the rig fit; without it, or for an old recording, the paper-world fit.
    pub stage: Option<crate::StageProfile>,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            base: WorldConfig::default(),
            bootstrap: 40,
            block: 50,
            seed: 1,
            fps: 25.0,
            truth: false,
            stage: None,
        }
    }
}

/// One fitted parameter.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Estimate {
    pub name: &'static str,
    pub value: f64,
    /// One standard deviation (bootstrap, or the events' standard error for the delay).
    pub uncertainty: f64,
    pub unit: &'static str,
    /// Steps that carried information about this parameter.
    pub events: usize,
    pub note: String,
}

impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} = {:.4} ± {:.4} {} ({} steps){}",
            self.name,
            self.value,
            self.uncertainty,
            self.unit,
            self.events,
            if self.note.is_empty() {
                String::new()
            } else {
                format!(": {}", self.note)
            }
        )
    }
}

/// The fit's result.
#[derive(Clone, Debug, PartialEq)]
pub struct Identified {
    pub estimates: Vec<Estimate>,
    /// The base world with the fitted parameters.
    pub world: WorldConfig,
    /// Executed steps the fit used (both ends tracked).
    pub steps: usize,
    /// RMS distance between the replayed and the tracked tool, mm (after each step, or
    /// in every frame for the rig fit).
    pub rms_mm: f64,
    /// What the fit says about itself (what was not fitted, how the ± were computed).
    pub notes: Vec<String>,
}

impl Identified {
    pub fn get(&self, name: &str) -> Option<&Estimate> {
        self.estimates.iter().find(|e| e.name == name)
    }

    /// A config file with the fitted `[world]` table, the estimates as comments above it.
    pub fn to_toml(&self, source: &str) -> String {
        #[derive(Serialize)]
        struct File<'a> {
            world: &'a WorldConfig,
        }
        let mut out = format!("# pushq-calibrate world --recording {source}\n");
        out.push_str(&format!(
            "# {} executed steps, replay residual {:.3} mm RMS\n",
            self.steps, self.rms_mm
        ));
        for e in &self.estimates {
            out.push_str(&format!("# {e}\n"));
        }
        for n in &self.notes {
            out.push_str(&format!("# {n}\n"));
        }
        out.push_str(
            &toml::to_string(&File { world: &self.world }).expect("a WorldConfig serializes"),
        );
        out
    }
}

/// The fitted parameters, in the optimiser's order.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Theta {
    step_x: f64,
    step_y: f64,
    dead_zone: f64,
}

impl Theta {
    fn from(v: &[f64; 3]) -> Theta {
        Theta {
            step_x: v[0],
            step_y: v[1],
            dead_zone: v[2],
        }
    }

    /// The world these parameters describe, if it is one (`WorldConfig::validate`).
    fn world(self, base: &WorldConfig) -> Option<WorldConfig> {
        let cfg = WorldConfig {
            step: pushq_world::Millimetres(self.step_x.max(self.step_y)),
            dead_zone: pushq_world::Millimetres(self.dead_zone),
            ..base.clone()
        };
        let valid = self.step_x.min(self.step_y) > pushq_world::Millimetres(0.01).0
            && self.dead_zone <= pushq_world::MAX_DEAD_ZONE_STEPS * self.step_x.min(self.step_y);
        (valid && cfg.validate().is_ok()).then_some(cfg)
    }
}

/// Residuals above this (mm) count linearly, not squared: a tracker's slip onto a ball
/// must not pull the fit.
const HUBER_MM: f64 = 0.5;

/// What the replay of one step did.
#[derive(Clone, Copy, Debug)]
struct Replayed {
    /// Squared-or-Huber loss of the step; 0 for a step not replayed.
    loss: f64,
    residual: f64,
    /// Predicted tool motion.
    moved: Vector,
    /// How far the magnet travelled.
    travel: f64,
    replayed: bool,
}

/// Replays every step with `theta`, from each step's tracked `before`.
fn replay(theta: Theta, base: &WorldConfig, steps: &[StepEvent], out: &mut Vec<Replayed>) -> bool {
    out.clear();
    let Some(cfg) = theta.world(base) else {
        return false;
    };
    // No balls, so the world never re-places one: the generator is never drawn from.
    let mut rng = Pcg64::seed_from_u64(0);
    // Magnet minus tool: unknown at the start and after a frame without the tool.
    let mut offset = Vector::zeros();
    for s in steps {
        let (Some(before), Some(after)) = (s.before, s.after) else {
            offset = Vector::zeros();
            out.push(Replayed {
                loss: 0.0,
                residual: 0.0,
                moved: Vector::zeros(),
                travel: 0.0,
                replayed: false,
            });
            continue;
        };
        let Ok(mut w) = World::from_parts(cfg.clone(), before + offset, before, Vec::new()) else {
            return false;
        };
        let start = w.magnet();
        let d = s.action.direction();
        let target = start + Vector::new(d.x * theta.step_x, d.y * theta.step_y);
        move_in_pieces(&mut w, target, &mut rng);
        let predicted = w.tool();
        let r = (after - predicted).norm();
        let loss = if r <= HUBER_MM {
            r * r
        } else {
            HUBER_MM * (2.0 * r - HUBER_MM)
        };
        out.push(Replayed {
            loss,
            residual: r,
            moved: predicted - before,
            travel: (w.magnet() - start).norm(),
            replayed: true,
        });
        // The magnet is where the model put it; the tool where it was seen. Tracker noise
        // can put them further apart than the dead zone, which the world would read as a drag.
        let mut next = w.magnet() - after;
        let n = next.norm();
        if n > cfg.dead_zone.0 && n > 0.0 {
            next *= cfg.dead_zone.0 / n;
        }
        offset = next;
    }
    true
}

/// The longest piece a replayed step's magnet motion is cut into, mm. A stage moves the
/// magnet continuously (the sim in 2 ms ticks, 0.16 mm at its feed) and the dragged tool
/// follows a pursuit curve; one jump per step drags it further on a turn, which biased
/// the fit 4 % high on a sim recording.
const PIECE_MM: f64 = 0.15;

/// Moves `w`'s magnet to `target` along a line, in pieces of at most [`PIECE_MM`].
fn move_in_pieces(w: &mut World, target: Point, rng: &mut Pcg64) {
    let start = w.magnet();
    let n = ((target - start).norm() / PIECE_MM).ceil().max(1.0) as usize;
    for k in 1..=n {
        w.move_magnet_to(start + (target - start) * (k as f64 / n as f64), rng);
    }
}

/// Sum of the steps' losses, each weighted by its block's weight.
fn objective(
    theta: Theta,
    base: &WorldConfig,
    steps: &[StepEvent],
    weights: &[f64],
    block: usize,
    scratch: &mut Vec<Replayed>,
) -> f64 {
    if !replay(theta, base, steps, scratch) {
        return f64::INFINITY;
    }
    scratch
        .iter()
        .enumerate()
        .map(|(k, r)| weights[k / block] * r.loss)
        .sum()
}

/// The `q` quantile of `v` (sorted in place); `None` when empty.
fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[((v.len() - 1) as f64 * q).round() as usize])
}

/// A starting point: steady drags move the tool a whole step, so the upper quantile of
/// the per-axis motions; then the best dead zone on a grid of 0 to 4 steps.
fn initial(steps: &[StepEvent], f: &mut impl FnMut(&[f64]) -> f64) -> Option<[f64; 3]> {
    let axis = |pick: fn(Vector) -> f64| {
        let mut v: Vec<f64> = steps
            .iter()
            .filter(|s| pick(s.action.direction()) != 0.0)
            .filter_map(|s| Some(pick(s.after? - s.before?).abs()))
            .filter(|m| *m > 0.05)
            .collect();
        quantile(&mut v, 0.8)
    };
    let sx = axis(|d| d.x)?;
    let sy = axis(|d| d.y)?;
    let s = sx.min(sy);
    let best = (0..=32)
        .map(|i| {
            let dz = i as f64 * s / 8.0;
            (dz, f(&[sx, sy, dz]))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    Some([sx, sy, best.0])
}

/// Fits the world to `rec`.
pub fn identify(
    rec: &Recording,
    opts: &FitOptions,
    source: &std::path::Path,
) -> Result<Identified, RecordingError> {
    if let Some(stage) = opts.stage.as_ref().filter(|_| rec.stamped()) {
        return crate::motion::identify_rig(rec, opts, stage, source);
    }
    let steps = steps_of(rec, opts.truth);
    let usable = steps
        .iter()
        .filter(|s| s.before.is_some() && s.after.is_some())
        .count();
    const MIN_STEPS: usize = 50;
    if usable < MIN_STEPS {
        return Err(RecordingError::TooShort {
            path: source.join(crate::recording::COMMANDS_CSV),
            detail: format!(
                "{usable} executed steps with the tool tracked before and after, expected at least {MIN_STEPS} (a few minutes of random or greedy motion)"
            ),
        });
    }
    let block = opts.block.max(1);
    let blocks = steps.len().div_ceil(block);
    let mut scratch = Vec::with_capacity(steps.len());
    let fit_with = |weights: &[f64], start: Option<[f64; 3]>, scratch: &mut Vec<Replayed>| {
        let mut f = |v: &[f64]| {
            let theta = Theta::from(&[v[0], v[1], v[2]]);
            objective(theta, &opts.base, &steps, weights, block, scratch)
        };
        let start = match start {
            Some(s) => s,
            None => initial(&steps, &mut f)?,
        };
        let scale = [
            0.05 * start[0],
            0.05 * start[1],
            0.1 * start[0].min(start[1]),
        ];
        let first = minimise(&mut f, &start, &scale, 400);
        // A restart from the optimum escapes a simplex that collapsed on a kink.
        let v = minimise(&mut f, &first, &scale.map(|s| s / 2.0), 400);
        Some([v[0], v[1], v[2]])
    };
    let ones = vec![1.0; blocks];
    let too_short = |detail: &str| RecordingError::TooShort {
        path: source.join(crate::recording::COMMANDS_CSV),
        detail: detail.to_string(),
    };
    let best = fit_with(&ones, None, &mut scratch).ok_or_else(|| {
        too_short("no steps along both axes moved the tool: expected random or greedy motion")
    })?;
    let theta = Theta::from(&best);

    let mut rng = Pcg64::seed_from_u64(opts.seed);
    let mut samples: Vec<[f64; 3]> = Vec::new();
    for _ in 0..opts.bootstrap {
        let mut w = vec![0.0; blocks];
        for _ in 0..blocks {
            w[rng.random_range(0..blocks)] += 1.0;
        }
        if let Some(s) = fit_with(&w, Some(best), &mut scratch) {
            samples.push(s);
        }
    }
    let sd = |j: usize| {
        let n = samples.len() as f64;
        if samples.len() < 2 {
            return f64::NAN;
        }
        let mean = samples.iter().map(|s| s[j]).sum::<f64>() / n;
        (samples.iter().map(|s| (s[j] - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    };

    replay(theta, &opts.base, &steps, &mut scratch);
    let replayed: Vec<(&StepEvent, &Replayed)> = steps
        .iter()
        .zip(&scratch)
        .filter(|(_, r)| r.replayed)
        .collect();
    let rms_mm = (replayed
        .iter()
        .map(|(_, r)| r.residual.powi(2))
        .sum::<f64>()
        / replayed.len() as f64)
        .sqrt();
    // A step tells the step length of an axis when the model drags the tool along it by
    // most of a step; it tells the dead zone when the tool moved less than the magnet.
    let dragged = |pick: fn(Vector) -> f64, s: f64| {
        replayed
            .iter()
            .filter(|(e, r)| pick(e.action.direction()) != 0.0 && pick(r.moved).abs() > 0.5 * s)
            .count()
    };
    let lost_motion = replayed
        .iter()
        .filter(|(_, r)| r.moved.norm() < 0.9 * r.travel)
        .count();

    let delay = motion_delay(rec, &steps, &scratch, opts.truth);
    let mut estimates = vec![
        Estimate {
            name: "step_x",
            value: theta.step_x,
            uncertainty: sd(0),
            unit: "mm",
            events: dragged(|d| d.x, theta.step_x),
            note: "magnet (and dragged tool) travel per action along x".into(),
        },
        Estimate {
            name: "step_y",
            value: theta.step_y,
            uncertainty: sd(1),
            unit: "mm",
            events: dragged(|d| d.y, theta.step_y),
            note: "along y".into(),
        },
        Estimate {
            name: "dead_zone",
            value: theta.dead_zone,
            uncertainty: sd(2),
            unit: "mm",
            events: lost_motion,
            note: "radius within which the magnet moves without the tool (hysteresis after a reversal: 2 x dead_zone of lost motion)".into(),
        },
    ];
    if let Some((mean, se, n)) = delay {
        estimates.push(Estimate {
            name: "motion_delay",
            value: mean,
            uncertainty: se,
            unit: "frames",
            events: n,
            note: format!(
                "from the frame a command was chosen on to the first frame showing the tool move ({:.0} ms at {} frames/s; a frame's resolution)",
                mean * 1e3 / opts.fps,
                opts.fps
            ),
        });
    }
    let world = WorldConfig {
        step: pushq_world::Millimetres((theta.step_x + theta.step_y) / 2.0),
        dead_zone: pushq_world::Millimetres(theta.dead_zone),
        ..opts.base.clone()
    };
    let mut notes = vec![
        "world.step is the mean of step_x and step_y (the world has one step for both axes)"
            .to_string(),
    ];
    if opts.stage.is_some() {
        notes.push(format!(
            "[world.rig] not fitted: {} has no stamps (a recording from before pushq-record wrote them); record again to fit gain, backlash, breakaway, lag, overshoot and ball slide",
            source.display()
        ));
    }
    Ok(Identified {
        estimates,
        world,
        steps: replayed.len(),
        rms_mm,
        notes,
    })
}

/// Frames from a command's frame to the first frame in which the tool has moved a
/// third of what the fitted model says the step moves it, over the steps that move it
/// at least half a millimetre: mean, standard error, count.
fn motion_delay(
    rec: &Recording,
    steps: &[StepEvent],
    replayed: &[Replayed],
    truth: bool,
) -> Option<(f64, f64, usize)> {
    let mut delays = Vec::new();
    for (s, r) in steps.iter().zip(replayed) {
        let Some(before) = s.before.filter(|_| r.replayed && r.moved.norm() >= 0.5) else {
            continue;
        };
        let threshold = r.moved.norm() / 3.0;
        let first = rec
            .frames
            .range(s.seq + 1..=s.next_seq)
            .find(|(_, f)| {
                let at = if truth { f.truth_tool } else { f.tool };
                at.is_some_and(|p| (p - before).norm() >= threshold)
            })
            .map(|(seq, _)| seq - s.seq);
        if let Some(d) = first {
            delays.push(d as f64);
        }
    }
    if delays.len() < 2 {
        return None;
    }
    let n = delays.len() as f64;
    let mean = delays.iter().sum::<f64>() / n;
    let var = delays.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0);
    Some((mean, (var / n).sqrt(), delays.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Command, Frame};
    use pushq_world::Millimetres;

    /// A recording of `n` random steps of a world with per-axis steps `sx`, `sy` and
    /// dead zone `dz`, the tool seen with Gaussian-ish noise of `noise` mm, and the
    /// step's outcome `frames` frames after its command (the tool moving in the first).
    fn synthetic(n: usize, sx: f64, sy: f64, dz: f64, noise: f64) -> Recording {
        let cfg = WorldConfig {
            step: Millimetres(sx.max(sy)),
            dead_zone: Millimetres(dz),
            ..WorldConfig::default()
        };
        let mut rng = Pcg64::seed_from_u64(7);
        let mut w = World::new(cfg, &mut rng).unwrap();
        let mut rec = Recording::default();
        let mut seq = 0;
        let seen = |rng: &mut Pcg64, p: Point| {
            let mut e = || (0..4).map(|_| rng.random_range(-1.0..1.0)).sum::<f64>() * noise / 1.15;
            Point::new(p.x + e(), p.y + e())
        };
        for k in 0..n {
            let tool = w.tool();
            rec.frames.insert(
                seq,
                Frame {
                    tool: Some(seen(&mut rng, tool)),
                    truth_tool: Some(tool),
                    ..Frame::default()
                },
            );
            let action = Action::ALL[rng.random_range(0..8)];
            rec.commands.push(Command {
                seq,
                command_seq: k as u64,
                action: Some(action),
                outcome: Some(MotorOutcome::Moved),
                acknowledged_ns: None,
                position: None,
            });
            let d = action.direction();
            let target = w.magnet() + Vector::new(d.x * sx, d.y * sy);
            move_in_pieces(&mut w, target, &mut rng);
            // Two frames of motion, then the settled one the next command is chosen on.
            let mid = Point::from((tool.coords + w.tool().coords) / 2.0);
            rec.frames.insert(
                seq + 1,
                Frame {
                    tool: Some(seen(&mut rng, mid)),
                    truth_tool: Some(mid),
                    ..Frame::default()
                },
            );
            seq += 2;
        }
        rec
    }

    fn fit(rec: &Recording) -> Identified {
        let opts = FitOptions {
            bootstrap: 10,
            ..FitOptions::default()
        };
        identify(rec, &opts, std::path::Path::new("synthetic")).unwrap()
    }

    #[test]
    fn recovers_hidden_steps_and_dead_zone_from_noisy_tracking() {
        // A dead zone of two steps leaves fewer steps that drag the tool: a looser bound.
        for (sx, sy, dz, bound) in [
            (2.197, 2.197, 2.197, 0.03),
            (1.6, 2.4, 1.0, 0.03),
            (3.0, 2.5, 5.0, 0.06),
        ] {
            let id = fit(&synthetic(1500, sx, sy, dz, 0.03));
            for (name, truth) in [("step_x", sx), ("step_y", sy), ("dead_zone", dz)] {
                let e = id.get(name).unwrap();
                let err = (e.value - truth).abs() / truth;
                assert!(err < bound, "{name}: {e} vs {truth}");
                assert!(e.uncertainty.is_finite() && e.uncertainty > 0.0, "{e}");
                assert!(e.events > 50, "{e}");
            }
            let delay = id.get("motion_delay").unwrap();
            // The motion shows in the frame after the command's (the odd step whose
            // predicted motion is off shows it a frame later).
            assert!((delay.value - 1.0).abs() < 0.01, "{delay}");
        }
    }

    #[test]
    fn the_written_world_loads_and_says_where_it_came_from() {
        let id = fit(&synthetic(400, 2.0, 2.0, 1.5, 0.03));
        let text = id.to_toml("runs/rec");
        assert!(text.starts_with("# pushq-calibrate world --recording runs/rec\n"));
        #[derive(serde::Deserialize)]
        struct File {
            world: WorldConfig,
        }
        let back: File = toml::from_str(&text).unwrap();
        assert_eq!(back.world, id.world);
        back.world.validate().unwrap();
    }

    #[test]
    fn too_few_steps_are_refused_by_name() {
        let e = identify(
            &synthetic(20, 2.0, 2.0, 1.5, 0.03),
            &FitOptions::default(),
            std::path::Path::new("rec"),
        )
        .unwrap_err()
        .to_string();
        // The last command has no next one to show its outcome.
        assert!(e.starts_with("rec/commands.csv: 19 executed steps"), "{e}");
    }
}
