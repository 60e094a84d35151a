//! The simulated rig without any transport: world + camera + renderer, producing the
//! frame header, pixels and ground truth of the current state, and applying moves.

use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_messages::{FrameHeader, GroundTruth, MAX_BALLS, Timestamps};
use pushq_world::{Action, ConfigError, Millimetres, StepReport, World, WorldConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// Everything that defines a simulated rig.
#[derive(Clone, Debug, PartialEq)]
pub struct SimSettings {
    pub world: WorldConfig,
    pub seed: u64,
    /// Image size in pixels; the plane fills the image exactly.
    pub width: u32,
    pub height: u32,
    /// The camera's look (`RenderConfig::realistic()` or `flat()`); its seed is replaced by one
    /// derived from `seed`.
    pub camera: RenderConfig,
    /// Start the magnet and tool at the plane's centre (where a stage that follows a
    /// GRBL controller has its machine origin) instead of at random.
    pub tool_at_centre: bool,
}

/// A rig that cannot be simulated.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    World(#[from] ConfigError),
    #[error("world.objects: expected at most {MAX_BALLS} (MAX_BALLS of pushq/truth), got {0}")]
    TooManyObjects(usize),
    #[error("image size: expected width and height of 1 to 16384 pixels, got {0}x{1}")]
    ImageSize(u32, u32),
    #[error(transparent)]
    Render(#[from] pushq_camera::RenderError),
}

/// Largest image side accepted (keeps `stride * height` far from overflow and the
/// shared-memory reservation sane).
const MAX_SIDE: u32 = 16_384;

/// The world at one instant, as a delayed camera later shows it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Snapshot {
    pub magnet: Point2<f64>,
    pub tool: Point2<f64>,
    pub balls: Vec<Point2<f64>>,
    /// Balls re-placed since the snapshot before, one bit per ball.
    pub replaced: u64,
}

/// The balls a step re-placed, one bit per ball.
fn replaced_bits(report: &StepReport, balls: usize) -> u64 {
    (0..balls)
        .filter(|&i| report.was_replaced(i))
        .fold(0, |bits, i| bits | 1 << i)
}

fn render_scene(
    renderer: &mut Renderer,
    camera: &CameraModel,
    layout: FrameLayout,
    cfg: &WorldConfig,
    tool: Point2<f64>,
    balls: &[Point2<f64>],
    pixels: &mut [u8],
) -> Result<(), SimError> {
    let scene = Scene {
        tool: Some(Disc {
            centre: tool,
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls,
        ball_radius: Millimetres(cfg.ball_radius()),
    };
    renderer.render(camera, &scene, pixels, layout)?;
    Ok(())
}

pub struct Simulator {
    world: World,
    rng: Pcg64Mcg,
    camera: CameraModel,
    renderer: Renderer,
    layout: FrameLayout,
    /// Balls re-placed since the last [`Simulator::truth`] taken, one bit per ball.
    replaced: u64,
}

impl Simulator {
    pub fn new(settings: &SimSettings) -> Result<Simulator, SimError> {
        if settings.world.objects > MAX_BALLS {
            return Err(SimError::TooManyObjects(settings.world.objects));
        }
        let (w, h) = (settings.width, settings.height);
        if !(1..=MAX_SIDE).contains(&w) || !(1..=MAX_SIDE).contains(&h) {
            return Err(SimError::ImageSize(w, h));
        }
        let mut rng = Pcg64Mcg::seed_from_u64(settings.seed);
        let world = if settings.tool_at_centre {
            let (w, h) = (settings.world.width.get(), settings.world.height.get());
            World::with_tool_at(
                settings.world.clone(),
                Point2::new(w / 2.0, h / 2.0),
                &mut rng,
            )?
        } else {
            World::new(settings.world.clone(), &mut rng)?
        };
        let camera = CameraModel::for_plane(
            settings.world.width.get(),
            settings.world.height.get(),
            w as usize,
            h as usize,
        );
        let renderer = Renderer::new(RenderConfig {
            // Different stream from the world's, still reproducible from one seed.
            seed: settings.seed ^ 0x5eed_0fc0_ffee,
            ..settings.camera
        });
        Ok(Simulator {
            world,
            rng,
            camera,
            renderer,
            layout: FrameLayout::packed(w as usize, h as usize),
            replaced: 0,
        })
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Bytes of one frame (`stride * height`).
    pub fn frame_bytes(&self) -> usize {
        self.layout.stride * self.layout.height
    }

    /// The Grey8 header of frame `seq`; `captured` is filled in by the caller.
    pub fn header(&self, seq: u64) -> FrameHeader {
        FrameHeader::grey8(
            seq,
            Timestamps::NONE,
            self.layout.width as u32,
            self.layout.height as u32,
        )
    }

    /// Draws the current world into `pixels` (`frame_bytes()` long, e.g. a loaned
    /// shared-memory slice): dark tool, light balls, noisy grey background.
    pub fn render(&mut self, pixels: &mut [u8]) -> Result<(), SimError> {
        let tool = self.world.tool();
        let balls = self.world.balls();
        render_scene(
            &mut self.renderer,
            &self.camera,
            self.layout,
            self.world.config(),
            tool,
            balls,
            pixels,
        )
    }

    /// Draws `snapshot` (an earlier state of this world) as [`Simulator::render`] draws
    /// the current one.
    pub fn render_snapshot(
        &mut self,
        snapshot: &Snapshot,
        pixels: &mut [u8],
    ) -> Result<(), SimError> {
        render_scene(
            &mut self.renderer,
            &self.camera,
            self.layout,
            self.world.config(),
            snapshot.tool,
            &snapshot.balls,
            pixels,
        )
    }

    /// Ground truth of the current world for frame `seq`; the next truth reports only
    /// the balls re-placed after this one.
    pub fn truth(&mut self, seq: u64, stamps: Timestamps) -> GroundTruth {
        let replaced = std::mem::take(&mut self.replaced);
        self.truth_of(
            self.world.magnet(),
            self.world.tool(),
            self.world.balls(),
            replaced,
            seq,
            stamps,
        )
    }

    /// Ground truth of `snapshot` for frame `seq`, with the balls it says were re-placed.
    pub fn snapshot_truth(&self, snapshot: &Snapshot, seq: u64, stamps: Timestamps) -> GroundTruth {
        self.truth_of(
            snapshot.magnet,
            snapshot.tool,
            &snapshot.balls,
            snapshot.replaced,
            seq,
            stamps,
        )
    }

    fn truth_of(
        &self,
        magnet: Point2<f64>,
        tool: Point2<f64>,
        balls: &[Point2<f64>],
        replaced: u64,
        seq: u64,
        stamps: Timestamps,
    ) -> GroundTruth {
        let mut t = GroundTruth::empty(seq, stamps);
        let xy = |p: Point2<f64>| [p.x, p.y];
        t.magnet_mm = xy(magnet);
        t.tool_mm = xy(tool);
        t.tool_px = xy(self.camera.plane_to_pixel(tool));
        // `new` refused more than MAX_BALLS balls.
        t.ball_count = balls.len() as u32;
        for (i, b) in balls.iter().enumerate() {
            t.balls_mm[i] = xy(*b);
            t.balls_px[i] = xy(self.camera.plane_to_pixel(*b));
        }
        t.replaced = replaced;
        t
    }

    /// Copies the current world into `into` (reusing its allocation), with the balls
    /// re-placed since the last snapshot or truth taken.
    pub fn snapshot(&mut self, into: &mut Snapshot) {
        into.magnet = self.world.magnet();
        into.tool = self.world.tool();
        into.balls.clear();
        into.balls.extend_from_slice(self.world.balls());
        into.replaced = std::mem::take(&mut self.replaced);
    }

    /// Moves the magnet by `action` at once and lets the world come to rest (`None` =
    /// STOP: nothing moves).
    pub fn apply(&mut self, action: Option<Action>) {
        let Some(action) = action else {
            return;
        };
        let target = self.step_target(self.world.magnet(), action);
        self.move_magnet_to(target);
        self.settle();
    }

    /// Where one step of `action` from `from` takes the magnet, within its range.
    pub fn step_target(&self, from: Point2<f64>, action: Action) -> Point2<f64> {
        let step = self.world.config().step.get();
        self.world
            .clamp_to_magnet_range(from + action.direction() * step)
    }

    /// Moves the magnet to `target` (part of a stage's motion, or a whole step), the
    /// tool and balls following.
    pub fn move_magnet_to(&mut self, target: Point2<f64>) {
        if target == self.world.magnet() {
            return;
        }
        let n = self.world.balls().len();
        let report = self.world.move_magnet_to(target, &mut self.rng);
        self.replaced |= replaced_bits(report, n);
    }

    /// The stage's motion ended: in a rig world the tool catches up and overshoots and
    /// pushed balls slide on ([`World::settle`]); the paper's world is already at rest.
    pub fn settle(&mut self) {
        let n = self.world.balls().len();
        let report = self.world.settle(&mut self.rng);
        self.replaced |= replaced_bits(report, n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(objects: usize) -> SimSettings {
        SimSettings {
            world: WorldConfig {
                objects,
                ..WorldConfig::default()
            },
            seed: 7,
            width: 192,
            height: 144,
            camera: RenderConfig::realistic(),
            tool_at_centre: false,
        }
    }

    #[test]
    fn refuses_more_balls_than_truth_can_carry() {
        assert!(matches!(
            Simulator::new(&settings(MAX_BALLS + 1)),
            Err(SimError::TooManyObjects(65))
        ));
        assert!(matches!(
            Simulator::new(&SimSettings {
                width: 0,
                ..settings(1)
            }),
            Err(SimError::ImageSize(0, 144))
        ));
    }

    #[test]
    fn truth_matches_world_and_tool_is_dark_in_the_render() {
        let mut sim = Simulator::new(&settings(5)).unwrap();
        let mut pixels = vec![0u8; sim.frame_bytes()];
        sim.render(&mut pixels).unwrap();
        let t = sim.truth(3, Timestamps::captured_at(1));
        assert_eq!(t.frame_seq, 3);
        assert_eq!(t.ball_count, 5);
        assert_eq!(t.tool_mm, [sim.world().tool().x, sim.world().tool().y]);
        let (u, v) = (t.tool_px[0].round() as usize, t.tool_px[1].round() as usize);
        let tool_pixel = pixels[v * 192 + u];
        let mean = pixels.iter().map(|p| *p as f64).sum::<f64>() / pixels.len() as f64;
        assert!(
            (tool_pixel as f64) < mean - 50.0,
            "tool {tool_pixel} vs mean {mean}"
        );
        for b in t.balls_px() {
            let p = pixels[b[1].round() as usize * 192 + b[0].round() as usize];
            assert!((p as f64) > mean + 50.0, "ball {p} vs mean {mean}");
        }
    }

    #[test]
    fn stop_moves_nothing_and_a_move_moves_the_magnet_one_step() {
        let mut sim = Simulator::new(&settings(3)).unwrap();
        let before = sim.truth(0, Timestamps::NONE);
        sim.apply(None);
        assert_eq!(sim.truth(0, Timestamps::NONE), before);
        let action = if before.magnet_mm[0] < 70.0 {
            Action::East
        } else {
            Action::West
        };
        sim.apply(Some(action));
        let after = sim.truth(1, Timestamps::NONE);
        let step = WorldConfig::default().step.get();
        let dx = (after.magnet_mm[0] - before.magnet_mm[0]).abs();
        assert!((dx - step).abs() < 1e-9, "magnet moved {dx}, step {step}");
        assert_eq!(after.magnet_mm[1], before.magnet_mm[1]);
    }
}
