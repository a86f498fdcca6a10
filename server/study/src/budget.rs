//! The intervention-budget curves (beyond the paper; `budget.md`, `budget.svg` / `.png`): the
//! corrective oracle on at most k concept groups per defender and step; see [`crate::effects`].

use anyhow::Result;
use burn::tensor::Device;
use intervene_plot::{write_figure, Chart, Series};
use intervene_policy::agent::{Budget, BudgetPick, Sampling};
use intervene_policy::ConceptPolicy;
use intervene_sim::{GameConfig, StrategyChoice};
use intervene_train::{evaluate, EvalSpec};
use std::fmt::Write;
use std::path::Path;

/// The intervention-budget curves for the given models (hard and soft), on `sim` and `real`.
pub fn budget_curves(
    models: &[(&ConceptPolicy, String)],
    out: &Path,
    episodes: u64,
    seed: u64,
    calibration_seed: u64,
    device: &Device,
) -> Result<String> {
    let mut md = format!(
        "# Intervention budget\n\nThe corrective oracle may look at no more than k concept groups per defender and step, picked without seeing the truth: by the model's uncertainty (a discrete group's 1 - max probability; a continuous concept's miss rate, measured on 200 calibration episodes from seed {calibration_seed}, since the model has no error head) or uniformly at random. Win rate over {episodes} episodes from seed {seed}, sampled actions.\n\n| model | profile | pick | win rate by k (0 to every group) |\n|---|---|---|---|\n"
    );
    let mut charts = Vec::new();
    for profile in ["sim", "real"] {
        let game = GameConfig::profile(profile)?;
        let mut series = Vec::new();
        for (policy, name) in models {
            let schema = policy.schema();
            let groups = schema.groups.len();
            let spec = |budget: Option<Budget>, episodes, seed| EvalSpec {
                game: game.clone().with_frame(policy.config.observation_frame),
                teams: policy.config.teams(),
                strategy: StrategyChoice::Sampled,
                episodes,
                seed,
                oracle: policy.config.concepts.clone(),
                oracle_mode: intervene_sim::OracleMode::Corrective,
                sampling: Sampling::Sample,
                budget,
            };
            // Calibration: the plain model's miss rates (no oracle).
            let mut calib = spec(None, 200, calibration_seed);
            calib.oracle = Vec::new();
            let miss = evaluate(policy, &calib, device)?.miss_rates;
            for pick in [BudgetPick::Uncertainty, BudgetPick::Random] {
                let mut points = Vec::new();
                let mut band = Vec::new();
                let mut cells = Vec::new();
                for k in 0..=groups {
                    let b = Budget {
                        k,
                        pick,
                        continuous_miss: miss.clone(),
                    };
                    let r = evaluate(policy, &spec(Some(b), episodes, seed), device)?;
                    points.push((k as f64, r.win_rate.rate));
                    band.push((k as f64, r.win_rate.low, r.win_rate.high));
                    cells.push(format!("{k}: {:.3}", r.win_rate.rate));
                }
                let pick_name = match pick {
                    BudgetPick::Uncertainty => "uncertainty",
                    BudgetPick::Random => "random",
                };
                let _ = writeln!(
                    md,
                    "| {name} | `{profile}` | {pick_name} | {} |",
                    cells.join(", ")
                );
                series.push(Series {
                    name: format!("{name}, {pick_name}"),
                    points,
                    band,
                });
            }
        }
        charts.push(Chart {
            title: format!("{profile}: win rate against the oracle's budget"),
            x_label: "concept groups the oracle may correct per defender and step (k)".into(),
            y_label: "defender win rate (band: 95% interval over episodes)".into(),
            series,
            y_range: Some((0.0, 1.0)),
        });
    }
    write_figure(&out.join("budget"), &charts, 2)?;
    std::fs::write(out.join("budget.md"), &md)?;
    Ok(md)
}
