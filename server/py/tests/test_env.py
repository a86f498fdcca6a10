"""The PettingZoo environment: PettingZoo's own API, seed and render tests, Gymnasium seeding,
infos (action masks), the global state, copies (pickle, deepcopy, SuperSuit's vector envs), and
clear Python exceptions for bad input."""

import copy
import pickle

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test, parallel_seed_test, render_test
from pettingzoo.utils import parallel_to_aec

import intervene


@pytest.mark.parametrize(
    "teams,profile,frame",
    [("2v2", "sim", "egocentric"), ("3v3", "real", "world"), ("5v5", "sim", "world"), ("2v5", "real", "egocentric")],
)
def test_pettingzoo_parallel_api(teams, profile, frame):
    parallel_api_test(intervene.parallel_env(teams, profile=profile, observation_frame=frame, seed=1), num_cycles=400)


@pytest.mark.parametrize("teams", ["2v2", "5v5"])
def test_pettingzoo_seed_test(teams):
    parallel_seed_test(lambda: intervene.parallel_env(teams, profile="real"), num_cycles=300)


def rollout(env, seed, policy_seed=0, steps=400):
    """Observations of episodes after reset(seed), with seeded random actions."""
    rng = np.random.default_rng(policy_seed)
    obs, _ = env.reset(seed=seed)
    out = [np.stack([obs[a] for a in sorted(obs)])]
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        else:
            obs, *_ = env.step({a: int(rng.integers(6)) for a in env.agents})
        if obs:
            out.append(np.concatenate([obs[a] for a in sorted(obs)]))
    return out


def test_seeding_follows_gymnasium():
    env = intervene.parallel_env("2v2")
    a = rollout(env, seed=7)
    b = rollout(intervene.parallel_env("2v2"), seed=7)
    c = rollout(env, seed=8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)), "same seed, same episodes (later resets too)"
    assert not np.array_equal(a[0], c[0]), "another seed, another episode"
    assert env.np_random_seed == 8
    # The constructor's seed is the first reset's default.
    d = rollout(intervene.parallel_env("2v2", seed=7), seed=None)
    assert all(np.array_equal(x, y) for x, y in zip(a, d))


def test_spaces_infos_and_schema():
    env = intervene.parallel_env("3v3", seed=3)
    obs, infos = env.reset()
    assert env.possible_agents == ["defender_0", "defender_1", "defender_2"]
    assert isinstance(env.action_space("defender_0"), spaces.Discrete) and env.action_space("defender_0").n == 6
    space = env.observation_space("defender_1")
    assert isinstance(space, spaces.Box) and space.shape == (7 * 6,) and space.dtype == np.float32
    schema = env.concept_schema
    assert len(schema["node_labels"]) == 5 * 3 + 3
    assert [g["concept"] for g in schema["groups"]][:3] == ["range"] * 3
    for a in env.agents:
        info = infos[a]
        assert info["concepts"].shape == (18,) and info["concept_mask"].shape == (18,)
        assert info["concept_schema"] is schema
        assert info["strategy"] in ("left", "right", "random")
        # Range is one-hot per opponent, Strategy one-hot.
        c = info["concepts"]
        assert np.allclose(c[:6].reshape(3, 2).sum(1), 1.0)
        assert np.isclose(c[6:9].sum(), 1.0)
        assert obs[a] in space
    outcomes = set()
    for _ in range(3):
        env.reset()
        while env.agents:
            _, rewards, terms, truncs, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
            for a in rewards:
                assert set(infos[a]["reward_terms"]) == set(intervene.REWARD_TERMS)
                if any(i["alive"] for i in infos.values()):
                    assert np.isclose(sum(infos[a]["reward_terms"].values()), rewards[a], atol=1e-5)
        outcomes.add(env.outcome)
        last = next(iter(infos.values()))
        assert last["outcome"] == env.outcome
    assert outcomes <= {"fort_reached", "all_tagged", "time_limit"}


def test_episode_ends_terminate_or_truncate_everyone():
    env = intervene.parallel_env("2v2", strategy="left", seed=0)
    seen = set()
    for _ in range(6):
        env.reset()
        while env.agents:
            live = list(env.agents)
            _, _, terms, truncs, infos = env.step({a: 0 for a in live})
            assert set(terms) == set(live), "every defender stays until the game ends"
        seen.add(env.outcome)
        if env.outcome == "time_limit":
            assert env.steps == env.max_steps and all(truncs.values()) and not any(terms.values())
        else:
            assert all(terms.values()) and not any(truncs.values())
            if env.outcome == "fort_reached":
                assert all(r < 0 for r in _rewards_of(env, infos))
    assert seen, seen


def _rewards_of(env, infos):
    return [infos[a]["reward_terms"]["lose"] for a in infos]


def test_render_ansi():
    env = intervene.parallel_env("2v2", render_mode="ansi", seed=0)
    env.reset()
    text = env.render()
    assert "defender_0" in text and "attacker_1" in text


@pytest.mark.parametrize(
    "kwargs,exc,text",
    [
        ({"teams": "2v99"}, ValueError, "team sizes"),
        ({"teams": "three"}, ValueError, "team sizes"),
        ({"teams": 2}, TypeError, "teams must be a str"),
        ({"profile": "moon"}, ValueError, "unknown profile"),
        ({"observation_frame": "polar"}, ValueError, "observation frame"),
        ({"severity": 3.0}, ValueError, "severity"),
        ({"severity": float("nan")}, ValueError, "severity"),
        ({"severity": "high"}, TypeError, "severity"),
        ({"strategy": "up"}, ValueError, "strategy"),
        ({"seed": -1}, ValueError, "non-negative"),
        ({"render_mode": "opengl"}, ValueError, "render_mode"),
        ({"seed": 2**64}, ValueError, "below 2\\*\\*64"),
    ],
)
def test_bad_construction_raises(kwargs, exc, text):
    with pytest.raises(exc, match=text):
        intervene.parallel_env(**kwargs)


def test_bad_actions_raise_and_leave_the_env_usable():
    env = intervene.parallel_env("2v2", seed=0)
    env.reset()
    bad = [
        ({"defender_0": 6, "defender_1": 0}, ValueError, "out of range"),
        ({"defender_0": -1, "defender_1": 0}, ValueError, "out of range"),
        ({"defender_0": 1.5, "defender_1": 0}, TypeError, "must be an int"),
        ({"defender_0": np.array([1, 2]), "defender_1": 0}, ValueError, "shape"),
        ({"defender_0": 0}, ValueError, "missing actions"),
        ({"defender_0": 0, "defender_1": 0, "defender_7": 0}, ValueError, "unknown agent"),
        ([0, 0], TypeError, "dict"),
    ]
    for actions, exc, text in bad:
        with pytest.raises(exc, match=text):
            env.step(actions)
    assert env.steps == 0, "a refused step changes nothing"
    env.step({"defender_0": np.int64(1), "defender_1": np.array(5)})
    assert env.steps == 1
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("attacker_0")


@pytest.mark.parametrize("teams", ["2v2", "5v5"])
def test_the_native_fast_step_answers_as_the_checked_one(teams):
    """Plain-int actions take the native one-call path; numpy ints take the checked Python one.
    Both give the same dicts, step after step, over whole episodes with their play-outs."""
    fast, slow = intervene.parallel_env(teams, seed=5), intervene.parallel_env(teams, seed=5)
    rng = np.random.default_rng(1)
    for _episode in range(4):
        fast.reset(), slow.reset()
        while fast.agents:
            row = rng.integers(0, 6, len(fast.agents))
            a = fast.step({n: int(x) for n, x in zip(fast.agents, row)})
            b = slow.step({n: np.int64(x) for n, x in zip(slow.agents, row)})
            for fa, fb in zip(a, b):
                assert fa.keys() == fb.keys()
                for agent in fa:
                    x, y = fa[agent], fb[agent]
                    if isinstance(x, dict):
                        assert x.keys() == y.keys()
                        for k in x:
                            if isinstance(x[k], np.ndarray):
                                np.testing.assert_array_equal(x[k], y[k], err_msg=k)
                                assert x[k].dtype == y[k].dtype
                            else:
                                assert x[k] == y[k], k
                    elif isinstance(x, np.ndarray):
                        np.testing.assert_array_equal(x, y)
                        assert x.shape == y.shape and x.dtype == y.dtype
                    else:
                        assert x == y and type(x) is type(y)
            assert fast.agents == slow.agents and fast.steps == slow.steps
        assert fast.outcome == slow.outcome


def test_step_after_the_end_raises():
    env = intervene.parallel_env("2v2", seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"defender_0": 0, "defender_1": 0})
    env.reset()
    while env.agents:
        env.step({a: 0 for a in env.agents})
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step({"defender_0": 0, "defender_1": 0})
    # The native game refuses too, with the same kind of error.
    game = intervene._core.Game("2v2")
    while game.outcome is None:
        game.step(np.zeros(2, np.int64))
    with pytest.raises(RuntimeError, match="after the episode ended"):
        game.step(np.zeros(2, np.int64))


def test_native_layer_validates_on_its_own():
    game = intervene._core.Game("3v3")
    with pytest.raises(ValueError, match="expected 3 actions"):
        game.step(np.zeros(4, np.int64))
    with pytest.raises(ValueError, match="out of range"):
        game.step(np.array([0, 0, 99], np.int64))
    with pytest.raises(TypeError):
        game.step(np.zeros(3, np.float32))
    with pytest.raises(OverflowError):
        game.reset(-5)


def test_render_modes_pass_pettingzoo_render_test():
    render_test(lambda render_mode=None: parallel_to_aec(intervene.parallel_env("2v2", seed=0, render_mode=render_mode)))
    env = intervene.parallel_env("3v3", render_mode="rgb_array", seed=0)
    env.reset()
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    # Three defenders' green and three attackers' red are drawn.
    assert ((img[..., 1] > 200) & (img[..., 0] < 100)).any() and ((img[..., 0] > 200) & (img[..., 1] < 100)).any()


def test_state_and_action_masks():
    env = intervene.parallel_env("2v3", seed=2)
    _, infos = env.reset()
    state = env.state()
    assert state.shape == env.state_space.shape == (6 * 5 + 1,) and state.dtype == np.float32
    bodies = state[:-1].reshape(5, 6)
    assert np.all(bodies[:, 5] == 1.0) and state[-1] == 0.0, "everyone alive at step 0"
    assert all(np.array_equal(i["action_mask"], np.ones(6)) for i in infos.values())
    while env.agents:
        _, _, _, _, infos = env.step({a: 0 for a in env.agents})
        for info in infos.values():
            assert np.array_equal(info["action_mask"], np.ones(6) if info["alive"] else [1, 0, 0, 0, 0, 0])
    assert env.state()[-1] == env.steps / env.max_steps


def _play(env, rng, steps):
    """Random steps (resetting at episode ends); what was observed."""
    out = []
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            out.append(("reset", np.stack([obs[a] for a in sorted(obs)])))
            continue
        obs, rew, *_ = env.step({a: int(rng.integers(6)) for a in env.agents})
        out.append(("step", np.stack([obs[a] for a in sorted(obs)]), sorted(rew.items())))
    return out


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x[0] == y[0] and np.array_equal(x[1], y[1]) and (len(x) == 2 or x[2] == y[2])


@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy])
def test_an_env_copied_mid_episode_plays_on_exactly_like_the_original(clone):
    env = intervene.parallel_env("3v3", profile="real", seed=5)
    env.reset()
    _play(env, np.random.default_rng(0), 7)
    twin = clone(env)
    assert twin.steps == env.steps and twin.agents == env.agents
    assert np.array_equal(twin.state(), env.state())
    # The same actions from here on, later episodes (drawn from np_random) included.
    _same(_play(env, np.random.default_rng(1), 250), _play(twin, np.random.default_rng(1), 250))
    # A fresh env and an ended one copy too.
    fresh = clone(intervene.parallel_env("2v2", seed=3))
    assert fresh.agents == [] and fresh.reset()[0]


def test_supersuit_concat_vec_envs_steps_copies_of_the_env():
    import supersuit as ss

    vec = ss.pettingzoo_env_to_vec_env_v1(intervene.parallel_env("2v2", seed=0))
    envs = ss.concat_vec_envs_v1(vec, 3, num_cpus=0, base_class="gymnasium")
    obs, _ = envs.reset(seed=1)
    assert obs.shape == (6, 28), "3 copies x 2 defenders, 7 floats for each of 4 agents"
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(200):
        obs, rew, term, trunc, infos = envs.step(rng.integers(0, 6, 6))
        assert obs.shape == (6, 28) and rew.shape == (6,)
        ended += int(np.sum(term | trunc))
    assert ended > 0, "episodes end and the copies reset on their own"


def test_one_seed_range_everywhere():
    top = 2**64 - 1
    env = intervene.parallel_env("2v2", seed=top)
    env.reset()
    intervene.VectorEnv(2, "2v2", seed=top).reset(seed=top)
    for bad in (2**64, -1):
        with pytest.raises(ValueError, match="2\\*\\*64|non-negative"):
            intervene.VectorEnv(2, "2v2", seed=bad)
        with pytest.raises(ValueError, match="2\\*\\*64|non-negative"):
            env.reset(seed=bad)
