//! Learning curves as a standalone SVG: win rate (rollout and evaluation), episodic return,
//! concept loss and entropy against training steps.

use crate::run::MetricsLine;
use std::fmt::Write;

const W: f64 = 420.0;
const H: f64 = 240.0;
const PAD: f64 = 44.0;

struct Series<'a> {
    name: &'a str,
    colour: &'a str,
    points: Vec<(f64, f64)>,
}

/// The SVG text for a run's metrics.
pub fn learning_curves_svg(lines: &[MetricsLine]) -> String {
    let x = |l: &MetricsLine| l.metrics.global_step as f64;
    let pick = |f: &dyn Fn(&MetricsLine) -> Option<f64>| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| f(l).filter(|v| v.is_finite()).map(|v| (x(l), v)))
            .collect()
    };
    let panels = [
        (
            "win rate",
            vec![
                Series {
                    name: "rollout",
                    colour: "#1f77b4",
                    points: pick(&|l| l.metrics.win_rate),
                },
                Series {
                    name: "evaluation",
                    colour: "#d62728",
                    points: pick(&|l| l.eval_win_rate),
                },
            ],
        ),
        (
            "episodic return",
            vec![Series {
                name: "return",
                colour: "#2ca02c",
                points: pick(&|l| l.metrics.episodic_return),
            }],
        ),
        (
            "concept loss",
            vec![Series {
                name: "concept",
                colour: "#9467bd",
                points: pick(&|l| Some(l.metrics.concept_loss)),
            }],
        ),
        (
            "entropy",
            vec![Series {
                name: "entropy",
                colour: "#ff7f0e",
                points: pick(&|l| Some(l.metrics.entropy)),
            }],
        ),
    ];
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{}" font-family="sans-serif" font-size="11">"#,
        2.0 * W,
        2.0 * H
    );
    let _ = write!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    for (i, (title, series)) in panels.iter().enumerate() {
        let (ox, oy) = ((i % 2) as f64 * W, (i / 2) as f64 * H);
        panel(&mut svg, ox, oy, title, series);
    }
    svg.push_str("</svg>\n");
    svg
}

fn panel(svg: &mut String, ox: f64, oy: f64, title: &str, series: &[Series]) {
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .collect();
    let _ = write!(
        svg,
        r#"<text x="{}" y="{}" font-size="13" font-weight="bold">{title}</text>"#,
        ox + PAD,
        oy + 16.0
    );
    let (x0, x1) = bounds(all.iter().map(|p| p.0));
    let (mut y0, mut y1) = bounds(all.iter().map(|p| p.1));
    if title == "win rate" {
        (y0, y1) = (0.0, 1.0);
    }
    let (pw, ph) = (W - 1.5 * PAD, H - 2.0 * PAD);
    let sx = |x: f64| ox + PAD + (x - x0) / (x1 - x0).max(1e-12) * pw;
    let sy = |y: f64| oy + PAD + ph - (y - y0) / (y1 - y0).max(1e-12) * ph;
    let _ = write!(
        svg,
        r##"<rect x="{}" y="{}" width="{pw}" height="{ph}" fill="none" stroke="#999"/>"##,
        ox + PAD,
        oy + PAD
    );
    for (v, anchor_y) in [(y0, sy(y0)), (y1, sy(y1))] {
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" text-anchor="end">{}</text>"#,
            ox + PAD - 4.0,
            anchor_y + 4.0,
            short(v)
        );
    }
    for v in [x0, x1] {
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            sx(v),
            oy + PAD + ph + 14.0,
            short(v)
        );
    }
    let _ = write!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle">steps</text>"#,
        ox + PAD + pw / 2.0,
        oy + PAD + ph + 28.0
    );
    for (k, s) in series.iter().enumerate() {
        if s.points.is_empty() {
            continue;
        }
        let pts: Vec<String> = s
            .points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        let _ = write!(
            svg,
            r#"<polyline fill="none" stroke="{}" stroke-width="1.5" points="{}"/>"#,
            s.colour,
            pts.join(" ")
        );
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" fill="{}">{}</text>"#,
            ox + W - 110.0,
            oy + 16.0 + 13.0 * k as f64,
            s.colour,
            s.name
        );
    }
}

fn bounds(xs: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in xs {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    (lo, hi)
}

fn short(v: f64) -> String {
    if v.abs() >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if v.abs() >= 1e3 {
        format!("{:.0}k", v / 1e3)
    } else {
        format!("{v:.2}")
    }
}
