//! The intervention-budget curves (beyond the paper; `budget.md`, `budget.json`, `budget.svg` /
//! `.png`): the corrective oracle on at most k concept groups per defender and step, picked by the
//! model's uncertainty, at random or by the suggestion rule, on every seed of each model; see
//! [`crate::effects`].
//!
//! Every pick plays the same episodes on the same checkpoint, so two picks are compared paired by
//! seed: per seed, the mean over the budgets strictly between none and all (where the picks can
//! differ) of one pick's win rate minus the other's.

use crate::cache::{Checkpoint, EvalCache};
use crate::format::{p_cell, plural};
use crate::verdict::{self, Claim};
use anyhow::Result;
use burn::tensor::Device;
use intervene_plot::{write_figure, Chart, Series};
use intervene_policy::agent::{Budget, BudgetPick};
use intervene_sim::GameConfig;
use intervene_stats::seeds;
use intervene_train::EvalSpec;
use serde::Serialize;
use std::fmt::Write;
use std::path::Path;

/// One model's curve on one profile and pick: per budget k, every seed's win rate.
#[derive(Clone, Debug, Serialize)]
pub struct BudgetCurve {
    /// The model ("hard 2v2").
    pub model: String,
    /// `sim` or `real`.
    pub profile: String,
    /// `uncertainty` or `random`.
    pub pick: String,
    /// Training seeds, in the order of each `win_rate` row.
    pub seeds: Vec<u64>,
    /// `win_rate[k][i]`: seed i's win rate with budget k.
    pub win_rate: Vec<Vec<f64>>,
}

/// The budget curves of `models` (name, and each seed's checkpoint), on `sim` and `real`; returns
/// the uncertainty-against-random comparisons, decided with Holm's correction among themselves.
pub fn budget_curves(
    cache: &EvalCache,
    models: &[(String, Vec<Checkpoint>)],
    out: &Path,
    episodes: u64,
    seed: u64,
    calibration_seed: u64,
    device: &Device,
) -> Result<Vec<Claim>> {
    let mut curves: Vec<BudgetCurve> = Vec::new();
    let mut charts = Vec::new();
    for profile in ["sim", "real"] {
        let game = GameConfig::profile(profile)?;
        let mut series = Vec::new();
        for (name, checkpoints) in models {
            let seeds_of: Vec<u64> = checkpoints.iter().map(|c| c.seed).collect();
            for pick in [
                BudgetPick::Uncertainty,
                BudgetPick::Random,
                BudgetPick::Suggestion,
            ] {
                let pick_name = match pick {
                    BudgetPick::Uncertainty => "uncertainty",
                    BudgetPick::Random => "random",
                    BudgetPick::Suggestion => "suggestion",
                };
                let mut win_rate: Vec<Vec<f64>> = Vec::new();
                for checkpoint in checkpoints {
                    let policy = &checkpoint.policy;
                    let spec = |budget: Option<Budget>, episodes, seed| EvalSpec {
                        oracle: policy.config.concepts.clone(),
                        budget,
                        ..EvalSpec::new(
                            game.clone().with_frame(policy.config.observation_frame),
                            policy.config.teams(),
                            episodes,
                            seed,
                        )
                    };
                    // Calibration: the plain model's miss rates (no oracle).
                    let mut calib = spec(None, 200, calibration_seed);
                    calib.oracle = Vec::new();
                    let miss = cache.evaluate(checkpoint, &calib, device)?.miss_rates;
                    let groups = policy.schema().groups.len();
                    for k in 0..=groups {
                        let b = Budget {
                            k,
                            pick,
                            continuous_miss: miss.clone(),
                        };
                        let r =
                            cache.evaluate(checkpoint, &spec(Some(b), episodes, seed), device)?;
                        if win_rate.len() <= k {
                            win_rate.resize(k + 1, Vec::new());
                        }
                        win_rate[k].push(r.win_rate);
                    }
                }
                let points: Vec<(f64, f64)> = win_rate
                    .iter()
                    .enumerate()
                    .map(|(k, w)| (k as f64, seeds::mean(w)))
                    .collect();
                let band = win_rate
                    .iter()
                    .enumerate()
                    .map(|(k, w)| {
                        let m = seeds::mean(w);
                        let half = 1.96 * seeds::std_dev(w) / (w.len() as f64).sqrt();
                        (k as f64, m - half, m + half)
                    })
                    .collect();
                series.push(Series {
                    name: format!("{name}, {pick_name}"),
                    points,
                    band,
                });
                curves.push(BudgetCurve {
                    model: name.clone(),
                    profile: profile.into(),
                    pick: pick_name.into(),
                    seeds: seeds_of.clone(),
                    win_rate,
                });
            }
        }
        charts.push(Chart {
            title: format!("{profile}: win rate against the oracle's budget"),
            x_label: "concept groups the oracle may correct per defender and step (k)".into(),
            y_label: "defender win rate (mean over seeds, band: ±1.96 s.e. over seeds)".into(),
            series,
            y_range: Some((0.0, 1.0)),
        });
    }
    write_figure(&out.join("budget"), &charts, 2)?;
    // Each pick against the others, paired by seed: uncertainty against random, and the
    // suggestion rule against both.
    let mut claims = Vec::new();
    let pairs = [
        (
            "uncertainty",
            "random",
            "the uncertainty-picked oracle beats the random-picked one",
        ),
        (
            "suggestion",
            "uncertainty",
            "the suggestion-picked oracle beats the uncertainty-picked one",
        ),
        (
            "suggestion",
            "random",
            "the suggestion-picked oracle beats the random-picked one",
        ),
    ];
    for (x, y, claim) in pairs {
        for unc in curves.iter().filter(|c| c.pick == x) {
            let Some(rnd) = curves
                .iter()
                .find(|c| c.pick == y && c.model == unc.model && c.profile == unc.profile)
            else {
                continue;
            };
            let ks = unc.win_rate.len();
            if ks < 3 {
                continue;
            }
            let area = |c: &BudgetCurve| -> Vec<f64> {
                (0..c.seeds.len())
                    .map(|i| (1..ks - 1).map(|k| c.win_rate[k][i]).sum::<f64>() / (ks - 2) as f64)
                    .collect()
            };
            claims.push(Claim::paired(
                claim,
                &format!("{} `{}`", unc.model, unc.profile),
                &unc.seeds,
                (x, &area(unc)),
                (y, &area(rnd)),
            ));
        }
    }
    verdict::decide(&mut claims);
    let mut md = format!(
        "# Intervention budget, over seeds\n\nThe corrective oracle may look at no more than k concept groups per defender and step, picked without seeing the truth: by the model's uncertainty (a discrete group's 1 - max probability; a continuous concept's miss rate, measured per checkpoint on 200 calibration episodes from seed {calibration_seed}, since the model has no error head), uniformly at random, or by the suggestion rule (that uncertainty times the largest total variation distance by which forcing one of the group's options moves the defender's action distribution at that step, from the same halfway point: what the model itself knows, no truth and no future). Win rate over {episodes} episodes from seed {seed} per seed and k, sampled actions; the cells are the mean over seeds (each seed's figure is in `budget.json`).\n\n| model | profile | pick | seeds | mean win rate over seeds by k (0 to every group) |\n|---|---|---|---|---|\n"
    );
    for c in &curves {
        let cells: Vec<String> = c
            .win_rate
            .iter()
            .enumerate()
            .map(|(k, w)| format!("{k}: {:.3}", seeds::mean(w)))
            .collect();
        let _ = writeln!(
            md,
            "| {} | `{}` | {} | {} | {} |",
            c.model,
            c.profile,
            c.pick,
            c.seeds.len(),
            cells.join(", ")
        );
    }
    let _ = writeln!(
        md,
        "\nThe picks against each other, paired by seed (uncertainty against random, the suggestion rule against both): per seed, the mean win rate over the budgets strictly between none and all; the paired t-test, the exact sign-flip test beside it, and Holm's correction over these {} comparisons (they are beyond the paper, so not in `claims.md`'s family).\n\n| comparison | setup | first minus second, mean over seeds [95% CI] | seeds improved | paired t p; sign-flip p | verdict |\n|---|---|---|---|---|---|",
        claims.len()
    );
    for c in &claims {
        let improved =
            c.x.values
                .iter()
                .zip(&c.y.values)
                .filter(|(a, b)| a > b)
                .count();
        let _ = writeln!(
            md,
            "| {} against {} | {} | {:+.3} [{:+.3}, {:+.3}] | {improved} of {} {} | {}; {} | {} |",
            c.x.name,
            c.y.name,
            c.setup,
            c.effect.value,
            c.effect.low,
            c.effect.high,
            c.x.values.len(),
            plural(c.x.values.len(), "seed"),
            p_cell(c.p),
            c.permutation_p.map_or("-".into(), p_cell),
            match c.verdict {
                verdict::Verdict::Reproduced => format!(
                    "{} better ({})",
                    c.x.name,
                    crate::format::p_phrase("Holm p", c.holm_p)
                ),
                verdict::Verdict::OtherWay => format!(
                    "{} better ({})",
                    c.y.name,
                    crate::format::p_phrase("Holm p", c.holm_p)
                ),
                verdict::Verdict::Level =>
                    format!("level ({})", crate::format::p_phrase("Holm p", c.holm_p)),
                verdict::Verdict::Untestable => "untestable".into(),
            }
        );
    }
    std::fs::write(out.join("budget.md"), &md)?;
    std::fs::write(
        out.join("budget.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": episodes,
            "seed": seed,
            "calibration_seed": calibration_seed,
            "curves": curves,
            "comparisons": claims,
        }))?,
    )?;
    Ok(claims)
}
