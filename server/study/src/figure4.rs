//! Figure 4 (paper Section 6): what forcing Strategy, Range and Target does to the defenders
//! (`fig4.md`, `fig4-strategy.svg` / `.png`); see [`crate::effects`].

use crate::effects::{mean_ci, play};
use crate::format::{p_cell, p_phrase};
use anyhow::{Context, Result};
use burn::tensor::Device;
use intervene_plot::{write_figure, Chart, Series};
use intervene_policy::ConceptPolicy;
use intervene_sim::{ConceptValue, GameConfig, Named, Strategy};
use intervene_stats::mcnemar_paired;
use std::fmt::Write;
use std::path::Path;

/// What Figure 4 found.
pub struct Effects {
    /// Lines of `claims.md`'s table (forcing Range = 1 raises the tag probability; a shared
    /// Target lowers the win rate).
    pub claims: Vec<String>,
}

/// Figure 4's per-step curves end where fewer episodes than this are still running.
pub(crate) const MIN_RUNNING: u64 = 5;

/// Figure 4 from the hard 2v2 and hard 3v3 models (either may be missing), into `out`
/// (`fig4.md`, `fig4-strategy.svg` / `.png`).
pub fn figure4(
    hard_2v2: Option<(&ConceptPolicy, String)>,
    hard_3v3: Option<(&ConceptPolicy, String)>,
    out: &Path,
    episodes: u64,
    seed: u64,
    device: &Device,
) -> Result<Effects> {
    let sim = GameConfig::sim();
    let mut claims = Vec::new();
    let mut md = format!(
        "# Figure 4: behavioural effects of interventions\n\nEvery defender forced at every step; `sim`; sampled actions; episode seeds from {seed}.\n\n"
    );
    if let Some((policy, name)) = hard_3v3 {
        let n = 100.min(episodes);
        let mut series = Vec::new();
        let _ = writeln!(
            md,
            "## Strategy forced ({name}, {n} episodes per arm)\n\nThe defenders' mean x position (the fort is at x = 0; left is negative): each episode's mean over its steps and alive defenders, then the mean over episodes with its 95% interval; the figure `fig4-strategy.svg` shows it per step, while at least {MIN_RUNNING} episodes are still running.\n\n| Strategy | mean defender x | 95% interval |\n|---|---|---|"
        );
        // Each arm: its name and the concept values it forces, each with the opponent it is about
        // (None for a concept that is not per opponent).
        type Arm = (String, Vec<(ConceptValue, Option<usize>)>);
        let mut arms: Vec<Arm> = vec![("not forced".into(), Vec::new())];
        for &s in Strategy::all() {
            arms.push((
                format!("forced {}", s.name()),
                vec![(ConceptValue::Strategy(s), None)],
            ));
        }
        for (label, forced) in arms {
            let t = play(policy, &sim, &forced, n, seed, device)?;
            let (mean, half) = mean_ci(&t.x_by_episode);
            let _ = writeln!(md, "| {label} | {mean:+.3} | ±{half:.3} |");
            // Per step: the mean over the episodes still running, and its 95% interval, while
            // enough of them run for a mean (a single long episode's path is not one).
            let per_step: Vec<(f64, f64, f64)> = t
                .x_by_step
                .iter()
                .enumerate()
                .filter(|(_, s)| s.2 >= MIN_RUNNING)
                .map(|(i, &(sum, sq, k))| {
                    let k = k as f64;
                    let m = sum / k;
                    let var = ((sq - k * m * m) / (k - 1.0).max(1.0)).max(0.0);
                    (i as f64, m, 1.96 * (var / k).sqrt())
                })
                .collect();
            series.push(Series {
                name: label,
                points: per_step.iter().map(|&(i, m, _)| (i, m)).collect(),
                band: per_step
                    .iter()
                    .map(|&(i, m, h)| (i, m - h, m + h))
                    .collect(),
            });
        }
        let chart = Chart {
            title: format!("{name}: defenders' mean x with Strategy forced"),
            x_label: "step of the episode".into(),
            y_label: "mean x of alive defenders (map units)".into(),
            series,
            y_range: None,
        };
        write_figure(&out.join("fig4-strategy"), &[chart], 1)?;
        md.push('\n');
    }
    if let Some((policy, name)) = hard_2v2 {
        let n_opp = policy.config.n_opponents;
        let _ = writeln!(
            md,
            "## Range forced ({name}, {episodes} episodes per arm)\n\nP(tag): the mean over episodes of each episode's mean probability of the tag action over alive defender steps, with a 95% interval over episodes.\n\n| Range (every opponent) | P(tag) | 95% interval | win rate [95% CI] |\n|---|---|---|---|"
        );
        let mut tag = Vec::new();
        for (label, value) in [
            ("not forced", None),
            ("0 (out of range)", Some(false)),
            ("1 (in range)", Some(true)),
        ] {
            let forced: Vec<_> = value
                .map(|v| {
                    (0..n_opp)
                        .map(|j| (ConceptValue::Range(v), Some(j)))
                        .collect()
                })
                .unwrap_or_default();
            let t = play(policy, &sim, &forced, episodes, seed, device)?;
            let (m, half) = mean_ci(&t.tag_by_episode);
            let w = t.win_rate();
            tag.push((m, half));
            let _ = writeln!(
                md,
                "| {label} | {m:.3} | [{:.3}, {:.3}] | {:.3} [{:.3}, {:.3}] |",
                m - half,
                m + half,
                w.rate,
                w.low,
                w.high
            );
        }
        let ((none, none_half), (one, one_half)) = (tag[0], tag[2]);
        let verdict = if one - one_half > none + none_half {
            "reproduced (95% intervals apart)"
        } else if one > none {
            "higher, but the 95% intervals overlap"
        } else {
            "not reproduced"
        };
        claims.push(format!(
            "| forcing Range = 1 raises the tag probability | {name} `sim` | P(tag) {one:.3} ± {one_half:.3} with Range = 1 vs {none:.3} ± {none_half:.3} unforced | {verdict} |"
        ));
        let _ = writeln!(
            md,
            "\n## Target forced ({name}, {episodes} episodes per arm)\n\nBoth defenders forced onto the same opponent.\n\n| Target (both defenders) | win rate | 95% interval | McNemar p vs not forced (same episodes) |\n|---|---|---|---|"
        );
        let mut plain = None;
        let mut shared = Vec::new();
        for (label, target) in [
            ("not forced".to_string(), None),
            ("A (opponent 1)".to_string(), Some(0)),
            ("B (opponent 2)".to_string(), Some(1)),
        ] {
            if target.is_some_and(|j| j >= n_opp) {
                continue;
            }
            let forced: Vec<_> = target
                .map(|j| vec![(ConceptValue::Target(j), None)])
                .unwrap_or_default();
            let t = play(policy, &sim, &forced, episodes, seed, device)?;
            let w = t.win_rate();
            let unforced = plain.get_or_insert_with(|| (t.won.clone(), w.rate));
            let p = mcnemar_paired(&t.won, &unforced.0);
            if target.is_some() {
                shared.push((w.rate, p, unforced.1));
            }
            let _ = writeln!(
                md,
                "| {label} | {:.3} | [{:.3}, {:.3}] | {} |",
                w.rate,
                w.low,
                w.high,
                if target.is_none() {
                    "-".into()
                } else {
                    p_cell(p)
                }
            );
        }
        md.push('\n');
        if !shared.is_empty() {
            let lower = shared.iter().all(|s| s.0 < s.2);
            let significant = shared.iter().all(|s| s.0 < s.2 && s.1 < 0.05);
            let verdict = match (lower, significant) {
                (true, true) => "reproduced",
                (true, false) => "lower, but not significant for every target",
                _ => "not reproduced",
            };
            let figures: Vec<String> = shared
                .iter()
                .map(|s| format!("{:.3} ({})", s.0, p_phrase("p", s.1)))
                .collect();
            claims.push(format!(
                "| a shared Target lowers the win rate | {name} `sim` | win rate {:.3} unforced; both on one opponent: {} | {verdict} |",
                shared[0].2,
                figures.join(", ")
            ));
        }
    }
    std::fs::write(out.join("fig4.md"), &md)
        .with_context(|| format!("writing {}", out.join("fig4.md").display()))?;
    Ok(Effects { claims })
}
