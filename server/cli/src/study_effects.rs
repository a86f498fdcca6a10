//! The study's behavioural effects of interventions (the paper's Figure 4, Section 6) and its
//! intervention-budget curves (beyond the paper).
//!
//! Figure 4, with the study's hard models, every defender forced at every step through the one
//! intervention path (`ConceptSchema::encode` into the model's node overrides):
//! - `fig4-strategy.svg` / `.png`: hard 3v3 with Strategy forced to left, right or random, and
//!   unforced: the defenders' mean x position at each step of 100 episodes (each episode's mean
//!   over its alive defenders, then the mean over episodes; band: its 95% interval), and in the
//!   table each episode's mean over its whole length, with a 95% interval over episodes;
//! - hard 2v2 with Range unforced, forced to 0 (out of range) or to 1 (in range) for every
//!   opponent: the probability the policy gives the tag action, the mean over episodes of each
//!   episode's mean over alive defender steps, with a 95% interval over episodes;
//! - hard 2v2 with both defenders forced onto Target A (opponent 1) or B, against unforced: the
//!   win rate with its 95% Wilson interval, and McNemar's exact test against unforced on the
//!   same episodes (the arms share their seeds, so the comparison is paired).
//!
//! Budget curves (`budget.svg` / `.png`, `budget.md`): the corrective oracle may look at no more
//! than k concept groups per defender and step, picked by the model's uncertainty (a discrete
//! group's 1 - max probability; a continuous group's miss rate measured on calibration episodes,
//! since the model has no error head) or at random; the win rate against k, for hard and soft on
//! `sim` and `real`.

use anyhow::{Context, Result};
use burn::tensor::Device;
use intervene_policy::agent::{play_episodes, Budget, BudgetPick, NodeOverrides, Sampling};
use intervene_policy::ConceptPolicy;
use intervene_sim::rng::derive_seed;
use intervene_sim::stats::{mcnemar_paired, Proportion};
use intervene_sim::{
    Action, ConceptSchema, ConceptValue, Env, GameConfig, Named, Strategy, StrategyChoice,
};
use intervene_train::eval::EVAL_LANES;
use intervene_train::plot::{write_figure, Chart, Series};
use intervene_train::{evaluate, EvalSpec};
use std::fmt::Write;
use std::path::Path;

/// Node overrides that set each `(value, opponent)` group on every one of `nd` defenders.
pub fn forced_nodes(
    schema: &ConceptSchema,
    nd: usize,
    forced: &[(ConceptValue, Option<usize>)],
) -> Result<NodeOverrides> {
    let j = schema.len();
    let mut out = NodeOverrides::none(nd, j);
    for &(value, opponent) in forced {
        for (i, x) in schema.encode(value, opponent)? {
            for d in 0..nd {
                out.mask[d * j + i] = 1.0;
                out.values[d * j + i] = x;
            }
        }
    }
    Ok(out)
}

/// What one arm of an effect measured.
#[derive(Default)]
struct Tally {
    /// Per episode, in seed order: whether the defenders won.
    won: Vec<bool>,
    /// Per step: over the episodes with an alive defender then, the sum and the sum of squares
    /// of each episode's mean x of its alive defenders, and the number of such episodes.
    x_by_step: Vec<(f64, f64, u64)>,
    /// Per episode: the mean x of alive defenders over all its steps.
    x_by_episode: Vec<f64>,
    /// Per episode: mean P(tag) over alive defender steps.
    tag_by_episode: Vec<f64>,
}

impl Tally {
    /// The defenders' win rate, with its 95% Wilson interval.
    fn win_rate(&self) -> Proportion {
        let wins = self.won.iter().filter(|&&w| w).count() as u64;
        Proportion::wilson(wins, self.won.len() as u64)
    }
}

/// Plays `episodes` episodes of `policy` on `game` with `forced` on every defender.
fn play(
    policy: &ConceptPolicy,
    game: &GameConfig,
    forced: &[(ConceptValue, Option<usize>)],
    episodes: u64,
    seed: u64,
    device: &Device,
) -> Result<Tally> {
    let teams = policy.config.teams();
    let nd = teams.defenders;
    let game = game.clone().with_frame(policy.config.observation_frame);
    let env = Env::new(game, teams, StrategyChoice::Sampled)?;
    let operator = forced_nodes(policy.schema(), nd, forced)?;
    let seeds: Vec<u64> = (0..episodes).map(|k| derive_seed(seed, k)).collect();
    let mut t = Tally::default();
    // Per episode: steps so far, and the sums and counts of alive defenders' P(tag) and x.
    let mut step_of = vec![0usize; seeds.len()];
    let mut tag = vec![(0.0f64, 0u64); seeds.len()];
    let mut x = vec![(0.0f64, 0u64); seeds.len()];
    let outcomes = play_episodes(
        policy,
        &env,
        EVAL_LANES,
        &seeds,
        Sampling::Sample,
        None,
        (!forced.is_empty()).then_some(&operator),
        device,
        |k, env, step| {
            let i = step_of[k];
            step_of[k] += 1;
            if t.x_by_step.len() <= i {
                t.x_by_step.resize(i + 1, (0.0, 0.0, 0));
            }
            let (mut sx, mut alive) = (0.0, 0u64);
            for d in 0..nd {
                let body = &env.bodies()[d];
                if body.alive {
                    sx += body.pos[0] as f64;
                    alive += 1;
                    tag[k].0 += step.probs[d * Action::COUNT + Action::Tag.index()] as f64;
                    tag[k].1 += 1;
                }
            }
            if alive > 0 {
                let mean = sx / alive as f64;
                let s = &mut t.x_by_step[i];
                (s.0, s.1, s.2) = (s.0 + mean, s.1 + mean * mean, s.2 + 1);
                x[k].0 += sx;
                x[k].1 += alive;
            }
        },
    );
    t.won = outcomes.iter().map(|o| o.defenders_win()).collect();
    t.x_by_episode = x
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| s / *n as f64)
        .collect();
    t.tag_by_episode = tag
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| s / *n as f64)
        .collect();
    Ok(t)
}

/// Mean and half-width of its 95% interval (normal approximation over the samples).
fn mean_ci(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, 1.96 * (var / n).sqrt())
}

/// What Figure 4 found.
pub struct Effects {
    /// Lines of `claims.md`'s table (forcing Range = 1 raises the tag probability; a shared
    /// Target lowers the win rate).
    pub claims: Vec<String>,
}

/// Figure 4's per-step curves end where fewer episodes than this are still running.
const MIN_RUNNING: u64 = 5;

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
                    crate::study::p_cell(p)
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
                .map(|s| format!("{:.3} ({})", s.0, crate::study::p_phrase("p", s.1)))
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

/// The intervention-budget curves for the given models (hard and soft), on `sim` and `real`.
pub fn budget_curves(
    models: &[(&ConceptPolicy, String)],
    out: &Path,
    episodes: u64,
    seed: u64,
    calibration_seed: u64,
    device: &Device,
) -> Result<String> {
    let mut md = format!(
        "# Intervention budget\n\nThe corrective oracle may look at no more than k concept groups per defender and step, picked without seeing the truth: by the model's uncertainty (a discrete group's 1 - max probability; a continuous concept's miss rate, measured on 200 calibration episodes from seed {calibration_seed}, since the model has no error head) or uniformly at random. Win rate over {episodes} episodes from seed {seed}, sampled actions.\n\n| model | profile | pick | win rate by k (0 to every group) |\n|---|---|---|---|\n"
    );
    let mut charts = Vec::new();
    for profile in ["sim", "real"] {
        let game = GameConfig::profile(profile)?;
        let mut series = Vec::new();
        for (policy, name) in models {
            let schema = policy.schema();
            let groups = schema.groups.len();
            let spec = |budget: Option<Budget>, episodes, seed| EvalSpec {
                game: game.clone().with_frame(policy.config.observation_frame),
                teams: policy.config.teams(),
                strategy: StrategyChoice::Sampled,
                episodes,
                seed,
                oracle: policy.config.concepts.clone(),
                oracle_mode: intervene_sim::OracleMode::Corrective,
                sampling: Sampling::Sample,
                budget,
            };
            // Calibration: the plain model's miss rates (no oracle).
            let mut calib = spec(None, 200, calibration_seed);
            calib.oracle = Vec::new();
            let miss = evaluate(policy, &calib, device)?.miss_rates;
            for pick in [BudgetPick::Uncertainty, BudgetPick::Random] {
                let mut points = Vec::new();
                let mut band = Vec::new();
                let mut cells = Vec::new();
                for k in 0..=groups {
                    let b = Budget {
                        k,
                        pick,
                        continuous_miss: miss.clone(),
                    };
                    let r = evaluate(policy, &spec(Some(b), episodes, seed), device)?;
                    points.push((k as f64, r.win_rate.rate));
                    band.push((k as f64, r.win_rate.low, r.win_rate.high));
                    cells.push(format!("{k}: {:.3}", r.win_rate.rate));
                }
                let pick_name = match pick {
                    BudgetPick::Uncertainty => "uncertainty",
                    BudgetPick::Random => "random",
                };
                let _ = writeln!(
                    md,
                    "| {name} | `{profile}` | {pick_name} | {} |",
                    cells.join(", ")
                );
                series.push(Series {
                    name: format!("{name}, {pick_name}"),
                    points,
                    band,
                });
            }
        }
        charts.push(Chart {
            title: format!("{profile}: win rate against the oracle's budget"),
            x_label: "concept groups the oracle may correct per defender and step (k)".into(),
            y_label: "defender win rate (band: 95% interval over episodes)".into(),
            series,
            y_range: Some((0.0, 1.0)),
        });
    }
    write_figure(&out.join("budget"), &charts, 2)?;
    std::fs::write(out.join("budget.md"), &md)?;
    Ok(md)
}
