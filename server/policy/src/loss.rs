//! The concept loss (game.md section 8, paper Section 4.1): focal loss (Lin et al. 2017,
//! gamma = 2) on each discrete group's softmax against the oracle's one-hot, mean squared error on
//! each continuous concept node, both on the concepts after IterNorm; and the concept errors the
//! paper reports (1 - accuracy for discrete concepts, MSE for continuous ones).
//!
//! As in appendix B, the loss is summed over the concept units (a discrete group or a continuous
//! node), then averaged over rows. A tagged agent's constant concepts carry nothing to learn: a
//! validity mask ([`intervene_sim::Env::write_concept_mask`]) leaves them out of the loss and out of
//! the reported concept errors.

use burn::tensor::{Device, Tensor, TensorData};
use intervene_sim::{Concept, ConceptKind, ConceptSchema};
use std::collections::BTreeMap;

/// Focal loss of probabilities against one-hot targets, averaged over rows.
///
/// # Shapes
/// - probs, onehot: `[rows, classes]`
/// - output: `[1]`
pub fn focal(probs: Tensor<2>, onehot: Tensor<2>, gamma: f64) -> Tensor<1> {
    let modulating = probs.clone().neg().add_scalar(1.0).powf_scalar(gamma);
    onehot
        .mul(modulating)
        .mul(probs.clamp_min(1e-7).log())
        .neg()
        .sum_dim(1)
        .mean()
}

/// Masks that split a layout's nodes into discrete and continuous ones.
#[derive(Clone, Debug)]
pub struct LossLayout {
    discrete: Tensor<2>,
    continuous: Tensor<2>,
}

impl LossLayout {
    /// For `schema`, on `device`.
    pub fn new(schema: &ConceptSchema, device: &Device) -> Self {
        let j = schema.len();
        let mut d = vec![0.0f32; j];
        let mut c = vec![0.0f32; j];
        for g in &schema.groups {
            let target = if g.kind == ConceptKind::Discrete {
                &mut d
            } else {
                &mut c
            };
            target[g.offset..g.offset + g.len]
                .iter_mut()
                .for_each(|x| *x = 1.0);
        }
        Self {
            discrete: Tensor::from_data(TensorData::new(d, [1, j]), device),
            continuous: Tensor::from_data(TensorData::new(c, [1, j]), device),
        }
    }
}

/// The concept loss of predicted concepts against the oracle's: summed over units, averaged over
/// rows; nodes where `valid` is 0 (a tagged agent's constants) add nothing.
///
/// # Shapes
/// - predicted, oracle, valid: `[rows, j]`
/// - output: `[1]`
pub fn concept_loss(
    predicted: Tensor<2>,
    oracle: Tensor<2>,
    valid: Tensor<2>,
    layout: &LossLayout,
    gamma: f64,
) -> Tensor<1> {
    let modulating = predicted.clone().neg().add_scalar(1.0).powf_scalar(gamma);
    let focal = oracle
        .clone()
        .mul(modulating)
        .mul(predicted.clone().clamp_min(1e-7).log())
        .neg()
        .mul(layout.discrete.clone());
    let squared = predicted
        .sub(oracle)
        .powf_scalar(2.0)
        .mul(layout.continuous.clone());
    focal.add(squared).mul(valid).sum_dim(1).mean()
}

/// Running tallies of concept errors, per concept: 1 - accuracy (discrete, per group) or MSE
/// (continuous, per node).
#[derive(Clone, Debug, Default)]
pub struct ConceptErrors {
    tallies: BTreeMap<Concept, (f64, u64)>,
}

impl ConceptErrors {
    /// Adds rows of predicted and oracle concepts (`[rows, j]` flattened) laid out by `schema`;
    /// a group whose first node is 0 in `valid` (same shape; a tagged agent's constant) is left
    /// out. An empty `valid` counts every group.
    pub fn add(
        &mut self,
        schema: &ConceptSchema,
        predicted: &[f32],
        oracle: &[f32],
        valid: &[f32],
    ) {
        let j = schema.len();
        if j == 0 {
            return;
        }
        for (r, (p, o)) in predicted
            .chunks_exact(j)
            .zip(oracle.chunks_exact(j))
            .enumerate()
        {
            for g in &schema.groups {
                if !valid.is_empty() && valid[r * j + g.offset] == 0.0 {
                    continue;
                }
                let (ps, os) = (
                    &p[g.offset..g.offset + g.len],
                    &o[g.offset..g.offset + g.len],
                );
                let err = match g.kind {
                    ConceptKind::Discrete => (argmax(ps) != argmax(os)) as u8 as f64,
                    ConceptKind::Continuous => ((ps[0] - os[0]) as f64).powi(2),
                };
                let t = self.tallies.entry(g.concept).or_default();
                t.0 += err;
                t.1 += 1;
            }
        }
    }

    /// Mean error per concept.
    pub fn means(&self) -> BTreeMap<Concept, f64> {
        self.tallies
            .iter()
            .map(|(c, (s, n))| (*c, s / (*n).max(1) as f64))
            .collect()
    }

    /// Merges another tally.
    pub fn merge(&mut self, other: &ConceptErrors) {
        for (c, (s, n)) in &other.tallies {
            let t = self.tallies.entry(*c).or_default();
            t.0 += s;
            t.1 += n;
        }
    }
}

pub use intervene_sim::concepts::argmax;
