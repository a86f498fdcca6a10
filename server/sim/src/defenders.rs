//! Reference defenders that calibrate the game (issue: "not won for free, concepts suffice"):
//! `noop`, `random`, `spin-tag` (the local optimum the paper saw its baseline fall into) and
//! `heuristic`, a scripted defender that reads only the oracle concepts (paper appendix A).

use crate::env::Env;
use crate::rng::Rng;
use crate::types::{Action, Strategy};

/// Which reference defender.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "kebab-case")]
pub enum DefenderKind {
    /// Never acts.
    Noop,
    /// Uniformly random actions.
    Random,
    /// Alternates turning left and tagging: sweeps the tag cone around without aiming.
    SpinTag,
    /// Reads only the concepts: tag when Range says an opponent is taggable, turn to the Target,
    /// and, when Strategy names a side, advance towards the Target to meet the sweep.
    Heuristic,
}

crate::named!(DefenderKind, "defender");

/// The heuristic's knobs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeuristicParams {
    /// Turn towards the Target while |Orientation| exceeds this (radians).
    pub aim_tolerance: f32,
    /// With a side Strategy, advance while the Target's Position exceeds this (scaled distance).
    pub advance_until: f32,
}

impl Default for HeuristicParams {
    fn default() -> Self {
        Self {
            aim_tolerance: 0.12,
            advance_until: -0.45,
        }
    }
}

/// A team of reference defenders of one kind.
#[derive(Clone, Debug)]
pub struct ReferenceDefenders {
    kind: DefenderKind,
    params: HeuristicParams,
    rng: Rng,
}

impl ReferenceDefenders {
    /// Defenders of `kind`; `seed` drives the random one.
    pub fn new(kind: DefenderKind, seed: u64) -> Self {
        Self {
            kind,
            params: HeuristicParams::default(),
            rng: Rng::new(seed),
        }
    }

    /// Sets the heuristic's knobs.
    pub fn with_params(mut self, params: HeuristicParams) -> Self {
        self.params = params;
        self
    }

    /// Which kind these are.
    pub fn kind(&self) -> DefenderKind {
        self.kind
    }

    /// Writes one action per defender for the current state of `env`.
    pub fn act(&mut self, env: &Env, out: &mut [Action]) {
        for (d, a) in out.iter_mut().enumerate() {
            *a = match self.kind {
                DefenderKind::Noop => Action::Noop,
                DefenderKind::Random => Action::from_index(self.rng.below(Action::COUNT)),
                DefenderKind::SpinTag => {
                    if env.steps() % 2 == 0 {
                        Action::RotateLeft
                    } else {
                        Action::Tag
                    }
                }
                DefenderKind::Heuristic => heuristic(env, d, &self.params),
            };
        }
    }
}

/// The concept-reading defender: only `env.concepts(d)` is read.
fn heuristic(env: &Env, d: usize, p: &HeuristicParams) -> Action {
    let c = env.concepts(d);
    if c.in_range.iter().any(|&r| r) {
        return Action::Tag;
    }
    let bearing = c.bearing[c.target];
    if bearing > p.aim_tolerance {
        Action::RotateLeft
    } else if bearing < -p.aim_tolerance {
        Action::RotateRight
    } else if c.strategy != Strategy::Random && c.position[c.target] > p.advance_until {
        Action::Forward
    } else {
        Action::Noop
    }
}
