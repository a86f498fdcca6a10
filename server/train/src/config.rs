//! The training configuration, saved beside every checkpoint (`trainer.json`).
//!
//! Defaults: the paper's (appendix E, game.md section 9) where it gives them, that is learning
//! rate 1e-3 -> 1e-4 and entropy coefficient 0.1 -> 0.01, both linear over 10M steps, LSTM
//! sequences of 50, batches of 10240 steps, minibatches of 32 sequences x 50 = 1600 samples,
//! Adam (0.9, 0.999), concept loss coefficient 10, focal gamma 2; MAPPO's (marlbenchmark/on-policy
//! `config.py`) for the rest: gamma 0.99, GAE lambda 0.95, clip 0.2 (also for the value), Huber
//! value loss with delta 10, value coefficient 1, global gradient norm 10, Adam epsilon 1e-5,
//! ValueNorm beta 0.99999. Epochs: 5 (MAPPO's guidance is 5-15; fewer for speed on 2 CPU cores).
//! A "step" is one defender's step (one sample): a 2v2 env step is two steps.

use intervene_policy::ModelConfig;
use intervene_sim::{GameConfig, Teams};
use serde::{Deserialize, Serialize};

/// Everything a training run depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Team sizes, such as `2v2`.
    pub teams: String,
    /// The game's rules (a complete profile).
    pub game: GameConfig,
    /// The model's shape.
    pub model: ModelConfig,
    /// Seed of the environments, the initialisation and the action sampling.
    pub seed: u64,
    /// Steps (samples) to train for.
    pub total_steps: u64,
    /// Horizon of the linear learning-rate and entropy schedules (the paper's 10M).
    pub schedule_steps: u64,
    /// Samples per iteration (rollout batch).
    pub batch_steps: usize,
    /// Rollout length per iteration, which is also the replayed sequence length.
    pub seq_len: usize,
    /// Sequences per minibatch.
    pub minibatch_seqs: usize,
    /// Passes over each batch (CleanRL's `update_epochs`).
    #[serde(alias = "epochs")]
    pub update_epochs: usize,
    /// Learning rate `[start, end]`.
    pub lr: [f64; 2],
    /// Entropy coefficient `[start, end]` (CleanRL's `ent_coef`, scheduled).
    #[serde(alias = "entropy_coef")]
    pub ent_coef: [f64; 2],
    /// Discount.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// PPO ratio clip (CleanRL's `clip_coef`).
    #[serde(alias = "clip")]
    pub clip_coef: f64,
    /// Value clip (normalised units).
    pub value_clip: f64,
    /// Value loss coefficient (CleanRL's `vf_coef`).
    #[serde(alias = "value_coef")]
    pub vf_coef: f64,
    /// Huber delta of the value loss.
    pub huber_delta: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Concept loss coefficient.
    pub concept_coef: f64,
    /// Focal loss gamma.
    pub focal_gamma: f64,
    /// Adam betas.
    pub adam_betas: [f32; 2],
    /// Adam epsilon.
    pub adam_eps: f32,
    /// ValueNorm moving-average weight.
    pub value_norm_beta: f64,
    /// Evaluate (and keep the best checkpoint) every this many iterations; 0 never.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: u64,
    /// Save `latest` every this many iterations.
    pub checkpoint_every: u64,
    /// How the update computes gradients: `fused` (the hand-written CPU pass of
    /// `intervene_policy::fused`, the default) or `autodiff` (burn's graph, on any device; the
    /// reference, and the only choice on a GPU). Runs saved before the option used `autodiff`'s
    /// arithmetic; both give the same gradients to rounding.
    #[serde(default)]
    pub update: UpdatePath,
    /// Threads of the fused update: each minibatch's sequences are split into this many parts. A
    /// run is deterministic given its seed and this number.
    #[serde(default = "default_update_threads")]
    pub update_threads: usize,
}

/// How [`TrainConfig::update`] computes gradients.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[derive(strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum UpdatePath {
    /// The fused CPU pass.
    #[default]
    Fused,
    /// burn's autodiff graph.
    Autodiff,
}

intervene_sim::named!(UpdatePath, "update");

/// Both cores of the 2-core machine this project is sized for.
fn default_update_threads() -> usize {
    2
}

/// Fields renamed to CleanRL's names, by their old names (still read, through serde aliases).
const RENAMED_FIELDS: [(&str, &str); 4] = [
    ("epochs", "update_epochs"),
    ("entropy_coef", "ent_coef"),
    ("clip", "clip_coef"),
    ("value_coef", "vf_coef"),
];

/// Most threads the fused update accepts.
pub const MAX_UPDATE_THREADS: usize = 64;

impl TrainConfig {
    /// A field's current name: `update_epochs` for `epochs`, and so on for the fields renamed
    /// to CleanRL's names; any other name as it is. For patching a serialized config with a
    /// partial one, which may use either name.
    pub fn canonical_field(name: &str) -> &str {
        RENAMED_FIELDS
            .iter()
            .find(|(old, _)| *old == name)
            .map_or(name, |(_, new)| new)
    }

    /// This config with a JSON object laid over it, the way a game config is (objects merge key
    /// by key, so `{"game": {"tagging": {"range": 0.5}}}` changes one number of the game and
    /// keeps the rest; anything else replaces), top-level fields under their old names accepted
    /// ([`Self::canonical_field`]); the result is validated.
    pub fn patched(&self, patch: serde_json::Value) -> Result<Self, String> {
        let serde_json::Value::Object(fields) = patch else {
            return Err("expected a JSON object".into());
        };
        let renamed: serde_json::Map<String, serde_json::Value> = fields
            .into_iter()
            .map(|(k, v)| (Self::canonical_field(&k).to_string(), v))
            .collect();
        let mut doc = serde_json::to_value(self).map_err(|e| e.to_string())?;
        intervene_sim::config::merge(&mut doc, serde_json::Value::Object(renamed));
        let cfg: Self = serde_path_to_error::deserialize(doc)
            .map_err(|e| format!("field {}: {}", e.path(), e.inner()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The defaults for a model on a game.
    pub fn new(teams: Teams, game: GameConfig, model: ModelConfig) -> Self {
        Self {
            teams: teams.to_string(),
            game,
            model,
            seed: 0,
            total_steps: 10_000_000,
            schedule_steps: 10_000_000,
            batch_steps: 10_240,
            seq_len: 50,
            minibatch_seqs: 32,
            update_epochs: 5,
            lr: [1e-3, 1e-4],
            ent_coef: [0.1, 0.01],
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            value_clip: 0.2,
            vf_coef: 1.0,
            huber_delta: 10.0,
            max_grad_norm: 10.0,
            concept_coef: 10.0,
            focal_gamma: 2.0,
            adam_betas: [0.9, 0.999],
            adam_eps: 1e-5,
            value_norm_beta: 0.99999,
            eval_every: 10,
            eval_episodes: 100,
            checkpoint_every: 5,
            update: UpdatePath::Fused,
            update_threads: default_update_threads(),
        }
    }

    /// Team sizes.
    pub fn teams(&self) -> Result<Teams, String> {
        self.teams.parse()
    }

    /// Environments stepped together: enough rows (env x defender) of `seq_len` to fill a batch.
    pub fn n_envs(&self) -> usize {
        let nd = self.teams().map_or(1, |t| t.defenders);
        self.batch_steps.div_ceil(self.seq_len * nd).max(1)
    }

    /// A linear schedule's value after `steps`.
    pub fn schedule(range: [f64; 2], steps: u64, horizon: u64) -> f64 {
        let f = (steps as f64 / horizon.max(1) as f64).min(1.0);
        range[0] + (range[1] - range[0]) * f
    }

    /// Checks the numbers make a run; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let teams = self.teams().map_err(|e| format!("teams: {e}"))?;
        self.game.validate().map_err(|e| e.to_string())?;
        self.model.validate().map_err(|e| format!("model: {e}"))?;
        if self.model.observation_frame != self.game.observation.frame {
            return Err(format!(
                "model.observation_frame: the model reads the {} frame, but game.observation.frame is {}",
                self.model.observation_frame, self.game.observation.frame
            ));
        }
        if self.game.reality.severity != 0.0 {
            return Err(format!(
                "game.reality.severity: training runs on the simulation (severity 0); the shifted profile is for evaluation only (got {})",
                self.game.reality.severity
            ));
        }
        if self.model.n_opponents != teams.attackers || self.model.obs_len != teams.obs_len() {
            return Err(format!(
                "model: built for {} opponents and observations of {}, but the game is {teams}",
                self.model.n_opponents, self.model.obs_len
            ));
        }
        let positive = [
            ("batch_steps", self.batch_steps),
            ("seq_len", self.seq_len),
            ("minibatch_seqs", self.minibatch_seqs),
            ("update_epochs", self.update_epochs),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(format!("{name} must be at least 1"));
        }
        if !(1..=MAX_UPDATE_THREADS).contains(&self.update_threads) {
            return Err(format!(
                "update_threads is {}; it must be in 1..={MAX_UPDATE_THREADS}",
                self.update_threads
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err("gamma and gae_lambda must lie in [0, 1]".into());
        }
        if self.lr.iter().any(|&x| !(x > 0.0 && x.is_finite())) {
            return Err("lr must be positive".into());
        }
        if self.clip_coef <= 0.0
            || self.value_clip <= 0.0
            || self.max_grad_norm <= 0.0
            || self.huber_delta <= 0.0
        {
            return Err(
                "clip_coef, value_clip, max_grad_norm and huber_delta must be positive".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use intervene_policy::{ModelConfig, Variant};

    fn defaults() -> TrainConfig {
        let teams = Teams::equal(2);
        let model = ModelConfig::variant(Variant::Hard, teams.obs_len(), 2);
        TrainConfig::new(teams, GameConfig::sim(), model)
    }

    #[test]
    fn a_patch_merges_nested_objects_and_keeps_the_rest() {
        let base = defaults();
        let patch = serde_json::json!({"game": {"tagging": {"range": 0.5}}, "clip": 0.1});
        let cfg = base.patched(patch).unwrap();
        assert_eq!(cfg.game.tagging.range, 0.5);
        // The rest of the game is the base's, not a default-filled or missing one.
        assert_eq!(cfg.game.tagging.half_angle, base.game.tagging.half_angle);
        assert_eq!(cfg.game.world.dt, base.game.world.dt);
        assert_eq!(cfg.clip_coef, 0.1, "an old field name is accepted");
        assert_eq!(cfg.lr, base.lr);
    }

    #[test]
    fn a_bad_patch_names_its_field() {
        let base = defaults();
        let err = base
            .patched(serde_json::json!({"seq_len": "long"}))
            .unwrap_err();
        assert!(err.contains("seq_len"), "{err}");
        let err = base
            .patched(serde_json::json!({"clip_coef": -1.0}))
            .unwrap_err();
        assert!(err.contains("clip_coef"), "{err}");
        assert!(base.patched(serde_json::json!([1])).is_err());
    }
}
