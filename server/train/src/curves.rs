//! A run's learning curves (`curves.svg` / `curves.png`): win rates, return, concept loss and
//! entropy against environment steps, drawn with `intervene_plot`.

use crate::metrics::MetricsLine;
use intervene_plot::{Chart, Series};

/// A run's learning curves: win rate (rollout and evaluation), episodic return, concept loss and
/// entropy against environment steps (samples for lines written before `env_steps`).
pub fn learning_curves(lines: &[MetricsLine]) -> Vec<Chart> {
    let env_steps = lines.iter().any(|l| l.metrics.env_steps > 0);
    let x = |l: &MetricsLine| {
        if env_steps {
            l.metrics.env_steps as f64
        } else {
            l.metrics.global_step as f64
        }
    };
    let x_label = if env_steps {
        "environment steps"
    } else {
        "samples (steps x defenders)"
    };
    let pick = |f: &dyn Fn(&MetricsLine) -> Option<f64>| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| f(l).filter(|v| v.is_finite()).map(|v| (x(l), v)))
            .collect()
    };
    let series = |name: &str, points| Series {
        name: name.into(),
        points,
        band: Vec::new(),
    };
    let chart = |title: &str, y_label: &str, series, y_range| Chart {
        title: title.into(),
        x_label: x_label.into(),
        y_label: y_label.into(),
        series,
        y_range,
    };
    vec![
        chart(
            "win rate",
            "defender win rate",
            vec![
                series("rollout", pick(&|l| l.metrics.win_rate)),
                series("evaluation", pick(&|l| l.eval_win_rate)),
            ],
            Some((0.0, 1.0)),
        ),
        chart(
            "episodic return",
            "return per defender",
            vec![series("return", pick(&|l| l.metrics.episodic_return))],
            None,
        ),
        chart(
            "concept loss",
            "focal + squared error",
            vec![series("concept", pick(&|l| Some(l.metrics.concept_loss)))],
            None,
        ),
        chart(
            "entropy",
            "policy entropy (nats)",
            vec![series("entropy", pick(&|l| Some(l.metrics.entropy)))],
            None,
        ),
    ]
}
