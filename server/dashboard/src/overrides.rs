//! Operator overrides and the oracle. Operator overrides become the (mask, values) pair over
//! concept nodes that the model's intervention path takes (paper Section 4.3); the oracle is the
//! paper's (Section 6): handed to the policy agent with its mode, it sees the predicted concepts
//! and, in the default corrective mode, replaces only the mispredicted groups (overwrite mode
//! replaces every chosen group). Operator overrides win over the oracle on the nodes they share.

use crate::protocol::{OverrideItem, OverrideMode};
use intervene_policy::agent::Oracle;
use intervene_policy::NodeOverrides;
use intervene_sim::Named;
use intervene_sim::{Concept, ConceptError, ConceptSchema, ConceptValue, OracleMode};

/// Overrides and oracle groups in force in a session.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// Operator overrides, one per (defender, concept, opponent), each with the nodes it sets.
    forced: Vec<Forced>,
    /// Concepts the oracle watches (set to their true values when mispredicted, or always).
    pub oracle: Vec<Concept>,
    /// How the oracle intervenes: corrective (the paper's protocol, the default) or overwrite.
    pub oracle_mode: OracleMode,
}

/// One operator override and the `(node, value)` pairs of its defender's row that it sets,
/// encoded once when it was set (the model, and so the schema, cannot change under it: a new
/// model clears the overrides).
#[derive(Clone, Debug)]
struct Forced {
    item: OverrideItem,
    nodes: Vec<(usize, f32)>,
}

impl Overrides {
    /// Adds (or replaces) an override of `value`'s concept group about `opponent` for
    /// `defenders`, after checking it against the model's schema.
    pub fn set(
        &mut self,
        schema: &ConceptSchema,
        defenders: &[usize],
        value: ConceptValue,
        opponent: Option<usize>,
        mode: OverrideMode,
    ) -> Result<(), ConceptError> {
        let nodes = schema.encode(value, opponent)?;
        let concept = value.concept();
        for &d in defenders {
            self.forced.retain(|f| {
                let o = &f.item;
                !(o.defender == d && o.concept == concept && o.opponent == opponent)
            });
            self.forced.push(Forced {
                item: OverrideItem {
                    defender: d,
                    concept,
                    opponent,
                    value,
                    mode,
                },
                nodes: nodes.clone(),
            });
        }
        Ok(())
    }

    /// The operator overrides in force, in the order they were set.
    pub fn items(&self) -> impl Iterator<Item = &OverrideItem> {
        self.forced.iter().map(|f| &f.item)
    }

    /// A copy without the one-step overrides (what a batch compares: the standing intervention).
    pub fn held(&self) -> Overrides {
        Overrides {
            forced: self
                .forced
                .iter()
                .filter(|f| f.item.mode == OverrideMode::Hold)
                .cloned()
                .collect(),
            ..self.clone()
        }
    }

    /// Removes the overrides matching every given field.
    pub fn clear(
        &mut self,
        defender: Option<usize>,
        concept: Option<Concept>,
        opponent: Option<usize>,
    ) {
        self.forced.retain(|f| {
            let o = &f.item;
            !(defender.is_none_or(|d| o.defender == d)
                && concept.is_none_or(|c| o.concept == c)
                && opponent.is_none_or(|j| o.opponent == Some(j)))
        });
    }

    /// Drops the one-step overrides (after they were applied); whether any was dropped.
    pub fn expire_once(&mut self) -> bool {
        let before = self.forced.len();
        self.forced.retain(|f| f.item.mode == OverrideMode::Hold);
        self.forced.len() != before
    }

    /// Whether nothing is forced.
    pub fn is_empty(&self) -> bool {
        self.forced.is_empty() && self.oracle.is_empty()
    }

    /// The operator's node mask and values for `n_defenders` defenders over a layout of `j`
    /// nodes (the oracle is not in it: see [`Overrides::oracle`]).
    pub fn operator_nodes(&self, j: usize, n_defenders: usize) -> NodeOverrides {
        let mut out = NodeOverrides::none(n_defenders, j);
        for f in self.forced.iter().filter(|f| f.item.defender < n_defenders) {
            let row = f.item.defender * j;
            for &(i, v) in &f.nodes {
                out.mask[row + i] = 1.0;
                out.values[row + i] = v;
            }
        }
        out
    }

    /// The oracle in force, if it watches any concept.
    pub fn oracle(&self) -> Option<Oracle> {
        (!self.oracle.is_empty()).then(|| Oracle::new(&self.oracle, self.oracle_mode))
    }

    /// The standing intervention in words (for batch results), counting defenders and opponents
    /// from 1 as the schema's labels and the UI's chips do.
    pub fn describe(&self) -> String {
        let mut parts: Vec<String> = self
            .items()
            .filter(|o| o.mode == OverrideMode::Hold)
            .map(|o| {
                let what = match o.opponent {
                    Some(j) => format!("{} of opponent {}", o.concept, j + 1),
                    None => o.concept.to_string(),
                };
                format!("defender {}: {what} = {}", o.defender + 1, o.value)
            })
            .collect();
        if !self.oracle.is_empty() {
            let names: Vec<_> = self.oracle.iter().map(|c| c.name()).collect();
            parts.push(format!(
                "oracle ({}): {}",
                self.oracle_mode,
                names.join(", ")
            ));
        }
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join("; ")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use intervene_policy::agent::AgentStep;
    use intervene_sim::Strategy;

    fn hold(o: &mut Overrides, s: &ConceptSchema, d: &[usize], v: ConceptValue, j: Option<usize>) {
        o.set(s, d, v, j, OverrideMode::Hold).unwrap();
    }

    #[test]
    fn overrides_map_to_the_right_nodes_of_the_right_defender() {
        let s = ConceptSchema::hard(2);
        let j = s.len();
        let mut o = Overrides::default();
        hold(
            &mut o,
            &s,
            &[1],
            ConceptValue::Strategy(Strategy::Right),
            None,
        );
        hold(&mut o, &s, &[0], ConceptValue::Range(true), Some(1));
        hold(&mut o, &s, &[0], ConceptValue::Position(-0.25), Some(1));
        let n = o.operator_nodes(j, 2);
        let forced = |d: usize| -> Vec<(usize, f32)> {
            (0..j)
                .filter(|&i| n.mask[d * j + i] != 0.0)
                .map(|i| (i, n.values[d * j + i]))
                .collect()
        };
        assert_eq!(forced(0), vec![(2, 0.0), (3, 1.0), (12, -0.25)]);
        assert_eq!(forced(1), vec![(4, 0.0), (5, 1.0), (6, 0.0)]);
        // An override the schema refuses changes nothing.
        let before = o.items().count();
        let soft = ConceptSchema::soft(2);
        assert!(o
            .set(
                &soft,
                &[0],
                ConceptValue::Orientation(0.1),
                Some(0),
                OverrideMode::Hold
            )
            .is_err());
        assert_eq!(o.items().count(), before);
    }

    #[test]
    fn the_corrective_oracle_forces_only_mispredicted_groups_and_operators_win() {
        let s = ConceptSchema::hard(2);
        let j = s.len();
        // One defender: Strategy predicted right (left), Target predicted wrong (0 for 1).
        let mut predicted = vec![0.0f32; j];
        let mut oracle = vec![0.0f32; j];
        predicted[4..7].copy_from_slice(&[0.8, 0.1, 0.1]);
        oracle[4..7].copy_from_slice(&[1.0, 0.0, 0.0]);
        predicted[7..9].copy_from_slice(&[0.7, 0.3]);
        oracle[7..9].copy_from_slice(&[0.0, 1.0]);
        let step = AgentStep {
            predicted,
            oracle,
            valid: vec![1.0; j],
            ..AgentStep::default()
        };
        let mut o = Overrides {
            oracle: vec![Concept::Strategy, Concept::Target],
            ..Overrides::default()
        };
        // What the policy agent lays on the step's predictions: the operator's nodes, then the
        // oracle's corrections under them.
        let forced_nodes = |o: &Overrides, step: &AgentStep| {
            let mut n = o.operator_nodes(j, 1);
            if let Some(oracle) = o.oracle() {
                oracle.apply(&s, &step.predicted, &step.oracle, &step.valid, &mut n);
            }
            n
        };
        let forced = |o: &Overrides| -> Vec<usize> {
            let n = forced_nodes(o, &step);
            (0..j).filter(|&i| n.mask[i] != 0.0).collect()
        };
        assert_eq!(forced(&o), vec![7, 8], "corrective: Target only");
        o.oracle_mode = OracleMode::Overwrite;
        assert_eq!(forced(&o), vec![4, 5, 6, 7, 8], "overwrite: both groups");
        o.oracle_mode = OracleMode::Corrective;
        hold(&mut o, &s, &[0], ConceptValue::Target(0), None);
        let n = forced_nodes(&o, &step);
        assert_eq!(&n.values[7..9], &[1.0, 0.0], "the operator's Target wins");
        assert_eq!(
            o.describe(),
            "defender 1: target = opponent 1; oracle (corrective): strategy, target"
        );
        // Where the truth is a tagged agent's constant the oracle has nothing to restore.
        let mut untrue = step.clone();
        untrue.valid[7..9].fill(0.0);
        o.clear(None, None, None);
        let n = forced_nodes(&o, &untrue);
        assert!(n.mask.iter().all(|&m| m == 0.0), "{:?}", n.mask);
    }

    #[test]
    fn set_replaces_clear_matches_and_once_expires() {
        let s = ConceptSchema::hard(2);
        let mut o = Overrides::default();
        hold(
            &mut o,
            &s,
            &[0, 1],
            ConceptValue::Strategy(Strategy::Left),
            None,
        );
        o.set(
            &s,
            &[0],
            ConceptValue::Strategy(Strategy::Right),
            None,
            OverrideMode::Once,
        )
        .unwrap();
        assert_eq!(o.items().count(), 2);
        assert_eq!(
            o.held().items().count(),
            1,
            "a batch compares the held ones"
        );
        assert_eq!(
            o.describe(),
            "defender 2: strategy = left",
            "counted from 1, once-overrides left out"
        );
        assert!(o.expire_once());
        assert_eq!(o.items().count(), 1);
        hold(&mut o, &s, &[1], ConceptValue::Range(false), Some(0));
        assert_eq!(
            o.describe(),
            "defender 2: strategy = left; defender 2: range of opponent 1 = out of range"
        );
        o.clear(Some(1), None, None);
        assert!(o.is_empty());
    }
}
