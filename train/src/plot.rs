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
    /// A label above each bar (e.g. its episode): upright where they fit side by side, else
    /// turned to read upwards, and where even those would overlap only the highlighted bars'
    /// (each clear of the one before); empty for none.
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

/// The caption's font size of [`axes`], in pixels.
const CAPTION: u32 = 18;
/// The margin around a panel of [`axes`], in pixels.
const MARGIN: u32 = 12;
/// The height of the x axis' tick labels and description in [`axes`], in pixels.
const X_LABEL_AREA: u32 = 40;
/// The width of the y axis' tick labels and description in [`axes`], in pixels.
const Y_LABEL_AREA: u32 = 60;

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
        .caption(title, (FAMILY, CAPTION))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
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

/// How a bar chart's labels are drawn, from the room a bar has (`pitch`, pixels between bar
/// centres) and the largest label's size (`widest` × `height`, pixels, upright).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BarLabels {
    /// Upright above each bar: they fit side by side.
    Upright,
    /// Turned to read upwards above each bar: upright ones would overlap.
    Turned,
    /// Turned, above the highlighted bars only (the ones a reader looks for), each clear of
    /// the one before: even turned ones would overlap.
    Highlighted,
}

impl BarLabels {
    /// Upright needs the widest label and a 4-pixel gap per bar, turned the text height and 1.
    fn fitting(pitch: f64, (widest, height): (u32, u32)) -> BarLabels {
        if f64::from(widest + 4) <= pitch {
            BarLabels::Upright
        } else if f64::from(height + 1) <= pitch {
            BarLabels::Turned
        } else {
            BarLabels::Highlighted
        }
    }
}

/// Pixels between a label and the top of its bar.
const LABEL_GAP: i32 = 3;

/// The top of a y range from `start` to `end` that leaves the share `f` of its height above
/// `top` (the tallest bar) for a label; `None` when that would leave the bars less than half.
fn headroom(start: f64, end: f64, top: f64, f: f64) -> Option<f64> {
    (f < 0.5).then(|| end.max((top - f * start) / (1.0 - f)))
}

fn draw_bar(c: &BarChart, area: &DrawingArea<BitMapBackend, Shift>) -> DrawResult {
    let bars: Vec<_> = (c
        .bars
        .iter()
        .zip(c.labels.iter().map(Some).chain(std::iter::repeat(None))))
    .filter(|(b, _)| b.2.is_finite())
    .collect();
    let xs = span(c.bars.iter().flat_map(|b| [b.0, b.1]));
    let mut ys = span(c.bars.iter().map(|b| b.2).chain([0.0]));
    let font = (FAMILY, 12).into_font();
    let upright = TextStyle::from(font.clone()).pos(Pos::new(HPos::Center, VPos::Bottom));
    let mut size = (0, 0);
    for (_, label) in &bars {
        if let Some(label) = label {
            let (w, h) = area.estimate_text_size(label, &upright)?;
            size = (size.0.max(w), size.1.max(h));
        }
    }
    // The plot inside the axes of `axes`: the panel less its caption (and the space under
    // it), label areas and margins. Known before drawing, to fit the labels to it.
    let (width, height) = area.dim_in_pixel();
    let plot = (
        f64::from(width.saturating_sub(Y_LABEL_AREA + 2 * MARGIN).max(1)),
        f64::from(
            height
                .saturating_sub(X_LABEL_AREA + 2 * MARGIN + CAPTION + 10)
                .max(1),
        ),
    );
    let x_per_pixel = (xs.end - xs.start) / plot.0;
    let layout = BarLabels::fitting(bar_spacing(&c.bars) / x_per_pixel, size);
    // The label's (width, height) as drawn: turned ones stand on their side.
    let drawn = match layout {
        BarLabels::Upright => size,
        _ => (size.1, size.0),
    };
    // Room above the tallest bar for its label, or no labels where there is none.
    let top = bars.iter().map(|(b, _)| b.2).fold(0.0, f64::max);
    let room = f64::from(drawn.1) + f64::from(LABEL_GAP) + 2.0;
    let labelled = match headroom(ys.start, ys.end, top, room / plot.1) {
        Some(end) if size.0 > 0 => {
            ys.end = end;
            true
        }
        _ => false,
    };
    let mut chart = axes(
        area,
        [&c.title, &c.x_label, &c.y_label],
        xs.clone(),
        ys,
        c.integer_x,
    )?;
    let style = match layout {
        BarLabels::Upright => upright,
        _ => TextStyle::from(font.transform(FontTransform::Rotate270))
            .pos(Pos::new(HPos::Left, VPos::Center)),
    };
    chart.draw_series(bars.iter().map(|&(&(a, b, h, hot), _)| {
        let color = if hot { PALETTE[3] } else { PALETTE[0] };
        Rectangle::new([(a, 0.0), (b, h)], color.filled())
    }))?;
    // A label stands on the tallest bar under it (a wide one spans its neighbours too). In
    // `Highlighted`, one is drawn only if its bar's centre is a label's width from the last.
    let half = f64::from(drawn.0) / 2.0 * x_per_pixel;
    let mut last = f64::NEG_INFINITY;
    let mut labels = Vec::new();
    for &(&(a, b, _, hot), label) in bars.iter().filter(|_| labelled) {
        let (Some(label), centre) = (label, (a + b) / 2.0) else {
            continue;
        };
        if layout == BarLabels::Highlighted && !(hot && centre - last > 2.0 * half) {
            continue;
        }
        last = centre;
        let under = (bars.iter())
            .filter(|(b, _)| b.0.min(b.1) <= centre + half && b.0.max(b.1) >= centre - half)
            .map(|(b, _)| b.2)
            .fold(0.0, f64::max);
        labels.push(
            EmptyElement::at((centre, under))
                + Text::new(label.to_string(), (0, -LABEL_GAP), style.clone()),
        );
    }
    chart.draw_series(labels)?;
    Ok(())
}

/// The smallest distance between the centres of neighbouring bars (in x units), or the
/// width of the one bar.
fn bar_spacing(bars: &[(f64, f64, f64, bool)]) -> f64 {
    let mut centres: Vec<f64> = bars.iter().map(|b| (b.0 + b.1) / 2.0).collect();
    centres.sort_by(f64::total_cmp);
    (centres.windows(2).map(|w| w[1] - w[0]))
        .filter(|d| *d > 0.0)
        .reduce(f64::min)
        .unwrap_or_else(|| bars.first().map_or(1.0, |b| (b.1 - b.0).abs()))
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
    fn bar_labels_stand_upright_turn_or_keep_to_highlighted_bars_as_room_allows() {
        // A 14x12-pixel label: upright needs 14 + 4 pixels per bar, turned 12 + 1.
        assert_eq!(BarLabels::fitting(18.0, (14, 12)), BarLabels::Upright);
        assert_eq!(BarLabels::fitting(17.9, (14, 12)), BarLabels::Turned);
        assert_eq!(BarLabels::fitting(13.0, (14, 12)), BarLabels::Turned);
        assert_eq!(BarLabels::fitting(12.9, (14, 12)), BarLabels::Highlighted);
        // The ranking's bars sit at x - 0.9 .. x - 0.1: their centres are 1 apart.
        let ranks: Vec<_> = (1..=4)
            .map(|x| (x as f64 - 0.9, x as f64 - 0.1, 1.0, false))
            .collect();
        assert!((bar_spacing(&ranks) - 1.0).abs() < 1e-12);
        assert!((bar_spacing(&ranks[..1]) - 0.8).abs() < 1e-12);
    }

    #[test]
    fn headroom_leaves_the_asked_share_above_the_tallest_bar() {
        let share = |start: f64, end: f64, top: f64| (end - top) / (end - start);
        // Bars up to 10 on 0..10: the range grows to 12.5, whose top fifth is above 10.
        let end = headroom(0.0, 10.0, 10.0, 0.2).expect("room");
        assert!((end - 12.5).abs() < 1e-12 && (share(0.0, end, 10.0) - 0.2).abs() < 1e-12);
        // From -5: 15, a quarter of 20 above 10.
        let end = headroom(-5.0, 10.0, 10.0, 0.25).expect("room");
        assert!((end - 15.0).abs() < 1e-12 && (share(-5.0, end, 10.0) - 0.25).abs() < 1e-12);
        // Room enough already: unchanged. Half the plot or more: no labels.
        assert_eq!(headroom(0.0, 100.0, 10.0, 0.2), Some(100.0));
        assert_eq!(headroom(0.0, 10.0, 10.0, 0.5), None);
    }

    /// The dark pixels of a 900x360 ranking of `n` bars, with episode labels or without.
    fn ink_of_ranking(n: usize, labelled: bool, hot: impl Fn(usize) -> bool) -> Result<usize> {
        let bar = BarChart {
            bars: (1..=n)
                .map(|x| (x as f64 - 0.9, x as f64 - 0.1, x as f64, hot(x)))
                .collect(),
            labels: match labelled {
                true => (1..=n).map(|x| (100 + x).to_string()).collect(),
                false => Vec::new(),
            },
            integer_x: true,
            ..BarChart::default()
        };
        let img = image::load_from_memory(&png(900, 360, &[Chart::Bar(bar)])?)
            .map_err(|e| Error::Plot(e.to_string()))?
            .to_rgb8();
        Ok(img
            .pixels()
            .filter(|p| p.0.iter().all(|&c| c < 100))
            .count())
    }

    #[test]
    fn many_bars_keep_their_labels() -> Result<()> {
        // 48 episodes (more than the 40 that used to lose every label) are labelled, turned.
        let gained = ink_of_ranking(48, true, |_| false)? - ink_of_ranking(48, false, |_| false)?;
        assert!(
            gained > 48 * 20,
            "every bar's label drawn: {gained} dark pixels"
        );
        // At 300 there is room for the few highlighted ones only.
        let hot = |x: usize| x % 100 == 7;
        let gained = ink_of_ranking(300, true, hot)? - ink_of_ranking(300, false, hot)?;
        assert!(
            (3 * 20..3 * 150).contains(&gained),
            "three labels drawn: {gained} dark pixels"
        );
        Ok(())
    }

    #[test]
    fn an_empty_chart_still_renders() -> Result<()> {
        let bytes = png(200, 100, &[Chart::Line(LineChart::default())])?;
        assert!(bytes.starts_with(b"\x89PNG"));
        Ok(())
    }
}
