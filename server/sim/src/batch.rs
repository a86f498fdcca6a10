//! Many games stepped together with automatic reset, for training and fast evaluation.
//!
//! Buffers are flat and defender-major within each environment: the observation of defender `d`
//! of environment `e` is `obs()[(e * n_defenders + d) * obs_len..][..obs_len]`. After a step, the
//! observation and concepts of an environment whose episode just ended already belong to its next
//! episode (its `done` flag and `finished` outcome say so); its reward is the last step's.

use crate::config::{ConfigError, GameConfig};
use crate::env::Env;
use crate::rng::derive_seed;
use crate::types::{Action, Outcome, StrategyChoice, Teams};

/// A batch of [`Env`]s.
#[derive(Clone, Debug)]
pub struct BatchEnv {
    envs: Vec<Env>,
    base_seed: u64,
    episodes_started: u64,
    obs_len: usize,
    concept_len: usize,
    obs: Vec<f32>,
    concepts: Vec<f32>,
    concept_masks: Vec<f32>,
    rewards: Vec<f32>,
    alive: Vec<bool>,
    dones: Vec<bool>,
    finished: Vec<Option<Outcome>>,
}

impl BatchEnv {
    /// `n_envs` games; episode `k` of the batch (counted over all environments, in order) uses
    /// seed `derive_seed(seed, k)`.
    pub fn new(
        cfg: GameConfig,
        teams: Teams,
        choice: StrategyChoice,
        n_envs: usize,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        let proto = Env::new(cfg, teams, choice)?;
        let (obs_len, concept_len) = (proto.observation_len(), proto.concept_len());
        let rows = n_envs * teams.defenders;
        let mut batch = Self {
            envs: vec![proto; n_envs],
            base_seed: seed,
            episodes_started: 0,
            obs_len,
            concept_len,
            obs: vec![0.0; rows * obs_len],
            concepts: vec![0.0; rows * concept_len],
            concept_masks: vec![0.0; rows * concept_len],
            rewards: vec![0.0; rows],
            alive: vec![true; rows],
            dones: vec![false; n_envs],
            finished: vec![None; n_envs],
        };
        for e in 0..n_envs {
            let s = batch.next_seed();
            batch.envs[e].reset(s);
            batch.write_env(e);
        }
        Ok(batch)
    }

    fn next_seed(&mut self) -> u64 {
        let s = derive_seed(self.base_seed, self.episodes_started);
        self.episodes_started += 1;
        s
    }

    /// Steps every environment with `actions` (`n_envs * n_defenders`, environment-major).
    pub fn step(&mut self, actions: &[Action]) {
        let nd = self.n_defenders();
        assert_eq!(
            actions.len(),
            self.envs.len() * nd,
            "one action per defender per environment"
        );
        for e in 0..self.envs.len() {
            let outcome = self.envs[e].step(&actions[e * nd..(e + 1) * nd]);
            for (r, t) in self.rewards[e * nd..(e + 1) * nd]
                .iter_mut()
                .zip(self.envs[e].rewards())
            {
                *r = t.total();
            }
            self.dones[e] = outcome.is_some();
            self.finished[e] = outcome;
            if outcome.is_some() {
                let s = self.next_seed();
                self.envs[e].reset(s);
            }
            self.write_env(e);
        }
    }

    fn write_env(&mut self, e: usize) {
        let nd = self.n_defenders();
        let env = &self.envs[e];
        for d in 0..nd {
            let row = e * nd + d;
            env.write_observation(
                d,
                &mut self.obs[row * self.obs_len..(row + 1) * self.obs_len],
            );
            let span = row * self.concept_len..(row + 1) * self.concept_len;
            env.write_concepts(d, &mut self.concepts[span.clone()]);
            env.write_concept_mask(d, &mut self.concept_masks[span]);
            self.alive[row] = env.bodies()[d].alive;
        }
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether the batch holds no environment.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Defenders per environment.
    pub fn n_defenders(&self) -> usize {
        self.envs.first().map_or(0, |e| e.teams().defenders)
    }

    /// Floats per observation.
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// Nodes per full concept vector.
    pub fn concept_len(&self) -> usize {
        self.concept_len
    }

    /// Current observations, `[n_envs * n_defenders, obs_len]`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Current oracle concepts in the full layout, `[n_envs * n_defenders, concept_len]`.
    pub fn concepts(&self) -> &[f32] {
        &self.concepts
    }

    /// Where the current oracle concepts carry information (1) or are a tagged agent's constant
    /// (0), in the full layout, `[n_envs * n_defenders, concept_len]` ([`Env::write_concept_mask`]).
    pub fn concept_masks(&self) -> &[f32] {
        &self.concept_masks
    }

    /// Each defender's reward for the last step, `[n_envs * n_defenders]`.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// Whether each defender is alive in the current observation, `[n_envs * n_defenders]`.
    pub fn alive(&self) -> &[bool] {
        &self.alive
    }

    /// Whether each environment's episode ended in the last step, `[n_envs]`.
    pub fn dones(&self) -> &[bool] {
        &self.dones
    }

    /// The outcome of each episode that ended in the last step, `[n_envs]`.
    pub fn finished(&self) -> &[Option<Outcome>] {
        &self.finished
    }

    /// The environments themselves (their current episodes).
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }
}
