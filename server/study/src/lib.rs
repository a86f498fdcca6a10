//! `intervene study`: the reproduction study's tables and figures from trained runs over seeds
//! (paper Section 6, Tables 1 and 3, Figures 3 and 4), with the training seed as the unit of
//! replication: a seed's figure is its checkpoint's over `-n` episodes, and models are compared
//! over seeds ([`verdict`], `intervene_stats::seeds`).
//!
//! Runs are found at `RUNS/<teams>/<variant>/seed-<k>/` ([`runs`]); a run still training (a
//! `latest/` but no `done`) is left out and named. [`study`] writes into `OUT/`, in order:
//! - `table1.md` / `.json` ([`table1`]): win rates over seeds, the oracle's gain paired by seed,
//!   concept errors, hard against base and soft;
//! - `table3-concepts.md`, `frame.md`, `table3-interventions.md` ([`ablations`]);
//! - `fig3-<teams>.svg` / `.png`, `fig3.md` / `.json` ([`figure3`]): learning curves over seeds;
//! - `fig4.md`, `budget.md` and their figures ([`effects`], [`figure4`], [`budget`]), over every
//!   seed of hard (and soft) 2v2 and 3v3;
//! - `blame.md` / `.json` ([`blame_table`]): which concept errors decide the hard models' lost
//!   episodes, on `sim` and `real`, over seeds;
//! - `claims.md` / `.json` ([`claims`], [`verdict`]): the paper's claims tested over seeds, Holm
//!   over the claims only;
//! - `summary.md` ([`report`]), and with `--readme FILE` the README's marked results section.
//!
//! `--ship DIR` copies each model's best seed ([`ship`]: the one that wins most often on `sim`
//! over `-n` episodes of its own seed family, `SEED_CHOICE_SEED`); no table or figure rests on
//! that choice. Evaluation episodes take their seeds from `--seed` (default 2027), a family that
//! training, selection (`SELECTION_SEED`) and the seed choice never use.
//!
//! With `--cache DIR` every evaluation (and Figure 4's plays, and the blame) goes through
//! [`cache::EvalCache`], which keeps its result for the next study over the same checkpoints.

pub mod ablations;
pub mod blame_table;
pub mod budget;
pub mod cache;
pub mod claims;
pub mod effects;
pub mod evaluate;
pub mod figure3;
pub mod figure4;
mod fnv;
pub mod format;
pub mod plan;
pub mod ray;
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
    /// The evaluation cache's folder (`--cache`; [`cache`]), or none.
    pub cache: Option<PathBuf>,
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
    let cache = match &req.cache {
        Some(dir) => cache::EvalCache::at(dir)?,
        None => cache::EvalCache::off(),
    };
    let runs::Discovered { runs, training } = runs::discover(&req.runs)?;
    let choices = ship::SeedChoices::new(&runs, req.episodes, &req.device, &cache);
    if let Some(dir) = &req.ship {
        for line in ship::ship_best(&choices, dir)? {
            println!("study: shipped {line}");
        }
    }
    std::fs::create_dir_all(&req.out).with_context(|| format!("creating {}", req.out.display()))?;
    let rows = evaluate::evaluate_rows(&req, &cache, &runs)?;
    let (table_rows, ablation_rows): (Vec<evaluate::Row>, Vec<evaluate::Row>) = rows
        .into_iter()
        .partition(|r| runs::VARIANTS.contains(&r.variant.as_str()));
    table1::write_table1(&req, &table_rows)?;
    ablations::write_concept_ablation(&req, &table_rows, &ablation_rows)?;
    ablations::write_frame_ablation(&req, &table_rows, &ablation_rows)?;
    let learning = figure3::write_figure3(&req, &runs)?;
    ablations::write_intervention_ablation(&req, &cache, &table_rows, &runs)?;
    let effects = effects::write_effects(&req, &cache, &runs)?;
    blame_table::write_blame_table(&req, &cache, &runs)?;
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
    if let Some(line) = cache.summary() {
        println!("{line}");
    }
    println!("study: tables and figures in {}", req.out.display());
    Ok(())
}
