//! One step of the world: move the magnet, drag the tool through the dead zone,
//! resolve tool–ball and ball–ball contacts, then re-place balls that reached an edge.

use crate::{Action, ConfigError, EdgeRule, RigDynamics, WorldConfig};
use nalgebra::{Point2, Vector2};
use rand::Rng;

/// A position on the plane, in millimetres.
pub type Point = Point2<f64>;
/// A displacement on the plane, in millimetres.
pub type Vector = Vector2<f64>;

/// Overlaps smaller than this are contact, not penetration (float rounding).
const CONTACT_SLACK: f64 = 1e-9;
/// Contact passes per step; a jam of a few balls settles in 2–4.
const MAX_CONTACT_PASSES: usize = 64;
/// Random draws tried when looking for a free spot for a ball.
const PLACEMENT_TRIES: usize = 10_000;
/// The longest sub-step of the magnet in a rig world, mm: the stick-slip threshold is
/// crossed within a sub-step, so its error is at most this (the stage's 2 ms ticks at
/// 1,000 mm/min are 0.033 mm; a step is 2.2 mm).
const RIG_SUBSTEP_MM: f64 = 0.1;

/// What one step did to each ball, measured before any re-placement.
#[derive(Clone, Debug, Default)]
pub struct StepReport {
    start: Vec<Point>,
    end: Vec<Point>,
    replaced: Vec<bool>,
}

impl StepReport {
    /// Where ball `i` was before the step.
    pub fn start(&self, i: usize) -> Point {
        self.start[i]
    }

    /// Where the contacts left ball `i`, before any re-placement.
    pub fn end(&self, i: usize) -> Point {
        self.end[i]
    }

    /// Motion of ball `i` during the step, from its start to where the contacts left it.
    pub fn displacement(&self, i: usize) -> Vector {
        self.end[i] - self.start[i]
    }

    /// Whether ball `i` reached an edge and was put back at a random free position.
    pub fn was_replaced(&self, i: usize) -> bool {
        self.replaced[i]
    }

    pub fn replaced_count(&self) -> usize {
        self.replaced.iter().filter(|r| **r).count()
    }
}

/// The slide: magnet, tool and balls.
#[derive(Clone, Debug)]
pub struct World {
    cfg: WorldConfig,
    magnet: Point,
    tool: Point,
    balls: Vec<Point>,
    report: StepReport,
    /// A lower bound of the gap between the tool and the nearest ball: while the tool
    /// has moved less than this since the last contact check, it touches nothing.
    clearance: f64,
    // Scratch lists for contact resolution, kept to avoid allocating per step.
    moved: Vec<usize>,
    next_moved: Vec<usize>,
    flagged: Vec<bool>,
    /// The rig's state (used only with `cfg.rig`): see [`RigDynamics`].
    rig: RigState,
}

/// What a rig world remembers between calls.
#[derive(Clone, Debug, Default)]
struct RigState {
    /// The commanded position the per-axis gain scales about (the magnet's start).
    anchor: Point,
    /// The carriage before the range clamp: the backlash's play is measured from it.
    play: Point,
    /// Where the magnet really is: `play` within the magnet's range.
    carriage: Point,
    /// Whether the tool is sliding (kinetic) or at rest (static friction holds it).
    sliding: bool,
    /// The balls where the last settle left them: a ball's slide follows its motion since.
    settled: Vec<Point>,
}
/// `p` moved into the range the magnet can reach in `cfg`'s world (where the tool still
/// fits on the slide): where a stage's travel bounds stop a move.
pub fn clamp_to_magnet_range(cfg: &WorldConfig, p: Point) -> Point {
    let r = cfg.tool_radius() - cfg.dead_zone.0;
    Point::new(
        p.x.clamp(r, cfg.width.0 - r),
        p.y.clamp(r, cfg.height.0 - r),
    )
}

impl World {
    /// A world with the tool and every ball at random free positions.
    pub fn new<R: Rng>(cfg: WorldConfig, rng: &mut R) -> Result<World, ConfigError> {
        cfg.validate()?;
        let r = cfg.tool_radius();
        let tool = Point::new(
            rng.random_range(r..cfg.width.0 - r),
            rng.random_range(r..cfg.height.0 - r),
        );
        World::with_tool_at(cfg, tool, rng)
    }

    /// A world whose magnet and tool start at `tool`, the balls placed at random.
    pub fn with_tool_at<R: Rng>(
        cfg: WorldConfig,
        tool: Point,
        rng: &mut R,
    ) -> Result<World, ConfigError> {
        let mut world = World::from_parts(cfg, tool, tool, Vec::new())?;
        for _ in 0..world.cfg.objects {
            let p = world.free_position(rng);
            world.balls.push(p);
        }
        world.resize_scratch();
        Ok(world)
    }

    /// A world in a given layout (tests, replays). `balls.len()` overrides `cfg.objects`.
    pub fn from_parts(
        mut cfg: WorldConfig,
        magnet: Point,
        tool: Point,
        balls: Vec<Point>,
    ) -> Result<World, ConfigError> {
        if !balls.is_empty() {
            cfg.objects = balls.len();
        }
        cfg.validate()?;
        let mut world = World {
            cfg,
            magnet,
            tool,
            balls,
            report: StepReport::default(),
            clearance: f64::NEG_INFINITY,
            moved: Vec::new(),
            next_moved: Vec::new(),
            flagged: Vec::new(),
            rig: RigState::default(),
        };
        world.magnet = clamp_to_magnet_range(&world.cfg, magnet);
        world.tool = world.clamp_to_tool_range(tool);
        world.rig.anchor = world.magnet;
        world.rig.play = world.magnet;
        world.rig.carriage = world.magnet;
        world.resize_scratch();
        Ok(world)
    }

    fn resize_scratch(&mut self) {
        let n = self.balls.len();
        self.report.start.resize(n, Point::origin());
        self.report.end.resize(n, Point::origin());
        self.report.replaced.resize(n, false);
        self.flagged.resize(n, false);
        self.rig.settled.clone_from(&self.balls);
    }

    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// The magnet's commanded position: where the stage was told to go.
    pub fn magnet(&self) -> Point {
        self.magnet
    }

    /// Where the magnet really is: the commanded position through the rig's gain and
    /// backlash ([`RigDynamics`]); the commanded position in the paper's world.
    pub fn carriage(&self) -> Point {
        if self.cfg.rig.is_some() {
            self.rig.carriage
        } else {
            self.magnet
        }
    }

    /// Whether the tool is sliding after the magnet (always false in the paper's
    /// world, whose tool has no state between steps).
    pub fn tool_sliding(&self) -> bool {
        self.cfg.rig.is_some() && self.rig.sliding
    }

    /// Changes the dynamics (dead zone and rig options) of this world, keeping every
    /// position: domain randomisation draws a new world around a given one. Geometry and
    /// the number of balls stay; the magnet is kept within the new range.
    pub fn set_dynamics(
        &mut self,
        dead_zone: crate::Millimetres,
        rig: Option<RigDynamics>,
    ) -> Result<(), ConfigError> {
        let mut cfg = self.cfg.clone();
        cfg.dead_zone = dead_zone;
        cfg.rig = rig;
        cfg.validate()?;
        self.cfg = cfg;
        self.magnet = self.clamp_to_magnet_range(self.magnet);
        self.clearance = f64::NEG_INFINITY;
        Ok(())
    }

    pub fn tool(&self) -> Point {
        self.tool
    }

    /// Moves the magnet, the carriage (with its backlash play and gain anchor) and the
    /// tool by `d`, the balls staying: a replay re-bases its model on a tracked tool while
    /// keeping the hidden state (the carriage's offset from the tool) as the model left it.
    pub fn shift(&mut self, d: Vector) {
        self.magnet += d;
        self.tool += d;
        self.rig.anchor += d;
        self.rig.play += d;
        self.rig.carriage += d;
        self.clearance = f64::NEG_INFINITY;
    }

    pub fn balls(&self) -> &[Point] {
        &self.balls
    }

    /// The report of the last step.
    pub fn report(&self) -> &StepReport {
        &self.report
    }

    /// Moves the magnet by one action and lets the world settle (in a rig world, the
    /// step ends with the magnet at rest: [`World::settle`]).
    pub fn step<R: Rng>(&mut self, action: Action, rng: &mut R) -> &StepReport {
        let target = self.magnet + action.direction() * self.cfg.step.0;
        match self.cfg.rig {
            None => self.move_magnet_to(target, rng),
            Some(rig) => {
                self.report.start.copy_from_slice(&self.balls);
                self.travel_rig(target, &rig);
                self.settle_rig(&rig, rng);
                self.replace_at_edges(rng);
                &self.report
            }
        }
    }

    /// The magnet has come to rest (a stage moved by [`World::move_magnet_to`] in small
    /// pieces calls this when its motion ends; [`World::step`] does it itself): in a rig
    /// world a sliding tool catches up and overshoots and moved balls slide on. The
    /// paper's world has nothing to do.
    pub fn settle<R: Rng>(&mut self, rng: &mut R) -> &StepReport {
        self.report.start.copy_from_slice(&self.balls);
        if let Some(rig) = self.cfg.rig {
            self.settle_rig(&rig, rng);
        }
        self.replace_at_edges(rng);
        &self.report
    }

    /// Moves the magnet to `target` (clamped to its range) and lets the world settle.
    /// In a rig world the motion goes on: nothing settles until [`World::settle`].
    pub fn move_magnet_to<R: Rng>(&mut self, target: Point, rng: &mut R) -> &StepReport {
        self.report.start.copy_from_slice(&self.balls);
        if let Some(rig) = self.cfg.rig {
            self.travel_rig(target, &rig);
            self.replace_at_edges(rng);
            return &self.report;
        }
        // The tool moves in sub-steps of at most a ball radius: then no contact goes
        // deeper than half its reach, so each is resolved towards the side it came
        // from, whatever the step length. (The default axis move is one sub-step.)
        let start = self.magnet;
        let target = self.clamp_to_magnet_range(target);
        let travel = (target - start).norm_squared().sqrt();
        let substeps = ceil_to_count(travel / self.cfg.ball_radius());
        for k in 1..=substeps {
            self.magnet = start + (target - start) * (k as f64 / substeps as f64);
            // Balls were at rest and apart after the last step: only a moving tool
            // can create a contact.
            let moved = self.follow_magnet();
            if moved > 0.0 {
                // The tool can reach no ball before it has used up its clearance.
                self.clearance -= moved;
                if self.clearance <= 0.0 {
                    self.resolve_contacts();
                }
            }
        }
        self.replace_at_edges(rng);
        &self.report
    }

    /// Records where the motion left each ball and puts back those at an edge.
    fn replace_at_edges<R: Rng>(&mut self, rng: &mut R) {
        // A ball is put back once it is at or beyond these bounds of its centre.
        let inset = match self.cfg.edge_rule {
            EdgeRule::Disc => self.cfg.ball_radius(),
            EdgeRule::Centre => 0.0,
        };
        let (w, h) = (self.cfg.width.0 - inset, self.cfg.height.0 - inset);
        for i in 0..self.balls.len() {
            let p = self.balls[i];
            self.report.end[i] = p;
            let outside = p.x <= inset || p.y <= inset || p.x >= w || p.y >= h;
            self.report.replaced[i] = outside;
            if outside {
                self.balls[i] = self.free_position(rng);
                self.clearance = f64::NEG_INFINITY;
                // A ball put back has not moved: it does not slide at the next settle.
                if let Some(p) = self.rig.settled.get_mut(i) {
                    *p = self.balls[i];
                }
            }
        }
    }

    /// The dead zone: the tool stays until the magnet is further than `dead_zone` from
    /// it, then is dragged along the line towards the magnet, trailing it at that distance,
    /// and stopped by the edges of the slide. Returns how far the tool moved.
    fn follow_magnet(&mut self) -> f64 {
        let lead = self.magnet - self.tool;
        let dz = self.cfg.dead_zone.0;
        let dist2 = lead.norm_squared();
        if dist2 <= dz * dz {
            return 0.0;
        }
        let dist = dist2.sqrt();
        let dragged = self.tool + lead * ((dist - dz) / dist);
        let held = self.clamp_to_tool_range(dragged);
        if held == dragged {
            self.tool = dragged;
            return dist - dz;
        }
        let moved = (held - self.tool).norm();
        self.tool = held;
        moved
    }

    /// A rig world's motion towards `target`: the carriage follows the command through
    /// gain and backlash, the tool sticks, slips and lags (see [`RigDynamics`]), in
    /// sub-steps short enough that the stage's tick size does not change the outcome.
    fn travel_rig(&mut self, target: Point, rig: &RigDynamics) {
        let start = self.magnet;
        let target = self.clamp_to_magnet_range(target);
        let travel = (target - start).norm();
        let substeps = ceil_to_count(travel / RIG_SUBSTEP_MM.min(self.cfg.ball_radius())).max(1);
        for k in 1..=substeps {
            self.magnet = start + (target - start) * (k as f64 / substeps as f64);
            let from = self.rig.carriage;
            self.move_carriage(rig);
            let moved = self.follow_carriage(rig, from);
            if moved > 0.0 {
                self.clearance -= moved;
                if self.clearance <= 0.0 {
                    self.resolve_contacts();
                }
            }
        }
    }

    /// The carriage for the current command: scaled by the per-axis gain about the
    /// anchor, then held by each axis's backlash until the command takes up the play.
    fn move_carriage(&mut self, rig: &RigDynamics) {
        let a = self.rig.anchor;
        let driven = Point::new(
            a.x + rig.gain_x * (self.magnet.x - a.x),
            a.y + rig.gain_y * (self.magnet.y - a.y),
        );
        let take_up = |play: f64, driven: f64, backlash: f64| {
            let half = backlash / 2.0;
            play.clamp(driven - half, driven + half)
        };
        self.rig.play = Point::new(
            take_up(self.rig.play.x, driven.x, rig.backlash_x),
            take_up(self.rig.play.y, driven.y, rig.backlash_y),
        );
        self.rig.carriage = clamp_to_magnet_range(&self.cfg, self.rig.play);
    }

    /// Stick, slip and lag: a resting tool breaks away beyond `breakaway`; a sliding one
    /// trails the carriage at `dead_zone`, its excess gap relaxing over `lag` mm of
    /// carriage travel, and stops when the carriage comes back within `dead_zone`.
    /// `from` is the carriage before this sub-step. Returns how far the tool moved.
    fn follow_carriage(&mut self, rig: &RigDynamics, from: Point) -> f64 {
        let dz = self.cfg.dead_zone.0;
        let carriage = self.rig.carriage;
        let before = (from - self.tool).norm();
        let lead = carriage - self.tool;
        let dist = lead.norm();
        if self.rig.sliding && dist <= dz {
            self.rig.sliding = false;
        } else if !self.rig.sliding && dist > rig.breakaway_mm(dz) {
            self.rig.sliding = true;
        }
        if !self.rig.sliding {
            return 0.0;
        }
        // The excess gap follows d e / d s = (gap growth per mm) - e / lag over the
        // sub-step's travel s, solved exactly for a constant growth rate, so that the
        // trail does not depend on how the travel is cut up.
        let excess = (before - dz).max(0.0);
        let travel = (carriage - from).norm();
        let excess = if rig.lag > 0.0 && travel > 0.0 {
            let keep = (-travel / rig.lag).exp();
            let growth = (dist - before) / travel;
            excess * keep + growth * rig.lag * (1.0 - keep)
        } else {
            0.0
        };
        let trail = (dz + excess.max(0.0)).min(dist);
        self.pull_tool_to(carriage, trail)
    }

    /// Moves the tool along the line towards `towards` until it is `distance` from it,
    /// held by the edges of the slide. Returns how far it moved.
    fn pull_tool_to(&mut self, towards: Point, distance: f64) -> f64 {
        let lead = towards - self.tool;
        let dist = lead.norm();
        if dist <= distance || dist == 0.0 {
            return 0.0;
        }
        let held = self.clamp_to_tool_range(self.tool + lead * ((dist - distance) / dist));
        let moved = (held - self.tool).norm();
        self.tool = held;
        moved
    }

    /// The end of a motion in a rig world: a sliding tool catches up to the dead zone
    /// and overshoots, comes to rest; each ball moved since the last settle slides on.
    fn settle_rig<R: Rng>(&mut self, rig: &RigDynamics, rng: &mut R) {
        if self.rig.sliding {
            let rest = (self.cfg.dead_zone.0 - rig.overshoot).max(0.0);
            if self.pull_tool_to(self.rig.carriage, rest) > 0.0 {
                self.resolve_contacts();
            }
            self.rig.sliding = false;
        }
        if rig.ball_slide > 0.0 {
            self.slide_balls(rig, rng);
        }
        self.rig.settled.clone_from(&self.balls);
        self.clearance = f64::NEG_INFINITY;
    }

    /// Each ball that moved since the last settle slides on along that motion, in
    /// pieces of at most a ball radius, pushing the balls it meets (never the tool).
    fn slide_balls<R: Rng>(&mut self, rig: &RigDynamics, rng: &mut R) {
        let r = self.cfg.ball_radius();
        for i in 0..self.balls.len() {
            let motion = self.balls[i] - self.rig.settled[i];
            let moved = motion.norm();
            if moved <= CONTACT_SLACK {
                continue;
            }
            let jitter = if rig.ball_slide_jitter > 0.0 {
                rig.ball_slide_jitter * rng.random_range(-1.0..=1.0)
            } else {
                0.0
            };
            let slide = rig.ball_slide * (1.0 + jitter);
            let pieces = ceil_to_count(slide / r);
            let piece = motion * (slide / moved / pieces as f64);
            for _ in 0..pieces {
                self.balls[i] += piece;
                self.relax_from(i);
            }
        }
    }

    /// Separates every overlap a move of ball `i` made, as [`World::resolve_contacts`]
    /// does for the tool: balls push balls, and the tool, at rest, pushes back.
    fn relax_from(&mut self, i: usize) {
        let tool_reach = self.cfg.tool_radius() + self.cfg.ball_radius();
        let ball_reach = 2.0 * self.cfg.ball_radius();
        self.moved.clear();
        self.moved.push(i);
        let mut passes = 0;
        while !self.moved.is_empty() && passes < MAX_CONTACT_PASSES {
            passes += 1;
            self.next_moved.clear();
            for k in 0..self.moved.len() {
                let i = self.moved[k];
                if push_out_of_tool(self.tool, &mut self.balls[i], tool_reach) {
                    self.flag(i);
                }
                for j in 0..self.balls.len() {
                    if j != i && self.separate_balls(i, j, ball_reach) {
                        self.flag(i);
                        self.flag(j);
                    }
                }
            }
            for k in 0..self.next_moved.len() {
                self.flagged[self.next_moved[k]] = false;
            }
            std::mem::swap(&mut self.moved, &mut self.next_moved);
        }
    }

    /// The magnet travels up to a dead zone beyond the tool's range, so that the tool
    /// reaches every point of its range, corners included: were the magnet held to the
    /// tool's range, the tool would stay a dead zone short of each edge and a ball
    /// resting there could never be touched again.
    /// `p` moved into the range the magnet can reach: see [`clamp_to_magnet_range`].
    /// In a rig world the range is of the command that brings the carriage (through
    /// gain and backlash) to the magnet's range: a stage whose steps/mm are off still
    /// reaches every edge, or balls parked there could never be pushed again (measured:
    /// with gain 0.95 about a start mid-slide, training rewards fell to 0 for 200 k steps).
    pub fn clamp_to_magnet_range(&self, p: Point) -> Point {
        let Some(rig) = &self.cfg.rig else {
            return clamp_to_magnet_range(&self.cfg, p);
        };
        let r = self.cfg.tool_radius() - self.cfg.dead_zone.0;
        let a = self.rig.anchor;
        let axis = |p: f64, a: f64, gain: f64, backlash: f64, side: f64| {
            let lo = a + (r - backlash / 2.0 - a) / gain;
            let hi = a + (side - r + backlash / 2.0 - a) / gain;
            p.clamp(lo, hi)
        };
        Point::new(
            axis(p.x, a.x, rig.gain_x, rig.backlash_x, self.cfg.width.0),
            axis(p.y, a.y, rig.gain_y, rig.backlash_y, self.cfg.height.0),
        )
    }

    /// The tool stays where the whole of it is on the slide.
    fn clamp_to_tool_range(&self, p: Point) -> Point {
        let r = self.cfg.tool_radius();
        Point::new(
            p.x.clamp(r, self.cfg.width.0 - r),
            p.y.clamp(r, self.cfg.height.0 - r),
        )
    }

    /// Pushes balls out of the tool (which is driven, so never yields) and out of each
    /// other (equal masses, so each moves half), until nothing overlaps.
    fn resolve_contacts(&mut self) {
        let tool_reach = self.cfg.tool_radius() + self.cfg.ball_radius();
        let ball_reach = 2.0 * self.cfg.ball_radius();
        self.moved.clear();
        let mut nearest_gap2 = f64::INFINITY;
        for i in 0..self.balls.len() {
            let d2 = (self.balls[i] - self.tool).norm_squared();
            if d2 < (tool_reach - CONTACT_SLACK).powi(2) {
                push_out_of_tool(self.tool, &mut self.balls[i], tool_reach);
                self.moved.push(i);
            } else {
                nearest_gap2 = nearest_gap2.min(d2);
            }
        }
        // A ball that moved touches the tool (or was pushed by one that does): no
        // clearance. Otherwise it is the gap to the nearest ball.
        self.clearance = if self.moved.is_empty() {
            nearest_gap2.sqrt() - tool_reach
        } else {
            0.0
        };
        let mut passes = 0;
        while !self.moved.is_empty() && passes < MAX_CONTACT_PASSES {
            passes += 1;
            self.next_moved.clear();
            for k in 0..self.moved.len() {
                let i = self.moved[k];
                for j in 0..self.balls.len() {
                    if j != i && self.separate_balls(i, j, ball_reach) {
                        self.flag(i);
                        self.flag(j);
                    }
                }
            }
            for k in 0..self.next_moved.len() {
                let i = self.next_moved[k];
                push_out_of_tool(self.tool, &mut self.balls[i], tool_reach);
                self.flagged[i] = false;
            }
            std::mem::swap(&mut self.moved, &mut self.next_moved);
        }
    }

    fn flag(&mut self, i: usize) {
        if !self.flagged[i] {
            self.flagged[i] = true;
            self.next_moved.push(i);
        }
    }

    fn separate_balls(&mut self, i: usize, j: usize, reach: f64) -> bool {
        let d = self.balls[j] - self.balls[i];
        let dist2 = d.norm_squared();
        if dist2 >= (reach - CONTACT_SLACK).powi(2) {
            return false;
        }
        let dist = dist2.sqrt();
        let normal = if dist > 0.0 { d / dist } else { Vector::x() };
        let half = (reach - dist) / 2.0;
        self.balls[i] -= normal * half;
        self.balls[j] += normal * half;
        true
    }

    /// A uniformly random spot where a ball lies wholly on the plane and touches nothing.
    fn free_position<R: Rng>(&self, rng: &mut R) -> Point {
        let r = self.cfg.ball_radius();
        let tool_reach = self.cfg.tool_radius() + r;
        let mut p = Point::origin();
        for _ in 0..PLACEMENT_TRIES {
            p = Point::new(
                rng.random_range(r..self.cfg.width.0 - r),
                rng.random_range(r..self.cfg.height.0 - r),
            );
            let clear_of_tool = (p - self.tool).norm_squared() >= tool_reach * tool_reach;
            let clear_of_balls = self
                .balls
                .iter()
                .all(|b| (p - b).norm_squared() >= 4.0 * r * r);
            if clear_of_tool && clear_of_balls {
                break;
            }
        }
        p
    }
}

fn push_out_of_tool(tool: Point, ball: &mut Point, reach: f64) -> bool {
    let d = *ball - tool;
    let dist2 = d.norm_squared();
    if dist2 >= (reach - CONTACT_SLACK).powi(2) {
        return false;
    }
    let dist = dist2.sqrt();
    let normal = if dist > 0.0 { d / dist } else { Vector::x() };
    *ball = tool + normal * reach;
    true
}

/// `x.ceil()` as a count of at least 1, without the libm call `f64::ceil` makes on
/// baseline x86-64 (it showed in training profiles).
fn ceil_to_count(x: f64) -> usize {
    let n = x as usize;
    (if (n as f64) < x { n + 1 } else { n }).max(1)
}
