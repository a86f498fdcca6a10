"""Env steps per second: this package's environments against the FortAttack port.

Run: ``server/py/.venv/bin/python server/py/bench/bench_env.py [--seconds S]``. Every measurement
steps with uniform random actions (drawn before the clock starts for the vector env) and counts
one env step per game advanced one time step. The yardstick, ``intervene.fortattack_port``, is a
numpy port of FortAttack v1's step written for this benchmark from the public description (the
original, multiagent-particle-envs based, is not on PyPI and could not be fetched here); it keeps
the original's per-agent Python loops, so its speed stands for the original's, but it is not it.
"""

import argparse
import json
import time

import numpy as np

import intervene
from intervene.fortattack_port import FortAttackPort


def timed(step, seconds):
    n, start = 0, time.perf_counter()
    while True:
        n += step()
        el = time.perf_counter() - start
        if el >= seconds:
            return n / el


def bench_parallel(teams, seconds):
    env = intervene.parallel_env(teams, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    names = env.possible_agents

    def step():
        if not env.agents:
            env.reset()
        env.step({a: int(x) for a, x in zip(names, rng.integers(0, 6, len(names)))})
        return 1

    return timed(step, seconds)


def bench_native(teams, seconds):
    game = intervene._core.Game(teams)
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 6, (1024, game.n_defenders))
    k = [0]

    def step():
        if game.outcome is not None:
            game.reset(k[0])
        game.step(acts[k[0] % 1024])
        game.arrays()
        k[0] += 1
        return 1

    return timed(step, seconds)


def bench_vector(teams, num_envs, seconds):
    env = intervene.VectorEnv(num_envs, teams, seed=0)
    acts = np.random.default_rng(0).integers(0, 6, (64, num_envs, env.n_defenders))
    k = [0]

    def step():
        env.step(acts[k[0] % 64])
        k[0] += 1
        return num_envs

    return timed(step, seconds)


def bench_port(n, seconds):
    env = FortAttackPort(n, n, seed=0)
    env.reset()
    rng = np.random.default_rng(0)

    def step():
        _, _, done, _ = env.step(rng.integers(0, 8, 2 * n))
        if done:
            env.reset()
        return 1

    return timed(step, seconds)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    a = ap.parse_args()
    res = {}
    for n in (2, 5):
        t = f"{n}v{n}"
        res[f"fortattack_port {t}"] = bench_port(n, a.seconds)
        res[f"parallel_env {t}"] = bench_parallel(t, a.seconds)
        res[f"_core.Game {t}"] = bench_native(t, a.seconds)
        res[f"VectorEnv(256) {t}"] = bench_vector(t, 256, a.seconds)
    if a.json:
        print(json.dumps(res))
        return
    print(f"{'environment':24s} {'env steps/s':>12s} {'x port':>8s}")
    for k, v in res.items():
        port = res[f"fortattack_port {k.split()[-1]}"]
        print(f"{k:24s} {v:12.0f} {v / port:8.1f}")


if __name__ == "__main__":
    main()
