//! PNG figures with plotters: our mean over seeds with its spread, and the paper's
//! values drawn beside them in red.

use crate::ReproduceError;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Debian's DejaVu Sans (package fonts-dejavu-core), which the launch scripts install.
pub const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Registers the font plotters draws text with; once per process.
pub fn load_font() -> Result<(), ReproduceError> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    let result = LOADED.get_or_init(|| {
        let bytes = std::fs::read(FONT).map_err(|e| e.to_string())?;
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            Box::leak(bytes.into_boxed_slice()),
        )
        .map_err(|_| "not a TrueType font".to_string())
    });
    result.clone().map_err(|e| ReproduceError::Font {
        path: FONT.into(),
        source: std::io::Error::other(e),
    })
}

/// A line with a shaded min–max band (ours) and horizontal segments (the paper's).
pub struct CurvePlot<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// (x, mean, min, max)
    pub ours: &'a [(f64, f64, f64, f64)],
    /// (x from, x to, value)
    pub paper: &'a [(f64, f64, f64)],
}

/// Points with min–max error bars (ours) and markers (the paper's), optionally log axes.
pub struct PointPlot<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub log_x: bool,
    pub log_y: bool,
    /// (x, mean, min, max)
    pub ours: &'a [(f64, f64, f64, f64)],
    pub paper: &'a [(f64, f64)],
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ReproduceError {
    ReproduceError::Plot {
        path: PathBuf::from(path),
        message: e.to_string(),
    }
}

const SIZE: (u32, u32) = (960, 640);
const OURS: RGBColor = RGBColor(31, 90, 180);
const PAPER: RGBColor = RGBColor(200, 30, 30);

pub fn curve(path: &Path, p: &CurvePlot) -> Result<(), ReproduceError> {
    let e = |e| plot_err(path, e);
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let x_max = p.ours.iter().map(|o| o.0).fold(0.0, f64::max).max(2.0);
    let y_max = p.ours.iter().map(|o| o.3).fold(0.5, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(p.title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(p.x_label)
        .y_desc(p.y_label)
        .draw()
        .map_err(e)?;
    let band: Vec<(f64, f64)> = p
        .ours
        .iter()
        .map(|o| (o.0, o.3))
        .chain(p.ours.iter().rev().map(|o| (o.0, o.2)))
        .collect();
    chart
        .draw_series(std::iter::once(Polygon::new(band, OURS.mix(0.2).filled())))
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new(
            p.ours.iter().map(|o| (o.0, o.1)),
            OURS.stroke_width(2),
        ))
        .map_err(e)?
        .label("pushq: mean over seeds (band: min–max)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], OURS.stroke_width(2)));
    chart
        .draw_series(
            p.paper
                .iter()
                .map(|&(a, b, v)| PathElement::new(vec![(a, v), (b, v)], PAPER.stroke_width(4))),
        )
        .map_err(e)?
        .label("Laurent & Piat, Fig. 8")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], PAPER.stroke_width(4)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}

pub fn points(path: &Path, p: &PointPlot) -> Result<(), ReproduceError> {
    let all_x = p
        .ours
        .iter()
        .map(|o| o.0)
        .chain(p.paper.iter().map(|q| q.0));
    let (x_min, x_max) = all_x.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    let all_y = p
        .ours
        .iter()
        .flat_map(|o| [o.2, o.3])
        .chain(p.paper.iter().map(|q| q.1));
    let (y_min, y_max) = all_y.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    let pad = 0.05 * (x_max - x_min).max(1e-9);
    let (x_lo, x_hi) = if p.log_x {
        (x_min / 1.5, x_max * 1.5)
    } else {
        (x_min - pad, x_max + pad)
    };
    let (y_lo, y_hi) = if p.log_y {
        (y_min / 1.5, y_max * 1.5)
    } else {
        (0.0, y_max * 1.15)
    };
    match (p.log_x, p.log_y) {
        (true, false) => draw_points(path, p, (x_lo..x_hi).log_scale(), y_lo..y_hi),
        (false, true) => draw_points(path, p, x_lo..x_hi, (y_lo..y_hi).log_scale()),
        (true, true) => draw_points(path, p, (x_lo..x_hi).log_scale(), (y_lo..y_hi).log_scale()),
        (false, false) => draw_points(path, p, x_lo..x_hi, y_lo..y_hi),
    }
}

/// A chart drawn into a PNG.
type Chart<'a, 'b, X, Y> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<X, Y>>;

/// The white canvas, caption, axes and mesh of a points or lines chart.
fn framed<'a, 'b, X, Y>(
    root: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    path: &Path,
    [title, x_label, y_label]: [&str; 3],
    x: X,
    y: Y,
) -> Result<Chart<'a, 'b, X::CoordDescType, Y::CoordDescType>, ReproduceError>
where
    X: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    X::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
    Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let e = |e| plot_err(path, e);
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(x, y)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(e)?;
    Ok(chart)
}

/// The series' legend, boxed, at `position`.
fn legend<'a, 'b: 'a, X, Y>(
    mut chart: Chart<'a, 'b, X, Y>,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'b> as DrawingBackend>::ErrorType>>
where
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
}

fn draw_points<X, Y>(path: &Path, p: &PointPlot, x: X, y: Y) -> Result<(), ReproduceError>
where
    X: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    X::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
    Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let e = |e| plot_err(path, e);
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    let mut chart = framed(&root, path, [p.title, p.x_label, p.y_label], x, y)?;
    chart
        .draw_series(
            p.ours.iter().map(|&(x, _, lo, hi)| {
                PathElement::new(vec![(x, lo), (x, hi)], OURS.stroke_width(2))
            }),
        )
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new(
            p.ours.iter().map(|o| (o.0, o.1)),
            OURS.stroke_width(2),
        ))
        .map_err(e)?
        .label("pushq: mean over seeds (bars: min–max)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], OURS.stroke_width(2)));
    chart
        .draw_series(
            p.ours
                .iter()
                .map(|&(x, m, _, _)| Circle::new((x, m), 4, OURS.filled())),
        )
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new(
            p.paper.iter().copied(),
            PAPER.stroke_width(1),
        ))
        .map_err(e)?;
    chart
        .draw_series(
            p.paper
                .iter()
                .map(|&(x, v)| Cross::new((x, v), 7, PAPER.stroke_width(3))),
        )
        .map_err(e)?
        .label("Laurent & Piat")
        .legend(|(x, y)| Cross::new((x + 12, y), 7, PAPER.stroke_width(3)));
    legend(chart, SeriesLabelPosition::LowerRight).map_err(e)?;
    root.present().map_err(e)
}

/// One method's line in a [`LinesPlot`].
pub struct Series<'a> {
    pub label: &'a str,
    pub color: RGBColor,
    /// (x, mean, min, max)
    pub points: &'a [(f64, f64, f64, f64)],
}

/// Several lines on one chart, each with its min–max spread as bars (`bars`) or as a
/// shaded band; the y axis optionally logarithmic.
pub struct LinesPlot<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub log_y: bool,
    pub bars: bool,
    pub series: &'a [Series<'a>],
}

/// The methods' colours: `q` as the paper figures' "ours", `dyna` green, `ps` orange.
pub const METHOD_COLOURS: [RGBColor; 3] = [OURS, RGBColor(30, 140, 60), RGBColor(230, 120, 20)];

pub fn lines(path: &Path, p: &LinesPlot) -> Result<(), ReproduceError> {
    let points = || p.series.iter().flat_map(|s| s.points.iter());
    let (x_min, x_max) = points().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), o| {
        (a.min(o.0), b.max(o.0))
    });
    let (y_min, y_max) = points().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), o| {
        (a.min(o.2), b.max(o.3))
    });
    if !x_min.is_finite() {
        return Err(plot_err(path, "no points to draw"));
    }
    let pad = 0.05 * (x_max - x_min).max(1e-9);
    let x = (x_min - pad)..(x_max + pad);
    if p.log_y {
        draw_lines(path, p, x, (y_min / 1.5..y_max * 1.5).log_scale())
    } else {
        draw_lines(path, p, x, 0.0..y_max * 1.15)
    }
}

fn draw_lines<X, Y>(path: &Path, p: &LinesPlot, x: X, y: Y) -> Result<(), ReproduceError>
where
    X: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    X::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
    Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let e = |e| plot_err(path, e);
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    let mut chart = framed(&root, path, [p.title, p.x_label, p.y_label], x, y)?;
    for s in p.series {
        let colour = s.color;
        if p.bars {
            chart
                .draw_series(s.points.iter().map(|&(x, _, lo, hi)| {
                    PathElement::new(vec![(x, lo), (x, hi)], colour.stroke_width(2))
                }))
                .map_err(e)?;
            chart
                .draw_series(
                    s.points
                        .iter()
                        .map(|&(x, m, _, _)| Circle::new((x, m), 4, colour.filled())),
                )
                .map_err(e)?;
        } else {
            let band: Vec<(f64, f64)> = s
                .points
                .iter()
                .map(|o| (o.0, o.3))
                .chain(s.points.iter().rev().map(|o| (o.0, o.2)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band,
                    colour.mix(0.15).filled(),
                )))
                .map_err(e)?;
        }
        chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|o| (o.0, o.1)),
                colour.stroke_width(2),
            ))
            .map_err(e)?
            .label(s.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(2))
            });
    }
    legend(chart, SeriesLabelPosition::UpperRight).map_err(e)?;
    root.present().map_err(e)
}
