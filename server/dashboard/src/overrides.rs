//! Operator overrides and the oracle. Operator overrides become the (mask, values) pair over
//! concept nodes that the model's intervention path takes (paper Section 4.3); the oracle is the
//! paper's (Section 6): handed to the policy agent with its mode, it sees the predicted concepts
//! and, in the default corrective mode, replaces only the mispredicted groups (overwrite mode
//! replaces every chosen group). Operator overrides win over the oracle on the nodes they share.

use crate::protocol::{ErrorCode, OverrideItem, OverrideMode, ServerMessage};
use intervene_policy::agent::Oracle;
use intervene_policy::NodeOverrides;
use intervene_sim::{Concept, ConceptSchema, OracleMode, Strategy};

/// Overrides and oracle groups in force in a session.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// Operator overrides, one per (defender, concept, opponent).
    pub items: Vec<OverrideItem>,
    /// Concepts the oracle watches (set to their true values when mispredicted, or always).
    pub oracle: Vec<Concept>,
    /// How the oracle intervenes: corrective (the paper's protocol, the default) or overwrite.
    pub oracle_mode: OracleMode,
}

/// A validated override's nodes: `(node, value)` pairs of one defender.
type Nodes = Vec<(usize, f32)>;

fn refuse(code: ErrorCode, message: String) -> ServerMessage {
    crate::protocol::error(code, message)
}

/// Checks an override against the model's schema and returns the nodes it sets.
pub fn nodes_of(
    schema: &ConceptSchema,
    concept: Concept,
    opponent: Option<usize>,
    value: &serde_json::Value,
) -> Result<Nodes, ServerMessage> {
    if !schema.concepts.contains(&concept) {
        return Err(refuse(
            ErrorCode::Unsupported,
            format!(
                "this model has no {concept} concept (it has: {})",
                names(&schema.concepts)
            ),
        ));
    }
    let n = schema.n_opponents;
    let per_opponent = matches!(
        concept,
        Concept::Range | Concept::Orientation | Concept::Position
    );
    let group = if per_opponent {
        let j = opponent.ok_or_else(|| {
            refuse(
                ErrorCode::OutOfRange,
                format!("{concept} needs an opponent (0 to {})", n - 1),
            )
        })?;
        if j >= n {
            return Err(refuse(
                ErrorCode::OutOfRange,
                format!("opponent {j} does not exist (0 to {})", n - 1),
            ));
        }
        schema
            .groups_of(concept)
            .nth(j)
            .expect("one group per opponent")
    } else {
        if opponent.is_some() {
            return Err(refuse(
                ErrorCode::OutOfRange,
                format!("{concept} takes no opponent"),
            ));
        }
        schema.groups_of(concept).next().expect("one group")
    };
    let one_hot = |k: usize| {
        (0..group.len)
            .map(|i| (group.offset + i, (i == k) as u8 as f32))
            .collect::<Nodes>()
    };
    let bad = |what: &str| {
        refuse(
            ErrorCode::OutOfRange,
            format!("{concept} takes {what} (got {value})"),
        )
    };
    match concept {
        Concept::Strategy => {
            let s: Strategy = value
                .as_str()
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| bad("\"left\", \"right\" or \"random\""))?;
            Ok(one_hot(s.index()))
        }
        Concept::Range => {
            let in_range = value
                .as_bool()
                .ok_or_else(|| bad("true (in range) or false"))?;
            Ok(one_hot(in_range as usize))
        }
        Concept::Target => {
            let j = value
                .as_u64()
                .filter(|&j| (j as usize) < n)
                .ok_or_else(|| bad(&format!("an opponent index from 0 to {}", n - 1)))?;
            Ok(one_hot(j as usize))
        }
        Concept::Orientation => {
            let x = value
                .as_f64()
                .filter(|x| x.abs() <= std::f64::consts::PI + 1e-9)
                .ok_or_else(|| bad("radians in [-pi, pi]"))?;
            Ok(vec![(group.offset, x as f32)])
        }
        Concept::Position => {
            let x = value
                .as_f64()
                .filter(|x| x.abs() <= 1.0 + 1e-9)
                .ok_or_else(|| bad("a scaled distance in [-1, 1]"))?;
            Ok(vec![(group.offset, x as f32)])
        }
    }
}

fn names(cs: &[Concept]) -> String {
    if cs.is_empty() {
        "none".into()
    } else {
        cs.iter().map(|c| c.name()).collect::<Vec<_>>().join(", ")
    }
}

impl Overrides {
    /// Adds (or replaces) an override for `defenders`, after validating it.
    pub fn set(
        &mut self,
        schema: &ConceptSchema,
        defenders: &[usize],
        concept: Concept,
        opponent: Option<usize>,
        value: serde_json::Value,
        mode: OverrideMode,
    ) -> Result<(), ServerMessage> {
        nodes_of(schema, concept, opponent, &value)?;
        for &d in defenders {
            self.items
                .retain(|o| !(o.defender == d && o.concept == concept && o.opponent == opponent));
            self.items.push(OverrideItem {
                defender: d,
                concept,
                opponent,
                value: value.clone(),
                mode,
            });
        }
        Ok(())
    }

    /// Removes the overrides matching every given field.
    pub fn clear(
        &mut self,
        defender: Option<usize>,
        concept: Option<Concept>,
        opponent: Option<usize>,
    ) {
        self.items.retain(|o| {
            !(defender.is_none_or(|d| o.defender == d)
                && concept.is_none_or(|c| o.concept == c)
                && opponent.is_none_or(|j| o.opponent == Some(j)))
        });
    }

    /// Drops the one-step overrides (after they were applied); whether any was dropped.
    pub fn expire_once(&mut self) -> bool {
        let before = self.items.len();
        self.items.retain(|o| o.mode == OverrideMode::Hold);
        self.items.len() != before
    }

    /// Whether nothing is forced.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty() && self.oracle.is_empty()
    }

    /// The operator's node mask and values for `n_defenders` defenders (the oracle is not in it:
    /// see [`Overrides::oracle`]).
    pub fn operator_nodes(&self, schema: &ConceptSchema, n_defenders: usize) -> NodeOverrides {
        let j = schema.len();
        let mut out = NodeOverrides::none(n_defenders, j);
        if j == 0 {
            return out;
        }
        for o in self.items.iter().filter(|o| o.defender < n_defenders) {
            if let Ok(nodes) = nodes_of(schema, o.concept, o.opponent, &o.value) {
                for (i, v) in nodes {
                    out.mask[o.defender * j + i] = 1.0;
                    out.values[o.defender * j + i] = v;
                }
            }
        }
        out
    }

    /// The oracle in force, if it watches any concept.
    pub fn oracle(&self) -> Option<Oracle> {
        (!self.oracle.is_empty()).then(|| Oracle::new(&self.oracle, self.oracle_mode))
    }

    /// The intervention in words (for batch results), counting defenders and opponents from 1
    /// as the schema's labels do.
    pub fn describe(&self) -> String {
        let mut parts: Vec<String> = self
            .items
            .iter()
            .filter(|o| o.mode == OverrideMode::Hold)
            .map(|o| match o.opponent {
                Some(j) => format!(
                    "defender {}: {} of opponent {j} = {}",
                    o.defender, o.concept, o.value
                ),
                None => format!("defender {}: {} = {}", o.defender, o.concept, o.value),
            })
            .collect();
        if !self.oracle.is_empty() {
            parts.push(format!(
                "oracle ({}): {}",
                self.oracle_mode,
                names(&self.oracle)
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
    use serde_json::json;

    #[test]
    fn overrides_map_to_the_right_nodes() {
        let s = ConceptSchema::hard(2);
        assert_eq!(
            nodes_of(&s, Concept::Strategy, None, &json!("right")).unwrap(),
            vec![(4, 0.0), (5, 1.0), (6, 0.0)]
        );
        assert_eq!(
            nodes_of(&s, Concept::Range, Some(1), &json!(true)).unwrap(),
            vec![(2, 0.0), (3, 1.0)]
        );
        assert_eq!(
            nodes_of(&s, Concept::Target, None, &json!(1)).unwrap(),
            vec![(7, 0.0), (8, 1.0)]
        );
        assert_eq!(
            nodes_of(&s, Concept::Orientation, Some(0), &json!(0.5)).unwrap(),
            vec![(9, 0.5)]
        );
        assert_eq!(
            nodes_of(&s, Concept::Position, Some(1), &json!(-0.25)).unwrap(),
            vec![(12, -0.25)]
        );
    }

    #[test]
    fn bad_overrides_are_refused_with_a_code() {
        let hard = ConceptSchema::hard(2);
        let soft = ConceptSchema::soft(2);
        let code = |r: Result<Nodes, ServerMessage>| match r {
            Err(ServerMessage::Error { code, .. }) => code,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            code(nodes_of(&soft, Concept::Orientation, Some(0), &json!(0.1))),
            ErrorCode::Unsupported
        );
        assert_eq!(
            code(nodes_of(
                &ConceptSchema::new(2, &[]),
                Concept::Strategy,
                None,
                &json!("left")
            )),
            ErrorCode::Unsupported
        );
        assert_eq!(
            code(nodes_of(&hard, Concept::Range, Some(2), &json!(true))),
            ErrorCode::OutOfRange
        );
        assert_eq!(
            code(nodes_of(&hard, Concept::Range, None, &json!(true))),
            ErrorCode::OutOfRange
        );
        assert_eq!(
            code(nodes_of(&hard, Concept::Strategy, None, &json!("up"))),
            ErrorCode::OutOfRange
        );
        assert_eq!(
            code(nodes_of(&hard, Concept::Target, None, &json!(5))),
            ErrorCode::OutOfRange
        );
        assert_eq!(
            code(nodes_of(&hard, Concept::Position, Some(0), &json!(3.0))),
            ErrorCode::OutOfRange
        );
        assert_eq!(
            code(nodes_of(&hard, Concept::Strategy, Some(0), &json!("left"))),
            ErrorCode::OutOfRange
        );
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
            let mut n = o.operator_nodes(&s, 1);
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
        o.set(
            &s,
            &[0],
            Concept::Target,
            None,
            json!(0),
            OverrideMode::Hold,
        )
        .unwrap();
        let n = forced_nodes(&o, &step);
        assert_eq!(&n.values[7..9], &[1.0, 0.0], "the operator's Target wins");
        assert!(o
            .describe()
            .contains("oracle (corrective): strategy, target"));
        // Where the truth is a tagged agent's constant the oracle has nothing to restore.
        let mut untrue = step.clone();
        untrue.valid[7..9].fill(0.0);
        o.items.clear();
        let n = forced_nodes(&o, &untrue);
        assert!(n.mask.iter().all(|&m| m == 0.0), "{:?}", n.mask);
    }

    #[test]
    fn set_replaces_and_clear_matches() {
        let s = ConceptSchema::hard(2);
        let mut o = Overrides::default();
        o.set(
            &s,
            &[0, 1],
            Concept::Strategy,
            None,
            json!("left"),
            OverrideMode::Hold,
        )
        .unwrap();
        o.set(
            &s,
            &[0],
            Concept::Strategy,
            None,
            json!("right"),
            OverrideMode::Once,
        )
        .unwrap();
        assert_eq!(o.items.len(), 2);
        assert!(o.expire_once());
        assert_eq!(o.items.len(), 1);
        o.clear(Some(1), None, None);
        assert!(o.items.is_empty());
    }
}
