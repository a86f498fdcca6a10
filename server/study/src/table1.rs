//! Table 1 (paper Section 6): win rates over seeds, the oracle's arm, concept errors, and the
//! comparisons between models with the training seed as the unit (`table1.md`, `table1.json`).
//!
//! Per cell: the mean and the interquartile mean over seeds with 95% bootstrap intervals (as
//! rliable reports them) and the standard deviation. Between models: the difference of means
//! with its interval, Welch's t-test, the exact permutation test over seed labels and the
//! probability of improvement, uncorrected here (the claims they decide are corrected together
//! in `claims.md`). The oracle's gain is paired by seed (the same checkpoint and episodes). Each
//! checkpoint's McNemar test of intervened against plain describes that checkpoint only.

use crate::evaluate::Row;
use crate::format::{concept_cells, concept_columns, p_cell};
use crate::runs::{teams_order, variant_order};
use crate::StudyRequest;
use anyhow::Result;
use intervene_stats::seeds::{self, Estimate, PairedComparison, Summary};
use serde::Serialize;
use std::fmt::Write;

/// A seed-level comparison of two of Table 1's models in one setup.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// Team sizes.
    pub teams: String,
    /// `sim` or `real`.
    pub profile: String,
    /// The first model.
    pub x: String,
    /// The second model.
    pub y: String,
    /// The comparison of their per-seed win rates.
    pub result: seeds::Comparison,
}

/// One cell's summaries over seeds.
#[derive(Clone, Debug, Serialize)]
pub struct CellSummary {
    /// Team sizes.
    pub teams: String,
    /// `sim` or `real`.
    pub profile: String,
    /// The model.
    pub variant: String,
    /// Plain win rates over seeds.
    pub plain: Summary,
    /// Intervened win rates over seeds, for models with concepts.
    pub intervened: Option<Summary>,
    /// The oracle's gain, intervened against plain, paired by seed.
    pub gain: Option<PairedComparison>,
}

/// The seed of a cell's resampling (the same every run).
fn cell_seed(teams: &str, profile: &str, variant: &str) -> u64 {
    crate::format::words_seed(0x7ab1_e001, &[teams, profile, variant])
}

/// Every cell's summaries.
pub fn summaries(rows: &[Row]) -> Vec<CellSummary> {
    rows.iter()
        .map(|r| {
            let seed = cell_seed(&r.teams, &r.profile, &r.variant);
            let plain = r.seed_win_rates();
            let iv: Vec<f64> = r
                .seeds
                .iter()
                .filter_map(|s| s.intervened_win_rate)
                .collect();
            let has_oracle = !iv.is_empty() && iv.len() == plain.len();
            CellSummary {
                teams: r.teams.clone(),
                profile: r.profile.clone(),
                variant: r.variant.clone(),
                plain: seeds::summarise(&plain, seed),
                intervened: has_oracle.then(|| seeds::summarise(&iv, seed ^ 1)),
                gain: (has_oracle && plain.len() > 1)
                    .then(|| seeds::compare_paired(&iv, &plain, seed ^ 2)),
            }
        })
        .collect()
}

/// Hard against base and against soft in every setup, with the seed as the unit.
pub fn comparisons(rows: &[Row]) -> Vec<Comparison> {
    let mut out = Vec::new();
    for h in rows.iter().filter(|r| r.variant == "hard") {
        for other in ["base", "soft"] {
            let Some(o) = rows
                .iter()
                .find(|r| r.teams == h.teams && r.profile == h.profile && r.variant == other)
            else {
                continue;
            };
            let (x, y) = (h.seed_win_rates(), o.seed_win_rates());
            if x.len() < 2 || y.len() < 2 {
                continue;
            }
            out.push(Comparison {
                teams: h.teams.clone(),
                profile: h.profile.clone(),
                x: "hard".into(),
                y: other.into(),
                result: seeds::compare(&x, &y, cell_seed(&h.teams, &h.profile, other)),
            });
        }
    }
    out
}

/// "0.948 [0.931, 0.962]".
fn est(e: &Estimate) -> String {
    format!("{:.3} [{:.3}, {:.3}]", e.value, e.low, e.high)
}

/// Writes `table1.md` and `table1.json`.
pub fn write_table1(req: &StudyRequest, rows: &[Row]) -> Result<()> {
    let cells = summaries(rows);
    let tests = comparisons(rows);
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Table 1: win rates over seeds\n\n{} evaluation episodes per seed, profile and arm, episode seeds from {} (never used by training or selection); `real` is `sim` at `reality.severity` 1. The intervened arm is the paper's corrective oracle on every concept the model has. A seed's win rate is its checkpoint's over those episodes; the cells are over seeds, the unit of replication: the mean and the interquartile mean (IQM, the mean of the middle half) with 95% percentile bootstrap intervals, and the standard deviation. The oracle's gain (intervened minus plain) is paired by seed, with the paired t-test. Concept errors: 1 - accuracy for Range, Strategy, Target; mean squared error for Orientation and Position; the mean over seeds. Every seed's figures are in `table1.json`.\n",
        req.episodes,
        req.seed
    );
    let mut teams: Vec<&str> = rows.iter().map(|r| r.teams.as_str()).collect();
    teams.sort_by_key(|t| (teams_order(t), *t));
    teams.dedup();
    for t in teams {
        for profile in ["sim", "real"] {
            let _ = writeln!(md, "## {t}, `{profile}`\n");
            let (concepts, concept_sep) = concept_columns();
            let _ = writeln!(
                md,
                "| model | seeds | win rate, mean [95% CI] | IQM [95% CI] | std | intervened, mean [95% CI] | gain of the oracle [95% CI] (paired t p) |{concepts}\n|---|---|---|---|---|---|---|{concept_sep}"
            );
            let mut ordered: Vec<&Row> = rows
                .iter()
                .filter(|r| r.teams == t && r.profile == profile)
                .collect();
            ordered.sort_by_key(|r| variant_order(&r.variant));
            for r in &ordered {
                let Some(c) = cells.iter().find(|c| {
                    c.teams == r.teams && c.profile == r.profile && c.variant == r.variant
                }) else {
                    continue;
                };
                let iv = c.intervened.as_ref().map_or("-".into(), |s| est(&s.mean));
                let gain = c.gain.as_ref().map_or("-".into(), |g| {
                    format!(
                        "{:+.3} [{:+.3}, {:+.3}] ({})",
                        g.difference.value,
                        g.difference.low,
                        g.difference.high,
                        p_cell(g.t_test.p)
                    )
                });
                let std = if c.plain.n > 1 {
                    format!("{:.3}", c.plain.std)
                } else {
                    "-".into()
                };
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {} | {std} | {iv} | {gain} |{}",
                    r.variant,
                    r.seeds.len(),
                    est(&c.plain.mean),
                    est(&c.plain.iqm),
                    concept_cells(&r.concept_errors_mean),
                );
            }
            let here: Vec<&Comparison> = tests
                .iter()
                .filter(|c| c.teams == t && c.profile == profile)
                .collect();
            if !here.is_empty() {
                let _ = writeln!(
                    md,
                    "\n| comparison (seeds) | difference of means [95% CI] | Welch p | permutation p (floor) | P(x > y) [95% CI] |\n|---|---|---|---|---|"
                );
                for c in here {
                    let r = &c.result;
                    let _ = writeln!(
                        md,
                        "| {} ({}) vs {} ({}) | {:+.3} [{:+.3}, {:+.3}] | {} | {} ({}) | {:.2} [{:.2}, {:.2}] |",
                        c.x,
                        r.n_x,
                        c.y,
                        r.n_y,
                        r.difference.value,
                        r.difference.low,
                        r.difference.high,
                        p_cell(r.welch.p),
                        p_cell(r.permutation.p),
                        p_cell(r.permutation_floor),
                        r.improvement.value,
                        r.improvement.low,
                        r.improvement.high
                    );
                }
            }
            // Each checkpoint on its own: its win rates and McNemar's test on its episodes.
            let _ = writeln!(
                md,
                "\nEach checkpoint (one seed; McNemar's exact test of intervened against plain on its {} episodes describes that checkpoint, not the model):\n\n| model | seed | win rate | intervened | McNemar p |\n|---|---|---|---|---|",
                req.episodes
            );
            for r in &ordered {
                for s in &r.seeds {
                    let _ = writeln!(
                        md,
                        "| {} | {} | {:.3} | {} | {} |",
                        r.variant,
                        s.seed,
                        s.win_rate,
                        s.intervened_win_rate
                            .map_or("-".into(), |w| format!("{w:.3}")),
                        s.mcnemar_p.map_or("-".into(), p_cell)
                    );
                }
            }
            md.push('\n');
        }
    }
    std::fs::write(req.out.join("table1.md"), md)?;
    std::fs::write(
        req.out.join("table1.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": req.episodes,
            "seed": req.seed,
            "rows": rows,
            "cells": cells,
            "comparisons": tests,
        }))?,
    )?;
    Ok(())
}
