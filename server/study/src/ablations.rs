//! Table 3 (paper Section 6): the concept ablations (`table3-concepts.md`), the intervention
//! ablation (`table3-interventions.md`), and the observation-frame ablation (`frame.md`).

use crate::evaluate::{eval_spec, Row};
use crate::format::{mean_std, p_cell, p_phrase, plural, rate_spread};
use crate::runs::{teams_order, Run, CONCEPT_ABLATIONS, FRAME_ABLATIONS};
use crate::table1::{fisher_of, pooled_wins};
use crate::StudyRequest;
use anyhow::Result;
use intervene_policy::load_policy;
use intervene_sim::{Concept, GameConfig};
use intervene_train::evaluate;
use intervene_train::RunDir;
use std::collections::BTreeMap;
use std::fmt::Write;

/// Table 3's concept ablations against the full hard model; returns the claims lines it can
/// decide ("dropping Orientation and Position hurts most").
pub(crate) fn write_concept_ablation(
    req: &StudyRequest,
    table: &[Row],
    ablations: &[Row],
) -> Result<Vec<String>> {
    let mut md = format!(
        "# Table 3 (concepts): hard models trained on concept subsets

Win rate, mean (std) over seeds, {} episodes per seed; Fisher's exact test of each ablation against the full hard model, seeds pooled (uncorrected).

| teams | profile | model | concepts | seeds | win rate, mean (std) | vs hard: p |
|---|---|---|---|---|---|---|
",
        req.episodes
    );
    let mut claims = Vec::new();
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
                "| {teams} | `{profile}` | hard | all five | {} | {:.3} ({}) | - |",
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
            let p = hard.map(|h| fisher_of(&pooled_wins(a), &pooled_wins(h)));
            let _ = writeln!(
                md,
                "| {teams} | `{profile}` | {name} | {label} | {} | {:.3} ({}) | {} |",
                a.seeds.len(),
                a.win_rate_mean,
                rate_spread(a.win_rate_std, a.seeds.len()),
                p.map_or("-".into(), p_cell)
            );
            found.push((name, label, a));
        }
        // The paper's concept ablations are in simulation only (Table 3's caption); the `real`
        // rows stay in the table, beyond the claim.
        if found.len() == CONCEPT_ABLATIONS.len() && profile == "sim" {
            // "Hurts most" is tested against the next lowest ablation, not against the full model:
            // R, S, T must be the lowest and significantly below the runner-up.
            let mut ranked: Vec<_> = found.iter().collect();
            ranked.sort_by(|a, b| a.2.win_rate_mean.total_cmp(&b.2.win_rate_mean));
            let (worst, next) = (ranked[0], ranked[1]);
            let p_next = fisher_of(&pooled_wins(worst.2), &pooled_wins(next.2));
            let verdict = match (worst.0 == "abl-rst", p_next < 0.05) {
                (true, true) => "reproduced",
                (true, false) => "lowest, but not significantly below the next lowest",
                (false, _) => "not reproduced",
            };
            let mut figures: Vec<String> = found
                .iter()
                .map(|f| format!("{} {:.3}", f.1, f.2.win_rate_mean))
                .collect();
            figures.push(format!(
                "lowest ({}) vs next lowest ({}): {}",
                worst.1,
                next.1,
                p_phrase("p", p_next)
            ));
            claims.push(format!(
                "| dropping Orientation and Position hurts most | {teams} `{profile}` | {} (R, S, T drops O and P; Fisher, seeds pooled) | {verdict} |",
                figures.join("; ")
            ));
        }
    }
    std::fs::write(req.out.join("table3-concepts.md"), md)?;
    Ok(claims)
}

/// The observation-frame ablation: world-frame runs against the egocentric ones.
pub(crate) fn write_frame_ablation(
    req: &StudyRequest,
    table: &[Row],
    ablations: &[Row],
) -> Result<()> {
    let mut md = format!(
        "# Observation frame: egocentric against FortAttack's world frame

Win rate, mean (std) over seeds, {} episodes per seed; Fisher's exact test, seeds pooled (uncorrected).

| teams | profile | model | egocentric | world | p |
|---|---|---|---|---|---|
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
            p_cell(fisher_of(&pooled_wins(w), &pooled_wins(e)))
        );
        written += 1;
    }
    if written == 0 {
        md.push_str("\nNo observation-frame runs yet (folders `<teams>/hard-world/seed-<k>`, `base-world`, beside the egocentric `hard` and `base`).\n");
    }
    std::fs::write(req.out.join("frame.md"), md)?;
    Ok(())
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
                let dir = RunDir::new(&run.dir).policy_dir()?;
                let policy = load_policy(&dir, &req.device)?;
                for (i, (_, concepts)) in subsets.iter().enumerate() {
                    let spec = eval_spec(req, &game, &policy.config, concepts.clone());
                    rates[i + 1].push(evaluate(&policy, &spec, &req.device)?.win_rate.rate);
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
        }
    }
    std::fs::write(req.out.join("table3-interventions.md"), md)?;
    Ok(())
}
