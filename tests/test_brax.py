"""The brax adapter (gtsjax.env.brax_env): the core's step bit for bit, brax's training wrappers'
episode semantics, and brax's own SAC trainer running on it."""

import os

os.environ.setdefault("MUJOCO_GL", "disable")  # brax imports mujoco; no display here

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax.env.brax_env import METRICS, BraxEnv, wrap_fresh_starts

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def env():
    return BraxEnv(track="expressway", n_opponents=1, scenario="stage2")


def _same(a, b, rtol=0.0):
    """Leafwise equal; rtol > 0 for two different compiled programs (XLA fuses them apart, a few
    float32 ulps)."""
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=rtol)


def test_brax_adapter_is_the_core_transition(env):
    core, params = env.core, env.params
    rng = jax.random.PRNGKey(3)
    # op by op (not jitted), so both run the same kernels: two compiled programs may fuse the
    # arithmetic apart by a few ulps, which the car's dynamics then grow
    s = env.reset(rng)
    k_start, key = jax.random.split(rng)
    world, obs = core.reset(k_start, params)
    _same(s.pipeline_state, world)
    _same(s.obs, obs[0])
    assert s.obs.shape == (96,) and s.reward.shape == () and set(s.metrics) == set(METRICS)
    step, trans = env.step, core.transition
    steer = float(params.vehicle.max_steer)
    for i in range(3):
        a = jnp.array([0.5 - 0.3 * i, 1.0 - 0.5 * i], jnp.float32)
        s = step(s, a)
        key, k = jax.random.split(key)
        # brax's [-1, 1] steering is the core's angle over max_steer
        world, obs, rew, term, trunc, info = trans(k, world, (a * jnp.array([steer, 1.0]))[None], params)
        _same(s.pipeline_state, world)
        _same(s.obs, obs[0])
        assert float(s.reward) == float(rew[0]) and float(s.done) == 0.0 and not bool(trunc[0])
        assert float(s.metrics["progress_m"]) == float(info["progress"][0]) > 0
    assert int(s.pipeline_state.t[0]) == 3


def test_brax_wrappers_truncate_at_episode_length_and_restore_the_first_state(env):
    from brax.envs.wrappers import training as bw

    w = bw.wrap(env, episode_length=3)
    s0 = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    step = jax.jit(w.step)
    s, progress = s0, []
    for i in range(3):
        assert float(s.done[0]) == 0.0
        s = step(s, jnp.array([[0.0, 1.0], [0.1, 0.5]], jnp.float32))
        progress.append(np.asarray(s.metrics["progress_m"]))
    # the time limit is brax's truncation (the core never truncates under brax), and the
    # auto-reset returns each env to the start it drew at reset
    np.testing.assert_array_equal(s.done, [1.0, 1.0])
    np.testing.assert_array_equal(s.info["truncation"], [1.0, 1.0])
    np.testing.assert_array_equal(s.obs, s0.obs)
    _same(s.pipeline_state, s0.pipeline_state)
    assert not np.array_equal(s0.obs[0], s0.obs[1])  # each env drew its own start
    np.testing.assert_allclose(s.info["episode_metrics"]["progress_m"], np.sum(progress, 0), rtol=1e-6)
    # the vmapped adapter equals each env stepped alone
    one = jax.jit(env.step)(jax.tree.map(lambda x: x[1], s0), jnp.array([0.1, 0.5], jnp.float32))
    first = step(s0, jnp.array([[0.0, 1.0], [0.1, 0.5]], jnp.float32))
    np.testing.assert_allclose(first.obs[1], one.obs, rtol=1e-5, atol=1e-5)


def test_fresh_start_wrapper_gives_a_finished_env_a_new_random_start(env):
    w = wrap_fresh_starts(env, episode_length=2)
    s0 = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    step = jax.jit(w.step)
    a = jnp.array([[0.0, 1.0], [0.1, 0.5]], jnp.float32)
    s1 = step(s0, a)
    np.testing.assert_array_equal(s1.done, [0.0, 0.0])
    np.testing.assert_array_equal(s1.pipeline_state.t[:, 0], [1, 1])  # no reset on this step
    s2 = step(s1, a)
    np.testing.assert_array_equal(s2.done, [1.0, 1.0])
    np.testing.assert_array_equal(s2.info["truncation"], [1.0, 1.0])
    np.testing.assert_array_equal(s2.pipeline_state.t[:, 0], [0, 0])
    np.testing.assert_array_equal(s2.pipeline_state.progress[:, 0, 0], [0.0, 0.0])
    # a new start, not the one of the first episode (brax's AutoResetWrapper would restore it)
    assert np.all(np.abs(np.asarray(s2.pipeline_state.s - s0.pipeline_state.s)) > 1.0)
    assert not np.allclose(s2.obs, s0.obs)
    s3 = step(s2, a)
    np.testing.assert_array_equal(s3.done, [0.0, 0.0])
    np.testing.assert_array_equal(s3.info["steps"], [1.0, 1.0])
    # one env done, one not: only the finished one restarts, the other steps on untouched
    s4 = step(s3.replace(info={**s3.info, "steps": jnp.array([1.0, 0.0])}), a)
    np.testing.assert_array_equal(s4.done, [1.0, 0.0])
    np.testing.assert_array_equal(s4.pipeline_state.t[:, 0], [0, 2])
    plain = jax.jit(jax.vmap(env.step))(s3, a)  # the same step without any wrapper's reset
    np.testing.assert_array_equal(s4.obs[1], plain.obs[1])
    np.testing.assert_array_equal(s4.pipeline_state.s[1], plain.pipeline_state.s[1])
    assert abs(float(s4.pipeline_state.s[0, 0, 0] - plain.pipeline_state.s[0, 0, 0])) > 1.0
    with pytest.raises(ValueError, match="randomization_fn"):
        wrap_fresh_starts(env, randomization_fn=lambda sys, rng: (sys, None))


def test_device_put_replicated_is_back_for_brax_trainers():
    # on two devices (a fresh process: the device count is fixed at start), one copy on each, as
    # brax's pmapped trainers take it
    import subprocess
    import sys

    code = """
import jax, jax.numpy as jnp, numpy as np
import gtsjax.env.brax_env
x = jax.device_put_replicated({"w": jnp.arange(3.0)}, jax.local_devices())["w"]
assert x.shape == (2, 3), x.shape
assert sorted(d.id for d in x.sharding.device_set) == [0, 1]
y = jax.pmap(lambda v: v * 2)(x)
np.testing.assert_array_equal(np.asarray(y), [[0, 2, 4], [0, 2, 4]])
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2"))
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_brax_sac_trainer_runs_on_the_env_and_reports_our_metrics():
    from brax.training.agents.sac import train as brax_sac

    seen = []
    make_policy, params, metrics = brax_sac.train(
        environment=BraxEnv(track="expressway"), num_timesteps=400, episode_length=50, num_envs=2,
        num_eval_envs=2, batch_size=16, min_replay_size=64, max_replay_size=1000, num_evals=2,
        seed=0, progress_fn=lambda n, m: seen.append(n), wrap_env_fn=wrap_fresh_starts)
    assert seen and seen[-1] >= 400
    # our per-step metrics come through brax's episode sums: a car rolling forward for 50 steps
    assert 0 < metrics["eval/episode_progress_m"] < 50 * 0.1 * 120
    assert 0 <= metrics["eval/episode_wall_contact"] <= 50
    a, _ = make_policy(params, deterministic=True)(jnp.zeros((4, 96)), jax.random.PRNGKey(1))
    assert a.shape == (4, 2) and bool(jnp.all(jnp.abs(a) <= 1))


def test_importing_the_adapter_prints_nothing_on_stdout():
    # mujoco's mjx prints "Failed to import warp" on stdout when brax is imported, which would
    # corrupt the JSON a script prints there
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", "import gtsjax.env.brax_env, gtsjax.rl.bench as b; b._brax_sgd_step(4)"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""


def test_brax_learning_benchmark_keeps_an_earlier_run_and_refuses_bad_arguments(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "brax_sac_learning", Path(__file__).parent.parent / "benchmarks" / "brax_sac_learning.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    old = tmp_path / "seed0" / "summary.json"
    old.parent.mkdir()
    old.write_text("{}")
    assert mod.main(["--out", str(tmp_path), "--minutes", "1"]) == 1
    assert old.read_text() == "{}" and "--overwrite" in capsys.readouterr().err
    assert mod.main(["--out", str(tmp_path / "x"), "--minutes", "nan"]) == 2
    assert mod.main(["--out", str(tmp_path / "x"), "--evals", "1"]) == 2
    assert not (tmp_path / "x").exists()
