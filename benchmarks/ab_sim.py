"""Paired simulator timing for A/B comparisons on a noisy machine.

    python benchmarks/ab_sim.py 80,4096 ['{"xla_cpu_enable_fast_math": true}' ...]

Times the world step (random actions, scripted opponents, stage-2 scenario) for each size
("80" = 4 x 20 x 1 with 50-step chunks, "4096" = 1 x 4096 x 1 with 10-step chunks) under the
default compiler options and under each JSON dict of XLA compiler options given, in 7
alternating timing windows per variant (so machine noise hits all variants alike), and prints
the median ego steps/s. To compare two versions of the code, run it alternately from both
checkouts (`PYTHONPATH=<other checkout> python benchmarks/ab_sim.py ...`), several times each.
"""

import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp

from gtsjax.env import Env
from gtsjax.opponents import scripted_driver
from gtsjax.track import get_track

SIZES = {"80": (4, 20, 1, 50, 8), "4096": (1, 4096, 1, 10, 3)}  # sims, egos, opp, chunk, reps


def _compiled(env: Env, params, chunk: int, options):
    def body(state, key):
        k_a, k_s = jax.random.split(key)
        act = jax.random.uniform(k_a, (env.n_groups, 2), minval=-1.0, maxval=1.0)
        state, obs, rew, *_ = env.step(k_s, state, act * jnp.array([params.vehicle.max_steer, 1.0]), params)
        return state, jnp.sum(rew) + jnp.sum(obs[:, 0])

    return jax.jit(lambda st, k: jax.lax.scan(body, st, jax.random.split(k, chunk)),
                   compiler_options=options)


def main(argv):
    track = get_track("expressway")
    variants = {"default": None, **{a: json.loads(a) for a in argv[1:]}}
    for name in argv[0].split(","):
        ns, ne, m, chunk, reps = SIZES[name]
        env = Env.for_track(track, n_sims=ns, n_egos=ne, n_opponents=m, driver=scripted_driver)
        params = env.default_params(track, scenario="stage2")
        st0, _ = jax.jit(env.reset)(jax.random.key(0), params)
        runs, states = {}, {}
        for k, opts in variants.items():
            runs[k] = _compiled(env, params, chunk, opts)
            states[k], out = runs[k](st0, jax.random.key(1))  # compile + warm up
            jax.block_until_ready(out)
        times = {k: [] for k in runs}
        for _ in range(7):
            for k, run in runs.items():
                t0 = time.perf_counter()
                for r in range(reps):
                    states[k], out = run(states[k], jax.random.key(2 + r))
                    jax.block_until_ready(out)
                times[k].append((time.perf_counter() - t0) / reps)
        for k in runs:
            sps = env.n_groups * chunk / statistics.median(times[k])
            print(json.dumps({"size": name, "variant": k, "ego_steps_per_s": round(sps)}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or ["80,4096"])
