"""The replay insert's standalone call against the arrays it passes (docs/benchmarks.md, sessions 14, 18).

    python benchmarks/experiments/replay_packed_insert.py 1000000

80 rows into a full buffer of the given capacity (wrapping at its end), median ms per call of
5 x 2,000 donated jitted calls, three layouts side by side in one process:
- `six_arrays`: the layout before session 18, rebuilt here for the measurement: the buffer as
  eight arrays (six fields, insert_pos, size), the batch as six, one scatter per field;
- `one_block_six_array_batch`: the buffer as today (one row block and a counter vector), the batch
  still as six arrays packed inside the call;
- `replay.add_jit`: today's `add`, a `Transition` being one array: three arrays per call.
Prints one JSON object.
"""
import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp

from gtsjax import replay
from gtsjax.rl import bench

cap, rows, od, ad = int(sys.argv[1]), 80, 96, 2
b = bench._random_batch(jax.random.key(0), rows)
fields = (b.obs, b.action, b.reward, b.next_obs, b.terminated, b.truncated)


def timeit(fn, carry, n=2000):
    for _ in range(20):
        carry = fn(carry)
    jax.block_until_ready(carry)
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            carry = fn(carry)
        jax.block_until_ready(carry)
        ts.append((time.perf_counter() - t0) / n * 1e3)
    return round(statistics.median(ts), 4)


def add_six(st, f):
    *bufs, pos, size = st
    idx = (pos + jnp.arange(rows, dtype=jnp.int32)) % cap
    bufs = [x.at[idx].set(y.astype(x.dtype), unique_indices=True, mode="promise_in_bounds") for x, y in zip(bufs, f)]
    return (*bufs, (pos + rows) % cap, jnp.minimum(size + rows, cap))


def add_block(s, f):
    return replay.add(s, replay.Transition.make(*f))


res = {"capacity": cap, "rows": rows}
six = jax.jit(add_six, donate_argnums=0)
st = (jnp.zeros((cap, od)), jnp.zeros((cap, ad)), jnp.zeros((cap,)), jnp.zeros((cap, od)),
      jnp.zeros((cap,), bool), jnp.zeros((cap,), bool), jnp.int32(cap - rows // 2), jnp.int32(cap))
res["six_arrays_ms"] = timeit(lambda st: six(st, fields), st)
del st
blk = jax.jit(add_block, donate_argnums=0)
res["one_block_six_array_batch_ms"] = timeit(lambda s: blk(s, fields), replay.init(cap, od, ad).with_counters(cap - rows // 2, cap))
res["add_jit_ms"] = timeit(lambda s: replay.add_jit(s, b), replay.init(cap, od, ad).with_counters(cap - rows // 2, cap))
print(json.dumps(res))
