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

/// Reads `metrics.jsonl`. A torn last line, from a crash, is skipped (a resumed run rewrites the
/// file, so none stays mid-file); any other line that does not parse is an error naming it.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsLine>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .collect();
    let mut out = Vec::with_capacity(lines.len());
    for (k, &(number, line)) in lines.iter().enumerate() {
        match serde_json::from_str(line) {
            Ok(m) => out.push(m),
            Err(_) if k + 1 == lines.len() => {}
            Err(e) => anyhow::bail!(
                "{} line {}: not a metrics line: {e}",
                path.display(),
                number + 1
            ),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn written(name: &str, text: &str) -> std::path::PathBuf {
        let path = std::env::temp_dir().join(format!(
            "intervene-metrics-{name}-{}.jsonl",
            std::process::id()
        ));
        std::fs::write(&path, text).unwrap();
        path
    }

    fn line(iteration: u64) -> String {
        let m = MetricsLine {
            metrics: IterationMetrics {
                iteration,
                ..Default::default()
            },
            eval_win_rate: None,
        };
        serde_json::to_string(&m).unwrap()
    }

    #[test]
    fn a_torn_last_line_is_skipped() {
        let path = written("torn", &format!("{}\n{}\n{{\"iter", line(1), line(2)));
        let lines = read_metrics(&path).unwrap();
        assert_eq!(
            lines
                .iter()
                .map(|l| l.metrics.iteration)
                .collect::<Vec<_>>(),
            [1, 2]
        );
    }

    #[test]
    fn a_bad_line_mid_file_is_an_error_naming_it() {
        let path = written("bad", &format!("{}\ngarbage\n{}\n", line(1), line(3)));
        let err = read_metrics(&path).unwrap_err().to_string();
        assert!(err.contains("line 2: not a metrics line"), "{err}");
    }
}
