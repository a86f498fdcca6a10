//! A policy playing the defenders of one [`Env`]: it keeps each defender's recurrent state,
//! builds the observation batch (in the frame the model was trained on), applies an intervention
//! (operator overrides and the oracle), and reports everything a viewer needs for the step (action
//! distribution, value, predicted, applied and oracle concepts).
//!
//! The oracle (paper Section 6) reads the model's predicted concepts before it intervenes: in its
//! default, corrective mode it replaces only mispredicted groups ([`ConceptSchema::oracle_mask`]).

use crate::lstm::LstmState;
use crate::model::{ConceptPolicy, Intervention};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};
use intervene_sim::rng::Rng;
use intervene_sim::{Action, Concept, ConceptSchema, Env, OracleMode, OracleTolerance, Outcome};

/// How actions are drawn from the policy's distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampling {
    /// Sample from the distribution (the paper's stochastic policy).
    Sample,
    /// Take the most likely action.
    Greedy,
}

/// Node-level overrides for every defender: `mask[d * j + i]` forces node i of defender d to
/// `values[d * j + i]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeOverrides {
    /// 1 where a node is forced, per defender, `[n_defenders * j]`.
    pub mask: Vec<f32>,
    /// The forced values, `[n_defenders * j]`.
    pub values: Vec<f32>,
}

impl NodeOverrides {
    /// No node forced.
    pub fn none(n_defenders: usize, j: usize) -> Self {
        Self {
            mask: vec![0.0; n_defenders * j],
            values: vec![0.0; n_defenders * j],
        }
    }

    /// Whether any node is forced.
    pub fn any(&self) -> bool {
        self.mask.iter().any(|&m| m != 0.0)
    }
}

/// The oracle: which concept groups it may set to the truth, and how (paper Section 6).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Oracle {
    /// The concepts it watches (empty: no oracle).
    pub concepts: Vec<Concept>,
    /// Correct mispredicted groups only (the paper's protocol), or overwrite every group.
    pub mode: OracleMode,
    /// When a continuous concept counts as mispredicted.
    pub tolerance: OracleTolerance,
}

impl Oracle {
    /// An oracle on `concepts` in `mode`.
    pub fn new(concepts: &[Concept], mode: OracleMode) -> Self {
        Self {
            concepts: concepts.to_vec(),
            mode,
            tolerance: OracleTolerance::default(),
        }
    }

    /// Whether it would ever touch a concept of `schema`.
    pub fn acts_on(&self, schema: &ConceptSchema) -> bool {
        self.concepts.iter().any(|c| schema.concepts.contains(c))
    }

    /// Lays the oracle's corrections for `nd` rows under `overrides` (operator overrides win on
    /// the nodes they force): `predicted`, `oracle` and `valid` are `[nd * j]` in `schema`'s
    /// layout. Where `valid` is 0 (a tagged agent's constant, which the model is not trained to
    /// predict) there is no true value to restore, and the oracle leaves the node alone.
    pub fn apply(
        &self,
        schema: &ConceptSchema,
        predicted: &[f32],
        oracle: &[f32],
        valid: &[f32],
        overrides: &mut NodeOverrides,
    ) {
        let j = schema.len();
        let mut row = vec![0.0f32; j];
        for d in 0..predicted.len() / j.max(1) {
            let span = d * j..(d + 1) * j;
            schema.oracle_mask(
                self.mode,
                &self.concepts,
                self.tolerance,
                &predicted[span.clone()],
                &oracle[span.clone()],
                &mut row,
            );
            for (i, &m) in span.zip(&row) {
                if m != 0.0 && valid[i] != 0.0 && overrides.mask[i] == 0.0 {
                    overrides.mask[i] = 1.0;
                    overrides.values[i] = oracle[i];
                }
            }
        }
    }
}

/// What the policy did for one step, per defender (row-major, defender by defender).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AgentStep {
    /// The actions taken.
    pub actions: Vec<Action>,
    /// Action probabilities, `[n_defenders * 6]`.
    pub probs: Vec<f32>,
    /// Value estimates (in the trainer's normalised units), `[n_defenders]`.
    pub values: Vec<f32>,
    /// Predicted concepts, `[n_defenders * j]`.
    pub predicted: Vec<f32>,
    /// Concepts as applied to the heads (after overrides), `[n_defenders * j]`.
    pub applied: Vec<f32>,
    /// The oracle's concepts in the model's layout, `[n_defenders * j]`.
    pub oracle: Vec<f32>,
    /// 1 where the oracle's concept carries information, 0 where it is a tagged agent's constant
    /// (left out of concept errors), `[n_defenders * j]`.
    pub valid: Vec<f32>,
    /// 1 where a node was forced this step, by an operator override or the oracle: the mask the
    /// policy's intervention applied, `[n_defenders * j]`.
    pub forced: Vec<f32>,
}

/// A policy playing one env's defenders.
#[derive(Clone, Debug)]
pub struct PolicyAgent {
    policy: ConceptPolicy,
    device: Device,
    n_defenders: usize,
    state: LstmState,
    episode_start: bool,
}

impl PolicyAgent {
    /// The policy (put in inference mode) for `n_defenders` defenders.
    pub fn new(policy: &ConceptPolicy, n_defenders: usize, device: &Device) -> Self {
        let policy = policy.valid();
        let state = policy.initial_state(n_defenders, device);
        Self {
            policy,
            device: device.clone(),
            n_defenders,
            state,
            episode_start: true,
        }
    }

    /// The policy.
    pub fn policy(&self) -> &ConceptPolicy {
        &self.policy
    }

    /// Forgets the recurrent state: the next step is the first of an episode.
    pub fn reset(&mut self) {
        self.episode_start = true;
    }

    /// Chooses the defenders' actions for the current state of `env`, under operator overrides.
    pub fn act(
        &mut self,
        env: &Env,
        overrides: Option<&NodeOverrides>,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        self.act_with_oracle(env, overrides, None, sampling, rng)
    }

    /// Chooses the defenders' actions for the current state of `env`, under operator overrides
    /// and the oracle (the oracle sees the predictions first; operator overrides win on the nodes
    /// both touch).
    pub fn act_with_oracle(
        &mut self,
        env: &Env,
        overrides: Option<&NodeOverrides>,
        oracle: Option<&Oracle>,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        let nd = self.n_defenders;
        let obs_len = env.observation_len();
        let schema = self.policy.schema();
        let j = schema.len();
        let mut obs = vec![0.0f32; nd * obs_len];
        let mut full = vec![0.0f32; env.concept_len()];
        let mut truth = vec![0.0f32; nd * j];
        let mut valid = vec![0.0f32; nd * j];
        let mut full_valid = vec![0.0f32; env.concept_len()];
        for d in 0..nd {
            env.write_concept_mask(d, &mut full_valid);
            schema.select(&full_valid, &mut valid[d * j..(d + 1) * j]);
            env.write_observation_in(
                self.policy.config.observation_frame,
                d,
                &mut obs[d * obs_len..(d + 1) * obs_len],
            );
            env.write_concepts(d, &mut full);
            schema.select(&full, &mut truth[d * j..(d + 1) * j]);
        }
        let obs = Tensor::<3>::from_data(TensorData::new(obs, [nd, 1, obs_len]), &self.device);
        let start = if self.episode_start { 1.0 } else { 0.0 };
        let starts = Tensor::<2>::full([nd, 1], start, &self.device);
        self.episode_start = false;
        let encoded = self.policy.encode(obs, starts, self.state.clone());
        let oracle_on = oracle.filter(|o| j > 0 && o.acts_on(schema));
        let combined = match (oracle_on, &encoded.predicted) {
            (Some(o), Some(pred)) => {
                let pred: Vec<f32> = pred.clone().into_data().try_to_vec().expect("f32 concepts");
                let mut combined = overrides
                    .cloned()
                    .unwrap_or_else(|| NodeOverrides::none(nd, j));
                o.apply(schema, &pred, &truth, &valid, &mut combined);
                Some(combined)
            }
            _ => overrides.cloned(),
        };
        let intervention = combined
            .as_ref()
            .filter(|o| o.any() && j > 0)
            .map(|o| Intervention {
                mask: Tensor::from_data(TensorData::new(o.mask.clone(), [nd, j]), &self.device),
                values: Tensor::from_data(TensorData::new(o.values.clone(), [nd, j]), &self.device),
            });
        let out = self.policy.heads(encoded, intervention.as_ref());
        self.state = out.state;
        let probs: Vec<f32> = softmax(out.logits, 1)
            .into_data()
            .try_to_vec()
            .expect("f32 probabilities");
        let values: Vec<f32> = out.value.into_data().try_to_vec().expect("f32 values");
        let read = |t: Option<Tensor<2>>| {
            t.map_or_else(Vec::new, |t| {
                t.into_data().try_to_vec::<f32>().expect("f32 concepts")
            })
        };
        let (predicted, applied) = (read(out.concepts), read(out.applied));
        let actions = probs
            .chunks_exact(Action::COUNT)
            .map(|p| Action::from_index(choose(p, sampling, rng)))
            .collect();
        AgentStep {
            actions,
            probs,
            values,
            predicted,
            applied,
            oracle: truth,
            valid,
            forced: combined.map_or_else(|| vec![0.0; nd * j], |c| c.mask),
        }
    }
}

impl PolicyAgent {
    /// Plays one whole episode from `env.reset(seed)`. Each step the policy acts under the
    /// overrides `overrides(env)` returns, drawing actions from a stream derived from `seed` (the
    /// same for every caller, so that an intervened and a plain arm differ only by the
    /// intervention); `on_step` sees the state the policy acted on and what it did.
    pub fn play_episode(
        &mut self,
        env: &mut Env,
        seed: u64,
        sampling: Sampling,
        overrides: impl FnMut(&Env) -> Option<NodeOverrides>,
        on_step: impl FnMut(&Env, &AgentStep),
    ) -> Outcome {
        self.play_episode_with_oracle(env, seed, sampling, None, overrides, on_step)
    }

    /// [`PolicyAgent::play_episode`] with the oracle watching too.
    pub fn play_episode_with_oracle(
        &mut self,
        env: &mut Env,
        seed: u64,
        sampling: Sampling,
        oracle: Option<&Oracle>,
        mut overrides: impl FnMut(&Env) -> Option<NodeOverrides>,
        mut on_step: impl FnMut(&Env, &AgentStep),
    ) -> Outcome {
        env.reset(seed);
        self.reset();
        let mut rng = Rng::new(intervene_sim::rng::derive_seed(seed, 7));
        loop {
            let o = overrides(env);
            let step = self.act_with_oracle(env, o.as_ref(), oracle, sampling, &mut rng);
            on_step(env, &step);
            if let Some(outcome) = env.step(&step.actions) {
                return outcome;
            }
        }
    }
}

/// Draws an index from probabilities `p` (or takes the largest).
pub fn choose(p: &[f32], sampling: Sampling, rng: &mut Rng) -> usize {
    match sampling {
        Sampling::Greedy => crate::loss::argmax(p),
        Sampling::Sample => {
            let u = rng.unit() * p.iter().sum::<f32>();
            let mut acc = 0.0;
            for (i, &x) in p.iter().enumerate() {
                acc += x;
                if u < acc {
                    return i;
                }
            }
            p.len() - 1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_oracle_fills_in_under_operator_overrides() {
        // Two defenders, 1 opponent, Strategy only (3 nodes).
        let schema = ConceptSchema::new(1, &[Concept::Strategy]);
        let truth = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        // Defender 1 predicts right (wrong), defender 2 predicts right (correct).
        let pred = [0.2, 0.7, 0.1, 0.2, 0.7, 0.1];
        let oracle = Oracle::new(&[Concept::Strategy], OracleMode::Corrective);
        let valid = [1.0; 6];
        let mut o = NodeOverrides::none(2, 3);
        oracle.apply(&schema, &pred, &truth, &valid, &mut o);
        assert_eq!(o.mask, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(o.values, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // An operator's override wins where both touch.
        let mut o = NodeOverrides::none(2, 3);
        o.mask[..3].fill(1.0);
        o.values[..3].copy_from_slice(&[0.0, 0.0, 1.0]);
        oracle.apply(&schema, &pred, &truth, &valid, &mut o);
        assert_eq!(o.values[..3], [0.0, 0.0, 1.0]);
        // Overwrite mode forces the correct defender too.
        let mut o = NodeOverrides::none(2, 3);
        let overwrite = Oracle::new(&[Concept::Strategy], OracleMode::Overwrite);
        overwrite.apply(&schema, &pred, &truth, &valid, &mut o);
        assert_eq!(o.mask, [1.0; 6]);
        assert_eq!(o.values[3..], [0.0, 1.0, 0.0]);
        // A tagged defender's constants (valid 0) are left alone, even in overwrite mode.
        let mut o = NodeOverrides::none(2, 3);
        overwrite.apply(
            &schema,
            &pred,
            &truth,
            &[1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
            &mut o,
        );
        assert_eq!(o.mask, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    }
}
