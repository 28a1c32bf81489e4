"""bfloat16 products on XLA CPU: which forms run on the fast kernels (docs/benchmarks.md, session 10).

    python benchmarks/experiments/bf16_products.py

Prints, at batch 4096 and width 256, the median ms of single products in float32 and with
bfloat16 operands / float32 output in several forms (a form that XLA upcasts to float32 shows
`convert_convert_fusion` operands in its compiled HLO), then the gradient of a 98-256-256-1 MLP
in float32 and with `gtsjax.rl.networks.mixed_matmul` at batch 256 and 4096. The figures in
docs/benchmarks.md came from one ad-hoc run of these forms beside a training run (ratios only).
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from gtsjax.rl.networks import _physical_transpose, mixed_matmul

bf, f32 = jnp.bfloat16, jnp.float32


def bench(f, *a, n=20):
    jax.block_until_ready(f(*a))
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t)
    return np.median(ts) * 1e3


def products(b=4096, n=256):
    k = jax.random.split(jax.random.key(0), 3)
    h, g, w = jax.random.normal(k[0], (b, n)), jax.random.normal(k[1], (b, n)), jax.random.normal(k[2], (n, n))
    forms = {
        "forward h @ w, float32": (lambda h, w: h @ w, (h, w)),
        "forward h @ w, bfloat16": (lambda h, w: jnp.dot(h.astype(bf), w.astype(bf), preferred_element_type=f32), (h, w)),
        "dx g @ w.T, float32": (lambda g, w: g @ w.T, (g, w)),
        "dx g @ w.T, bfloat16 plain": (lambda g, w: jnp.dot(g.astype(bf), w.astype(bf).T, preferred_element_type=f32), (g, w)),
        "dx dot_general (1,1), bfloat16": (lambda g, w: lax.dot_general(g.astype(bf), w.astype(bf), (((1,), (1,)), ((), ())),
                                                                     preferred_element_type=f32), (g, w)),
        "dw h.T @ g, float32": (lambda h, g: h.T @ g, (h, g)),
        "dw h.T @ g, bfloat16 plain": (lambda h, g: jnp.dot(h.astype(bf).T, g.astype(bf), preferred_element_type=f32), (h, g)),
        "dw physical h.T @ g, bfloat16": (lambda h, g: jnp.dot(_physical_transpose(h.astype(bf)), g.astype(bf),
                                                              preferred_element_type=f32), (h, g)),
        "dw physical h.T @ g, float32": (lambda h, g: _physical_transpose(h) @ g, (h, g)),
    }
    for name, (f, a) in forms.items():
        jf = jax.jit(f)
        upcast = "convert_convert_fusion" in jf.lower(*a).compile().as_text()
        print(f"{name:34s} {bench(jf, *a):7.3f} ms{'  (run in float32)' if upcast and 'bfloat16' in name else ''}")


def mlp_gradients():
    def mlp(p, x, dot):
        for i, (w, b) in enumerate(p):
            x = (jnp.dot(x, w) if i == len(p) - 1 else dot(x, w)) + b  # the output head stays float32
            if i < len(p) - 1:
                x = jax.nn.relu(x)
        return x

    k = jax.random.split(jax.random.key(0), 4)
    sizes = [98, 256, 256, 1]
    p = [(jax.random.normal(k[i], (a, b)) / np.sqrt(a), jnp.zeros(b)) for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:]))]
    for b in (256, 4096):
        x = jax.random.normal(k[3], (b, 98))
        g32 = jax.jit(jax.grad(lambda p, x: jnp.mean(mlp(p, x, jnp.dot) ** 2)))
        g16 = jax.jit(jax.grad(lambda p, x: jnp.mean(mlp(p, x, mixed_matmul) ** 2)))
        print(f"MLP gradient batch {b}: float32 {bench(g32, p, x):.3f} ms, mixed {bench(g16, p, x):.3f} ms")


if __name__ == "__main__":
    print(jax.devices())
    products()
    mlp_gradients()
