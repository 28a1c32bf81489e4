"""The replay insert's standalone call with fewer donated leaves (docs/benchmarks.md, session 14).

    python benchmarks/experiments/replay_packed_insert.py 1000000

Times `replay.add_jit` (8 donated leaves, 6 scatters) against two packed layouts written here
only for the measurement: (obs | next_obs) and (action, reward, flags) blocks with a counter
vector (3 leaves, 2 scatters), and one row block plus the counters (2 leaves, 1 scatter); 80
rows into a full buffer of the given capacity, median ms per call of 5 x 2,000 calls.
"""
import statistics
import sys
import time

import jax
import jax.numpy as jnp

from gtsjax import replay
from gtsjax.rl import bench
cap, rows, od, ad = int(sys.argv[1]), 80, 96, 2
b = bench._random_batch(jax.random.key(0), rows)
def timeit(fn, carry, n=2000):
    for _ in range(20): carry = fn(carry)
    jax.block_until_ready(carry); ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n): carry = fn(carry)
        jax.block_until_ready(carry); ts.append((time.perf_counter() - t0) / n * 1e3)
    return round(statistics.median(ts), 4)
s = replay.init(cap, od, ad).replace(size=jnp.int32(cap), insert_pos=jnp.int32(cap - rows // 2))
print("current (8 donated leaves)", timeit(lambda s: replay.add_jit(s, b), s))
del s
# 3 leaves: obs block (C, 2*od), float block (C, ad + 3), counters (2,)
def add3(st, bt):
    ob, fl, cnt = st
    idx = (cnt[0] + jnp.arange(rows, dtype=jnp.int32)) % cap
    ob = ob.at[idx].set(jnp.concatenate([bt.obs, bt.next_obs], 1), unique_indices=True, mode="promise_in_bounds")
    fl = fl.at[idx].set(jnp.concatenate([bt.action, bt.reward[:, None], bt.terminated[:, None].astype(jnp.float32), bt.truncated[:, None].astype(jnp.float32)], 1), unique_indices=True, mode="promise_in_bounds")
    return ob, fl, jnp.stack([(cnt[0] + rows) % cap, jnp.minimum(cnt[1] + rows, cap)]).astype(jnp.int32)
f3 = jax.jit(add3, donate_argnums=0)
st = (jnp.zeros((cap, 2 * od)), jnp.zeros((cap, ad + 3)), jnp.array([cap - 40, cap], jnp.int32))
print("3 donated leaves, 2 scatters", timeit(lambda st: f3(st, b), st))
del st
def add2(st, bt):
    d, cnt = st
    idx = (cnt[0] + jnp.arange(rows, dtype=jnp.int32)) % cap
    row = jnp.concatenate([bt.obs, bt.next_obs, bt.action, bt.reward[:, None], bt.terminated[:, None].astype(jnp.float32), bt.truncated[:, None].astype(jnp.float32)], 1)
    d = d.at[idx].set(row, unique_indices=True, mode="promise_in_bounds")
    return d, jnp.stack([(cnt[0] + rows) % cap, jnp.minimum(cnt[1] + rows, cap)]).astype(jnp.int32)
f2 = jax.jit(add2, donate_argnums=0)
st = (jnp.zeros((cap, 2 * od + ad + 3)), jnp.array([cap - 40, cap], jnp.int32))
print("2 donated leaves, 1 scatter", timeit(lambda st: f2(st, b), st))
