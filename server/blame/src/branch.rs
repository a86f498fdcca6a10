//! Counterfactual branches of a recorded episode, many at once: each lane of one batched policy
//! resumes a branch from the snapshot at its first corrected step (the game, its streams, the
//! LSTM state, the action stream) and plays it to its end under its corrections, with the same
//! random streams as the original. One forward pass serves every lane each step.
//!
//! A branch stops early, with the original's outcome, once its corrections are over and it has
//! never left the original's states: the game, its streams and the action stream are then equal
//! to the original's (checked with [`Env::same_state`]), and so is the LSTM state (a function of
//! the observations since the snapshot), so the rest of the episode is the original's.
//!
//! Lanes are independent, but a batch of lanes may round the network's products differently from
//! one lane; [`replay`] runs a branch in one lane, as a replay from the start does, and is what a
//! reported result rests on (`search` re-checks every rescue with it).

use crate::correction::Correction;
use crate::episode::{scoped_oracle, Recording};
use burn::tensor::Device;
use intervene_policy::agent::{PolicyAgent, Sampling};
use intervene_policy::ConceptPolicy;
use intervene_sim::rng::Rng;
use intervene_sim::{Env, Outcome};
use serde::Serialize;

/// How a branch ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BranchOutcome {
    /// Why it ended.
    pub outcome: Outcome,
    /// Steps the policy acted at, the original's before the branch included.
    pub length: u32,
    /// The first step whose state (the bodies' poses and the tags) differs from the original's at
    /// that step; `None` when it never does.
    pub departs_at: Option<u32>,
}

impl BranchOutcome {
    /// Whether the defenders won it.
    pub fn won(&self) -> bool {
        self.outcome.defenders_win()
    }
}

/// A branch being played in one lane.
struct Lane<'c> {
    /// Index into the branches.
    branch: usize,
    corrections: &'c [Correction],
    /// The last step any of its corrections is in force at.
    last_corrected: u32,
    env: Env,
    rng: Rng,
    departs_at: Option<u32>,
}

/// Plays every branch (a set of corrections each) of `rec` to its end, `lanes` at a time, and
/// returns their outcomes in order. A branch starts at its earliest corrected step; one with no
/// corrections is the original episode.
pub fn run_branches(
    policy: &ConceptPolicy,
    rec: &Recording,
    branches: &[Vec<Correction>],
    lanes: usize,
    device: &Device,
) -> Vec<BranchOutcome> {
    let original = BranchOutcome {
        outcome: rec.outcome,
        length: rec.len(),
        departs_at: None,
    };
    let mut results: Vec<Option<BranchOutcome>> = vec![None; branches.len()];
    // Branches that start after the episode ended, or have no corrections, are the original.
    let mut queue: Vec<usize> = Vec::new();
    for (i, b) in branches.iter().enumerate() {
        match b.iter().map(|c| c.from_step).min() {
            Some(from) if from < rec.len() => queue.push(i),
            _ => results[i] = Some(original),
        }
    }
    if queue.is_empty() {
        return results.into_iter().map(Option::unwrap).collect();
    }
    let nd = rec.snapshots[0].env.teams().defenders;
    let schema = policy.schema().clone();
    let lanes = lanes.clamp(1, queue.len());
    let mut agent = PolicyAgent::new(policy, lanes * nd, device);
    let mut slots: Vec<Option<Lane>> = (0..lanes).map(|_| None).collect();
    // Idle lanes step a copy of the first state; their steps are ignored.
    let idle = rec.snapshots[0].env.clone();
    let mut rngs: Vec<Rng> = (0..lanes).map(|_| Rng::new(0)).collect();
    queue.reverse();
    loop {
        // Fill free lanes from the queue, restoring each one's recurrent state in one go.
        let mut restores = Vec::new();
        for (e, slot) in slots.iter_mut().enumerate() {
            if slot.is_some() {
                continue;
            }
            let Some(i) = queue.pop() else { break };
            let corrections = &branches[i][..];
            let from = corrections
                .iter()
                .map(|c| c.from_step)
                .min()
                .expect("not empty");
            let snap = &rec.snapshots[from as usize];
            restores.push((e, &snap.agent));
            rngs[e] = snap.rng.clone();
            *slot = Some(Lane {
                branch: i,
                corrections,
                last_corrected: corrections
                    .iter()
                    .map(|c| c.to_step)
                    .max()
                    .expect("not empty"),
                env: snap.env.clone(),
                rng: snap.rng.clone(),
                departs_at: None,
            });
        }
        agent.restore_lanes(&restores);
        if slots.iter().all(Option::is_none) {
            break;
        }
        let envs: Vec<&Env> = slots
            .iter()
            .map(|s| s.as_ref().map_or(&idle, |l| &l.env))
            .collect();
        let starts: Vec<bool> = envs.iter().map(|e| e.steps() == 0).collect();
        let in_force: Vec<(&[Correction], u32)> = slots
            .iter()
            .map(|s| {
                s.as_ref()
                    .map_or((&[][..], 0), |l| (l.corrections, l.env.steps()))
            })
            .collect();
        let oracle = scoped_oracle(&schema, nd, &in_force);
        for (e, slot) in slots.iter().enumerate() {
            if let Some(l) = slot {
                rngs[e] = l.rng.clone();
            }
        }
        let steps = agent.act_lanes(
            &envs,
            &starts,
            None,
            oracle.as_ref(),
            Sampling::Sample,
            &mut rngs,
        );
        for (e, step) in steps.iter().enumerate() {
            let Some(lane) = slots[e].as_mut() else {
                continue;
            };
            lane.rng = rngs[e].clone();
            let ended = lane.env.step(&step.actions);
            let t = lane.env.steps();
            if lane.departs_at.is_none()
                && rec.hashes.get(t as usize) != Some(&lane.env.state_hash())
            {
                lane.departs_at = Some(t);
            }
            let done = match ended {
                Some(outcome) => Some(BranchOutcome {
                    outcome,
                    length: t,
                    departs_at: lane.departs_at,
                }),
                None if lane.departs_at.is_none()
                    && t > lane.last_corrected
                    && (t as usize) < rec.snapshots.len()
                    && lane.env.same_state(&rec.snapshots[t as usize].env)
                    && lane.rng == rec.snapshots[t as usize].rng =>
                {
                    Some(original)
                }
                None => None,
            };
            if let Some(done) = done {
                results[lane.branch] = Some(done);
                slots[e] = None;
            }
        }
    }
    results
        .into_iter()
        .map(|r| r.expect("every branch ends"))
        .collect()
}

/// One branch in one lane: what replaying the episode from its start under `corrections` gives
/// (the steps before the first correction are the recording's own).
pub fn replay(
    policy: &ConceptPolicy,
    rec: &Recording,
    corrections: &[Correction],
    device: &Device,
) -> BranchOutcome {
    run_branches(policy, rec, &[corrections.to_vec()], 1, device)[0]
}
