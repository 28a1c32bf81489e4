"""Single matrix products of a SAC update's shapes, each written in several forms (ms per call, median).

    python benchmarks/experiments/matmul_layouts.py

Why it exists: the SAC-vs-brax target (docs/benchmarks.md) is bound by these kernels; this shows
which ways of writing the same product are fast on the machine at hand (a weight gradient h.T @ g
against the same product on an h transposed beforehand, outside the timed call; a 256 x 1 weight
gradient as h.T @ g against (g.T @ h).T). XLA may still choose its own layouts inside a jit: these
are the forms handed to it. Also a 2 x 256 MLP's forward + backward (weights and input) end to end
with the activations stored row-major (B, features) or feature-major (features, B); the
feature-major version transposes its input and output inside the timed call (counted against it).
Each timing is n calls in flight, then one wait for the last result.
"""

import statistics
import time

import jax
import jax.numpy as jnp


def ms(f, *args, n=40, repeats=7):
    f = jax.jit(f)
    jax.block_until_ready(f(*args))
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            r = f(*args)
        jax.block_until_ready(r)
        out.append((time.perf_counter() - t0) / n * 1e3)
    return statistics.median(out)


def row_major(p, x):
    for i, (w, b) in enumerate(p):
        x = x @ w + b
        x = jax.nn.relu(x) if i < len(p) - 1 else x
    return x


def feature_major(p, x):
    h = x.T
    for i, (w, b) in enumerate(p):
        h = w.T @ h + b[:, None]
        h = jax.nn.relu(h) if i < len(p) - 1 else h
    return h.T


def main():
    print(f"devices: {jax.devices()}")
    for batch in (4096, 256):
        k = jax.random.split(jax.random.key(0), 8)
        g, h = jax.random.normal(k[0], (batch, 256)), jax.random.normal(k[1], (batch, 256))
        w = jax.random.normal(k[2], (256, 256))
        h_t = h.T + 0.0
        rows = {
            "forward h @ w": ms(lambda x, w: x @ w, h, w),
            "weight gradient h.T @ g": ms(lambda x, g: x.T @ g, h, g),
            "weight gradient, h already transposed": ms(lambda xt, g: xt @ g, h_t, g),
            "input gradient g @ w.T": ms(lambda g, w: g @ w.T, g, w),
            "256 x 1 weight gradient h.T @ g": ms(lambda x, g: x.T @ g, h, g[:, :1]),
            "256 x 1 weight gradient (g.T @ h).T": ms(lambda x, g: (g.T @ x).T, h, g[:, :1]),
        }
        sizes = [98, 256, 256, 1]
        p = [(jax.random.normal(k[3 + i], (a, b)) * 0.05, jnp.zeros(b)) for i, (a, b) in enumerate(zip(sizes, sizes[1:]))]
        x = jax.random.normal(k[7], (batch, 98))
        for name, f in [("row-major", row_major), ("feature-major", feature_major)]:
            grad = jax.grad(lambda p, x, f=f: jnp.sum(f(p, x) ** 2), argnums=(0, 1))
            rows[f"2 x 256 MLP forward + backward, {name}"] = ms(grad, p, x, n=20)
        for name, t in rows.items():
            print(f"batch {batch:5d}  {name:45s} {t:7.3f} ms")


if __name__ == "__main__":
    main()
