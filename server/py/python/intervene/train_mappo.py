"""Recurrent MAPPO with the concept loss, in PyTorch, in one file (CleanRL's style): trains the
paper's concept policy models (hard, soft, base; paper Section 4 and appendices B, E) on
``intervene.VectorEnv`` and writes them in ``intervene export``'s layout, so that
``intervene import`` makes a checkpoint of them for ``serve`` and ``eval``.

The same algorithm and defaults as ``intervene train`` (``server/train/src/ppo.rs``):
- one policy shared by the defenders; each row (game x defender) of ``seq_len`` steps is one
  training sequence, replayed from the LSTM state stored at its first step, with the state reset
  at episode starts (CleanRL's LSTM details);
- GAE(lambda) on denormalised values, a debiased ValueNorm (MAPPO's) for the value targets,
  advantages normalised over alive steps; the clipped surrogate and the entropy averaged over
  alive steps (tagged defenders masked), the clipped Huber value loss averaged over all steps;
- the concept loss: focal (gamma 2) on each discrete group's softmax, squared error on each
  continuous node, summed over the units that carry a true value (``concept_mask``), averaged
  over steps; loss = policy - ent_coef * entropy + vf_coef * value + concept_coef * concept;
- Adam (eps 1e-5), one global gradient-norm clip, linear learning-rate and entropy schedules over
  ``--schedule-samples``; IterNorm on running statistics in rollouts, on the batch's in updates.

Samples count steps x defenders, as ``intervene train``'s ``--steps`` does. Every
``--eval-every`` iterations the policy plays ``--eval-episodes`` episodes of its own seed family on
the training profile, sampled actions; the best is written to ``OUT/best`` (an export folder),
the current one to ``OUT/latest`` with ``OUT/latest.pt`` (everything needed to resume: weights,
Adam, ValueNorm, the random streams, the environments and their LSTM state), every
``--checkpoint-every`` iterations and at the end. ``OUT/metrics.jsonl`` has one line per iteration
(CleanRL's names). ``--resume`` continues from ``OUT/latest.pt``.

Run: ``python -m intervene.train_mappo --teams 2v2 --variant hard --out runs/torch-hard-2v2``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from . import _core
from .torch_model import ConceptPolicy, save_export
from .vector import OUTCOMES, VectorEnv

WINS = (OUTCOMES.index("all_tagged"), OUTCOMES.index("time_limit"))


@dataclasses.dataclass
class Args:
    teams: str = "2v2"
    variant: str = "hard"
    profile: str = "sim"
    seed: int = 1
    total_samples: int = 6_000_000
    schedule_samples: int = 10_000_000
    batch_samples: int = 10_240
    seq_len: int = 50
    minibatch_seqs: int = 32
    update_epochs: int = 5
    lr_start: float = 1e-3
    lr_end: float = 1e-4
    ent_start: float = 0.1
    ent_end: float = 0.01
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    value_clip: float = 0.2
    vf_coef: float = 1.0
    huber_delta: float = 10.0
    max_grad_norm: float = 10.0
    concept_coef: float = 10.0
    focal_gamma: float = 2.0
    adam_eps: float = 1e-5
    value_norm_beta: float = 0.99999
    eval_every: int = 10
    eval_episodes: int = 100
    checkpoint_every: int = 5
    threads: int = 1
    out: str = "runs/torch-mappo"
    resume: bool = False


# The concepts and residual of each variant (intervene_policy::model::ModelConfig::variant).
_CONCEPTS = {
    "hard": ["range", "strategy", "target", "orientation", "position"],
    "soft": ["range", "strategy", "target"],
    "base": [],
}


def soft_residual(n_opponents: int) -> int:
    bottleneck = 32 if n_opponents <= 2 else 64 if n_opponents <= 4 else 96
    j = 3 * n_opponents + 3
    return max(bottleneck, j + 16) - j


def model_config(variant: str, teams: str, obs_len: int) -> dict:
    """An export folder's ``config.json`` for a fresh model of ``variant`` on ``teams``."""
    if variant not in _CONCEPTS:
        raise ValueError(f"unknown variant {variant!r} (hard, soft or base)")
    n_opp = int(teams.split("v")[1])
    concepts = _CONCEPTS[variant]
    residual = {"hard": 0, "soft": soft_residual(n_opp), "base": 128}[variant]
    model = {
        "variant": variant,
        "obs_len": obs_len,
        "n_opponents": n_opp,
        "concepts": concepts,
        "residual": residual,
        "hidden": 128,
        "iternorm_iterations": 2,
        "iternorm_momentum": 0.1,
        "iternorm_eps": 1e-05,
        "observation_frame": "egocentric",
    }
    return {"format": 1, "model": model, "schema": json.loads(_core.concept_schema_json(n_opp, concepts))}


class ValueNorm:
    """MAPPO's debiased running mean and variance of the returns (``valuenorm.rs``)."""

    def __init__(self, beta: float):
        self.beta, self.eps = beta, 1e-5
        self.mean = self.mean_sq = self.debias = 0.0

    def stats(self):
        d = max(self.debias, self.eps)
        m = self.mean / d
        return m, max(self.mean_sq / d - m * m, 1e-2)

    def update(self, x: np.ndarray):
        b = self.beta
        self.mean = b * self.mean + (1 - b) * float(np.mean(x, dtype=np.float64))
        self.mean_sq = b * self.mean_sq + (1 - b) * float(np.mean(np.square(x, dtype=np.float64)))
        self.debias = b * self.debias + (1 - b)

    def normalize(self, x):
        m, v = self.stats()
        return (x - m) / np.sqrt(v)

    def denormalize(self, x):
        m, v = self.stats()
        return x * np.sqrt(v) + m


def gae(rewards, values, dones, last_values, gamma, lam):
    """Advantages and returns, ``[rows, T]``; ``dones[:, t]``: the episode ended after step t."""
    rows, steps = rewards.shape
    adv = np.zeros_like(rewards)
    next_adv = np.zeros(rows, np.float32)
    next_value = last_values
    for t in range(steps - 1, -1, -1):
        nonterminal = 1.0 - dones[:, t]
        delta = rewards[:, t] + gamma * next_value * nonterminal - values[:, t]
        next_adv = delta + gamma * lam * nonterminal * next_adv
        adv[:, t] = next_adv
        next_value = values[:, t]
    return adv, adv + values


def huber(d: torch.Tensor, delta: float) -> torch.Tensor:
    a = d.abs()
    quad = a.clamp(max=delta)
    return 0.5 * quad * quad + delta * (a - quad)


def discrete_nodes(schema: dict) -> torch.Tensor:
    """1 on the concept nodes of discrete groups, 0 on continuous ones (``[j]``, the model's layout)."""
    discrete = torch.zeros(len(schema["full_index"]))
    for g in schema["groups"]:
        if g["kind"] == "discrete":
            discrete[g["offset"] : g["offset"] + g["len"]] = 1.0
    return discrete


def discrete_error(pred, oracle, valid, schema: dict) -> float:
    """1 - accuracy of the discrete groups, over the groups that carry a true value; ``pred``,
    ``oracle`` and ``valid`` are ``[rows, j]`` in ``schema``'s layout (numpy arrays or tensors)."""
    miss = n = 0
    for g in schema["groups"]:
        if g["kind"] != "discrete":
            continue
        s = slice(g["offset"], g["offset"] + g["len"])
        ok = valid[:, g["offset"]] != 0
        miss += int((pred[ok, s].argmax(1) != oracle[ok, s].argmax(1)).sum())
        n += int(ok.sum())
    return miss / max(n, 1)


def concept_loss(pred, oracle, valid, discrete, gamma):
    """Focal on discrete nodes, squared error on continuous ones, summed over valid nodes,
    averaged over rows (``intervene_policy::loss::concept_loss``)."""
    focal = -(oracle * (1.0 - pred).pow(gamma) * pred.clamp(min=1e-7).log()) * discrete
    squared = (pred - oracle).pow(2) * (1.0 - discrete)
    return ((focal + squared) * valid).sum(1).mean()


def evaluate(model: ConceptPolicy, args: Args, episodes: int, seed: int) -> float:
    """Win rate of ``episodes`` episodes (one per game, sampled actions) from seed ``seed``."""
    env = VectorEnv(episodes, args.teams, profile=args.profile, seed=seed)
    env.reset(seed=seed)
    nd = env.n_defenders
    rows = env.num_envs
    gen = torch.Generator().manual_seed(seed)
    state = model.initial_state(rows)
    starts = torch.ones(rows, 1)
    won = np.full(episodes, -1, np.int8)
    obs = torch.from_numpy(env.arrays().obs.copy())
    with torch.no_grad():
        while (won < 0).any():
            out = model(obs.unsqueeze(1), starts, state)
            state = out["state"]
            actions = torch.multinomial(torch.softmax(out["logits"], 1), 1, generator=gen).squeeze(1)
            b = env.step_arrays(actions.numpy())
            for g in np.flatnonzero(b.dones & (won < 0)):
                won[g] = int(b.outcomes[g] in WINS)
            obs = torch.from_numpy(b.obs.copy())
            starts = torch.from_numpy(np.repeat(b.dones, nd).astype(np.float32)).unsqueeze(1)
    return float(won.mean())


class Trainer:
    """The training state; ``iterate`` runs one rollout and its update."""

    def __init__(self, args: Args):
        self.args = args
        torch.manual_seed(args.seed)
        torch.set_num_threads(args.threads)
        nd = int(args.teams.split("v")[0])
        self.n_games = max(1, -(-args.batch_samples // (args.seq_len * nd)))
        self.env = VectorEnv(self.n_games, args.teams, profile=args.profile, seed=args.seed)
        self.env.reset(seed=args.seed)
        self.config = model_config(args.variant, args.teams, self.env.obs_len)
        self.model = ConceptPolicy(self.config)
        self.optim = torch.optim.Adam(self.model.parameters(), lr=args.lr_start, eps=args.adam_eps)
        self.value_norm = ValueNorm(args.value_norm_beta)
        self.gen = torch.Generator().manual_seed(args.seed + 1)
        self.rng = np.random.default_rng(args.seed + 2)
        schema = self.config["schema"]
        self.full_index = np.asarray(schema["full_index"], np.int64)
        self.discrete = discrete_nodes(schema)
        rows = self.env.num_envs
        self.state = self.model.initial_state(rows)
        self.starts = np.ones(rows, np.float32)
        self.iteration = self.global_step = 0
        self.best = -1.0

    def schedule(self, start, end):
        f = min(self.global_step / max(self.args.schedule_samples, 1), 1.0)
        return start + (end - start) * f

    def rollout(self):
        a, env, model = self.args, self.env, self.model
        rows, seq, j = env.num_envs, a.seq_len, len(self.full_index)
        nd = env.n_defenders
        buf = {
            "obs": np.zeros((rows, seq, env.obs_len), np.float32),
            "starts": np.zeros((rows, seq), np.float32),
            "actions": np.zeros((rows, seq), np.int64),
            "logp": np.zeros((rows, seq), np.float32),
            "values": np.zeros((rows, seq), np.float32),
            "rewards": np.zeros((rows, seq), np.float32),
            "dones": np.zeros((rows, seq), np.float32),
            "alive": np.zeros((rows, seq), np.float32),
            "oracle": np.zeros((rows, seq, j), np.float32),
            "valid": np.zeros((rows, seq, j), np.float32),
        }
        init = (self.state[0].clone(), self.state[1].clone())
        b = env.arrays()
        ended = wins = 0
        errors = []
        model.eval()
        with torch.no_grad():
            for t in range(seq + 1):
                obs = torch.from_numpy(b.obs.copy())
                out = model(obs.unsqueeze(1), torch.from_numpy(self.starts).unsqueeze(1), self.state)
                if t == seq:
                    last = out["value"].squeeze(1).numpy()
                    break
                self.state = out["state"]
                probs = torch.softmax(out["logits"], 1)
                actions = torch.multinomial(probs, 1, generator=self.gen).squeeze(1)
                buf["obs"][:, t] = b.obs
                buf["starts"][:, t] = self.starts
                buf["actions"][:, t] = actions.numpy()
                buf["logp"][:, t] = probs.gather(1, actions[:, None]).clamp(min=1e-12).log().squeeze(1).numpy()
                buf["values"][:, t] = out["value"].squeeze(1).numpy()
                buf["alive"][:, t] = b.alive
                if j:
                    buf["oracle"][:, t] = b.concepts[:, self.full_index]
                    buf["valid"][:, t] = b.concept_masks[:, self.full_index]
                    errors.append(discrete_error(out["concepts"].numpy(), buf["oracle"][:, t], buf["valid"][:, t], self.config["schema"]))
                env.step_arrays(actions.numpy())
                buf["rewards"][:, t] = b.rewards
                done_rows = np.repeat(b.dones, nd).astype(np.float32)
                buf["dones"][:, t] = done_rows
                self.starts = done_rows
                ended += int(b.dones.sum())
                wins += int(np.isin(b.outcomes[b.dones], WINS).sum())
        return buf, init, last, ended, wins, float(np.mean(errors)) if errors else None

    def update(self, buf, init, last):
        a, model = self.args, self.model
        raw = self.value_norm.denormalize(buf["values"])
        adv, ret = gae(buf["rewards"], raw, buf["dones"], self.value_norm.denormalize(last), a.gamma, a.gae_lambda)
        self.value_norm.update(ret)
        target = self.value_norm.normalize(ret).astype(np.float32)
        alive = buf["alive"]
        n_alive = max(alive.sum(), 1.0)
        mean = (adv * alive).sum() / n_alive
        std = np.sqrt((alive * (adv - mean) ** 2).sum() / n_alive) + 1e-5
        adv = ((adv - mean) / std).astype(np.float32)
        lr = self.schedule(a.lr_start, a.lr_end)
        ent_coef = self.schedule(a.ent_start, a.ent_end)
        for group in self.optim.param_groups:
            group["lr"] = lr
        rows, seq = alive.shape
        t = {k: torch.from_numpy(v) for k, v in buf.items()}
        t["adv"], t["target"] = torch.from_numpy(adv), torch.from_numpy(target)
        sums, count = {}, 0
        model.train()
        for _ in range(a.update_epochs):
            order = self.rng.permutation(rows)
            for k in range(0, rows, a.minibatch_seqs):
                idx = torch.from_numpy(order[k : k + a.minibatch_seqs])
                figures = self._step(t, idx, (init[0][idx], init[1][idx]), ent_coef)
                for name, v in figures.items():
                    sums[name] = sums.get(name, 0.0) + v
                count += 1
        return {k: v / max(count, 1) for k, v in sums.items()} | {"learning_rate": lr, "ent_coef": ent_coef}

    def _step(self, t, idx, state, ent_coef):
        a = self.args
        flat = lambda k: t[k][idx].reshape(-1)  # noqa: E731
        out = self.model(t["obs"][idx], t["starts"][idx], state)
        logp_all = torch.log_softmax(out["logits"], 1)
        actions = flat("actions")
        logp = logp_all.gather(1, actions[:, None]).squeeze(1)
        log_ratio = logp - flat("logp")
        ratio = log_ratio.exp()
        mask = flat("alive")
        msum = mask.sum() + 1e-8
        adv = flat("adv")
        surr = torch.min(ratio * adv, ratio.clamp(1 - a.clip_coef, 1 + a.clip_coef) * adv)
        policy_loss = -(surr * mask).sum() / msum
        entropy = (-(logp_all.exp() * logp_all).sum(1) * mask).sum() / msum
        value = out["value"].squeeze(1)
        old, target = flat("values"), flat("target")
        clipped = old + (value - old).clamp(-a.value_clip, a.value_clip)
        value_loss = torch.max(huber(target - value, a.huber_delta), huber(target - clipped, a.huber_delta)).mean()
        if out["concepts"] is not None:
            j = len(self.full_index)
            oracle = t["oracle"][idx].reshape(-1, j)
            valid = t["valid"][idx].reshape(-1, j)
            concept = concept_loss(out["concepts"], oracle, valid, self.discrete, a.focal_gamma)
        else:
            concept = torch.zeros(())
        loss = policy_loss - ent_coef * entropy + a.vf_coef * value_loss + a.concept_coef * concept
        self.optim.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), a.max_grad_norm)
        self.optim.step()
        with torch.no_grad():
            return {
                "policy_loss": float(policy_loss),
                "value_loss": float(value_loss),
                "entropy": float(entropy),
                "concept_loss": float(concept),
                "approx_kl": float((((ratio - 1) - log_ratio) * mask).sum() / msum),
                "clipfrac": float((((ratio - 1).abs() > a.clip_coef).float() * mask).sum() / msum),
            }

    def iterate(self) -> dict:
        t0 = time.perf_counter()
        buf, init, last, ended, wins, error = self.rollout()
        t1 = time.perf_counter()
        figures = self.update(buf, init, last)
        t2 = time.perf_counter()
        rows, seq = buf["alive"].shape
        self.iteration += 1
        self.global_step += rows * seq
        return {
            "iteration": self.iteration,
            "global_step": self.global_step,
            "env_steps": self.global_step // self.env.n_defenders,
            "episodes": ended,
            "win_rate": wins / ended if ended else None,
            "discrete_concept_error": error,
            "rollout_seconds": t1 - t0,
            "update_seconds": t2 - t1,
            "sps": rows * seq / (t2 - t0),
            **figures,
        }

    def state_dict(self) -> dict:
        return {
            "args": dataclasses.asdict(self.args),
            "model": self.model.state_dict(),
            "optim": self.optim.state_dict(),
            "value_norm": vars(self.value_norm),
            "gen": self.gen.get_state(),
            "rng": self.rng.bit_generator.state,
            "env": pickle.dumps(self.env),
            "state": self.state,
            "starts": self.starts,
            "iteration": self.iteration,
            "global_step": self.global_step,
            "best": self.best,
        }

    def load_state_dict(self, s: dict):
        self.model.load_state_dict(s["model"])
        self.optim.load_state_dict(s["optim"])
        vars(self.value_norm).update(s["value_norm"])
        self.gen.set_state(s["gen"])
        self.rng.bit_generator.state = s["rng"]
        self.env = pickle.loads(s["env"])
        self.state, self.starts = s["state"], s["starts"]
        self.iteration, self.global_step, self.best = s["iteration"], s["global_step"], s["best"]


def save(trainer: Trainer, out: Path):
    """``OUT/latest`` (an export folder) and ``OUT/latest.pt``, each written whole then renamed."""
    tmp = out / "latest.pt.tmp"
    torch.save(trainer.state_dict(), tmp)
    os.replace(tmp, out / "latest.pt")
    save_export(trainer.model, out / "latest")


def train(args: Args, log=print) -> Trainer:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(args)
    if args.resume:
        trainer.load_state_dict(torch.load(out / "latest.pt", weights_only=False))
    elif (out / "latest.pt").exists():
        raise SystemExit(f"{out} already holds a run; pass --resume to continue it")
    eval_seed = args.seed * 7919 + 1_000_003
    with open(out / "metrics.jsonl", "a") as metrics:
        while trainer.global_step < args.total_samples:
            m = trainer.iterate()
            m["time"] = time.time()
            if args.eval_every and trainer.iteration % args.eval_every == 0:
                m["eval_win_rate"] = evaluate(trainer.model, args, args.eval_episodes, eval_seed)
                if m["eval_win_rate"] > trainer.best:
                    trainer.best = m["eval_win_rate"]
                    save_export(trainer.model, out / "best")
            metrics.write(json.dumps(m) + "\n")
            metrics.flush()
            log(json.dumps({k: m[k] for k in ("iteration", "global_step", "win_rate", "concept_loss", "sps") if k in m}))
            if trainer.iteration % args.checkpoint_every == 0:
                save(trainer, out)
    save(trainer, out)
    if not (out / "best").exists():
        save_export(trainer.model, out / "best")
    return trainer


def parse(argv: Optional[list] = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            p.add_argument(flag, action="store_true")
        else:
            kind = {"int": int, "float": float, "str": str}[f.type if isinstance(f.type, str) else f.type.__name__]
            p.add_argument(flag, type=kind, default=f.default)
    return Args(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    train(parse())
