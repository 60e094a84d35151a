//! `latency.png`: the distribution of every stage as a cumulative curve (fraction of
//! frames at or below a latency, log latency axis), drawn from the CSV's spans.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::report::{ReportError, StageSamples};
use crate::stage::{Stage, StageKind};

/// Debian's DejaVu Sans (fonts-dejavu-core), as pushq-reproduce's figures use.
pub const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

const SIZE: (u32, u32) = (1100, 700);
/// Points per curve at most: the curve's shape, not every sample.
const CURVE_POINTS: usize = 1000;
/// Left edge of the axis when every span is tiny or zero (the sim's serial leg is 0).
const FLOOR_US: f64 = 0.1;

const COLOURS: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(40, 40, 40),
    RGBColor(120, 120, 120),
];

fn load_font(png: &Path) -> Result<(), ReportError> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    let result = LOADED.get_or_init(|| {
        let bytes = std::fs::read(FONT).map_err(|e| format!("font {FONT}: {e}"))?;
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            Box::leak(bytes.into_boxed_slice()),
        )
        .map_err(|_| format!("font {FONT}: not a TrueType font"))
    });
    result.clone().map_err(|message| ReportError::Plot {
        path: png.to_path_buf(),
        message,
    })
}

/// `(latency µs, fraction at or below)` along the sorted spans, thinned to
/// [`CURVE_POINTS`]; spans below `floor` are drawn at `floor`.
fn cdf(spans: &[f64], floor: f64) -> Vec<(f64, f64)> {
    let mut sorted = spans.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let step = n.div_ceil(CURVE_POINTS).max(1);
    let mut points: Vec<(f64, f64)> = (0..n)
        .step_by(step)
        .chain((n > 0).then_some(n - 1))
        .map(|i| (sorted[i].max(floor), (i + 1) as f64 / n as f64))
        .collect();
    points.dedup();
    points
}

/// Draws `samples` into `png`.
pub fn draw(samples: &StageSamples, png: &Path, title: &str) -> Result<(), ReportError> {
    load_font(png)?;
    let err = |e: &dyn std::fmt::Display| ReportError::Plot {
        path: png.to_path_buf(),
        message: e.to_string(),
    };
    let positive = samples
        .spans_us
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| *v > 0.0);
    let (lo, hi) = positive.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let x_lo = if lo.is_finite() {
        (lo / 1.5).max(FLOOR_US)
    } else {
        FLOOR_US
    };
    let x_hi = (hi * 1.5).max(x_lo * 10.0);

    let root = BitMapBackend::new(png, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d((x_lo..x_hi).log_scale(), 0.0..1.0)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("latency (µs, log scale)")
        .y_desc("fraction of frames at or below")
        .draw()
        .map_err(|e| err(&e))?;
    for (stage, spans) in &samples.spans_us {
        if spans.is_empty() {
            continue;
        }
        let colour = COLOURS[stage.index() % COLOURS.len()];
        let width = if stage.kind() == StageKind::EndToEnd {
            4
        } else {
            2
        };
        let mut sorted = spans.clone();
        sorted.sort_by(f64::total_cmp);
        let p50 = sorted[(sorted.len() - 1) / 2];
        let label = format!(
            "{} ({}, n {}, p50 {})",
            stage.title(),
            match stage.kind() {
                StageKind::Transit => "transit",
                StageKind::Compute => "compute",
                StageKind::EndToEnd => "end to end",
            },
            spans.len(),
            fmt_us(p50)
        );
        chart
            .draw_series(LineSeries::new(
                cdf(spans, x_lo),
                colour.stroke_width(width),
            ))
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(width))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

fn fmt_us(us: f64) -> String {
    if us >= 1000.0 {
        format!("{:.2} ms", us / 1e3)
    } else {
        format!("{us:.1} µs")
    }
}

/// The stages drawn, in legend order (for a caption or a log line).
pub fn drawn(samples: &StageSamples) -> Vec<Stage> {
    samples
        .spans_us
        .iter()
        .filter(|(_, v)| !v.is_empty())
        .map(|(s, _)| *s)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cumulative_curve_is_thinned_but_keeps_both_ends() {
        let spans: Vec<f64> = (0..10_000).rev().map(|i| i as f64).collect();
        let c = cdf(&spans, 0.5);
        assert!(c.len() <= CURVE_POINTS + 1, "{}", c.len());
        assert_eq!(c.first().unwrap(), &(0.5, 1.0 / 10_000.0));
        assert_eq!(c.last().unwrap(), &(9_999.0, 1.0));
        assert!(c.windows(2).all(|w| w[0].0 <= w[1].0 && w[0].1 < w[1].1));
        assert!(cdf(&[], 1.0).is_empty());
    }

    #[test]
    fn draws_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("latency.png");
        let samples = StageSamples {
            spans_us: vec![
                (Stage::FramesTransit, vec![40.0, 55.0, 61.0]),
                (Stage::SerialTransit, vec![0.0, 0.0]),
                (Stage::LearnerCompute, vec![]),
            ],
        };
        draw(&samples, &png, "test").unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(
            drawn(&samples),
            [Stage::FramesTransit, Stage::SerialTransit]
        );
    }
}
