//! One step of the world: move the magnet, drag the tool through the dead zone,
//! resolve tool–ball and ball–ball contacts, then re-place balls that reached an edge.

use crate::{Action, ConfigError, EdgeRule, WorldConfig};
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
        };
        world.magnet = world.clamp_to_magnet_range(magnet);
        world.tool = world.clamp_to_tool_range(tool);
        world.resize_scratch();
        Ok(world)
    }

    fn resize_scratch(&mut self) {
        let n = self.balls.len();
        self.report.start.resize(n, Point::origin());
        self.report.end.resize(n, Point::origin());
        self.report.replaced.resize(n, false);
        self.flagged.resize(n, false);
    }

    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    pub fn magnet(&self) -> Point {
        self.magnet
    }

    pub fn tool(&self) -> Point {
        self.tool
    }

    pub fn balls(&self) -> &[Point] {
        &self.balls
    }

    /// The report of the last step.
    pub fn report(&self) -> &StepReport {
        &self.report
    }

    /// Moves the magnet by one action and lets the world settle.
    pub fn step<R: Rng>(&mut self, action: Action, rng: &mut R) -> &StepReport {
        let target = self.magnet + action.direction() * self.cfg.step.0;
        self.move_magnet_to(target, rng)
    }

    /// Moves the magnet to `target` (clamped to its range) and lets the world settle.
    pub fn move_magnet_to<R: Rng>(&mut self, target: Point, rng: &mut R) -> &StepReport {
        self.report.start.copy_from_slice(&self.balls);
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
            }
        }
        &self.report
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

    /// The magnet travels up to a dead zone beyond the tool's range, so that the tool
    /// reaches every point of its range, corners included: were the magnet held to the
    /// tool's range, the tool would stay a dead zone short of each edge and a ball
    /// resting there could never be touched again.
    /// `p` moved into the range the magnet can reach: see [`clamp_to_magnet_range`].
    pub fn clamp_to_magnet_range(&self, p: Point) -> Point {
        clamp_to_magnet_range(&self.cfg, p)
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
