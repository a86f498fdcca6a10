//! Evaluation of a policy (paper Section 6, appendix C): over N episodes with fixed seeds, the
//! win rate with its 95% interval, the intervened win rate (by default the paper's oracle, which
//! sets a chosen concept group to the truth where it is mispredicted; `overwrite` sets it at
//! every step), and the concept errors (1 - accuracy for Range, Strategy, Target; MSE for
//! Orientation, Position; tagged agents' constants left out), all split by attacker strategy.

use intervene_policy::agent::{play_episodes, Budget, Oracle, Sampling};
use intervene_policy::loss::ConceptErrors;
use intervene_policy::suggest::MissRates;
use intervene_policy::ConceptPolicy;
use intervene_sim::rng::derive_seed;
use intervene_sim::{Concept, Env, GameConfig, OracleMode, Strategy, StrategyChoice, Teams};
use intervene_stats::Proportion;
use serde::Serialize;
use std::collections::BTreeMap;

/// Episodes played at once, one batched forward pass for all their defenders per step.
pub const EVAL_LANES: usize = 32;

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
    /// How the oracle intervenes (default: the paper's corrective protocol).
    pub oracle_mode: OracleMode,
    /// Sampled or greedy actions.
    pub sampling: Sampling,
    /// At most this many oracle groups per defender and step (none: every watched group).
    pub budget: Option<Budget>,
}

impl EvalSpec {
    /// `episodes` episodes of `game` from `seed`: sampled attackers and actions, no oracle (its
    /// mode the paper's corrective one), no budget; change the rest with struct update syntax.
    pub fn new(game: GameConfig, teams: Teams, episodes: u64, seed: u64) -> Self {
        Self {
            game,
            teams,
            strategy: StrategyChoice::Sampled,
            episodes,
            seed,
            oracle: Vec::new(),
            oracle_mode: OracleMode::Corrective,
            sampling: Sampling::Sample,
            budget: None,
        }
    }
}

/// Results of one evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Episodes played.
    pub episodes: u64,
    /// Concepts set by the oracle.
    pub oracle: Vec<Concept>,
    /// How the oracle intervened.
    pub oracle_mode: OracleMode,
    /// Fraction of concept groups (of the oracle's concepts, over defender steps) the oracle
    /// replaced; 0 without an oracle.
    pub oracle_rate: f64,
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
    /// Per concept, the fraction of its groups (over defender steps where the truth is
    /// informative) that the corrective oracle would count as mispredicted: the argmax differs,
    /// or a continuous value is off by more than [`OracleTolerance`].
    pub miss_rates: BTreeMap<Concept, f64>,
    /// Whether each episode was won, in seed order (for paired tests).
    pub wins: Vec<bool>,
}

/// Plays `spec.episodes` episodes with `policy` on the defenders.
pub fn evaluate(
    policy: &ConceptPolicy,
    spec: &EvalSpec,
    device: &burn::tensor::Device,
) -> anyhow::Result<EvalReport> {
    let env = Env::new(spec.game.clone(), spec.teams, spec.strategy)?;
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
    let mut oracle = Oracle::new(&spec.oracle, spec.oracle_mode);
    oracle.budget = spec.budget.clone();
    let mut misses = MissRates::default();
    let intervene = oracle.acts_on(&schema);
    // The first node of every group the oracle watches: forced there means the group was replaced.
    let watched: Vec<usize> = schema
        .groups
        .iter()
        .filter(|g| spec.oracle.contains(&g.concept))
        .map(|g| g.offset)
        .collect();
    let (mut replaced, mut watched_total) = (0u64, 0u64);
    let mut wins = Vec::new();
    let mut by_strategy: BTreeMap<Strategy, (u64, u64)> = BTreeMap::new();
    let mut errors = ConceptErrors::default();
    let mut errors_by: BTreeMap<Strategy, ConceptErrors> = BTreeMap::new();
    let seeds: Vec<u64> = (0..spec.episodes)
        .map(|k| derive_seed(spec.seed, k))
        .collect();
    let mut strategy_of = vec![Strategy::Left; seeds.len()];
    let mut steps = 0u64;
    let outcomes = play_episodes(
        policy,
        &env,
        EVAL_LANES,
        &seeds,
        spec.sampling,
        intervene.then_some(&oracle),
        None,
        device,
        |k, env, step| {
            steps += 1;
            strategy_of[k] = env.strategy();
            errors.add(&schema, &step.predicted, &step.oracle, &step.valid);
            errors_by.entry(env.strategy()).or_default().add(
                &schema,
                &step.predicted,
                &step.oracle,
                &step.valid,
            );
            misses.add(&schema, &step.predicted, &step.oracle, &step.valid);
            if intervene {
                for d in 0..nd {
                    replaced += watched
                        .iter()
                        .filter(|&&o| step.forced[d * j + o] != 0.0)
                        .count() as u64;
                }
                watched_total += (nd * watched.len()) as u64;
            }
        },
    );
    for (outcome, strategy) in outcomes.iter().zip(&strategy_of) {
        let win = outcome.defenders_win();
        wins.push(win);
        let e = by_strategy.entry(*strategy).or_default();
        e.0 += 1;
        e.1 += win as u64;
    }
    let won = wins.iter().filter(|&&w| w).count() as u64;
    Ok(EvalReport {
        episodes: spec.episodes,
        oracle: spec.oracle.clone(),
        oracle_mode: spec.oracle_mode,
        oracle_rate: replaced as f64 / watched_total.max(1) as f64,
        win_rate: Proportion::wilson(won, spec.episodes),
        win_rate_by_strategy: by_strategy
            .into_iter()
            .map(|(s, (n, w))| (s, Proportion::wilson(w, n)))
            .collect(),
        mean_length: steps as f64 / spec.episodes.max(1) as f64,
        concept_errors: errors.means(),
        concept_errors_by_strategy: errors_by.into_iter().map(|(s, e)| (s, e.means())).collect(),
        miss_rates: misses.rates(),
        wins,
    })
}
