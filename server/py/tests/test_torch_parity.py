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
from intervene.torch_model import load_export, save_export  # noqa: E402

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


def test_a_model_changed_in_pytorch_comes_back_through_import_and_burn_runs_it(tmp_path):
    """PyTorch -> ``save_export`` -> ``intervene import`` -> a checkpoint whose burn outputs are the
    changed PyTorch model's (so what a PyTorch trainer learns is what the dashboard serves)."""
    if not CHECKPOINTS:
        pytest.skip("no shipped checkpoints")
    folder, _ = export("hard-2v2", tmp_path)
    model = load_export(folder)
    # A few steps of gradient descent on some loss: the weights move away from the shipped ones.
    model.train()
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(4, 6, model.fc1.in_features, generator=g) * 2 - 1
    starts = torch.zeros(4, 6)
    starts[:, 0] = 1
    for _ in range(3):
        opt.zero_grad()
        out = model(obs, starts)
        (out["logits"][:, 5].mean() - out["value"].mean()).backward()
        opt.step()
    model.eval()
    tuned = save_export(model, tmp_path / "tuned")
    checkpoint = tmp_path / "tuned-ck"
    done = subprocess.run([str(BIN), "import", "--from", str(tuned), "--out", str(checkpoint)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (checkpoint / "model.json").exists() and (checkpoint / "weights.bpk").exists()
    # burn's outputs on the parity inputs are the tuned model's, not the shipped one's.
    again = tmp_path / "again"
    subprocess.run([str(BIN), "export", "--checkpoint", str(checkpoint), "--out", str(again), "--parity", str(again / "p.json")], check=True, capture_output=True)
    doc = json.loads((again / "p.json").read_text())
    obs, starts, state, iv = inputs(doc, model)
    with torch.no_grad():
        worst = max(max(diffs(model(obs, starts, state), doc["inference"]).values()), max(diffs(model(obs, starts, state, iv), doc["intervened"]).values()))
        shipped = load_export(folder)
        moved = max(diffs(shipped(obs, starts, state), doc["inference"]).values())
    assert worst <= TOLERANCE, worst
    assert moved > 100 * TOLERANCE, f"the tuned model should differ from the shipped one ({moved})"
    # A broken folder is refused with the tensor named.
    (tuned / "model.safetensors").write_bytes((tuned / "model.safetensors").read_bytes()[:-40])
    bad = subprocess.run([str(BIN), "import", "--from", str(tuned), "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert bad.returncode != 0 and "not a valid safetensors file" in bad.stderr, bad.stderr
