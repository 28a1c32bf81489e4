"""Gradients of a mini-batch computed in equal chunks of rows (SAC and TD3 updates).

Every loss of the learners is a mean over the batch's rows, so the gradient of the whole batch is
the mean of the gradients of equal chunks of it. Why chunks: XLA CPU allocates a program's
temporaries on every call, and those of a one-pass SAC update at batch 4096 (~89 MB) come as fresh
pages the kernel faults in and zeroes each time, where a 1,024-row chunk's (~2 MB) are reused.
Computing the chunks one after another in a `lax.scan` made a standalone update call at batch 4096
1.28-1.40x faster on the 2-core CPU; in a scan of several updates per call (the training loop) the
allocation is paid once per call and the chunks give about nothing (docs/benchmarks.md, session 13).
A Python loop over the chunks does not help: XLA then interleaves them and every chunk's
temporaries are live at once.
"""

from __future__ import annotations

import numbers
from typing import Callable

import jax
import jax.numpy as jnp

#: Rows per chunk on a CPU backend, the fastest of 512, 1,024 and 2,048 for the SAC update at
#: batch 4096 on the 2-core CPU. On other backends (a GPU) the default is one pass: chunks there
#: would run one after another on a device that a 4096-row batch already leaves mostly idle, and
#: its allocator does not fault pages in per call (not measured: no GPU was available).
GRAD_CHUNK = 1024


def check_grad_chunk(owner: str, value) -> None:
    """ValueError naming `owner` unless value is None (the backend's default) or an integer >= 0."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0):
        raise ValueError(f"{owner} must be None (the default: {GRAD_CHUNK} rows on a CPU, one pass "
                         f"elsewhere) or an int >= 0 (0: one pass), got {value!r}")


def resolve_grad_chunk(grad_chunk: int | None) -> int:
    """The rows per chunk to use: `grad_chunk`, or for None `GRAD_CHUNK` on a CPU backend and 0
    (one pass) on any other. The backend is `jax.default_backend()` when the update is traced,
    not the device it runs on (under `jax.default_device(cpu)` on a GPU host it is one pass), and
    a run resumed on another backend may chunk differently: either changes speed and float
    rounding only, never the gradient."""
    if grad_chunk is None:
        return GRAD_CHUNK if jax.default_backend() == "cpu" else 0
    return grad_chunk


def grad_chunks(batch_size: int, grad_chunk: int | None) -> int:
    """How many equal chunks a mini-batch is computed in: the fewest of at most `grad_chunk`
    rows (`resolve_grad_chunk`) that divide it (searched up to twice that count), else 1 (one
    pass); 1 when the resolved `grad_chunk` is 0 or the batch is no larger than it."""
    grad_chunk = resolve_grad_chunk(grad_chunk)
    if grad_chunk <= 0 or batch_size <= grad_chunk:
        return 1
    n0 = -(-batch_size // grad_chunk)
    return next((n for n in range(n0, 2 * n0 + 1) if batch_size % n == 0), 1)


def mean_value_and_grad(f: Callable, params, rows, n: int):
    """`jax.value_and_grad(f, has_aux=True)(params, rows)` as the mean over n equal chunks of rows.

    f(params, rows) -> (loss, aux), loss and every aux leaf a float mean over the rows (an aux
    leaf is averaged over the chunks too); rows a pytree whose leaves all have the batch B as
    their first axis, B divisible by n. Returns ((loss, aux), grads), each leaf the mean of the
    chunks' values (n = 1: one pass, exactly value_and_grad). A chunk is rows [i B/n, (i + 1) B/n),
    so per-row inputs (noise draws) stay with their rows.
    """
    vg = jax.value_and_grad(f, has_aux=True)
    if n == 1:
        return vg(params, rows)
    sizes = {x.shape[0] if x.ndim else None for x in jax.tree.leaves(rows)}
    if len(sizes) != 1 or None in sizes or next(iter(sizes)) % n:
        raise ValueError(f"mean_value_and_grad: every leaf of rows needs the same leading batch size, "
                         f"divisible by n = {n}; got leading sizes {sorted(sizes, key=str)}")
    b = sizes.pop()
    xs = jax.tree.map(lambda x: x.reshape(n, b // n, *x.shape[1:]), rows)

    def body(acc, chunk):
        return jax.tree.map(jnp.add, acc, vg(params, chunk)), None

    shapes = jax.eval_shape(vg, params, jax.tree.map(lambda x: x[0], xs))
    total, _ = jax.lax.scan(body, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes), xs)
    return jax.tree.map(lambda x: x / n, total)
