"""RLlib with the concept model (``intervene.rllib``): the RLModule against ``ConceptPolicy``, the
padding kept out of IterNorm, and a smoke run of the example's PPO with the concept loss.

The module tests need Ray (``requirements-rllib.txt``) and skip without it. The smoke run is slow
(Ray's start-up) and runs only from the extra command ``scripts/test-python --rllib`` (which
installs requirements-rllib.txt and sets INTERVENE_RLLIB_SMOKE=1); otherwise it is skipped.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "rllib_defenders.py"


def _module(variant="hard", teams="2v2"):
    pytest.importorskip("ray.rllib")
    import intervene
    from intervene.rllib import concept_module_spec

    env = intervene.parallel_env(teams=teams)
    a = env.possible_agents[0]
    torch.manual_seed(3)
    return concept_module_spec(env.observation_space(a), env.action_space(a), variant, teams).build()


def _batch(module, b, t, seed=0):
    from ray.rllib.core.columns import Columns

    g = torch.Generator().manual_seed(seed)
    obs_len = module.net.fc1.in_features
    h = torch.randn(b, module.net.hidden, generator=g) * 0.1
    c = torch.randn(b, module.net.hidden, generator=g) * 0.1
    return {Columns.OBS: torch.randn(b, t, obs_len, generator=g), Columns.STATE_IN: {"h": h, "c": c}}


@pytest.mark.parametrize("variant", ["hard", "soft", "base"])
def test_the_rl_module_acts_as_the_concept_policy_does(variant):
    from ray.rllib.core.columns import Columns

    module = _module(variant)
    batch = _batch(module, 3, 7)
    with torch.no_grad():
        out = module.forward_inference(batch)
        ref = module.net.eval()(batch[Columns.OBS], torch.zeros(3, 7),
                                (batch[Columns.STATE_IN]["h"], batch[Columns.STATE_IN]["c"]))
        values = module.compute_values(batch)
    assert out[Columns.ACTION_DIST_INPUTS].shape == (3, 7, 6)
    torch.testing.assert_close(out[Columns.ACTION_DIST_INPUTS].reshape(21, 6), ref["logits"])
    torch.testing.assert_close(out[Columns.STATE_OUT]["h"], ref["state"][0])
    torch.testing.assert_close(values.reshape(21), ref["value"].reshape(21))
    state = module.get_initial_state()
    assert state["h"].shape == (128,) and not state["h"].any()


def test_training_whitens_with_the_real_steps_only():
    """Zero padding after a chunk's real steps changes neither the outputs on the real steps nor
    IterNorm's running statistics."""
    from ray.rllib.core.columns import Columns

    module = _module("hard")
    short = _batch(module, 4, 5, seed=1)
    short[Columns.LOSS_MASK] = torch.ones(4, 5, dtype=torch.bool)
    padded = {
        Columns.OBS: torch.cat([short[Columns.OBS], torch.zeros(4, 3, short[Columns.OBS].shape[2])], 1),
        Columns.STATE_IN: short[Columns.STATE_IN],
        Columns.LOSS_MASK: torch.cat([short[Columns.LOSS_MASK], torch.zeros(4, 3, dtype=torch.bool)], 1),
    }
    before = module.net.norm.running_mean.clone()
    a = module.forward_train(short)
    mean_after_short = module.net.norm.running_mean.clone()
    module.net.norm.running_mean.copy_(before)
    b = module.forward_train(padded)
    assert not torch.equal(mean_after_short, before), "forward_train updates the running statistics"
    torch.testing.assert_close(module.net.norm.running_mean, mean_after_short)
    torch.testing.assert_close(b[Columns.ACTION_DIST_INPUTS][:, :5], a[Columns.ACTION_DIST_INPUTS])
    assert b["predicted_concepts"].shape == (4, 8, module.net.n_concepts)
    # Without the mask the padding would enter the statistics.
    module.net.norm.running_mean.copy_(before)
    del padded[Columns.LOSS_MASK]
    c = module.forward_train(padded)
    assert not torch.allclose(c[Columns.ACTION_DIST_INPUTS][:, :5], a[Columns.ACTION_DIST_INPUTS])


def test_the_concept_loss_reads_the_oracle_in_the_env_layout():
    """The learner's concept term: zero for predictions equal to the oracle on the valid nodes,
    positive otherwise, and blind to masked nodes and padded steps."""
    pytest.importorskip("ray.rllib")
    from intervene.train_mappo import concept_loss

    module = _module("soft", "3v3")
    j = module.net.n_concepts
    full = 5 * 3 + 3  # the env's layout for three opponents
    index = module.full_index
    assert j == len(index) < full, "soft takes a subset of the env's full layout"
    oracle_full = torch.rand(10, full)
    valid_full = torch.ones(10, full)
    oracle = oracle_full.index_select(-1, index)
    discrete = module.discrete
    # A one-hot oracle on discrete nodes, as the env's.
    for g in module.net.schema["groups"]:
        if g["kind"] == "discrete":
            s = slice(g["offset"], g["offset"] + g["len"])
            oracle[:, s] = torch.nn.functional.one_hot(torch.zeros(10, dtype=torch.long), g["len"]).float()
    valid = valid_full.index_select(-1, index)
    assert float(concept_loss(oracle.clone(), oracle, valid, discrete, 2.0)) == pytest.approx(0.0, abs=1e-6)
    wrong = torch.full_like(oracle, 0.5)
    assert float(concept_loss(wrong, oracle, valid, discrete, 2.0)) > 0.1
    assert float(concept_loss(wrong, oracle, torch.zeros_like(valid), discrete, 2.0)) == 0.0


@pytest.mark.skipif(os.environ.get("INTERVENE_RLLIB_SMOKE") != "1", reason="RLlib smoke test: run `scripts/test-python --rllib`")
def test_rllib_trains_the_concept_model_a_few_iterations(tmp_path):
    pytest.importorskip("ray.rllib")
    from intervene.torch_model import load_export

    export = tmp_path / "export"
    cmd = [sys.executable, str(EXAMPLE), "--iterations", "2", "--env-runners", "0", "--batch", "500",
           "--epochs", "2", "--num-cpus", "2", "--json", "--export", str(export)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    last = json.loads(run.stdout.strip().splitlines()[-1])
    assert last["iteration"] == 2
    assert last["env_steps"] >= 1000
    assert last["episodes"] > 0
    assert 0.0 <= last["defenders_win"] <= 1.0
    # The concept loss ran on the concepts the infos carried.
    assert last["concept_loss"] is not None and np.isfinite(last["concept_loss"]) and last["concept_loss"] > 0
    assert 0.0 <= last["discrete_concept_error"] <= 1.0
    model = load_export(export)
    assert model.model_config["variant"] == "hard" and model.n_concepts == 5 * 2 + 3


@pytest.mark.skipif(os.environ.get("INTERVENE_RLLIB_SMOKE") != "1", reason="RLlib smoke test: run `scripts/test-python --rllib`")
def test_rllib_trains_the_default_network_beside_it():
    pytest.importorskip("ray.rllib")
    cmd = [sys.executable, str(EXAMPLE), "--model", "fcnet", "--iterations", "1", "--env-runners", "0",
           "--batch", "500", "--epochs", "1", "--num-cpus", "2", "--json"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    last = json.loads(run.stdout.strip().splitlines()[-1])
    assert last["iteration"] == 1 and last["concept_loss"] is None
