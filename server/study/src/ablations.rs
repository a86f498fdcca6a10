//! Table 3 (paper Section 6): the concept ablations (`table3-concepts.md`), the intervention
//! ablation (`table3-interventions.md`), and the observation-frame ablation (`frame.md`).

use crate::cache::{load_checkpoint, EvalCache};
use crate::evaluate::{eval_spec, Row};
use crate::format::{mean_std, p_cell, plural, rate_spread};
use crate::runs::{teams_order, Run, CONCEPT_ABLATIONS, FRAME_ABLATIONS};
use crate::StudyRequest;
use anyhow::{Context, Result};
use intervene_sim::{Concept, GameConfig};
use intervene_stats::seeds;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

/// Table 3's concept ablations against the full hard model; returns the claims lines it can
/// decide ("dropping Orientation and Position hurts most").
pub fn write_concept_ablation(req: &StudyRequest, table: &[Row], ablations: &[Row]) -> Result<()> {
    let mut md = format!(
        "# Table 3 (concepts): hard models trained on concept subsets

Win rate, mean (std) over seeds, {} episodes per seed; each ablation against the full hard model with the training seed as the unit: the difference of means with its 95% bootstrap interval and Welch's t-test (uncorrected; the claim \"dropping Orientation and Position hurts most\" is decided in `claims.md`). Every seed's figure is in `table3-concepts.json`.

| teams | profile | model | concepts | seeds | win rate, mean (std) | vs hard: difference [95% CI] | Welch p |
|---|---|---|---|---|---|---|---|
",
        req.episodes
    );
    let mut keys: Vec<(&str, &str)> = ablations
        .iter()
        .map(|r| (r.teams.as_str(), r.profile.as_str()))
        .collect();
    // One section per setup whatever order the rows come in (team size, then `sim` before `real`).
    keys.sort_by_key(|&(t, p)| (teams_order(t), t, p != "sim"));
    keys.dedup();
    if keys.is_empty() {
        md.push_str("\nNo concept-ablation runs yet (folders `<teams>/abl-rst/seed-<k>`, `abl-rtpo`, `abl-po`).\n");
    }
    for (teams, profile) in keys {
        let hard = table
            .iter()
            .find(|r| r.teams == teams && r.profile == profile && r.variant == "hard");
        if let Some(h) = hard {
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | hard | all five | {} | {:.3} ({}) | - | - |",
                h.seeds.len(),
                h.win_rate_mean,
                rate_spread(h.win_rate_std, h.seeds.len())
            );
        }
        let mut found = Vec::new();
        for (name, label) in CONCEPT_ABLATIONS {
            let Some(a) = ablations
                .iter()
                .find(|r| r.teams == teams && r.profile == profile && r.variant == name)
            else {
                continue;
            };
            let vs = hard.map(|h| versus(a, h));
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | {name} | {label} | {} | {:.3} ({}) | {} |",
                a.seeds.len(),
                a.win_rate_mean,
                rate_spread(a.win_rate_std, a.seeds.len()),
                vs.unwrap_or_else(|| "- | -".into())
            );
            found.push((name, label, a));
        }
        let _ = found;
    }
    std::fs::write(req.out.join("table3-concepts.md"), md)?;
    write_rows_json(
        &req.out.join("table3-concepts.json"),
        req,
        table,
        ablations,
        |v| v == "hard" || CONCEPT_ABLATIONS.iter().any(|a| a.0 == v),
    )
}

/// The observation-frame ablation: world-frame runs against the egocentric ones.
pub(crate) fn write_frame_ablation(
    req: &StudyRequest,
    table: &[Row],
    ablations: &[Row],
) -> Result<()> {
    let mut md = format!(
        "# Observation frame: egocentric against FortAttack's world frame

Win rate, mean (std) over seeds, {} episodes per seed; world against egocentric with the training seed as the unit: the difference of means with its 95% bootstrap interval and Welch's t-test (uncorrected). Every seed's figure is in `frame.json`.

| teams | profile | model | egocentric | world | world - egocentric [95% CI] | Welch p |
|---|---|---|---|---|---|---|
",
        req.episodes
    );
    let mut written = 0;
    for w in ablations {
        let Some((_, ego_name)) = FRAME_ABLATIONS.iter().find(|f| f.0 == w.variant) else {
            continue;
        };
        let Some(e) = table
            .iter()
            .find(|r| r.teams == w.teams && r.profile == w.profile && r.variant == *ego_name)
        else {
            continue;
        };
        let _ = writeln!(
            md,
            "| {} | `{}` | {ego_name} | {:.3} ({}), {} {} | {:.3} ({}), {} {} | {} |",
            w.teams,
            w.profile,
            e.win_rate_mean,
            rate_spread(e.win_rate_std, e.seeds.len()),
            e.seeds.len(),
            plural(e.seeds.len(), "seed"),
            w.win_rate_mean,
            rate_spread(w.win_rate_std, w.seeds.len()),
            w.seeds.len(),
            plural(w.seeds.len(), "seed"),
            versus(w, e)
        );
        written += 1;
    }
    if written == 0 {
        md.push_str("\nNo observation-frame runs yet (folders `<teams>/hard-world/seed-<k>`, `base-world`, beside the egocentric `hard` and `base`).\n");
    }
    std::fs::write(req.out.join("frame.md"), md)?;
    write_rows_json(&req.out.join("frame.json"), req, table, ablations, |v| {
        FRAME_ABLATIONS.iter().any(|f| f.0 == v || f.1 == v)
    })
}

/// The oracle subsets of the paper's intervention ablation between none and all, as labels and
/// concepts (none and all are Table 1's plain and intervened arms).
pub(crate) fn intervention_subsets() -> Vec<(&'static str, Vec<Concept>)> {
    use Concept::*;
    vec![
        ("R, S, T", vec![Range, Strategy, Target]),
        ("R, T, P, O", vec![Range, Target, Position, Orientation]),
        ("P, O", vec![Position, Orientation]),
    ]
}

/// Table 3's intervention ablation on every hard run; the columns none and all are Table 1's
/// plain and intervened arms of the same runs and episodes, not evaluated again.
pub(crate) fn write_intervention_ablation(
    req: &StudyRequest,
    cache: &EvalCache,
    rows: &[Row],
    runs: &[Run],
) -> Result<()> {
    let subsets = intervention_subsets();
    let labels: Vec<&str> = std::iter::once("none")
        .chain(subsets.iter().map(|s| s.0))
        .chain(std::iter::once("all"))
        .collect();
    let mut md = format!(
        "# Table 3 (interventions): the hard model with the corrective oracle on concept subsets\n\nWin rate, mean (std) over seeds; {} episodes per seed and arm, episode seeds from {}.\n\n| teams | profile | seeds | {} |\n|---|---|---|{}\n",
        req.episodes,
        req.seed,
        labels.join(" | "),
        "---|".repeat(labels.len())
    );
    let mut per_seed = Vec::new();
    let mut by_teams: BTreeMap<&str, Vec<&Run>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.variant == "hard") {
        by_teams.entry(&r.teams).or_default().push(r);
    }
    for (teams, seeds) in by_teams {
        for profile in ["sim", "real"] {
            let Some(row) = rows
                .iter()
                .find(|r| r.teams == teams && r.profile == profile && r.variant == "hard")
            else {
                continue;
            };
            let game = GameConfig::profile(profile)?;
            let mut rates: Vec<Vec<f64>> = vec![row.seeds.iter().map(|s| s.win_rate).collect()];
            rates.extend(std::iter::repeat_with(Vec::new).take(subsets.len()));
            for run in &seeds {
                let checkpoint = load_checkpoint(run, &req.device)?;
                for (i, (_, concepts)) in subsets.iter().enumerate() {
                    let spec = eval_spec(req, &game, &checkpoint.policy.config, concepts.clone());
                    rates[i + 1].push(cache.evaluate(&checkpoint, &spec, &req.device)?.win_rate);
                }
            }
            rates.push(
                row.seeds
                    .iter()
                    .filter_map(|s| s.intervened_win_rate)
                    .collect(),
            );
            let cells: Vec<String> = rates
                .iter()
                .map(|r| {
                    let (m, s) = mean_std(r);
                    format!("{m:.3} ({})", rate_spread(s, r.len()))
                })
                .collect();
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | {} | {} |",
                seeds.len(),
                cells.join(" | ")
            );
            per_seed.push(serde_json::json!({
                "teams": teams,
                "profile": profile,
                "seeds": seeds.iter().map(|r| r.seed).collect::<Vec<_>>(),
                "oracle": labels,
                "win_rate": rates,
            }));
        }
    }
    md.push_str("\nEvery seed's win rate per oracle subset is in `table3-interventions.json` (`win_rate[subset][seed]`, in the order of `oracle` and `seeds`).\n");
    std::fs::write(req.out.join("table3-interventions.md"), md)?;
    std::fs::write(
        req.out.join("table3-interventions.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": req.episodes,
            "seed": req.seed,
            "tables": per_seed,
        }))?,
    )?;
    Ok(())
}

/// Two rows' per-seed win rates compared with the seed as the unit, as two table cells: the
/// difference of means with its bootstrap interval, and Welch's p.
fn versus(a: &Row, b: &Row) -> String {
    let (x, y) = (a.seed_win_rates(), b.seed_win_rates());
    if x.len() < 2 || y.len() < 2 {
        return "- | -".into();
    }
    let c = seeds::compare(&x, &y, 0xab1a);
    format!(
        "{:+.3} [{:+.3}, {:+.3}] | {}",
        c.difference.value,
        c.difference.low,
        c.difference.high,
        p_cell(c.welch.p)
    )
}

/// Every seed's figures of the rows of the chosen variants, as JSON (`table3-*.json`,
/// `frame.json`).
fn write_rows_json(
    path: &Path,
    req: &StudyRequest,
    table: &[Row],
    ablations: &[Row],
    chosen: impl Fn(&str) -> bool,
) -> Result<()> {
    let rows: Vec<&Row> = table
        .iter()
        .chain(ablations)
        .filter(|r| chosen(&r.variant))
        .collect();
    std::fs::write(
        path,
        serde_json::to_string_pretty(&serde_json::json!({
            "episodes": req.episodes,
            "seed": req.seed,
            "rows": rows,
        }))?,
    )
    .with_context(|| format!("writing {}", path.display()))
}
