//! The blame table (beyond the paper, beside Table 3's intervention ablations; `blame.md`,
//! `blame.json`): which concept errors decide the hard models' lost episodes, on `sim` and after
//! the shift on `real`.
//!
//! For every seed of hard 2v2, 3v3 and 5v5 and each profile, the first [`BLAME_EPISODES`] of the
//! evaluation episodes (episode k's seed is `derive_seed(seed, k)`, as `eval` seeds them) are
//! played and each lost one is blamed (`intervene-blame`: one defender's concept group set to the
//! truth where it is mispredicted, over a window, replayed with the same random streams). A seed's
//! figure is the fraction of its lost episodes that one correction rescues, overall and by
//! concept; the table gives the mean over seeds with a 95% bootstrap interval, so the seed is the
//! unit. A seed that lost no episode has no fraction and is left out of its cell (the table says
//! how many seeds each cell rests on).

use crate::cache::{load_checkpoint, EvalCache};
use crate::runs::Run;
use crate::StudyRequest;
use anyhow::{Context, Result};
use intervene_blame::Summary;
use intervene_sim::rng::derive_seed;
use intervene_sim::{Concept, Env, GameConfig, Named, StrategyChoice};
use intervene_stats::seeds::{self, Estimate};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write;

/// Episodes blamed per seed and profile (fewer when the study runs fewer, `-n`).
pub const BLAME_EPISODES: u64 = 50;

/// One model on one profile: every seed's blame.
#[derive(Clone, Debug, Serialize)]
pub struct BlameCell {
    /// The model ("hard 2v2").
    pub model: String,
    /// `sim` or `real`.
    pub profile: String,
    /// Episodes played per seed.
    pub episodes: u64,
    /// Training seeds, in the order of every per-seed list.
    pub seeds: Vec<u64>,
    /// Per seed, the episodes lost.
    pub lost: Vec<usize>,
    /// Per seed that lost any, the fraction of its lost episodes one correction rescues (`None`
    /// for a seed that lost none).
    pub rescued: Vec<Option<f64>>,
    /// Per concept and seed: the fraction of lost episodes a correction of that concept rescues.
    pub by_concept: BTreeMap<Concept, Vec<Option<f64>>>,
    /// Per seed: of the lost episodes no single correction rescues, the fraction a pair does.
    pub pair_rescued: Vec<Option<f64>>,
}

/// The mean over the seeds that have a value, with its bootstrap interval, and how many they are.
fn over_seeds(values: &[Option<f64>], seed: u64) -> (Estimate, usize) {
    let xs: Vec<f64> = values.iter().flatten().copied().collect();
    let est = seeds::bootstrap(&[&xs], |g| seeds::mean(&g[0]), seeds::BOOTSTRAP_REPS, seed);
    (est, xs.len())
}

fn cell(values: &[Option<f64>], seed: u64) -> String {
    match over_seeds(values, seed) {
        (_, 0) => "-".into(),
        (e, 1) => format!("{:.0}% (1 seed)", 100.0 * e.value),
        (e, _) => format!(
            "{:.0}% [{:.0}, {:.0}]",
            100.0 * e.value,
            100.0 * e.low,
            100.0 * e.high
        ),
    }
}

/// What the table reads from one seed's blamed episodes on one profile (the figures of its
/// `intervene_blame::Summary`; cached as a whole).
#[derive(Serialize, Deserialize)]
struct SeedBlame {
    lost: usize,
    rescued: Option<f64>,
    by_concept: BTreeMap<Concept, Option<f64>>,
    pair_rescued: Option<f64>,
}

/// Blames every seed of hard 2v2, 3v3 and 5v5 on `sim` and `real`, and writes `blame.md` and
/// `blame.json`. Does nothing where there are no such runs.
pub fn write_blame_table(
    req: &StudyRequest,
    cache: &EvalCache,
    runs: &[Run],
) -> Result<Vec<BlameCell>> {
    let episodes = req.episodes.min(BLAME_EPISODES);
    let episode_seeds: Vec<u64> = (0..episodes).map(|k| derive_seed(req.seed, k)).collect();
    let mut cells = Vec::new();
    for teams in ["2v2", "3v3", "5v5"] {
        let hard: Vec<&Run> = runs
            .iter()
            .filter(|r| r.teams == teams && r.variant == "hard")
            .collect();
        if hard.is_empty() {
            continue;
        }
        let checkpoints = hard
            .iter()
            .map(|r| load_checkpoint(r, &req.device))
            .collect::<Result<Vec<_>>>()?;
        for profile in ["sim", "real"] {
            let mut c = BlameCell {
                model: format!("hard {teams}"),
                profile: profile.into(),
                episodes,
                seeds: Vec::new(),
                lost: Vec::new(),
                rescued: Vec::new(),
                by_concept: BTreeMap::new(),
                pair_rescued: Vec::new(),
            };
            for checkpoint in &checkpoints {
                let (seed, policy) = (checkpoint.seed, &checkpoint.policy);
                let rules =
                    GameConfig::profile(profile)?.with_frame(policy.config.observation_frame);
                let params = format!("game {rules:?}\nepisode seeds {episode_seeds:?}");
                let blamed =
                    cache.memo("blame", checkpoint.digest, &params, &req.device, || {
                        let game = Env::new(
                            rules.clone(),
                            policy.config.teams(),
                            StrategyChoice::Sampled,
                        )?;
                        let reports = intervene_blame::blame_episodes(
                            policy,
                            &game,
                            &episode_seeds,
                            &req.device,
                            |_| {},
                        )
                        .with_context(|| format!("blaming hard {teams} seed {seed}"))?;
                        let concepts = &policy.config.concepts;
                        let s = Summary::new(&reports, concepts, policy.config.teams().defenders);
                        let rate =
                            |p: &intervene_stats::Proportion| (p.trials > 0).then_some(p.rate);
                        Ok(SeedBlame {
                            lost: s.lost,
                            rescued: rate(&s.rescued),
                            by_concept: concepts
                                .iter()
                                .map(|c| (*c, s.by_concept.get(c).and_then(rate)))
                                .collect(),
                            pair_rescued: rate(&s.pair_rescued),
                        })
                    })?;
                c.seeds.push(seed);
                c.lost.push(blamed.lost);
                c.rescued.push(blamed.rescued);
                for concept in &policy.config.concepts {
                    c.by_concept
                        .entry(*concept)
                        .or_default()
                        .push(blamed.by_concept.get(concept).copied().flatten());
                }
                c.pair_rescued.push(blamed.pair_rescued);
            }
            println!(
                "study: blame hard {teams} on {profile}: {} seeds, {} lost episodes",
                c.seeds.len(),
                c.lost.iter().sum::<usize>()
            );
            cells.push(c);
        }
    }
    if cells.is_empty() {
        return Ok(cells);
    }
    let concepts: Vec<Concept> = cells
        .iter()
        .flat_map(|c| c.by_concept.keys().copied())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Blame: which concept errors decide the hard models' lost episodes\n\n\
         For every seed, the first {episodes} evaluation episodes (seed {}) on each profile; each \
         lost one is blamed: a rescue is one defender's concept group set to the truth where it is \
         mispredicted, over a window of steps, that turns the loss into a win when the episode is \
         replayed with the same random streams (`intervene blame`). A seed's figure is the \
         fraction of its lost episodes that one correction rescues; each cell is the mean over \
         seeds with a 95% bootstrap interval over seeds (seeds that lost no episode have no \
         fraction and are left out: the `seeds` column counts those used). A concept's column \
         counts the lost episodes a correction of that concept rescues (an episode can count \
         under several). `pair` is, of the lost episodes no single correction rescues, the \
         fraction the best pair among the longest-lasting singles does.\n",
        req.seed
    );
    let mut header =
        "| model | profile | seeds | lost per seed | rescued by one correction |".to_string();
    let mut rule = "|---|---|---|---|---|".to_string();
    for c in &concepts {
        let _ = write!(header, " {} |", c.name());
        rule.push_str("---|");
    }
    let _ = writeln!(md, "{header} pair |\n{rule}---|");
    for (i, c) in cells.iter().enumerate() {
        let base = req.seed ^ (0xb1a3 + i as u64);
        let used = c.rescued.iter().flatten().count();
        let lost_mean = seeds::mean(&c.lost.iter().map(|&l| l as f64).collect::<Vec<_>>());
        let _ = write!(
            md,
            "| {} | `{}` | {used} of {} | {lost_mean:.1} of {} | {} |",
            c.model,
            c.profile,
            c.seeds.len(),
            c.episodes,
            cell(&c.rescued, base)
        );
        for (k, concept) in concepts.iter().enumerate() {
            let v = c
                .by_concept
                .get(concept)
                .map_or("-".into(), |v| cell(v, base ^ ((k as u64 + 1) << 8)));
            let _ = write!(md, " {v} |");
        }
        let _ = writeln!(md, " {} |", cell(&c.pair_rescued, base ^ 0xfa17));
    }
    let write = |name: &str, text: &str| {
        let path = req.out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write("blame.md", &md)?;
    write("blame.json", &serde_json::to_string_pretty(&cells)?)?;
    Ok(cells)
}
