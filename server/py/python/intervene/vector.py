"""A batched vector environment over the simulator's ``BatchEnv``: numpy in, numpy out.

``num_envs`` games step together with automatic reset; arrays are defender-major within each
environment (row ``e * n_defenders + d``). ``step`` writes into arrays allocated once at
construction and returns them, so a step allocates nothing beyond what it returns (and not even
that: the same arrays come back every step; copy what you keep). The Rust side releases the GIL
while it steps.

After a step, the observation and concepts of an environment whose episode just ended already
belong to its next episode (``dones[e]`` and ``outcomes[e]`` say it ended; its rewards are the last
step's). Outcome codes: -1 none, 0 fort_reached, 1 all_tagged, 2 time_limit (``OUTCOMES``).

Threads: as with ``parallel_env``, one VectorEnv is for one thread at a time; a second thread
calling into it meanwhile gets ``RuntimeError: Already borrowed``, never a corrupt state.
"""

from __future__ import annotations

import json
from typing import NamedTuple, Optional

import numpy as np
from gymnasium import spaces

from . import _core
from .env import _check_seed, _check_str

__all__ = ["VectorEnv", "VectorStep", "OUTCOMES"]

OUTCOMES: tuple = tuple(_core.OUTCOMES)


class VectorStep(NamedTuple):
    """What ``VectorEnv.step`` returns (the env's own buffers)."""

    obs: np.ndarray  # [num_envs * nd, obs_len] float32
    rewards: np.ndarray  # [num_envs * nd] float32
    dones: np.ndarray  # [num_envs] bool
    outcomes: np.ndarray  # [num_envs] int8
    alive: np.ndarray  # [num_envs * nd] bool
    concepts: np.ndarray  # [num_envs * nd, 5n + 3] float32
    concept_masks: np.ndarray  # [num_envs * nd, 5n + 3] float32


class VectorEnv:
    """``num_envs`` tag games stepped together (see the module doc)."""

    def __init__(
        self,
        num_envs: int,
        teams: str = "2v2",
        profile: str = "sim",
        severity: Optional[float] = None,
        observation_frame: str = "egocentric",
        seed: int = 0,
        strategy: str = "sampled",
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an int, got {type(num_envs).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        for value, what in ((teams, "teams"), (profile, "profile"), (observation_frame, "observation_frame"), (strategy, "strategy")):
            _check_str(value, what)
        seed = _check_seed(seed, "seed") or 0
        # Where an unseeded reset() draws its seed from (as Gymnasium's np_random does).
        self._seeds = np.random.default_rng(seed)
        self._game = _core.VecGame(int(num_envs), teams, profile, severity, observation_frame, strategy, seed)
        self.num_envs = self._game.num_envs
        self.n_defenders = self._game.n_defenders
        self.n_attackers = self._game.n_attackers
        rows = self.num_envs * self.n_defenders
        self.obs_len, self.concept_len = self._game.obs_len, self._game.concept_len
        self.concept_schema: dict = json.loads(self._game.schema_json)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.obs_len,), np.float32)
        self.single_action_space = spaces.Discrete(_core.ACTION_COUNT)
        self._buf = VectorStep(
            obs=np.zeros((rows, self.obs_len), np.float32),
            rewards=np.zeros(rows, np.float32),
            dones=np.zeros(self.num_envs, bool),
            outcomes=np.full(self.num_envs, -1, np.int8),
            alive=np.ones(rows, bool),
            concepts=np.zeros((rows, self.concept_len), np.float32),
            concept_masks=np.zeros((rows, self.concept_len), np.float32),
        )
        self._write()

    def _write(self):
        b = self._buf
        self._game.write(b.obs, b.concepts, b.concept_masks, b.rewards, b.alive, b.dones, b.outcomes)

    def reset(self, seed: Optional[int] = None) -> np.ndarray:
        """Restarts every game from ``seed`` (an int in ``0 .. 2**64 - 1``), or, without one, from
        a seed drawn from a stream the constructor's seed fixes; returns the observations buffer."""
        seed = _check_seed(seed, "seed")
        if seed is None:
            seed = int(self._seeds.integers(0, 2**63))
        self._game.reset(seed)
        self._write()
        return self._buf.obs

    def step(self, actions) -> VectorStep:
        """Steps with ``actions``, ``[num_envs, n_defenders]`` (or flat) integers in 0..6."""
        a = np.asarray(actions)
        if a.dtype.kind not in "iu":
            raise TypeError(f"actions must be integers, got an array of dtype {a.dtype}")
        if a.size != self.num_envs * self.n_defenders:
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.n_defenders}) "
                f"(num_envs, n_defenders), got {a.shape}"
            )
        if a.dtype != np.int64 or not a.flags.c_contiguous:
            a = np.ascontiguousarray(a, dtype=np.int64)
        b = self._buf
        self._game.step_into(a, b.obs, b.concepts, b.concept_masks, b.rewards, b.alive, b.dones, b.outcomes)
        return b
