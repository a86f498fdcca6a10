"""Intervene's tag game for Python (CoRL 2022 "Concept Learning for Interpretable MARL").

- ``parallel_env(...)``: the defenders as a PettingZoo ``ParallelEnv`` (``intervene.env``);
- ``VectorEnv(num_envs, ...)``: many games stepped together on numpy buffers (``intervene.vector``);
- ``intervene.torch_model``: the concept policy models in PyTorch, loading ``intervene export``'s
  safetensors (needs torch and safetensors);
- ``intervene.fortattack_port``: a numpy port of FortAttack's step, the benchmark's yardstick.
"""

from ._core import ACTION_COUNT, MAX_PER_TEAM, MAX_SEVERITY, OBSERVATION_FRAMES, PROFILES
from .env import ACTION_NAMES, REWARD_TERMS, SEED_LIMIT, STATE_COLUMNS, TagParallelEnv, parallel_env
from .vector import OUTCOMES, VectorEnv, VectorStep

__all__ = [
    "ACTION_COUNT",
    "ACTION_NAMES",
    "MAX_PER_TEAM",
    "MAX_SEVERITY",
    "OBSERVATION_FRAMES",
    "OUTCOMES",
    "PROFILES",
    "REWARD_TERMS",
    "SEED_LIMIT",
    "STATE_COLUMNS",
    "TagParallelEnv",
    "VectorEnv",
    "VectorStep",
    "parallel_env",
]
