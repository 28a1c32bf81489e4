"""Fuzz the simulator: random, extreme and non-finite actions; the state must stay finite."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from gtsjax.env import Env

_SPECIALS = jnp.array([jnp.nan, jnp.inf, -jnp.inf, 1e30, -1e30, 0.0, 1.0, -1.0], jnp.float32)


def _actions(key, shape):
    """Mix of uniform in-range, huge, and NaN/inf values."""
    k1, k2, k3 = jax.random.split(key, 3)
    uni = jax.random.uniform(k1, shape, minval=-2.0, maxval=2.0)
    special = _SPECIALS[jax.random.randint(k2, shape, 0, _SPECIALS.shape[0])]
    return jnp.where(jax.random.uniform(k3, shape) < 0.2, special, uni)


def fuzz(track, car_steps: float = 1e6, n_egos: int = 256, n_opp: int = 1, chunk: int = 100,
         seed: int = 0) -> dict:
    env = Env.for_track(track, n_sims=1, n_egos=n_egos, n_opponents=n_opp)
    params = env.default_params(track, scenario="stage2" if n_opp else "stage1", max_steps=300)
    state, _ = jax.jit(env.reset)(jax.random.key(seed), params)

    def body(state, key):
        k_a, k_s = jax.random.split(key)
        state, obs, rew, *_rest, info = env.step(k_s, state, _actions(k_a, (env.n_groups, 2)), params)
        leaves = jax.tree_util.tree_leaves(state)
        ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves
                                if jnp.issubdtype(x.dtype, jnp.floating) and x is not state.best_lap
                                and x is not state.last_lap]))
        ok = ok & jnp.all(jnp.isfinite(obs)) & jnp.all(jnp.isfinite(rew))
        neg = jnp.any(state.car.vx < 0)
        return state, (ok, neg, info["n_nonfinite_actions"])

    @jax.jit
    def run(state, key):
        return jax.lax.scan(body, state, jax.random.split(key, chunk))

    steps_per_chunk = chunk * env.n_groups * env.n_cars
    n_chunks = max(1, int(-(-car_steps // steps_per_chunk)))
    all_ok, any_neg, n_bad = True, False, 0
    t0 = time.perf_counter()
    for i in range(n_chunks):
        state, (ok, neg, bad) = run(state, jax.random.fold_in(jax.random.key(seed + 1), i))
        all_ok &= bool(jnp.all(ok))
        any_neg |= bool(jnp.any(neg))
        n_bad += int(jnp.sum(bad))
    return {"car_steps": n_chunks * steps_per_chunk, "all_finite": all_ok,
            "negative_speed_seen": any_neg, "nonfinite_actions_replaced": n_bad,
            "seconds": round(time.perf_counter() - t0, 1)}
