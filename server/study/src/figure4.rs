//! Figure 4 (paper Section 6): what forcing Strategy, Range and Target does to the defenders, on
//! every seed of hard 3v3 (Strategy) and hard 2v2 (Range, Target), every defender forced at
//! every step (`fig4.md`, `fig4.json`, `fig4-strategy.svg` / `.png`); see [`crate::effects`].
//!
//! Each seed's checkpoint plays every arm on the same episodes, so a seed gives one figure per
//! arm (the mean over its episodes); the claims compare arms paired by seed, and the intervals
//! are over seeds. No figure rests on one chosen seed.

use crate::cache::{Checkpoint, EvalCache};
use crate::effects::{play, Tally};
use crate::format::plural;
use crate::verdict::Claim;
use anyhow::{Context, Result};
use burn::tensor::Device;
use intervene_plot::{write_figure, Chart, Series};
use intervene_sim::{ConceptValue, GameConfig, Named, Strategy};
use intervene_stats::seeds::{self, Estimate};
use serde::Serialize;
use std::fmt::Write;
use std::path::Path;

/// Figure 4's per-step curves end where fewer episodes than this are still running in a seed.
const MIN_RUNNING: u64 = 5;

/// One arm's per-seed figures.
#[derive(Clone, Debug, Serialize)]
pub struct ArmFigures {
    /// The arm ("forced left", "1 (in range)", ...).
    pub arm: String,
    /// Training seeds.
    pub seeds: Vec<u64>,
    /// One figure per seed: the mean over that checkpoint's episodes.
    pub values: Vec<f64>,
    /// Their mean over seeds with its bootstrap interval.
    pub mean: Estimate,
}

/// What Figure 4 measured, per seed (`fig4.json`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Figure4 {
    /// Episodes per seed and arm.
    pub episodes: u64,
    /// Seed of the episode seeds.
    pub seed: u64,
    /// Hard 3v3: the defenders' mean x per arm of Strategy.
    pub strategy_mean_x: Vec<ArmFigures>,
    /// Hard 2v2: mean P(tag) per arm of Range.
    pub range_p_tag: Vec<ArmFigures>,
    /// Hard 2v2: the win rate per arm of Target.
    pub target_win_rate: Vec<ArmFigures>,
    /// The claims these figures test, undecided.
    #[serde(skip)]
    pub claims: Vec<Claim>,
}

fn arm_figures(arm: &str, seeds: &[u64], values: Vec<f64>, seed: u64) -> ArmFigures {
    ArmFigures {
        arm: arm.into(),
        seeds: seeds.to_vec(),
        mean: seeds::bootstrap(
            &[&values],
            |g| seeds::mean(&g[0]),
            seeds::BOOTSTRAP_REPS,
            seed,
        ),
        values,
    }
}

/// One arm's table row: its mean over seeds with the interval, then each seed's figure (with a
/// sign where the figure is a position).
fn write_row(md: &mut String, a: &ArmFigures, signed: bool) {
    let f = |v: f64| {
        if signed {
            format!("{v:+.3}")
        } else {
            format!("{v:.3}")
        }
    };
    let per_seed: Vec<String> = a.values.iter().map(|&v| f(v)).collect();
    let _ = writeln!(
        md,
        "| {} | {} [{}, {}] | {} |",
        a.arm,
        f(a.mean.value),
        f(a.mean.low),
        f(a.mean.high),
        per_seed.join(", ")
    );
}

/// Plays every arm on every seed; `forced` per arm.
fn arms_by_seed(
    cache: &EvalCache,
    models: &[Checkpoint],
    arms: &[(String, Vec<(ConceptValue, Option<usize>)>)],
    episodes: u64,
    seed: u64,
    device: &Device,
) -> Result<Vec<Vec<Tally>>> {
    let sim = GameConfig::sim();
    arms.iter()
        .map(|(_, forced)| {
            models
                .iter()
                .map(|m| play(cache, m, &sim, forced, episodes, seed, device))
                .collect()
        })
        .collect()
}

/// Figure 4 over the seeds of hard 2v2 and hard 3v3 (either may be empty), into `out`.
pub fn figure4(
    cache: &EvalCache,
    hard_2v2: &[Checkpoint],
    hard_3v3: &[Checkpoint],
    out: &Path,
    episodes: u64,
    seed: u64,
    device: &Device,
) -> Result<Figure4> {
    let mut fig = Figure4 {
        episodes,
        seed,
        ..Default::default()
    };
    let mut md = format!(
        "# Figure 4: behavioural effects of interventions, over seeds\n\nEvery defender forced at every step; `sim`; sampled actions; {episodes} episodes per seed and arm, episode seeds from {seed}, the same episodes for every arm. Each seed's figure is the mean over its checkpoint's episodes; the tables give the mean over seeds with its 95% bootstrap interval, and each seed's figure (`fig4.json`). The claims compare arms paired by seed (`claims.md`).\n\n"
    );
    if !hard_3v3.is_empty() {
        let seeds: Vec<u64> = hard_3v3.iter().map(|m| m.seed).collect();
        let mut arms = vec![("not forced".to_string(), Vec::new())];
        for &s in Strategy::all() {
            arms.push((
                format!("forced {}", s.name()),
                vec![(ConceptValue::Strategy(s), None)],
            ));
        }
        let tallies = arms_by_seed(cache, hard_3v3, &arms, episodes, seed, device)?;
        let _ = writeln!(
            md,
            "## Strategy forced (hard 3v3, {} {})\n\nThe defenders' mean x position (the fort is at x = 0; left is negative): per seed, each episode's mean over its steps and alive defenders, then the mean over episodes. `fig4-strategy.svg` shows it per step: the mean over seeds of each seed's per-step mean (over its episodes still running, while at least {MIN_RUNNING} are), with a band of ±1.96 standard errors over seeds.\n\n| Strategy | mean defender x over seeds [95% CI] | per seed |\n|---|---|---|",
            seeds.len(),
            plural(seeds.len(), "seed")
        );
        let mut series = Vec::new();
        for ((label, _), per_seed) in arms.iter().zip(&tallies) {
            let values: Vec<f64> = per_seed
                .iter()
                .map(|t| seeds::mean(&t.x_by_episode))
                .collect();
            let a = arm_figures(label, &seeds, values, seed ^ 0x5);
            write_row(&mut md, &a, true);
            fig.strategy_mean_x.push(a);
            // Per step: each seed's mean over its running episodes, then over seeds.
            let steps = per_seed
                .iter()
                .map(|t| t.x_by_step.len())
                .min()
                .unwrap_or(0);
            let mut points = Vec::new();
            let mut band = Vec::new();
            for i in 0..steps {
                let ys: Vec<f64> = per_seed
                    .iter()
                    .filter(|t| t.x_by_step[i].2 >= MIN_RUNNING)
                    .map(|t| t.x_by_step[i].0 / t.x_by_step[i].2 as f64)
                    .collect();
                if ys.len() < per_seed.len() {
                    break;
                }
                let m = seeds::mean(&ys);
                let half = 1.96 * seeds::std_dev(&ys) / (ys.len() as f64).sqrt();
                points.push((i as f64, m));
                band.push((i as f64, m - half, m + half));
            }
            series.push(Series {
                name: label.clone(),
                points,
                band,
            });
        }
        let chart = Chart {
            title: format!(
                "hard 3v3 ({} {}): defenders' mean x with Strategy forced",
                seeds.len(),
                plural(seeds.len(), "seed")
            ),
            x_label: "step of the episode".into(),
            y_label: "mean x of alive defenders (map units)".into(),
            series,
            y_range: None,
        };
        write_figure(&out.join("fig4-strategy"), &[chart], 1)?;
        md.push('\n');
        let by = |name: &str| fig.strategy_mean_x.iter().find(|a| a.arm == name);
        if let (Some(right), Some(left)) = (by("forced right"), by("forced left")) {
            fig.claims.push(Claim::paired(
                "forcing Strategy moves the defenders that way",
                "3v3 `sim`, hard",
                &seeds,
                ("mean x forced right", &right.values),
                ("mean x forced left", &left.values),
            ));
        }
    }
    if !hard_2v2.is_empty() {
        let seeds: Vec<u64> = hard_2v2.iter().map(|m| m.seed).collect();
        let n_opp = hard_2v2[0].policy.config.n_opponents;
        let n = format!("{} {}", seeds.len(), plural(seeds.len(), "seed"));
        let range_arms: Vec<(String, Vec<(ConceptValue, Option<usize>)>)> = [
            ("not forced", None),
            ("0 (out of range)", Some(false)),
            ("1 (in range)", Some(true)),
        ]
        .into_iter()
        .map(|(label, value)| {
            let forced = value
                .map(|v| {
                    (0..n_opp)
                        .map(|j| (ConceptValue::Range(v), Some(j)))
                        .collect()
                })
                .unwrap_or_default();
            (label.to_string(), forced)
        })
        .collect();
        let tallies = arms_by_seed(cache, hard_2v2, &range_arms, episodes, seed, device)?;
        let _ = writeln!(
            md,
            "## Range forced (hard 2v2, {n})\n\nP(tag): per seed, the mean over episodes of each episode's mean probability of the tag action over alive defender steps.\n\n| Range (every opponent) | P(tag) over seeds [95% CI] | per seed |\n|---|---|---|"
        );
        for ((label, _), per_seed) in range_arms.iter().zip(&tallies) {
            let values: Vec<f64> = per_seed
                .iter()
                .map(|t| seeds::mean(&t.tag_by_episode))
                .collect();
            let a = arm_figures(label, &seeds, values, seed ^ 0x7);
            write_row(&mut md, &a, false);
            fig.range_p_tag.push(a);
        }
        fig.claims.push(Claim::paired(
            "forcing Range = 1 raises the tag probability",
            "2v2 `sim`, hard",
            &seeds,
            ("P(tag), Range = 1", &fig.range_p_tag[2].values),
            ("P(tag), not forced", &fig.range_p_tag[0].values),
        ));
        let target_arms: Vec<(String, Vec<(ConceptValue, Option<usize>)>)> = [
            ("not forced", None),
            ("A (opponent 1)", Some(0)),
            ("B (opponent 2)", Some(1)),
        ]
        .into_iter()
        .filter(|(_, t)| t.is_none_or(|j| j < n_opp))
        .map(|(label, t)| {
            (
                label.to_string(),
                t.map(|j| vec![(ConceptValue::Target(j), None)])
                    .unwrap_or_default(),
            )
        })
        .collect();
        let tallies = arms_by_seed(cache, hard_2v2, &target_arms, episodes, seed, device)?;
        let _ = writeln!(
            md,
            "\n## Target forced (hard 2v2, {n})\n\nBoth defenders forced onto the same opponent; the win rate per seed.\n\n| Target (both defenders) | win rate over seeds [95% CI] | per seed |\n|---|---|---|"
        );
        for ((label, _), per_seed) in target_arms.iter().zip(&tallies) {
            let values: Vec<f64> = per_seed.iter().map(|t| t.win_rate().rate).collect();
            let a = arm_figures(label, &seeds, values, seed ^ 0x9);
            write_row(&mut md, &a, false);
            fig.target_win_rate.push(a);
        }
        md.push('\n');
        if fig.target_win_rate.len() > 1 {
            // Per seed: the mean of the shared-Target arms against unforced.
            let shared: Vec<f64> = (0..seeds.len())
                .map(|i| {
                    let arms = &fig.target_win_rate[1..];
                    arms.iter().map(|a| a.values[i]).sum::<f64>() / arms.len() as f64
                })
                .collect();
            fig.claims.push(Claim::paired(
                "a shared Target lowers the win rate",
                "2v2 `sim`, hard",
                &seeds,
                ("win rate, not forced", &fig.target_win_rate[0].values),
                ("win rate, both on one opponent (mean of A and B)", &shared),
            ));
        }
    }
    std::fs::write(out.join("fig4.md"), &md)
        .with_context(|| format!("writing {}", out.join("fig4.md").display()))?;
    std::fs::write(out.join("fig4.json"), serde_json::to_string_pretty(&fig)?)?;
    Ok(fig)
}
