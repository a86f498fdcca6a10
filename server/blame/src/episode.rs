//! One episode played by the policy, with a snapshot of every step: all that resuming exactly
//! there needs (the game with its three seeded streams, the defenders' LSTM state, the
//! action-sampling stream), the state hash a branch is compared with, and which concept groups
//! the model mispredicted. The same loop replays an episode under corrections, so that a replay
//! from the start and a branch from a snapshot run the same computation.
//!
//! Episodes are seeded as `eval` seeds them (`intervene_train::eval`): `env.reset(seed)` and
//! actions drawn from `derive_seed(seed, 7)`, so episode `k` of `eval --seed S` is this
//! module's `seed = derive_seed(S, k)`.

use crate::correction::Correction;
use burn::tensor::Device;
use intervene_policy::agent::{AgentSnapshot, AgentStep, Oracle, PolicyAgent, Sampling};
use intervene_policy::ConceptPolicy;
use intervene_sim::rng::{derive_seed, Rng};
use intervene_sim::{ConceptSchema, Env, OracleMode, OracleTolerance, Outcome};

/// Everything needed to resume an episode exactly before the policy acts at one step.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// The game, with its attackers' and sensor-noise streams.
    pub env: Env,
    /// The defenders' recurrent state.
    pub agent: AgentSnapshot,
    /// The action-sampling stream.
    pub rng: Rng,
}

impl Snapshot {
    /// Bytes it holds (its own size and its heap buffers).
    pub fn bytes(&self) -> usize {
        self.env.footprint() + self.agent.bytes() + std::mem::size_of::<Rng>()
    }
}

/// One played episode.
#[derive(Clone, Debug)]
pub struct Recording {
    /// The episode's seed.
    pub seed: u64,
    /// The corrections it was played under (none for an original episode).
    pub corrections: Vec<Correction>,
    /// Before the policy acts at step `t`, for every step it acted at.
    pub snapshots: Vec<Snapshot>,
    /// `Env::state_hash` before step `t`, and after the last step (`len() + 1` of them): the
    /// bodies, which is what "departs" compares.
    pub hashes: Vec<u64>,
    /// Per step, `[defender * groups + group]`: whether the corrective oracle would have replaced
    /// the group (its argmax wrong, or a continuous value off by more than the tolerance), where
    /// the truth is informative.
    pub missed: Vec<Vec<bool>>,
    /// How it ended.
    pub outcome: Outcome,
}

impl Recording {
    /// Steps the policy acted at; the outcome came with the last one.
    pub fn len(&self) -> u32 {
        self.snapshots.len() as u32
    }

    /// Whether it is empty (never: every episode has a first step).
    pub fn is_empty(&self) -> bool {
        self.snapshots.is_empty()
    }

    /// Whether the defenders won.
    pub fn won(&self) -> bool {
        self.outcome.defenders_win()
    }

    /// Bytes its snapshots and per-step records hold.
    pub fn bytes(&self) -> usize {
        self.snapshots.iter().map(Snapshot::bytes).sum::<usize>()
            + self.hashes.len() * 8
            + self.missed.iter().map(|m| m.len() + 24).sum::<usize>()
    }
}

/// The corrective oracle on every concept of `schema`, allowed to touch only the nodes of the
/// corrections in force: lane `e` (rows `e * nd ..`) at step `steps[e]` under `corrections[e]`.
/// `None` when no correction is in force anywhere (the policy then runs exactly as plain).
pub fn scoped_oracle(
    schema: &ConceptSchema,
    nd: usize,
    lanes: &[(&[Correction], u32)],
) -> Option<Oracle> {
    let j = schema.len();
    let mut only = vec![false; lanes.len() * nd * j];
    let mut any = false;
    for (e, (corrections, step)) in lanes.iter().enumerate() {
        for c in corrections.iter().filter(|c| c.active_at(*step)) {
            let row = (e * nd + c.defender) * j;
            for i in c.nodes(schema) {
                only[row + i] = true;
                any = true;
            }
        }
    }
    any.then(|| {
        let mut oracle = Oracle::new(&schema.concepts, OracleMode::Corrective);
        oracle.only = Some(only);
        oracle
    })
}

/// Per defender and group of one step: whether the corrective oracle would replace it.
pub(crate) fn missed_groups(schema: &ConceptSchema, step: &AgentStep, nd: usize) -> Vec<bool> {
    let j = schema.len();
    let mut row = vec![0.0f32; j];
    let mut out = Vec::with_capacity(nd * schema.groups.len());
    for d in 0..nd {
        let span = d * j..(d + 1) * j;
        schema.oracle_mask(
            OracleMode::Corrective,
            &schema.concepts,
            OracleTolerance::default(),
            &step.predicted[span.clone()],
            &step.oracle[span.clone()],
            &mut row,
        );
        out.extend(
            schema
                .groups
                .iter()
                .map(|g| row[g.offset] != 0.0 && step.valid[d * j + g.offset] != 0.0),
        );
    }
    out
}

/// Plays the episode of `seed` on a copy of `game` (its rules and teams) with `policy` under
/// `corrections` (none: the original episode), keeping a snapshot of every step. Sampled
/// actions, as `eval` plays them.
pub fn play(
    policy: &ConceptPolicy,
    game: &Env,
    seed: u64,
    corrections: &[Correction],
    device: &Device,
) -> Recording {
    let nd = game.teams().defenders;
    let schema = policy.schema().clone();
    let mut env = game.clone();
    env.reset(seed);
    let mut agent = PolicyAgent::new(policy, nd, device);
    let mut rng = Rng::new(derive_seed(seed, 7));
    let mut rec = Recording {
        seed,
        corrections: corrections.to_vec(),
        snapshots: Vec::new(),
        hashes: Vec::new(),
        missed: Vec::new(),
        outcome: Outcome::TimeLimit,
    };
    loop {
        let t = env.steps();
        rec.snapshots.push(Snapshot {
            env: env.clone(),
            agent: agent.snapshot(),
            rng: rng.clone(),
        });
        rec.hashes.push(env.state_hash());
        let oracle = scoped_oracle(&schema, nd, &[(corrections, t)]);
        let step = agent
            .act_lanes(
                &[&env],
                &[t == 0],
                None,
                oracle.as_ref(),
                Sampling::Sample,
                std::slice::from_mut(&mut rng),
            )
            .pop()
            .expect("one lane");
        rec.missed.push(missed_groups(&schema, &step, nd));
        if let Some(outcome) = env.step(&step.actions) {
            rec.hashes.push(env.state_hash());
            rec.outcome = outcome;
            return rec;
        }
    }
}
