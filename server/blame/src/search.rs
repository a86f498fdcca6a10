//! Blame: which single corrective intervention would have turned a lost episode into a win.
//!
//! The candidates are one defender's concept group set to the truth over a window: a window
//! starts where a run of the group's mispredicted steps starts (elsewhere the corrective oracle
//! changes nothing), and its length doubles, 1, 2, 4, ... steps, up to the episode's last step.
//! They run as batched branches ([`crate::branch::run_branches`]); every rescue found is then
//! replayed in one lane, as `intervene replay` plays it, and only those that win there are
//! reported, earliest first, then shortest. Where none rescues, the search reports the
//! correction that keeps the fort safe longest, and tries the pairs among the best few.

use crate::branch::{replay, run_branches, BranchOutcome};
use crate::correction::Correction;
use crate::episode::Recording;
use burn::tensor::Device;
use intervene_policy::ConceptPolicy;
use serde::Serialize;
use std::collections::BTreeSet;

/// Lanes of the batched policy the search plays its branches on.
pub const SEARCH_LANES: usize = 64;

/// How many of the best single corrections (distinct groups) the pair search combines.
pub const PAIR_POOL: usize = 8;

/// A set of corrections and how its branch ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Tried {
    /// The corrections (one, or two for a pair).
    pub corrections: Vec<Correction>,
    /// How the branch ended, replayed in one lane.
    pub result: BranchOutcome,
}

/// What blame found for one episode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Blame {
    /// Every single correction that turns the loss into a win, earliest first, then shortest
    /// window (then defender and group order); empty for an episode that was won.
    pub rescues: Vec<Tried>,
    /// Where no single correction rescues: the one whose branch keeps the fort safe longest
    /// (latest loss; earliest, then shortest, on ties).
    pub longest: Option<Tried>,
    /// Where no single correction rescues: the first pair (in the same order) among the
    /// [`PAIR_POOL`] longest-lasting singles' groups that rescues, or else the pair that lasts
    /// longest.
    pub best_pair: Option<Tried>,
    /// Candidates played (singles and pairs).
    pub candidates: usize,
}

/// The search's candidates for `rec`: per defender and group, each start of a run of
/// mispredicted steps, with windows of 1, 2, 4, ... steps up to the last step.
pub fn candidates(rec: &Recording, policy: &ConceptPolicy) -> Vec<Correction> {
    let schema = policy.schema();
    let groups = schema.groups.len();
    let nd = rec.snapshots[0].env.teams().defenders;
    let last = rec.len() - 1;
    let mut out = BTreeSet::new();
    for d in 0..nd {
        for (gi, g) in schema.groups.iter().enumerate() {
            let missed = |t: usize| rec.missed[t][d * groups + gi];
            for t in 0..rec.len() as usize {
                if !missed(t) || (t > 0 && missed(t - 1)) {
                    continue;
                }
                let from = t as u32;
                let mut w = 1u32;
                loop {
                    let to = (from + w - 1).min(last);
                    out.insert((
                        from,
                        to - from,
                        d,
                        gi,
                        Correction {
                            defender: d,
                            concept: g.concept,
                            opponent: g.opponent,
                            from_step: from,
                            to_step: to,
                        },
                    ));
                    if to == last {
                        break;
                    }
                    w *= 2;
                }
            }
        }
    }
    // Ordered by start, window, defender, group: the report's order.
    out.into_iter().map(|(.., c)| c).collect()
}

/// Searches the corrections that would have won the episode `rec` (an original recording).
/// Nothing to search when it was won.
pub fn blame(policy: &ConceptPolicy, rec: &Recording, device: &Device) -> Blame {
    let mut found = Blame {
        rescues: Vec::new(),
        longest: None,
        best_pair: None,
        candidates: 0,
    };
    if rec.won() {
        return found;
    }
    let singles = candidates(rec, policy);
    found.candidates = singles.len();
    let branches: Vec<Vec<Correction>> = singles.iter().map(|c| vec![*c]).collect();
    let batched = run_branches(policy, rec, &branches, SEARCH_LANES, device);
    // A batch may round differently from one lane: every rescue is confirmed in one lane, and the
    // longest-lasting losses are re-measured there.
    for (c, b) in singles.iter().zip(&batched) {
        if b.won() {
            let result = replay(policy, rec, std::slice::from_ref(c), device);
            if result.won() {
                found.rescues.push(Tried {
                    corrections: vec![*c],
                    result,
                });
            }
        }
    }
    if !found.rescues.is_empty() {
        return found;
    }
    // The longest-lasting losses, one per defender and group, longest first (stable: earliest,
    // then shortest, among equals).
    let mut by_length: Vec<(usize, &Correction)> =
        (0..singles.len()).map(|i| (i, &singles[i])).collect();
    by_length.sort_by_key(|&(i, _)| std::cmp::Reverse(batched[i].length));
    let mut pool: Vec<Tried> = Vec::new();
    let mut seen = BTreeSet::new();
    for (_, c) in by_length {
        if seen.insert((c.defender, c.concept, c.opponent)) {
            pool.push(Tried {
                corrections: vec![*c],
                result: replay(policy, rec, std::slice::from_ref(c), device),
            });
            if pool.len() == PAIR_POOL {
                break;
            }
        }
    }
    found.longest = pool
        .iter()
        .max_by_key(|t| {
            let c = t.corrections[0];
            (
                t.result.length,
                std::cmp::Reverse((c.from_step, c.window())),
            )
        })
        .cloned();
    let mut pairs = Vec::new();
    for (a, x) in pool.iter().enumerate() {
        for y in &pool[a + 1..] {
            let mut both = vec![x.corrections[0], y.corrections[0]];
            both.sort_by_key(|c| (c.from_step, c.window(), c.defender));
            pairs.push(both);
        }
    }
    found.candidates += pairs.len();
    let batched_pairs = run_branches(policy, rec, &pairs, SEARCH_LANES, device);
    let mut order: Vec<usize> = (0..pairs.len()).collect();
    let key = |p: &Vec<Correction>| (p[0].from_step, p[0].window() + p[1].window());
    order.sort_by_key(|&i| key(&pairs[i]));
    for &i in &order {
        if batched_pairs[i].won() {
            let result = replay(policy, rec, &pairs[i], device);
            if result.won() {
                found.best_pair = Some(Tried {
                    corrections: pairs[i].clone(),
                    result,
                });
                return found;
            }
        }
    }
    found.best_pair = order
        .iter()
        .max_by_key(|&&i| (batched_pairs[i].length, std::cmp::Reverse(key(&pairs[i]))))
        .map(|&i| Tried {
            corrections: pairs[i].clone(),
            result: replay(policy, rec, &pairs[i], device),
        });
    found
}
