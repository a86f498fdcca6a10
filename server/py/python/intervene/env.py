"""The tag game as a PettingZoo ``ParallelEnv``: the learning defenders are the agents.

The attackers are the simulator's scripts (left / right sweep, random), so only defenders are
agents: ``defender_0`` .. ``defender_{n-1}``. Spaces are Gymnasium spaces: observations are
``Box(float32, (7 * n_agents,))`` in the configured frame (game.md section 6), actions are
``Discrete(6)`` (noop, forward, backward, rotate_left, rotate_right, tag).

Episodes: every defender stays in ``agents`` until the game ends, as in the Rust trainer: a
tagged defender's actions are ignored (its observation's alive flag and ``infos[a]["alive"]`` say
it is out) and it still receives the team's R_win / R_lose at the end. When the attackers reach the
fort or are all tagged, every defender is terminated; at the step limit (a defenders' win) they are
truncated, as Gymnasium's time limits are. Once every defender is tagged nothing they do matters,
so that step plays the rest of the episode out (attackers by script) and returns its summed
rewards and the outcome. Rewards are the simulator's per-defender R (paper appendix B).

``infos[agent]`` holds the oracle's concepts in the full layout (``concepts``, 5n + 3 floats)
with their mask (``concept_mask``: 0 where a concept is a tagged agent's constant), the reward
terms, the attackers' strategy, the episode's outcome once it has one, and ``concept_schema``
(the layout as a dict, one shared object; also ``env.concept_schema``).

``infos[agent]["action_mask"]`` (int8, 6) marks the actions that do anything: all six for a
defender in play, only ``noop`` for a tagged one (whose actions are ignored). ``state()`` is the
global state for centralised critics: every agent's world-frame ``x, y, vx, vy, heading, alive``
(defenders first), then the step as a fraction of the limit (``state_space``).

Seeding follows Gymnasium: ``reset(seed=s)`` re-seeds ``np_random`` and the episode;
``reset()`` without a seed draws the next episode's seed from ``np_random``, so a seeded first
reset fixes every later episode. ``seed=`` at construction is the seed of the first reset when it
passes none. Seeds are ints in ``0 .. 2**64 - 1`` everywhere in the package.

Copies: an env pickles (and ``copy.deepcopy``-s) mid-episode, as its constructor's arguments, its
``np_random`` state, the episode's seed and the actions played since the episode began (at most
``max_steps`` of them); unpickling rebuilds it and replays them, which the simulator's
determinism makes exact. So SuperSuit's ``concat_vec_envs_v1`` and launchers that ship envs to
workers work.

Threads: one env is not for two threads at once. The native game is borrowed for each call, and a
second thread calling into the same env meanwhile gets ``RuntimeError: Already borrowed``, never a
corrupt state; give each thread its own env (they share nothing).

Rendering: ``render_mode="ansi"`` returns one text line per agent, ``"human"`` prints it and
returns ``None`` (there is no window), ``"rgb_array"`` returns a 256 x 256 top-down picture
(fort, defenders green, attackers red, tagged ones dimmed, a tick for each heading).
"""

from __future__ import annotations

import json
from typing import Any, Optional

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from . import _core

__all__ = ["TagParallelEnv", "parallel_env", "ACTION_NAMES", "REWARD_TERMS", "SEED_LIMIT", "STATE_COLUMNS"]

ACTION_NAMES: tuple = tuple(_core.ACTION_NAMES)
REWARD_TERMS = ("orientation", "miss", "tagged", "lose", "tag", "win")
_SEED_LIMIT = 2**63
#: Seeds are ints in ``0 .. SEED_LIMIT - 1`` everywhere (the simulator's seeds are 64-bit).
SEED_LIMIT = 2**64
#: Columns of ``state()`` per agent.
STATE_COLUMNS = ("x", "y", "vx", "vy", "heading", "alive")
_MASK_ALIVE = np.ones(6, np.int8)
_MASK_TAGGED = np.array([1, 0, 0, 0, 0, 0], np.int8)
_MASK_ALIVE.flags.writeable = False
_MASK_TAGGED.flags.writeable = False


def _check_seed(seed: Any, what: str) -> Optional[int]:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{what} must be an int or None, got {type(seed).__name__}")
    seed = int(seed)
    if not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"{what} must be a non-negative int below 2**64, got {seed}")
    return seed


def _check_str(value: Any, what: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{what} must be a str, got {type(value).__name__}")
    return value


class TagParallelEnv(ParallelEnv):
    """The defenders of one tag game, stepped together (see the module doc)."""

    metadata = {"name": "intervene_tag_v0", "render_modes": ["ansi", "human", "rgb_array"], "is_parallelizable": True}

    def __init__(
        self,
        teams: str = "2v2",
        profile: str = "sim",
        severity: Optional[float] = None,
        observation_frame: str = "egocentric",
        seed: Optional[int] = None,
        strategy: str = "sampled",
        render_mode: Optional[str] = None,
    ):
        _check_str(teams, "teams")
        _check_str(profile, "profile")
        _check_str(observation_frame, "observation_frame")
        _check_str(strategy, "strategy")
        if severity is not None:
            if isinstance(severity, bool) or not isinstance(severity, (int, float, np.floating, np.integer)):
                raise TypeError(f"severity must be a number or None, got {type(severity).__name__}")
            severity = float(severity)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported (expected None or one of {self.metadata['render_modes']})"
            )
        self._args = (teams, profile, severity, observation_frame, seed, strategy, render_mode)
        self._default_seed = _check_seed(seed, "seed")
        self._game = _core.Game(teams, profile, severity, observation_frame, strategy)
        self.render_mode = render_mode
        self.teams = teams
        self.profile = profile
        self.severity = severity
        self.observation_frame = observation_frame
        nd, ol = self._game.n_defenders, self._game.obs_len
        self.possible_agents = [f"defender_{d}" for d in range(nd)]
        self.agents: list = []
        self._index = {a: d for d, a in enumerate(self.possible_agents)}
        low = np.full(ol, -np.inf, dtype=np.float32)
        high = np.full(ol, np.inf, dtype=np.float32)
        # Every agent block starts with its alive flag.
        low[0::7], high[0::7] = 0.0, 1.0
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(_core.ACTION_COUNT) for a in self.possible_agents}
        self.concept_schema: dict = json.loads(self._game.schema_json)
        self.config: dict = json.loads(self._game.config_json)
        self.max_steps: int = self._game.max_steps
        self.np_random, self.np_random_seed = seeding.np_random(self._default_seed)
        self._seeded_once = False
        self._actions = np.zeros(nd, dtype=np.int64)
        self._ended = True
        # The episode as it can be replayed: its seed, and the native game's trace of every step's
        # actions (None: the play-out once every defender is tagged).
        self._episode_seed: Optional[int] = None
        # What the native fast path of step() needs: the agents in order, and the infos' shared
        # parts (the schema, the two action masks, the reward terms' names).
        self._names = tuple(self.possible_agents)
        self._ctx = (self.concept_schema, _MASK_ALIVE, _MASK_TAGGED, REWARD_TERMS)
        n_agents = nd + self._game.n_attackers
        self.state_space = spaces.Box(-np.inf, np.inf, (len(STATE_COLUMNS) * n_agents + 1,), np.float32)

    def __getstate__(self) -> dict:
        return {
            "args": self._args,
            "np_random": self.np_random.bit_generator.state,
            "np_random_seed": self.np_random_seed,
            "seeded_once": self._seeded_once,
            "episode_seed": self._episode_seed,
            "trace": self._game.trace() if self._episode_seed is not None else [],
            "agents": list(self.agents),
            "ended": self._ended,
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(*state["args"])
        self.np_random.bit_generator.state = state["np_random"]
        self.np_random_seed = state["np_random_seed"]
        self._seeded_once = state["seeded_once"]
        if state["episode_seed"] is not None:
            self._game.reset(state["episode_seed"])
            self._episode_seed = state["episode_seed"]
            for a in state["trace"]:
                if a is None:
                    self._game.play_out()
                else:
                    self._game.step(np.asarray(a, dtype=np.int64))
        self.agents = list(state["agents"])
        self._ended = state["ended"]

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._agent_check(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[self._agent_check(agent)]

    def _agent_check(self, agent: Any) -> str:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; the agents are {self.possible_agents}")
        return agent

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = _check_seed(seed, "seed")
        if seed is None and not self._seeded_once and self._default_seed is not None:
            seed = self._default_seed
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self._seeded_once = True
        episode_seed = int(self.np_random.integers(0, _SEED_LIMIT))
        self._game.reset(episode_seed)
        self._episode_seed = episode_seed
        self.agents = list(self.possible_agents)
        self._ended = False
        obs, concepts, masks, _rewards, alive = self._game.arrays()
        infos = self._infos(concepts, masks, self._game.reward_terms(), alive, None, self.agents)
        return {a: obs[self._index[a]] for a in self.agents}, infos

    def step(self, actions: dict):
        if self._ended or not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset() first")
        if type(actions) is dict:
            # The usual input (every agent, plain ints in range) is stepped and answered in one
            # native call; anything else comes back None and is checked below.
            done = self._game.step_dicts(actions, self._names, self._ctx)
            if done is not None:
                outcome = done[5]
                if outcome is not None:
                    self.agents = []
                    self._ended = True
                return done[:5]
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict of agent name to action, got {type(actions).__name__}")
        index, values = self._index, [0] * len(self.possible_agents)
        for agent, action in actions.items():
            d = index.get(agent)
            if d is None:
                raise ValueError(f"action for unknown agent {agent!r}; the agents are {self.possible_agents}")
            # Plain ints in range pass at once; anything else is checked (and converted) in full.
            values[d] = action if type(action) is int and 0 <= action < _core.ACTION_COUNT else self._action_value(agent, action)
        # Every defender stays in `agents` until the game ends, and unknown names were refused.
        if len(actions) != len(self.agents):
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"missing actions for {missing}; every agent in env.agents acts each step")
        self._actions[:] = values
        outcome = self._game.step(self._actions)
        obs, concepts, masks, rewards, alive = self._game.arrays()
        if outcome is None and not alive.any():
            # Every defender is out: play the rest out (their actions are ignored anyway), in one
            # native call; the game's trace marks it with None.
            outcome, rest = self._game.play_out()
            rewards = rewards + rest
            obs, concepts, masks, _, alive = self._game.arrays()
        # `agents` is every possible agent, in order, until the end.
        live = self.agents
        truncated = outcome == "time_limit"
        terminated = outcome is not None and not truncated
        obs_d = dict(zip(live, obs))
        rew_d = dict(zip(live, rewards.tolist()))
        term_d = dict.fromkeys(live, terminated)
        trunc_d = dict.fromkeys(live, truncated)
        infos = self._infos(concepts, masks, self._game.reward_terms(), alive, outcome, live)
        if outcome is not None:
            self.agents = []
        self._ended = outcome is not None
        return obs_d, rew_d, term_d, trunc_d, infos

    @staticmethod
    def _action_value(agent: str, action: Any) -> int:
        if isinstance(action, np.ndarray):
            if action.shape not in ((), (1,)):
                raise ValueError(f"action for {agent!r} must be one integer, got an array of shape {action.shape}")
            action = action.reshape(()).item()
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
            raise TypeError(f"action for {agent!r} must be an int in 0..{_core.ACTION_COUNT}, got {action!r}")
        action = int(action)
        if not 0 <= action < _core.ACTION_COUNT:
            raise ValueError(
                f"action {action} for {agent!r} is out of range: actions are 0..{_core.ACTION_COUNT - 1} "
                f"({', '.join(ACTION_NAMES)})"
            )
        return action

    def _infos(self, concepts, masks, terms, alive, outcome, agents) -> dict:
        strategy, schema = self._game.strategy, self.concept_schema
        infos = {}
        for a, c, m, t, up in zip(agents, concepts, masks, terms.tolist(), alive.tolist()):
            infos[a] = {
                "concepts": c,
                "concept_mask": m,
                "reward_terms": dict(zip(REWARD_TERMS, t)),
                "alive": up,
                "action_mask": _MASK_ALIVE if up else _MASK_TAGGED,
                "strategy": strategy,
                "outcome": outcome,
                "concept_schema": schema,
            }
        return infos

    def state(self) -> np.ndarray:
        """The global state (see the module doc): ``state_space``-shaped float32."""
        bodies = np.asarray(self._game.bodies(), dtype=np.float32)
        return np.append(bodies.ravel(), np.float32(self._game.steps / self.max_steps))

    def render(self):
        if self.render_mode is None:
            return None
        if self.render_mode == "rgb_array":
            return self._picture()
        lines = [f"step {self._game.steps}/{self.max_steps} strategy {self._game.strategy} outcome {self._game.outcome}"]
        nd = self._game.n_defenders
        for i, (x, y, _vx, _vy, h, alive) in enumerate(self._game.bodies()):
            who = f"defender_{i}" if i < nd else f"attacker_{i - nd}"
            lines.append(f"{who:12s} x={x:+.3f} y={y:+.3f} heading={h:+.3f} {'alive' if alive else 'tagged'}")
        text = "\n".join(lines)
        if self.render_mode == "human":
            print(text, flush=True)
            return None
        return text

    def _picture(self, size: int = 256) -> np.ndarray:
        """A top-down picture of the arena, ``[size, size, 3]`` uint8."""
        w = self.config["world"]
        (x0, x1), (y0, y1) = w["x_bounds"], w["y_bounds"]
        scale = (size - 1) / max(x1 - x0, y1 - y0)
        img = np.full((size, size, 3), 20, np.uint8)
        yy, xx = np.mgrid[0:size, 0:size]

        def disk(x, y, r, colour):
            cx, cy = (x - x0) * scale, (y1 - y) * scale
            img[(xx - cx) ** 2 + (yy - cy) ** 2 <= (r * scale) ** 2] = colour

        fx, fy = w["fort_center"]
        disk(fx, fy, w["fort_radius"], (90, 80, 40))
        nd, r = self._game.n_defenders, w["agent_radius"]
        for i, (x, y, _vx, _vy, h, alive) in enumerate(self._game.bodies()):
            colour = (62, 207, 110) if i < nd else (240, 82, 79)
            disk(x, y, r, colour if alive else tuple(c // 3 for c in colour))
            disk(x + 1.6 * r * np.cos(h), y + 1.6 * r * np.sin(h), 0.4 * r, (230, 230, 230))
        return img

    def close(self):
        pass

    @property
    def steps(self) -> int:
        """Steps taken this episode."""
        return self._game.steps

    @property
    def outcome(self) -> Optional[str]:
        """How the episode ended (fort_reached, all_tagged, time_limit), once it has."""
        return self._game.outcome


def parallel_env(
    teams: str = "2v2",
    profile: str = "sim",
    severity: Optional[float] = None,
    observation_frame: str = "egocentric",
    seed: Optional[int] = None,
    strategy: str = "sampled",
    render_mode: Optional[str] = None,
) -> TagParallelEnv:
    """The tag game's defenders as a PettingZoo ``ParallelEnv`` (see the module doc).

    - ``teams``: ``"2v2"``, ``"3v3"``, ``"5v5"`` or any ``DvA`` with 1 to 16 per team;
    - ``profile``: ``"sim"`` or ``"real"`` (the shifted stand-in for the robots);
    - ``severity``: reality's severity in [0, 2] (0 = sim, 1 = real), overriding the profile's;
    - ``observation_frame``: ``"egocentric"`` or ``"world"`` (FortAttack's);
    - ``seed``: the first reset's seed when it is given none;
    - ``strategy``: ``"sampled"`` (the paper's mix) or one of ``left``, ``right``, ``random``.
    """
    return TagParallelEnv(teams, profile, severity, observation_frame, seed, strategy, render_mode)
