"""Data-parallel worlds (gtsjax.env.sharded) and the CPU device request (gtsjax.devices)."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax.devices import request_cpu_devices
from gtsjax.env import Env
from gtsjax.env.sharded import ShardedEnv
from gtsjax.opponents import scripted_driver
from gtsjax.track import get_track


def _rollout(env, params, n_steps, key=0):
    """reset + n_steps with a NaN in the first ego's steering; returns every output, stacked."""
    st, obs = jax.jit(env.reset)(jax.random.key(key), params)
    act = jnp.full((env.n_groups, 2), 0.5).at[0, 0].set(jnp.nan)
    step = jax.jit(env.step)
    outs = [obs]
    for i in range(n_steps):
        st, obs, rew, term, trunc, info = step(jax.random.key(100 + i), st, act, params)
        outs += [obs, rew, term, trunc, info["n_nonfinite_actions"], info["lap_time"]]
    return st, outs


def test_sharded_env_on_one_device_is_the_plain_env_bit_for_bit():
    tr = get_track("expressway")
    env = Env.for_track(tr, n_sims=2, n_egos=3, n_opponents=1, driver=scripted_driver)
    # max_steps=4: the 6 steps include an automatic reset of every group.
    params = env.default_params(tr, scenario="stage2", max_steps=4)
    st_a, a = _rollout(env, params, 6)
    st_b, b = _rollout(ShardedEnv.create(env, jax.devices()[:1]), params, 6)
    for x, y in zip(a + jax.tree.leaves(st_a), b + jax.tree.leaves(st_b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(a[5]) == 1  # the NaN was counted


def test_sharded_env_rejects_a_world_that_does_not_split_evenly():
    env = Env(n_sims=1, n_egos=3, n_opponents=0)
    with pytest.raises(ValueError, match="n_groups=3.*multiple of the number of devices, 2"):
        ShardedEnv.create(env, jax.devices()[:1] * 2)
    with pytest.raises(ValueError, match="no devices given"):
        ShardedEnv.create(env, [])


_TWO_DEVICES = r"""
import json, sys
from gtsjax.devices import request_cpu_devices
request_cpu_devices(2)
import jax, jax.numpy as jnp, numpy as np
from gtsjax.env import Env, ShardedEnv
from gtsjax.opponents import scripted_driver
from gtsjax.track import get_track
from gtsjax.bench.sim import bench_config
assert jax.device_count() == 2, jax.devices()
tr = get_track("expressway")
env = Env.for_track(tr, n_sims=1, n_egos=6, n_opponents=1, driver=scripted_driver)
params = env.default_params(tr, scenario="stage2", max_steps=4)  # 6 steps: one automatic reset


def run(e, fk, act):
    step = jax.jit(e.step)
    s, o = jax.jit(e.reset)(fk(0), params)
    outs = [o]
    for j in range(6):
        s, o, r, te, tu, info = step(fk(100 + j), s, act, params)
        outs += [o, r, te, tu, info["final_obs"], info["lap_time"], info["speed"]]
    return s, outs, info["n_nonfinite_actions"]


act = jnp.full((6, 2), 0.5).at[4, 1].set(jnp.inf).at[1, 0].set(jnp.nan)  # one per shard


def against_local(substeps):
    # Shard i against a plain env of 3 groups whose keys are fold_in(key, i): (sharded run's
    # outputs, non-finite count, whether every array is equal, whether all agree to float32 rounding).
    e = Env.for_track(tr, n_sims=1, n_egos=6, n_opponents=1, driver=scripted_driver, substeps=substeps)
    st, outs, bad = run(ShardedEnv.create(e), jax.random.key, act)
    local = Env.for_track(tr, n_sims=1, n_egos=3, n_opponents=1, driver=scripted_driver, substeps=substeps)
    ref = [run(local, lambda k, i=i: jax.random.fold_in(jax.random.key(k), i), act[3 * i:3 * i + 3]) for i in range(2)]
    got = outs + jax.tree.leaves(st)
    want = [np.concatenate([np.asarray(a), np.asarray(b)]) for a, b in
            zip(ref[0][1] + jax.tree.leaves(ref[0][0]), ref[1][1] + jax.tree.leaves(ref[1][0]))]
    same = len(got) == len(want) and all(np.array_equal(np.asarray(x), y, equal_nan=True) for x, y in zip(got, want))
    # to float32 rounding: floats within 1e-5 relative (positions are ~1e3 m), NaNs in the same
    # places, everything else exact
    close = len(got) == len(want) and all(
        np.allclose(np.asarray(x), y, rtol=1e-5, atol=1e-6, equal_nan=True)
        and np.array_equal(np.isnan(np.asarray(x)), np.isnan(y))
        if np.issubdtype(np.asarray(x).dtype, np.floating) else np.array_equal(np.asarray(x), y)
        for x, y in zip(got, want))
    return outs, bad, same, close


outs, bad, same, _ = against_local(10)  # the near wall projection (wall_window 0)
_, _, _, close_default = against_local(env.substeps)
# ... and the two shards' starts differ from each other and from the one-device world's.
_, one_dev, _ = run(Env.for_track(tr, n_sims=1, n_egos=6, n_opponents=1, driver=scripted_driver, substeps=10), jax.random.key, act)
shards = sorted(d.id for d in outs[0].sharding.device_set)
row = bench_config(tr, 1, 4, 1, chunk=3, repeats=1, min_seconds=0.0, devices=2)
from gtsjax.bench.sim import bench_sim
odd = [r["n_devices"] for r in bench_sim(tr, configs=((1, 3, 0),), chunk=2, repeats=1, devices=(1, 2))]
print(json.dumps({"same": same, "close_default": close_default, "bad": int(bad), "shards": shards, "row": row, "odd": odd,
                  "halves_differ": not np.array_equal(np.asarray(outs[0][:3]), np.asarray(outs[0][3:])),
                  "differs_from_one_device": not np.array_equal(np.asarray(outs[0]), np.asarray(one_dev[0]))}))
"""


def test_two_cpu_devices_step_their_halves_as_independent_worlds():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    out = subprocess.run([sys.executable, "-c", _TWO_DEVICES], env=dict(env, JAX_PLATFORMS="cpu"), check=True,
                         capture_output=True, text=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    assert res["same"], "a shard's outputs or state differ from a plain env of its groups with the folded keys"
    # With the default 5 substeps the wall projection searches (wall_window 3), and XLA compiles
    # the sharded program's arithmetic a little differently: the same to float32 rounding (one
    # ulp-sized difference in the achieved acceleration `ax` was seen), not always bit for bit.
    assert res["close_default"]
    assert res["bad"] == 2  # one non-finite action on each shard, summed over the devices
    assert res["shards"] == [0, 1]
    assert res["odd"] == [1]  # 3 groups do not split over 2 devices: one row, on one
    assert res["halves_differ"] and res["differs_from_one_device"]
    assert res["row"]["n_devices"] == 2 and res["row"]["finite"] and res["row"]["n_egos"] == 4
    assert res["row"]["car_steps_per_s"] == pytest.approx(2 * res["row"]["ego_steps_per_s"], abs=0.5)


def test_request_cpu_devices_refuses_to_change_a_started_backend():
    have = len(jax.devices("cpu"))  # the backend of this test process is up
    with pytest.raises(RuntimeError, match=f"{have + 1} CPU devices requested but jax already started with {have}"):
        request_cpu_devices(have + 1)
    request_cpu_devices(have)  # what runs already: accepted
    with pytest.raises(ValueError, match="count >= 1, got 0"):
        request_cpu_devices(0)


def test_bench_sim_rejects_a_device_or_substep_count_below_one(capsys):
    from gtsjax.cli import main

    assert main(["bench", "sim", "--devices", "0", "--json"]) == 2
    assert main(["bench", "sim", "--substeps", "0", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["gtsjax: error: --devices: expected a count >= 1, got 0",
                   "gtsjax: error: --substeps: expected a count >= 1, got 0"]


def test_bench_sim_names_a_device_count_the_process_does_not_have(capsys):
    from gtsjax.bench.sim import bench_config
    from gtsjax.cli import main

    n = jax.device_count()
    with pytest.raises(ValueError, match=f"{n + 1} devices asked, {n} available"):
        bench_config(get_track("expressway"), 1, 4, 0, chunk=2, repeats=1, devices=n + 1)
    # From the command line, in a process whose backend is up: one line, exit 2.
    assert main(["bench", "sim", "--devices", str(n + 1), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gtsjax: error:") and f"{n + 1}" in err[0]


def test_bench_sim_default_devices_use_what_a_started_process_has(capsys):
    """In a process where jax already runs, the default asks for no new devices: the rows say
    how many were used (here all of them, one row per configuration when there is one)."""
    from gtsjax.cli import main

    jax.devices()
    assert main(["bench", "sim", "--quick", "--json", "--chunk", "2", "--repeats", "1"]) == 0
    from gtsjax.bench.sim import _divisor_at_most

    rows = json.loads(capsys.readouterr().out)
    n = jax.device_count()
    assert sorted({r["n_devices"] for r in rows}) == sorted({1, _divisor_at_most(80, n)})
    assert [(r["n_egos"], r["opponents_per_ego"]) for r in rows if r["n_devices"] == 1] == [(80, 1), (80, 0)]
    assert {r["substeps"] for r in rows} == {Env.substeps}


def test_bench_sim_row_has_the_issue_keys():
    from gtsjax.bench.sim import bench_config

    row = bench_config(get_track("expressway"), 1, 4, 2, chunk=2, repeats=1, min_seconds=0.0)
    assert {"n_egos", "opponents_per_ego", "ego_steps_per_s", "car_steps_per_s", "compile_s"} <= set(row)
    assert (row["n_egos"], row["opponents_per_ego"], row["n_devices"], row["substeps"]) == (4, 2, 1, Env.substeps)
    five = bench_config(get_track("expressway"), 1, 2, 0, chunk=2, repeats=1, min_seconds=0.0, substeps=5)
    ten = bench_config(get_track("expressway"), 1, 2, 0, chunk=2, repeats=1, min_seconds=0.0, substeps=10)
    assert (five["substeps"], five["wall_window"], ten["wall_window"]) == (5, 3, 0)  # the env ran them
    assert row["ego_steps_per_s"] > 0 and row["finite"]


def test_a_world_runs_on_the_most_devices_that_split_its_groups():
    from gtsjax.bench.sim import _divisor_at_most

    assert [_divisor_at_most(80, d) for d in (1, 2, 3, 6, 12)] == [1, 2, 2, 5, 10]
    assert [_divisor_at_most(4096, d) for d in (3, 6, 12)] == [2, 4, 8]


def test_sharded_env_exposes_the_plain_envs_static_fields_and_takes_flat_actions():
    tr = get_track("expressway")
    env = Env.for_track(tr, n_sims=2, n_egos=3, n_opponents=1, driver=scripted_driver)
    se = ShardedEnv.create(env, jax.devices()[:1])
    assert [getattr(se, k) for k in ("n_sims", "n_egos", "n_groups", "n_cars", "substeps", "lidar_window",
                                     "wall_window", "point_spacing", "wall_search", "driver", "observation_size", "action_size")] == \
        [getattr(env, k) for k in ("n_sims", "n_egos", "n_groups", "n_cars", "substeps", "lidar_window",
                                   "wall_window", "point_spacing", "wall_search", "driver", "observation_size", "action_size")]
    params = env.default_params(tr, scenario="stage2")
    st, _ = se.reset(jax.random.key(0), params)
    flat = jnp.linspace(-0.2, 0.2, 12)  # (G * 2,), as Env.step accepts
    a = se.step(jax.random.key(1), st, flat, params)
    b = env.step(jax.random.key(1), st, flat, params)
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))


def test_bench_sim_default_substeps_are_the_envs():
    import inspect

    from gtsjax.bench.sim import bench_sim
    from gtsjax.cli import build_parser

    # unset on the command line (no jax import for --help), so bench_sim's default applies: the env's
    assert build_parser().parse_args(["bench", "sim"]).substeps is None
    assert inspect.signature(bench_sim).parameters["substeps"].default == Env.substeps


@pytest.mark.parametrize("argv, msg", [
    (["--chunk", "0"], "--chunk: expected a count >= 1, got 0"),  # was a ZeroDivisionError
    (["--repeats", "0"], "--repeats: expected a count >= 1, got 0"),
    (["--car-steps", "nan"], "--car-steps: expected a number of car-steps in [1, 1e15), got nan"),
])
def test_bench_rejects_bad_chunk_repeats_and_car_steps_in_one_line(capsys, argv, msg):
    from gtsjax.cli import main

    assert main(["bench", "fuzz", "--json", *argv]) == 2
    assert capsys.readouterr().err.strip() == f"gtsjax: error: {msg}"
