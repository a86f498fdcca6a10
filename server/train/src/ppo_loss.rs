//! The PPO minibatch loss of ppo.rs written on flat vectors, with its gradients with respect to
//! the network's outputs, for the fused CPU update ([`intervene_policy::fused`]).
//!
//! The same terms and the same masking as the burn graph in `Ppo::update` (MAPPO `r_mappo.py`,
//! CleanRL `ppo.md`, the paper's concept loss of appendix B): the clipped surrogate and the entropy
//! averaged over alive steps, the clipped Huber value loss averaged over all steps, the focal and
//! squared concept loss summed over valid nodes and averaged over steps, and
//! loss = policy - ent_coef * entropy + vf_coef * value + concept_coef * concept.
//! `tests/fused_update.rs` checks it against the burn graph, gradients included.

use intervene_sim::Action;

/// The loss's coefficients and clips (from [`crate::TrainConfig`] and the schedules).
#[derive(Clone, Copy, Debug)]
pub struct LossCoefficients {
    /// PPO ratio clip.
    pub clip_coef: f32,
    /// Value clip (normalised units).
    pub value_clip: f32,
    /// Huber delta.
    pub huber_delta: f32,
    /// Entropy coefficient (scheduled).
    pub ent_coef: f32,
    /// Value loss coefficient.
    pub vf_coef: f32,
    /// Concept loss coefficient.
    pub concept_coef: f32,
    /// Focal loss gamma.
    pub focal_gamma: f32,
}

/// One minibatch's targets, each per row (`[rows]`) or per row and concept node (`[rows, j]`).
#[derive(Clone, Copy, Debug)]
pub struct LossTargets<'a> {
    /// Actions taken.
    pub actions: &'a [i64],
    /// Their log-probabilities at the rollout.
    pub old_logp: &'a [f32],
    /// Normalised advantages.
    pub advantages: &'a [f32],
    /// Normalised value targets.
    pub target: &'a [f32],
    /// Value estimates at the rollout.
    pub old_value: &'a [f32],
    /// 1 where the defender was alive.
    pub alive: &'a [f32],
    /// The oracle's concepts, `[rows, j]`.
    pub oracle: &'a [f32],
    /// 1 where the oracle's concept carries information, `[rows, j]`.
    pub valid: &'a [f32],
    /// 1 for a discrete concept node, 0 for a continuous one, `[j]`.
    pub discrete: &'a [f32],
}

/// One minibatch update's losses and debug figures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MinibatchFigures {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Mean entropy.
    pub entropy: f64,
    /// Concept loss.
    pub concept_loss: f64,
    /// k3 estimate of KL(old || new).
    pub approx_kl: f64,
    /// -log ratio estimate of KL.
    pub old_approx_kl: f64,
    /// Fraction of alive samples whose ratio was clipped.
    pub clipfrac: f64,
    /// Mean importance ratio over alive samples.
    pub mean_ratio: f64,
}

impl MinibatchFigures {
    /// Adds every figure of `other`.
    pub(crate) fn add(&mut self, other: &Self) {
        self.policy_loss += other.policy_loss;
        self.value_loss += other.value_loss;
        self.entropy += other.entropy;
        self.concept_loss += other.concept_loss;
        self.approx_kl += other.approx_kl;
        self.old_approx_kl += other.old_approx_kl;
        self.clipfrac += other.clipfrac;
        self.mean_ratio += other.mean_ratio;
    }

    /// The figures in a fixed order, with their names (for tests that compare two updates).
    pub fn named(&self) -> [(&'static str, f64); 8] {
        [
            ("policy loss", self.policy_loss),
            ("value loss", self.value_loss),
            ("entropy", self.entropy),
            ("concept loss", self.concept_loss),
            ("approx_kl", self.approx_kl),
            ("old_approx_kl", self.old_approx_kl),
            ("clipfrac", self.clipfrac),
            ("mean ratio", self.mean_ratio),
        ]
    }
}

/// The loss's parts, its debug figures and its gradients.
#[derive(Clone, Debug, Default)]
pub struct LossOutput {
    /// The loss's parts and debug figures.
    pub figures: MinibatchFigures,
    /// dL/dlogits, `[rows, 6]`.
    pub d_logits: Vec<f32>,
    /// dL/dvalue, `[rows]`.
    pub d_value: Vec<f32>,
    /// dL/dconcepts, `[rows, j]`.
    pub d_predicted: Vec<f32>,
}

/// Huber loss of a residual, and its derivative.
fn huber(d: f32, delta: f32) -> (f32, f32) {
    let a = d.abs();
    let quad = a.min(delta);
    (
        0.5 * quad * quad + delta * (a - quad),
        d.clamp(-delta, delta),
    )
}

/// The loss of `logits` (`[rows, 6]`), `value` (`[rows]`) and `predicted` (`[rows, j]`, empty for
/// base) against `t`.
pub fn ppo_loss(
    logits: &[f32],
    value: &[f32],
    predicted: &[f32],
    t: &LossTargets,
    k: &LossCoefficients,
) -> LossOutput {
    let a_n = Action::COUNT;
    let rows = value.len();
    let j = t.discrete.len();
    assert_eq!(logits.len(), rows * a_n);
    assert_eq!(predicted.len(), rows * j);
    let mask_sum = t.alive.iter().sum::<f32>() + 1e-8;
    let mut out = LossOutput {
        d_logits: vec![0.0; rows * a_n],
        d_value: vec![0.0; rows],
        d_predicted: vec![0.0; rows * j],
        ..LossOutput::default()
    };
    let (mut policy, mut entropy, mut value_loss, mut concept) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let (mut kl, mut old_kl, mut clipped, mut ratios) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut logp = [0.0f32; Action::COUNT];
    let mut p = [0.0f32; Action::COUNT];
    for r in 0..rows {
        let z = &logits[r * a_n..(r + 1) * a_n];
        let max = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let lse = max + z.iter().map(|x| (x - max).exp()).sum::<f32>().ln();
        for i in 0..a_n {
            logp[i] = z[i] - lse;
            p[i] = logp[i].exp();
        }
        let action = t.actions[r] as usize;
        let m = t.alive[r] / mask_sum;
        let log_ratio = logp[action] - t.old_logp[r];
        let ratio = log_ratio.exp();
        let adv = t.advantages[r];
        let surr1 = ratio * adv;
        let inside = ratio > 1.0 - k.clip_coef && ratio < 1.0 + k.clip_coef;
        let surr2 = ratio.clamp(1.0 - k.clip_coef, 1.0 + k.clip_coef) * adv;
        policy -= (surr1.min(surr2) * m) as f64;
        // d(-min(surr1, surr2) m)/d logp_a
        let d_surr = if surr1 <= surr2 || inside { adv } else { 0.0 };
        let d_logp_a = -m * d_surr * ratio;
        let h: f32 = -(0..a_n).map(|i| p[i] * logp[i]).sum::<f32>();
        entropy += (h * m) as f64;
        let dz = &mut out.d_logits[r * a_n..(r + 1) * a_n];
        for i in 0..a_n {
            let onehot = (i == action) as u8 as f32;
            // -ent_coef * m * dH/dz_i, with dH/dz_i = -p_i (log p_i + H)
            dz[i] = d_logp_a * (onehot - p[i]) + k.ent_coef * m * p[i] * (logp[i] + h);
        }
        kl += ((ratio - 1.0 - log_ratio) * m) as f64;
        old_kl += (-log_ratio * m) as f64;
        clipped += (((ratio - 1.0).abs() > k.clip_coef) as u8 as f32 * m) as f64;
        ratios += (ratio * m) as f64;

        // Value: max of the plain and the clipped Huber loss, averaged over all rows.
        let (v, old) = (value[r], t.old_value[r]);
        let v_clipped = old + (v - old).clamp(-k.value_clip, k.value_clip);
        let (h1, g1) = huber(t.target[r] - v, k.huber_delta);
        let (h2, g2) = huber(t.target[r] - v_clipped, k.huber_delta);
        let inside_v = (v - old).abs() < k.value_clip;
        let (hv, dv) = if h1 >= h2 {
            (h1, -g1)
        } else {
            (h2, if inside_v { -g2 } else { 0.0 })
        };
        value_loss += hv as f64;
        out.d_value[r] = k.vf_coef * dv / rows as f32;

        // Concepts: focal on discrete nodes, squared error on continuous ones, valid nodes only.
        for c in 0..j {
            let (pc, o, valid) = (
                predicted[r * j + c],
                t.oracle[r * j + c],
                t.valid[r * j + c],
            );
            let (loss, grad) = if t.discrete[c] > 0.0 {
                let q = 1.0 - pc;
                let clamped = pc.max(1e-7);
                let log = clamped.ln();
                let modulating = q.powf(k.focal_gamma);
                let d_mod = -k.focal_gamma * q.powf(k.focal_gamma - 1.0);
                let d_log = if pc > 1e-7 { 1.0 / pc } else { 0.0 };
                (
                    -o * modulating * log,
                    -o * (d_mod * log + modulating * d_log),
                )
            } else {
                ((pc - o) * (pc - o), 2.0 * (pc - o))
            };
            concept += (loss * valid) as f64;
            out.d_predicted[r * j + c] = k.concept_coef * grad * valid / rows as f32;
        }
    }
    let n = rows.max(1) as f64;
    out.figures = MinibatchFigures {
        policy_loss: policy,
        value_loss: value_loss / n,
        entropy,
        concept_loss: concept / n,
        approx_kl: kl,
        old_approx_kl: old_kl,
        clipfrac: clipped,
        mean_ratio: ratios,
    };
    out
}
