//! A training run's folder: its layout, owned here and nowhere else, and typed readers for what
//! [`crate::run::train`] writes into it.
//!
//! ```text
//! <run>/
//!   config.json      the TrainConfig
//!   metrics.jsonl    one MetricsLine per iteration
//!   latest/          policy (model.json, weights.bpk), optimizer.bpk, state.json
//!   latest.old/      the previous latest/, only while a save is between its two renames
//!   best/            the policy with the best selection win rate, and its eval.json
//!   curves.svg/.png  the learning curves
//!   done             written by `train` when the run reached its total steps
//! ```

use crate::config::TrainConfig;
use crate::metrics::{read_metrics, MetricsLine};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The selecting evaluation's file name inside `best/`.
pub const SELECTION_FILE: &str = "eval.json";

/// A run folder (it need not exist yet).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

/// The part of a checkpoint's `state.json` that readers outside training need.
#[derive(Clone, Debug, Deserialize)]
pub struct CheckpointProgress {
    /// Iterations trained (absent in hand-made checkpoints).
    #[serde(default)]
    pub iteration: u64,
    /// Samples trained (environment steps x defenders).
    pub global_step: u64,
}

/// `best/eval.json`: the evaluation that made `best/` the run's best checkpoint.
#[derive(Clone, Debug, Deserialize)]
pub struct SelectionEval {
    /// The iteration it was taken at.
    #[serde(default)]
    pub iteration: Option<u64>,
    /// The samples trained by then.
    #[serde(default)]
    pub global_step: Option<u64>,
    /// Its report; only the win rate is read back.
    pub report: SelectionReport,
}

/// The report part of [`SelectionEval`].
#[derive(Clone, Debug, Deserialize)]
pub struct SelectionReport {
    /// The win rate over the selection episodes.
    pub win_rate: SelectionRate,
}

/// The win rate of a [`SelectionReport`].
#[derive(Clone, Copy, Debug, Deserialize)]
pub struct SelectionRate {
    /// Wins over episodes.
    pub rate: f64,
}

impl RunDir {
    /// The run folder at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The folder itself.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// `config.json`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.json")
    }

    /// `metrics.jsonl`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }

    /// `latest/`.
    pub fn latest(&self) -> PathBuf {
        self.root.join("latest")
    }

    /// `latest.old/`.
    pub fn latest_old(&self) -> PathBuf {
        self.root.join("latest.old")
    }

    /// `latest.tmp/`, where a save is written before it is renamed into `latest/`.
    pub fn latest_tmp(&self) -> PathBuf {
        self.root.join("latest.tmp")
    }

    /// `best/`.
    pub fn best(&self) -> PathBuf {
        self.root.join("best")
    }

    /// `best/eval.json`, the evaluation that made `best/` the best checkpoint.
    pub fn selection_path(&self) -> PathBuf {
        self.best().join(SELECTION_FILE)
    }

    /// The `done` marker.
    pub fn done_path(&self) -> PathBuf {
        self.root.join("done")
    }

    /// The learning curves' path without its extension (`curves`).
    pub fn curves_stem(&self) -> PathBuf {
        self.root.join("curves")
    }

    /// Whether training reached its total steps.
    pub fn is_done(&self) -> bool {
        self.done_path().exists()
    }

    /// Marks the run finished.
    pub fn mark_done(&self) -> Result<()> {
        std::fs::write(self.done_path(), "")
            .with_context(|| format!("writing {}", self.done_path().display()))
    }

    /// Takes the mark back (a finished run resumed to a larger total).
    pub fn clear_done(&self) -> Result<()> {
        match std::fs::remove_file(self.done_path()) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(e).with_context(|| format!("removing {}", self.done_path().display()))
            }
            _ => Ok(()),
        }
    }

    /// The checkpoint to resume from: `latest/`, or `latest.old/` where a save was cut off
    /// between its two renames; `None` without a `state.json` in either.
    pub fn checkpoint(&self) -> Option<PathBuf> {
        [self.latest(), self.latest_old()]
            .into_iter()
            .find(|p| p.join("state.json").exists())
    }

    /// Whether the run holds a checkpoint (or at least a `latest/`, as a copied run may).
    pub fn has_checkpoint(&self) -> bool {
        self.latest().exists() || self.checkpoint().is_some()
    }

    /// Whether the run has a checkpoint but is not done: it is still training, or was stopped.
    pub fn is_training(&self) -> bool {
        self.has_checkpoint() && !self.is_done()
    }

    /// How far the latest checkpoint has trained.
    pub fn progress(&self) -> Result<CheckpointProgress> {
        let dir = self.checkpoint().with_context(|| {
            format!(
                "{} holds no checkpoint (no latest/state.json)",
                self.root.display()
            )
        })?;
        let path = dir.join("state.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// The run's `config.json`.
    pub fn read_config(&self) -> Result<TrainConfig> {
        let path = self.config_path();
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// The run's `metrics.jsonl` ([`read_metrics`]); `None` where there is none.
    pub fn read_metrics(&self) -> Result<Option<Vec<MetricsLine>>> {
        let path = self.metrics_path();
        if !path.exists() {
            return Ok(None);
        }
        read_metrics(&path).map(Some)
    }

    /// `best/eval.json`; `None` where the run has none, an error where it does not parse.
    pub fn read_selection(&self) -> Result<Option<SelectionEval>> {
        let path = self.selection_path();
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .map(Some)
            .with_context(|| format!("parsing {}", path.display()))
    }

    /// The policy to evaluate or serve: the folder itself where it is a bare checkpoint, else
    /// `best/`, else `latest/`.
    pub fn policy_dir(&self) -> Result<PathBuf> {
        for candidate in [self.root.clone(), self.best(), self.latest()] {
            if candidate.join("model.json").exists() {
                return Ok(candidate);
            }
        }
        bail!(
            "{} is not a checkpoint (no model.json in it, nor in its best/ or latest/)",
            self.root.display()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> RunDir {
        let root =
            std::env::temp_dir().join(format!("intervene-rundir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        RunDir::new(root)
    }

    #[test]
    fn a_save_cut_off_between_its_renames_still_resumes() {
        let run = scratch("cut");
        assert!(run.checkpoint().is_none());
        assert!(run.progress().is_err());
        std::fs::create_dir_all(run.latest_old()).unwrap();
        std::fs::write(
            run.latest_old().join("state.json"),
            r#"{"iteration": 4, "global_step": 42}"#,
        )
        .unwrap();
        assert_eq!(run.checkpoint(), Some(run.latest_old()));
        assert_eq!(run.progress().unwrap().global_step, 42);
        std::fs::create_dir_all(run.latest()).unwrap();
        std::fs::write(
            run.latest().join("state.json"),
            r#"{"iteration": 5, "global_step": 43}"#,
        )
        .unwrap();
        assert_eq!(run.progress().unwrap().global_step, 43, "latest/ wins");
        assert!(run.is_training());
        run.mark_done().unwrap();
        assert!(run.is_done() && !run.is_training());
        run.clear_done().unwrap();
        run.clear_done().unwrap();
        assert!(!run.is_done());
        let _ = std::fs::remove_dir_all(run.path());
    }

    #[test]
    fn a_selection_file_that_does_not_parse_is_an_error_not_a_missing_score() {
        let run = scratch("selection");
        assert!(run.read_selection().unwrap().is_none());
        std::fs::create_dir_all(run.best()).unwrap();
        std::fs::write(
            run.best().join("eval.json"),
            r#"{"report": {"win_rate": {"rate": 0.93}}}"#,
        )
        .unwrap();
        let s = run.read_selection().unwrap().unwrap();
        assert_eq!(s.report.win_rate.rate, 0.93);
        std::fs::write(run.best().join("eval.json"), r#"{"report": {"win": 1}}"#).unwrap();
        let err = format!("{:#}", run.read_selection().unwrap_err());
        assert!(
            err.contains("eval.json") && err.contains("win_rate"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(run.path());
    }

    #[test]
    fn the_policy_is_the_bare_checkpoint_then_best_then_latest() {
        let run = scratch("policy");
        let err = run.policy_dir().unwrap_err().to_string();
        assert!(err.contains("is not a checkpoint"), "{err}");
        std::fs::create_dir_all(run.latest()).unwrap();
        std::fs::write(run.latest().join("model.json"), "{}").unwrap();
        assert_eq!(run.policy_dir().unwrap(), run.latest());
        std::fs::create_dir_all(run.best()).unwrap();
        std::fs::write(run.best().join("model.json"), "{}").unwrap();
        assert_eq!(run.policy_dir().unwrap(), run.best());
        std::fs::write(run.path().join("model.json"), "{}").unwrap();
        assert_eq!(run.policy_dir().unwrap(), run.path());
        let _ = std::fs::remove_dir_all(run.path());
    }
}
