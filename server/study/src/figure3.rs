//! Figure 3 (paper Section 6): learning curves over seeds (`fig3-<teams>.svg` / `.png`), steps
//! to a win rate of 0.8 and the spread of final win rates (`fig3.md`).

use crate::format::{mean_std, plural, rate_spread, spread, steps_k, steps_to};
use crate::runs::{variant_order, Run};
use crate::StudyRequest;
use anyhow::Result;
use intervene_plot::{write_figure, Chart, Series};
use intervene_stats::seeds::TimeToEvent;
use intervene_train::run::read_metrics;
use intervene_train::RunDir;
use std::collections::BTreeMap;
use std::fmt::Write;

/// Per team size and model: each seed's environment steps to an evaluation win rate of
/// [`THRESHOLD`] (censored at its last evaluation where it never gets there).
pub type Learning = BTreeMap<(String, String), Vec<(u64, TimeToEvent)>>;

/// The win rate whose first crossing measures learning speed (Figure 3's 0.8).
pub const THRESHOLD: f64 = 0.8;

/// Learning curves over seeds, steps to 0.8 and the spread of final win rates (`fig3.md`,
/// `fig3.json` with every seed's figures); returns each seed's steps to 0.8 for the claims on
/// learning speed.
pub fn write_figure3(req: &StudyRequest, runs: &[Run]) -> Result<Learning> {
    let mut md = String::from(
        "# Figure 3: learning over seeds\n\nThe evaluation win rate during training (each run's own evaluations, 100 episodes each by default), against environment steps. Steps to 0.8: the first evaluation at which the mean over seeds reaches 0.8, and per seed (mean (std) over the seeds that reach it). Final: the last evaluation's win rate, mean (std, min, max) over seeds.\n\n| teams | model | seeds | steps to 0.8 (mean curve) | steps to 0.8 per seed, mean (std) [reached] | final win rate, mean (std) [min, max] |\n|---|---|---|---|---|---|\n",
    );
    let mut by_teams: BTreeMap<&str, BTreeMap<&str, Vec<&Run>>> = BTreeMap::new();
    for r in runs {
        by_teams
            .entry(&r.teams)
            .or_default()
            .entry(&r.variant)
            .or_default()
            .push(r);
    }
    let mut learning: Learning = BTreeMap::new();
    let mut per_seed_json = Vec::new();
    for (teams, variants) in by_teams {
        let mut series = Vec::new();
        let mut ordered: Vec<(&str, Vec<&Run>)> = variants.into_iter().collect();
        ordered.sort_by_key(|(v, _)| variant_order(v));
        for (variant, seeds) in ordered {
            // Each seed's evaluations as (env steps, win rate), by evaluation index.
            let mut curves: Vec<Vec<(f64, f64)>> = Vec::new();
            let mut curve_seeds: Vec<u64> = Vec::new();
            for run in &seeds {
                let path = RunDir::new(&run.dir).metrics_path();
                if !path.exists() {
                    continue;
                }
                let lines = read_metrics(&path)?;
                curve_seeds.push(run.seed);
                let per_defender = teams
                    .parse::<intervene_sim::Teams>()
                    .map_or(1, |t| t.defenders) as f64;
                curves.push(
                    lines
                        .iter()
                        .filter_map(|l| {
                            let x = if l.metrics.env_steps > 0 {
                                l.metrics.env_steps as f64
                            } else {
                                l.metrics.global_step as f64 / per_defender
                            };
                            l.eval_win_rate.map(|w| (x, w))
                        })
                        .collect(),
                );
            }
            if curves.is_empty() {
                continue;
            }
            let len = curves.iter().map(Vec::len).min().unwrap_or(0);
            let mut points = Vec::new();
            let mut band = Vec::new();
            for i in 0..len {
                let x = curves.iter().map(|c| c[i].0).sum::<f64>() / curves.len() as f64;
                let ys: Vec<f64> = curves.iter().map(|c| c[i].1).collect();
                let mean = ys.iter().sum::<f64>() / ys.len() as f64;
                let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                points.push((x, mean));
                band.push((x, lo, hi));
            }
            let to_08 = points.iter().find(|p| p.1 >= 0.8).map(|p| p.0);
            let per_seed: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.iter().find(|p| p.1 >= 0.8).map(|p| p.0))
                .collect();
            let (ps_mean, ps_std) = mean_std(&per_seed);
            let finals: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.last().map(|p| p.1))
                .collect();
            let (f_mean, f_std) = mean_std(&finals);
            let f_min = finals.iter().copied().fold(f64::INFINITY, f64::min);
            let f_max = finals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let times: Vec<(u64, TimeToEvent)> = curve_seeds
                .iter()
                .zip(&curves)
                .filter(|(_, c)| !c.is_empty())
                .map(|(&seed, c)| {
                    let t = match c.iter().find(|p| p.1 >= THRESHOLD) {
                        Some(p) => TimeToEvent {
                            time: p.0,
                            reached: true,
                        },
                        None => TimeToEvent {
                            time: c.last().map_or(0.0, |p| p.0),
                            reached: false,
                        },
                    };
                    (seed, t)
                })
                .collect();
            per_seed_json.push(serde_json::json!({
                "teams": teams,
                "variant": variant,
                "seeds": curve_seeds,
                "steps_to_threshold": times.iter().map(|(_, t)| t).collect::<Vec<_>>(),
                "final_win_rate": finals,
            }));
            learning.insert((teams.to_string(), variant.to_string()), times);
            let _ = writeln!(
                md,
                "| {teams} | {variant} | {} | {} | {} [{} of {}] | {f_mean:.3} ({}) [{f_min:.2}, {f_max:.2}] |",
                curves.len(),
                steps_to(to_08),
                if per_seed.is_empty() {
                    "-".into()
                } else {
                    format!(
                        "{} ({})",
                        steps_k(ps_mean),
                        spread(ps_std, per_seed.len(), steps_k)
                    )
                },
                per_seed.len(),
                curves.len(),
                rate_spread(f_std, finals.len()),
            );
            series.push(Series {
                name: format!(
                    "{variant} ({} {})",
                    curves.len(),
                    plural(curves.len(), "seed")
                ),
                points,
                band,
            });
        }
        if series.is_empty() {
            continue;
        }
        let chart = Chart {
            title: format!("{teams}: evaluation win rate during training"),
            x_label: "environment steps".into(),
            y_label: "defender win rate (mean, band: min to max over seeds)".into(),
            series,
            y_range: Some((0.0, 1.0)),
        };
        write_figure(&req.out.join(format!("fig3-{teams}")), &[chart], 1)?;
    }
    md.push_str("\nThe claims on learning speed (`claims.md`) test each seed's steps to 0.8 with Gehan's test, a run that never reaches 0.8 counting as censored at its last evaluation; each seed's figures are in `fig3.json`.\n");
    std::fs::write(req.out.join("fig3.md"), md)?;
    std::fs::write(
        req.out.join("fig3.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "threshold": THRESHOLD,
            "models": per_seed_json,
        }))?,
    )?;
    Ok(learning)
}
