//! The `pushq-tracker` binary end to end: rendered frames in on `pushq/frames`, tracked states
//! out on `pushq/state` with the frame's stamps, clean exit 0 on SIGTERM.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::Point2;
use pushq_camera::{CameraModel, Disc, FrameLayout, RenderConfig, Renderer, Scene};
use pushq_messages::{
    Domain, FrameHeader, FrameSender, StateReceiver, Timestamps, TrackedState, monotonic_ns,
};
use pushq_world::{Millimetres, WorldConfig};

#[test]
fn tracks_published_frames_and_exits_cleanly_on_sigterm() {
    let name = format!("trk-test-{}", std::process::id());
    let domain = Domain::from_name(&name).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_pushq-tracker"))
        .args(["--domain", &name, "--deadline-ms", "200"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();

    let node = domain.node("test-camera").unwrap();
    let (w, h) = (768u32, 576u32);
    let frames = FrameSender::new(&node, (w * h) as usize).unwrap();
    let states = StateReceiver::new(&node).unwrap();
    let cfg = WorldConfig::default();
    let model = CameraModel::for_plane(cfg.width.0, cfg.height.0, w as usize, h as usize);
    let mut renderer = Renderer::new(RenderConfig::default());
    let tool = Point2::new(40.0, 60.0);
    let balls = [Point2::new(80.0, 30.0), Point2::new(100.0, 70.0)];
    let scene = Scene {
        tool: Some(Disc {
            centre: tool,
            radius: Millimetres(cfg.tool_radius()),
        }),
        balls: &balls,
        ball_radius: Millimetres(cfg.ball_radius()),
    };

    // Frames go out until the tracker, which subscribes at its own pace, has answered a few.
    let mut got: Vec<TrackedState> = Vec::new();
    let give_up = Instant::now() + Duration::from_secs(30);
    let mut seq = 0;
    while got.len() < 3 {
        assert!(Instant::now() < give_up, "no state from the tracker");
        let mut loan = frames
            .loan_frame(FrameHeader::grey8(
                seq,
                Timestamps::captured_at(monotonic_ns()),
                w,
                h,
            ))
            .unwrap();
        renderer
            .render(
                &model,
                &scene,
                loan.pixels_mut(),
                FrameLayout::packed(w as usize, h as usize),
            )
            .unwrap();
        loan.send().unwrap();
        seq += 1;
        std::thread::sleep(Duration::from_millis(20));
        while let Some(s) = states.receive().unwrap() {
            got.push(*s);
        }
    }
    for s in &got {
        assert!(s.frame_seq < seq);
        let t = s.stamps;
        assert!(
            t.captured != 0
                && t.captured <= t.tracker_received
                && t.tracker_received <= t.tracker_published
        );
        let tool_found = s.tool().expect("tool found");
        assert!((Point2::from(tool_found.mm) - tool).norm() < 0.05);
        assert_eq!(s.balls().len(), 2);
        for b in balls {
            assert!(
                s.balls()
                    .iter()
                    .any(|x| (Point2::from(x.mm) - b).norm() < 0.05)
            );
        }
    }
    // Identities are stable from frame to frame.
    let ids = |s: &TrackedState| s.balls().iter().map(|b| b.id).collect::<Vec<_>>();
    assert_eq!(ids(&got[0]), ids(&got[2]));

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let code = loop {
        if let Some(code) = child.try_wait().unwrap() {
            break code;
        }
        assert!(Instant::now() < deadline, "tracker did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(code.success(), "exit status {code}");
    drop((frames, states, node));
    assert_eq!(
        domain.leftovers(),
        Vec::<std::path::PathBuf>::new(),
        "the tracker left iceoryx2 resources behind"
    );
    domain.remove_marker().unwrap();
}
