//! Recurrent MAPPO with the concept loss (paper appendices B and E; game.md section 9).
//!
//! One policy is shared by all defenders, each acting on its own observation (centralised
//! training, decentralised execution). What is taken from where:
//! - rollouts from the batched simulator, the LSTM state carried across iterations and reset at
//!   episode ends (CleanRL's LSTM details 2 and 3); one rollout row (env x defender) of `seq_len`
//!   steps is one training sequence, replayed from the recurrent state stored at its first step
//!   (CleanRL detail 5, MAPPO's `recurrent_generator`);
//! - GAE with lambda, advantages normalised over the batch's alive steps, the clipped surrogate,
//!   the clipped Huber value loss on ValueNorm-normalised returns, dead-agent masking of the policy
//!   and entropy terms (MAPPO `r_mappo.py`, `valuenorm.py`, `use_policy_active_masks`);
//! - loss = policy - ent_coef * entropy + vf_coef * value + concept_coef * concept, one
//!   global gradient-norm clip, Adam (CleanRL core details);
//! - the debug metrics approx_kl (the k3 estimator), old_approx_kl, clipfrac and explained
//!   variance (CleanRL `ppo.md`).
//!
//! The IterNorm pitfall: rollouts run the policy in inference mode (IterNorm's running
//! statistics), the loss in training mode (batch statistics). The mean importance ratio of the
//! first minibatch of every update is logged as `ratio_start`; it should be close to 1.

use crate::config::{TrainConfig, UpdatePath};
use crate::gae::gae;
pub use crate::ppo_loss::MinibatchFigures;
use crate::ppo_loss::{ppo_loss, LossCoefficients, LossTargets};
use crate::valuenorm::ValueNorm;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Int, Tensor, TensorData};
use intervene_policy::agent::{choose, Sampling};
use intervene_policy::fused::{update_running_statistics, FusedPass, Minibatch, Params};
use intervene_policy::loss::{concept_loss, ConceptErrors, LossLayout};
use intervene_policy::{ConceptPolicy, LstmState};
use intervene_sim::rng::{derive_seed, Rng};
use intervene_sim::Named;
use intervene_sim::{Action, BatchEnv, Concept, StrategyChoice};

pub use crate::metrics::IterationMetrics;

/// The rollout batch, row-major: row r = env * n_defenders + defender; entry (r, t) at `r * T + t`.
struct Batch {
    rows: usize,
    seq: usize,
    obs: Vec<f32>,
    starts: Vec<f32>,
    actions: Vec<i64>,
    logp: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    alive: Vec<f32>,
    oracle: Vec<f32>,
    /// 1 where the oracle's concept carries information (not a tagged agent's constant).
    valid: Vec<f32>,
    init_hidden: Vec<f32>,
    init_cell: Vec<f32>,
    last_values: Vec<f32>,
}

/// The training state: policy, optimiser, value normaliser, environments and their recurrent state.
pub struct Ppo {
    /// The run's configuration.
    pub config: TrainConfig,
    /// The policy on the autodiff device.
    pub policy: ConceptPolicy,
    /// Adam's state.
    pub optim: ModuleOptimizer,
    /// Return statistics.
    pub value_norm: ValueNorm,
    /// Iterations done.
    pub iteration: u64,
    /// Samples done.
    pub global_step: u64,
    device: Device,
    infer_device: Device,
    envs: BatchEnv,
    state: LstmState,
    starts: Vec<f32>,
    rng: Rng,
    layout: LossLayout,
    /// 1 per discrete concept node, 0 per continuous one (the fused loss's layout).
    discrete_nodes: Vec<f32>,
    /// The fused CPU pass, made at the first fused update.
    fused: Option<FusedPass>,
    episode_returns: Vec<f64>,
    episode_lengths: Vec<u64>,
}

impl Ppo {
    /// A fresh run (or, with `resume`, one continuing from a saved iteration and policy).
    pub fn new(
        config: TrainConfig,
        policy: ConceptPolicy,
        device: &Device,
        resume: Option<(u64, u64, ValueNorm, ModuleOptimizer)>,
    ) -> anyhow::Result<Self> {
        config.validate().map_err(anyhow::Error::msg)?;
        let teams = config.teams().map_err(anyhow::Error::msg)?;
        let (iteration, global_step, value_norm, optim) = resume.unwrap_or_else(|| {
            let optim = AdamConfig::new()
                .with_beta_1(config.adam_betas[0])
                .with_beta_2(config.adam_betas[1])
                .with_epsilon(config.adam_eps)
                .init();
            (0, 0, ValueNorm::new(config.value_norm_beta), optim)
        });
        let n_envs = config.n_envs();
        // A resumed run starts fresh episodes from a seed of its own iteration.
        let envs = BatchEnv::new(
            config.game.clone(),
            teams,
            StrategyChoice::Sampled,
            n_envs,
            derive_seed(config.seed, 1_000_000 + iteration),
        )?;
        let rows = n_envs * teams.defenders;
        let infer_device = device.clone().inner();
        let layout = LossLayout::new(policy.schema(), device);
        let mut discrete_nodes = vec![0.0f32; policy.n_concepts()];
        for (offset, len) in policy.loss_layout().0 {
            discrete_nodes[offset..offset + len].fill(1.0);
        }
        if config.update == UpdatePath::Fused && !intervene_policy::device::is_cpu(device) {
            anyhow::bail!(
                "update: the fused update runs on the CPU only; on a GPU use `autodiff` (`--update autodiff`)"
            );
        }
        Ok(Self {
            state: policy.initial_state(rows, &infer_device),
            starts: vec![1.0; rows],
            rng: Rng::new(derive_seed(config.seed, 2_000_000 + iteration)),
            episode_returns: vec![0.0; n_envs],
            episode_lengths: vec![0; n_envs],
            config,
            policy,
            optim,
            value_norm,
            iteration,
            global_step,
            device: device.clone(),
            infer_device,
            envs,
            layout,
            discrete_nodes,
            fused: None,
        })
    }

    /// Rows (env x defender) per rollout.
    pub fn rows(&self) -> usize {
        self.envs.len() * self.envs.n_defenders()
    }

    /// Runs one iteration: a rollout, then the update. Returns its metrics.
    pub fn iterate(&mut self) -> IterationMetrics {
        let t0 = std::time::Instant::now();
        let mut metrics = IterationMetrics::default();
        let batch = self.rollout(&mut metrics);
        let t1 = std::time::Instant::now();
        self.update(&batch, &mut metrics);
        let t2 = std::time::Instant::now();
        self.iteration += 1;
        self.global_step += (batch.rows * batch.seq) as u64;
        metrics.iteration = self.iteration;
        metrics.global_step = self.global_step;
        metrics.env_steps = self.global_step / self.envs.n_defenders().max(1) as u64;
        metrics.rollout_seconds = (t1 - t0).as_secs_f64();
        metrics.update_seconds = (t2 - t1).as_secs_f64();
        metrics.sps = (batch.rows * batch.seq) as f64 / (t2 - t0).as_secs_f64();
        metrics
    }

    fn rollout(&mut self, metrics: &mut IterationMetrics) -> Batch {
        let (rows, seq) = (self.rows(), self.config.seq_len);
        let nd = self.envs.n_defenders();
        let obs_len = self.envs.obs_len();
        let full_len = self.envs.concept_len();
        let schema = self.policy.schema().clone();
        let j = schema.len();
        let hidden = self.policy.config.hidden;
        let infer = self.policy.valid();
        let dev = &self.infer_device;
        let mut b = Batch {
            rows,
            seq,
            obs: vec![0.0; rows * seq * obs_len],
            starts: vec![0.0; rows * seq],
            actions: vec![0; rows * seq],
            logp: vec![0.0; rows * seq],
            values: vec![0.0; rows * seq],
            rewards: vec![0.0; rows * seq],
            dones: vec![false; rows * seq],
            alive: vec![0.0; rows * seq],
            oracle: vec![0.0; rows * seq * j],
            valid: vec![0.0; rows * seq * j],
            init_hidden: to_vec(self.state.hidden.clone()),
            init_cell: to_vec(self.state.cell.clone()),
            last_values: vec![0.0; rows],
        };
        let mut errors = ConceptErrors::default();
        let (mut ended, mut wins, mut return_sum, mut length_sum) = (0u64, 0u64, 0.0f64, 0u64);
        let mut actions = vec![Action::Noop; rows];
        let mut oracle_step = vec![0.0f32; rows * j];
        let mut valid_step = vec![0.0f32; rows * j];
        for t in 0..=seq {
            let obs = Tensor::<3>::from_data(
                TensorData::new(self.envs.obs().to_vec(), [rows, 1, obs_len]),
                dev,
            );
            let starts =
                Tensor::<2>::from_data(TensorData::new(self.starts.clone(), [rows, 1]), dev);
            let out = infer.forward(obs, starts, self.state.clone(), None);
            let values = to_vec(out.value);
            if t == seq {
                b.last_values.copy_from_slice(&values);
                break;
            }
            self.state = out.state;
            let probs = to_vec(softmax(out.logits, 1));
            for r in 0..rows {
                schema.select(
                    &self.envs.concepts()[r * full_len..(r + 1) * full_len],
                    &mut oracle_step[r * j..(r + 1) * j],
                );
                schema.select(
                    &self.envs.concept_masks()[r * full_len..(r + 1) * full_len],
                    &mut valid_step[r * j..(r + 1) * j],
                );
            }
            if let Some(pred) = out.concepts {
                errors.add(&schema, &to_vec(pred), &oracle_step, &valid_step);
            }
            for r in 0..rows {
                let p = &probs[r * Action::COUNT..(r + 1) * Action::COUNT];
                let a = choose(p, Sampling::Sample, &mut self.rng);
                actions[r] = Action::from_index(a);
                let k = r * seq + t;
                b.actions[k] = a as i64;
                b.logp[k] = p[a].max(1e-12).ln();
                b.values[k] = values[r];
                b.starts[k] = self.starts[r];
                b.alive[k] = self.envs.alive()[r] as u8 as f32;
                b.obs[k * obs_len..(k + 1) * obs_len]
                    .copy_from_slice(&self.envs.obs()[r * obs_len..(r + 1) * obs_len]);
                b.oracle[k * j..(k + 1) * j].copy_from_slice(&oracle_step[r * j..(r + 1) * j]);
                b.valid[k * j..(k + 1) * j].copy_from_slice(&valid_step[r * j..(r + 1) * j]);
            }
            self.envs.step(&actions);
            for e in 0..self.envs.len() {
                let done = self.envs.dones()[e];
                let team_reward: f64 = self.envs.rewards()[e * nd..(e + 1) * nd]
                    .iter()
                    .map(|&x| x as f64)
                    .sum::<f64>()
                    / nd as f64;
                self.episode_returns[e] += team_reward;
                self.episode_lengths[e] += 1;
                for d in 0..nd {
                    let r = e * nd + d;
                    let k = r * seq + t;
                    b.rewards[k] = self.envs.rewards()[r];
                    b.dones[k] = done;
                    self.starts[r] = done as u8 as f32;
                }
                if let Some(outcome) = self.envs.finished()[e] {
                    ended += 1;
                    wins += outcome.defenders_win() as u64;
                    return_sum += self.episode_returns[e];
                    length_sum += self.episode_lengths[e];
                    self.episode_returns[e] = 0.0;
                    self.episode_lengths[e] = 0;
                }
            }
        }
        let _ = hidden;
        metrics.episodes = ended;
        if ended > 0 {
            metrics.win_rate = Some(wins as f64 / ended as f64);
            metrics.episodic_return = Some(return_sum / ended as f64);
            metrics.episodic_length = Some(length_sum as f64 / ended as f64);
        }
        metrics.concept_errors = errors
            .means()
            .into_iter()
            .map(|(c, e): (Concept, f64)| (c.name().to_string(), e))
            .collect();
        b
    }

    fn update(&mut self, b: &Batch, m: &mut IterationMetrics) {
        let prepared = self.prepare(b, m);
        let rows = b.rows;
        let mut order: Vec<usize> = (0..rows).collect();
        let mut sums = MinibatchFigures::default();
        let mut count = 0usize;
        let mut first_ratio = None;
        for _epoch in 0..self.config.update_epochs {
            for i in (1..order.len()).rev() {
                order.swap(i, self.rng.below(i + 1));
            }
            for chunk in order.chunks(self.config.minibatch_seqs) {
                let mb = self.minibatch(b, &prepared, chunk);
                let figures = self.step(&mb, &prepared.coefficients, prepared.lr);
                first_ratio.get_or_insert(figures.mean_ratio);
                sums.add(&figures);
                count += 1;
            }
        }
        let c = count.max(1) as f64;
        m.policy_loss = sums.policy_loss / c;
        m.value_loss = sums.value_loss / c;
        m.entropy = sums.entropy / c;
        m.concept_loss = sums.concept_loss / c;
        m.approx_kl = sums.approx_kl / c;
        m.old_approx_kl = sums.old_approx_kl / c;
        m.clipfrac = sums.clipfrac / c;
        m.ratio_start = first_ratio.unwrap_or(1.0);
    }

    /// GAE, ValueNorm and the advantage normalisation of a rollout batch, and the scheduled
    /// coefficients.
    fn prepare(&mut self, b: &Batch, m: &mut IterationMetrics) -> Prepared {
        let cfg = &self.config;
        let (rows, seq) = (b.rows, b.seq);
        let n = rows * seq;
        // GAE on raw (denormalised) values.
        let raw_values: Vec<f32> = b
            .values
            .iter()
            .map(|&v| self.value_norm.denormalize(v))
            .collect();
        let mut advantages = vec![0.0f32; n];
        let mut returns = vec![0.0f32; n];
        for r in 0..rows {
            let s = r * seq..(r + 1) * seq;
            let last = self.value_norm.denormalize(b.last_values[r]);
            gae(
                &b.rewards[s.clone()],
                &raw_values[s.clone()],
                &b.dones[s.clone()],
                last,
                cfg.gamma,
                cfg.gae_lambda,
                &mut advantages[s.clone()],
                &mut returns[s],
            );
        }
        m.explained_variance = explained_variance(&raw_values, &returns);
        self.value_norm.update(&returns);
        let targets: Vec<f32> = returns
            .iter()
            .map(|&x| self.value_norm.normalize(x))
            .collect();
        // Advantages normalised over alive steps.
        let alive_n = b.alive.iter().sum::<f32>().max(1.0);
        let mean = advantages
            .iter()
            .zip(&b.alive)
            .map(|(a, m)| a * m)
            .sum::<f32>()
            / alive_n;
        let var = advantages
            .iter()
            .zip(&b.alive)
            .map(|(a, m)| m * (a - mean) * (a - mean))
            .sum::<f32>()
            / alive_n;
        let std = var.sqrt() + 1e-5;
        let advantages: Vec<f32> = advantages.iter().map(|a| (a - mean) / std).collect();

        let lr = TrainConfig::schedule(cfg.lr, self.global_step, cfg.schedule_steps);
        let ent_coef = TrainConfig::schedule(cfg.ent_coef, self.global_step, cfg.schedule_steps);
        m.learning_rate = lr;
        m.ent_coef = ent_coef;
        let coefficients = LossCoefficients {
            clip_coef: cfg.clip_coef as f32,
            value_clip: cfg.value_clip as f32,
            huber_delta: cfg.huber_delta as f32,
            ent_coef: ent_coef as f32,
            vf_coef: cfg.vf_coef as f32,
            concept_coef: cfg.concept_coef as f32,
            focal_gamma: cfg.focal_gamma as f32,
        };
        Prepared {
            advantages,
            targets,
            coefficients,
            lr,
        }
    }

    /// The sequences `chunk` of the batch, gathered.
    fn minibatch(&self, b: &Batch, prepared: &Prepared, chunk: &[usize]) -> MinibatchData {
        let seq = b.seq;
        let obs_len = b.obs.len() / (b.rows * seq);
        let j = self.policy.n_concepts();
        let hidden = self.policy.config.hidden;
        let gather = |src: &[f32], width: usize| -> Vec<f32> {
            let mut out = Vec::with_capacity(chunk.len() * seq * width);
            for &r in chunk {
                out.extend_from_slice(&src[r * seq * width..(r + 1) * seq * width]);
            }
            out
        };
        let mut actions = Vec::with_capacity(chunk.len() * seq);
        for &r in chunk {
            actions.extend_from_slice(&b.actions[r * seq..(r + 1) * seq]);
        }
        MinibatchData {
            sequences: chunk.len(),
            seq,
            obs_len,
            obs: gather(&b.obs, obs_len),
            starts: gather(&b.starts, 1),
            hidden: gather_rows(&b.init_hidden, chunk, hidden),
            cell: gather_rows(&b.init_cell, chunk, hidden),
            actions,
            old_logp: gather(&b.logp, 1),
            advantages: gather(&prepared.advantages, 1),
            target: gather(&prepared.targets, 1),
            old_value: gather(&b.values, 1),
            alive: gather(&b.alive, 1),
            oracle: gather(&b.oracle, j),
            valid: gather(&b.valid, j),
        }
    }

    /// One minibatch update on the configured path: gradients, the global clip, Adam; returns its
    /// losses and debug figures.
    fn step(&mut self, mb: &MinibatchData, k: &LossCoefficients, lr: f64) -> MinibatchFigures {
        let (grads, figures) = match self.config.update {
            UpdatePath::Fused => {
                let (mut grads, figures) = self.fused_gradients(mb, k);
                let norm = grads.squared_norm().sqrt();
                if norm > self.config.max_grad_norm {
                    grads.scale((self.config.max_grad_norm / (norm + 1e-6)) as f32);
                }
                (
                    grads.gradients(&self.policy.net, &self.infer_device),
                    figures,
                )
            }
            UpdatePath::Autodiff => {
                let (grads, figures) = self.autodiff_gradients(mb, k);
                (
                    clip_global_norm(&self.policy.net, grads, self.config.max_grad_norm),
                    figures,
                )
            }
        };
        let net = self.policy.net.clone();
        self.policy.net = self.optim.step(lr, net, grads);
        figures
    }

    /// Runs a rollout and returns the gradients of its first minibatch's loss (before the clip)
    /// by both paths, with their figures, without changing the policy's parameters: the check
    /// that the fused update is the autodiff update (`tests/fused_update.rs`).
    #[doc(hidden)]
    pub fn probe_gradients(&mut self) -> [(Params, MinibatchFigures); 2] {
        let mut m = IterationMetrics::default();
        let b = self.rollout(&mut m);
        let prepared = self.prepare(&b, &mut m);
        let chunk: Vec<usize> = (0..self.config.minibatch_seqs.min(b.rows)).collect();
        let mb = self.minibatch(&b, &prepared, &chunk);
        let fused = self.fused_gradients(&mb, &prepared.coefficients);
        let (grads, figures) = self.autodiff_gradients(&mb, &prepared.coefficients);
        [
            fused,
            (Params::from_gradients(&grads, &self.policy.net), figures),
        ]
    }
}

/// A rollout batch's advantages and value targets, and the scheduled coefficients.
struct Prepared {
    advantages: Vec<f32>,
    targets: Vec<f32>,
    coefficients: LossCoefficients,
    lr: f64,
}

/// One minibatch, gathered from the rollout batch: `sequences` rows of `seq` steps.
struct MinibatchData {
    sequences: usize,
    seq: usize,
    obs_len: usize,
    obs: Vec<f32>,
    starts: Vec<f32>,
    hidden: Vec<f32>,
    cell: Vec<f32>,
    actions: Vec<i64>,
    old_logp: Vec<f32>,
    advantages: Vec<f32>,
    target: Vec<f32>,
    old_value: Vec<f32>,
    alive: Vec<f32>,
    oracle: Vec<f32>,
    valid: Vec<f32>,
}

/// Rows `chunk` of a `[rows, width]` matrix.
fn gather_rows(src: &[f32], chunk: &[usize], width: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(chunk.len() * width);
    for &r in chunk {
        out.extend_from_slice(&src[r * width..(r + 1) * width]);
    }
    out
}

impl Ppo {
    /// A minibatch's gradients by the fused CPU pass (updating IterNorm's running statistics),
    /// with the figures of [`Ppo::step`].
    fn fused_gradients(
        &mut self,
        mb: &MinibatchData,
        k: &LossCoefficients,
    ) -> (Params, MinibatchFigures) {
        let pass = match &mut self.fused {
            Some(pass) => {
                pass.reload(&self.policy);
                pass
            }
            None => self
                .fused
                .insert(FusedPass::new(&self.policy, self.config.update_threads)),
        };
        let mut tape = pass.forward(&Minibatch {
            sequences: mb.sequences,
            seq_len: mb.seq,
            obs: &mb.obs,
            starts: &mb.starts,
            hidden: &mb.hidden,
            cell: &mb.cell,
        });
        update_running_statistics(&self.policy, &tape.mean, &tape.whitening);
        let j = self.policy.n_concepts();
        let loss = ppo_loss(
            &tape.logits(),
            &tape.value(),
            &tape.predicted(j),
            &LossTargets {
                actions: &mb.actions,
                old_logp: &mb.old_logp,
                advantages: &mb.advantages,
                target: &mb.target,
                old_value: &mb.old_value,
                alive: &mb.alive,
                oracle: &mb.oracle,
                valid: &mb.valid,
                discrete: &self.discrete_nodes,
            },
            k,
        );
        let grads = pass.backward(&mut tape, &loss.d_logits, &loss.d_value, &loss.d_predicted);
        (grads, loss.figures)
    }

    /// A minibatch's gradients through burn's autodiff graph (any device; updating IterNorm's
    /// running statistics), with the figures of [`Ppo::step`].
    fn autodiff_gradients(
        &mut self,
        mb: &MinibatchData,
        k: &LossCoefficients,
    ) -> (GradientsParams, MinibatchFigures) {
        let dev = self.device.clone();
        let (seqs, seq, hidden) = (mb.sequences, mb.seq, self.policy.config.hidden);
        let rows_mb = seqs * seq;
        let j = self.policy.n_concepts();
        let t1 =
            |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [rows_mb, 1]), &dev);
        let obs = Tensor::<3>::from_data(
            TensorData::new(mb.obs.clone(), [seqs, seq, mb.obs_len]),
            &dev,
        );
        let starts = Tensor::<2>::from_data(TensorData::new(mb.starts.clone(), [seqs, seq]), &dev);
        let state = LstmState {
            hidden: Tensor::from_data(TensorData::new(mb.hidden.clone(), [seqs, hidden]), &dev),
            cell: Tensor::from_data(TensorData::new(mb.cell.clone(), [seqs, hidden]), &dev),
        };
        let actions =
            Tensor::<2, Int>::from_data(TensorData::new(mb.actions.clone(), [rows_mb, 1]), &dev);
        let old_logp = t1(&mb.old_logp);
        let advantages = t1(&mb.advantages);
        let target = t1(&mb.target);
        let old_value = t1(&mb.old_value);
        let mask = t1(&mb.alive);
        let mask_sum = mask.clone().sum().add_scalar(1e-8);
        let (clip, value_clip, delta) = (
            k.clip_coef as f64,
            k.value_clip as f64,
            k.huber_delta as f64,
        );

        let out = self.policy.forward(obs, starts, state, None);
        let logp_all = log_softmax(out.logits, 1);
        let logp = logp_all.clone().gather(1, actions);
        let log_ratio = logp.sub(old_logp);
        let ratio = log_ratio.clone().exp();
        let surr1 = ratio.clone().mul(advantages.clone());
        let surr2 = ratio.clone().clamp(1.0 - clip, 1.0 + clip).mul(advantages);
        let policy_loss = surr1
            .min_pair(surr2)
            .mul(mask.clone())
            .sum()
            .div(mask_sum.clone())
            .neg();
        let entropy = logp_all
            .clone()
            .exp()
            .mul(logp_all)
            .sum_dim(1)
            .neg()
            .mul(mask.clone())
            .sum()
            .div(mask_sum.clone());
        let value = out.value;
        let clipped = old_value
            .clone()
            .add(value.clone().sub(old_value).clamp(-value_clip, value_clip));
        let value_loss = huber(target.clone().sub(value), delta)
            .max_pair(huber(target.sub(clipped), delta))
            .mean();
        let concept = match &out.concepts {
            Some(pred) => {
                let oracle =
                    Tensor::<2>::from_data(TensorData::new(mb.oracle.clone(), [rows_mb, j]), &dev);
                let valid =
                    Tensor::<2>::from_data(TensorData::new(mb.valid.clone(), [rows_mb, j]), &dev);
                concept_loss(
                    pred.clone(),
                    oracle,
                    valid,
                    &self.layout,
                    k.focal_gamma as f64,
                )
            }
            None => Tensor::zeros([1], &dev),
        };
        let loss = policy_loss
            .clone()
            .sub(entropy.clone().mul_scalar(k.ent_coef as f64))
            .add(value_loss.clone().mul_scalar(k.vf_coef as f64))
            .add(concept.clone().mul_scalar(k.concept_coef as f64));
        let grads = GradientsParams::from_grads(loss.backward(), &self.policy.net);

        // Debug figures, off the graph.
        let lr_ = log_ratio.detach();
        let r_ = ratio.detach();
        let ms = mask_sum.into_scalar::<f32>() as f64;
        let masked_mean = |t: Tensor<2>| t.mul(mask.clone()).sum().into_scalar::<f32>() as f64 / ms;
        let approx_kl = masked_mean(r_.clone().sub_scalar(1.0).sub(lr_.clone()));
        let old_kl = masked_mean(lr_.neg());
        let clipfrac = masked_mean(r_.clone().sub_scalar(1.0).abs().greater_elem(clip).float());
        let figures = MinibatchFigures {
            policy_loss: policy_loss.into_scalar::<f32>() as f64,
            value_loss: value_loss.into_scalar::<f32>() as f64,
            entropy: entropy.into_scalar::<f32>() as f64,
            concept_loss: concept.into_scalar::<f32>() as f64,
            approx_kl,
            old_approx_kl: old_kl,
            clipfrac,
            mean_ratio: masked_mean(r_),
        };
        (grads, figures)
    }
}

/// Huber loss of a residual, elementwise.
fn huber(d: Tensor<2>, delta: f64) -> Tensor<2> {
    let a = d.abs();
    let quad = a.clone().clamp_max(delta);
    let lin = a.sub(quad.clone());
    quad.powf_scalar(2.0)
        .mul_scalar(0.5)
        .add(lin.mul_scalar(delta))
}

/// 1 - Var(returns - values) / Var(returns).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len().max(1) as f64;
    let mean = |xs: &mut dyn Iterator<Item = f64>| xs.sum::<f64>() / n;
    let mr = mean(&mut returns.iter().map(|&x| x as f64));
    let var_r = mean(&mut returns.iter().map(|&x| (x as f64 - mr).powi(2)));
    let md = mean(&mut returns.iter().zip(values).map(|(&r, &v)| (r - v) as f64));
    let var_d = mean(
        &mut returns
            .iter()
            .zip(values)
            .map(|(&r, &v)| ((r - v) as f64 - md).powi(2)),
    );
    if var_r < 1e-12 {
        f64::NAN
    } else {
        1.0 - var_d / var_r
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 tensor")
}

/// Scales all gradients by one factor so that their global L2 norm is at most `max_norm`.
pub fn clip_global_norm<M: Module>(
    module: &M,
    mut grads: GradientsParams,
    max_norm: f64,
) -> GradientsParams {
    struct SquaredNorm<'a> {
        grads: &'a GradientsParams,
        parts: Vec<Tensor<1>>,
    }
    impl ModuleVisitor for SquaredNorm<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                self.parts.push(g.powf_scalar(2.0).sum());
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f64,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g.mul_scalar(self.factor));
            }
        }
    }
    let mut norm = SquaredNorm {
        grads: &grads,
        parts: Vec::new(),
    };
    module.visit(&mut norm);
    if norm.parts.is_empty() {
        return grads;
    }
    let total = Tensor::cat(norm.parts, 0).sum().into_scalar::<f32>() as f64;
    let total = total.sqrt();
    if total > max_norm {
        module.visit(&mut Scale {
            grads: &mut grads,
            factor: max_norm / (total + 1e-6),
        });
    }
    grads
}
