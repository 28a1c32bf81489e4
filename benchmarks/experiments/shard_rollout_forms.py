"""How a sharded world's rollout is written matters: paired timings of three forms.

    python benchmarks/experiments/shard_rollout_forms.py 80 50     # groups, steps per chunk
    python benchmarks/experiments/shard_rollout_forms.py 4096 10

On two CPU devices (`request_cpu_devices(2)`), in alternating timing windows
(`gtsjax.bench.interleaved_rates`), ego steps/s of: `plain1` the unsharded Env (one device);
`sum_each_step` a ShardedEnv rollout that reduces reward and obs over all groups every step (the
form `gtsjax bench sim` used before 2026-12-17: each reduction is a cross-device sum, so the
devices wait for each other every step); `sum_per_group` the bench's form now (per-group sums
carried through the chunk, one reduction at its end); `scan_in_shard_map` the whole chunk inside
one shard_map (no cross-device work at all; the upper bound). Results in docs/benchmarks.md
(recorded with 10 substeps; the env now has its default, 5).
"""

import sys

from gtsjax.devices import request_cpu_devices

request_cpu_devices(2)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from gtsjax.bench import interleaved_rates  # noqa: E402
from gtsjax.bench.sim import _rollout_fn, random_actions  # noqa: E402
from gtsjax.env import Env, ShardedEnv  # noqa: E402
from gtsjax.opponents import scripted_driver  # noqa: E402
from gtsjax.track import get_track  # noqa: E402


def main(G, chunk):
    track = get_track("expressway")
    env = Env.for_track(track, n_sims=1, n_egos=G, n_opponents=1, driver=scripted_driver)
    se = ShardedEnv.create(env)
    params = env.default_params(track, scenario="stage2")

    def actions(key, n):
        return random_actions(key, n, params)

    def sum_each_step(e):
        def body(state, key):
            k_a, k_s = jax.random.split(key)
            state, obs, rew, *_ = e.step(k_s, state, actions(k_a, e.n_groups), params)
            return state, jnp.sum(rew) + jnp.sum(obs[:, 0])
        return jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, chunk)))

    def scan_in_shard_map():
        loc = se.local

        def body(state, key):
            key = jax.random.fold_in(key, jax.lax.axis_index("groups"))
            k_a, k_s = jax.random.split(key)
            state, obs, rew, *_ = loc.step(k_s, state, actions(k_a, loc.n_groups), params)
            return state, jnp.sum(rew) + jnp.sum(obs[:, 0])
        f = jax.shard_map(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, chunk)), mesh=se.mesh,
                          in_specs=(P("groups"), P()), out_specs=(P("groups"), P("groups")), check_vma=False)
        return jax.jit(f)

    st1, _ = jax.jit(env.reset)(jax.random.key(0), params)
    st2, _ = jax.jit(se.reset)(jax.random.key(0), params)
    forms = {"plain1": (_rollout_fn(env, params, chunk), st1), "sum_each_step": (sum_each_step(se), st2),
             "sum_per_group": (_rollout_fn(se, params, chunk), st2), "scan_in_shard_map": (scan_in_shard_map(), st2)}
    steps = {k: (lambda c, f=f: f(c[0], jax.random.key(2)), (s, None)) for k, (f, s) in forms.items()}
    rates = interleaved_rates(steps, seconds=5.0, repeats=5)
    print({"groups": G, **{k: round(r * G * chunk) for k, r in rates.items()}})


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
