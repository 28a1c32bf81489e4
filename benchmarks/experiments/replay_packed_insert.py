"""The replay insert's standalone call against the arrays it passes (docs/benchmarks.md, sessions 14, 18).

    python benchmarks/experiments/replay_packed_insert.py 1000000

80 rows into a full buffer of the given capacity (wrapping at its end), donated jitted calls of
three layouts timed in 15 alternating windows of ~0.4 s each in one process (median ms per call;
the `_windows` entries: [min, median, max] of the per-call time's ratio to `packed_batch`'s within
each round):
- `add_jit`: `replay.add_jit` as it is: the buffer as eight arrays (six fields, insert_pos,
  size), the batch as six, one scatter per field (14 arrays per call);
- `one_block_six_array_batch`: the buffer as one (C, 197) row block
  [obs | next_obs | action | reward | terminated | truncated] and a counter vector, the batch
  still as six arrays, packed inside the call (8 arrays);
- `packed_batch`: the same block with the batch already packed as one (80, 197) array (3 arrays).
The last two are written here for the measurement only (session 18 built the library on the last
one and took it back: the training chunk ran ~11 % slower with it, docs/benchmarks.md).
The three buffers are alive together: ~2.4 GB at 1e6 rows. Prints one JSON object.
"""
import json
import statistics
import sys

import jax
import jax.numpy as jnp

from gtsjax import replay
from gtsjax.bench import interleaved_windows, window_ratios
from gtsjax.rl import bench

cap, rows, od, ad = int(sys.argv[1]), 80, 96, 2
WINDOWS = 15
b = bench._random_batch(jax.random.key(0), rows)
flag = lambda x: x[:, None].astype(jnp.float32)


def pack(t):
    return jnp.concatenate([t.obs, t.next_obs, t.action, t.reward[:, None], flag(t.terminated), flag(t.truncated)], 1)


def add_block(st, row):
    d, cnt = st
    idx = (cnt[0] + jnp.arange(rows, dtype=jnp.int32)) % cap
    d = d.at[idx].set(row, unique_indices=True, mode="promise_in_bounds")
    return d, jnp.stack([(cnt[0] + rows) % cap, jnp.minimum(cnt[1] + rows, cap)]).astype(jnp.int32)


six = jax.jit(lambda st, t: add_block(st, pack(t)), donate_argnums=0)
one = jax.jit(add_block, donate_argnums=0)
block = lambda: (jnp.zeros((cap, 2 * od + ad + 3)), jnp.array([cap - rows // 2, cap], jnp.int32))
full = bench.full_buffer(cap, rows, od, ad)
packed = pack(b)
rates = interleaved_windows({"add_jit": (lambda s: replay.add_jit(s, b), full),
                             "one_block_six_array_batch": (lambda st: six(st, b), block()),
                             "packed_batch": (lambda st: one(st, packed), block())}, seconds=6.0, repeats=WINDOWS)
res = {"capacity": cap, "rows": rows, "windows": WINDOWS}
for name, r in rates.items():
    res[f"{name}_ms"] = round(1e3 / statistics.median(r), 4)
for name in ("add_jit", "one_block_six_array_batch"):
    res[f"{name}_over_packed_batch_windows"] = window_ratios(rates["packed_batch"], rates[name])
print(json.dumps(res))
