#!/usr/bin/env python3
"""PyTorch reference of one PPO minibatch update of the concept policy models.

The yardstick for `cargo bench --workspace --bench ppo_update` (issue 8, "Training at
PyTorch's speed"): the same network, the same minibatch shape and the same update, written the
plain PyTorch way, timed on the CPU with one thread by default. Needs torch and the standard
library only. The Rust bench runs it by itself when `python3 -c "import torch"` works; by hand:

    python3 server/train/benches/torch_reference.py --model hard --iters 20
    python3 server/train/benches/torch_reference.py --model hard --no-iternorm   # the earlier 22.5-33 ms figure

It prints one machine-readable line, `torch_update_ms model=hard median=.. min=.. ...`, and one
line for people.

What it mirrors (server/policy/src/model.rs, lstm.rs, iternorm.rs, loss.rs; server/train/src/ppo.rs,
config.rs):
- the network: obs -> FC 128, ReLU -> FC 128, ReLU -> a fused LSTM 128 (one input projection of
  all steps with bias, one `[batch, h] x [h, 4h]` recurrent product per step without bias, gate
  order i, f, g, o, the state zeroed before every step where an episode starts) -> the
  bottleneck linear 128 -> j + k -> IterNorm over the j + k nodes (training mode: batch mean,
  Sigma = cov + eps I, Sigma_N = Sigma / tr Sigma, T = 2 Newton-Schulz steps, W = P_T / sqrt(tr
  Sigma), (x - mean) W, learnable per-node affine; running mean and whitening matrix updated with
  momentum 0.1 off the graph) -> a softmax within each discrete concept group, continuous nodes
  passing through -> the policy head FC 128, ReLU, FC 128, ReLU, linear 6 and the value head of
  the same shape to 1, both reading [concepts, residual];
- the variants for 2v2 (obs 28): hard j = 13 (Range: 2 groups of 2, Strategy 3, Target 2, then
  Orientation 2 and Position 2 continuous), k = 0; soft j = 9 (Range, Strategy, Target), k = 23;
  base j = 0, k = 128; the initialisation (orthogonal, gain sqrt 2 for ReLU layers, 1 for the
  bottleneck and the value output, 0.01 for the policy output, per-gate orthogonal LSTM blocks,
  zero biases);
- the minibatch: 32 sequences x 50 steps, replayed from a given initial LSTM state;
- the loss: clipped surrogate (clip 0.2) and entropy, both masked by the alive mask; the clipped
  Huber value loss (delta 10, value clip 0.2, the max of the two); the focal concept loss (gamma
  2, probabilities clamped at 1e-7) on discrete nodes plus squared error on continuous ones,
  masked by the validity mask, summed over nodes and averaged over rows; loss = policy - 0.1
  entropy + 1 value + 10 concept (the coefficients at step 0);
- the update: backward, one global gradient-norm clip at 10 (scale max_norm / (norm + 1e-6) when
  the norm is larger), Adam (betas 0.9, 0.999, eps 1e-5, lr 1e-3), and the debug figures
  (approx_kl, old_approx_kl, clipfrac, the mean ratio, the loss values) read back as scalars, as
  ppo.rs does.

Where it knowingly differs:
- the data are synthetic (random observations, about one episode start per 40 steps, random
  actions, advantages, targets and concept labels): timing does not depend on the values;
- the timed region is one minibatch update only. The Rust figure is an iteration's whole update
  time (GAE, ValueNorm, shuffling, copying the minibatches from host vectors into tensors, and
  the updates) divided by its minibatches, and a 2v2 batch of 206 sequences is 6 minibatches of
  32 and one of 14: both together make the Rust figure a few percent lower than a pure 32 x 50
  update (in Rust's favour);
- the Huber loss is written out as in ppo.rs (clamp, not F.huber_loss), and the gradient clip is
  torch.nn.utils.clip_grad_norm_, the same rule;
- the LSTM loop takes each step with unbind and each gate with chunk, the idiomatic PyTorch form:
  indexing projected[:, t] and gates[:, a:b] instead makes every step's backward fill a zero
  tensor of the whole input's size (46% of PyTorch's time in a profile here);
- PyTorch's own kernels (MKL / oneDNN GEMMs, fused autograd for log_softmax and the like) are what
  they are: the point is what a plain PyTorch program gets, not an op-by-op copy of burn's graph;
- threads: torch.set_num_threads(N) (default 1) and one inter-op thread; the Rust bench runs
  burn's flex backend as it is configured.
"""

import argparse
import math
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

HIDDEN = 128
ACTIONS = 6
SEQS = 32
SEQ_LEN = 50

# 2v2 layouts: (discrete groups as (offset, len), continuous node offsets, j, k, spans).
# Node order: Range (one group of 2 per opponent), Strategy (3), Target (2), Orientation (1 per
# opponent), Position (1 per opponent). Spans are model.rs's per-concept (offset, width, group
# size or 0 for continuous): the group softmax runs once per concept, Range's two groups of 2 as
# one [rows, 2, 2] softmax.
VARIANTS = {
    "hard": ([(0, 2), (2, 2), (4, 3), (7, 2)], [9, 10, 11, 12], 13, 0,
             [(0, 4, 2), (4, 3, 3), (7, 2, 2), (9, 2, 0), (11, 2, 0)]),
    "soft": ([(0, 2), (2, 2), (4, 3), (7, 2)], [], 9, 23,
             [(0, 4, 2), (4, 3, 3), (7, 2, 2)]),
    "base": ([], [], 0, 128, []),
}
OBS_LEN = 28  # 7 floats per agent, 4 agents


def linear(d_in, d_out, gain, bias=True):
    layer = nn.Linear(d_in, d_out, bias=bias)
    nn.init.orthogonal_(layer.weight, gain=gain)
    if bias:
        nn.init.zeros_(layer.bias)
    return layer


class Head(nn.Module):
    def __init__(self, d_in, d_out, out_gain):
        super().__init__()
        g = math.sqrt(2.0)
        self.l1 = linear(d_in, HIDDEN, g)
        self.l2 = linear(HIDDEN, HIDDEN, g)
        self.out = linear(HIDDEN, d_out, out_gain)

    def forward(self, x):
        return self.out(F.relu(self.l2(F.relu(self.l1(x)))))


class FusedLstm(nn.Module):
    """lstm.rs: one input projection for all steps, one recurrent product per step, resets."""

    def __init__(self, d_in, h):
        super().__init__()
        self.h = h
        self.input = nn.Linear(d_in, 4 * h)
        self.recurrent = nn.Linear(h, 4 * h, bias=False)
        with torch.no_grad():
            for w, cols in ((self.input.weight, d_in), (self.recurrent.weight, h)):
                for b in range(4):
                    nn.init.orthogonal_(w[b * h:(b + 1) * h, :cols])
            nn.init.zeros_(self.input.bias)

    def forward(self, x, starts, hidden, cell):
        projected = self.input(x)  # [batch, seq, 4h]
        keep = (1.0 - starts).unsqueeze(2)  # [batch, seq, 1]
        outputs = []
        # unbind and chunk, not projected[:, t] and gates[:, a:b]: their backward is one stack or
        # cat, where a slice's backward fills a zero tensor of the full input's size every step.
        for p_t, k in zip(projected.unbind(1), keep.unbind(1)):
            hidden = hidden * k
            cell = cell * k
            gates = p_t + self.recurrent(hidden)
            i, f, g, o = gates.chunk(4, 1)
            i, f, g, o = torch.sigmoid(i), torch.sigmoid(f), torch.tanh(g), torch.sigmoid(o)
            cell = f * cell + i * g
            hidden = o * torch.tanh(cell)
            outputs.append(hidden)
        return torch.stack(outputs, 1), hidden, cell


class IterNorm(nn.Module):
    """iternorm.rs in training mode (batch statistics, running statistics updated)."""

    def __init__(self, d, iterations=2, momentum=0.1, eps=1e-5):
        super().__init__()
        self.iterations, self.momentum, self.eps = iterations, momentum, eps
        self.gamma = nn.Parameter(torch.ones(d))
        self.beta = nn.Parameter(torch.zeros(d))
        self.register_buffer("running_mean", torch.zeros(d))
        self.register_buffer("running_whitening", torch.eye(d))

    def forward(self, x):
        n, d = x.shape
        mean = x.mean(0, keepdim=True)
        centred = x - mean
        eye = torch.eye(d)
        sigma = centred.t() @ centred / n + eye * self.eps
        trace = (sigma * eye).sum().reshape(1, 1)
        sigma_n = sigma / trace
        p = eye
        for _ in range(self.iterations):
            p3 = p @ p @ p
            p = 1.5 * p - 0.5 * (p3 @ sigma_n)
        w = p / trace.sqrt()
        with torch.no_grad():
            m = self.momentum
            self.running_mean.mul_(1 - m).add_(mean.squeeze(0) * m)
            self.running_whitening.mul_(1 - m).add_(w * m)
        return (x - mean) @ w * self.gamma + self.beta


class PolicyNet(nn.Module):
    def __init__(self, variant, iternorm=True):
        super().__init__()
        self.discrete, self.continuous, self.j, self.k, self.spans = VARIANTS[variant]
        d = self.j + self.k
        g = math.sqrt(2.0)
        self.fc1 = linear(OBS_LEN, HIDDEN, g)
        self.fc2 = linear(HIDDEN, HIDDEN, g)
        self.lstm = FusedLstm(HIDDEN, HIDDEN)
        self.bottleneck = linear(HIDDEN, d, 1.0)
        self.norm = IterNorm(d) if iternorm else None
        self.policy = Head(d, ACTIONS, 0.01)
        self.value = Head(d, 1, 1.0)

    def group_softmax(self, c):
        rows = c.shape[0]
        parts = []
        for off, width, group in self.spans:
            part = c[:, off:off + width]
            if group:
                part = torch.softmax(part.reshape(rows, width // group, group), 2).reshape(rows, width)
            parts.append(part)
        return torch.cat(parts, 1)

    def forward(self, obs, starts, hidden, cell):
        batch, seq, _ = obs.shape
        x = F.relu(self.fc2(F.relu(self.fc1(obs))))
        x, hidden, cell = self.lstm(x, starts, hidden, cell)
        z = self.bottleneck(x.reshape(batch * seq, HIDDEN))
        if self.norm is not None:
            z = self.norm(z)
        if self.j > 0:
            predicted = self.group_softmax(z[:, :self.j])
            head_in = torch.cat([predicted, z[:, self.j:]], 1) if self.k > 0 else predicted
        else:
            predicted, head_in = None, z
        return self.policy(head_in), self.value(head_in), predicted


def huber(d, delta):
    a = d.abs()
    quad = a.clamp(max=delta)
    lin = a - quad
    return 0.5 * quad.pow(2) + delta * lin


def make_minibatch(net, gen):
    rows = SEQS * SEQ_LEN
    j = net.j
    mb = {
        "obs": torch.randn(SEQS, SEQ_LEN, OBS_LEN, generator=gen),
        "starts": (torch.rand(SEQS, SEQ_LEN, generator=gen) < 1 / 40).float(),
        "hidden": 0.1 * torch.randn(SEQS, HIDDEN, generator=gen),
        "cell": 0.1 * torch.randn(SEQS, HIDDEN, generator=gen),
        "actions": torch.randint(0, ACTIONS, (rows, 1), generator=gen),
        "old_logp": math.log(1 / ACTIONS) + 0.05 * torch.randn(rows, 1, generator=gen),
        "advantage": torch.randn(rows, 1, generator=gen),
        "target": torch.randn(rows, 1, generator=gen),
        "old_value": 0.1 * torch.randn(rows, 1, generator=gen),
        "mask": (torch.rand(rows, 1, generator=gen) < 0.9).float(),
    }
    mb["starts"][:, 0] = 1.0
    oracle = torch.zeros(rows, j)
    dmask = torch.zeros(1, j)
    cmask = torch.zeros(1, j)
    for off, ln in net.discrete:
        idx = torch.randint(0, ln, (rows,), generator=gen)
        oracle[torch.arange(rows), off + idx] = 1.0
        dmask[0, off:off + ln] = 1.0
    for off in net.continuous:
        oracle[:, off] = torch.randn(rows, generator=gen)
        cmask[0, off] = 1.0
    mb["oracle"] = oracle
    mb["valid"] = (torch.rand(rows, j, generator=gen) < 0.95).float()
    mb["dmask"], mb["cmask"] = dmask, cmask
    return mb


def update(net, optim, mb, clip=0.2, value_clip=0.2, huber_delta=10.0, ent_coef=0.1,
           value_coef=1.0, concept_coef=10.0, focal_gamma=2.0, max_grad_norm=10.0):
    mask = mb["mask"]
    mask_sum = mask.sum() + 1e-8
    logits, value, predicted = net(mb["obs"], mb["starts"], mb["hidden"], mb["cell"])
    logp_all = F.log_softmax(logits, 1)
    logp = logp_all.gather(1, mb["actions"])
    log_ratio = logp - mb["old_logp"]
    ratio = log_ratio.exp()
    adv = mb["advantage"]
    surr1 = ratio * adv
    surr2 = ratio.clamp(1 - clip, 1 + clip) * adv
    policy_loss = -(torch.min(surr1, surr2) * mask).sum() / mask_sum
    entropy = (-(logp_all.exp() * logp_all).sum(1, keepdim=True) * mask).sum() / mask_sum
    old_value, target = mb["old_value"], mb["target"]
    clipped = old_value + (value - old_value).clamp(-value_clip, value_clip)
    value_loss = torch.max(huber(target - value, huber_delta), huber(target - clipped, huber_delta)).mean()
    if predicted is not None:
        oracle = mb["oracle"]
        modulating = (1 - predicted).pow(focal_gamma)
        focal = -(oracle * modulating * predicted.clamp(min=1e-7).log()) * mb["dmask"]
        squared = (predicted - oracle).pow(2) * mb["cmask"]
        concept = ((focal + squared) * mb["valid"]).sum(1).mean()
    else:
        concept = torch.zeros(())
    loss = policy_loss - ent_coef * entropy + value_coef * value_loss + concept_coef * concept
    optim.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), max_grad_norm)
    optim.step()
    with torch.no_grad():
        lr_, r_ = log_ratio.detach(), ratio.detach()
        ms = mask_sum.item()
        mm = lambda t: (t * mask).sum().item() / ms  # noqa: E731
        figures = (mm(r_ - 1 - lr_), mm(-lr_), mm(((r_ - 1).abs() > clip).float()), mm(r_),
                   policy_loss.item(), value_loss.item(), entropy.item(), concept.item())
    return figures


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", choices=sorted(VARIANTS), default="hard")
    ap.add_argument("--iters", type=int, default=20, help="timed updates (default 20)")
    ap.add_argument("--warmup", type=int, default=5, help="untimed updates first (default 5)")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--no-iternorm", action="store_true", help="leave IterNorm out (the earlier measurement)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.iters < 1:
        ap.error("--iters must be at least 1")

    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    net = PolicyNet(args.model, iternorm=not args.no_iternorm)
    optim = torch.optim.Adam(net.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-5)
    batches = [make_minibatch(net, gen) for _ in range(4)]

    for i in range(args.warmup):
        update(net, optim, batches[i % len(batches)])
    times = []
    for i in range(args.iters):
        t0 = time.perf_counter()
        figures = update(net, optim, batches[i % len(batches)])
        times.append((time.perf_counter() - t0) * 1e3)
    if not all(math.isfinite(x) for x in figures):
        print(f"torch_reference: non-finite loss figures {figures}", file=sys.stderr)
        return 1

    median, best, mean = statistics.median(times), min(times), statistics.fmean(times)
    iternorm = "off" if args.no_iternorm else "on"
    params = sum(p.numel() for p in net.parameters())
    print(f"torch_update_ms model={args.model} median={median:.2f} min={best:.2f} mean={mean:.2f} "
          f"iters={args.iters} threads={args.threads} iternorm={iternorm} torch={torch.__version__}")
    print(f"PyTorch {torch.__version__}, {args.threads} thread(s), {args.model} 2v2 "
          f"({params} parameters, IterNorm {iternorm}): one {SEQS}x{SEQ_LEN} PPO update "
          f"(forward, backward, clip, Adam) median {median:.1f} ms, min {best:.1f} ms over {args.iters}, "
          f"{SEQS * SEQ_LEN / (median / 1e3):.0f} samples/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
