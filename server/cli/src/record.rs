//! The JSON-lines step record written by `intervene rollout --steps`: one object per step
//! (step 0 is the spawn), everything a script needs to replay or analyse the episode.

use intervene_sim::Named;
use intervene_sim::{Action, Body, Env, RewardTerms, TagEvent};
use serde::Serialize;

/// One line of the file.
#[derive(Serialize)]
pub struct StepRecord<'a> {
    /// Episode number within the run.
    pub episode: u64,
    /// The episode's seed (reproduces it with `Env::reset`).
    pub seed: u64,
    /// Step number; 0 is the state after reset.
    pub step: u32,
    /// The attackers' strategy.
    pub strategy: &'static str,
    /// Every agent, defenders first.
    pub agents: Vec<AgentRecord>,
    /// Per defender: its concepts in the full layout and by name.
    pub concepts: Vec<ConceptRecord<'a>>,
    /// Per defender: the last step's reward terms and their total.
    pub rewards: Vec<RewardRecord>,
    /// How the episode ended, on its last step.
    pub outcome: Option<&'static str>,
    /// Whether the defenders won, on the last step.
    pub defenders_win: Option<bool>,
}

/// One agent in a step.
#[derive(Serialize)]
pub struct AgentRecord {
    /// `defender` or `attacker`.
    pub team: &'static str,
    /// Index within its team.
    pub index: usize,
    /// The body.
    #[serde(flatten)]
    pub body: Body,
    /// The action chosen this step.
    pub chosen: Action,
    /// The action executed this step (after latency).
    pub executed: Action,
    /// What its tag did.
    pub tag: TagEvent,
}

/// One defender's concepts.
#[derive(Serialize)]
pub struct ConceptRecord<'a> {
    /// Full layout (`ConceptSchema::full`), 5n + 3 nodes.
    pub nodes: Vec<f32>,
    /// Per opponent: taggable now.
    pub range: &'a [bool],
    /// Strategy name.
    pub strategy: &'static str,
    /// Target opponent, 0-based.
    pub target: usize,
    /// Per opponent: bearing, radians.
    pub orientation: &'a [f32],
    /// Per opponent: scaled distance.
    pub position: &'a [f32],
}

/// One defender's reward.
#[derive(Serialize)]
pub struct RewardRecord {
    /// Each term.
    #[serde(flatten)]
    pub terms: RewardTerms,
    /// Their sum.
    pub total: f32,
}

impl<'a> StepRecord<'a> {
    /// The record of the env's current step.
    pub fn of(env: &'a Env, episode: u64) -> Self {
        let nd = env.teams().defenders;
        let agents = env
            .bodies()
            .iter()
            .enumerate()
            .map(|(i, b)| AgentRecord {
                team: if i < nd { "defender" } else { "attacker" },
                index: if i < nd { i } else { i - nd },
                body: *b,
                chosen: env.chosen_actions()[i],
                executed: env.executed_actions()[i],
                tag: env.tag_events()[i],
            })
            .collect();
        let concepts = (0..nd)
            .map(|d| {
                let c = env.concepts(d);
                let mut nodes = vec![0.0; env.concept_len()];
                c.write_full(&mut nodes);
                ConceptRecord {
                    nodes,
                    range: c.in_range,
                    strategy: c.strategy.name(),
                    target: c.target,
                    orientation: c.bearing,
                    position: c.position,
                }
            })
            .collect();
        let rewards = env
            .rewards()
            .iter()
            .map(|t| RewardRecord {
                terms: *t,
                total: t.total(),
            })
            .collect();
        Self {
            episode,
            seed: env.seed(),
            step: env.steps(),
            strategy: env.strategy().name(),
            agents,
            concepts,
            rewards,
            outcome: env.outcome().map(|o| o.name()),
            defenders_win: env.outcome().map(|o| o.defenders_win()),
        }
    }
}
