"""brax's replay insert once its buffer is full, against ours (docs/results.md, session 17).

    python benchmarks/experiments/brax_buffer_insert.py [capacity]

brax 0.14.2's `UniformSamplingQueue` (what its SAC trainer uses) with its SAC transition of our
sizes (obs 96, action 2), 16 rows per insert (one env step of the cpu preset's 16 cars), half
full and full; `gtsjax.replay.add` of the same 16 rows into a full buffer of the same capacity.
Median ms per donated jitted call of 5 x 50 calls. Full, brax's insert rolls the whole buffer.
"""
import json
import sys

import jax
import jax.numpy as jnp

from gtsjax import replay
from gtsjax.env.brax_env import quiet_stdout
from gtsjax.rl import bench

with quiet_stdout():
    from brax.training import replay_buffers
    from brax.training import types as btypes

cap, rows, od, ad = (int(sys.argv[1]) if len(sys.argv) > 1 else 300_000), 16, 96, 2


def timeit(fn, carry):
    return round(bench._median_ms(fn, carry, n=50, repeats=5), 4)


def tr(n):
    z = jnp.zeros
    return btypes.Transition(observation=z((n, od)), action=z((n, ad)), reward=z((n,)), discount=z((n,)),
                             next_observation=z((n, od)),
                             extras={"state_extras": {"truncation": z((n,))}, "policy_extras": {}})


one = jax.tree.map(lambda x: x[0], tr(1))
rb = replay_buffers.UniformSamplingQueue(max_replay_size=cap, dummy_data_sample=one, sample_batch_size=256)
new = tr(rows)
ins = jax.jit(rb.insert, donate_argnums=0)
res = {"capacity": cap, "rows": rows}
st = rb.init(jax.random.PRNGKey(0))
res["brax_half_full_ms"] = timeit(lambda s: ins(s, new).replace(insert_position=jnp.int32(cap // 2)),
                                  st.replace(insert_position=jnp.int32(cap // 2)))
st = rb.init(jax.random.PRNGKey(0)).replace(insert_position=jnp.int32(cap), sample_position=jnp.int32(0))
res["brax_full_ms"] = timeit(lambda s: ins(s, new), st)
del st
b = bench._random_batch(jax.random.key(0), rows)
s = bench.full_buffer(cap, rows, od, ad)
res["gtsjax_full_ms"] = timeit(lambda s: replay.add_jit(s, b), s)
print(json.dumps(res))
