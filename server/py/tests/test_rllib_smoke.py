"""Smoke test of the RLlib example: two PPO iterations on a local Ray instance.

Slow (Ray's start-up and torch) and heavy to install, so it runs only from the extra command
``scripts/test-python --rllib`` (which installs requirements-rllib.txt and sets
INTERVENE_RLLIB_SMOKE=1); otherwise it is skipped.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "rllib_defenders.py"


@pytest.mark.skipif(os.environ.get("INTERVENE_RLLIB_SMOKE") != "1", reason="RLlib smoke test: run `scripts/test-python --rllib`")
def test_rllib_example_trains_a_few_iterations():
    pytest.importorskip("ray.rllib")
    cmd = [sys.executable, str(EXAMPLE), "--iterations", "2", "--env-runners", "0", "--batch", "500",
           "--epochs", "2", "--num-cpus", "2", "--json"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    last = json.loads(run.stdout.strip().splitlines()[-1])
    assert last["iteration"] == 2
    assert last["env_steps"] >= 1000
    assert last["episodes"] > 0
    assert 0.0 <= last["defenders_win"] <= 1.0
