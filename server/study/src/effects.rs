//! The study's behavioural effects of interventions (the paper's Figure 4, Section 6; written by
//! [`crate::figure4`]) and its intervention-budget curves (beyond the paper; [`crate::budget`]),
//! on every seed of each model: what they share is [`play`], which plays a checkpoint with a set
//! of concept values forced on every defender at every step through the one intervention path
//! (`ConceptSchema::encode` into the model's node overrides) and tallies what Figure 4 measures.
//! No figure rests on the seed chosen for shipping.

use crate::cache::{load_checkpoint, Checkpoint, EvalCache};
use crate::runs::Run;
use crate::verdict::Claim;
use crate::StudyRequest;
use anyhow::Result;
use burn::tensor::Device;
use intervene_policy::agent::{play_episodes, NodeOverrides, Sampling};
use intervene_sim::rng::derive_seed;
use intervene_sim::{Action, ConceptSchema, ConceptValue, Env, GameConfig, StrategyChoice};
use intervene_stats::Proportion;
use intervene_train::eval::EVAL_LANES;
use serde::{Deserialize, Serialize};

/// Every finished seed of `teams`/`variant`, loaded, in seed order.
fn all_seeds(runs: &[Run], teams: &str, variant: &str, device: &Device) -> Result<Vec<Checkpoint>> {
    runs.iter()
        .filter(|r| r.teams == teams && r.variant == variant)
        .map(|r| load_checkpoint(r, device))
        .collect()
}

/// Figure 4 and the budget curves over every seed of hard 2v2 and 3v3 (and soft 2v2 for the
/// budget); returns Figure 4's claims, undecided (the budget's comparisons are beyond the paper,
/// decided among themselves in `budget.md`).
pub fn write_effects(req: &StudyRequest, cache: &EvalCache, runs: &[Run]) -> Result<Vec<Claim>> {
    let hard2 = all_seeds(runs, "2v2", "hard", &req.device)?;
    let hard3 = all_seeds(runs, "3v3", "hard", &req.device)?;
    let soft2 = all_seeds(runs, "2v2", "soft", &req.device)?;
    let fig = crate::figure4::figure4(
        cache,
        &hard2,
        &hard3,
        &req.out,
        req.episodes,
        req.seed,
        &req.device,
    )?;
    let budget_models: Vec<(String, Vec<Checkpoint>)> = [
        ("hard 2v2".to_string(), hard2),
        ("soft 2v2".to_string(), soft2),
    ]
    .into_iter()
    .filter(|(_, m)| !m.is_empty())
    .collect();
    if !budget_models.is_empty() {
        crate::budget::budget_curves(
            cache,
            &budget_models,
            &req.out,
            req.episodes,
            req.seed,
            CALIBRATION_SEED,
            &req.device,
        )?;
    }
    Ok(fig.claims)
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
#[derive(Default, Serialize, Deserialize)]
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

/// Plays `episodes` episodes of `model` on `game` with `forced` on every defender (from the
/// cache when it holds them).
pub(crate) fn play(
    cache: &EvalCache,
    model: &Checkpoint,
    game: &GameConfig,
    forced: &[(ConceptValue, Option<usize>)],
    episodes: u64,
    seed: u64,
    device: &Device,
) -> Result<Tally> {
    let params = format!("game {game:?}\nforced {forced:?}\nepisodes {episodes} seed {seed}");
    cache.memo("effects::play", model.digest, &params, device, || {
        let policy = &model.policy;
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
    })
}
