//! Tracks one binary PGM frame (default world, any size) with a fresh tracker and prints the
//! balls' pixel centres, flags and blob counts, then the diagnostics (a debugging aid, e.g. for
//! frames `examples/loop_errors` dumps).
//! `cargo run --release -p pushq-vision --example track_pgm -- FRAME.pgm`
use pushq_camera::CameraModel;
use pushq_vision::{Tracker, TrackerConfig};
use pushq_world::WorldConfig;

fn main() {
    let path = std::env::args().nth(1).unwrap();
    let d = std::fs::read(&path).unwrap();
    let head = String::from_utf8_lossy(&d[..20]).to_string();
    let dims: Vec<usize> = head
        .split_whitespace()
        .skip(1)
        .take(2)
        .map(|v| v.parse().unwrap())
        .collect();
    let (w, h) = (dims[0], dims[1]);
    let frame = &d[d.len() - w * h..];
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w, h);
    let mut tracker = Tracker::new(TrackerConfig::for_world(&cfg), model);
    let r = tracker.track(frame, w, h, w).unwrap();
    for b in &r.balls {
        println!("{:.3} {:.3} {:?} {}", b.px.x, b.px.y, b.flags, b.blob_count);
    }
    println!("{:?}", tracker.diagnostics());
}
