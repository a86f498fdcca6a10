"""The PyTorch trainer (``intervene.train_mappo``): its pieces against the Rust trainer's
hand-computed figures, its fresh models' layout against ``intervene export``'s, and a short run
end to end (metrics, checkpoints, resume, and ``intervene import`` of what it wrote)."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from intervene import train_mappo as tm  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
BIN = Path(os.environ.get("INTERVENE_BIN", ROOT / "target" / "release" / "intervene"))


def test_gae_and_value_norm_match_the_rust_trainers_figures():
    # server/train/src/gae.rs: gamma 0.5, lambda 0.5, done after step 1, last value 4.
    adv, ret = tm.gae(np.array([[1.0, 0.0, 2.0]], np.float32), np.array([[0.5, 1.0, 1.0]], np.float32),
                      np.array([[0.0, 1.0, 0.0]], np.float32), np.array([4.0], np.float32), 0.5, 0.5)
    assert np.allclose(adv, [[0.75, -1.0, 3.0]]) and np.allclose(ret, [[1.25, 0.0, 4.0]])
    # server/train/src/valuenorm.rs.
    n = tm.ValueNorm(0.9)
    n.update(np.array([1.0, 3.0]))
    assert np.allclose(n.stats(), (2.0, 1.0))
    n.update(np.array([4.0]))
    m, v = n.stats()
    assert np.isclose(m, 0.58 / 0.19) and np.isclose(v, 2.05 / 0.19 - (0.58 / 0.19) ** 2)
    assert np.isclose(n.denormalize(n.normalize(5.0)), 5.0)


def test_focal_and_squared_concept_loss_on_valid_nodes():
    pred = torch.tensor([[0.8, 0.2, 0.3]])
    oracle = torch.tensor([[1.0, 0.0, 0.5]])
    discrete = torch.tensor([1.0, 1.0, 0.0])
    loss = tm.concept_loss(pred, oracle, torch.ones(1, 3), discrete, 2.0)
    expected = -(0.2**2) * np.log(0.8) + 0.2**2
    assert np.isclose(float(loss), expected, atol=1e-6)
    assert float(tm.concept_loss(pred, oracle, torch.tensor([[0.0, 0.0, 1.0]]), discrete, 2.0)) == pytest.approx(0.04)


@pytest.mark.parametrize("variant", ["hard", "soft", "base"])
def test_fresh_models_have_the_layout_intervene_export_writes(variant, tmp_path):
    shipped = ROOT / "assets" / "models" / f"{variant}-2v2"
    if not BIN.exists() or not shipped.exists():
        pytest.skip(f"needs {BIN} and {shipped}")
    subprocess.run([str(BIN), "export", "--checkpoint", str(shipped), "--out", str(tmp_path / "e")], check=True, capture_output=True)
    exported = json.loads((tmp_path / "e" / "config.json").read_text())
    ours = tm.model_config(variant, "2v2", 28)
    assert ours["schema"] == exported["schema"]
    assert ours["model"] == exported["model"]


def test_a_short_run_writes_metrics_and_checkpoints_resumes_and_imports(tmp_path):
    out = tmp_path / "run"
    small = dict(teams="2v2", variant="hard", seed=3, batch_samples=400, seq_len=10, minibatch_seqs=8,
                 update_epochs=2, eval_every=1, eval_episodes=4, checkpoint_every=1, out=str(out))
    tm.train(tm.Args(total_samples=800, **small), log=lambda _: None)
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [m["iteration"] for m in lines] == [1, 2] and lines[-1]["global_step"] == 800
    for m in lines:
        assert all(np.isfinite(m[k]) for k in ("policy_loss", "value_loss", "entropy", "concept_loss"))
        assert 0.0 <= m["eval_win_rate"] <= 1.0
    assert (out / "latest.pt").exists() and (out / "best" / "model.safetensors").exists()
    with pytest.raises(SystemExit, match="--resume"):
        tm.train(tm.Args(total_samples=800, **small), log=lambda _: None)
    resumed = tm.train(tm.Args(total_samples=1200, resume=True, **small), log=lambda _: None)
    assert resumed.iteration == 3 and resumed.global_step == 1200
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [m["iteration"] for m in lines] == [1, 2, 3]
    if not BIN.exists():
        pytest.skip(f"{BIN} is missing")
    done = subprocess.run([str(BIN), "import", "--from", str(out / "best"), "--out", str(tmp_path / "ck")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    ev = subprocess.run([str(BIN), "eval", "--checkpoint", str(tmp_path / "ck"), "-n", "4"], capture_output=True, text=True)
    assert ev.returncode == 0 and "hard 2v2" in ev.stdout, ev.stderr
