//! Charts as PNG bytes: learning curves, the q sweep (the paper's Fig. 6) and the curation
//! report's plots. plotters draws into an RGB buffer and `image` encodes it, so no system
//! font or graphics library is needed: DejaVu Sans is embedded (its licence is beside it in
//! `assets/`).

use std::error::Error as StdError;
use std::ops::Range;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::{Error, Result};

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// The colours of successive series.
pub const PALETTE: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
];

/// A named polyline.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// (x, y) in drawing order; non-finite points are left out.
    pub points: Vec<(f64, f64)>,
    /// Its colour.
    pub color: RGBColor,
}

/// A line chart with optional shaded x-spans, error bars and highlighted points.
#[derive(Debug, Clone, Default)]
pub struct LineChart {
    /// Caption.
    pub title: String,
    /// x-axis description.
    pub x_label: String,
    /// y-axis description.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// x-ranges shaded across the whole height (e.g. flagged segments).
    pub spans: Vec<(f64, f64)>,
    /// Vertical error bars: (x, mean, half-width).
    pub error_bars: Vec<(f64, f64, f64)>,
    /// Points drawn as large red dots with a label (e.g. the best q).
    pub marks: Vec<(f64, f64, String)>,
    /// The x axis counts (epochs, ranks): ticks only at whole numbers.
    pub integer_x: bool,
}

/// A bar chart: one bar per value, highlighted bars in red.
#[derive(Debug, Clone, Default)]
pub struct BarChart {
    /// Caption.
    pub title: String,
    /// x-axis description.
    pub x_label: String,
    /// y-axis description.
    pub y_label: String,
    /// (left edge, right edge, height, highlighted).
    pub bars: Vec<(f64, f64, f64, bool)>,
    /// A label above each bar (e.g. its episode), drawn when there are few enough bars to
    /// read them; empty for none.
    pub labels: Vec<String>,
    /// The x axis counts (ranks): ticks only at whole numbers.
    pub integer_x: bool,
}

/// One panel of a figure.
#[derive(Debug, Clone)]
pub enum Chart {
    /// A line chart.
    Line(LineChart),
    /// A bar chart.
    Bar(BarChart),
}

type DrawResult = std::result::Result<(), Box<dyn StdError>>;

/// Renders `panels` side by side on a white `width`×`height` canvas and returns the PNG bytes.
pub fn png(width: u32, height: u32, panels: &[Chart]) -> Result<Vec<u8>> {
    static FONT_ONCE: Once = Once::new();
    FONT_ONCE.call_once(|| {
        // The embedded font is known-good; a failure would only leave text undrawn.
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
    let plot = |e: Box<dyn StdError>| Error::Plot(e.to_string());
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (panel, area) in panels.iter().zip(&areas) {
            match panel {
                Chart::Line(c) => draw_line(c, area),
                Chart::Bar(c) => draw_bar(c, area),
            }
            .map_err(plot)?;
        }
        root.present().map_err(|e| plot(e.into()))?;
    }
    let image = image::RgbImage::from_raw(width, height, buf)
        .ok_or_else(|| Error::Plot("canvas size".into()))?;
    let mut png = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Plot(e.to_string()))?;
    Ok(png)
}

/// A range covering `values` with a margin; a unit range around a single value.
fn span(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = if hi > lo { (hi - lo) * 0.05 } else { 0.5 };
    lo - pad..hi + pad
}

type Axes<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A captioned panel with labelled axes over `xs` × `ys`; with `integer_x` the x ticks sit
/// on whole numbers only (a count has no epoch 2.5).
fn axes<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    [title, x_label, y_label]: [&str; 3],
    xs: Range<f64>,
    ys: Range<f64>,
    integer_x: bool,
) -> std::result::Result<Axes<'a, 'b>, Box<dyn StdError>> {
    let whole = |x: &f64| {
        if (x - x.round()).abs() < 1e-6 {
            format!("{:.0}", x.round())
        } else {
            String::new()
        }
    };
    // plotters picks 1-2-5 steps, so asking for about one label per unit (at most 12)
    // puts them on whole numbers.
    let x_labels = if integer_x {
        ((xs.end - xs.start).ceil() as usize).clamp(2, 12)
    } else {
        10
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(xs, ys)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_label)
        .y_desc(y_label)
        .label_style((FAMILY, 13))
        .x_labels(x_labels);
    if integer_x {
        mesh.x_label_formatter(&whole);
    }
    mesh.draw()?;
    Ok(chart)
}

fn draw_line(c: &LineChart, area: &DrawingArea<BitMapBackend, Shift>) -> DrawResult {
    let points = || c.series.iter().flat_map(|s| s.points.iter().copied());
    let bars = || {
        c.error_bars
            .iter()
            .flat_map(|&(x, m, h)| [(x, m - h), (x, m + h)])
    };
    let marks = || c.marks.iter().map(|(x, y, _)| (*x, *y));
    let xs = span(points().chain(bars()).chain(marks()).map(|p| p.0));
    let ys = span(points().chain(bars()).chain(marks()).map(|p| p.1));
    let mut chart = axes(
        area,
        [&c.title, &c.x_label, &c.y_label],
        xs,
        ys.clone(),
        c.integer_x,
    )?;
    chart.draw_series(
        c.spans
            .iter()
            .map(|&(a, b)| Rectangle::new([(a, ys.start), (b, ys.end)], RED.mix(0.18).filled())),
    )?;
    // A series with no point (a test NLL when nothing is held out) gets no legend entry.
    let drawn = || {
        c.series
            .iter()
            .filter(|s| s.points.iter().any(|p| p.0.is_finite() && p.1.is_finite()))
    };
    for s in drawn() {
        let color = s.color;
        let line = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite());
        chart
            .draw_series(LineSeries::new(line, color.stroke_width(2)))?
            .label(&s.name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart.draw_series(
        c.error_bars
            .iter()
            .map(|&(x, m, h)| ErrorBar::new_vertical(x, m - h, m, m + h, BLACK.filled(), 8)),
    )?;
    for (x, y, label) in &c.marks {
        chart.draw_series([Circle::new((*x, *y), 6, RED.filled())])?;
        chart.draw_series([Text::new(label.clone(), (*x, *y), (FAMILY, 14))])?;
    }
    if drawn().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

/// More bars than this and their labels would overlap: they are left out.
const MAX_BAR_LABELS: usize = 40;

fn draw_bar(c: &BarChart, area: &DrawingArea<BitMapBackend, Shift>) -> DrawResult {
    let xs = span(c.bars.iter().flat_map(|b| [b.0, b.1]));
    let ys = span(c.bars.iter().map(|b| b.2).chain([0.0]));
    let mut chart = axes(
        area,
        [&c.title, &c.x_label, &c.y_label],
        xs,
        ys,
        c.integer_x,
    )?;
    if c.bars.len() <= MAX_BAR_LABELS {
        let style =
            TextStyle::from((FAMILY, 12).into_font()).pos(Pos::new(HPos::Center, VPos::Bottom));
        chart.draw_series(
            c.bars
                .iter()
                .zip(&c.labels)
                .filter(|(b, _)| b.2.is_finite())
                .map(|(&(a, b, h, _), label)| {
                    Text::new(label.clone(), ((a + b) / 2.0, h.max(0.0)), style.clone())
                }),
        )?;
    }
    chart.draw_series(
        c.bars
            .iter()
            .filter(|b| b.2.is_finite())
            .map(|&(a, b, h, hot)| {
                let color = if hot { PALETTE[3] } else { PALETTE[0] };
                Rectangle::new([(a, 0.0), (b, h)], color.filled())
            }),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charts_render_to_a_png_with_ink() -> Result<()> {
        let line = LineChart {
            title: "curve".into(),
            x_label: "epoch".into(),
            y_label: "NLL".into(),
            series: vec![Series {
                name: "test".into(),
                points: vec![(1.0, 3.0), (2.0, 2.0), (3.0, f64::NAN), (4.0, 1.0)],
                color: PALETTE[0],
            }],
            spans: vec![(1.5, 2.5)],
            error_bars: vec![(2.0, 2.0, 0.3)],
            marks: vec![(4.0, 1.0, "best".into())],
            integer_x: false,
        };
        let bar = BarChart {
            title: "bars".into(),
            bars: vec![(0.0, 1.0, 2.0, false), (1.0, 2.0, 1.0, true)],
            labels: vec!["7".into(), "3".into()],
            integer_x: true,
            ..BarChart::default()
        };
        let bytes = png(640, 240, &[Chart::Line(line), Chart::Bar(bar)])?;
        let img = image::load_from_memory(&bytes)
            .map_err(|e| Error::Plot(e.to_string()))?
            .to_rgb8();
        assert_eq!(img.dimensions(), (640, 240));
        let dark = img
            .pixels()
            .filter(|p| p.0.iter().all(|&c| c < 100))
            .count();
        let red = img.pixels().filter(|p| p.0[0] > 180 && p.0[1] < 80).count();
        assert!(dark > 500, "axes and text drawn: {dark}");
        assert!(red > 100, "highlighted bar and mark drawn: {red}");
        Ok(())
    }

    #[test]
    fn an_empty_chart_still_renders() -> Result<()> {
        let bytes = png(200, 100, &[Chart::Line(LineChart::default())])?;
        assert!(bytes.starts_with(b"\x89PNG"));
        Ok(())
    }
}
