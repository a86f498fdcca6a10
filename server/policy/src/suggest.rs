//! The suggestion rule (issue "Rewind, branch and blame", item 5; beyond the paper, whose
//! Section 6 has a human or the oracle choose what to correct): which concept group an operator
//! should check next, from what the model itself knows, never the truth of the step or the
//! future.
//!
//! A group's score is its uncertainty times how far forcing it could move the defender's action
//! distribution ([`crate::PolicyAgent::group_shifts`]). A discrete group's uncertainty is
//! 1 - its largest probability (its argmax is wrong with that probability when the model is
//! calibrated); the models have no error head for continuous concepts, so a continuous group's
//! is its concept's miss rate ([`MissRates`]) measured on calibration episodes of the same game.
//! The study's budget curves test the rule against uncertainty-picked and random groups
//! ([`crate::agent::BudgetPick::Suggestion`]); the dashboard marks its pick live.

use crate::agent::{play_episodes, Sampling};
use crate::model::ConceptPolicy;
use burn::tensor::Device;
use intervene_sim::OracleTolerance;
use intervene_sim::{Concept, ConceptGroup, ConceptKind, ConceptSchema, Env, OracleMode};
use std::collections::BTreeMap;

/// Episodes played at once by [`calibrate`], through one batched forward pass.
const CALIBRATION_LANES: usize = 32;

/// Per concept, how often the plain model mispredicts a group of it (outside
/// [`OracleTolerance::default`] for a continuous one), counted over the groups that carry a true
/// value (a tagged agent's constant is left out, as the concept errors leave it out).
#[derive(Clone, Debug, Default)]
pub struct MissRates {
    /// Per concept: (missed, counted).
    counts: BTreeMap<Concept, (u64, u64)>,
    row_mask: Vec<f32>,
}

impl MissRates {
    /// Counts one step of every row: `predicted`, `oracle` and `valid` are `[rows * j]` in
    /// `schema`'s layout.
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
        self.row_mask.resize(j, 0.0);
        for d in 0..predicted.len() / j {
            let span = d * j..(d + 1) * j;
            schema.oracle_mask(
                OracleMode::Corrective,
                &schema.concepts,
                OracleTolerance::default(),
                &predicted[span.clone()],
                &oracle[span],
                &mut self.row_mask,
            );
            for g in schema
                .groups
                .iter()
                .filter(|g| valid[d * j + g.offset] != 0.0)
            {
                let e = self.counts.entry(g.concept).or_default();
                e.0 += (self.row_mask[g.offset] != 0.0) as u64;
                e.1 += 1;
            }
        }
    }

    /// The miss rate of every concept counted.
    pub fn rates(&self) -> BTreeMap<Concept, f64> {
        self.counts
            .iter()
            .map(|(&c, &(m, n))| (c, m as f64 / n.max(1) as f64))
            .collect()
    }
}

/// The plain model's miss rates on `env`'s game over the episodes `seeds` (sampled actions, no
/// intervention).
pub fn calibrate(
    policy: &ConceptPolicy,
    env: &Env,
    seeds: &[u64],
    device: &Device,
) -> BTreeMap<Concept, f64> {
    let schema = policy.schema().clone();
    let mut misses = MissRates::default();
    play_episodes(
        policy,
        env,
        CALIBRATION_LANES,
        seeds,
        Sampling::Sample,
        None,
        None,
        device,
        |_, _, step| misses.add(&schema, &step.predicted, &step.oracle, &step.valid),
    );
    misses.rates()
}

/// How likely one row's group is to be wrong: a discrete group's 1 - its largest predicted
/// probability, a continuous group's concept's miss rate in `continuous_miss` (1 where missing).
pub fn group_uncertainty(
    g: &ConceptGroup,
    predicted_row: &[f32],
    continuous_miss: &BTreeMap<Concept, f64>,
) -> f64 {
    match g.kind {
        ConceptKind::Discrete => {
            let p = &predicted_row[g.offset..g.offset + g.len];
            1.0 - p.iter().copied().fold(f32::MIN, f32::max) as f64
        }
        ConceptKind::Continuous => continuous_miss.get(&g.concept).copied().unwrap_or(1.0),
    }
}

/// The group the rule suggests checking.
#[derive(Clone, Debug, PartialEq)]
pub struct Suggestion {
    /// Defender row.
    pub row: usize,
    /// Index into the schema's groups.
    pub group: usize,
    /// [`group_uncertainty`].
    pub uncertainty: f64,
    /// Its [`crate::PolicyAgent::group_shifts`] entry.
    pub shift: f64,
}

impl Suggestion {
    /// Uncertainty times shift: what the rule ranks by.
    pub fn score(&self) -> f64 {
        self.uncertainty * self.shift
    }
}

/// The one group of all rows the rule picks at a step, or `None` where every score is 0.
/// `predicted`, `forced` and `valid` are the step's `[rows * j]` ([`crate::AgentStep`]),
/// `shifts` its `[rows * groups]` [`crate::PolicyAgent::group_shifts`]. Groups already forced
/// (by an operator or the oracle) and groups without a true value (about a tagged agent, which
/// the observation shows) are not candidates; ties go to the earlier row, then group.
pub fn suggest(
    schema: &ConceptSchema,
    predicted: &[f32],
    forced: &[f32],
    valid: &[f32],
    shifts: &[f64],
    continuous_miss: &BTreeMap<Concept, f64>,
) -> Option<Suggestion> {
    let (j, groups) = (schema.len(), schema.groups.len());
    if j == 0 {
        return None;
    }
    let mut best: Option<Suggestion> = None;
    for row in 0..predicted.len() / j {
        let span = row * j..(row + 1) * j;
        let (predicted, forced, valid) = (
            &predicted[span.clone()],
            &forced[span.clone()],
            &valid[span],
        );
        for (gi, g) in schema.groups.iter().enumerate() {
            let nodes = g.offset..g.offset + g.len;
            if forced[nodes].iter().any(|&m| m != 0.0) || valid[g.offset] == 0.0 {
                continue;
            }
            let s = Suggestion {
                row,
                group: gi,
                uncertainty: group_uncertainty(g, predicted, continuous_miss),
                shift: shifts[row * groups + gi],
            };
            if s.score() > best.as_ref().map_or(0.0, Suggestion::score) {
                best = Some(s);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_suggestion_is_the_largest_uncertainty_times_shift_among_free_groups() {
        // 2 defenders, 2 opponents, Range (2 groups of 2 nodes) and Position (2 continuous).
        let schema = ConceptSchema::new(2, &[Concept::Range, Concept::Position]);
        let row = [0.95, 0.05, 0.45, 0.55, 0.0, 0.0];
        let predicted: Vec<f32> = row.iter().chain(&row).copied().collect();
        let miss: BTreeMap<Concept, f64> = [(Concept::Position, 0.3)].into_iter().collect();
        let (none, valid) = (vec![0.0f32; 12], vec![1.0f32; 12]);
        // Per row and group: Range 1, Range 2, Position 1, Position 2.
        let shifts = [0.9, 0.05, 0.1, 0.1, 0.2, 0.5, 0.6, 0.1];
        let s = suggest(&schema, &predicted, &none, &valid, &shifts, &miss).unwrap();
        // Row 1's Range 2 (0.45 x 0.5 = 0.225) beats its Position 1 (0.3 x 0.6) and row 0's
        // Range 1 (0.05 x 0.9).
        assert_eq!((s.row, s.group), (1, 1));
        assert!((s.uncertainty - 0.45).abs() < 1e-6 && (s.score() - 0.225).abs() < 1e-6);
        // A group already forced is no candidate, nor one without a true value.
        let mut forced = none.clone();
        forced[6 + 2] = 1.0;
        let s = suggest(&schema, &predicted, &forced, &valid, &shifts, &miss).unwrap();
        assert_eq!((s.row, s.group), (1, 2), "Position 1 of row 1: 0.3 x 0.6");
        let mut gone = valid.clone();
        gone[6 + 4] = 0.0;
        let s = suggest(&schema, &predicted, &forced, &gone, &shifts, &miss).unwrap();
        assert_eq!((s.row, s.group), (0, 0), "Range 1 of row 0: 0.05 x 0.9");
        // Nothing moves the actions: nothing to suggest.
        assert_eq!(
            suggest(&schema, &predicted, &none, &valid, &[0.0; 8], &miss),
            None
        );
        // A model without concepts has none.
        let empty = ConceptSchema::new(2, &[]);
        assert_eq!(suggest(&empty, &[], &[], &[], &[], &miss), None);
    }

    #[test]
    fn miss_rates_count_mispredicted_groups_that_carry_a_true_value() {
        let schema = ConceptSchema::new(2, &[Concept::Range, Concept::Position]);
        let mut m = MissRates::default();
        // Range 1 wrong, Range 2 right; Position 1 off by 0.5 (a miss), Position 2 exact.
        let pred = [0.9, 0.1, 0.1, 0.9, 0.0, 0.2];
        let truth = [0.0, 1.0, 0.0, 1.0, 0.5, 0.2];
        m.add(&schema, &pred, &truth, &[1.0; 6]);
        // A second step where opponent 2's groups are a tagged agent's constants.
        m.add(&schema, &pred, &truth, &[1.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
        let r = m.rates();
        assert_eq!(r[&Concept::Range], 2.0 / 3.0);
        assert_eq!(r[&Concept::Position], 2.0 / 3.0);
    }
}
