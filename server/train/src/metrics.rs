//! What a training run reports: one [`IterationMetrics`] per iteration, as a [`MetricsLine`] of
//! `metrics.jsonl` (with the evaluation win rate where the iteration evaluated), and reading them
//! back. The trainer writes them (`ppo`, `run`); the learning curves (`plot`) and the study read
//! them.

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One iteration's figures, under CleanRL's names where CleanRL has one.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iterations done.
    pub iteration: u64,
    /// Samples trained on so far (environment steps x defenders).
    pub global_step: u64,
    /// Environment steps so far, as the paper's RLlib counts steps (one step of one game, all its
    /// defenders together); lines written before the field read 0.
    #[serde(default)]
    pub env_steps: u64,
    /// Mean return (per defender) of the episodes that ended this iteration.
    pub episodic_return: Option<f64>,
    /// Defender win rate of the episodes that ended this iteration.
    pub win_rate: Option<f64>,
    /// Episodes that ended this iteration.
    pub episodes: u64,
    /// Mean length of those episodes.
    pub episodic_length: Option<f64>,
    /// Mean clipped-surrogate loss.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean concept loss.
    pub concept_loss: f64,
    /// k3 estimate of KL(old || new).
    pub approx_kl: f64,
    /// -log ratio estimate of KL.
    pub old_approx_kl: f64,
    /// Fraction of samples whose ratio was clipped.
    pub clipfrac: f64,
    /// Explained variance of the value predictions (raw units).
    pub explained_variance: f64,
    /// Mean importance ratio of the first minibatch (rollout in inference mode vs loss in training mode).
    pub ratio_start: f64,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Entropy coefficient used (CleanRL's `ent_coef`).
    #[serde(alias = "entropy_coef")]
    pub ent_coef: f64,
    /// Concept errors of the rollout's predictions (1 - accuracy, or MSE), by concept name.
    pub concept_errors: BTreeMap<String, f64>,
    /// Samples per second over the iteration.
    pub sps: f64,
    /// Seconds spent in the rollout.
    pub rollout_seconds: f64,
    /// Seconds spent in the update.
    pub update_seconds: f64,
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MetricsLine {
    /// The iteration's figures.
    #[serde(flatten)]
    pub metrics: IterationMetrics,
    /// Evaluation win rate, on the iterations that evaluated.
    #[serde(default)]
    pub eval_win_rate: Option<f64>,
}

/// Reads `metrics.jsonl` (a torn last line, from a crash, is skipped).
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsLine>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}
