"""The vector environment: a Gymnasium vector env (same-step autoreset with the final
observations, terminated / truncated, seeding per game, Gymnasium's own vector wrappers), the
zero-copy path (shapes, reused buffers, nothing allocated), copies, determinism, bad input."""

import copy
import pickle

import numpy as np
import pytest

import intervene


def test_shapes_reuse_and_auto_reset():
    env = intervene.VectorEnv(16, "3v3", profile="real", seed=4)
    obs, _ = env.reset(seed=4)
    assert obs.shape == (48, 42) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    first = env.step_arrays(rng.integers(0, 6, (16, 3)))
    ended = 0
    for _ in range(300):
        res = env.step_arrays(rng.integers(0, 6, (16, 3)))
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
        return np.stack([env.step_arrays(a).obs.copy() for a in acts])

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
    with pytest.raises(ValueError, match="one int per game"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="num_games"):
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
        env.step_arrays(a)
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    for k in range(2000):
        env.step_arrays(acts[k % 8])
    after, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert after - before < 4096, f"{after - before} bytes held after 2000 steps"
    assert peak - before < 65536, f"peak {peak - before} bytes above the start (no per-step arrays)"


def test_an_unseeded_reset_plays_new_episodes_that_the_constructor_seed_fixes():
    def first_obs(seed):
        env = intervene.VectorEnv(3, "2v2", seed=seed)
        return [env.reset()[0] for _ in range(3)]

    a, b = first_obs(9), first_obs(9)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)), "fixed by the constructor's seed"
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[1], a[2]), "a new episode each reset"
    env = intervene.VectorEnv(3, "2v2", seed=9)
    assert np.array_equal(env.reset(seed=4)[0], intervene.VectorEnv(3, "2v2", seed=4).reset(seed=4)[0])


def test_it_is_a_gymnasium_vector_env_with_same_step_autoreset():
    import gymnasium

    env = intervene.VectorEnv(8, "2v2", profile="real", seed=3)
    assert isinstance(env, gymnasium.vector.VectorEnv)
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    assert env.num_envs == 16 and env.num_games == 8, "one sub-environment per defender"
    obs, infos = env.reset(seed=3)
    assert obs in env.observation_space and obs.shape == (16, 28)
    assert infos["action_mask"].shape == (16, 6) and infos["_action_mask"].all()
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(400):
        acts = env.action_space.sample()
        assert acts.shape == (16,)
        obs, rew, term, trunc, infos = env.step(rng.integers(0, 6, 16))
        assert obs.shape == (16, 28) and rew.dtype == np.float32 and term.dtype == bool
        assert not (term & trunc).any()
        ended = term | trunc
        # A game ends for both its defenders at once.
        assert np.array_equal(ended[0::2], ended[1::2])
        outcome = infos["outcome"]
        assert np.array_equal(trunc, outcome == intervene.OUTCOMES.index("time_limit"))
        assert np.array_equal(ended, outcome >= 0)
        if ended.any():
            assert np.array_equal(infos["_final_obs"], ended)
            for r in range(16):
                f = infos["final_obs"][r]
                assert (f is None) != ended[r]
                if ended[r]:
                    assert f.shape == (28,) and not np.array_equal(f, obs[r]), "the new episode's obs are returned"
            # The next episode starts at step 0 with everyone alive.
            assert np.all(obs[ended][:, 0] == 1.0)
        else:
            assert "final_obs" not in infos
        ends["terminated"] += int(term.sum())
        ends["truncated"] += int(trunc.sum())
    assert ends["terminated"] > 0, ends
    # The action mask follows the alive flags.
    assert np.array_equal(infos["action_mask"][:, 1:].any(1), infos["alive"])


def test_gymnasium_vector_wrappers_count_episodes_across_same_step_resets():
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    env = RecordEpisodeStatistics(intervene.VectorEnv(4, "2v2", seed=1))
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    lengths = []
    for _ in range(300):
        *_, term, trunc, infos = env.step(rng.integers(0, 6, 8))
        if "episode" in infos:
            done = infos["_episode"]
            lengths += list(infos["episode"]["l"][done])
            assert np.array_equal(done, term | trunc)
    assert lengths and all(1 <= n <= 100 for n in lengths), lengths


def test_each_games_episodes_follow_its_own_seed():
    def game0(seeds, other_actions):
        env = intervene.VectorEnv(2, "2v2")
        env.reset(seed=seeds)
        rng = np.random.default_rng(5)
        out = []
        for k in range(250):
            a = np.stack([rng.integers(0, 6, 2), np.full(2, other_actions[k % 2])])
            out.append(env.step_arrays(a).obs[:2].copy())
        return np.stack(out)

    # Game 0 plays the same episodes whatever game 1 does and however it is seeded.
    assert np.array_equal(game0([11, 12], [0, 5]), game0([11, 99], [1, 2]))
    assert not np.array_equal(game0([11, 12], [0, 5]), game0([13, 12], [0, 5]))


@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy])
def test_a_vector_env_copied_mid_run_plays_on_exactly_like_the_original(clone):
    env = intervene.VectorEnv(6, "3v3", profile="real", seed=8)
    env.reset(seed=8)
    rng = np.random.default_rng(2)
    for _ in range(37):
        env.step(rng.integers(0, 6, 18))
    twin = clone(env)
    for _ in range(300):
        a = rng.integers(0, 6, 18)
        x, y = env.step(a), twin.step(a)
        for u, v in zip(x[:4], y[:4]):
            assert np.array_equal(u, v)
        assert np.array_equal(x[4]["concepts"], y[4]["concepts"])
        if "final_obs" in x[4]:
            assert all(np.array_equal(p, q) for p, q in zip(x[4]["final_obs"], y[4]["final_obs"]) if p is not None)
    # Unseeded resets continue alike too.
    assert np.array_equal(env.reset()[0], twin.reset()[0])
