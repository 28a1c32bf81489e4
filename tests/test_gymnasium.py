"""The Gymnasium adapters: Gymnasium's own checker, seeding, SAME_STEP auto-reset, and that they
add nothing to the pure core's arithmetic."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.seeding import np_random

from gtsjax.env import GtsEnv, GtsVectorEnv
from gtsjax.env.gymnasium_env import ENV_ID, _key_from

TRACK = "procedural:1"


@pytest.fixture(scope="module")
def env():
    return GtsEnv(track=TRACK, max_steps=5)


@pytest.fixture(scope="module")
def venv():
    return GtsVectorEnv(num_envs=3, track=TRACK, max_steps=3)


def test_gymnasium_env_checker_passes(env):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the unbounded observation Box is deliberate (raw features)
        check_env(env, skip_render_check=True)


def test_spaces_are_the_cores_units(env, venv):
    steer = float(env.world.params.vehicle.max_steer)
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.high, np.array([steer, 1.0], np.float32))
    assert env.observation_space.shape == (96,) and env.observation_space.dtype == np.float32
    assert venv.action_space.shape == (3, 2) and venv.observation_space.shape == (3, 96)


def test_same_seed_same_episode_other_seed_other_start(env):
    def roll(seed):
        obs = [env.reset(seed=seed)[0]]
        for _ in range(3):
            obs.append(env.step(np.array([0.05, 1.0], np.float32))[0])
        return np.stack(obs)

    a, b, c = roll(7), roll(7), roll(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], c[0])


def test_vector_env_is_the_core_step_for_step(venv):
    obs, _ = venv.reset(seed=3)
    key = _key_from(np_random(3)[0])
    k, key = jax.random.split(key)
    state, want = jax.jit(venv.world.core.reset)(k, venv.world.params)
    np.testing.assert_array_equal(obs, np.asarray(want))
    rng = np.random.default_rng(0)
    for _ in range(4):  # across the auto-reset after 3 steps
        a = rng.uniform(-0.5, 0.5, (3, 2)).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(a)
        key, k = jax.random.split(key)
        state, o2, r2, t2, tr2, i2 = jax.jit(venv.world.core.step)(k, state, jnp.asarray(a), venv.world.params)
        np.testing.assert_array_equal(obs, np.asarray(o2))
        np.testing.assert_array_equal(rew, np.asarray(r2))
        np.testing.assert_array_equal(trunc, np.asarray(tr2))
        for i, d in enumerate(tr2):
            if d:
                np.testing.assert_array_equal(info["final_obs"][i], np.asarray(i2["final_obs"][i]))
            else:
                assert info["final_obs"][i] is None


def test_vector_env_same_step_autoreset_gives_final_obs_and_a_fresh_start(venv):
    venv.reset(seed=0)
    a = np.tile(np.array([[0.0, 1.0]], np.float32), (3, 1))
    for i in range(3):
        obs, rew, term, trunc, info = venv.step(a)
        assert not term.any() and trunc.all() == (i == 2)
        np.testing.assert_array_equal(info["_final_obs"], trunc)
    assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    # the returned observation is a fresh start's (the episode clock restarted), not the final one
    assert np.all(np.asarray(venv.world.state.t) == 0)
    assert all(not np.array_equal(f, o) for f, o in zip(info["final_obs"], obs))
    assert info["final_obs"].dtype == object and obs.flags.writeable
    assert not info["_lap_time"].any() and venv.reset(seed=0)[0].flags.writeable  # no lap in 3 steps
    np.testing.assert_array_equal(info["n_nonfinite_actions"], [0, 0, 0])


def test_vector_env_counts_nonfinite_actions_per_car_and_works_under_info_wrappers(venv):
    from gymnasium.wrappers.vector import DictInfoToList, RecordEpisodeStatistics

    w = DictInfoToList(RecordEpisodeStatistics(venv))  # needs every info entry per car
    w.reset(seed=0)
    a = np.zeros((3, 2), np.float32)
    a[1] = np.nan
    for _ in range(3):  # to the SAME_STEP reset
        obs, rew, term, trunc, infos = w.step(a)
    assert [i["n_nonfinite_actions"] for i in infos] == [0, 2, 0]
    assert all("episode" in i and i["final_obs"].shape == (96,) for i in infos)
    infos[0]["final_obs"][0] = 1.0  # writable, as wrappers that transform it need


def test_single_env_returns_the_finishing_observation_at_truncation(env):
    env.reset(seed=1)
    key = _key_from(np_random(1)[0])
    k, key = jax.random.split(key)
    core, params = env.world.core, env.world.params
    state, _ = jax.jit(core.reset)(k, params)
    a = np.array([0.0, 1.0], np.float32)
    for i in range(5):
        obs, rew, term, trunc, info = env.step(a)
        assert trunc == (i == 4) and not term and isinstance(rew, float)
        key, k = jax.random.split(key)
        state, fresh, *_, i2 = jax.jit(core.step)(k, state, jnp.asarray(a[None]), params)
    # at truncation: the observation the car finished with, not the core's fresh start
    np.testing.assert_array_equal(obs, np.asarray(i2["final_obs"][0]))
    assert not np.array_equal(obs, np.asarray(fresh[0]))
    assert "final_obs" not in info
    assert "lap_time" not in info and isinstance(info["speed"], float)  # no lap completed
    assert env.observation_space.contains(obs)


def test_make_and_make_vec_build_the_adapters():
    e = gymnasium.make(ENV_ID, track=TRACK, max_steps=2)
    assert isinstance(e.unwrapped, GtsEnv)
    obs, _ = e.reset(seed=0)
    assert obs.shape == (96,)
    v = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", track=TRACK)
    assert isinstance(v, GtsVectorEnv) and v.num_envs == 2


def test_step_before_reset_and_bad_sizes_say_what_is_wrong():
    e = GtsEnv(track=TRACK)
    with pytest.raises(RuntimeError, match="before reset"):
        e.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="num_envs: expected an int >= 1, got 0"):
        GtsVectorEnv(num_envs=0, track=TRACK)
    with pytest.raises(ValueError, match="max_steps: expected an int >= 1"):
        GtsEnv(track=TRACK, max_steps=0)
