//! Calibrations for the live suggestion (issue "Rewind, branch and blame", item 5): a model's
//! continuous concepts' miss rates on a session's game (its severity and attacker strategy),
//! which the suggestion rule needs as their uncertainty since the models have no error head
//! ([`intervene_policy::suggest`]). Each is measured once per model and game, on
//! [`CALIBRATION_EPISODES`] plain episodes of a seed family of its own, on the blocking pool
//! ([`CalibrationJob`]), and shared by every session of the model; until it is in, frames say
//! the suggestion is `calibrating`.
//!
//! Bounded: a game is keyed by its severity rounded to a multiple of 0.05 (the UI's slider moves
//! in steps of 0.1, so its values are exact) and its strategy choice, so a model holds at most
//! 41 x 4 calibrations whatever clients ask; a session runs one calibration at a time (`ws.rs`).

use crate::models::Model;
use burn::tensor::Device;
use intervene_sim::rng::derive_seed;
use intervene_sim::{Concept, Env, GameConfig, StrategyChoice};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// Plain episodes a calibration plays.
pub const CALIBRATION_EPISODES: u64 = 100;

/// Seed of the calibration episodes' seeds (no session's, evaluation's or training's).
pub const CALIBRATION_SEED: u64 = 0x5ca1_1b4a_7e5e_ed00;

/// The severity a calibration is measured at is the session's rounded to a multiple of
/// 1 / this (0.05).
pub const SEVERITY_STEPS_PER_UNIT: f32 = 20.0;

/// Miss rates per concept.
pub type MissRates = Arc<BTreeMap<Concept, f64>>;

/// Which game a calibration is of: the severity in steps of 1 / [`SEVERITY_STEPS_PER_UNIT`],
/// and the attacker strategy choice.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct GameKey {
    severity_steps: u32,
    strategy: StrategyChoice,
}

impl GameKey {
    /// The key of the `sim` rules at `severity` (in `0..=MAX_SEVERITY`) with `strategy`.
    pub fn new(severity: f32, strategy: StrategyChoice) -> Self {
        Self {
            severity_steps: (severity * SEVERITY_STEPS_PER_UNIT).round().max(0.0) as u32,
            strategy,
        }
    }

    /// The game it stands for (a division, correctly rounded, so that 0.3 is the `0.3` a
    /// client sends).
    fn game(&self) -> GameConfig {
        GameConfig::sim().with_severity(self.severity_steps as f32 / SEVERITY_STEPS_PER_UNIT)
    }
}

/// One model's calibrations, shared by every session (and clone) of it.
#[derive(Debug, Default)]
pub struct Calibrations {
    /// `None`: being measured.
    map: Mutex<HashMap<GameKey, Option<MissRates>>>,
}

impl Calibrations {
    /// The miss rates of `key`'s game, once measured.
    pub fn get(&self, key: &GameKey) -> Option<MissRates> {
        self.map
            .lock()
            .expect("calibrations lock")
            .get(key)
            .cloned()
            .flatten()
    }

    /// True (and marked as being measured) when nobody has measured or is measuring `key`.
    fn claim(&self, key: &GameKey) -> bool {
        let mut map = self.map.lock().expect("calibrations lock");
        if map.contains_key(key) {
            return false;
        }
        map.insert(key.clone(), None);
        true
    }

    fn put(&self, key: GameKey, rates: MissRates) {
        self.map
            .lock()
            .expect("calibrations lock")
            .insert(key, Some(rates));
    }

    /// Gives a claim back (a job that could not run), so that a later session tries again.
    fn release(&self, key: &GameKey) {
        let mut map = self.map.lock().expect("calibrations lock");
        if matches!(map.get(key), Some(None)) {
            map.remove(key);
        }
    }
}

/// A calibration to measure off the session (about a second for 5v5).
pub struct CalibrationJob {
    model: Model,
    key: GameKey,
}

impl CalibrationJob {
    /// The job for `model` on `key`'s game, unless it is measured or being measured, or the
    /// model has no concepts.
    pub fn claim(model: &Model, key: GameKey) -> Option<Self> {
        if model.policy.schema().is_empty() || !model.calibrations.claim(&key) {
            return None;
        }
        Some(Self {
            model: model.clone(),
            key,
        })
    }

    /// Which model and game it measures.
    pub fn of(&self) -> (&str, &GameKey) {
        (&self.model.name, &self.key)
    }

    /// Plays the calibration episodes and stores their miss rates with the model; a game that
    /// does not build, or a panic, gives the claim back (logged), so that a later session tries
    /// again.
    pub fn run(self, device: &Device) {
        let seeds: Vec<u64> = (0..CALIBRATION_EPISODES)
            .map(|k| derive_seed(CALIBRATION_SEED, k))
            .collect();
        let played = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let env = Env::new(self.key.game(), self.model.teams, self.key.strategy)
                .map_err(|e| e.to_string())?;
            let policy = &self.model.policy;
            Ok::<_, String>(intervene_policy::suggest::calibrate(
                policy, &env, &seeds, device,
            ))
        }));
        match played {
            Ok(Ok(rates)) => self.model.calibrations.put(self.key, Arc::new(rates)),
            failed => {
                let why = match failed {
                    Ok(Err(why)) => why,
                    _ => "it panicked".to_string(),
                };
                tracing::warn!("calibrating {}: {why}", self.model.name);
                self.model.calibrations.release(&self.key);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn games_are_keyed_by_rounded_severity_so_a_model_holds_few_calibrations() {
        let s = StrategyChoice::Sampled;
        // The slider's values are exact, and their neighbours share their key.
        assert_eq!(GameKey::new(0.1, s).game().reality.severity, 0.1);
        assert_eq!(GameKey::new(1.0, s).game().reality.severity, 1.0);
        for k in 0..=20 {
            let x: f32 = format!("{}", k as f32 / 10.0).parse().unwrap();
            assert_eq!(GameKey::new(x, s).game().reality.severity, x);
        }
        assert_eq!(GameKey::new(0.3, s), GameKey::new(0.3123, s));
        assert_ne!(
            GameKey::new(0.3, s),
            GameKey::new(0.3, StrategyChoice::Fixed(intervene_sim::Strategy::Left))
        );
        // Every severity a client may ask for falls in one of 41 keys per strategy.
        let keys: HashSet<GameKey> = (0..=200_000)
            .map(|k| GameKey::new(k as f32 * 1e-5, s))
            .collect();
        assert_eq!(keys.len(), 41);
    }
}
