//! `intervene._core`: the tag game of `intervene-sim` for Python, through PyO3 and numpy.
//!
//! Two classes, both thin: [`Game`] is one [`Env`] (the PettingZoo environment in
//! `intervene/env.py` wraps it), [`VecGame`] is many, each resetting in the step its episode
//! ends (the Gymnasium vector environment in `intervene/vector.py` wraps it), and writes every
//! step's results into numpy arrays the caller owns, so stepping allocates nothing on either
//! side.
//!
//! Every argument is checked here before the simulator sees it (team sizes, profile, frame,
//! severity, strategy, actions' shape and range, stepping an ended episode), and each call into the
//! simulator runs under `catch_unwind`, so bad input is a `ValueError` / `TypeError` /
//! `RuntimeError` with a clear message and never a panic across the FFI boundary.

use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::rng::derive_seed;
use intervene_sim::Named;
use intervene_sim::{
    Action, ConceptSchema, Env, GameConfig, ObservationFrame, Outcome, StrategyChoice, Teams,
};
use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyReadwriteArray1, PyReadwriteArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyInt, PyString, PyTuple};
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

impl Game {
    /// Adds the step just taken with `self.actions` to the trace.
    fn record_step(&mut self) {
        self.trace
            .push(Some(self.actions.iter().map(|a| a.index() as u8).collect()));
    }
}

/// Plays `env`'s episode out with no-ops: its outcome and each defender's rewards summed.
fn play_out(env: &mut Env) -> (Outcome, Vec<f32>) {
    let nd = env.teams().defenders;
    let noop = vec![Action::Noop; nd];
    let mut total = vec![0.0f32; nd];
    loop {
        let outcome = env.step(&noop);
        for (t, r) in total.iter_mut().zip(env.rewards()) {
            *t += r.total();
        }
        if let Some(o) = outcome {
            return (o, total);
        }
    }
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
    /// The episode as it can be replayed: every step's actions since the last reset, `None` for
    /// a play-out (`trace`).
    trace: Vec<Option<Vec<u8>>>,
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
            trace: Vec::new(),
        })
    }

    /// Starts a new episode; everything random in it follows from `seed`.
    fn reset(&mut self, py: Python<'_>, seed: u64) -> PyResult<()> {
        self.trace.clear();
        let env = &mut self.env;
        py.detach(|| guard(|| env.reset(seed)))
    }

    /// The episode's steps since the last reset, as `step` and `play_out` took them: a list of
    /// each step's actions (ints), `None` for a play-out. Replaying them after `reset(seed)` with
    /// the episode's seed rebuilds the state exactly (the simulator is deterministic).
    fn trace(&self) -> Vec<Option<Vec<u32>>> {
        // u32, not u8: PyO3 hands a Vec<u8> back as bytes.
        self.trace
            .iter()
            .map(|s| s.as_ref().map(|a| a.iter().map(|&x| x as u32).collect()))
            .collect()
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
        self.record_step();
        Ok(outcome.map(Outcome::name))
    }

    /// Plays the episode out with no-ops (every defender is tagged, so nothing they do
    /// matters); returns the outcome's name and each defender's rewards summed over those steps,
    /// `[nd]`. An episode already over is refused like `step`.
    fn play_out<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<(&'static str, Bound<'py, PyArray1<f32>>)> {
        if let Some(o) = self.env.outcome() {
            return Err(PyRuntimeError::new_err(format!(
                "play_out() called after the episode ended ({}); call reset() first",
                o.name()
            )));
        }
        let env = &mut self.env;
        let (outcome, total) = py.detach(|| guard(|| play_out(env)))?;
        self.trace.push(None);
        Ok((outcome.name(), PyArray1::from_vec(py, total)))
    }

    /// `TagParallelEnv.step` (`intervene/env.py`) in one call, for the usual input: `actions` a
    /// dict with exactly the agents of `names` (a tuple, in defender order) as keys and Python
    /// ints in `0..6` as values. Returns `None`, having changed nothing, for anything else: the
    /// caller then checks the input in Python and raises its clear error. Otherwise it steps (and,
    /// once every defender is tagged, plays the episode out, as the env does) and returns
    /// `(observations, rewards, terminations, truncations, infos, outcome)`, the five dicts the
    /// env returns and the outcome's name or `None`. `ctx` is `(concept_schema, action mask of a
    /// defender in play, of a tagged one, the reward terms' names)`, shared by every info.
    fn step_dicts<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyDict>,
        names: &Bound<'py, PyTuple>,
        ctx: &Bound<'py, PyTuple>,
    ) -> PyResult<Option<Bound<'py, PyTuple>>> {
        let nd = self.actions.len();
        if self.env.outcome().is_some() || actions.len() != nd || names.len() != nd {
            return Ok(None);
        }
        for (d, name) in names.iter().enumerate() {
            let Some(value) = actions.get_item(&name)? else {
                return Ok(None);
            };
            // Exactly int (not bool, not numpy): the checked path converts the rest.
            if !value.is_exact_instance_of::<PyInt>() {
                return Ok(None);
            }
            match value.extract::<i64>() {
                Ok(a) if (0..ACTION_COUNT as i64).contains(&a) => {
                    self.actions[d] = Action::from_index(a as usize)
                }
                _ => return Ok(None),
            }
        }
        let (schema, mask_alive, mask_tagged, term_names) = (
            ctx.get_item(0)?,
            ctx.get_item(1)?,
            ctx.get_item(2)?,
            ctx.get_item(3)?,
        );
        let (env, acts) = (&mut self.env, &self.actions);
        let (outcome, rewards, played_out) = guard(|| {
            let mut outcome = env.step(acts);
            let mut rewards: Vec<f32> = env.rewards().iter().map(|r| r.total()).collect();
            let everyone_out = !env.bodies()[..acts.len()].iter().any(|b| b.alive);
            let played_out = outcome.is_none() && everyone_out;
            if played_out {
                let (o, rest) = play_out(env);
                outcome = Some(o);
                for (r, x) in rewards.iter_mut().zip(rest) {
                    *r += x;
                }
            }
            (outcome, rewards, played_out)
        })?;
        self.record_step();
        if played_out {
            self.trace.push(None);
        }
        let env = &self.env;
        let (ol, cl) = (env.observation_len(), env.concept_len());
        // One array per kind, each agent's row a view of it (cheaper than an array per row).
        let mut obs = vec![0.0f32; nd * ol];
        let mut concepts = vec![0.0f32; nd * cl];
        let mut masks = vec![0.0f32; nd * cl];
        for d in 0..nd {
            env.write_observation(d, &mut obs[d * ol..(d + 1) * ol]);
            env.write_concepts(d, &mut concepts[d * cl..(d + 1) * cl]);
            env.write_concept_mask(d, &mut masks[d * cl..(d + 1) * cl]);
        }
        let obs = PyArray1::from_vec(py, obs).reshape([nd, ol])?;
        let concepts = PyArray1::from_vec(py, concepts).reshape([nd, cl])?;
        let masks = PyArray1::from_vec(py, masks).reshape([nd, cl])?;
        let outcome_name = outcome.map(Outcome::name);
        let truncated = outcome == Some(Outcome::TimeLimit);
        let terminated = outcome.is_some() && !truncated;
        let strategy: &'static str = env.strategy().into();
        let strategy = PyString::intern(py, strategy);
        let outcome_obj = match outcome_name {
            Some(o) => PyString::intern(py, o).into_any(),
            None => py.None().into_bound(py),
        };
        let (obs_d, rew_d, term_d, trunc_d, info_d) = (
            PyDict::new(py),
            PyDict::new(py),
            PyDict::new(py),
            PyDict::new(py),
            PyDict::new(py),
        );
        let terms = env.rewards();
        for (d, name) in names.iter().enumerate() {
            obs_d.set_item(&name, obs.get_item(d)?)?;
            rew_d.set_item(&name, rewards[d])?;
            term_d.set_item(&name, terminated)?;
            trunc_d.set_item(&name, truncated)?;
            let info = PyDict::new(py);
            info.set_item(intern!(py, "concepts"), concepts.get_item(d)?)?;
            info.set_item(intern!(py, "concept_mask"), masks.get_item(d)?)?;
            let t = &terms[d];
            let terms_d = PyDict::new(py);
            for (k, v) in
                term_names
                    .try_iter()?
                    .zip([t.orientation, t.miss, t.tagged, t.lose, t.tag, t.win])
            {
                terms_d.set_item(k?, v)?;
            }
            info.set_item(intern!(py, "reward_terms"), terms_d)?;
            let alive = env.bodies()[d].alive;
            info.set_item(intern!(py, "alive"), alive)?;
            info.set_item(
                intern!(py, "action_mask"),
                if alive { &mask_alive } else { &mask_tagged },
            )?;
            info.set_item(intern!(py, "strategy"), &strategy)?;
            info.set_item(intern!(py, "outcome"), &outcome_obj)?;
            info.set_item(intern!(py, "concept_schema"), &schema)?;
            info_d.set_item(&name, info)?;
        }
        Ok(Some(PyTuple::new(
            py,
            [
                obs_d.into_any(),
                rew_d.into_any(),
                term_d.into_any(),
                trunc_d.into_any(),
                info_d.into_any(),
                outcome_obj,
            ],
        )?))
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

/// Many games stepped together, each with automatic reset in the same step; results are written
/// into caller-owned numpy arrays, defender-major within each game. Game `e`'s episodes are
/// seeded `derive_seed(lane_seed[e], k)` for its k-th episode, so a game's episodes do not depend
/// on when the others end (as Gymnasium seeds each sub-environment), and a game is rebuilt from
/// its lane seed, its episode number and the actions of its episode so far (`restore_lane`).
#[pyclass(module = "intervene._core")]
struct VecGame {
    envs: Vec<Env>,
    lane_seeds: Vec<u64>,
    episodes: Vec<u64>,
    /// Each game's last step's outcome (set on the step an episode ended).
    finished: Vec<Option<Outcome>>,
    /// Each defender's reward in the last step, `[num_envs * nd]`.
    rewards: Vec<f32>,
    actions: Vec<Action>,
    nd: usize,
    obs_len: usize,
    concept_len: usize,
}

impl VecGame {
    fn start(&mut self, e: usize) {
        let s = derive_seed(self.lane_seeds[e], self.episodes[e]);
        self.envs[e].reset(s);
    }

    /// Writes game `e`'s observations into `obs` (its rows of `[num_games * nd, obs_len]`).
    fn write_obs(&self, e: usize, obs: &mut [f32]) {
        for d in 0..self.nd {
            let row = e * self.nd + d;
            self.envs[e]
                .write_observation(d, &mut obs[row * self.obs_len..(row + 1) * self.obs_len]);
        }
    }
}

/// Each game's lane seed from one seed: game `e`'s is `derive_seed(seed, e)`.
fn lane_seeds(n: usize, seed: u64) -> Vec<u64> {
    (0..n as u64).map(|e| derive_seed(seed, e)).collect()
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
        let proto =
            guard(|| Env::new(cfg, teams, choice))?.map_err(|e| value_error(e.to_string()))?;
        let mut game = Self {
            nd: teams.defenders,
            obs_len: proto.observation_len(),
            concept_len: proto.concept_len(),
            envs: vec![proto; num_envs],
            lane_seeds: lane_seeds(num_envs, seed),
            episodes: vec![0; num_envs],
            finished: vec![None; num_envs],
            rewards: vec![0.0; num_envs * teams.defenders],
            actions: vec![Action::Noop; num_envs * teams.defenders],
        };
        guard(|| (0..num_envs).for_each(|e| game.start(e)))?;
        Ok(game)
    }

    /// Restarts every game at its first episode: game `e` from `derive_seed(seed, e)`, or, given
    /// `lane_seeds` (one per game), from those.
    #[pyo3(signature = (seed, lane_seeds = None))]
    fn reset(&mut self, py: Python<'_>, seed: u64, lane_seeds: Option<Vec<u64>>) -> PyResult<()> {
        let n = self.envs.len();
        let seeds = match lane_seeds {
            Some(s) if s.len() != n => {
                return Err(value_error(format!(
                    "lane_seeds holds {} seeds; expected one per game ({n})",
                    s.len()
                )))
            }
            Some(s) => s,
            None => self::lane_seeds(n, seed),
        };
        self.lane_seeds = seeds;
        self.episodes.fill(0);
        self.finished.fill(None);
        self.rewards.fill(0.0);
        py.detach(|| guard(|| (0..n).for_each(|e| self.start(e))))
    }

    /// Steps every game with `actions` (`[num_envs, n_defenders]` int64, any shape with that many
    /// elements); a game whose episode ends writes its last observations into `final_obs` (its
    /// rows; the others are left as they were) and starts its next episode in the same step.
    /// Then writes the results like [`VecGame::write`].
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
        mut final_obs: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let n = self.actions.len();
        read_actions(&actions, n, &mut self.actions)?;
        let rows = self.envs.len() * self.nd;
        let fin = slice_mut("final_obs", &mut final_obs)?;
        if fin.len() != rows * self.obs_len {
            return Err(value_error(format!(
                "output array `final_obs` holds {} elements; expected {}",
                fin.len(),
                rows * self.obs_len
            )));
        }
        py.detach(|| {
            guard(|| {
                let nd = self.nd;
                for e in 0..self.envs.len() {
                    let outcome = self.envs[e].step(&self.actions[e * nd..(e + 1) * nd]);
                    for (r, t) in self.rewards[e * nd..(e + 1) * nd]
                        .iter_mut()
                        .zip(self.envs[e].rewards())
                    {
                        *r = t.total();
                    }
                    self.finished[e] = outcome;
                    if outcome.is_some() {
                        self.write_obs(e, fin);
                        self.episodes[e] += 1;
                        self.start(e);
                    }
                }
            })
        })?;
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

    /// Game `e`'s lane seed and the number of its current episode (counting from 0).
    fn lane(&self, e: usize) -> PyResult<(u64, u64)> {
        self.check_lane(e)?;
        Ok((self.lane_seeds[e], self.episodes[e]))
    }

    /// Puts game `e` at episode `episode` of lane seed `lane_seed`, after `actions`
    /// (`[steps, n_defenders]` int64: the actions played since that episode began, which are
    /// replayed). The last step's rewards and outcome read as after those steps.
    fn restore_lane(
        &mut self,
        e: usize,
        lane_seed: u64,
        episode: u64,
        actions: PyReadonlyArrayDyn<'_, i64>,
    ) -> PyResult<()> {
        self.check_lane(e)?;
        let nd = self.nd;
        if actions.len() % nd != 0 {
            return Err(value_error(format!(
                "actions holds {} elements; expected whole steps of {nd} (one per defender)",
                actions.len()
            )));
        }
        let mut acts = vec![Action::Noop; actions.len()];
        read_actions(&actions, actions.len(), &mut acts)?;
        self.lane_seeds[e] = lane_seed;
        self.episodes[e] = episode;
        self.finished[e] = None;
        self.rewards[e * nd..(e + 1) * nd].fill(0.0);
        guard(|| self.start(e))?;
        for step in acts.chunks(nd) {
            if self.envs[e].outcome().is_some() {
                return Err(value_error(format!(
                    "game {e}: the episode ended before the last of the {} steps replayed",
                    acts.len() / nd
                )));
            }
            guard(|| self.envs[e].step(step))?;
            for (r, t) in self.rewards[e * nd..(e + 1) * nd]
                .iter_mut()
                .zip(self.envs[e].rewards())
            {
                *r = t.total();
            }
        }
        if self.envs[e].outcome().is_some() {
            return Err(value_error(format!(
                "game {e}: the replayed steps end the episode; an ended episode is restarted, so \
                 restore the next one with no steps"
            )));
        }
        Ok(())
    }

    /// Writes the current observations `[num_envs * nd, obs_len]`, concepts and their masks
    /// `[num_envs * nd, 5n+3]`, the last step's rewards and the alive flags `[num_envs * nd]`,
    /// and each game's done flag and outcome code `[num_envs]` (-1 none, 0 fort_reached,
    /// 1 all_tagged, 2 time_limit: the episode that ended in the last step) into the arrays.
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
        let (n, nd) = (self.envs.len(), self.nd);
        let rows = n * nd;
        let check = |name: &str, got: usize, want: usize| -> PyResult<()> {
            if got != want {
                return Err(value_error(format!(
                    "output array `{name}` holds {got} elements; expected {want}"
                )));
            }
            Ok(())
        };
        let o = slice_mut("obs", &mut obs)?;
        check("obs", o.len(), rows * self.obs_len)?;
        let c = slice_mut("concepts", &mut concepts)?;
        check("concepts", c.len(), rows * self.concept_len)?;
        let m = slice_mut("concept_masks", &mut concept_masks)?;
        check("concept_masks", m.len(), rows * self.concept_len)?;
        let r = slice_mut("rewards", &mut rewards)?;
        check("rewards", r.len(), rows)?;
        let a = slice_mut("alive", &mut alive)?;
        check("alive", a.len(), rows)?;
        let dn = slice_mut("dones", &mut dones)?;
        check("dones", dn.len(), n)?;
        let oc = slice_mut("outcomes", &mut outcomes)?;
        check("outcomes", oc.len(), n)?;
        let cl = self.concept_len;
        for e in 0..n {
            let env = &self.envs[e];
            self.write_obs(e, o);
            for d in 0..nd {
                let row = e * nd + d;
                env.write_concepts(d, &mut c[row * cl..(row + 1) * cl]);
                env.write_concept_mask(d, &mut m[row * cl..(row + 1) * cl]);
                a[row] = env.bodies()[d].alive;
            }
            dn[e] = self.finished[e].is_some();
            oc[e] = outcome_code(self.finished[e]);
        }
        r.copy_from_slice(&self.rewards);
        Ok(())
    }

    /// Number of games.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// The step limit of an episode.
    #[getter]
    fn max_steps(&self) -> u32 {
        self.envs[0].config().world.max_steps
    }

    /// Defenders per game.
    #[getter]
    fn n_defenders(&self) -> usize {
        self.nd
    }

    /// Attackers per game.
    #[getter]
    fn n_attackers(&self) -> usize {
        self.envs[0].teams().attackers
    }

    /// Floats per observation.
    #[getter]
    fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// Nodes in the full concept layout (5n + 3).
    #[getter]
    fn concept_len(&self) -> usize {
        self.concept_len
    }

    /// The full concept layout (the oracle's), as JSON.
    #[getter]
    fn schema_json(&self) -> String {
        serde_json::to_string(&ConceptSchema::full(self.n_attackers())).expect("serialisable")
    }
}

impl VecGame {
    fn check_lane(&self, e: usize) -> PyResult<()> {
        if e >= self.envs.len() {
            return Err(value_error(format!(
                "game {e} does not exist (0 to {})",
                self.envs.len() - 1
            )));
        }
        Ok(())
    }
}

/// The concept layout (`ConceptSchema::new`) of a model with `concepts` against `n_opponents`,
/// as JSON: what a model's `config.json` holds as its `schema` (the Python trainer builds its
/// models from it, so that `intervene import` finds the layout it expects).
#[pyfunction]
fn concept_schema_json(n_opponents: usize, concepts: Vec<String>) -> PyResult<String> {
    if n_opponents == 0 || n_opponents > Teams::MAX_PER_TEAM {
        return Err(value_error(format!(
            "n_opponents is {n_opponents}; it must be in 1..={}",
            Teams::MAX_PER_TEAM
        )));
    }
    let concepts = concepts
        .iter()
        .map(|c| intervene_sim::Concept::parse_name(c).map_err(value_error))
        .collect::<PyResult<Vec<_>>>()?;
    // Through a JSON value, as `intervene export` writes it (its f32 bounds as f64s), so that
    // `intervene import` finds the same layout.
    let value =
        serde_json::to_value(ConceptSchema::new(n_opponents, &concepts)).expect("serialisable");
    Ok(value.to_string())
}

/// The native half of the `intervene` package.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Game>()?;
    m.add_class::<VecGame>()?;
    m.add_function(wrap_pyfunction!(concept_schema_json, m)?)?;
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
