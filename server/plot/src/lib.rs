//! Figures with plotters: panels of line charts with ticks, a grid, axis labels with units, a
//! legend and bands (a spread over seeds), written as SVG and PNG. A run's learning curves
//! (`curves.svg` / `curves.png`, `intervene_train::curves`), the severity sweep's and the study's
//! figures are drawn with it.
//!
//! PNG goes through plotters' pixel buffer and the `png` encoder; text is drawn with the bundled
//! DejaVu Sans (`assets/fonts`, its licence beside it), so a figure looks the same everywhere.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// One line, with an optional band around it.
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// `(x, y)` points in order of x.
    pub points: Vec<(f64, f64)>,
    /// `(x, low, high)`, drawn as a translucent area; empty for none.
    pub band: Vec<(f64, f64, f64)>,
}

/// One panel.
#[derive(Clone, Debug, Default)]
pub struct Chart {
    /// Title above the panel.
    pub title: String,
    /// X axis label, with its unit.
    pub x_label: String,
    /// Y axis label, with its unit.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// A fixed y range (such as `[0, 1]` for a win rate); `None` fits the data.
    pub y_range: Option<(f64, f64)>,
}

/// Pixel size of one panel.
const PANEL: (u32, u32) = (560, 340);

/// The colours of successive series (matplotlib's tab10).
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];

const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            // The bundled font is a valid TrueType file; a failure would only lose text.
            let _ = plotters::style::register_font("sans-serif", style, FONT);
        }
    });
}

fn size(charts: &[Chart], cols: usize) -> (u32, u32) {
    let cols = cols.clamp(1, charts.len().max(1));
    let rows = charts.len().div_ceil(cols).max(1);
    (PANEL.0 * cols as u32, PANEL.1 * rows as u32)
}

/// Smallest and largest of `xs`, widened where they are equal or absent.
fn bounds(xs: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = xs
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    charts: &[Chart],
    cols: usize,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing a figure: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let cols = cols.clamp(1, charts.len().max(1));
    let rows = charts.len().div_ceil(cols).max(1);
    let areas = root.split_evenly((rows, cols));
    for (chart, area) in charts.iter().zip(areas) {
        let (x0, x1) = bounds(chart.series.iter().flat_map(|s| {
            s.points
                .iter()
                .map(|p| p.0)
                .chain(s.band.iter().map(|b| b.0))
        }));
        let (y0, y1) = chart.y_range.unwrap_or_else(|| {
            let (lo, hi) = bounds(chart.series.iter().flat_map(|s| {
                s.points
                    .iter()
                    .map(|p| p.1)
                    .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
            }));
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        });
        let mut ctx = ChartBuilder::on(&area)
            .caption(
                &chart.title,
                ("sans-serif", 16).into_font().style(FontStyle::Bold),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err)?;
        ctx.configure_mesh()
            .x_desc(&chart.x_label)
            .y_desc(&chart.y_label)
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&|v| tick(*v, x1 - x0))
            .y_label_formatter(&|v| tick(*v, y1 - y0))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        for (i, s) in chart.series.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            if !s.band.is_empty() {
                let outline: Vec<(f64, f64)> = s
                    .band
                    .iter()
                    .map(|b| (b.0, b.2))
                    .chain(s.band.iter().rev().map(|b| (b.0, b.1)))
                    .collect();
                ctx.draw_series(std::iter::once(Polygon::new(
                    outline,
                    colour.mix(0.18).filled(),
                )))
                .map_err(err)?;
            }
            ctx.draw_series(LineSeries::new(
                s.points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(err)?
            .label(&s.name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
        }
        if chart.series.iter().any(|s| !s.name.is_empty()) {
            // The legend goes in the right-hand corner the lines leave free: below them where
            // they end high, above where they end low.
            let tail: Vec<f64> = chart
                .series
                .iter()
                .flat_map(|s| s.points.iter().skip(s.points.len() * 7 / 10).map(|p| p.1))
                .collect();
            let end = tail.iter().sum::<f64>() / tail.len().max(1) as f64;
            let position = if end > (y0 + y1) / 2.0 {
                SeriesLabelPosition::LowerRight
            } else {
                SeriesLabelPosition::UpperRight
            };
            ctx.configure_series_labels()
                .position(position)
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(160, 160, 160))
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The panels as an SVG document, `cols` panels per row.
pub fn render_svg(charts: &[Chart], cols: usize) -> Result<String, String> {
    register_font();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size(charts, cols)).into_drawing_area();
        draw(root, charts, cols)?;
    }
    Ok(svg)
}

/// The panels as a PNG file's bytes.
pub fn render_png(charts: &[Chart], cols: usize) -> Result<Vec<u8>, String> {
    register_font();
    let (w, h) = size(charts, cols);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        draw(root, charts, cols)?;
    }
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .map_err(|e| format!("encoding a PNG: {e}"))?;
    writer
        .write_image_data(&pixels)
        .map_err(|e| format!("encoding a PNG: {e}"))?;
    writer
        .finish()
        .map_err(|e| format!("encoding a PNG: {e}"))?;
    Ok(out)
}

/// Writes `<stem>.svg` and `<stem>.png`.
pub fn write_figure(stem: &Path, charts: &[Chart], cols: usize) -> anyhow::Result<()> {
    let svg = render_svg(charts, cols).map_err(anyhow::Error::msg)?;
    let png = render_png(charts, cols).map_err(anyhow::Error::msg)?;
    let with = |ext: &str| stem.with_extension(ext);
    std::fs::write(with("svg"), svg)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", with("svg").display()))?;
    std::fs::write(with("png"), png)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", with("png").display()))?;
    Ok(())
}

/// Compact tick labels: 1.2M, 350k, 0.85.
/// A tick label on an axis spanning `span`: as many decimals as six ticks over that span need
/// (so integer steps such as k = 0, 2, 4 print without any), thousands and millions as `k` and `M`.
fn tick(v: f64, span: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e4 {
        format!("{:.0}k", v / 1e3)
    } else {
        let step = (span / 6.0).abs();
        let by_step = if step >= 1.0 || !step.is_finite() || step == 0.0 {
            0
        } else {
            (-step.log10()).ceil().clamp(1.0, 4.0) as usize
        };
        // A tick between the step's decimals (0.25 on a 0.1 grid) keeps its own.
        let exact = (0..=4)
            .find(|&d| {
                let m = 10f64.powi(d as i32);
                ((v * m).round() - v * m).abs() < 1e-6
            })
            .unwrap_or(4);
        let decimals = by_step.max(exact);
        let text = format!("{v:.decimals$}");
        // "-0.0" reads as a different tick from "0.0".
        if text
            .trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            text.trim_start_matches('-').to_string()
        } else {
            text
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_carry_the_decimals_their_axis_needs() {
        assert_eq!(tick(2.0, 8.0), "2");
        assert_eq!(tick(0.0, 8.0), "0");
        assert_eq!(tick(0.4, 1.0), "0.4");
        assert_eq!(tick(0.25, 1.0), "0.25");
        assert_eq!(tick(-0.0, 1.0), "0.0");
        assert_eq!(tick(-0.2, 1.0), "-0.2");
        assert_eq!(tick(20.0, 64.0), "20");
        assert_eq!(tick(500_000.0, 2e6), "500k");
        assert_eq!(tick(1_500_000.0, 2e6), "1.5M");
    }

    #[test]
    fn a_figure_has_ticks_labels_a_legend_and_a_band_in_svg_and_png() {
        let charts = vec![Chart {
            title: "win rate".into(),
            x_label: "environment steps".into(),
            y_label: "defender win rate".into(),
            series: vec![Series {
                name: "hard".into(),
                points: vec![(0.0, 0.1), (5e5, 0.6), (1e6, 0.8)],
                band: vec![(0.0, 0.0, 0.2), (5e5, 0.5, 0.7), (1e6, 0.7, 0.9)],
            }],
            y_range: Some((0.0, 1.0)),
        }];
        let svg = render_svg(&charts, 1).unwrap();
        for want in [
            "environment steps",
            "defender win rate",
            "hard",
            "k\n</text>",
            "\n0.8\n",
            "polyline",
            "polygon",
        ] {
            assert!(svg.contains(want), "the SVG lacks {want}");
        }
        let png = render_png(&charts, 1).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert!(
            png.len() > 5_000,
            "a PNG of {} bytes has no content",
            png.len()
        );
    }
}
