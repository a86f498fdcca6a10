//! The expert's concepts (paper appendix A, game.md section 7) and their one schema.
//!
//! The oracle V(z) computes, for every defender at every step, the five concepts from the true
//! state ([`ConceptValues`]). The [`ConceptSchema`] lays them out as concept nodes: names, groups,
//! kinds, node offsets and human-readable labels. The model, the trainer, the server and the web UI
//! all read this one definition; nothing else knows the layout.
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

use crate::types::Strategy;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The five concepts of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConceptKind {
    /// One-hot groups; the model applies a softmax per group.
    Discrete,
    /// Real values; the model regresses them.
    Continuous,
}

impl Concept {
    /// All five, in layout order.
    pub const ALL: [Concept; 5] = [
        Concept::Range,
        Concept::Strategy,
        Concept::Target,
        Concept::Orientation,
        Concept::Position,
    ];
    /// The hard model's concepts (all five).
    pub const HARD: [Concept; 5] = Self::ALL;
    /// The soft model's concepts (paper Section 5.1).
    pub const SOFT: [Concept; 3] = [Concept::Range, Concept::Strategy, Concept::Target];

    /// Display and wire name.
    pub fn name(self) -> &'static str {
        match self {
            Concept::Range => "range",
            Concept::Strategy => "strategy",
            Concept::Target => "target",
            Concept::Orientation => "orientation",
            Concept::Position => "position",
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
            Concept::Strategy => 3,
            Concept::Target | Concept::Orientation | Concept::Position => n,
        }
    }

    /// First node in the full layout for `n` opponents.
    pub fn full_offset(self, n: usize) -> usize {
        Concept::ALL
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

impl FromStr for Concept {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Concept::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("unknown concept `{s}` (expected range, strategy, target, orientation or position)"))
    }
}

impl fmt::Display for Concept {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One unit of the layout: a softmax group (discrete) or a single real node (continuous).
/// Interventions, losses and the UI's bars work group by group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
}

/// The concept layout of a model: which concepts, in which nodes, with which labels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
            let mut push_group = |opponent: Option<usize>, label: String, labels: Vec<String>| {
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
                });
            };
            match c {
                Concept::Range => {
                    for j in 0..n {
                        let o = j + 1;
                        push_group(
                            Some(j),
                            format!("Range: opponent {o}"),
                            vec![
                                format!("opponent {o} out of range"),
                                format!("opponent {o} in range"),
                            ],
                        );
                    }
                }
                Concept::Strategy => {
                    push_group(
                        None,
                        "Strategy".into(),
                        Strategy::ALL
                            .iter()
                            .map(|s| format!("attackers go {}", s.name()))
                            .collect(),
                    );
                }
                Concept::Target => {
                    push_group(
                        None,
                        "Target".into(),
                        (1..=n).map(|o| format!("target is opponent {o}")).collect(),
                    );
                }
                Concept::Orientation => {
                    for j in 0..n {
                        let o = j + 1;
                        push_group(
                            Some(j),
                            format!("Orientation: opponent {o}"),
                            vec![format!("bearing to opponent {o} (rad)")],
                        );
                    }
                }
                Concept::Position => {
                    for j in 0..n {
                        let o = j + 1;
                        push_group(
                            Some(j),
                            format!("Position: opponent {o}"),
                            vec![format!("distance to opponent {o} (scaled)")],
                        );
                    }
                }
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
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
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

impl OracleMode {
    /// Both modes.
    pub const ALL: [OracleMode; 2] = [OracleMode::Corrective, OracleMode::Overwrite];

    /// Command-line and wire name.
    pub fn name(self) -> &'static str {
        match self {
            OracleMode::Corrective => "corrective",
            OracleMode::Overwrite => "overwrite",
        }
    }
}

impl FromStr for OracleMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown oracle mode `{s}` (expected corrective or overwrite)"))
    }
}

impl fmt::Display for OracleMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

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
        let all = Concept::ALL;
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
