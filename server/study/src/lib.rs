//! `intervene study`: the reproduction study's tables and figures from trained runs over seeds
//! (issue "The reproduction study"; paper Section 6, Table 1 and Figure 3).
//!
//! Runs are found at `RUNS/<teams>/<variant>/seed-<k>/`, each with a checkpoint (`best/`, else
//! `latest/`, else the folder itself) and, for the learning curves, `metrics.jsonl`. What it writes
//! into `OUT/`:
//! - `table1.md`, `table1.json`: per team size, profile (`sim`, and `real` at severity 1) and
//!   model, the win rate as mean (std) over seeds, the win rate with the paper's corrective oracle
//!   on every concept the model has, and the concept errors; Fisher's exact test of hard against
//!   base and against soft, seed by seed (the k-th seed of each) and pooled over seeds; McNemar's
//!   exact test of intervened against plain on the same episodes, pooled over seeds; every p-value
//!   of the table also after Holm's correction across the table;
//! - `fig3-<teams>.svg` / `.png`: the evaluation win rate during training against environment
//!   steps, mean over seeds with a band from the lowest to the highest seed, per model;
//!   `fig3.md`: steps to a win rate of 0.8 (sample efficiency) and the spread of the final win
//!   rates over seeds (stability).
//!
//! - `claims.md`: each of the paper's claims that these runs can test, reproduced or not, with
//!   its figures and its Holm-adjusted p-value, and the claims they cannot test yet;
//! - `table3-interventions.md`: the paper's intervention ablation (Table 3, right): the hard
//!   model's win rate with the corrective oracle on a subset of its concepts (none; R, S, T;
//!   R, T, P, O; P, O; all), mean (std) over seeds, on `sim` and `real`.
//!
//! - `table3-concepts.md`: the concept ablations (hard models trained on R, S, T; R, T, P, O;
//!   P, O; runs named `abl-rst`, `abl-rtpo`, `abl-po`) against the full hard model;
//! - `frame.md`: the observation-frame ablation (`hard-world`, `base-world` against the
//!   egocentric `hard` and `base`);
//! - `summary.md`: the runs the tables rest on (and those left out), Table 1's win rates in one
//!   table, and the claims; with `--readme FILE` it also replaces the section of FILE between
//!   the `<!-- intervene study: begin -->` and `<!-- intervene study: end -->` lines, so the
//!   README's results come from this output;
//! - `fig4.md`, `fig4-strategy.svg` / `.png`, `budget.md`, `budget.svg` / `.png`: the behavioural
//!   effects of interventions and the intervention-budget curves ([`crate::effects`], [`crate::figure4`], [`crate::budget`]), on
//!   the best seed of each hard (and soft) model.
//!
//! A run still training (a `latest/` checkpoint but no `done` marker) is left out, and said so.
//! The best seed of a model (the shipped one, and the one Figure 4 and the budget curves use) is
//! the one whose checkpoint wins most often on `sim` over `-n` episodes of its own seed family,
//! `SEED_CHOICE_SEED` ([`seed_choice`]); each run's `best/` itself was picked within the run on
//! the selection episodes (`best/eval.json`, seed family `SELECTION_SEED`).
//!
//! Evaluation episodes take their seeds from `--seed` (default 2027), a family training (which
//! uses the run's seed), selection (`SELECTION_SEED`) and the choice between seeds never use.

pub mod ablations;
pub mod budget;
pub mod claims;
pub mod effects;
pub mod evaluate;
pub mod figure3;
pub mod figure4;
pub mod format;
pub mod plan;
pub mod report;
pub mod runs;
pub mod ship;
pub mod sweep;
pub mod table1;
pub mod verdict;

use anyhow::{Context, Result};
use burn::tensor::Device;
use std::path::PathBuf;

/// What `intervene study` was asked.
pub struct StudyRequest {
    /// Root of the runs.
    pub runs: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Evaluation episodes per seed, profile and arm.
    pub episodes: u64,
    /// Seed of the evaluation episodes.
    pub seed: u64,
    /// Compute device.
    pub device: Device,
    /// A markdown file (the README) whose section between [`report::README_BEGIN`] and [`report::README_END`]
    /// is rewritten with `summary.md`.
    pub readme: Option<PathBuf>,
    /// Where `--ship` copies the best seed of every Table 1 model, before the tables.
    pub ship: Option<PathBuf>,
}

/// Runs `intervene study`: discovers the runs, evaluates them, and writes every table and figure
/// (see the crate's docs), in the order the later ones need the earlier ones.
pub fn study(req: StudyRequest) -> Result<()> {
    if let Some(readme) = &req.readme {
        // Refused before the evaluations, not after.
        let text = std::fs::read_to_string(readme)
            .with_context(|| format!("reading {}", readme.display()))?;
        report::marked_section(&text, readme)?;
    }
    let runs::Discovered { runs, training } = runs::discover(&req.runs)?;
    let choices = ship::SeedChoices::new(&runs, req.episodes, &req.device);
    if let Some(dir) = &req.ship {
        for line in ship::ship_best(&choices, dir)? {
            println!("study: shipped {line}");
        }
    }
    std::fs::create_dir_all(&req.out).with_context(|| format!("creating {}", req.out.display()))?;
    let rows = evaluate::evaluate_rows(&req, &runs)?;
    let (table_rows, ablation_rows): (Vec<evaluate::Row>, Vec<evaluate::Row>) = rows
        .into_iter()
        .partition(|r| runs::VARIANTS.contains(&r.variant.as_str()));
    table1::write_table1(&req, &table_rows)?;
    ablations::write_concept_ablation(&req, &table_rows, &ablation_rows)?;
    ablations::write_frame_ablation(&req, &table_rows, &ablation_rows)?;
    let learning = figure3::write_figure3(&req, &runs)?;
    ablations::write_intervention_ablation(&req, &table_rows, &runs)?;
    let effects = effects::write_effects(&req, &runs)?;
    let mut claims = claims::build(claims::ClaimInputs {
        rows: &table_rows,
        ablations: &ablation_rows,
        learning: &learning,
        effects,
    });
    verdict::decide(&mut claims);
    let claims_md = claims::write_claims(&req, &claims)?;
    let summary = report::write_summary(&req, &table_rows, &runs, &training, &claims_md)?;
    if let Some(readme) = &req.readme {
        report::replace_marked_section(readme, &summary)?;
        println!("study: results section of {} rewritten", readme.display());
    }
    println!("study: tables and figures in {}", req.out.display());
    Ok(())
}
