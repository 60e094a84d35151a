//! The rig fit (`[world.rig]`): the stage's commanded path rebuilt from the motor reports
//! (each `Moved` command's `acknowledged` stamp starts its motion, its `Completed` report
//! says where it came to rest) through GRBL's planner, replayed through pushq's own rig
//! world, and compared with the tracked tool in every frame — during the motion too — at
//! the frame's capture stamp less a fitted camera latency.

use nalgebra::DMatrix;
use pushq_grbl_sim::Settings;
use pushq_grbl_sim::motion::{DT, Planner};
use pushq_messages::MotorOutcome;
use pushq_world::{Millimetres, Point, RigDynamics, Vector, World, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;

use crate::Recording;

/// How the stage moves: GRBL's planner at these settings and jog feed (the settings'
/// `$110`–`$121` and the feed pushq-motor jogs at).
#[derive(Clone, Debug, PartialEq)]
pub struct StageProfile {
    pub settings: Settings,
    pub feed_mm_min: f64,
}

/// The replay's clock: the sim moves its magnet every 2 ms, pushq-motor's stage model
/// integrates in 1 ms steps (`DT`).
const TICK_NS: u64 = 2_000_000;
/// Planner steps per tick.
const STEPS_PER_TICK: u64 = TICK_NS / (DT * 1e9) as u64;
/// Residuals above this (mm) count linearly: a tracker's slip onto a ball must not pull.
const HUBER_MM: f64 = 0.5;
/// The planner's blocks (GRBL's 16, one always free).
const PLANNER_BLOCKS: usize = 15;

/// The commanded path, one point per tick from the first command's motion on.
#[derive(Clone, Debug)]
pub(crate) struct Path {
    t0_ns: u64,
    magnet: Vec<Point>,
    /// The planner came to rest in this tick (the world settles).
    rest: Vec<bool>,
    /// Tick of each executed command's start, in order.
    starts: Vec<usize>,
    /// Frames with a tracked tool: capture stamp less `t0_ns` (ns, may be negative), tool.
    frames: Vec<(f64, Point)>,
    /// Commanded displacement of each executed command (Completed minus start position).
    pub moves: Vec<(pushq_world::Action, Vector)>,
    /// The `acknowledged` stamp of each command less its frame's capture, ns.
    pub command_delays: Vec<f64>,
}

impl Path {
    /// The path of `rec`'s `Moved` commands that have a `Completed` report; `None` when
    /// fewer than two or the recording has no stamps.
    pub(crate) fn of(rec: &Recording, stage: &StageProfile, truth: bool) -> Option<Path> {
        // (ack ns, start position, rest position, action, frame captured ns)
        let mut moves = Vec::new();
        let cs = &rec.commands;
        for (i, c) in cs.iter().enumerate() {
            let (Some(action), Some(MotorOutcome::Moved), Some(ack), Some(start)) =
                (c.action, c.outcome, c.acknowledged_ns, c.position)
            else {
                continue;
            };
            let Some(end) = cs[i + 1..]
                .iter()
                .take_while(|n| n.command_seq == c.command_seq)
                .find(|n| n.outcome == Some(MotorOutcome::Completed))
                .and_then(|n| n.position)
            else {
                continue;
            };
            let captured = rec.frames.get(&c.seq).and_then(|f| f.captured_ns);
            moves.push((ack, start, end, action, captured));
        }
        if moves.len() < 2 {
            return None;
        }
        moves.sort_by_key(|m| m.0);
        let t0 = moves[0].0;
        let mut planner = Planner::new(PLANNER_BLOCKS);
        planner.pos = [moves[0].1.x, moves[0].1.y, 0.0];
        let mut planned_end = planner.pos;
        let mut path = Path {
            t0_ns: t0,
            magnet: Vec::new(),
            rest: Vec::new(),
            starts: Vec::new(),
            frames: Vec::new(),
            moves: Vec::new(),
            command_delays: Vec::new(),
        };
        let mut moving = false;
        let mut tick = 0usize;
        for (k, &(ack, start, end, action, captured)) in moves.iter().enumerate() {
            let at = ((ack - t0) / TICK_NS) as usize;
            while tick < at {
                Self::advance(&mut planner, &mut path, &mut moving);
                tick += 1;
            }
            // A command from rest where the planner is not (a stop, a lost report):
            // start from the reported position.
            let reported = [start.x, start.y, 0.0];
            if !planner.is_moving()
                && (reported[0] - planned_end[0]).hypot(reported[1] - planned_end[1]) > 1e-3
            {
                planner = Planner::new(PLANNER_BLOCKS);
                planner.pos = reported;
                planned_end = reported;
            }
            let target = [end.x, end.y, 0.0];
            let from = [planned_end[0], planned_end[1], 0.0];
            planner.push(from, target, stage.feed_mm_min, &stage.settings);
            path.moves
                .push((action, Vector::new(end.x - from[0], end.y - from[1])));
            planned_end = target;
            path.starts.push(tick);
            if let Some(c) = captured.filter(|c| *c <= ack) {
                path.command_delays.push((ack - c) as f64);
            }
            if k + 1 == moves.len() {
                // The last motion to its end.
                while planner.is_moving() || moving {
                    Self::advance(&mut planner, &mut path, &mut moving);
                }
                Self::advance(&mut planner, &mut path, &mut moving);
            }
        }
        for f in rec.frames.values() {
            let tool = if truth { f.truth_tool } else { f.tool };
            if let (Some(ns), Some(tool)) = (f.captured_ns, tool) {
                path.frames.push((ns as f64 - t0 as f64, tool));
            }
        }
        path.frames.sort_by(|a, b| a.0.total_cmp(&b.0));
        Some(path)
    }

    fn advance(planner: &mut Planner, path: &mut Path, moving: &mut bool) {
        for _ in 0..STEPS_PER_TICK {
            planner.step();
        }
        let now = planner.is_moving();
        path.magnet.push(Point::new(planner.pos[0], planner.pos[1]));
        path.rest.push(*moving && !now);
        *moving = now;
    }

    /// Executed commands on the path.
    pub(crate) fn steps(&self) -> usize {
        self.starts.len()
    }

    /// Frames on the path with a tracked tool.
    pub(crate) fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// Each executed command's start and, when its motion came to rest before the next
    /// one started, the end of that motion (CLOCK_MONOTONIC ns).
    pub(crate) fn intervals(&self) -> Vec<(u64, Option<u64>)> {
        let at = |tick: usize| self.t0_ns + tick as u64 * TICK_NS;
        (0..self.starts.len())
            .map(|k| {
                let (start, end) = (self.starts[k], self.starts.get(k + 1).copied());
                let end = end.unwrap_or(self.rest.len());
                let rest = (start..end).find(|i| self.rest[*i]).map(|i| at(i + 1));
                (at(start), rest)
            })
            .collect()
    }
}

/// The parameter vector as a world: `v[5]` is the breakaway's excess over the dead zone
/// (so that the optimiser cannot cross below it), `v[8]` the camera latency in ms.
pub(crate) fn world_of(v: &[f64], step: f64, base: &WorldConfig) -> Option<WorldConfig> {
    if v[5] < 0.0 || !(0.0..=500.0).contains(&v[8]) {
        return None;
    }
    let cfg = WorldConfig {
        step: Millimetres(step),
        dead_zone: Millimetres(v[4]),
        rig: Some(RigDynamics {
            gain_x: v[0],
            gain_y: v[1],
            backlash_x: v[2],
            backlash_y: v[3],
            breakaway: Some(v[4] + v[5]),
            lag: v[6],
            overshoot: v[7],
            ball_slide: 0.0,
            ball_slide_jitter: 0.0,
        }),
        ..base.clone()
    };
    cfg.validate().is_ok().then_some(cfg)
}

/// Replays the path with the world `cfg` and camera latency `latency_ms`, calling `seen`
/// with each frame's residual (tracked minus replayed tool). Before each command the
/// model is shifted onto the tool of the last frame showing the stage before it (so an
/// error never carries over), keeping its hidden carriage–tool offset. The residual of a
/// frame that shows no replayed time is not reported.
pub(crate) fn replay(
    path: &Path,
    cfg: &WorldConfig,
    latency_ms: f64,
    tools: &mut Vec<Point>,
    mut seen: impl FnMut(usize, Vector),
) -> bool {
    let Some(first) = path.starts.first() else {
        return false;
    };
    let latency_ns = latency_ms * 1e6;
    let tick_ns = TICK_NS as f64;
    // The first frame showing the stage at or after the first command.
    let mut f = path
        .frames
        .partition_point(|(t, _)| t - latency_ns < *first as f64 * tick_ns);
    let Some(&(_, tool)) = path.frames.get(f.wrapping_sub(1)).or(path.frames.first()) else {
        return false;
    };
    let Ok(mut w) = World::from_parts(cfg.clone(), path.magnet[*first], tool, Vec::new()) else {
        return false;
    };
    // No balls: the world never re-places one and never draws from the generator.
    let mut rng = Pcg64::seed_from_u64(0);
    let mut shift = Vector::zeros();
    let mut last_residual: Option<Vector> = None;
    for (k, &start) in path.starts.iter().enumerate() {
        let end = path.starts.get(k + 1).copied().unwrap_or(path.magnet.len());
        if let Some(d) = last_residual.take() {
            w.shift(d);
            shift += d;
        }
        tools.clear();
        for i in start..end {
            if i > 0 && path.magnet[i] != path.magnet[i - 1] {
                w.move_magnet_to(path.magnet[i] + shift, &mut rng);
            }
            if path.rest[i] {
                w.settle(&mut rng);
            }
            tools.push(w.tool());
        }
        // The frames showing this command's interval; `tools[i]` is the world at the
        // end of tick `start + i`.
        while let Some(&(t, tracked)) = path.frames.get(f) {
            let shown = ((t - latency_ns) / tick_ns - start as f64 - 1.0).max(0.0);
            if shown >= (end - start) as f64 {
                break;
            }
            f += 1;
            if tools.is_empty() {
                continue;
            }
            let i = shown.floor() as usize;
            let a = tools[i.min(tools.len() - 1)];
            let b = tools[(i + 1).min(tools.len() - 1)];
            let model = a + (b - a) * (shown - i as f64);
            let r = tracked - model;
            seen(f - 1, r);
            last_residual = Some(r);
        }
    }
    true
}

fn huber(r: f64) -> f64 {
    if r <= HUBER_MM {
        r * r
    } else {
        HUBER_MM * (2.0 * r - HUBER_MM)
    }
}

/// A fitted rig: the parameter vector, its standard errors, the residual RMS and the
/// frames used.
#[derive(Clone, Debug)]
pub(crate) struct RigFit {
    pub v: Vec<f64>,
    pub se: Vec<f64>,
    pub rms_mm: f64,
    pub frames: usize,
    pub world: WorldConfig,
}

/// Fits the nine replayed parameters (gains, backlashes, dead zone, breakaway excess,
/// lag, overshoot, camera latency in ms: see [`world_of`]) to `path`.
pub(crate) fn fit(path: &Path, step: f64, base: &WorldConfig) -> Option<RigFit> {
    let mut tools = Vec::new();
    let mut loss = |v: &[f64]| -> f64 {
        let Some(cfg) = world_of(v, step, base) else {
            return f64::INFINITY;
        };
        let mut sum = 0.0;
        if !replay(path, &cfg, v[8], &mut tools, |_, r| sum += huber(r.norm())) {
            return f64::INFINITY;
        }
        sum
    };
    // Start: a neutral rig; the dead zone on a grid of 0 to 3 steps, then the latency on
    // one of 0 to 150 ms (both well determined by a neutral rig already).
    let mut v = vec![1.0, 1.0, 0.0, 0.0, step, 0.0, 0.0, 0.0, 0.0];
    let grid = |v: &mut Vec<f64>, j: usize, values: &[f64], loss: &mut dyn FnMut(&[f64]) -> f64| {
        let best = values
            .iter()
            .map(|x| {
                let mut u = v.clone();
                u[j] = *x;
                (*x, loss(&u))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((x, _)) = best {
            v[j] = x;
        }
    };
    let dzs: Vec<f64> = (0..=12).map(|i| i as f64 * step / 4.0).collect();
    grid(&mut v, 4, &dzs, &mut loss);
    let lats: Vec<f64> = (0..=15).map(|i| i as f64 * 10.0).collect();
    grid(&mut v, 8, &lats, &mut loss);
    grid(&mut v, 4, &dzs, &mut loss);
    let h: Vec<f64> = [0.004, 0.004]
        .into_iter()
        .chain([0.01; 6].map(|s| s * step))
        .chain([0.5])
        .collect();
    // The loss has many local minima (backlash and breakaway decide whether the tool
    // moves at all in a step, and the state they leave is carried to the next): a
    // global search by differential evolution within the parameters' ranges (dead zone
    // and latency near their grid values), then Levenberg–Marquardt from its best.
    let bounds: Vec<(f64, f64)> = vec![
        (0.8, 1.2),
        (0.8, 1.2),
        (0.0, step),
        (0.0, step),
        ((v[4] - 0.25 * step).max(0.0), v[4] + 0.25 * step),
        (0.0, 2.0 * step),
        (0.0, 2.0 * step),
        (0.0, v[4] + 0.25 * step),
        ((v[8] - 10.0).max(0.0), v[8] + 10.0),
    ];
    let de = differential_evolution(&mut loss, &bounds, 36, 120, 7);
    let (best, _) = levenberg_marquardt(path, &mut loss, de, &h, step, base, 60);
    let world = world_of(&best, step, base)?;
    // Standard errors: Gauss-Newton on the inlier residuals at the optimum, the Jacobian
    // by central differences.
    let mut base_r: Vec<(usize, Vector)> = Vec::new();
    replay(path, &world, best[8], &mut tools, |i, r| {
        base_r.push((i, r))
    });
    let inliers: std::collections::BTreeSet<usize> = base_r
        .iter()
        .filter(|(_, r)| r.norm() <= HUBER_MM)
        .map(|(i, _)| *i)
        .collect();
    let residuals = |v: &[f64], tools: &mut Vec<Point>| -> Option<Vec<f64>> {
        let cfg = world_of(v, step, base)?;
        let mut out = std::collections::BTreeMap::new();
        replay(path, &cfg, v[8], tools, |i, r| {
            if inliers.contains(&i) {
                out.insert(i, r);
            }
        });
        let mut flat = Vec::with_capacity(2 * inliers.len());
        for i in &inliers {
            let r = out.get(i).copied().unwrap_or_else(Vector::zeros);
            flat.extend([r.x, r.y]);
        }
        Some(flat)
    };
    let r0 = residuals(&best, &mut tools)?;
    let n = r0.len();
    let p = best.len();
    let (_, jac) = jacobian(path, &best, &h, step, base, &mut tools)?;
    // Only the inlier frames' rows.
    let all_frames: Vec<usize> = base_r.iter().map(|(i, _)| *i).collect();
    let rows: Vec<usize> = all_frames
        .iter()
        .enumerate()
        .filter(|(_, i)| inliers.contains(i))
        .flat_map(|(k, _)| [2 * k, 2 * k + 1])
        .collect();
    let jac = jac.select_rows(rows.iter());
    debug_assert_eq!(jac.nrows(), n);
    let sum2: f64 = r0.iter().map(|r| r * r).sum();
    let s2 = sum2 / (n.saturating_sub(p).max(1)) as f64;
    let se = (jac.transpose() * &jac)
        .try_inverse()
        .map(|cov| (0..p).map(|j| (s2 * cov[(j, j)]).max(0.0).sqrt()).collect())
        .unwrap_or_else(|| vec![f64::NAN; p]);
    let all: Vec<f64> = base_r.iter().map(|(_, r)| r.norm_squared()).collect();
    let rms_mm = (all.iter().sum::<f64>() / all.len().max(1) as f64).sqrt();
    Some(RigFit {
        v: best,
        se,
        rms_mm,
        frames: base_r.len(),
        world,
    })
}

/// The commanded step: the upper decile of the axis moves' lengths (a move into the
/// travel limit is shorter), with the spread of the moves within 2 % of it.
fn commanded_step(path: &Path) -> Option<(f64, f64, usize)> {
    let mut v: Vec<f64> = path
        .moves
        .iter()
        .filter(|(a, _)| a.direction().x == 0.0 || a.direction().y == 0.0)
        .map(|(_, d)| d.norm())
        .filter(|d| *d > 1e-3)
        .collect();
    if v.len() < 2 {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let step = v[((v.len() - 1) as f64 * 0.9).round() as usize];
    let near: Vec<f64> = v
        .into_iter()
        .filter(|d| (d - step).abs() <= 0.02 * step)
        .collect();
    let n = near.len() as f64;
    let mean = near.iter().sum::<f64>() / n;
    let sd = (near.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    Some((step, sd, near.len()))
}

/// The rig fit of a stamped recording: the commanded step, the nine replayed parameters,
/// the ball slide, and the command delay measured from the stamps.
pub(crate) fn identify_rig(
    rec: &Recording,
    opts: &crate::FitOptions,
    stage: &StageProfile,
    source: &std::path::Path,
) -> Result<crate::Identified, crate::RecordingError> {
    use crate::Estimate;
    let too_short = |detail: String| crate::RecordingError::TooShort {
        path: source.join(crate::recording::COMMANDS_CSV),
        detail,
    };
    const MIN_STEPS: usize = 50;
    let path = Path::of(rec, stage, opts.truth)
        .filter(|p| p.steps() >= MIN_STEPS && p.frame_count() >= MIN_STEPS)
        .ok_or_else(|| {
            too_short(format!(
                "fewer than {MIN_STEPS} moved commands with a Completed report and a stage position, or frames with a tracked tool and a capture stamp (a few minutes of random or greedy motion)"
            ))
        })?;
    let (step, step_sd, step_n) = commanded_step(&path)
        .ok_or_else(|| too_short("no command moved the stage along one axis".into()))?;
    let fit = fit(&path, step, &opts.base)
        .ok_or_else(|| too_short("the replay fitted no valid world".into()))?;
    let (v, se) = (&fit.v, &fit.se);
    let n = fit.frames;
    let replayed =
        |name: &'static str, value: f64, sd: f64, unit: &'static str, note: &str| Estimate {
            name,
            value,
            uncertainty: sd,
            unit,
            events: n,
            note: note.to_string(),
        };
    let mut estimates = vec![
        Estimate {
            name: "step",
            value: step,
            uncertainty: step_sd,
            unit: "mm",
            events: step_n,
            note: "commanded jog per action (the stage's reported positions)".into(),
        },
        replayed(
            "gain_x",
            v[0],
            se[0],
            "",
            "carriage travel per mm commanded, x",
        ),
        replayed("gain_y", v[1], se[1], "", "y"),
        replayed(
            "backlash_x",
            v[2],
            se[2],
            "mm",
            "commanded travel lost after an x reversal",
        ),
        replayed("backlash_y", v[3], se[3], "mm", "y"),
        replayed(
            "dead_zone",
            v[4],
            se[4],
            "mm",
            "trailing distance of a sliding tool",
        ),
        replayed(
            "breakaway",
            v[4] + v[5],
            se[4].hypot(se[5]),
            "mm",
            "carriage-tool distance at which a resting tool starts",
        ),
        replayed(
            "lag",
            v[6],
            se[6],
            "mm",
            "carriage travel over which the excess trail falls by e",
        ),
        replayed(
            "overshoot",
            v[7],
            se[7],
            "mm",
            "a sliding tool rests dead_zone - overshoot from the carriage",
        ),
        replayed(
            "camera_latency",
            v[8],
            se[8],
            "ms",
            "from a frame's capture stamp back to the moment it shows",
        ),
    ];
    let mut world = fit.world.clone();
    let mut notes = vec![format!(
        "{n} frames replayed ({} executed commands), tool residual {:.3} mm RMS; ± of the replayed parameters: standard errors from the fit's Jacobian (frames taken as independent)",
        path.steps(),
        fit.rms_mm
    )];
    let gaps = crate::balls::gaps(rec, &path.intervals(), v[8] * 1e6, &world);
    match crate::balls::slide(&gaps, opts.bootstrap.max(2), opts.seed) {
        Some([(s, s_sd), (j, j_sd)]) => {
            let rig = world.rig.as_mut().expect("the fit's world is a rig");
            rig.ball_slide = s;
            rig.ball_slide_jitter = j;
            estimates.push(Estimate {
                name: "ball_slide",
                value: s,
                uncertainty: s_sd,
                unit: "mm",
                events: gaps.len(),
                note: "mean slide of a pushed ball beyond its contact with the tool at rest (bootstrap ±)"
                    .into(),
            });
            estimates.push(Estimate {
                name: "ball_slide_jitter",
                value: j,
                uncertainty: j_sd,
                unit: "",
                events: gaps.len(),
                note: "√3 · their sd / their mean (uniform slides; bootstrap ±)".into(),
            });
        }
        None => notes.push(format!(
            "ball_slide and ball_slide_jitter not fitted: {} pushed balls seen, expected at least 10 (kept from the base world)",
            gaps.len()
        )),
    }
    if path.command_delays.len() >= 2 {
        let d = &path.command_delays;
        let k = d.len() as f64;
        let mean = d.iter().sum::<f64>() / k;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0)).sqrt();
        estimates.push(Estimate {
            name: "command_delay",
            value: mean / 1e6,
            uncertainty: sd / k.sqrt() / 1e6,
            unit: "ms",
            events: d.len(),
            note: format!(
                "measured, not fitted: a command's frame captured to the controller's ok (sd {:.1} ms); with camera_latency, the delay from command to visible motion",
                sd / 1e6
            ),
        });
    }
    world
        .validate()
        .map_err(|e| too_short(format!("the fitted world is not valid: {e}")))?;
    Ok(crate::Identified {
        estimates,
        world,
        steps: path.steps(),
        rms_mm: fit.rms_mm,
        notes,
    })
}

/// The residuals (x, y of each frame the replay at `v` reports, in order) and their
/// Jacobian by central differences of sizes `h` (one-sided at a boundary of the valid
/// worlds). Frames a perturbed replay does not report count as zero residuals.
fn jacobian(
    path: &Path,
    v: &[f64],
    h: &[f64],
    step: f64,
    base: &WorldConfig,
    tools: &mut Vec<Point>,
) -> Option<(Vec<f64>, DMatrix<f64>)> {
    let mut frames: Vec<usize> = Vec::new();
    let mut r0 = Vec::new();
    replay(path, &world_of(v, step, base)?, v[8], tools, |i, r| {
        frames.push(i);
        r0.extend([r.x, r.y]);
    });
    let at = |u: &[f64], tools: &mut Vec<Point>| -> Option<Vec<f64>> {
        let cfg = world_of(u, step, base)?;
        let mut out = vec![0.0; r0.len()];
        let mut k = 0;
        replay(path, &cfg, u[8], tools, |i, r| {
            while k < frames.len() && frames[k] < i {
                k += 1;
            }
            if k < frames.len() && frames[k] == i {
                out[2 * k] = r.x;
                out[2 * k + 1] = r.y;
            }
        });
        Some(out)
    };
    let mut jac = DMatrix::<f64>::zeros(r0.len(), v.len());
    for j in 0..v.len() {
        let mut up = v.to_vec();
        let mut down = v.to_vec();
        up[j] += h[j];
        down[j] -= h[j];
        let (a, b, span) = match (at(&up, tools), at(&down, tools)) {
            (Some(a), Some(b)) => (a, b, 2.0 * h[j]),
            (Some(a), None) => (a, r0.clone(), h[j]),
            (None, Some(b)) => (r0.clone(), b, h[j]),
            (None, None) => continue,
        };
        for i in 0..r0.len() {
            jac[(i, j)] = (a[i] - b[i]) / span;
        }
    }
    Some((r0, jac))
}

/// Levenberg–Marquardt on the Huber-weighted residuals from `v`, at most `iters`
/// Jacobians; returns the best point and its loss. The parameters come in correlated
/// pairs (backlash against the rest distance, dead zone against lag) whose narrow valleys
/// a simplex crawls along for thousands of replays.
fn levenberg_marquardt(
    path: &Path,
    loss: &mut impl FnMut(&[f64]) -> f64,
    v: Vec<f64>,
    h: &[f64],
    step: f64,
    base: &WorldConfig,
    iters: usize,
) -> (Vec<f64>, f64) {
    let mut best = v;
    let mut current = loss(&best);
    let mut lambda = 1e-2;
    let mut scratch = Vec::new();
    for _ in 0..iters {
        let Some((r0, jac)) = jacobian(path, &best, h, step, base, &mut scratch) else {
            break;
        };
        // Huber's weights at the current residuals.
        let p = best.len();
        let mut jtj = DMatrix::<f64>::zeros(p, p);
        let mut jtr = nalgebra::DVector::<f64>::zeros(p);
        for (i, c) in r0.chunks(2).enumerate() {
            let n = c[0].hypot(c[1]);
            let w = if n <= HUBER_MM { 1.0 } else { HUBER_MM / n };
            for k in [2 * i, 2 * i + 1] {
                for a in 0..p {
                    jtr[a] += w * jac[(k, a)] * r0[k];
                    for b in 0..p {
                        jtj[(a, b)] += w * jac[(k, a)] * jac[(k, b)];
                    }
                }
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut m = jtj.clone();
            for a in 0..p {
                m[(a, a)] += lambda * jtj[(a, a)].max(1e-12);
            }
            let Some(delta) = m.lu().solve(&jtr) else {
                lambda *= 4.0;
                continue;
            };
            // Gauss–Newton: r + J·δ = 0 in the least-squares sense.
            let trial: Vec<f64> = best.iter().zip(delta.iter()).map(|(v, d)| v - d).collect();
            let l = loss(&trial);
            if l < current {
                improved = current - l > 1e-7 * current;
                best = trial;
                current = l;
                lambda = (lambda / 3.0).max(1e-7);
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    (best, current)
}

/// Differential evolution (rand/1/bin, F = 0.6, CR = 0.9) of `pop` candidates within
/// `bounds` for `generations`, from a seeded generator; returns the best candidate.
fn differential_evolution(
    loss: &mut impl FnMut(&[f64]) -> f64,
    bounds: &[(f64, f64)],
    pop: usize,
    generations: usize,
    seed: u64,
) -> Vec<f64> {
    use rand::Rng;
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut xs: Vec<Vec<f64>> = (0..pop)
        .map(|_| {
            bounds
                .iter()
                .map(|(lo, hi)| rng.random_range(*lo..=*hi))
                .collect()
        })
        .collect();
    let mut fs: Vec<f64> = xs.iter().map(|x| loss(x)).collect();
    for _ in 0..generations {
        for i in 0..pop {
            let pick = |rng: &mut Pcg64| loop {
                let k = rng.random_range(0..pop);
                if k != i {
                    break k;
                }
            };
            let (a, b, c) = (pick(&mut rng), pick(&mut rng), pick(&mut rng));
            let forced = rng.random_range(0..bounds.len());
            let trial: Vec<f64> = (0..bounds.len())
                .map(|j| {
                    if j == forced || rng.random_bool(0.9) {
                        let v = xs[a][j] + 0.6 * (xs[b][j] - xs[c][j]);
                        v.clamp(bounds[j].0, bounds[j].1)
                    } else {
                        xs[i][j]
                    }
                })
                .collect();
            let f = loss(&trial);
            if f <= fs[i] {
                xs[i] = trial;
                fs[i] = f;
            }
        }
    }
    let best = (0..pop)
        .min_by(|a, b| fs[*a].total_cmp(&fs[*b]))
        .unwrap_or(0);
    xs.swap_remove(best)
}
