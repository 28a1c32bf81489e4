"""Actor and critic networks in plain JAX: params are nested dicts of arrays, apply is param-driven.

Shapes: obs (..., obs_dim), actions (..., act_dim). The learner works in *policy units*: every
action component in [-1, 1]. `to_env_action` maps to env units with a scale vector; for the racing
env that is `GTS_ACTION_SCALE` = [pi/6 rad steering, 1.0 throttle/brake].

Params layout (all float32):
  mlp:          {"layers": [{"w": (in, out), "b": (out,)}, ...]}
  actor:        {"torso": mlp, "mean": {"w","b"}, "log_std": {"w","b"}}  (separate heads, so the
                exploration head can be re-initialised on its own between curriculum stages)
  det. actor:   {"torso": mlp, "out": {"w","b"}}                          (TD3)
  twin critic:  {"members": [mlp, mlp]}, one separate MLP per ensemble member (not stacked and
                vmapped: on XLA CPU a batched (vmapped) 4096 x 256 x 256 product measured ~30 %
                slower than two separate ones, and stacked weights need slicing copies).

Matrix products: every function the updates use takes `matmul_dtype`, None (or "float32") for float32
products, or "bfloat16" for mixed precision: the wide products (both sides >= `MIXED_MIN_WIDTH`:
the first and hidden layers) read bfloat16 copies of their operands and accumulate in float32,
forward and backward (`mixed_matmul`); parameters, optimiser states, biases, activations and the
narrow products (the action's share of the critics' first layer, the output heads) stay float32;
acting (`actor_act`, `det_actor_apply` in `td3_act`) is float32. On CPUs with AMX or AVX512-BF16
XLA CPU's YNNPACK kernels run these products several times faster (docs/benchmarks.md); the
cost is bfloat16's 8 significant bits in those products.
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
LOG2 = math.log(2.0)

#: [steer rad, throttle/brake] scale from policy units [-1, 1] to env units.
GTS_ACTION_SCALE = (math.pi / 6.0, 1.0)


def to_env_action(action: jax.Array, scale: Sequence[float] | jax.Array) -> jax.Array:
    """Policy units [-1, 1] -> env units: `action * scale` (scale broadcast over the last axis)."""
    return action * jnp.asarray(scale, action.dtype)


def to_policy_action(env_action: jax.Array, scale: Sequence[float] | jax.Array) -> jax.Array:
    """Env units -> policy units, clipped to [-1, 1]."""
    return jnp.clip(env_action / jnp.asarray(scale, env_action.dtype), -1.0, 1.0)


# ---------------------------------------------------------------------------------------------- MLP


def _uniform_like(key: jax.Array, spec):
    """One uniform(-1, 1) draw split over a pytree of shapes (one RNG kernel: fast to compile)."""
    leaves, treedef = jax.tree.flatten(spec, is_leaf=lambda x: isinstance(x, tuple))
    sizes = [math.prod(sh) for sh in leaves]
    flat = jax.random.uniform(key, (sum(sizes),), jnp.float32, -1.0, 1.0)
    out, o = [], 0
    for sh, n in zip(leaves, sizes):
        out.append(flat[o : o + n].reshape(sh))
        o += n
    return jax.tree.unflatten(treedef, out)


def _dense_init(key: jax.Array, n_in: int, n_out: int, scale: float = 1.0) -> dict:
    # PyTorch-style default (uniform, bound 1/sqrt(fan_in)); `scale` shrinks output heads.
    u = _uniform_like(key, {"w": (n_in, n_out), "b": (n_out,)})
    bound = scale / math.sqrt(n_in)
    return {"w": u["w"] * bound, "b": u["b"] * bound}


def mlp_init(key: jax.Array, sizes: Sequence[int]) -> dict:
    """Dense layers for sizes = (in, h1, ..., out), PyTorch-style uniform(+-1/sqrt(fan_in)) init."""
    pairs = list(zip(sizes[:-1], sizes[1:]))
    u = _uniform_like(key, [{"w": (a, b), "b": (b,)} for a, b in pairs])
    return {"layers": [{"w": l["w"] / math.sqrt(a), "b": l["b"] / math.sqrt(a)} for l, (a, _) in zip(u, pairs)]}


#: The learner configs' `matmul_dtype` values (`matmul` also takes None for float32).
MATMUL_DTYPES = ("float32", "bfloat16")
#: Products narrower than this on either side stay float32 in mixed precision (they are cheap, and
#: the output heads set the Q values and action means the losses compare directly).
MIXED_MIN_WIDTH = 16


def check_matmul_dtype(owner: str, value) -> None:
    """ValueError naming `owner` (e.g. "SACConfig.matmul_dtype") unless value is in MATMUL_DTYPES."""
    if value not in MATMUL_DTYPES:
        raise ValueError(f"{owner} must be 'float32' or 'bfloat16', got {value!r}")


def _physical_transpose(x: jax.Array) -> jax.Array:
    """x (B, n) -> x.T (n, B) as a copy in memory.

    XLA folds a plain transpose into the product that reads it, and XLA CPU runs a bfloat16
    product whose left operand contracts its first axis in float32 off the fast kernels (~3x
    slower); a transpose of a 3-d view is not folded (observed with the pinned jax/jaxlib 0.10.2),
    so the product gets a row-major operand.
    """
    b, n = x.shape
    c = math.gcd(b, 16)  # rows per block of the view (an odd batch falls back to a plain transpose)
    return jnp.transpose(x.reshape(b // c, c, n), (2, 0, 1)).reshape(n, b)


def _bf16_dot(x: jax.Array, w: jax.Array) -> jax.Array:
    return jnp.dot(x, w, preferred_element_type=jnp.float32)


@jax.custom_vjp
def mixed_matmul(x: jax.Array, w: jax.Array) -> jax.Array:
    """x (..., n_in) @ w (n_in, n_out), both float32 -> (..., n_out) float32 from bfloat16 operands.

    Forward and both backward products (dx = g w^T, dw = x^T g) read bfloat16 copies and
    accumulate in float32, each in the operand layout XLA CPU's bfloat16 kernels take.
    """
    return _mixed_fwd(x, w)[0]


def _mixed_fwd(x, w):
    if not x.dtype == w.dtype == jnp.float32:  # the backward returns float32 cotangents
        raise TypeError(f"mixed_matmul takes float32 operands, got {x.dtype} and {w.dtype}")
    xb, wb = x.astype(jnp.bfloat16), w.astype(jnp.bfloat16)
    return _bf16_dot(xb, wb), (xb, wb)


def _mixed_bwd(res, g):
    xb, wb = res
    gb = g.astype(jnp.bfloat16)
    # dx = g @ w^T as a product contracting both last axes (the form the fast kernels take).
    dx = jax.lax.dot_general(gb, wb, (((gb.ndim - 1,), (1,)), ((), ())), preferred_element_type=jnp.float32)
    x2, g2 = xb.reshape(-1, xb.shape[-1]), gb.reshape(-1, gb.shape[-1])
    dw = _bf16_dot(_physical_transpose(x2), g2)
    return dx, dw


mixed_matmul.defvjp(_mixed_fwd, _mixed_bwd)


def matmul(x: jax.Array, w: jax.Array, matmul_dtype: str | None = None) -> jax.Array:
    """x (..., n_in) @ w (n_in, n_out): float32, or mixed precision (`mixed_matmul`) when
    matmul_dtype is "bfloat16" and both n_in and n_out are at least `MIXED_MIN_WIDTH`."""
    if matmul_dtype is not None:
        check_matmul_dtype("matmul_dtype", matmul_dtype)
    if (matmul_dtype == "bfloat16" and min(w.shape) >= MIXED_MIN_WIDTH
            and x.dtype == w.dtype == jnp.float32):
        return mixed_matmul(x, w)
    return x @ w


def mlp_apply(params: dict, x: jax.Array, activate_last: bool = False, matmul_dtype: str | None = None) -> jax.Array:
    """ReLU MLP; the last layer is linear unless `activate_last`."""
    layers = params["layers"]
    for i, layer in enumerate(layers):
        x = matmul(x, layer["w"], matmul_dtype) + layer["b"]
        if i < len(layers) - 1 or activate_last:
            x = jax.nn.relu(x)
    return x


def _dense(p: dict, x: jax.Array, matmul_dtype: str | None = None) -> jax.Array:
    return matmul(x, p["w"], matmul_dtype) + p["b"]


# -------------------------------------------------------------------------------------- SAC actor


def actor_init(key: jax.Array, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)) -> dict:
    kt, km, ks = jax.random.split(key, 3)
    return {
        "torso": mlp_init(kt, (obs_dim, *hidden)),
        "mean": _dense_init(km, hidden[-1], act_dim),
        "log_std": log_std_head_init(ks, hidden[-1], act_dim),
    }


def log_std_head_init(key: jax.Array, n_in: int, act_dim: int) -> dict:
    """The exploration head: small weights, zero bias (std = 1 at the start)."""
    p = _dense_init(key, n_in, act_dim, scale=0.1)
    return {"w": p["w"], "b": jnp.zeros((act_dim,), jnp.float32)}


def actor_apply(params: dict, obs: jax.Array, matmul_dtype: str | None = None) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh Gaussian (mean, log_std), log_std clipped to [LOG_STD_MIN, LOG_STD_MAX]."""
    h = mlp_apply(params["torso"], obs, activate_last=True, matmul_dtype=matmul_dtype)
    mean = _dense(params["mean"], h, matmul_dtype)
    log_std = jnp.clip(_dense(params["log_std"], h, matmul_dtype), LOG_STD_MIN, LOG_STD_MAX)
    return mean, log_std


def tanh_log_det_jacobian(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2) in the stable form 2 * (log 2 - u - softplus(-2u)); finite for any finite u."""
    return 2.0 * (LOG2 - u - jax.nn.softplus(-2.0 * u))


def gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Diagonal Gaussian log density of pre-tanh u, summed over the last axis."""
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


def squashed_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log pi(tanh(u)) for a tanh-squashed Gaussian, summed over the last axis."""
    return gaussian_log_prob(u, mean, log_std) - jnp.sum(tanh_log_det_jacobian(u), axis=-1)


def _reparameterised(key: jax.Array | None, params: dict, obs: jax.Array, matmul_dtype: str | None = None,
                     eps: jax.Array | None = None):
    """(eps, log_std, u = mean + std * eps), each (..., act_dim); eps drawn from key unless given."""
    mean, log_std = actor_apply(params, obs, matmul_dtype)
    if eps is None:
        eps = jax.random.normal(key, mean.shape, mean.dtype)
    return eps, log_std, mean + jnp.exp(log_std) * eps


def actor_sample(key: jax.Array | None, params: dict, obs: jax.Array, matmul_dtype: str | None = None,
                 eps: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample: (action in (-1, 1), log_prob). obs (..., obs_dim) -> (..., act_dim), (...).

    eps (..., act_dim): the standard normal draw to use (key is then ignored); by default it is
    `jax.random.normal(key, (..., act_dim))`, so passing that draw gives the same sample."""
    eps, log_std, u = _reparameterised(key, params, obs, matmul_dtype, eps)
    # Gaussian term written with eps directly (z == eps): cheaper and exact.
    logp = jnp.sum(-0.5 * eps * eps - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)
    logp = logp - jnp.sum(tanh_log_det_jacobian(u), axis=-1)
    return jnp.tanh(u), logp


def actor_sample_per_action(key: jax.Array | None, params: dict, obs: jax.Array, matmul_dtype: str | None = None,
                            eps: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """`actor_sample` with the log-probability of each action component: (..., act_dim) twice.

    The diagonal Gaussian and the element-wise tanh factorise over the components, so the last
    axis sums to `actor_sample`'s log_prob for the same key (up to rounding).
    """
    eps, log_std, u = _reparameterised(key, params, obs, matmul_dtype, eps)
    logp = -0.5 * eps * eps - log_std - 0.5 * math.log(2.0 * math.pi) - tanh_log_det_jacobian(u)
    return jnp.tanh(u), logp


def actor_act(key: jax.Array, params: dict, obs: jax.Array, deterministic) -> jax.Array:
    """Action in policy units: tanh(mean) if `deterministic` (bool or traced bool), else a sample."""
    mean, log_std = actor_apply(params, obs)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = jnp.where(deterministic, mean, mean + jnp.exp(log_std) * eps)
    return jnp.tanh(u)


# ------------------------------------------------------------------------------ deterministic actor


def det_actor_init(key: jax.Array, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)) -> dict:
    kt, ko = jax.random.split(key)
    return {"torso": mlp_init(kt, (obs_dim, *hidden)), "out": _dense_init(ko, hidden[-1], act_dim)}


def det_actor_apply(params: dict, obs: jax.Array, matmul_dtype: str | None = None) -> jax.Array:
    """Deterministic policy tanh(f(obs)) in policy units."""
    h = mlp_apply(params["torso"], obs, activate_last=True, matmul_dtype=matmul_dtype)
    return jnp.tanh(_dense(params["out"], h, matmul_dtype))


# ---------------------------------------------------------------------------------- twin critic


def critic_init(
    key: jax.Array, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256), n_critics: int = 2
) -> dict:
    """An ensemble of `n_critics` Q networks Q_j(s, a) = mlp_j(concat(s, a)), each (in, *hidden, 1)."""
    keys = jax.random.split(key, n_critics)
    return {"members": [mlp_init(k, (obs_dim + act_dim, *hidden, 1)) for k in keys]}


def critic_obs_features(params: dict, obs: jax.Array, matmul_dtype: str | None = None) -> list[jax.Array]:
    """Each member's first-layer product with the observation: obs (..., obs_dim) -> [(..., h1)] * n.

    SAC evaluates the same critics at (s, a) and at (s, pi(s)); computing this once serves both
    (`critic_apply_features`), which saves ~7 % of the FLOPs of a SAC update.
    """
    obs_dim = obs.shape[-1]
    return [matmul(obs, m["layers"][0]["w"][:obs_dim], matmul_dtype) for m in params["members"]]


def critic_apply_features(params: dict, obs_features: list[jax.Array], action: jax.Array,
                          matmul_dtype: str | None = None) -> jax.Array:
    """Q values from `critic_obs_features(params, obs)` and actions (..., act_dim) -> (n_critics, ...).

    Equal to `critic_apply(params, obs, action)` up to float rounding.
    """
    act_dim = action.shape[-1]
    out = []
    for m, f in zip(params["members"], obs_features):
        first, rest = m["layers"][0], m["layers"][1:]
        x = jax.nn.relu(f + matmul(action, first["w"][-act_dim:], matmul_dtype) + first["b"])
        out.append(mlp_apply({"layers": rest}, x, matmul_dtype=matmul_dtype)[..., 0])
    return jnp.stack(out)


def critic_apply(params: dict, obs: jax.Array, action: jax.Array, matmul_dtype: str | None = None) -> jax.Array:
    """Q values of every ensemble member: obs (..., obs_dim), action (..., act_dim) -> (n_critics, ...)."""
    return critic_apply_features(params, critic_obs_features(params, obs, matmul_dtype), action, matmul_dtype)
