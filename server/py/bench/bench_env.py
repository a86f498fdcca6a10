"""Env steps per second: this package's environments against the FortAttack port.

Run: ``server/py/.venv/bin/python server/py/bench/bench_env.py [--seconds S]``. Every measurement
steps with uniform random actions (drawn before the clock starts for the vector env) and counts
one env step per game advanced one time step. The yardstick, ``intervene.fortattack_port``, is a
numpy port of FortAttack v1's step written for this benchmark from the public description (the
original, multiagent-particle-envs based, is not on PyPI); it keeps the original's per-agent Python
loops, so its speed stands for the original's, but it is not it. ``--original DIR`` adds a row for
the original itself where the user has fetched it (see that option).
"""

import argparse
import json
import subprocess
import sys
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

    acts = [{a: int(x) for a, x in zip(names, row)} for row in rng.integers(0, 6, (1024, len(names)))]
    k = [0]

    def step():
        # Counts the game's time steps advanced: once every defender is tagged, one call plays the
        # rest of the episode out.
        if not env.agents:
            env.reset()
        before = env.steps
        env.step(acts[k[0] % 1024])
        k[0] += 1
        return env.steps - before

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
        env.step_arrays(acts[k[0] % 64])
        k[0] += 1
        return num_envs

    return timed(step, seconds)


def bench_calls(teams, seconds, rounds=15):
    """Microseconds per ``parallel_env.step`` call against the core doing the same work: the
    native game's ``step`` and ``arrays`` each call, plus ``play_out`` and ``arrays`` in the calls
    where every defender is tagged, as the env does (a call can play an episode out). Medians of
    ``rounds`` interleaved rounds, so that both see the same machine load."""
    env = intervene.parallel_env(teams, seed=0)
    env.reset()
    names = env.possible_agents
    rows = np.random.default_rng(0).integers(0, 6, (1024, len(names)))
    acts = [{a: int(x) for a, x in zip(names, row)} for row in rows]
    game = intervene._core.Game(teams)
    game.reset(0)
    k = [0, 0]

    def env_call():
        if not env.agents:
            env.reset()
        env.step(acts[k[0] % 1024])
        k[0] += 1

    def core_call():
        if game.outcome is not None:
            game.reset(k[1])
        outcome = game.step(rows[k[1] % 1024])
        arrays = game.arrays()
        k[1] += 1
        if outcome is None and not arrays[4].any():
            game.play_out()
            game.arrays()

    def per_call(f):
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds / rounds / 2:
            for _ in range(100):
                f()
            n += 100
        return 1e6 * (time.perf_counter() - start) / n

    env_us, core_us = [], []
    for _ in range(rounds):
        env_us.append(per_call(env_call))
        core_us.append(per_call(core_call))
    return float(np.median(env_us)), float(np.median(core_us))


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


# Runs under --original-python: stubs the modules that gym_fortattack/fortattack.py imports at top
# level but uses only for rendering, sound, video or space metadata (pygame, pyglet, cv2,
# multiagent.multi_discrete, malib.spaces), builds the env as the original's training does
# (make_fortattack_env(100): fortattack-v1, 5 guards v 5 attackers, hard-coded), and steps it with a
# uniform Discrete(8) action for each of its agents; its print() on episode end goes to /dev/null.
_ORIGINAL = r"""
import contextlib, json, os, sys, time, types
path, seconds = sys.argv[1], float(sys.argv[2])
sys.path.insert(0, path)
def stub(name, **attrs):
    m = sys.modules[name] = types.ModuleType(name)
    m.__path__ = []
    m.__dict__.update(attrs)
class Stub:
    def __init__(self, *a, **k):
        pass
stub("multiagent"), stub("multiagent.multi_discrete", MultiDiscrete=Stub)
stub("malib"), stub("malib.spaces", Box=Stub, MASpace=Stub, MAEnvSpec=Stub)
noop = lambda *a, **k: None
music = types.SimpleNamespace(load=noop, play=noop)
stub("pygame", mixer=types.SimpleNamespace(init=noop, music=music))
stub("pyglet"), stub("pyglet.gl"), stub("cv2")
import numpy as np
from gym_fortattack.fortattack import make_fortattack_env
np.random.seed(0)
env = make_fortattack_env(100)
env.reset()
rng = np.random.default_rng(0)
def step():
    _, _, done, _ = env.step(rng.integers(0, env.action_space[0].n, env.n))
    if done:
        env.reset()
with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
    for _ in range(200):
        step()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        n += 1
    el = time.perf_counter() - start
teams = f"{env.world.numGuards}v{env.world.numAttackers}"
print(json.dumps({"teams": teams, "steps_per_s": n / el}))
"""


def bench_original(path, python, seconds):
    cmd = [python, "-c", _ORIGINAL, path, str(seconds)]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"--original: {python} failed:\n{out.stderr}")
    r = json.loads(out.stdout.splitlines()[-1])
    return r["teams"], r["steps_per_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    # The original FortAttack env is not part of this project and is never fetched by it: the user
    # fetches gym_fortattack/ from its public repository (Ankur-Deka/Emergent-Multiagent-Strategies)
    # into DIR and names an interpreter that has its era's dependencies (gym 0.14, numpy).
    ap.add_argument("--original", metavar="DIR", help="also time the original, DIR/gym_fortattack")
    ap.add_argument("--original-python", metavar="PY", default=sys.executable,
                    help="interpreter with gym 0.14 and numpy, for --original (default: this one)")
    a = ap.parse_args()
    orig = bench_original(a.original, a.original_python, a.seconds) if a.original else None
    res, calls = {}, {}
    for n in (2, 5):
        t = f"{n}v{n}"
        if orig and orig[0] == t:
            res[f"original {t}"] = orig[1]
        res[f"fortattack_port {t}"] = bench_port(n, a.seconds)
        res[f"parallel_env {t}"] = bench_parallel(t, a.seconds)
        res[f"_core.Game {t}"] = bench_native(t, a.seconds)
        res[f"VectorEnv(256) {t}"] = bench_vector(t, 256, a.seconds)
        calls[t] = bench_calls(t, a.seconds)
    if a.json:
        print(json.dumps(res | {f"us per call {t}": {"parallel_env": e, "core": c} for t, (e, c) in calls.items()}))
        return
    head = f"{'environment':24s} {'env steps/s':>12s} {'x port':>8s}"
    print(head + (f" {'x original':>10s}" if orig else ""))
    for k, v in res.items():
        t = k.split()[-1]
        line = f"{k:24s} {v:12.0f} {v / res[f'fortattack_port {t}']:8.1f}"
        if f"original {t}" in res:
            line += f" {v / res[f'original {t}']:10.1f}"
        print(line)
    print()
    print(f"{'per call':24s} {'parallel_env':>12s} {'core':>8s} {'ratio':>6s}   (microseconds; core: the same work)")
    for t, (e, c) in calls.items():
        print(f"{t:24s} {e:12.2f} {c:8.2f} {e / c:6.2f}")


if __name__ == "__main__":
    main()
