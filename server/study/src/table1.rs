//! Table 1 (paper Section 6): win rates over seeds, the oracle's arm, concept errors, and the
//! table's tests with Holm's correction (`table1.md`, `table1.json`).

use crate::evaluate::Row;
use crate::format::{concept_cells, concept_columns, p_cell, rate_spread};
use crate::runs::{teams_order, variant_order, VARIANTS};
use crate::StudyRequest;
use anyhow::Result;
use intervene_stats::{fisher_exact, holm};
use serde::Serialize;
use std::fmt::Write;

/// A test in Table 1.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    pub teams: String,
    pub profile: String,
    pub what: String,
    pub p_value: f64,
    pub holm_p_value: f64,
}

pub(crate) fn fisher_of(a: &[bool], b: &[bool]) -> f64 {
    let wins = |v: &[bool]| v.iter().filter(|&&w| w).count() as u64;
    let (wa, wb) = (wins(a), wins(b));
    fisher_exact(wa, a.len() as u64 - wa, wb, b.len() as u64 - wb)
}

/// The pooled wins of a row's seeds.
pub(crate) fn pooled_wins(row: &Row) -> Vec<bool> {
    row.seeds
        .iter()
        .flat_map(|s| s.wins.iter().copied())
        .collect()
}

pub(crate) fn write_table1(req: &StudyRequest, rows: &[Row], tests: &[Comparison]) -> Result<()> {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Table 1: win rates over seeds\n\n{} evaluation episodes per seed, profile and arm, episode seeds from {} (never used by training or selection); `real` is `sim` at `reality.severity` 1. The intervened arm is the paper's corrective oracle on every concept the model has. Concept errors: 1 - accuracy for Range, Strategy, Target; mean squared error for Orientation and Position; the mean over seeds.\n",
        req.episodes, req.seed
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
                "| model | seeds | win rate, mean (std) | intervened, mean (std) | McNemar p (Holm) |{concepts}\n|---|---|---|---|---|{concept_sep}"
            );
            let mut ordered: Vec<&Row> = rows
                .iter()
                .filter(|r| r.teams == t && r.profile == profile)
                .collect();
            ordered.sort_by_key(|r| variant_order(&r.variant));
            for r in ordered {
                let std = |s: f64| rate_spread(s, r.seeds.len());
                let iv = match (r.intervened_mean, r.intervened_std) {
                    (Some(m), Some(s)) => format!("{m:.3} ({})", std(s)),
                    _ => "-".into(),
                };
                let mc = r.mcnemar_p.map_or("-".into(), |p| {
                    let holm = tests
                        .iter()
                        .find(|c| {
                            c.teams == r.teams
                                && c.profile == r.profile
                                && c.what.starts_with(&format!("{} intervened", r.variant))
                        })
                        .map_or(f64::NAN, |c| c.holm_p_value);
                    format!("{} ({})", p_cell(p), p_cell(holm))
                });
                let _ = writeln!(
                    md,
                    "| {} | {} | {:.3} ({}) | {iv} | {mc} |{}",
                    r.variant,
                    r.seeds.len(),
                    r.win_rate_mean,
                    std(r.win_rate_std),
                    concept_cells(&r.concept_errors_mean),
                );
            }
            let _ = writeln!(md, "\n| test | p | Holm-adjusted p |\n|---|---|---|");
            for c in tests
                .iter()
                .filter(|c| c.teams == t && c.profile == profile)
            {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} |",
                    c.what,
                    p_cell(c.p_value),
                    p_cell(c.holm_p_value)
                );
            }
            md.push('\n');
        }
    }
    let _ = writeln!(
        md,
        "Holm's correction runs over all {} tests of this table together.",
        tests.len()
    );
    std::fs::write(req.out.join("table1.md"), md)?;
    std::fs::write(
        req.out.join("table1.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": req.episodes,
            "seed": req.seed,
            "rows": rows,
            "tests": tests,
        }))?,
    )?;
    Ok(())
}

/// The table's tests (McNemar of intervened against plain, Fisher of hard against base and soft
/// per seed and pooled), with Holm's correction across all of them.
pub fn table1_tests(rows: &[Row]) -> Vec<Comparison> {
    // The table's tests, then Holm across all of them.
    let mut tests: Vec<Comparison> = Vec::new();
    let find = |teams: &str, profile: &str, variant: &str| {
        rows.iter()
            .find(|r| r.teams == teams && r.profile == profile && r.variant == variant)
    };
    for r in rows
        .iter()
        .filter(|r| VARIANTS.contains(&r.variant.as_str()))
    {
        if let Some(p) = r.mcnemar_p {
            tests.push(Comparison {
                teams: r.teams.clone(),
                profile: r.profile.clone(),
                what: format!("{} intervened vs plain (McNemar, pooled)", r.variant),
                p_value: p,
                holm_p_value: f64::NAN,
            });
        }
        if r.variant != "hard" {
            continue;
        }
        for other in ["base", "soft"] {
            let Some(o) = find(&r.teams, &r.profile, other) else {
                continue;
            };
            for (a, b) in r.seeds.iter().zip(&o.seeds) {
                tests.push(Comparison {
                    teams: r.teams.clone(),
                    profile: r.profile.clone(),
                    what: format!("hard seed {} vs {other} seed {} (Fisher)", a.seed, b.seed),
                    p_value: fisher_of(&a.wins, &b.wins),
                    holm_p_value: f64::NAN,
                });
            }
            let pool = |row: &Row| -> Vec<bool> {
                row.seeds
                    .iter()
                    .flat_map(|s| s.wins.iter().copied())
                    .collect()
            };
            tests.push(Comparison {
                teams: r.teams.clone(),
                profile: r.profile.clone(),
                what: format!("hard vs {other}, seeds pooled (Fisher)"),
                p_value: fisher_of(&pool(r), &pool(o)),
                holm_p_value: f64::NAN,
            });
        }
    }
    let adjusted = holm(&tests.iter().map(|t| t.p_value).collect::<Vec<_>>());
    for (t, a) in tests.iter_mut().zip(adjusted) {
        t.holm_p_value = a;
    }
    tests
}
