"""The PyTorch port against burn: every shipped checkpoint is exported with ``intervene export``
(its hidden ``--parity`` flag also writes fixed inputs and burn's outputs on them), loaded by
``intervene.torch_model``, and must reproduce burn within 1e-5 (max abs difference): concepts,
logits, value and LSTM state at inference, the same with an intervention, and a training-mode
forward with IterNorm's updated running statistics.

Needs torch (requirements-torch.txt) and the ``intervene`` binary (``cargo build --release`` or
``scripts/test``'s cargo run; ``INTERVENE_BIN`` overrides); skips otherwise, saying why.
"""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from intervene.torch_model import load_export  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
MODELS = ROOT / "assets" / "models"
BIN = Path(os.environ.get("INTERVENE_BIN", ROOT / "target" / "release" / "intervene"))
TOLERANCE = 1e-5
CHECKPOINTS = sorted(p.name for p in MODELS.iterdir() if (p / "model.json").exists()) if MODELS.exists() else []

# Max abs differences per checkpoint and output, printed at the end (pytest -s) for the record.
FIGURES = {}


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if FIGURES:
        worst = {}
        for per in FIGURES.values():
            for k, v in per.items():
                worst[k] = max(worst.get(k, 0.0), v)
        print("\nparity max |torch - burn| over", len(FIGURES), "checkpoints:", json.dumps(worst))


def export(name, tmp_path):
    if not BIN.exists():
        why = f"{BIN} is missing: build it with `cargo build --release --workspace` (or set INTERVENE_BIN)"
        if os.environ.get("CI"):
            pytest.fail(why)  # CI runs cargo test first, which builds it: never skip there.
        pytest.skip(why)
    out = tmp_path / name
    subprocess.run(
        [str(BIN), "export", "--checkpoint", str(MODELS / name), "--out", str(out), "--parity", str(out / "parity.json")],
        check=True,
        capture_output=True,
    )
    return out, json.loads((out / "parity.json").read_text())


def inputs(doc, model):
    b, t = doc["batch"], doc["seq"]
    i = doc["inputs"]
    h = model.hidden
    f = lambda k, shape: torch.tensor(i[k], dtype=torch.float32).reshape(shape)  # noqa: E731
    obs = f("obs", (b, t, -1))
    starts = f("starts", (b, t))
    state = (f("hidden", (b, h)), f("cell", (b, h)))
    j = model.n_concepts
    iv = (f("mask", (b * t, j)), f("values", (b * t, j))) if j else None
    return obs, starts, state, iv


def diffs(out, ref):
    d = {}
    for k in ("logits", "value", "concepts", "applied"):
        if ref[k] is None:
            assert out[k] is None
            continue
        d[k] = float(np.max(np.abs(out[k].detach().numpy().ravel() - np.asarray(ref[k], np.float32))))
    d["hidden"] = float(np.max(np.abs(out["state"][0].detach().numpy().ravel() - np.asarray(ref["hidden"]))))
    d["cell"] = float(np.max(np.abs(out["state"][1].detach().numpy().ravel() - np.asarray(ref["cell"]))))
    return d


@pytest.mark.skipif(not CHECKPOINTS, reason="no shipped checkpoints under assets/models")
@pytest.mark.parametrize("name", CHECKPOINTS)
def test_torch_reproduces_burn(name, tmp_path):
    folder, doc = export(name, tmp_path)
    model = load_export(folder)
    obs, starts, state, iv = inputs(doc, model)
    figures = {}
    with torch.no_grad():
        for k, v in diffs(model(obs, starts, state), doc["inference"]).items():
            figures[f"inference.{k}"] = v
        if iv is not None:
            for k, v in diffs(model(obs, starts, state, iv), doc["intervened"]).items():
                figures[f"intervened.{k}"] = v
        model.train()
        for k, v in diffs(model(obs, starts, state), doc["train"]).items():
            figures[f"train.{k}"] = v
        for k in ("running_mean", "running_whitening"):
            ours = getattr(model.norm, k).numpy().ravel()
            figures[f"train.{k}"] = float(np.max(np.abs(ours - np.asarray(doc["train_running_stats"][f"norm.{k}"]))))
    FIGURES[name] = figures
    bad = {k: v for k, v in figures.items() if not v <= TOLERANCE}
    assert not bad, f"{name}: outputs differ from burn by more than {TOLERANCE}: {bad}"


def test_export_header_is_plain_safetensors(tmp_path):
    if not CHECKPOINTS:
        pytest.skip("no shipped checkpoints")
    from safetensors import safe_open

    folder, _ = export(CHECKPOINTS[0], tmp_path)
    with safe_open(str(folder / "model.safetensors"), framework="np") as f:
        assert f.metadata() == {"format": "intervene-export/1"}
        names = set(f.keys())
    assert {"fc1.weight", "lstm.recurrent.weight", "norm.running_whitening", "value.out.bias"} <= names
    config = json.loads((folder / "config.json").read_text())
    assert config["format"] == 1 and "schema" in config and "model" in config


def test_load_export_explains_a_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="intervene export"):
        load_export(tmp_path / "nowhere")
