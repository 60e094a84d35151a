//! Balls in contact (issue 26): a ball touching the tool or 0–1 mm from it, all around it, and
//! balls touching one another, on the realistic and the flat camera and over random
//! conditions. What is measured is the error and its bias along the line to the neighbour
//! (positive: towards it), the error these balls' pushing depends on.

use super::{Rig, condition, describe, nearest, seed};
use nalgebra::{Point2, Vector2};
use pushq_camera::RenderConfig;
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use std::f64::consts::TAU;

/// Balls measured next to a neighbour: their error, its component towards the neighbour, by
/// direction of the neighbour (eight sectors of 45° from +x), and the free balls of the same
/// frames.
#[derive(Default)]
struct Contact {
    n: usize,
    missed: usize,
    err: f64,
    max: f64,
    towards: f64,
    sectors: [(f64, usize); 8],
    free_n: usize,
    free_err: f64,
}

impl Contact {
    fn add(&mut self, found: Option<Point2<f64>>, truth: Point2<f64>, neighbour: Point2<f64>) {
        self.n += 1;
        let Some(p) = found else {
            self.missed += 1;
            return;
        };
        let d = p - truth;
        let u = (neighbour - truth).normalize();
        let e = d.norm();
        self.err += e;
        self.max = self.max.max(e);
        self.towards += d.dot(&u);
        let sector = ((u.y.atan2(u.x).rem_euclid(TAU) / TAU * 8.0) as usize).min(7);
        self.sectors[sector].0 += d.dot(&u);
        self.sectors[sector].1 += 1;
    }

    fn add_free(&mut self, found: Option<Point2<f64>>, truth: Point2<f64>) {
        if let Some(p) = found {
            self.free_n += 1;
            self.free_err += (p - truth).norm();
        }
    }

    fn mean(&self) -> f64 {
        self.err / (self.n - self.missed).max(1) as f64
    }

    fn bias(&self) -> f64 {
        self.towards / (self.n - self.missed).max(1) as f64
    }

    /// The largest sector bias in magnitude, over sectors with at least 8 balls.
    fn worst_sector(&self) -> f64 {
        self.sectors
            .iter()
            .filter(|s| s.1 >= 8)
            .map(|s| s.0 / s.1 as f64)
            .fold(0.0, |w: f64, b| if b.abs() > w.abs() { b } else { w })
    }

    fn line(&self, what: &str) -> String {
        let sectors: Vec<String> = self
            .sectors
            .iter()
            .map(|s| format!("{:+.3}", s.0 / s.1.max(1) as f64))
            .collect();
        format!(
            "{what}: {} balls ({} not within 1 px), mean error {:.4} px, max {:.3} px, \
             towards the neighbour {:+.4} px (by its direction, 45° sectors from +x: {}); \
             free balls of the same frames {} at {:.4} px",
            self.n,
            self.missed,
            self.mean(),
            self.max,
            self.bias(),
            sectors.join(" "),
            self.free_n,
            self.free_err / self.free_n.max(1) as f64
        )
    }
}

/// The tracked ball within 1 px of `truth` (pixels), if any.
fn found(result: &pushq_vision::TrackResult, truth: Point2<f64>) -> Option<Point2<f64>> {
    nearest(result, truth)
        .filter(|&(e, _)| e < 1.0)
        .map(|(_, k)| result.balls[k].px)
}

/// Up to `count` balls at random places inside the image, `gap` mm clear of `taken` and of
/// one another.
fn free_balls(
    rng: &mut Pcg64Mcg,
    rig: &Rig,
    taken: &[(Point2<f64>, f64)],
    count: usize,
    gap: f64,
) -> Vec<Point2<f64>> {
    let rb = rig.world.ball_radius();
    let mut out: Vec<Point2<f64>> = Vec::new();
    for _ in 0..200 {
        if out.len() == count {
            break;
        }
        let p = Point2::new(
            rng.random_range(0.0..rig.world.width.0),
            rng.random_range(0.0..rig.world.height.0),
        );
        let clear = taken.iter().all(|&(q, r)| (p - q).norm() >= r + rb + gap)
            && out.iter().all(|q| (p - q).norm() >= 2.0 * rb + gap);
        if rig.inside(p) && clear {
            out.push(p);
        }
    }
    out
}

/// `frames` frames of the tool with three balls around it, 120° apart from a random angle
/// (±15°), each `gap()` mm from its rim, and five free balls elsewhere.
fn around_the_tool(
    rig: &mut Rig,
    rng: &mut Pcg64Mcg,
    frames: usize,
    gap: impl Fn(&mut Pcg64Mcg) -> f64,
) -> Contact {
    let (rt, rb) = (rig.world.tool_radius(), rig.world.ball_radius());
    let mut c = Contact::default();
    let mut done = 0;
    while done < frames {
        // The whole tool in view, as the stage keeps it.
        let tool = Point2::new(
            rng.random_range(rt + 0.5..rig.world.width.0 - rt - 0.5),
            rng.random_range(rt + 0.5..rig.world.height.0 - rt - 0.5),
        );
        let a0 = rng.random_range(0.0..TAU);
        let ring: Vec<Point2<f64>> = (0..3)
            .map(|k| {
                let a = a0 + TAU * f64::from(k) / 3.0 + rng.random_range(-0.26..0.26);
                tool + Vector2::new(a.cos(), a.sin()) * (rt + rb + gap(rng))
            })
            .collect();
        if !ring.iter().all(|&b| rig.inside(b)) {
            continue;
        }
        let mut taken: Vec<(Point2<f64>, f64)> = ring.iter().map(|&b| (b, rb)).collect();
        taken.push((tool, rt));
        let free = free_balls(rng, rig, &taken, 5, 3.0);
        let balls: Vec<Point2<f64>> = ring.iter().chain(&free).copied().collect();
        let result = rig.track(Some(tool), &balls);
        let tool_px = rig.model.plane_to_pixel(tool);
        for &b in &ring {
            let p = rig.model.plane_to_pixel(b);
            c.add(found(&result, p), p, tool_px);
        }
        for &b in &free {
            let p = rig.model.plane_to_pixel(b);
            c.add_free(found(&result, p), p);
        }
        done += 1;
    }
    c
}

/// `frames` frames of four pairs of balls `gap()` mm apart at random orientations, the tool
/// and two free balls elsewhere.
fn pairs(
    rig: &mut Rig,
    rng: &mut Pcg64Mcg,
    frames: usize,
    gap: impl Fn(&mut Pcg64Mcg) -> f64,
) -> Contact {
    let (rt, rb) = (rig.world.tool_radius(), rig.world.ball_radius());
    let mut c = Contact::default();
    for _ in 0..frames {
        let mut taken: Vec<(Point2<f64>, f64)> = Vec::new();
        let mut pairs: Vec<(Point2<f64>, Point2<f64>)> = Vec::new();
        for _ in 0..200 {
            if pairs.len() == 4 {
                break;
            }
            let a = Point2::new(
                rng.random_range(0.0..rig.world.width.0),
                rng.random_range(0.0..rig.world.height.0),
            );
            let angle = rng.random_range(0.0..TAU);
            let b = a + Vector2::new(angle.cos(), angle.sin()) * (2.0 * rb + gap(rng));
            let clear = |p: Point2<f64>| taken.iter().all(|&(q, r)| (p - q).norm() >= r + rb + 3.0);
            if rig.inside(a) && rig.inside(b) && clear(a) && clear(b) {
                taken.push((a, rb));
                taken.push((b, rb));
                pairs.push((a, b));
            }
        }
        let tool = free_balls(rng, rig, &taken, 1, rt - rb + 3.0)
            .first()
            .copied();
        if let Some(t) = tool {
            taken.push((t, rt));
        }
        let free = free_balls(rng, rig, &taken, 2, 3.0);
        let balls: Vec<Point2<f64>> = pairs
            .iter()
            .flat_map(|&(a, b)| [a, b])
            .chain(free.iter().copied())
            .collect();
        let result = rig.track(tool, &balls);
        for &(a, b) in &pairs {
            let (pa, pb) = (rig.model.plane_to_pixel(a), rig.model.plane_to_pixel(b));
            c.add(found(&result, pa), pa, pb);
            c.add(found(&result, pb), pb, pa);
        }
        for &b in &free {
            let p = rig.model.plane_to_pixel(b);
            c.add_free(found(&result, p), p);
        }
    }
    c
}

/// The bounds of issue 26 on a camera: every ball found within 1 px, mean error ≤ `err` px,
/// bias towards or away from the neighbour ≤ `bias` px overall and ≤ `sector` px in every
/// 45° sector of directions.
fn check(c: &Contact, what: &str, err: f64, bias: f64, sector: f64) {
    assert_eq!(c.missed, 0, "{what}: balls not within 1 px");
    assert!(c.mean() <= err, "{what}: mean error {} px", c.mean());
    assert!(c.bias().abs() <= bias, "{what}: bias {} px", c.bias());
    assert!(
        c.worst_sector().abs() <= sector,
        "{what}: bias {} px in one direction",
        c.worst_sector()
    );
}

/// The two camera looks: a camera profile's name and its settings.
type Profile = (&'static str, fn() -> RenderConfig);

const PROFILES: [Profile; 2] = [
    ("realistic", RenderConfig::realistic),
    ("flat", RenderConfig::flat),
];

#[test]
fn balls_touching_or_near_the_tool_on_both_camera_profiles() {
    let mut rng = Pcg64Mcg::seed_from_u64(seed("tool_contact"));
    for (name, profile) in PROFILES {
        for (w, h) in [(768, 576), (1280, 1024)] {
            let camera = profile();
            let mut rig = Rig::new(camera, w, h, 8);
            let touching = around_the_tool(&mut rig, &mut rng, 60, |_| 0.0);
            let near = around_the_tool(&mut rig, &mut rng, 60, |r| r.random_range(0.0..=1.0));
            eprintln!(
                "{name} {w}x{h}:\n  {}\n  {}",
                touching.line("touching the tool"),
                near.line("0–1 mm from the tool")
            );
            check(
                &touching,
                &format!("{name} {w}x{h} touching"),
                0.25,
                0.1,
                0.15,
            );
            check(&near, &format!("{name} {w}x{h} 0–1 mm"), 0.25, 0.1, 0.15);
        }
    }
}

#[test]
fn balls_touching_the_tool_over_random_conditions() {
    let mut rng = Pcg64Mcg::seed_from_u64(seed("tool_contact_conditions"));
    for case in 0..6 {
        let (w, h) = super::SIZES[rng.random_range(0..super::SIZES.len())];
        let camera = condition(&mut rng);
        let mut rig = Rig::new(camera, w, h, 8);
        let c = around_the_tool(&mut rig, &mut rng, 40, |r| {
            if r.random_bool(0.5) {
                0.0
            } else {
                r.random_range(0.0..=1.0)
            }
        });
        eprintln!(
            "case {case}: {}\n  {}",
            describe(&camera, w, h, 8),
            c.line("0–1 mm from the tool (half touching)")
        );
        check(&c, &format!("case {case}"), 0.3, 0.1, 0.2);
    }
}

#[test]
fn touching_balls_along_their_line_on_both_profiles_and_random_conditions() {
    let mut rng = Pcg64Mcg::seed_from_u64(seed("ball_contact"));
    for case in 0..8 {
        let ((w, h), camera, name) = match case {
            0 => (
                (768, 576),
                RenderConfig::realistic(),
                "realistic".to_string(),
            ),
            1 => ((768, 576), RenderConfig::flat(), "flat".to_string()),
            _ => {
                let size = super::SIZES[rng.random_range(0..super::SIZES.len())];
                let camera = condition(&mut rng);
                (size, camera, describe(&camera, size.0, size.1, 10))
            }
        };
        let mut rig = Rig::new(camera, w, h, 10);
        let touching = pairs(&mut rig, &mut rng, 30, |_| 0.0);
        let near = pairs(&mut rig, &mut rng, 30, |r| r.random_range(0.0..=1.0));
        eprintln!(
            "case {case}: {name} {w}x{h}\n  {}\n  {}",
            touching.line("touching pairs"),
            near.line("pairs 0–1 mm apart")
        );
        check(&touching, &format!("case {case} touching"), 0.3, 0.1, 0.2);
        check(&near, &format!("case {case} 0–1 mm"), 0.3, 0.1, 0.2);
    }
}
