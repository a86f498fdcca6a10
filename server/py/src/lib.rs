//! `intervene._core`: the tag game of `intervene-sim` for Python, through PyO3 and numpy.
//!
//! Two classes, both thin: [`Game`] is one [`Env`] (the PettingZoo environment in
//! `intervene/env.py` wraps it), [`VecGame`] is one [`BatchEnv`] (the vector environment in
//! `intervene/vector.py` wraps it) and writes every step's results into numpy arrays the caller
//! owns, so stepping allocates nothing on either side.
//!
//! Every argument is checked here before the simulator sees it (team sizes, profile, frame,
//! severity, strategy, actions' shape and range, stepping an ended episode), and each call into the
//! simulator runs under `catch_unwind`, so bad input is a `ValueError` / `TypeError` /
//! `RuntimeError` with a clear message and never a panic across the FFI boundary.

use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::{
    Action, BatchEnv, ConceptSchema, Env, GameConfig, ObservationFrame, Outcome, StrategyChoice,
    Teams,
};
use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyReadwriteArray1, PyReadwriteArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Number of actions (`Discrete(ACTION_COUNT)`).
const ACTION_COUNT: usize = Action::COUNT;

/// Runs `f`, turning a panic into a Python `RuntimeError` (a simulator bug, never bad input: that
/// is refused before).
fn guard<T>(f: impl FnOnce() -> T) -> PyResult<T> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|p| {
        let msg = p
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "unknown panic".into());
        PyRuntimeError::new_err(format!("internal error in the simulator: {msg}"))
    })
}

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// The game's rules from the Python arguments, validated.
fn build_config(profile: &str, severity: Option<f64>, frame: &str) -> PyResult<GameConfig> {
    let mut cfg = GameConfig::profile(profile).map_err(|e| value_error(e.message))?;
    if let Some(s) = severity {
        if !s.is_finite() || !(0.0..=MAX_SEVERITY as f64).contains(&s) {
            return Err(value_error(format!(
                "severity is {s}; it must be a number in [0, {MAX_SEVERITY}] (0 = sim, 1 = real)"
            )));
        }
        cfg = cfg.with_severity(s as f32);
    }
    let frame: ObservationFrame = frame.parse().map_err(value_error)?;
    cfg = cfg.with_frame(frame);
    cfg.validate().map_err(|e| value_error(e.to_string()))?;
    Ok(cfg)
}

fn parse_teams(teams: &str) -> PyResult<Teams> {
    teams.parse().map_err(value_error)
}

fn parse_strategy(strategy: &str) -> PyResult<StrategyChoice> {
    strategy
        .parse()
        .map_err(|e: String| value_error(format!("unknown strategy `{strategy}`: {e}")))
}

/// `-1` for no outcome, else the index in [`OUTCOMES`].
fn outcome_code(o: Option<Outcome>) -> i8 {
    match o {
        None => -1,
        Some(Outcome::FortReached) => 0,
        Some(Outcome::AllTagged) => 1,
        Some(Outcome::TimeLimit) => 2,
    }
}

/// Outcome names by code.
const OUTCOMES: [&str; 3] = ["fort_reached", "all_tagged", "time_limit"];

/// Checks `actions` holds `n` integers in `0..ACTION_COUNT` and converts them.
fn read_actions(
    actions: &PyReadonlyArrayDyn<'_, i64>,
    n: usize,
    out: &mut [Action],
) -> PyResult<()> {
    if actions.len() != n {
        return Err(value_error(format!(
            "expected {n} actions (one per defender{}), got an array of shape {:?}",
            if n == out.len() {
                ""
            } else {
                " per environment"
            },
            actions.shape()
        )));
    }
    let view = actions.as_array();
    for (slot, &a) in out.iter_mut().zip(view.iter()) {
        if !(0..ACTION_COUNT as i64).contains(&a) {
            return Err(value_error(format!(
                "action {a} is out of range: actions are integers in 0..{ACTION_COUNT} \
                 (noop, forward, backward, rotate_left, rotate_right, tag)"
            )));
        }
        *slot = Action::from_index(a as usize);
    }
    Ok(())
}

fn copy_into<T: Copy + numpy::Element>(name: &str, dst: &mut [T], src: &[T]) -> PyResult<()> {
    if dst.len() != src.len() {
        return Err(value_error(format!(
            "output array `{name}` holds {} elements; expected {}",
            dst.len(),
            src.len()
        )));
    }
    dst.copy_from_slice(src);
    Ok(())
}

fn slice_mut<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    name: &str,
    a: &'a mut numpy::PyReadwriteArray<'_, T, D>,
) -> PyResult<&'a mut [T]> {
    a.as_slice_mut()
        .map_err(|_| value_error(format!("output array `{name}` must be C-contiguous")))
}

/// One game (one episode at a time) of the defenders against the scripted attackers.
#[pyclass(module = "intervene._core")]
struct Game {
    env: Env,
    actions: Vec<Action>,
}

#[pymethods]
impl Game {
    #[new]
    #[pyo3(signature = (teams = "2v2", profile = "sim", severity = None, observation_frame = "egocentric", strategy = "sampled"))]
    fn new(
        teams: &str,
        profile: &str,
        severity: Option<f64>,
        observation_frame: &str,
        strategy: &str,
    ) -> PyResult<Self> {
        let teams = parse_teams(teams)?;
        let cfg = build_config(profile, severity, observation_frame)?;
        let choice = parse_strategy(strategy)?;
        let env =
            guard(|| Env::new(cfg, teams, choice))?.map_err(|e| value_error(e.to_string()))?;
        Ok(Self {
            actions: vec![Action::Noop; teams.defenders],
            env,
        })
    }

    /// Starts a new episode; everything random in it follows from `seed`.
    fn reset(&mut self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let env = &mut self.env;
        py.detach(|| guard(|| env.reset(seed)))
    }

    /// Steps with one action per defender (an int64 array); returns the outcome's name once the
    /// episode has ended, else `None`. Tagged defenders' actions are ignored.
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArrayDyn<'_, i64>,
    ) -> PyResult<Option<&'static str>> {
        if let Some(o) = self.env.outcome() {
            return Err(PyRuntimeError::new_err(format!(
                "step() called after the episode ended ({}); call reset() first",
                o.name()
            )));
        }
        let n = self.actions.len();
        read_actions(&actions, n, &mut self.actions)?;
        let (env, acts) = (&mut self.env, &self.actions);
        let outcome = py.detach(|| guard(|| env.step(acts)))?;
        Ok(outcome.map(Outcome::name))
    }

    /// `(observations [nd, obs_len], concepts [nd, 5n+3], concept_masks [nd, 5n+3],
    /// rewards [nd], alive [nd])` of the current state, as new float32 / bool arrays.
    #[allow(clippy::type_complexity)]
    fn arrays<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let env = &self.env;
        let nd = env.teams().defenders;
        let (ol, cl) = (env.observation_len(), env.concept_len());
        let mut obs = vec![0.0f32; nd * ol];
        let mut concepts = vec![0.0f32; nd * cl];
        let mut masks = vec![0.0f32; nd * cl];
        guard(|| {
            for d in 0..nd {
                env.write_observation(d, &mut obs[d * ol..(d + 1) * ol]);
                env.write_concepts(d, &mut concepts[d * cl..(d + 1) * cl]);
                env.write_concept_mask(d, &mut masks[d * cl..(d + 1) * cl]);
            }
        })?;
        let rewards: Vec<f32> = env.rewards().iter().map(|r| r.total()).collect();
        let alive: Vec<bool> = env.bodies()[..nd].iter().map(|b| b.alive).collect();
        Ok((
            PyArray1::from_vec(py, obs).reshape([nd, ol])?,
            PyArray1::from_vec(py, concepts).reshape([nd, cl])?,
            PyArray1::from_vec(py, masks).reshape([nd, cl])?,
            PyArray1::from_vec(py, rewards),
            PyArray1::from_vec(py, alive),
        ))
    }

    /// Each defender's reward terms for the last step, `[nd, 6]`: orientation, miss, tagged, lose,
    /// tag, win (signed as they enter the reward).
    fn reward_terms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let v: Vec<f32> = self
            .env
            .rewards()
            .iter()
            .flat_map(|r| [r.orientation, r.miss, r.tagged, r.lose, r.tag, r.win])
            .collect();
        let nd = self.env.teams().defenders;
        PyArray1::from_vec(py, v).reshape([nd, 6])
    }

    /// Number of defenders (the agents).
    #[getter]
    fn n_defenders(&self) -> usize {
        self.env.teams().defenders
    }

    /// Number of scripted attackers.
    #[getter]
    fn n_attackers(&self) -> usize {
        self.env.teams().attackers
    }

    /// Floats per observation.
    #[getter]
    fn obs_len(&self) -> usize {
        self.env.observation_len()
    }

    /// Nodes in the full concept layout (5n + 3).
    #[getter]
    fn concept_len(&self) -> usize {
        self.env.concept_len()
    }

    /// The step limit of an episode.
    #[getter]
    fn max_steps(&self) -> u32 {
        self.env.config().world.max_steps
    }

    /// Steps taken this episode.
    #[getter]
    fn steps(&self) -> u32 {
        self.env.steps()
    }

    /// The seed of the current episode.
    #[getter]
    fn seed(&self) -> u64 {
        self.env.seed()
    }

    /// How the episode ended, once it has.
    #[getter]
    fn outcome(&self) -> Option<&'static str> {
        self.env.outcome().map(Outcome::name)
    }

    /// The attackers' strategy this episode.
    #[getter]
    fn strategy(&self) -> &'static str {
        self.env.strategy().into()
    }

    /// The full concept layout (the oracle's), as JSON.
    #[getter]
    fn schema_json(&self) -> String {
        serde_json::to_string(&ConceptSchema::full(self.env.teams().attackers))
            .expect("serialisable")
    }

    /// The game's rules, as JSON.
    #[getter]
    fn config_json(&self) -> String {
        self.env.config().to_json_pretty()
    }

    /// Attacker and defender poses, `[n_agents, 6]`: x, y, vx, vy, heading, alive (for render).
    fn bodies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let b = self.env.bodies();
        let v: Vec<f32> = b
            .iter()
            .flat_map(|b| {
                [
                    b.pos[0],
                    b.pos[1],
                    b.vel[0],
                    b.vel[1],
                    b.heading,
                    b.alive as u8 as f32,
                ]
            })
            .collect();
        PyArray1::from_vec(py, v).reshape([b.len(), 6])
    }
}

/// Many games stepped together with automatic reset (`intervene_sim::BatchEnv`); results are
/// written into caller-owned numpy arrays, defender-major within each environment.
#[pyclass(module = "intervene._core")]
struct VecGame {
    batch: BatchEnv,
    cfg: GameConfig,
    teams: Teams,
    choice: StrategyChoice,
    actions: Vec<Action>,
}

#[pymethods]
impl VecGame {
    #[new]
    #[pyo3(signature = (num_envs, teams = "2v2", profile = "sim", severity = None, observation_frame = "egocentric", strategy = "sampled", seed = 0))]
    fn new(
        num_envs: usize,
        teams: &str,
        profile: &str,
        severity: Option<f64>,
        observation_frame: &str,
        strategy: &str,
        seed: u64,
    ) -> PyResult<Self> {
        if num_envs == 0 || num_envs > 1 << 20 {
            return Err(value_error(format!(
                "num_envs is {num_envs}; it must be in 1..={}",
                1 << 20
            )));
        }
        let teams = parse_teams(teams)?;
        let cfg = build_config(profile, severity, observation_frame)?;
        let choice = parse_strategy(strategy)?;
        let c = cfg.clone();
        let batch = guard(|| BatchEnv::new(c, teams, choice, num_envs, seed))?
            .map_err(|e| value_error(e.to_string()))?;
        Ok(Self {
            actions: vec![Action::Noop; num_envs * teams.defenders],
            batch,
            cfg,
            teams,
            choice,
        })
    }

    /// Restarts every environment; episode `k` of the batch then uses a seed derived from `seed`.
    fn reset(&mut self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let (cfg, teams, choice, n) = (self.cfg.clone(), self.teams, self.choice, self.batch.len());
        let batch = py.detach(|| guard(|| BatchEnv::new(cfg, teams, choice, n, seed)))?;
        self.batch = batch.map_err(|e| value_error(e.to_string()))?;
        Ok(())
    }

    /// Steps every environment with `actions` (`[num_envs, n_defenders]` int64, any shape with
    /// that many elements), then writes the results like [`VecGame::write`].
    #[allow(clippy::too_many_arguments)]
    fn step_into(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArrayDyn<'_, i64>,
        obs: PyReadwriteArray2<'_, f32>,
        concepts: PyReadwriteArray2<'_, f32>,
        concept_masks: PyReadwriteArray2<'_, f32>,
        rewards: PyReadwriteArray1<'_, f32>,
        alive: PyReadwriteArray1<'_, bool>,
        dones: PyReadwriteArray1<'_, bool>,
        outcomes: PyReadwriteArray1<'_, i8>,
    ) -> PyResult<()> {
        let n = self.actions.len();
        read_actions(&actions, n, &mut self.actions)?;
        let (batch, acts) = (&mut self.batch, &self.actions);
        py.detach(|| guard(|| batch.step(acts)))?;
        self.write(
            obs,
            concepts,
            concept_masks,
            rewards,
            alive,
            dones,
            outcomes,
        )
    }

    /// Writes the current observations `[num_envs * nd, obs_len]`, concepts and their masks
    /// `[num_envs * nd, 5n+3]`, rewards and alive flags `[num_envs * nd]`, and each environment's
    /// done flag and outcome code `[num_envs]` (-1 none, 0 fort_reached, 1 all_tagged,
    /// 2 time_limit) into the given arrays.
    #[allow(clippy::too_many_arguments)]
    fn write(
        &self,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut concepts: PyReadwriteArray2<'_, f32>,
        mut concept_masks: PyReadwriteArray2<'_, f32>,
        mut rewards: PyReadwriteArray1<'_, f32>,
        mut alive: PyReadwriteArray1<'_, bool>,
        mut dones: PyReadwriteArray1<'_, bool>,
        mut outcomes: PyReadwriteArray1<'_, i8>,
    ) -> PyResult<()> {
        let b = &self.batch;
        copy_into("obs", slice_mut("obs", &mut obs)?, b.obs())?;
        copy_into(
            "concepts",
            slice_mut("concepts", &mut concepts)?,
            b.concepts(),
        )?;
        copy_into(
            "concept_masks",
            slice_mut("concept_masks", &mut concept_masks)?,
            b.concept_masks(),
        )?;
        copy_into("rewards", slice_mut("rewards", &mut rewards)?, b.rewards())?;
        copy_into("alive", slice_mut("alive", &mut alive)?, b.alive())?;
        copy_into("dones", slice_mut("dones", &mut dones)?, b.dones())?;
        let out = slice_mut("outcomes", &mut outcomes)?;
        if out.len() != b.len() {
            return Err(value_error(format!(
                "output array `outcomes` holds {} elements; expected {}",
                out.len(),
                b.len()
            )));
        }
        for (o, f) in out.iter_mut().zip(b.finished()) {
            *o = outcome_code(*f);
        }
        Ok(())
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.batch.len()
    }

    /// Defenders per environment.
    #[getter]
    fn n_defenders(&self) -> usize {
        self.teams.defenders
    }

    /// Attackers per environment.
    #[getter]
    fn n_attackers(&self) -> usize {
        self.teams.attackers
    }

    /// Floats per observation.
    #[getter]
    fn obs_len(&self) -> usize {
        self.batch.obs_len()
    }

    /// Nodes in the full concept layout (5n + 3).
    #[getter]
    fn concept_len(&self) -> usize {
        self.batch.concept_len()
    }

    /// The full concept layout (the oracle's), as JSON.
    #[getter]
    fn schema_json(&self) -> String {
        serde_json::to_string(&ConceptSchema::full(self.teams.attackers)).expect("serialisable")
    }
}

/// The native half of the `intervene` package.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Game>()?;
    m.add_class::<VecGame>()?;
    m.add("ACTION_COUNT", ACTION_COUNT)?;
    m.add(
        "ACTION_NAMES",
        Action::ALL.iter().map(|a| a.name()).collect::<Vec<_>>(),
    )?;
    m.add("OUTCOMES", OUTCOMES.to_vec())?;
    m.add("PROFILES", intervene_sim::config::PROFILES.to_vec())?;
    m.add("OBSERVATION_FRAMES", vec!["egocentric", "world"])?;
    m.add("MAX_SEVERITY", MAX_SEVERITY)?;
    m.add("MAX_PER_TEAM", Teams::MAX_PER_TEAM)?;
    Ok(())
}
