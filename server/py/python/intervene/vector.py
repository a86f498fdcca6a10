"""A Gymnasium vector environment over many native games: numpy in, numpy out.

``VectorEnv(num_games, teams, ...)`` steps ``num_games`` games together, in Rust with the GIL
released. It is a ``gymnasium.vector.VectorEnv`` whose sub-environments are the defenders: one
per defender of each game (``num_envs = num_games * n_defenders``, row ``g * n_defenders + d``),
as SuperSuit and CleanRL's PettingZoo recipes vectorise a multi-agent game, each with
``single_observation_space`` ``Box(float32, (7 * n_agents,))`` and ``single_action_space``
``Discrete(6)``. A game ends for all its defenders at once: ``terminations`` where the attackers
reached the fort or were all tagged, ``truncations`` at the step limit (a defenders' win).

Autoreset: ``metadata["autoreset_mode"]`` is ``AutoresetMode.SAME_STEP``: a game whose episode
ends starts its next one within the same ``step``, whose observations are already the new
episode's; the last observations of the one that ended are in ``infos["final_obs"]`` (an object
array, ``None`` for the rows that did not end, with the mask ``infos["_final_obs"]``), and its
outcome in ``infos["outcome"]`` (-1 none, 0 fort_reached, 1 all_tagged, 2 time_limit, per row;
``OUTCOMES``). The rewards are the step's, the ended episode's last.

``infos`` also holds, per row, the oracle's ``concepts`` and ``concept_mask`` (full layout, 5n + 3),
``alive``, and ``action_mask`` (int8, 6: only noop does anything for a tagged defender), each with
Gymnasium's ``_key`` mask.

Seeding, as Gymnasium seeds: ``reset(seed=s)`` seeds game ``g``'s episodes from
``derive_seed(s, g)`` and re-seeds ``np_random``; ``reset(seed=[s_0, ..., s_{G-1}])`` gives each game
its own; ``reset()`` without a seed draws one from ``np_random`` (which the constructor's ``seed``
fixes). Game ``g``'s k-th episode is seeded from its own seed and k, so it does not depend on when
the other games end. Seeds are ints in ``0 .. 2**64 - 1``.

``step`` returns copies (``copy=False`` at construction returns the env's own buffers, which the
next step overwrites); ``step_arrays`` is the zero-copy path: it returns ``VectorStep``, the same
arrays every step, so stepping allocates nothing that stays.

Copies: a VectorEnv pickles (and ``copy.deepcopy``-s): as its constructor's arguments, its
``np_random``, and per game its seed, its episode number and the actions of its episode so far,
which unpickling replays exactly. Threads: one VectorEnv is for one thread at a time; a second
thread calling into it meanwhile gets ``RuntimeError: Already borrowed``, never a corrupt state.
"""

from __future__ import annotations

import json
from typing import List, NamedTuple, Optional, Union

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space

from . import _core
from .env import _MASK_ALIVE, _MASK_TAGGED, _check_seed, _check_str

__all__ = ["VectorEnv", "VectorStep", "OUTCOMES"]

OUTCOMES: tuple = tuple(_core.OUTCOMES)
_TIME_LIMIT = OUTCOMES.index("time_limit")


class VectorStep(NamedTuple):
    """What ``VectorEnv.step_arrays`` returns (the env's own buffers)."""

    obs: np.ndarray  # [num_games * nd, obs_len] float32
    rewards: np.ndarray  # [num_games * nd] float32
    dones: np.ndarray  # [num_games] bool
    outcomes: np.ndarray  # [num_games] int8
    alive: np.ndarray  # [num_games * nd] bool
    concepts: np.ndarray  # [num_games * nd, 5n + 3] float32
    concept_masks: np.ndarray  # [num_games * nd, 5n + 3] float32
    final_obs: np.ndarray  # [num_games * nd, obs_len] float32: valid where the game just ended


class VectorEnv(GymVectorEnv):
    """``num_games`` tag games' defenders as a Gymnasium vector environment (see the module doc)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_games: int,
        teams: str = "2v2",
        profile: str = "sim",
        severity: Optional[float] = None,
        observation_frame: str = "egocentric",
        seed: int = 0,
        strategy: str = "sampled",
        copy: bool = True,
    ):
        if isinstance(num_games, bool) or not isinstance(num_games, (int, np.integer)):
            raise TypeError(f"num_games must be an int, got {type(num_games).__name__}")
        if num_games < 1:
            raise ValueError(f"num_games must be at least 1, got {num_games}")
        for value, what in ((teams, "teams"), (profile, "profile"), (observation_frame, "observation_frame"), (strategy, "strategy")):
            _check_str(value, what)
        seed = _check_seed(seed, "seed") or 0
        self._args = (int(num_games), teams, profile, severity, observation_frame, seed, strategy, copy)
        self._game = _core.VecGame(int(num_games), teams, profile, severity, observation_frame, strategy, seed)
        self._np_random, self._np_random_seed = seeding.np_random(seed)
        self.copy = bool(copy)
        self.num_games = self._game.num_envs
        self.n_defenders = self._game.n_defenders
        self.n_attackers = self._game.n_attackers
        self.max_steps = self._game.max_steps
        rows = self.num_games * self.n_defenders
        self.num_envs = rows
        self.obs_len, self.concept_len = self._game.obs_len, self._game.concept_len
        self.concept_schema: dict = json.loads(self._game.schema_json)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.obs_len,), np.float32)
        self.single_action_space = spaces.Discrete(_core.ACTION_COUNT)
        self.observation_space = batch_space(self.single_observation_space, rows)
        self.action_space = batch_space(self.single_action_space, rows)
        self._buf = VectorStep(
            obs=np.zeros((rows, self.obs_len), np.float32),
            rewards=np.zeros(rows, np.float32),
            dones=np.zeros(self.num_games, bool),
            outcomes=np.full(self.num_games, -1, np.int8),
            alive=np.ones(rows, bool),
            concepts=np.zeros((rows, self.concept_len), np.float32),
            concept_masks=np.zeros((rows, self.concept_len), np.float32),
            final_obs=np.zeros((rows, self.obs_len), np.float32),
        )
        # Each game's actions since its episode began (for copies), and how many steps that is.
        self._history = np.zeros((self.max_steps + 1, self.num_games, self.n_defenders), np.int8)
        self._steps = np.zeros(self.num_games, np.int64)
        self._games = np.arange(self.num_games)
        # The infos' `_key` masks: every row, shared by every step, so read-only.
        self._all = np.ones(rows, bool)
        self._all.flags.writeable = False
        self._write()

    def _write(self):
        b = self._buf
        self._game.write(b.obs, b.concepts, b.concept_masks, b.rewards, b.alive, b.dones, b.outcomes)

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a.copy() if self.copy else a

    def reset(self, *, seed: Union[int, List[int], None] = None, options: Optional[dict] = None):
        """Restarts every game (see the module doc for ``seed``); returns ``(obs, infos)``."""
        if isinstance(seed, (list, tuple, np.ndarray)):
            seeds = [_check_seed(s, "seed") for s in seed]
            if len(seeds) != self.num_games or any(s is None for s in seeds):
                raise ValueError(f"seed as a list must hold one int per game ({self.num_games}), got {len(seeds)}")
            self._game.reset(0, seeds)
        else:
            seed = _check_seed(seed, "seed")
            if seed is not None:
                self._np_random, self._np_random_seed = seeding.np_random(seed)
            else:
                seed = int(self.np_random.integers(0, 2**63))
            self._game.reset(seed)
        self._steps.fill(0)
        self._write()
        return self._out(self._buf.obs), self._infos(None)

    def arrays(self) -> VectorStep:
        """The current state in the env's own buffers (what ``step_arrays`` returns)."""
        return self._buf

    def step_arrays(self, actions) -> VectorStep:
        """Steps with ``actions``, ``[num_games, n_defenders]`` (or flat) integers in 0..6; the
        env's own buffers (see the module doc)."""
        a = np.asarray(actions)
        if a.dtype.kind not in "iu":
            raise TypeError(f"actions must be integers, got an array of dtype {a.dtype}")
        if a.size != self.num_envs:
            raise ValueError(
                f"actions must have shape ({self.num_games}, {self.n_defenders}) "
                f"(num_games, n_defenders) or ({self.num_envs},), got {a.shape}"
            )
        if a.dtype != np.int64 or not a.flags.c_contiguous:
            a = np.ascontiguousarray(a, dtype=np.int64)
        b = self._buf
        self._game.step_into(a, b.obs, b.concepts, b.concept_masks, b.rewards, b.alive, b.dones, b.outcomes, b.final_obs)
        self._history[self._steps, self._games] = a.reshape(self.num_games, self.n_defenders)
        self._steps += 1
        self._steps[b.dones] = 0
        return b

    def step(self, actions):
        """Gymnasium's step: ``(obs, rewards, terminations, truncations, infos)`` per row."""
        b = self.step_arrays(actions)
        nd = self.n_defenders
        ended = np.repeat(b.dones, nd)
        truncated = np.repeat(b.outcomes == _TIME_LIMIT, nd)
        infos = self._infos(ended)
        return self._out(b.obs), b.rewards.copy(), ended & ~truncated, truncated, infos

    def _infos(self, ended: Optional[np.ndarray]) -> dict:
        b = self._buf
        infos = {
            "concepts": b.concepts.copy(),
            "_concepts": self._all,
            "concept_mask": b.concept_masks.copy(),
            "_concept_mask": self._all,
            "alive": b.alive.copy(),
            "_alive": self._all,
            "action_mask": np.where(b.alive[:, None], _MASK_ALIVE, _MASK_TAGGED),
            "_action_mask": self._all,
            "outcome": np.repeat(b.outcomes, self.n_defenders),
            "_outcome": self._all,
        }
        if ended is not None and ended.any():
            final = np.full(self.num_envs, None, dtype=object)
            for r in np.flatnonzero(ended):
                final[r] = b.final_obs[r].copy()
            infos["final_obs"], infos["_final_obs"] = final, ended
        return infos

    def __getstate__(self) -> dict:
        lanes = [self._game.lane(g) for g in range(self.num_games)]
        return {
            "args": self._args,
            "np_random": self.np_random.bit_generator.state,
            "np_random_seed": self._np_random_seed,
            "lanes": lanes,
            "actions": [self._history[: self._steps[g], g].copy() for g in range(self.num_games)],
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(*state["args"])
        self._np_random.bit_generator.state = state["np_random"]
        self._np_random_seed = state["np_random_seed"]
        for g, ((lane_seed, episode), acts) in enumerate(zip(state["lanes"], state["actions"])):
            self._game.restore_lane(g, lane_seed, episode, np.ascontiguousarray(acts, dtype=np.int64))
            self._history[: len(acts), g] = acts
            self._steps[g] = len(acts)
        self._write()

    def close_extras(self, **kwargs):
        pass
