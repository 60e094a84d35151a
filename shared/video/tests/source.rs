//! VideoSource against real files written with OpenCV: grey pixels survive PNG and FFV1
//! bit for bit through the BGR decode and the grey conversion into the caller's buffer;
//! seqs come from a sidecar; size changes and bad buffers are reported.

use opencv::core::{Mat, Size, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;
use pushq_messages::PixelFormat;
use pushq_video::{SourceError, SourceSpec, VideoSource};

const W: usize = 64;
const H: usize = 48;

/// Frame `k`: every grey level appears, shifted by k.
fn frame(k: usize) -> Vec<u8> {
    (0..W * H).map(|i| ((i * 7 + k * 13) % 256) as u8).collect()
}

fn write_png(path: &std::path::Path, px: &[u8], w: usize, h: usize) {
    let mat = Mat::new_rows_cols_with_data(h as i32, w as i32, px).unwrap();
    assert!(imgcodecs::imwrite(path, &mat, &Vector::new()).unwrap());
}

fn read_all(spec: &SourceSpec, format: PixelFormat) -> Vec<(u64, Vec<u8>)> {
    let mut src = VideoSource::open(spec).unwrap();
    assert_eq!((src.width(), src.height()), (W as u32, H as u32));
    let mut out = vec![0u8; src.frame_bytes(format).unwrap()];
    let mut got = Vec::new();
    while let Some(g) = src.next_into(format, &mut out).unwrap() {
        got.push((g.seq, out.clone()));
    }
    got
}

#[test]
fn png_sequence_is_exact_and_takes_seqs_from_a_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    for k in 0..5 {
        write_png(&dir.path().join(format!("f_{k:03}.png")), &frame(k), W, H);
    }
    let spec = SourceSpec::parse(&format!("{}/f_%03d.png", dir.path().display()));
    assert!(matches!(spec, SourceSpec::Sequence(_)));
    let got = read_all(&spec, PixelFormat::GREY8);
    assert_eq!(got.len(), 5);
    for (k, (seq, px)) in got.iter().enumerate() {
        assert_eq!(*seq, k as u64, "0-based without a sidecar");
        assert!(px == &frame(k), "frame {k} differs");
    }
    // BGR8: three equal channels.
    let bgr = read_all(&spec, PixelFormat::BGR8);
    assert!(
        bgr[2]
            .1
            .chunks(3)
            .zip(frame(2))
            .all(|(c, g)| c == [g, g, g])
    );

    std::fs::write(
        dir.path().join("frames.csv"),
        "frame,seq\n0,100\n1,101\n2,105\n",
    )
    .unwrap();
    let seqs: Vec<u64> = read_all(&spec, PixelFormat::GREY8)
        .iter()
        .map(|g| g.0)
        .collect();
    assert_eq!(seqs, [100, 101, 105, 106, 107]);
}

#[test]
fn ffv1_video_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.avi");
    let mut w = VideoWriter::new(
        &path,
        VideoWriter::fourcc('F', 'F', 'V', '1').unwrap(),
        25.0,
        Size::new(W as i32, H as i32),
        false,
    )
    .unwrap();
    assert!(w.is_opened().unwrap(), "FFV1 writer");
    for k in 0..8 {
        let px = frame(k);
        let mat = Mat::new_rows_cols_with_data(H as i32, W as i32, &px).unwrap();
        w.write(&mat).unwrap();
    }
    w.release().unwrap();
    let spec = SourceSpec::parse(path.to_str().unwrap());
    let src = VideoSource::open(&spec).unwrap();
    assert_eq!(src.fps(), Some(25.0));
    let got = read_all(&spec, PixelFormat::GREY8);
    assert_eq!(got.len(), 8);
    for (k, (_, px)) in got.iter().enumerate() {
        assert!(px == &frame(k), "frame {k} differs");
    }
}

#[test]
fn a_frame_of_another_size_and_a_wrong_buffer_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("f_0.png"), &frame(0), W, H);
    write_png(&dir.path().join("f_1.png"), &vec![9u8; 32 * 16], 32, 16);
    let spec = SourceSpec::parse(&format!("{}/f_%d.png", dir.path().display()));
    let mut src = VideoSource::open(&spec).unwrap();
    let mut small = vec![0u8; 10];
    let e = src.next_into(PixelFormat::GREY8, &mut small).unwrap_err();
    assert!(matches!(e, SourceError::Buffer { .. }), "{e}");
    let mut out = vec![0u8; W * H];
    let e = src.next_into(PixelFormat::GREY8, &mut out).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("f_%d.png") && msg.contains("32×16") && msg.contains("64×48"),
        "{msg}"
    );
}

#[test]
fn specs_are_classified() {
    assert_eq!(SourceSpec::parse("0"), SourceSpec::Camera(0));
    assert!(matches!(
        SourceSpec::parse("/dev/video2"),
        SourceSpec::Device(_)
    ));
    assert!(matches!(SourceSpec::parse("a/b.avi"), SourceSpec::File(_)));
    assert!(matches!(
        SourceSpec::parse("a/f_%04d.png"),
        SourceSpec::Sequence(_)
    ));
    assert!(matches!(
        SourceSpec::parse("videotestsrc ! appsink"),
        SourceSpec::Gstreamer(_)
    ));
}
