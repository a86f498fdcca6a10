//! The expert's concepts (paper appendix A, game.md section 7) and their one schema.
//!
//! The oracle V(z) computes, for every defender at every step, the five concepts from the true
//! state ([`ConceptValues`]). The [`ConceptSchema`] lays them out as concept nodes: names, groups,
//! kinds, node offsets, human-readable labels, the choices of each discrete group and the bounds of
//! each continuous one. A [`ConceptValue`] is one group's value, typed: the dashboard parses an
//! operator's override into one once, and [`ConceptSchema::encode`] / [`ConceptSchema::decode`]
//! turn it into nodes and back. The model, the trainer, the server and the web UI (through the
//! schema the server sends) all read this one definition; nothing else knows the layout or what a
//! concept means.
//!
//! Full layout for n opponents (the hard model's j = 5n + 3 nodes), in this order:
//! - Range: n discrete groups of 2 nodes, per opponent `[not taggable, taggable now]`;
//! - Strategy: 1 discrete group of 3 nodes, `[left, right, random]`;
//! - Target: 1 discrete group of n nodes, one-hot of the pursued opponent;
//! - Orientation: n continuous nodes, bearing of each opponent from the heading, radians in (-pi, pi];
//! - Position: n continuous nodes, distance to each opponent scaled to [-1, 1].
//!
//! Tagged opponents (this project's choice): Range = not taggable, Orientation = 0,
//! Position = +1 (as far as the arena allows). A tagged defender has every Range = not taggable,
//! since it can no longer tag; its other concepts keep following the geometry of its frozen pose.

use crate::named::Named;
use crate::types::Strategy;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The five concepts of the paper.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[derive(strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum Concept {
    /// Per opponent: can it be tagged now (within range and faced)?
    Range,
    /// The attacking team's strategy.
    Strategy,
    /// The opponent this defender pursues (sticky).
    Target,
    /// Per opponent: bearing from the defender's heading.
    Orientation,
    /// Per opponent: scaled distance.
    Position,
}

/// Whether a concept is a set of softmax groups or a set of real values.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConceptKind {
    /// One-hot groups; the model applies a softmax per group.
    Discrete,
    /// Real values; the model regresses them.
    Continuous,
}

impl Concept {
    /// The hard model's concepts (all five, in layout order).
    pub const HARD: [Concept; 5] = [
        Concept::Range,
        Concept::Strategy,
        Concept::Target,
        Concept::Orientation,
        Concept::Position,
    ];
    /// The soft model's concepts (paper Section 5.1).
    pub const SOFT: [Concept; 3] = [Concept::Range, Concept::Strategy, Concept::Target];

    /// Display title, such as "Range".
    pub fn title(self) -> &'static str {
        match self {
            Concept::Range => "Range",
            Concept::Strategy => "Strategy",
            Concept::Target => "Target",
            Concept::Orientation => "Orientation",
            Concept::Position => "Position",
        }
    }

    /// Whether the concept has one group per opponent (Range, Orientation, Position) rather than
    /// one group for the defender (Strategy, Target).
    pub fn per_opponent(self) -> bool {
        matches!(
            self,
            Concept::Range | Concept::Orientation | Concept::Position
        )
    }

    /// The interval a continuous concept's value lies in (`None` for discrete concepts):
    /// Orientation in radians, Position scaled to [-1, 1].
    pub fn bounds(self) -> Option<[f32; 2]> {
        match self {
            Concept::Orientation => Some([-std::f32::consts::PI, std::f32::consts::PI]),
            Concept::Position => Some([-1.0, 1.0]),
            _ => None,
        }
    }

    /// Unit of a continuous concept's value (`None` for discrete concepts).
    pub fn unit(self) -> Option<&'static str> {
        match self {
            Concept::Orientation => Some("rad"),
            Concept::Position => Some("scaled"),
            _ => None,
        }
    }

    /// What an override of this concept takes, in words (for error messages).
    pub fn expected(self) -> String {
        match self {
            Concept::Range => "true (in range) or false".into(),
            Concept::Strategy => Strategy::all()
                .iter()
                .map(|s| format!("\"{s}\""))
                .collect::<Vec<_>>()
                .join(" or "),
            Concept::Target => "an opponent index".into(),
            Concept::Orientation => "radians in [-pi, pi]".into(),
            Concept::Position => "a scaled distance in [-1, 1]".into(),
        }
    }

    /// Discrete or continuous.
    pub fn kind(self) -> ConceptKind {
        match self {
            Concept::Range | Concept::Strategy | Concept::Target => ConceptKind::Discrete,
            Concept::Orientation | Concept::Position => ConceptKind::Continuous,
        }
    }

    /// Number of nodes for `n` opponents.
    pub fn width(self, n: usize) -> usize {
        match self {
            Concept::Range => 2 * n,
            Concept::Strategy => Strategy::all().len(),
            Concept::Target | Concept::Orientation | Concept::Position => n,
        }
    }

    /// First node in the full layout for `n` opponents.
    pub fn full_offset(self, n: usize) -> usize {
        Concept::all()
            .iter()
            .take_while(|c| **c != self)
            .map(|c| c.width(n))
            .sum()
    }

    /// Parses a comma-separated list such as `range,strategy` (or `all`, `hard`, `soft`, `none`).
    pub fn parse_list(s: &str) -> Result<Vec<Concept>, String> {
        match s.trim() {
            "all" | "hard" => return Ok(Concept::HARD.to_vec()),
            "soft" => return Ok(Concept::SOFT.to_vec()),
            "none" | "" => return Ok(Vec::new()),
            _ => {}
        }
        let mut out: Vec<Concept> = s
            .split(',')
            .map(|p| p.trim().parse())
            .collect::<Result<_, _>>()?;
        out.sort();
        out.dedup();
        Ok(out)
    }
}

crate::named!(Concept, "concept");

/// One unit of the layout: a softmax group (discrete) or a single real node (continuous).
/// Interventions, losses and the UI's bars work group by group.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConceptGroup {
    /// Which concept the group belongs to.
    pub concept: Concept,
    /// Discrete (softmax over `len` nodes) or continuous (`len` = 1).
    pub kind: ConceptKind,
    /// First node of the group in the schema's node vector.
    pub offset: usize,
    /// Number of nodes.
    pub len: usize,
    /// The opponent (0-based) a per-opponent group is about; `None` for Strategy and Target.
    pub opponent: Option<usize>,
    /// Human-readable name, such as "Range: opponent 2".
    pub label: String,
    /// The concept's title, such as "Range".
    pub title: &'static str,
    /// What a per-opponent group is about, such as "opponent 2"; `None` for Strategy and Target.
    pub part: Option<String>,
    /// A discrete group's values, one per node in node order (empty for a continuous group).
    pub choices: Vec<Choice>,
    /// A continuous group's interval ([`Concept::bounds`]); `None` for a discrete group.
    pub bounds: Option<[f32; 2]>,
    /// A continuous group's unit ([`Concept::unit`]); `None` for a discrete group.
    pub unit: Option<&'static str>,
}

/// One node of a discrete group, as the value that forces it.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Choice {
    /// The value whose one-hot is this node.
    pub value: ConceptValue,
    /// Short label, such as "in range", "left" or "A2".
    pub label: String,
    /// A stable identifier fragment: the value as text ("true", "left", "1").
    pub key: String,
    /// The opponent (0-based) the choice designates, for views that point at it (Target's
    /// choices); `None` for the others.
    pub opponent: Option<usize>,
}

/// One concept group's value, typed: Range as a bool, Strategy as a [`Strategy`], Target as an
/// opponent index, Orientation and Position as reals. On the wire it is the bare JSON value
/// (`true`, `"left"`, `1`, `0.5`); [`ConceptValue::from_json`] parses one for a given concept.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ConceptValue {
    /// Range: whether the opponent can be tagged now.
    Range(bool),
    /// Strategy: the attackers' strategy.
    Strategy(Strategy),
    /// Target: the pursued opponent (0-based).
    Target(usize),
    /// Orientation: bearing of the opponent from the heading, radians.
    Orientation(f32),
    /// Position: scaled distance to the opponent.
    Position(f32),
}

impl ConceptValue {
    /// The concept the value belongs to.
    pub fn concept(self) -> Concept {
        match self {
            ConceptValue::Range(_) => Concept::Range,
            ConceptValue::Strategy(_) => Concept::Strategy,
            ConceptValue::Target(_) => Concept::Target,
            ConceptValue::Orientation(_) => Concept::Orientation,
            ConceptValue::Position(_) => Concept::Position,
        }
    }

    /// Parses `value` as a value of `concept` and checks it against the concept's bounds (a
    /// Target's index is checked against a model's opponents by [`ConceptSchema::encode`]).
    pub fn from_json(concept: Concept, value: &serde_json::Value) -> Result<Self, ConceptError> {
        let bad = || ConceptError::BadValue {
            concept,
            expected: concept.expected(),
            got: value.to_string(),
        };
        let real = || -> Result<f32, ConceptError> {
            let x = value.as_f64().ok_or_else(bad)?;
            let [lo, hi] = concept.bounds().expect("a continuous concept");
            // A little slack, so that pi written out to f64 digits still counts as pi.
            let slack = 1e-6;
            if x < lo as f64 - slack || x > hi as f64 + slack {
                return Err(bad());
            }
            Ok((x as f32).clamp(lo, hi))
        };
        Ok(match concept {
            Concept::Range => ConceptValue::Range(value.as_bool().ok_or_else(bad)?),
            Concept::Strategy => ConceptValue::Strategy(
                value
                    .as_str()
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(bad)?,
            ),
            Concept::Target => {
                let j = value.as_u64().ok_or_else(bad)?;
                ConceptValue::Target(usize::try_from(j).map_err(|_| bad())?)
            }
            Concept::Orientation => ConceptValue::Orientation(real()?),
            Concept::Position => ConceptValue::Position(real()?),
        })
    }
}

impl fmt::Display for ConceptValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConceptValue::Range(r) => write!(f, "{}", if *r { "in range" } else { "out of range" }),
            ConceptValue::Strategy(s) => write!(f, "{s}"),
            ConceptValue::Target(j) => write!(f, "opponent {}", j + 1),
            ConceptValue::Orientation(x) => write!(f, "{x:.2} rad"),
            ConceptValue::Position(x) => write!(f, "{x:.2}"),
        }
    }
}

/// Why a concept value does not fit a model's schema. The dashboard answers a refused override
/// with this text.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConceptError {
    /// The model's concept layer lacks the concept.
    #[error("this model has no {concept} concept (it has: {has})")]
    NotInModel {
        /// The concept asked for.
        concept: Concept,
        /// The model's concepts, comma-separated ("none" for base).
        has: String,
    },
    /// A per-opponent concept without an opponent.
    #[error("{concept} needs an opponent (0 to {last})")]
    NeedsOpponent {
        /// The concept.
        concept: Concept,
        /// The last opponent index.
        last: usize,
    },
    /// An opponent index past the last opponent (of a group, or a Target's value).
    #[error("opponent {opponent} does not exist (0 to {last})")]
    NoSuchOpponent {
        /// The index given.
        opponent: usize,
        /// The last opponent index.
        last: usize,
    },
    /// An opponent given for Strategy or Target.
    #[error("{concept} takes no opponent")]
    TakesNoOpponent {
        /// The concept.
        concept: Concept,
    },
    /// A value of the wrong type, or out of the concept's bounds.
    #[error("{concept} takes {expected} (got {got})")]
    BadValue {
        /// The concept.
        concept: Concept,
        /// What it takes ([`Concept::expected`]).
        expected: String,
        /// The value given, as JSON.
        got: String,
    },
}

/// The concept layout of a model: which concepts, in which nodes, with which labels.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConceptSchema {
    /// Number of opponents (attackers) the layout is for.
    pub n_opponents: usize,
    /// The concepts present, in layout order.
    pub concepts: Vec<Concept>,
    /// Groups in node order; they tile `0..len()` exactly.
    pub groups: Vec<ConceptGroup>,
    /// One label per node, such as "opponent 2 in range".
    pub node_labels: Vec<String>,
    /// For each node, its index in the full layout ([`ConceptSchema::full`]).
    pub full_index: Vec<usize>,
}

impl ConceptSchema {
    /// The layout of the given concepts (any subset, for ablations), in canonical order.
    pub fn new(n_opponents: usize, concepts: &[Concept]) -> Self {
        let mut concepts = concepts.to_vec();
        concepts.sort();
        concepts.dedup();
        let n = n_opponents;
        let mut groups = Vec::new();
        let mut node_labels = Vec::new();
        let mut full_index = Vec::new();
        for &c in &concepts {
            // The concept's nodes keep their relative order, so node k of the concept is full node
            // `full_offset + k`.
            let mut full = c.full_offset(n);
            // One group per opponent, or one for the defender.
            let parts: Vec<Option<usize>> = if c.per_opponent() {
                (0..n).map(Some).collect()
            } else {
                vec![None]
            };
            for opponent in parts {
                let part = opponent.map(|j| format!("opponent {}", j + 1));
                let label = match &part {
                    Some(p) => format!("{}: {p}", c.title()),
                    None => c.title().to_string(),
                };
                let (choices, labels) = Self::nodes_of(c, n, opponent);
                let offset = node_labels.len();
                for l in labels {
                    full_index.push(full);
                    full += 1;
                    node_labels.push(l);
                }
                groups.push(ConceptGroup {
                    concept: c,
                    kind: c.kind(),
                    offset,
                    len: node_labels.len() - offset,
                    opponent,
                    label,
                    title: c.title(),
                    part,
                    choices,
                    bounds: c.bounds(),
                    unit: c.unit(),
                });
            }
        }
        Self {
            n_opponents,
            concepts,
            groups,
            node_labels,
            full_index,
        }
    }

    /// A group's choices (discrete) and node labels, for `n` opponents; `opponent` is the group's.
    fn nodes_of(c: Concept, n: usize, opponent: Option<usize>) -> (Vec<Choice>, Vec<String>) {
        let o = opponent.map_or(0, |j| j + 1);
        let choice = |value: ConceptValue, label: String, key: String| Choice {
            value,
            label,
            key,
            opponent: match value {
                ConceptValue::Target(j) => Some(j),
                _ => None,
            },
        };
        match c {
            Concept::Range => (
                vec![
                    choice(
                        ConceptValue::Range(false),
                        "out of range".into(),
                        "false".into(),
                    ),
                    choice(ConceptValue::Range(true), "in range".into(), "true".into()),
                ],
                vec![
                    format!("opponent {o} out of range"),
                    format!("opponent {o} in range"),
                ],
            ),
            Concept::Strategy => (
                Strategy::all()
                    .iter()
                    .map(|&s| choice(ConceptValue::Strategy(s), s.name().into(), s.name().into()))
                    .collect(),
                Strategy::all()
                    .iter()
                    .map(|s| format!("attackers go {}", s.name()))
                    .collect(),
            ),
            Concept::Target => (
                (0..n)
                    .map(|j| {
                        choice(
                            ConceptValue::Target(j),
                            format!("A{}", j + 1),
                            j.to_string(),
                        )
                    })
                    .collect(),
                (1..=n).map(|o| format!("target is opponent {o}")).collect(),
            ),
            Concept::Orientation => (Vec::new(), vec![format!("bearing to opponent {o} (rad)")]),
            Concept::Position => (
                Vec::new(),
                vec![format!("distance to opponent {o} (scaled)")],
            ),
        }
    }

    /// All five concepts: the oracle's full layout and the hard model's (j = 5n + 3).
    pub fn full(n_opponents: usize) -> Self {
        Self::new(n_opponents, &Concept::HARD)
    }

    /// The hard model's layout (all five concepts).
    pub fn hard(n_opponents: usize) -> Self {
        Self::full(n_opponents)
    }

    /// The soft model's layout: Range, Strategy, Target (j = 3n + 3).
    pub fn soft(n_opponents: usize) -> Self {
        Self::new(n_opponents, &Concept::SOFT)
    }

    /// Number of concept nodes, the paper's j.
    pub fn len(&self) -> usize {
        self.node_labels.len()
    }

    /// Whether the layout has no concepts (the base model).
    pub fn is_empty(&self) -> bool {
        self.node_labels.is_empty()
    }

    /// The groups of one concept.
    pub fn groups_of(&self, concept: Concept) -> impl Iterator<Item = &ConceptGroup> {
        self.groups.iter().filter(move |g| g.concept == concept)
    }

    /// The group of `concept` about `opponent` (which per-opponent concepts need and the others
    /// refuse).
    pub fn group(
        &self,
        concept: Concept,
        opponent: Option<usize>,
    ) -> Result<&ConceptGroup, ConceptError> {
        if !self.concepts.contains(&concept) {
            let has = if self.concepts.is_empty() {
                "none".to_string()
            } else {
                let names: Vec<_> = self.concepts.iter().map(|c| c.name()).collect();
                names.join(", ")
            };
            return Err(ConceptError::NotInModel { concept, has });
        }
        let last = self.n_opponents.saturating_sub(1);
        match (concept.per_opponent(), opponent) {
            (true, None) => Err(ConceptError::NeedsOpponent { concept, last }),
            (true, Some(j)) if j >= self.n_opponents => {
                Err(ConceptError::NoSuchOpponent { opponent: j, last })
            }
            (false, Some(_)) => Err(ConceptError::TakesNoOpponent { concept }),
            _ => Ok(self
                .groups
                .iter()
                .find(|g| g.concept == concept && g.opponent == opponent)
                .expect("the schema has every group of its concepts")),
        }
    }

    /// The `(node, value)` pairs that set the group of `value`'s concept about `opponent` to
    /// `value`: a one-hot over a discrete group, the value itself for a continuous one.
    pub fn encode(
        &self,
        value: ConceptValue,
        opponent: Option<usize>,
    ) -> Result<Vec<(usize, f32)>, ConceptError> {
        let g = self.group(value.concept(), opponent)?;
        let one_hot = |k: usize| {
            (0..g.len)
                .map(|i| (g.offset + i, (i == k) as u8 as f32))
                .collect()
        };
        Ok(match value {
            ConceptValue::Range(r) => one_hot(r as usize),
            ConceptValue::Strategy(s) => one_hot(s.index()),
            ConceptValue::Target(j) if j >= self.n_opponents => {
                return Err(ConceptError::NoSuchOpponent {
                    opponent: j,
                    last: self.n_opponents.saturating_sub(1),
                })
            }
            ConceptValue::Target(j) => one_hot(j),
            ConceptValue::Orientation(x) | ConceptValue::Position(x) => vec![(g.offset, x)],
        })
    }

    /// The value a group's nodes (this layout's, `nodes.len() == self.len()`) stand for: the
    /// choice of the largest node of a discrete group, the node itself for a continuous one.
    pub fn decode(&self, group: &ConceptGroup, nodes: &[f32]) -> ConceptValue {
        let span = &nodes[group.offset..group.offset + group.len];
        match group.concept {
            Concept::Orientation => ConceptValue::Orientation(span[0]),
            Concept::Position => ConceptValue::Position(span[0]),
            _ => group.choices[argmax(span)].value,
        }
    }

    /// Copies this layout's nodes out of a full-layout vector (`full.len() == 5n + 3`).
    pub fn select(&self, full: &[f32], out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.len());
        for (o, &i) in out.iter_mut().zip(&self.full_index) {
            *o = full[i];
        }
    }

    /// A node mask (1 = selected) over this layout for the given concepts, as the intervention path
    /// of the model takes it.
    pub fn mask_of(&self, concepts: &[Concept]) -> Vec<bool> {
        let mut mask = vec![false; self.len()];
        for g in self.groups.iter().filter(|g| concepts.contains(&g.concept)) {
            mask[g.offset..g.offset + g.len]
                .iter_mut()
                .for_each(|m| *m = true);
        }
        mask
    }
}

/// How the oracle intervenes on the concept groups it is given (paper Section 6).
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[derive(strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum OracleMode {
    /// The paper's protocol: the oracle "sets the correct concept value when a concept is
    /// incorrectly predicted". A discrete group is corrected where its argmax differs from the
    /// truth; a continuous concept where its error exceeds [`OracleTolerance`]. Correct
    /// predictions are left as the model made them (soft probabilities included).
    #[default]
    Corrective,
    /// Every chosen group is set to the truth at every step, correct predictions included.
    Overwrite,
}

crate::named!(OracleMode, "oracle mode");

/// When the corrective oracle counts a continuous concept as mispredicted (this project's choice;
/// the paper gives none).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OracleTolerance {
    /// Orientation: radians. pi/10 is half the tag cone's half-angle (pi/5): within it, an
    /// opponent the model believes dead ahead is still inside the cone.
    pub orientation: f32,
    /// Position: scaled units (1 = half the arena diagonal, 1.28 map units). 0.1 is 0.128 map
    /// units, about one agent diameter and a third.
    pub position: f32,
}

impl Default for OracleTolerance {
    fn default() -> Self {
        Self {
            orientation: std::f32::consts::PI / 10.0,
            position: 0.1,
        }
    }
}

impl ConceptSchema {
    /// The oracle's node mask for one row (1 = replace by the truth): the groups of `concepts`,
    /// all of them in [`OracleMode::Overwrite`], only the mispredicted ones in
    /// [`OracleMode::Corrective`]. `predicted`, `oracle` and `out` are in this layout.
    pub fn oracle_mask(
        &self,
        mode: OracleMode,
        concepts: &[Concept],
        tolerance: OracleTolerance,
        predicted: &[f32],
        oracle: &[f32],
        out: &mut [f32],
    ) {
        debug_assert_eq!(out.len(), self.len());
        out.fill(0.0);
        for g in self.groups.iter().filter(|g| concepts.contains(&g.concept)) {
            let span = g.offset..g.offset + g.len;
            let wrong = match (mode, g.kind) {
                (OracleMode::Overwrite, _) => true,
                (OracleMode::Corrective, ConceptKind::Discrete) => {
                    argmax(&predicted[span.clone()]) != argmax(&oracle[span.clone()])
                }
                (OracleMode::Corrective, ConceptKind::Continuous) => {
                    let tol = match g.concept {
                        Concept::Orientation => tolerance.orientation,
                        _ => tolerance.position,
                    };
                    (predicted[g.offset] - oracle[g.offset]).abs() > tol
                }
            };
            if wrong {
                out[span].fill(1.0);
            }
        }
    }
}

/// Index of the largest value (the first on ties).
pub fn argmax(xs: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}

/// The oracle's concept values for one defender, in physical units (the true state).
#[derive(Clone, Debug, PartialEq)]
pub struct ConceptValues<'a> {
    /// Per opponent: taggable now.
    pub in_range: &'a [bool],
    /// The attacking team's strategy.
    pub strategy: Strategy,
    /// The pursued opponent (0-based).
    pub target: usize,
    /// Per opponent: bearing from the heading (0 for tagged opponents).
    pub bearing: &'a [f32],
    /// Per opponent: scaled distance in [-1, 1] (+1 for tagged opponents).
    pub position: &'a [f32],
}

impl ConceptValues<'_> {
    /// Writes the full layout (5n + 3 nodes) into `out`.
    pub fn write_full(&self, out: &mut [f32]) {
        let n = self.in_range.len();
        debug_assert_eq!(out.len(), 5 * n + 3);
        for (j, &r) in self.in_range.iter().enumerate() {
            out[2 * j] = if r { 0.0 } else { 1.0 };
            out[2 * j + 1] = if r { 1.0 } else { 0.0 };
        }
        let s = 2 * n;
        out[s..s + 3]
            .iter_mut()
            .enumerate()
            .for_each(|(i, o)| *o = (i == self.strategy.index()) as u8 as f32);
        let t = s + 3;
        out[t..t + n]
            .iter_mut()
            .enumerate()
            .for_each(|(i, o)| *o = (i == self.target) as u8 as f32);
        out[t + n..t + 2 * n].copy_from_slice(self.bearing);
        out[t + 2 * n..t + 3 * n].copy_from_slice(self.position);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_corrective_oracle_replaces_only_mispredicted_groups() {
        // 1 opponent: Range [2], Strategy [3], Target [1], Orientation [1], Position [1].
        let schema = ConceptSchema::full(1);
        let truth = [0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.3, -0.2];
        // Range right (argmax 1), Strategy wrong, Target right, Orientation off by 0.5 (> pi/10),
        // Position off by 0.05 (< 0.1).
        let pred = [0.4, 0.6, 0.2, 0.7, 0.1, 1.0, 0.8, -0.15];
        let mut mask = [0.0; 8];
        let all = Concept::HARD;
        let tol = OracleTolerance::default();
        schema.oracle_mask(OracleMode::Corrective, &all, tol, &pred, &truth, &mut mask);
        assert_eq!(mask, [0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0]);
        schema.oracle_mask(OracleMode::Overwrite, &all, tol, &pred, &truth, &mut mask);
        assert_eq!(mask, [1.0; 8]);
        // Only the concepts it is given.
        let some = [Concept::Range, Concept::Position];
        schema.oracle_mask(OracleMode::Corrective, &some, tol, &pred, &truth, &mut mask);
        assert_eq!(mask, [0.0; 8]);
        assert_eq!("overwrite".parse::<OracleMode>(), Ok(OracleMode::Overwrite));
        assert!("sometimes".parse::<OracleMode>().is_err());
    }

    #[test]
    fn node_counts_match_the_paper() {
        for (n, hard, soft) in [(2, 13, 9), (3, 18, 12), (5, 28, 18)] {
            assert_eq!(ConceptSchema::hard(n).len(), hard);
            assert_eq!(ConceptSchema::soft(n).len(), soft);
        }
        assert!(ConceptSchema::new(2, &[]).is_empty());
    }

    #[test]
    fn groups_tile_the_nodes() {
        for n in [1, 2, 3, 5] {
            for concepts in [
                Concept::HARD.to_vec(),
                Concept::SOFT.to_vec(),
                vec![Concept::Target, Concept::Position],
            ] {
                let s = ConceptSchema::new(n, &concepts);
                let mut next = 0;
                for g in &s.groups {
                    assert_eq!(g.offset, next);
                    assert!(g.len > 0);
                    assert!(g.kind == ConceptKind::Discrete || g.len == 1);
                    next += g.len;
                }
                assert_eq!(next, s.len());
                assert_eq!(s.full_index.len(), s.len());
            }
        }
    }

    #[test]
    fn subsets_select_the_right_full_nodes() {
        let n = 3;
        let full: Vec<f32> = (0..5 * n + 3).map(|i| i as f32).collect();
        for concepts in [
            vec![Concept::Target],
            vec![Concept::Strategy, Concept::Position],
            Concept::SOFT.to_vec(),
            Concept::HARD.to_vec(),
        ] {
            let s = ConceptSchema::new(n, &concepts);
            let mut out = vec![0.0; s.len()];
            s.select(&full, &mut out);
            let expected: Vec<f32> = concepts
                .iter()
                .flat_map(|c| (c.full_offset(n)..c.full_offset(n) + c.width(n)).map(|i| i as f32))
                .collect();
            assert_eq!(out, expected, "{concepts:?}");
        }
    }

    #[test]
    fn values_encode_and_decode_through_every_group() {
        use serde_json::json;
        for s in [ConceptSchema::hard(3), ConceptSchema::soft(2)] {
            for g in &s.groups {
                let values: Vec<ConceptValue> = match g.bounds {
                    Some([lo, hi]) => vec![lo, 0.25, hi]
                        .into_iter()
                        .map(|x| ConceptValue::from_json(g.concept, &json!(x)).unwrap())
                        .collect(),
                    None => g.choices.iter().map(|c| c.value).collect(),
                };
                for v in values {
                    let mut nodes = vec![0.0; s.len()];
                    for (i, x) in s.encode(v, g.opponent).unwrap() {
                        assert!(i >= g.offset && i < g.offset + g.len, "{}", g.label);
                        nodes[i] = x;
                    }
                    assert_eq!(s.decode(g, &nodes), v, "{}", g.label);
                    // The wire form parses back to the same value.
                    let wire = serde_json::to_value(v).unwrap();
                    assert_eq!(ConceptValue::from_json(g.concept, &wire).unwrap(), v);
                }
            }
        }
    }

    #[test]
    fn values_that_do_not_fit_are_refused_with_a_reason() {
        use serde_json::json;
        let hard = ConceptSchema::hard(2);
        let err = |c: Concept, v: serde_json::Value| ConceptValue::from_json(c, &v).unwrap_err();
        assert!(matches!(
            err(Concept::Range, json!(1)),
            ConceptError::BadValue { .. }
        ));
        assert!(matches!(
            err(Concept::Strategy, json!("up")),
            ConceptError::BadValue { .. }
        ));
        assert!(matches!(
            err(Concept::Target, json!(-1)),
            ConceptError::BadValue { .. }
        ));
        assert!(matches!(
            err(Concept::Position, json!(3.0)),
            ConceptError::BadValue { .. }
        ));
        assert!(matches!(
            err(Concept::Orientation, json!("0")),
            ConceptError::BadValue { .. }
        ));
        assert_eq!(
            err(Concept::Position, json!(3.0)).to_string(),
            "position takes a scaled distance in [-1, 1] (got 3.0)"
        );
        assert_eq!(
            hard.encode(ConceptValue::Target(2), None),
            Err(ConceptError::NoSuchOpponent {
                opponent: 2,
                last: 1
            })
        );
        assert_eq!(
            hard.encode(ConceptValue::Range(true), None),
            Err(ConceptError::NeedsOpponent {
                concept: Concept::Range,
                last: 1
            })
        );
        assert_eq!(
            hard.encode(ConceptValue::Strategy(Strategy::Left), Some(0)),
            Err(ConceptError::TakesNoOpponent {
                concept: Concept::Strategy
            })
        );
        assert_eq!(
            ConceptSchema::soft(2)
                .encode(ConceptValue::Position(0.0), Some(0))
                .unwrap_err()
                .to_string(),
            "this model has no position concept (it has: range, strategy, target)"
        );
        assert_eq!(
            ConceptSchema::new(2, &[])
                .group(Concept::Strategy, None)
                .unwrap_err()
                .to_string(),
            "this model has no strategy concept (it has: none)"
        );
    }

    #[test]
    fn groups_carry_their_choices_bounds_and_titles() {
        let s = ConceptSchema::hard(2);
        let range = s.group(Concept::Range, Some(1)).unwrap();
        assert_eq!(
            (range.title, range.part.as_deref()),
            ("Range", Some("opponent 2"))
        );
        let keys: Vec<_> = range.choices.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(keys, ["false", "true"]);
        let strategy = s.group(Concept::Strategy, None).unwrap();
        assert_eq!(strategy.choices.len(), Strategy::all().len());
        assert_eq!(strategy.part, None);
        let position = s.group(Concept::Position, Some(0)).unwrap();
        assert_eq!(
            (position.bounds, position.unit),
            (Some([-1.0, 1.0]), Some("scaled"))
        );
        assert!(position.choices.is_empty());
        let json = serde_json::to_value(&s.groups[0]).unwrap();
        assert_eq!(json["choices"][1]["value"], serde_json::json!(true));
    }

    #[test]
    fn labels_name_opponents_from_one() {
        let s = ConceptSchema::hard(2);
        assert_eq!(s.node_labels[3], "opponent 2 in range");
        assert_eq!(s.groups[1].label, "Range: opponent 2");
        assert_eq!(s.groups_of(Concept::Target).next().unwrap().len, 2);
    }

    #[test]
    fn write_full_encodes_one_hots_and_values() {
        let v = ConceptValues {
            in_range: &[true, false],
            strategy: Strategy::Right,
            target: 1,
            bearing: &[0.5, -1.0],
            position: &[-0.2, 1.0],
        };
        let mut out = [9.0; 13];
        v.write_full(&mut out);
        assert_eq!(
            out,
            [0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.5, -1.0, -0.2, 1.0]
        );
    }

    #[test]
    fn concept_lists_parse() {
        assert_eq!(
            Concept::parse_list("strategy,range").unwrap(),
            vec![Concept::Range, Concept::Strategy]
        );
        assert_eq!(Concept::parse_list("soft").unwrap(), Concept::SOFT.to_vec());
        assert!(Concept::parse_list("range,speed").is_err());
    }

    #[test]
    fn mask_covers_whole_groups() {
        let s = ConceptSchema::hard(2);
        let m = s.mask_of(&[Concept::Strategy]);
        assert_eq!(m.iter().filter(|x| **x).count(), 3);
        assert!(m[4] && m[5] && m[6]);
    }
}
