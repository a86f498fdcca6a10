"""The concept policy models (hard, soft, base) in PyTorch, loading ``intervene export``'s folder.

The same network as ``intervene_policy::model`` (paper Section 4, appendix D): observation -> FC,
ReLU -> FC, ReLU -> LSTM (per-step episode resets) -> bottleneck (concept nodes, then residual)
-> IterNorm -> group-wise softmax on the discrete concept groups -> intervention -> policy head
(6 logits) and value head. Parameter names are the export's (``fc1.weight`` ...); burn stores a
layer's weight as ``[in, out]``, so ``load_export`` transposes them into ``torch.nn.Linear``.

``model.train()`` makes IterNorm whiten with the batch's statistics and update its running ones
(momentum ``iternorm_momentum``), as burn does on an autodiff device; ``model.eval()`` (the state
``load_export`` returns) uses the running statistics.

Usage::

    model = load_export("out/hard-2v2")           # config.json + model.safetensors
    out = model(obs, starts)                      # obs [B, T, obs_len], starts [B, T]
    out["logits"], out["value"], out["concepts"], out["state"]
    save_export(model, "out/tuned")               # the way back: `intervene import --from out/tuned --out CK`
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Tuple, Union

import torch
from torch import nn

__all__ = ["ConceptPolicy", "IterNorm", "FusedLstm", "load_export", "save_export"]


class IterNorm(nn.Module):
    """Iterative whitening by Newton-Schulz steps (Huang et al. 2019), with a per-node affine."""

    def __init__(self, d: int, iterations: int, momentum: float, eps: float):
        super().__init__()
        self.iterations, self.momentum, self.eps = iterations, momentum, eps
        self.gamma = nn.Parameter(torch.ones(d))
        self.beta = nn.Parameter(torch.zeros(d))
        self.register_buffer("running_mean", torch.zeros(d))
        self.register_buffer("running_whitening", torch.eye(d))

    def batch_statistics(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Batch mean ``[1, d]`` and whitening matrix ``[d, d]`` of ``x`` ``[n, d]``."""
        n, d = x.shape
        mean = x.mean(0, keepdim=True)
        centred = x - mean
        eye = torch.eye(d, dtype=x.dtype, device=x.device)
        sigma = centred.T @ centred / n + eye * self.eps
        trace = (sigma * eye).sum().reshape(1, 1)
        sigma_n = sigma / trace
        p = eye
        for _ in range(self.iterations):
            p3 = p @ p @ p
            p = p * 1.5 - (p3 @ sigma_n) * 0.5
        return mean, p / trace.sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.whiten(x, self.training)

    def whiten(self, x: torch.Tensor, batch_statistics: bool, rows: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Whitens ``x`` ``[n, d]``: with the statistics of its rows ``rows`` (a bool mask ``[n]``,
        all rows when None; padded rows stay out of them) and an update of the running ones when
        ``batch_statistics``, else with the running statistics."""
        if batch_statistics:
            mean, w = self.batch_statistics(x if rows is None else x[rows])
            with torch.no_grad():
                m = self.momentum
                self.running_mean.mul_(1.0 - m).add_(mean.squeeze(0).detach() * m)
                self.running_whitening.mul_(1.0 - m).add_(w.detach() * m)
            whitened = (x - mean) @ w
        else:
            whitened = (x - self.running_mean.unsqueeze(0)) @ self.running_whitening
        return whitened * self.gamma.unsqueeze(0) + self.beta.unsqueeze(0)


class FusedLstm(nn.Module):
    """One LSTM layer, gates input, forget, cell, output; ``starts`` zeroes the state before a step."""

    def __init__(self, d_input: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.input = nn.Linear(d_input, 4 * hidden)
        self.recurrent = nn.Linear(hidden, 4 * hidden, bias=False)

    def forward(self, x: torch.Tensor, starts: torch.Tensor, state: Tuple[torch.Tensor, torch.Tensor]):
        batch, seq, _ = x.shape
        h = self.hidden
        projected = self.input(x)
        keep = 1.0 - starts
        hidden, cell = state
        outputs = []
        for t in range(seq):
            k = keep[:, t : t + 1]
            hidden = hidden * k
            cell = cell * k
            gates = projected[:, t] + self.recurrent(hidden)
            i = torch.sigmoid(gates[:, 0:h])
            f = torch.sigmoid(gates[:, h : 2 * h])
            g = torch.tanh(gates[:, 2 * h : 3 * h])
            o = torch.sigmoid(gates[:, 3 * h : 4 * h])
            cell = f * cell + i * g
            hidden = o * torch.tanh(cell)
            outputs.append(hidden)
        return torch.stack(outputs, 1), (hidden, cell)


class Head(nn.Module):
    """FC, ReLU, FC, ReLU, linear."""

    def __init__(self, d_in: int, hidden: int, d_out: int):
        super().__init__()
        self.l1 = nn.Linear(d_in, hidden)
        self.l2 = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(torch.relu(self.l2(torch.relu(self.l1(x)))))


class ConceptPolicy(nn.Module):
    """A concept policy from an export's ``config.json`` document (``model`` and ``schema``)."""

    ACTIONS = 6

    def __init__(self, config: dict):
        super().__init__()
        m = config["model"]
        self.model_config = m
        self.schema = config["schema"]
        self.hidden = h = m["hidden"]
        self.n_concepts = j = len(self.schema["node_labels"])
        self.residual = k = m["residual"]
        self.fc1 = nn.Linear(m["obs_len"], h)
        self.fc2 = nn.Linear(h, h)
        self.lstm = FusedLstm(h, h)
        self.bottleneck = nn.Linear(h, j + k)
        self.norm = IterNorm(j + k, m["iternorm_iterations"], m["iternorm_momentum"], m["iternorm_eps"])
        self.policy = Head(j + k, h, self.ACTIONS)
        self.value = Head(j + k, h, 1)
        # (offset, width, softmax group size or 0) per concept, as burn's spans.
        self.spans = []
        for concept in m["concepts"]:
            groups = [g for g in self.schema["groups"] if g["concept"] == concept]
            group = groups[0]["len"] if groups[0]["kind"] == "discrete" else 0
            self.spans.append((groups[0]["offset"], sum(g["len"] for g in groups), group))

    def initial_state(self, batch: int) -> Tuple[torch.Tensor, torch.Tensor]:
        """A zero recurrent state for ``batch`` rows."""
        w = self.fc1.weight
        z = torch.zeros(batch, self.hidden, dtype=w.dtype, device=w.device)
        return z, z.clone()

    def group_softmax(self, c: torch.Tensor) -> torch.Tensor:
        rows = c.shape[0]
        parts = []
        for offset, width, group in self.spans:
            part = c[:, offset : offset + width]
            if group:
                part = torch.softmax(part.reshape(rows, width // group, group), 2).reshape(rows, width)
            parts.append(part)
        return torch.cat(parts, 1)

    def forward(
        self,
        obs: torch.Tensor,
        starts: torch.Tensor,
        state: Optional[Tuple[torch.Tensor, torch.Tensor]] = None,
        intervention: Optional[Tuple[torch.Tensor, torch.Tensor]] = None,
    ) -> dict:
        """Runs ``seq`` steps for ``batch`` agents.

        Shapes: obs ``[batch, seq, obs_len]``; starts ``[batch, seq]`` (1 where an episode starts);
        intervention ``(mask, values)``, each ``[batch * seq, j]``, rows batch-major. Returns
        ``logits [rows, 6]``, ``value [rows, 1]``, ``concepts`` and ``applied`` ``[rows, j]`` (None
        for base) and ``state`` (hidden, cell).
        """
        batch = obs.shape[0]
        if state is None:
            state = self.initial_state(batch)
        z, state = self.encode(obs, starts, state)
        concepts, applied, head_in = self.concept_layer(self.norm(z), intervention)
        return {
            "logits": self.policy(head_in),
            "value": self.value(head_in),
            "concepts": concepts,
            "applied": applied,
            "state": state,
        }

    def encode(self, obs: torch.Tensor, starts: torch.Tensor, state: Tuple[torch.Tensor, torch.Tensor]):
        """The trunk up to the bottleneck, before IterNorm: ``([batch * seq, j + k], state)``."""
        batch, seq, _ = obs.shape
        x = torch.relu(self.fc2(torch.relu(self.fc1(obs))))
        x, state = self.lstm(x, starts, state)
        return self.bottleneck(x.reshape(batch * seq, self.hidden)), state

    def concept_layer(self, z: torch.Tensor, intervention: Optional[Tuple[torch.Tensor, torch.Tensor]] = None):
        """The whitened bottleneck ``z`` to ``(concepts, applied, head_in)``: the group softmax,
        the intervention, then the concepts with the residual (concepts None for base)."""
        j = self.n_concepts
        if j == 0:
            return None, None, z
        concepts = self.group_softmax(z[:, :j])
        if intervention is not None:
            mask, values = intervention
            applied = concepts * (1.0 - mask) + values * mask
        else:
            applied = concepts
        head_in = torch.cat([applied, z[:, j : j + self.residual]], 1) if self.residual else applied
        return concepts, applied, head_in


def load_export(folder: Union[str, Path], dtype: torch.dtype = torch.float32) -> ConceptPolicy:
    """The model of an ``intervene export`` folder, in eval mode (IterNorm on running statistics)."""
    from safetensors.torch import load_file

    folder = Path(folder)
    config_path, weights_path = folder / "config.json", folder / "model.safetensors"
    for p in (config_path, weights_path):
        if not p.exists():
            raise FileNotFoundError(f"{p} is missing; write the folder with `intervene export --checkpoint DIR --out {folder}`")
    config = json.loads(config_path.read_text())
    if config.get("format") != 1:
        raise ValueError(f"{config_path}: export format {config.get('format')!r} is not the supported 1")
    model = ConceptPolicy(config)
    tensors = load_file(str(weights_path))
    state = {}
    for name, t in tensors.items():
        # burn's Linear weights are [in, out]; torch's are [out, in].
        if name.endswith(".weight") and t.dim() == 2:
            t = t.T.contiguous()
        state[name] = t
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"{weights_path} does not fit the model in {config_path}: missing {missing}, unexpected {unexpected}")
    return model.to(dtype).eval()


def save_export(model: ConceptPolicy, folder: Union[str, Path]) -> Path:
    """Writes ``model`` as an ``intervene export`` folder (``config.json`` + ``model.safetensors``,
    float32, burn's names and ``[in, out]`` weights), the inverse of ``load_export``:
    ``intervene import --from FOLDER --out CHECKPOINT`` makes it a checkpoint that ``serve``,
    ``eval`` and the rest load. Returns the folder."""
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for name, t in model.state_dict().items():
        t = t.detach().to(torch.float32).cpu()
        # torch's Linear weights are [out, in]; burn's are [in, out].
        if name.endswith(".weight") and t.dim() == 2:
            t = t.T
        tensors[name] = t.contiguous()
    save_file(tensors, str(folder / "model.safetensors"), metadata={"format": "intervene-export/1"})
    config = {"format": 1, "model": model.model_config, "schema": model.schema}
    (folder / "config.json").write_text(json.dumps(config, indent=2))
    return folder
