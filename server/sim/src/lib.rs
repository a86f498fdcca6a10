//! The tag game of "Concept Learning for Interpretable Multi-Agent Reinforcement Learning"
//! (Zabounidis et al., CoRL 2022), Section 5.1 and appendices A-B, built on FortAttack v1.
//!
//! Attackers (scripted: `left`, `right`, `random`) try to reach a fort; defenders (the learning
//! team) tag them. The crate holds the rules and nothing else: no policy, no IO.
//! - [`GameConfig`]: every number, with the `sim` and `real` profiles;
//! - [`Env`]: one episode; [`BatchEnv`]: many, stepped together with automatic reset;
//! - [`ConceptSchema`] and [`ConceptValues`]: the oracle's concepts and their one layout;
//! - [`defenders`]: reference defender policies (`noop`, `random`, `spin-tag`, `heuristic`);

#![warn(missing_docs)]

pub mod attackers;
pub mod batch;
pub mod concepts;
pub mod config;
pub mod defenders;
pub mod env;
pub mod named;
pub mod rng;
pub mod types;

pub use batch::BatchEnv;
pub use concepts::{
    Choice, Concept, ConceptError, ConceptGroup, ConceptKind, ConceptSchema, ConceptValue,
    ConceptValues, OracleMode, OracleTolerance,
};
pub use config::{ConfigError, GameConfig, ObservationFrame};
pub use env::{Body, Env, RewardTerms, OBS_PER_AGENT};
pub use named::Named;
// The derives `named!` relies on, for the crates that name their own enums.
pub use strum;
pub use types::{Action, Outcome, Strategy, StrategyChoice, TagEvent, Teams};
