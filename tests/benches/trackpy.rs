//! pushq's tracker against trackpy 0.7 on the same frames, side by side in one run: 60
//! realistic-camera frames (768 × 576, 10 balls, the world stepping between frames) are
//! rendered once, tracked in process by `pushq_vision::Tracker` and, written to one raw file,
//! by `trackpy.locate` in the project's Python venv; prints ms/frame for both, the ratio
//! (goal ≥ 100×) and an accuracy table against the rendered truth.
//! `cargo bench -p pushq-e2e --bench trackpy` (trackpy: `target/pyenv/bin/pip install
//! trackpy==0.7`; `PUSHQ_PYTHON` names another interpreter). `-- --pushq-only [REPEATS]`
//! tracks the same frames with pushq alone (no Python), for profiling and before/after runs:
//! the median and p90 of REPEATS passes (default 5).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::{Action, Millimetres, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const W: usize = 768;
const H: usize = 576;
const FRAMES: usize = 60;
const REPEATS: usize = 5;
const GOAL_RATIO: f64 = 100.0;

/// trackpy on every frame of the raw file: `diameter` the odd size just above a ball's, the
/// minimum mass half the median of the ten heaviest features of the first frame (so noise
/// blobs drop out whatever the lighting); prints one `frame,x,y` line per feature, then the
/// median locate time per frame over the repeats.
const SCRIPT: &str = r#"
import sys, time, numpy as np, trackpy as tp
tp.quiet()
path, w, h, n, diameter, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
frames = np.fromfile(path, dtype=np.uint8).reshape(n, h, w)
first = tp.locate(frames[0], diameter)
minmass = 0.5 * float(np.median(np.sort(first['mass'].values)[-10:]))
times = []
for r in range(repeats):
    out = []
    for k in range(n):
        t0 = time.perf_counter()
        f = tp.locate(frames[k], diameter, minmass=minmass)
        times.append(time.perf_counter() - t0)
        out.append(f)
for k, f in enumerate(out):
    for x, y in zip(f['x'].values, f['y'].values):
        print(f"{k},{x},{y}")
print(f"time_ms,{1000.0 * float(np.median(times))}")
"#;

fn python() -> PathBuf {
    std::env::var_os("PUSHQ_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python")
        })
}

#[derive(Default)]
struct Accuracy {
    balls: usize,
    found: usize,
    err: f64,
    phantoms: usize,
}

impl Accuracy {
    /// Matches each true ball (whole disc inside the frame) to the nearest detection within
    /// a radius; a detection farther than a radius from every true ball is a phantom.
    fn add(&mut self, truth: &[Point2<f64>], found: &[Point2<f64>], r: f64) {
        for t in truth {
            if t.x < r + 2.0
                || t.y < r + 2.0
                || t.x > W as f64 - r - 3.0
                || t.y > H as f64 - r - 3.0
            {
                continue;
            }
            self.balls += 1;
            let best = found
                .iter()
                .map(|f| (f - t).norm())
                .fold(f64::MAX, f64::min);
            if best < r {
                self.found += 1;
                self.err += best;
            }
        }
        self.phantoms += found
            .iter()
            .filter(|f| truth.iter().all(|t| (*f - t).norm() >= r))
            .count();
    }

    fn row(&self, name: &str, ms: f64) -> String {
        format!(
            "| {name} | {ms:.3} | {:.1} % of {} | {:.4} px | {} |",
            100.0 * self.found as f64 / self.balls.max(1) as f64,
            self.balls,
            self.err / self.found.max(1) as f64,
            self.phantoms
        )
    }
}

fn main() {
    let world_cfg = WorldConfig::default();
    let model = CameraModel::for_plane(world_cfg.width.0, world_cfg.height.0, W, H);
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let mut world = World::new(world_cfg.clone(), &mut rng).unwrap();
    let mut renderer = Renderer::new(RenderConfig::realistic());
    let layout = FrameLayout::packed(W, H);
    let mut frames = vec![0u8; FRAMES * W * H];
    let mut truth = Vec::new();
    for k in 0..FRAMES {
        let action = Action::from_index(rng.random_range(0..8)).unwrap();
        world.step(action, &mut rng);
        let scene = Scene {
            tool: Some(Disc {
                centre: world.tool(),
                radius: Millimetres(world_cfg.tool_radius()),
            }),
            balls: world.balls(),
            ball_radius: Millimetres(world_cfg.ball_radius()),
        };
        renderer
            .render(
                &model,
                &scene,
                &mut frames[k * W * H..(k + 1) * W * H],
                layout,
            )
            .unwrap();
        truth.push(
            world
                .balls()
                .iter()
                .map(|&b| model.plane_to_pixel(b))
                .collect::<Vec<_>>(),
        );
    }
    let r_px = world_cfg.ball_radius() / model.mm_per_px_at(Point2::new(70.0, 53.0)).x;

    let mut args = std::env::args().skip(1).filter(|a| a != "--bench");
    let pushq_only = args.next().is_some_and(|a| a == "--pushq-only");
    let repeats = match args.next() {
        Some(n) if pushq_only => n
            .parse()
            .unwrap_or_else(|_| panic!("--pushq-only {n}: expected a number of passes")),
        _ => REPEATS,
    };

    // pushq: one OpenCV thread, as the tracker process runs; the median frame over repeats.
    opencv::core::set_num_threads(1).unwrap();
    let mut times = Vec::new();
    let mut ours = Accuracy::default();
    for repeat in 0..repeats {
        let mut tracker = Tracker::new(TrackerConfig::for_world(&world_cfg), model);
        for k in 0..FRAMES {
            let t0 = Instant::now();
            let result = tracker
                .track(&frames[k * W * H..(k + 1) * W * H], W, H, W)
                .unwrap();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            if repeat == 0 {
                let found: Vec<Point2<f64>> = result.balls.iter().map(|b| b.px).collect();
                ours.add(&truth[k], &found, r_px);
            }
        }
    }
    times.sort_by(f64::total_cmp);
    let ours_ms = times[times.len() / 2];
    if pushq_only {
        println!(
            "{} calls: median {ours_ms:.4} ms, p90 {:.4} ms\n{}",
            times.len(),
            times[times.len() * 9 / 10],
            ours.row("pushq (1 OpenCV thread)", ours_ms)
        );
        return;
    }

    // trackpy on the same bytes.
    let dir = std::env::temp_dir().join(format!("pushq-trackpy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let raw = dir.join("frames.u8");
    std::fs::write(&raw, &frames).unwrap();
    let diameter = ((2.0 * r_px).ceil() as usize + 2) | 1;
    let py = python();
    let out = Command::new(&py)
        .args(["-c", SCRIPT])
        .arg(&raw)
        .args([W, H, FRAMES, diameter, REPEATS].map(|v| v.to_string()))
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    let out = match out {
        Ok(o) if o.status.success() => o,
        Ok(o) => {
            eprintln!(
                "trackpy bench: {} failed: {} (install trackpy: {} -m pip install trackpy==0.7)",
                py.display(),
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or(""),
                py.display()
            );
            std::process::exit(1);
        }
        Err(e) => {
            eprintln!(
                "trackpy bench: {}: {e} (run ./launch/test once to create the venv, or set PUSHQ_PYTHON)",
                py.display()
            );
            std::process::exit(1);
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let mut theirs_found = vec![Vec::new(); FRAMES];
    let mut theirs_ms = f64::NAN;
    for line in text.lines() {
        let f: Vec<&str> = line.split(',').collect();
        if f[0] == "time_ms" {
            theirs_ms = f[1].parse().unwrap();
        } else if let [k, x, y] = f[..] {
            let k: usize = k.parse().unwrap();
            theirs_found[k].push(Point2::new(x.parse().unwrap(), y.parse().unwrap()));
        }
    }
    let mut theirs = Accuracy::default();
    for k in 0..FRAMES {
        theirs.add(&truth[k], &theirs_found[k], r_px);
    }

    let ratio = theirs_ms / ours_ms;
    println!(
        "{FRAMES} frames of {W}×{H}, 10 balls, realistic camera (RenderConfig::realistic), \
         ball radius {r_px:.2} px; trackpy diameter {diameter}\n"
    );
    println!("| tracker | ms/frame (median) | balls found | mean error | phantoms |");
    println!("|---|---:|---:|---:|---:|");
    println!("{}", ours.row("pushq (1 OpenCV thread)", ours_ms));
    println!("{}", theirs.row("trackpy 0.7 locate", theirs_ms));
    println!(
        "\nspeed ratio trackpy / pushq: {ratio:.0}× (goal ≥ {GOAL_RATIO:.0}×): {}",
        if ratio >= GOAL_RATIO { "PASS" } else { "FAIL" }
    );
}
