"""The vector environment: shapes, reused buffers, automatic reset, determinism, bad input."""

import numpy as np
import pytest

import intervene


def test_shapes_reuse_and_auto_reset():
    env = intervene.VectorEnv(16, "3v3", profile="real", seed=4)
    obs = env.reset(seed=4)
    assert obs.shape == (48, 42) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    first = env.step(rng.integers(0, 6, (16, 3)))
    ended = 0
    for _ in range(300):
        res = env.step(rng.integers(0, 6, (16, 3)))
        assert res.obs is first.obs and res.rewards is first.rewards, "the same buffers every step"
        assert res.concepts.shape == (48, 18) and res.concept_masks.shape == (48, 18)
        assert res.dones.shape == (16,) and res.outcomes.shape == (16,)
        assert np.array_equal(res.outcomes >= 0, res.dones)
        ended += int(res.dones.sum())
    assert ended >= 16, "episodes end (at the latest at the step limit) and reset on their own"
    assert set(np.unique(res.outcomes)) <= {-1, 0, 1, 2}


def test_same_seed_same_run():
    def run(seed):
        env = intervene.VectorEnv(4, "2v2", seed=seed)
        acts = np.random.default_rng(1).integers(0, 6, (50, 4, 2))
        return np.stack([env.step(a).obs.copy() for a in acts])

    assert np.array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_bad_input_raises():
    env = intervene.VectorEnv(2, "2v2")
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        env.step(np.zeros((2, 3), np.int64))
    with pytest.raises(ValueError, match="out of range"):
        env.step(np.full((2, 2), 9))
    with pytest.raises(TypeError, match="integers"):
        env.step(np.zeros((2, 2), np.float64))
    env.step(np.zeros((2, 2), np.int32))
    with pytest.raises(ValueError, match="num_envs"):
        intervene.VectorEnv(0)
    with pytest.raises(ValueError, match="team sizes"):
        intervene.VectorEnv(2, "0v2")
    with pytest.raises(ValueError, match="unknown profile"):
        intervene.VectorEnv(2, profile="lab")
    game = intervene._core.VecGame(2)
    with pytest.raises(ValueError, match="`obs` holds"):
        game.write(np.zeros((1, 28), np.float32), np.zeros((4, 13), np.float32), np.zeros((4, 13), np.float32),
                   np.zeros(4, np.float32), np.zeros(4, bool), np.zeros(2, bool), np.zeros(2, np.int8))


def test_stepping_allocates_nothing_that_stays():
    import tracemalloc

    env = intervene.VectorEnv(64, "5v5", seed=1)
    acts = np.random.default_rng(2).integers(0, 6, (8, 64, 5))
    for a in acts:
        env.step(a)
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    for k in range(2000):
        env.step(acts[k % 8])
    after, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert after - before < 4096, f"{after - before} bytes held after 2000 steps"
    assert peak - before < 65536, f"peak {peak - before} bytes above the start (no per-step arrays)"


def test_an_unseeded_reset_plays_new_episodes_that_the_constructor_seed_fixes():
    def first_obs(seed):
        env = intervene.VectorEnv(3, "2v2", seed=seed)
        return [env.reset().copy() for _ in range(3)]

    a, b = first_obs(9), first_obs(9)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)), "fixed by the constructor's seed"
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[1], a[2]), "a new episode each reset"
    env = intervene.VectorEnv(3, "2v2", seed=9)
    assert np.array_equal(env.reset(seed=4), intervene.VectorEnv(3, "2v2", seed=4).reset(seed=4))
