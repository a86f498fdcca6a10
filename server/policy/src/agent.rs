//! A policy playing the defenders of one [`Env`]: it keeps each defender's recurrent state,
//! builds the observation batch, applies an intervention, and reports everything a viewer needs
//! for the step (action distribution, value, predicted, applied and oracle concepts).

use crate::lstm::LstmState;
use crate::model::{ConceptPolicy, Intervention};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};
use intervene_sim::rng::Rng;
use intervene_sim::{Action, Env, Outcome};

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

    /// Chooses the defenders' actions for the current state of `env`.
    pub fn act(
        &mut self,
        env: &Env,
        overrides: Option<&NodeOverrides>,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        let nd = self.n_defenders;
        let obs_len = env.observation_len();
        let schema = self.policy.schema();
        let j = schema.len();
        let mut obs = vec![0.0f32; nd * obs_len];
        let mut full = vec![0.0f32; env.concept_len()];
        let mut oracle = vec![0.0f32; nd * j];
        for d in 0..nd {
            env.write_observation(d, &mut obs[d * obs_len..(d + 1) * obs_len]);
            env.write_concepts(d, &mut full);
            schema.select(&full, &mut oracle[d * j..(d + 1) * j]);
        }
        let obs = Tensor::<3>::from_data(TensorData::new(obs, [nd, 1, obs_len]), &self.device);
        let start = if self.episode_start { 1.0 } else { 0.0 };
        let starts = Tensor::<2>::full([nd, 1], start, &self.device);
        self.episode_start = false;
        let intervention = overrides
            .filter(|o| o.any() && j > 0)
            .map(|o| Intervention {
                mask: Tensor::from_data(TensorData::new(o.mask.clone(), [nd, j]), &self.device),
                values: Tensor::from_data(TensorData::new(o.values.clone(), [nd, j]), &self.device),
            });
        let out = self
            .policy
            .forward(obs, starts, self.state.clone(), intervention.as_ref());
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
            oracle,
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
        mut overrides: impl FnMut(&Env) -> Option<NodeOverrides>,
        mut on_step: impl FnMut(&Env, &AgentStep),
    ) -> Outcome {
        env.reset(seed);
        self.reset();
        let mut rng = Rng::new(intervene_sim::rng::derive_seed(seed, 7));
        loop {
            let o = overrides(env);
            let step = self.act(env, o.as_ref(), sampling, &mut rng);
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
