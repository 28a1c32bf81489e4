"""`gtsjax bench sim`: simulator throughput (physics, contacts, opponents, observation, reward).

One ego step = 0.1 s of simulated time for one learning car and its opponents. Each configuration
runs a jitted `lax.scan` of `chunk` steps with random ego actions (no host round trip per step),
and reports the median over `repeats` timed chunks (more, up to about `min_seconds` of timed
work, for small worlds), after a compile/warm-up chunk.
"""

from __future__ import annotations

import statistics
import sys
import time

import jax
import jax.numpy as jnp

from gtsjax.env import Env
from gtsjax.env.sharded import ShardedEnv
from gtsjax.opponents import scripted_driver

DEFAULT_CONFIGS = ((4, 20, 1), (4, 20, 0), (4, 20, 5), (1, 4096, 1))


def random_actions(key, n: int, params):
    """(n, 2) uniform random ego actions over the whole steering and throttle/brake range."""
    act = jax.random.uniform(key, (n, 2), minval=-1.0, maxval=1.0)
    return act * jnp.array([params.vehicle.max_steer, 1.0])


def _rollout_fn(env: Env | ShardedEnv, params, chunk: int, compiler_options=None):
    """Jitted run(state, key) -> (state, out): `chunk` steps of random ego actions.

    The outputs are summed per group over the chunk and reduced once at its end: a reduction over
    all groups in every step would make a sharded world's devices wait for each other each step
    (at 80 groups on two CPU devices 100,695 against 146,860 ego steps/s,
    benchmarks/experiments/shard_rollout_forms.py).
    """

    def body(carry, key):
        state, acc = carry
        k_a, k_s = jax.random.split(key)
        state, obs, rew, term, trunc, info = env.step(k_s, state, random_actions(k_a, env.n_groups, params), params)
        return (state, acc + rew + obs[:, 0]), None

    def run(state, key):
        (state, acc), _ = jax.lax.scan(body, (state, jnp.zeros(env.n_groups)), jax.random.split(key, chunk))
        return state, jnp.sum(acc)

    return jax.jit(run, compiler_options=compiler_options)


def timed_rollout(env: Env | ShardedEnv, params, chunk: int, compiler_options=None):
    """(step, carry) for `gtsjax.bench.interleaved_rates`: one chunk of the bench's rollout per
    call, compiled here (so whatever a paired experiment patched in is what runs)."""
    st0, _ = jax.jit(env.reset)(jax.random.key(0), params)
    run = _rollout_fn(env, params, chunk, compiler_options)
    jax.block_until_ready(run(st0, jax.random.key(2)))
    return (lambda c: run(c[0], jax.random.key(2))), (st0, None)


def bench_config(track, n_sims: int, n_egos: int, n_opp: int, chunk: int = 50, repeats: int = 5,
                 driver=scripted_driver, min_seconds: float = 3.0, devices: int = 1,
                 substeps: int = Env.substeps) -> dict:
    env = Env.for_track(track, n_sims=n_sims, n_egos=n_egos, n_opponents=n_opp, driver=driver,
                        substeps=substeps)
    if devices > 1:
        if jax.device_count() < devices:
            raise ValueError(f"bench sim: {devices} devices asked, {jax.device_count()} available")
        env = ShardedEnv.create(env, jax.devices()[:devices])
    scenario = {0: "stage1", 1: "stage2", 5: "A"}.get(n_opp, "stage1")
    params = env.default_params(track, scenario=scenario)
    state, _ = jax.jit(env.reset)(jax.random.key(0), params)
    run = _rollout_fn(env, params, chunk)
    t0 = time.perf_counter()
    state, out = run(state, jax.random.key(1))
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t0
    # At least ~min_seconds of timed work: a 50-step chunk of 80 groups is ~0.1 s, too short for a
    # stable median on a shared machine.
    t0 = time.perf_counter()
    state, out = run(state, jax.random.key(10_000))
    jax.block_until_ready(out)
    repeats = max(repeats, int(min_seconds / max(time.perf_counter() - t0, 1e-6)))
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, out = run(state, jax.random.key(2 + i))
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    ego_sps = env.n_groups * chunk / med
    finite = bool(jnp.all(jnp.isfinite(out)))
    return {"n_sims": n_sims, "n_egos": env.n_groups, "opponents_per_ego": n_opp,
            "ego_steps_per_s": round(ego_sps, 1), "car_steps_per_s": round(ego_sps * (1 + n_opp), 1),
            "compile_s": round(compile_s, 2), "ms_per_world_step": round(1e3 * med / chunk, 3),
            "repeats": repeats, "n_devices": getattr(env, "n_devices", 1), "substeps": env.substeps,
            "wall_window": env.wall_search,
            "finite": finite, "backend": jax.default_backend()}


def _divisor_at_most(n: int, d: int) -> int:
    """The largest device count <= d over which n groups split evenly."""
    return max(k for k in range(1, d + 1) if n % k == 0)


def bench_sim(track=None, configs=DEFAULT_CONFIGS, chunk: int = 50, repeats: int = 5,
              devices=(1,), substeps: int = Env.substeps) -> list[dict]:
    """One row per configuration and device count (`devices`: e.g. (1, 2): each configuration
    on one device, then sharded over two (gtsjax.env.sharded)); a configuration whose groups do
    not split evenly over a count runs on the largest count that divides them (`n_devices`)."""
    if track is None:
        from gtsjax.track import get_track

        track = get_track("expressway")
    rows = []
    for c in configs:
        for d in sorted({_divisor_at_most(c[0] * c[1], d) for d in devices}):
            if d not in devices:
                print(f"bench sim: {c[0] * c[1]} groups run on {d} devices (the most that split them evenly)",
                      file=sys.stderr)
            rows.append(bench_config(track, *c, chunk=chunk, repeats=repeats, devices=d, substeps=substeps))
    return rows
