//! Blame over many episodes of one checkpoint: each episode's rescuing corrections, and how often
//! one correction rescues a lost episode, by concept, by defender and by when in the episode it
//! starts, with 95% Wilson intervals. The episodes are the trials here, so the figures describe
//! this checkpoint, not the model its seed stands for (compare models over seeds).

use crate::branch::BranchOutcome;
use crate::correction::Correction;
use crate::search::{Blame, Tried};
use intervene_sim::{Concept, Named, Outcome};
use intervene_stats::Proportion;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// One correction as the report gives it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CorrectionReport {
    /// The defender (0-based).
    pub defender: usize,
    /// The concept.
    pub concept: Concept,
    /// The opponent of a per-opponent group; absent for Strategy and Target.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub opponent: Option<usize>,
    /// First corrected step.
    pub from_step: u32,
    /// Last corrected step (inclusive).
    pub to_step: u32,
    /// The argument of `intervene replay --correct` that plays it.
    pub correct: String,
}

impl From<&Correction> for CorrectionReport {
    fn from(c: &Correction) -> Self {
        Self {
            defender: c.defender,
            concept: c.concept,
            opponent: c.opponent,
            from_step: c.from_step,
            to_step: c.to_step,
            correct: c.to_string(),
        }
    }
}

/// A single correction and its branch's end.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SingleReport {
    /// The correction.
    #[serde(flatten)]
    pub correction: CorrectionReport,
    /// How the branch ended.
    pub outcome: Outcome,
    /// Its length in steps.
    pub length: u32,
    /// The first step whose state differs from the original's.
    pub departs_at: Option<u32>,
}

/// A set of corrections and its branch's end.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SetReport {
    /// The corrections.
    pub corrections: Vec<CorrectionReport>,
    /// How the branch ended.
    pub outcome: Outcome,
    /// Its length in steps.
    pub length: u32,
    /// The first step whose state differs from the original's.
    pub departs_at: Option<u32>,
}

fn single(t: &Tried) -> SingleReport {
    let BranchOutcome {
        outcome,
        length,
        departs_at,
    } = t.result;
    SingleReport {
        correction: (&t.corrections[0]).into(),
        outcome,
        length,
        departs_at,
    }
}

fn set(t: &Tried) -> SetReport {
    SetReport {
        corrections: t.corrections.iter().map(Into::into).collect(),
        outcome: t.result.outcome,
        length: t.result.length,
        departs_at: t.result.departs_at,
    }
}

/// One episode's blame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeReport {
    /// The episode's own seed (`intervene replay --episode-seed`).
    pub seed: u64,
    /// How it ended without corrections.
    pub outcome: Outcome,
    /// Its length in steps.
    pub length: u32,
    /// Every single correction that turns its loss into a win, earliest first, then shortest.
    pub corrections: Vec<SingleReport>,
    /// Where none does: the correction that keeps the fort safe longest.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub longest: Option<SingleReport>,
    /// Where none does: the first rescuing pair, or else the longest-lasting one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_pair: Option<SetReport>,
    /// Branches played.
    pub candidates: usize,
}

impl EpisodeReport {
    /// The report of one episode's blame.
    pub fn new(seed: u64, outcome: Outcome, length: u32, blame: &Blame) -> Self {
        Self {
            seed,
            outcome,
            length,
            corrections: blame.rescues.iter().map(single).collect(),
            longest: blame.longest.as_ref().map(single),
            best_pair: blame.best_pair.as_ref().map(set),
            candidates: blame.candidates,
        }
    }

    /// Whether it was lost.
    pub fn lost(&self) -> bool {
        !self.outcome.defenders_win()
    }
}

/// How often one correction rescues a lost episode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Episodes blamed.
    pub episodes: usize,
    /// Of them, lost.
    pub lost: usize,
    /// Lost episodes that one correction rescues.
    pub rescued: Proportion,
    /// Per concept: lost episodes that a correction of it rescues.
    pub by_concept: BTreeMap<Concept, Proportion>,
    /// Per defender: lost episodes that a correction of its concepts rescues.
    pub by_defender: Vec<Proportion>,
    /// Lost episodes whose earliest rescue starts in the first, second and last third of the
    /// episode.
    pub by_time: [Proportion; 3],
    /// Lost episodes no single correction rescues that a pair does.
    pub pair_rescued: Proportion,
}

/// Names of [`Summary::by_time`]'s thirds.
pub const THIRDS: [&str; 3] = ["first third", "middle third", "last third"];

impl Summary {
    /// The summary of `episodes` for a model with `concepts` playing `defenders` defenders.
    pub fn new(episodes: &[EpisodeReport], concepts: &[Concept], defenders: usize) -> Self {
        let lost: Vec<&EpisodeReport> = episodes.iter().filter(|e| e.lost()).collect();
        let n = lost.len() as u64;
        let count = |f: &dyn Fn(&EpisodeReport) -> bool| {
            Proportion::wilson(lost.iter().filter(|e| f(e)).count() as u64, n)
        };
        let third = |e: &EpisodeReport| {
            e.corrections
                .first()
                .map(|c| (c.correction.from_step as usize * 3 / e.length.max(1) as usize).min(2))
        };
        let unrescued: Vec<&&EpisodeReport> =
            lost.iter().filter(|e| e.corrections.is_empty()).collect();
        Self {
            episodes: episodes.len(),
            lost: lost.len(),
            rescued: count(&|e| !e.corrections.is_empty()),
            by_concept: concepts
                .iter()
                .map(|&c| {
                    (
                        c,
                        count(&|e| e.corrections.iter().any(|r| r.correction.concept == c)),
                    )
                })
                .collect(),
            by_defender: (0..defenders)
                .map(|d| count(&|e| e.corrections.iter().any(|r| r.correction.defender == d)))
                .collect(),
            by_time: [0, 1, 2].map(|k| count(&|e| third(e) == Some(k))),
            pair_rescued: Proportion::wilson(
                unrescued
                    .iter()
                    .filter(|e| {
                        e.best_pair
                            .as_ref()
                            .is_some_and(|p| p.outcome.defenders_win())
                    })
                    .count() as u64,
                unrescued.len() as u64,
            ),
        }
    }
}

/// `intervene blame`'s output.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    /// The checkpoint blamed.
    pub checkpoint: String,
    /// The game profile.
    pub profile: String,
    /// The seed of the episode seeds (episode k's is `derive_seed(seed, k)`, as `eval`'s).
    pub seed: u64,
    /// Every episode, in seed order.
    pub episodes: Vec<EpisodeReport>,
    /// The rates over the lost ones.
    pub summary: Summary,
}

fn pct(p: &Proportion) -> String {
    format!(
        "{}/{} = {:.0}% [{:.0}, {:.0}]",
        p.successes,
        p.trials,
        100.0 * p.rate,
        100.0 * p.low,
        100.0 * p.high
    )
}

impl Report {
    /// The report in Markdown: the summary's tables, then each lost episode's earliest rescue.
    pub fn markdown(&self) -> String {
        let s = &self.summary;
        let mut md = String::new();
        let _ = writeln!(
            md,
            "# Blame: `{}` on `{}`\n\n{} episodes (seed {}), {} lost. A rescue is one \
             defender's concept group set to the truth where it is mispredicted, over a window \
             of steps, that turns the loss into a win when the episode is replayed with the same \
             random streams. Rates are over the lost episodes, with 95% Wilson intervals; they \
             describe this checkpoint (its episodes are the trials), not a model over seeds.\n",
            self.checkpoint, self.profile, s.episodes, self.seed, s.lost
        );
        let _ = writeln!(
            md,
            "| lost episodes rescued by | rate [95% CI] |\n|---|---|"
        );
        let _ = writeln!(md, "| one correction | {} |", pct(&s.rescued));
        for (c, p) in &s.by_concept {
            let _ = writeln!(md, "| a correction of {} | {} |", c.name(), pct(p));
        }
        for (d, p) in s.by_defender.iter().enumerate() {
            let _ = writeln!(md, "| a correction of defender {d} | {} |", pct(p));
        }
        for (name, p) in THIRDS.iter().zip(&s.by_time) {
            let _ = writeln!(md, "| an earliest rescue in the {name} | {} |", pct(p));
        }
        let _ = writeln!(
            md,
            "| a pair, where no single one does | {} |\n",
            pct(&s.pair_rescued)
        );
        let _ = writeln!(
            md,
            "| episode seed | length | rescues | earliest rescue (`replay --correct`) | departs at |\n|---|---|---|---|---|"
        );
        for e in self.episodes.iter().filter(|e| e.lost()) {
            let (first, departs) = match (e.corrections.first(), &e.best_pair) {
                (Some(c), _) => (
                    format!("`{}`", c.correction.correct),
                    c.departs_at.map_or("-".into(), |t| t.to_string()),
                ),
                (None, Some(p)) if p.outcome.defenders_win() => (
                    format!(
                        "none single; pair `{}`",
                        p.corrections
                            .iter()
                            .map(|c| c.correct.as_str())
                            .collect::<Vec<_>>()
                            .join(" ")
                    ),
                    p.departs_at.map_or("-".into(), |t| t.to_string()),
                ),
                (None, _) => (
                    match &e.longest {
                        Some(l) if l.length > e.length => format!(
                            "none; longest `{}` (lost at step {})",
                            l.correction.correct, l.length
                        ),
                        Some(_) => "none; none lasts longer".into(),
                        None => "none".into(),
                    },
                    "-".into(),
                ),
            };
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} |",
                e.seed,
                e.length,
                e.corrections.len(),
                first,
                departs
            );
        }
        md
    }
}
