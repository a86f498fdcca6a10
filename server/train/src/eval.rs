//! Evaluation of a policy (paper Section 6, appendix C): over N episodes with fixed seeds, the
//! win rate with its 95% interval, the intervened win rate (the oracle sets chosen concept groups
//! to their true values at every step), and the concept errors (1 - accuracy for Range, Strategy,
//! Target; MSE for Orientation, Position), all split by attacker strategy.

use intervene_policy::agent::{NodeOverrides, PolicyAgent, Sampling};
use intervene_policy::loss::ConceptErrors;
use intervene_policy::ConceptPolicy;
use intervene_sim::rng::derive_seed;
use intervene_sim::stats::Proportion;
use intervene_sim::{Concept, Env, GameConfig, Strategy, StrategyChoice, Teams};
use serde::Serialize;
use std::collections::BTreeMap;

/// What to evaluate on.
#[derive(Clone, Debug)]
pub struct EvalSpec {
    /// The rules (a profile).
    pub game: GameConfig,
    /// Team sizes.
    pub teams: Teams,
    /// Attackers' strategy choice.
    pub strategy: StrategyChoice,
    /// Episodes.
    pub episodes: u64,
    /// Seed of the episode seeds: episode k uses `derive_seed(seed, k)`, for every model alike.
    pub seed: u64,
    /// Concepts the oracle sets to their true values (empty: no intervention).
    pub oracle: Vec<Concept>,
    /// Sampled or greedy actions.
    pub sampling: Sampling,
}

/// Results of one evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Episodes played.
    pub episodes: u64,
    /// Concepts set by the oracle.
    pub oracle: Vec<Concept>,
    /// Defender win rate.
    pub win_rate: Proportion,
    /// Win rate per attacker strategy.
    pub win_rate_by_strategy: BTreeMap<Strategy, Proportion>,
    /// Mean episode length in steps.
    pub mean_length: f64,
    /// Concept errors of the predictions, per concept.
    pub concept_errors: BTreeMap<Concept, f64>,
    /// Concept errors per attacker strategy.
    pub concept_errors_by_strategy: BTreeMap<Strategy, BTreeMap<Concept, f64>>,
    /// Whether each episode was won, in seed order (for paired tests).
    pub wins: Vec<bool>,
}

/// Plays `spec.episodes` episodes with `policy` on the defenders.
pub fn evaluate(
    policy: &ConceptPolicy,
    spec: &EvalSpec,
    device: &burn::tensor::Device,
) -> anyhow::Result<EvalReport> {
    let mut env = Env::new(spec.game.clone(), spec.teams, spec.strategy)?;
    anyhow::ensure!(
        policy.config.n_opponents == spec.teams.attackers
            && policy.config.obs_len == env.observation_len(),
        "the model was built for {} opponents and observations of {}, but the game is {}",
        policy.config.n_opponents,
        policy.config.obs_len,
        spec.teams
    );
    let nd = spec.teams.defenders;
    let schema = policy.schema().clone();
    let j = schema.len();
    let mut agent = PolicyAgent::new(policy, nd, device);
    let mask_row: Vec<f32> = schema
        .mask_of(&spec.oracle)
        .iter()
        .map(|&m| m as u8 as f32)
        .collect();
    let mut overrides = NodeOverrides::none(nd, j);
    for d in 0..nd {
        overrides.mask[d * j..(d + 1) * j].copy_from_slice(&mask_row);
    }
    let intervene = spec
        .oracle
        .iter()
        .any(|c| policy.config.concepts.contains(c));
    let mut wins = Vec::new();
    let mut by_strategy: BTreeMap<Strategy, (u64, u64)> = BTreeMap::new();
    let mut errors = ConceptErrors::default();
    let mut errors_by: BTreeMap<Strategy, ConceptErrors> = BTreeMap::new();
    let mut steps = 0u64;
    let mut full = vec![0.0; env.concept_len()];
    for ep in 0..spec.episodes {
        let seed = derive_seed(spec.seed, ep);
        let outcome = agent.play_episode(
            &mut env,
            seed,
            spec.sampling,
            // The oracle's values are the true concepts of this step, in the model's layout.
            |env| {
                intervene.then(|| {
                    for d in 0..nd {
                        env.write_concepts(d, &mut full);
                        schema.select(&full, &mut overrides.values[d * j..(d + 1) * j]);
                    }
                    overrides.clone()
                })
            },
            |env, step| {
                errors.add(&schema, &step.predicted, &step.oracle);
                errors_by.entry(env.strategy()).or_default().add(
                    &schema,
                    &step.predicted,
                    &step.oracle,
                );
            },
        );
        steps += env.steps() as u64;
        let win = outcome.defenders_win();
        wins.push(win);
        let e = by_strategy.entry(env.strategy()).or_default();
        e.0 += 1;
        e.1 += win as u64;
    }
    let won = wins.iter().filter(|&&w| w).count() as u64;
    Ok(EvalReport {
        episodes: spec.episodes,
        oracle: spec.oracle.clone(),
        win_rate: Proportion::wilson(won, spec.episodes),
        win_rate_by_strategy: by_strategy
            .into_iter()
            .map(|(s, (n, w))| (s, Proportion::wilson(w, n)))
            .collect(),
        mean_length: steps as f64 / spec.episodes.max(1) as f64,
        concept_errors: errors.means(),
        concept_errors_by_strategy: errors_by.into_iter().map(|(s, e)| (s, e.means())).collect(),
        wins,
    })
}
