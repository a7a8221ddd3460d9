//! Plots for the report: a grid of line-chart panels written as SVG and PNG (plotters).
//!
//! Text is rendered with plotters' `ab_glyph` backend from the DejaVu Sans file committed
//! under `assets/fonts/` (Bitstream Vera licence beside it), so PNG output needs no system
//! fontconfig or freetype: `cargo run` works on a machine with only the Rust toolchain.

use std::fs;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// DejaVu Sans, embedded so that plots render identically everywhere.
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FONT_FAMILY: &str = "sans-serif";

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stroke {
    /// A solid line.
    Solid,
    /// A dashed line.
    Dashed,
    /// Filled dots at the points, no line.
    Dots,
}

/// One line of a panel.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend text; empty for no legend entry.
    pub label: String,
    /// (x, y) points; non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
    /// Line colour.
    pub color: RGBColor,
    /// Solid, dashed or dots.
    pub stroke: Stroke,
}

impl Series {
    /// A solid line.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            label: label.into(),
            points,
            color,
            stroke: Stroke::Solid,
        }
    }

    /// The same series drawn with another stroke.
    pub fn with_stroke(mut self, stroke: Stroke) -> Self {
        self.stroke = stroke;
        self
    }
}

/// One chart of a figure.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// X axis description.
    pub x_label: String,
    /// Y axis description.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Vertical marker lines at these x values (e.g. the train/test split).
    pub vlines: Vec<f64>,
    /// Same scale on both axes (trajectories in the plane).
    pub equal_aspect: bool,
    /// Fit the y axis to this series only (with a generous margin) and draw the others'
    /// points beyond it at the edge, so one diverging line cannot flatten the rest.
    pub focus: Option<usize>,
}

/// One ground-plane panel (X, Y in m, equal scales, the y axis fitted to the first
/// series) as a whole figure: the report's trajectory-over-path plots.
pub fn ground_plane(title: String, series: Vec<Series>) -> FigureSpec {
    FigureSpec {
        title: String::new(),
        panels: vec![Panel {
            title,
            x_label: "X [m]".into(),
            y_label: "Y [m]".into(),
            series,
            equal_aspect: true,
            focus: Some(0),
            ..Panel::default()
        }],
        columns: 1,
        size: (900, 700),
    }
}

/// A figure: a title and panels laid out in a grid of `columns`.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureSpec {
    /// Title over the whole figure; empty for none.
    pub title: String,
    /// The panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row (at least 1).
    pub columns: usize,
    /// Size in pixels (PNG) or user units (SVG).
    pub size: (u32, u32),
}

/// Palette: simulated truth, training-block prediction, test-block prediction, free run,
/// and three extra colours.
pub const TRUTH: RGBColor = RGBColor(20, 20, 20);
/// Training-block one-step prediction.
pub const TRAIN: RGBColor = RGBColor(31, 119, 180);
/// Test-block one-step prediction.
pub const TEST: RGBColor = RGBColor(214, 39, 40);
/// Free-run (recursive) prediction.
pub const FREE_RUN: RGBColor = RGBColor(255, 127, 14);
/// Colours for many lines in one panel (the six states).
pub const CYCLE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Renders `spec` to `<dir>/<stem>.svg` and `<dir>/<stem>.png`; returns the SVG markup.
pub fn render(spec: &FigureSpec, dir: &Path, stem: &str) -> Result<String> {
    register_font()?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, spec.size).into_drawing_area();
        draw_figure(&root, spec).with_context(|| format!("drawing {stem}.svg"))?;
    }
    let svg_path = dir.join(format!("{stem}.svg"));
    fs::write(&svg_path, &svg).with_context(|| format!("writing {}", svg_path.display()))?;
    let png_path = dir.join(format!("{stem}.png"));
    {
        let root = BitMapBackend::new(&png_path, spec.size).into_drawing_area();
        draw_figure(&root, spec).with_context(|| format!("drawing {}", png_path.display()))?;
    }
    Ok(svg)
}

fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded plot font could not be loaded"))
    }
}

fn plot_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

fn draw_figure<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, spec: &FigureSpec) -> Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let body = if spec.title.is_empty() {
        root.clone()
    } else {
        root.titled(&spec.title, (FONT_FAMILY, 22))
            .map_err(plot_err)?
    };
    let columns = spec.columns.max(1);
    let rows = spec.panels.len().div_ceil(columns).max(1);
    let areas = body.split_evenly((rows, columns));
    for (area, panel) in areas.iter().zip(&spec.panels) {
        draw_panel(area, panel)?;
    }
    root.present().map_err(plot_err)?;
    Ok(())
}

const X_LABEL_AREA: u32 = 40;
const Y_LABEL_AREA: u32 = 72;
const CAPTION_AREA: u32 = 28;
const MARGIN: u32 = 10;

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<()> {
    let (w, h) = area.dim_in_pixel();
    let plot_w = w.saturating_sub(Y_LABEL_AREA + 2 * MARGIN).max(1);
    let plot_h = h
        .saturating_sub(X_LABEL_AREA + CAPTION_AREA + 2 * MARGIN)
        .max(1);
    let (xr, yr) = panel_ranges(panel, (plot_w, plot_h));
    let clamp_y = |y: f64| {
        if panel.focus.is_some() {
            y.clamp(yr.0, yr.1)
        } else {
            y
        }
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT_FAMILY, 16))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style((FONT_FAMILY, 12))
        .axis_desc_style((FONT_FAMILY, 13))
        .x_labels(6)
        .y_labels(6)
        .draw()
        .map_err(plot_err)?;
    for &x in &panel.vlines {
        if x.is_finite() {
            chart
                .draw_series(LineSeries::new(
                    vec![(x, yr.0), (x, yr.1)],
                    BLACK.mix(0.35).stroke_width(1),
                ))
                .map_err(plot_err)?;
        }
    }
    let mut legend = false;
    for s in &panel.series {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| (x, clamp_y(y)))
            .collect();
        let style = s.color.stroke_width(2);
        let anno = match s.stroke {
            Stroke::Solid => chart.draw_series(LineSeries::new(pts, style)),
            Stroke::Dashed => chart.draw_series(DashedLineSeries::new(pts, 8, 5, style)),
            Stroke::Dots => chart.draw_series(
                pts.into_iter()
                    .map(|p| Circle::new(p, 4, s.color.filled()))
                    .collect::<Vec<_>>(),
            ),
        }
        .map_err(plot_err)?;
        if !s.label.is_empty() {
            legend = true;
            let color = s.color;
            anno.label(s.label.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        }
    }
    if legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT_FAMILY, 12))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(plot_err)?;
    }
    Ok(())
}

/// Axis ranges covering every finite point with a margin; equal scales when asked.
fn panel_ranges(panel: &Panel, plot_px: (u32, u32)) -> ((f64, f64), (f64, f64)) {
    let mut xs = (f64::INFINITY, f64::NEG_INFINITY);
    let mut ys = (f64::INFINITY, f64::NEG_INFINITY);
    let mut fs = (f64::INFINITY, f64::NEG_INFINITY);
    for (i, s) in panel.series.iter().enumerate() {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                xs = (xs.0.min(x), xs.1.max(x));
                ys = (ys.0.min(y), ys.1.max(y));
                if panel.focus == Some(i) {
                    fs = (fs.0.min(y), fs.1.max(y));
                }
            }
        }
    }
    let mut xr = padded(xs);
    let mut yr = padded(ys);
    if panel.focus.is_some() && fs.0.is_finite() {
        let (lo, hi) = padded(fs);
        let extra = (hi - lo) * FOCUS_MARGIN;
        yr = (yr.0.max(lo - extra), yr.1.min(hi + extra));
    }
    if panel.equal_aspect {
        let (pw, ph) = (f64::from(plot_px.0), f64::from(plot_px.1));
        let per_px = ((xr.1 - xr.0) / pw).max((yr.1 - yr.0) / ph);
        let (cx, cy) = ((xr.0 + xr.1) / 2.0, (yr.0 + yr.1) / 2.0);
        xr = (cx - per_px * pw / 2.0, cx + per_px * pw / 2.0);
        yr = (cy - per_px * ph / 2.0, cy + per_px * ph / 2.0);
    }
    (xr, yr)
}

/// Extra room around the focus series, as a share of its span, on each side.
const FOCUS_MARGIN: f64 = 0.5;

/// Relative margin added on each side of the data range.
const RANGE_PAD: f64 = 0.05;

fn padded((lo, hi): (f64, f64)) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span <= f64::EPSILON * lo.abs().max(hi.abs()).max(1.0) {
        let half = (lo.abs() * 0.05).max(1e-9);
        return (lo - half, hi + half);
    }
    (lo - span * RANGE_PAD, hi + span * RANGE_PAD)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> FigureSpec {
        let sine: Vec<(f64, f64)> = (0..200)
            .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).sin()))
            .collect();
        FigureSpec {
            title: "Test figure θ ω".into(),
            panels: vec![
                Panel {
                    title: "sine".into(),
                    x_label: "t (s)".into(),
                    y_label: "x (m)".into(),
                    series: vec![
                        Series::line("truth", sine.clone(), TRUTH),
                        Series::line("dashed", sine, TEST).with_stroke(Stroke::Dashed),
                        Series::line("start", vec![(0.0, 0.0)], TRAIN).with_stroke(Stroke::Dots),
                    ],
                    vlines: vec![10.0],
                    equal_aspect: false,
                    focus: None,
                },
                Panel {
                    title: "empty and NaN".into(),
                    series: vec![Series::line("nan", vec![(f64::NAN, 1.0)], TRAIN)],
                    equal_aspect: true,
                    ..Panel::default()
                },
            ],
            columns: 2,
            size: (640, 320),
        }
    }

    #[test]
    fn render_writes_svg_and_png_with_text() {
        let dir = tempfile::tempdir().unwrap();
        let svg = render(&spec(), dir.path(), "fig").unwrap();
        assert!(svg.contains("<svg"));
        assert!(svg.contains("Test figure"), "titles are text in the SVG");
        let png = std::fs::read(dir.path().join("fig.png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(
            std::fs::read_to_string(dir.path().join("fig.svg")).unwrap(),
            svg
        );
    }

    #[test]
    fn png_text_is_rendered_with_the_embedded_font() {
        let dir = tempfile::tempdir().unwrap();
        let mut with_text = spec();
        with_text.panels.truncate(1);
        let mut without = with_text.clone();
        without.title.clear();
        render(&with_text, dir.path(), "a").unwrap();
        render(&without, dir.path(), "b").unwrap();
        let a = std::fs::read(dir.path().join("a.png")).unwrap();
        let b = std::fs::read(dir.path().join("b.png")).unwrap();
        assert_ne!(a, b, "a title must change the pixels");
    }

    #[test]
    fn focus_keeps_a_diverging_series_from_stretching_the_axis() {
        let panel = Panel {
            series: vec![
                Series::line("truth", vec![(0.0, 0.0), (1.0, 1.0)], TRUTH),
                Series::line("diverged", vec![(0.0, 0.0), (1.0, 1e9)], TEST),
            ],
            focus: Some(0),
            ..Panel::default()
        };
        let (_, yr) = panel_ranges(&panel, (400, 300));
        assert!(yr.1 < 2.0, "{yr:?}");
        let unfocused = Panel {
            focus: None,
            ..panel
        };
        assert!(panel_ranges(&unfocused, (400, 300)).1.1 > 1e8);
    }

    #[test]
    fn degenerate_ranges_are_widened() {
        let (lo, hi) = padded((2.0, 2.0));
        assert!(lo < 2.0 && hi > 2.0);
        assert_eq!(padded((f64::INFINITY, f64::NEG_INFINITY)), (0.0, 1.0));
    }

    #[test]
    fn equal_aspect_gives_equal_scales() {
        let panel = Panel {
            series: vec![Series::line("", vec![(0.0, 0.0), (10.0, 1.0)], TRUTH)],
            equal_aspect: true,
            ..Panel::default()
        };
        let (xr, yr) = panel_ranges(&panel, (400, 200));
        let sx = (xr.1 - xr.0) / 400.0;
        let sy = (yr.1 - yr.0) / 200.0;
        assert!((sx - sy).abs() < 1e-12);
        assert!(xr.0 <= 0.0 && xr.1 >= 10.0);
    }
}
