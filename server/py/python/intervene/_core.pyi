"""Type stubs of the native module ``intervene._core`` (``server/py/src/lib.rs``, PyO3): the tag
game one at a time (``Game``) and many at once (``VecGame``). Use them through
``intervene.parallel_env`` and ``intervene.VectorEnv``; these are their building blocks."""

from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import numpy.typing as npt

ACTION_COUNT: int
ACTION_NAMES: List[str]
OUTCOMES: List[str]
PROFILES: List[str]
OBSERVATION_FRAMES: List[str]
MAX_SEVERITY: float
MAX_PER_TEAM: int

def concept_schema_json(n_opponents: int, concepts: List[str]) -> str:
    """The concept layout of a model with `concepts` against `n_opponents`, as JSON."""

class Game:
    """One tag game: scripted attackers, the defenders stepped with one action each."""

    def __init__(
        self,
        teams: str = "2v2",
        profile: str = "sim",
        severity: Optional[float] = None,
        observation_frame: str = "egocentric",
        strategy: str = "sampled",
    ) -> None: ...
    def reset(self, seed: int) -> None:
        """Starts a new episode; everything random in it follows from ``seed`` (0 .. 2**64 - 1)."""
    def step(self, actions: npt.NDArray[np.int64]) -> Optional[str]:
        """One action per defender; the outcome's name once the episode has ended, else None."""
    def play_out(self) -> Tuple[str, npt.NDArray[np.float32]]:
        """Plays the episode out with no-ops; the outcome and each defender's summed rewards."""
    def step_dicts(
        self, actions: Dict[str, int], names: Tuple[str, ...], ctx: Tuple[Any, ...]
    ) -> Optional[Tuple[Dict[str, Any], Dict[str, float], Dict[str, bool], Dict[str, bool], Dict[str, Dict[str, Any]], Optional[str]]]:
        """TagParallelEnv.step in one call for plain-int actions of exactly ``names``; None (nothing
        changed) for any other input. Returns the env's five dicts and the outcome."""
    def trace(self) -> List[Optional[List[int]]]:
        """Every step's actions since the last reset, None for a play-out."""
    def arrays(
        self,
    ) -> Tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
    ]:
        """(observations [nd, obs_len], concepts [nd, 5n+3], concept_masks [nd, 5n+3],
        rewards [nd], alive [nd]) of the current state, as new arrays."""
    def reward_terms(self) -> npt.NDArray[np.float32]:
        """Each defender's reward terms for the last step, [nd, 6]."""
    def bodies(self) -> npt.NDArray[np.float32]:
        """Every agent's x, y, vx, vy, heading, alive, [n_agents, 6], defenders first."""
    @property
    def n_defenders(self) -> int: ...
    @property
    def n_attackers(self) -> int: ...
    @property
    def obs_len(self) -> int: ...
    @property
    def concept_len(self) -> int: ...
    @property
    def max_steps(self) -> int: ...
    @property
    def steps(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def outcome(self) -> Optional[str]: ...
    @property
    def strategy(self) -> str: ...
    @property
    def schema_json(self) -> str: ...
    @property
    def config_json(self) -> str: ...

class VecGame:
    """``num_envs`` games stepped together, each resetting in the step its episode ends, into
    caller-owned arrays; game ``e``'s k-th episode is seeded from its lane seed and k."""

    def __init__(
        self,
        num_envs: int,
        teams: str = "2v2",
        profile: str = "sim",
        severity: Optional[float] = None,
        observation_frame: str = "egocentric",
        strategy: str = "sampled",
        seed: int = 0,
    ) -> None: ...
    def reset(self, seed: int, lane_seeds: Optional[List[int]] = None) -> None:
        """Every game at its first episode: game e from derive_seed(seed, e), or lane_seeds[e]."""
    def lane(self, e: int) -> Tuple[int, int]:
        """Game e's lane seed and the number of its current episode."""
    def restore_lane(self, e: int, lane_seed: int, episode: int, actions: npt.NDArray[np.int64]) -> None:
        """Game e at that episode, after replaying `actions` ([steps, n_defenders])."""
    def step_into(
        self,
        actions: npt.NDArray[np.int64],
        obs: npt.NDArray[np.float32],
        concepts: npt.NDArray[np.float32],
        concept_masks: npt.NDArray[np.float32],
        rewards: npt.NDArray[np.float32],
        alive: npt.NDArray[np.bool_],
        dones: npt.NDArray[np.bool_],
        outcomes: npt.NDArray[np.int8],
        final_obs: npt.NDArray[np.float32],
    ) -> None: ...
    def write(
        self,
        obs: npt.NDArray[np.float32],
        concepts: npt.NDArray[np.float32],
        concept_masks: npt.NDArray[np.float32],
        rewards: npt.NDArray[np.float32],
        alive: npt.NDArray[np.bool_],
        dones: npt.NDArray[np.bool_],
        outcomes: npt.NDArray[np.int8],
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def n_defenders(self) -> int: ...
    @property
    def n_attackers(self) -> int: ...
    @property
    def max_steps(self) -> int: ...
    @property
    def obs_len(self) -> int: ...
    @property
    def concept_len(self) -> int: ...
    @property
    def schema_json(self) -> str: ...
