//! Rewind, branch and blame: which concept error lost an episode.
//!
//! The paper (Section 6) shows that an expert who corrects a concept policy's mispredicted
//! concepts wins episodes back. This crate asks which correction: for a lost episode, it searches
//! the single corrective interventions (one defender, one concept group, set to the truth over a
//! window of steps) whose counterfactual replay, with the same random streams, wins.
//!
//! - [`correction`]: one correction, and its command-line form `DEFENDER:CONCEPT[.OPP]:FROM-TO`;
//! - [`episode`]: an episode played with a snapshot of every step (game, streams, LSTM state);
//! - [`branch`]: branches resumed from snapshots, many lanes per forward pass, pruned;
//! - [`search`]: the candidates, their ranking, the longest-lasting and the pairs;
//! - [`report`]: many episodes' blame, its rates with intervals, JSON and Markdown.

#![warn(missing_docs)]

pub mod branch;
pub mod correction;
pub mod episode;
pub mod report;
pub mod search;

pub use branch::{replay, run_branches, BranchOutcome};
pub use correction::{Correction, CorrectionError};
pub use episode::{play, scoped_oracle, Recording, Snapshot};
pub use report::{EpisodeReport, Report, Summary};
pub use search::{blame, candidates, Blame};

use burn::tensor::Device;
use intervene_policy::ConceptPolicy;
use intervene_sim::Env;

/// Why a model cannot be blamed.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BlameError {
    /// The model has no concept layer to correct.
    #[error("the model is `{variant}`, which has no concepts to correct; blame needs a hard or soft concept model")]
    NoConcepts {
        /// The model's variant.
        variant: String,
    },
    /// The model does not fit the game.
    #[error(
        "the model was built for {opponents} opponents, but the game has {attackers} attackers"
    )]
    Mismatch {
        /// Opponents the model observes.
        opponents: usize,
        /// Attackers in the game.
        attackers: usize,
    },
    /// A correction does not fit the model or the game.
    #[error(transparent)]
    Correction(#[from] CorrectionError),
}

/// Checks that `policy` can be blamed on `game`, and that `corrections` fit them.
pub fn check(
    policy: &ConceptPolicy,
    game: &Env,
    corrections: &[Correction],
) -> Result<(), BlameError> {
    if policy.schema().is_empty() {
        return Err(BlameError::NoConcepts {
            variant: policy.config.variant.clone(),
        });
    }
    let teams = game.teams();
    if policy.config.n_opponents != teams.attackers {
        return Err(BlameError::Mismatch {
            opponents: policy.config.n_opponents,
            attackers: teams.attackers,
        });
    }
    for c in corrections {
        c.check(policy.schema(), teams.defenders)?;
    }
    Ok(())
}

/// Plays and blames the episodes of `seeds` (each an episode's own seed) on copies of `game`.
pub fn blame_episodes(
    policy: &ConceptPolicy,
    game: &Env,
    seeds: &[u64],
    device: &Device,
    mut progress: impl FnMut(usize),
) -> Result<Vec<EpisodeReport>, BlameError> {
    check(policy, game, &[])?;
    Ok(seeds
        .iter()
        .enumerate()
        .map(|(k, &seed)| {
            let rec = play(policy, game, seed, &[], device);
            let found = blame(policy, &rec, device);
            progress(k);
            EpisodeReport::new(seed, rec.outcome, rec.len(), &found)
        })
        .collect())
}
