"""Gradients of a mini-batch computed in cache-sized chunks (SAC and TD3 updates).

Every loss of the learners is a mean over the batch's rows, so the gradient of the whole batch is
the mean of the gradients of equal chunks of it. On the 2-core CPU a 4096 x 256 float32
activation (4 MB) does not fit a core's L2 (2 MB) and a 1,024-row one does: computing the chunks
one after another in a `lax.scan` ran the SAC update at batch 4096 1.28-1.40x faster than one pass
(docs/benchmarks.md, session 13). A Python loop over the chunks does not: XLA then interleaves
them and every chunk's activations are live at once.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

#: Default rows per chunk (`SACConfig.grad_chunk`, `TD3Config.grad_chunk`), the fastest of 512,
#: 1,024 and 2,048 for the SAC update at batch 4096 on the 2-core CPU.
GRAD_CHUNK = 1024


def grad_chunks(batch_size: int, grad_chunk: int) -> int:
    """How many equal chunks a mini-batch is computed in: the fewest of at most `grad_chunk`
    rows that divide it (searched up to twice that count), else 1 (one pass); 1 when
    `grad_chunk` <= 0 or the batch is no larger than it."""
    if grad_chunk <= 0 or batch_size <= grad_chunk:
        return 1
    n0 = -(-batch_size // grad_chunk)
    return next((n for n in range(n0, 2 * n0 + 1) if batch_size % n == 0), 1)


def mean_value_and_grad(f: Callable, params, rows, n: int):
    """`jax.value_and_grad(f, has_aux=True)(params, rows)` as the mean over n equal chunks of rows.

    f(params, rows) -> (loss, aux), loss a mean over the rows; rows a pytree whose leaves all have
    the batch as their first axis (B divisible by n). Returns ((loss, aux), grads), each leaf the
    mean of the chunks' values (n = 1: one pass, exactly value_and_grad). A chunk is rows
    [i B/n, (i + 1) B/n), so per-row inputs (noise draws) stay with their rows.
    """
    vg = jax.value_and_grad(f, has_aux=True)
    if n == 1:
        return vg(params, rows)
    b = jax.tree.leaves(rows)[0].shape[0]
    xs = jax.tree.map(lambda x: x.reshape(n, b // n, *x.shape[1:]), rows)

    def body(acc, chunk):
        return jax.tree.map(jnp.add, acc, vg(params, chunk)), None

    shapes = jax.eval_shape(vg, params, jax.tree.map(lambda x: x[0], xs))
    total, _ = jax.lax.scan(body, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes), xs)
    return jax.tree.map(lambda x: x / n, total)
