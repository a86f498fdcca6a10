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

use crate::ship::SeedChoices;
use crate::StudyRequest;
use anyhow::Result;
use burn::tensor::Device;
use intervene_policy::agent::{play_episodes, NodeOverrides, Sampling};
use intervene_policy::{load_policy, ConceptPolicy};
use intervene_sim::rng::derive_seed;
use intervene_sim::{Action, ConceptSchema, ConceptValue, Env, GameConfig, StrategyChoice};
use intervene_stats::Proportion;
use intervene_train::eval::EVAL_LANES;
use intervene_train::RunDir;

/// Figure 4 and the budget curves on the best seeds; returns the claims lines of Figure 4.
pub(crate) fn write_effects(req: &StudyRequest, choices: &SeedChoices) -> Result<Vec<String>> {
    let load =
        |teams: &str, variant: &str| -> Result<Option<(intervene_policy::ConceptPolicy, String)>> {
            let Some((run, _)) = choices.chosen(teams, variant)? else {
                return Ok(None);
            };
            let dir = RunDir::new(&run.dir).policy_dir()?;
            let name = format!("{variant} {teams} seed {}", run.seed);
            Ok(Some((load_policy(&dir, &req.device)?, name)))
        };
    let hard2 = load("2v2", "hard")?;
    let hard3 = load("3v3", "hard")?;
    let soft2 = load("2v2", "soft")?;
    fn as_ref(
        m: &Option<(intervene_policy::ConceptPolicy, String)>,
    ) -> Option<(&intervene_policy::ConceptPolicy, String)> {
        m.as_ref().map(|(p, n)| (p, n.clone()))
    }
    let effects = crate::figure4::figure4(
        as_ref(&hard2),
        as_ref(&hard3),
        &req.out,
        req.episodes,
        req.seed,
        &req.device,
    )?;
    let budget_models: Vec<_> = [as_ref(&hard2), as_ref(&soft2)]
        .into_iter()
        .flatten()
        .collect();
    if !budget_models.is_empty() {
        crate::budget::budget_curves(
            &budget_models,
            &req.out,
            req.episodes,
            req.seed,
            CALIBRATION_SEED,
            &req.device,
        )?;
    }
    Ok(effects.claims)
}

/// Seed of the budget curves' calibration episodes (neither training's, selection's nor the
/// evaluation's).
pub(crate) const CALIBRATION_SEED: u64 = 0xca11b;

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
pub struct Tally {
    /// Per episode, in seed order: whether the defenders won.
    pub won: Vec<bool>,
    /// Per step: over the episodes with an alive defender then, the sum and the sum of squares
    /// of each episode's mean x of its alive defenders, and the number of such episodes.
    pub x_by_step: Vec<(f64, f64, u64)>,
    /// Per episode: the mean x of alive defenders over all its steps.
    pub x_by_episode: Vec<f64>,
    /// Per episode: mean P(tag) over alive defender steps.
    pub tag_by_episode: Vec<f64>,
}

impl Tally {
    /// The defenders' win rate, with its 95% Wilson interval.
    pub fn win_rate(&self) -> Proportion {
        let wins = self.won.iter().filter(|&&w| w).count() as u64;
        Proportion::wilson(wins, self.won.len() as u64)
    }
}

/// Plays `episodes` episodes of `policy` on `game` with `forced` on every defender.
pub(crate) fn play(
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
pub(crate) fn mean_ci(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, 1.96 * (var / n).sqrt())
}
