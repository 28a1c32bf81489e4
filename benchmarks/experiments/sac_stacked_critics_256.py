"""The twin critics stacked (one batched product per layer) against ours as two separate networks,
float32, one update per jitted call (docs/benchmarks.md, session 29).

    MUJOCO_GL=disable python benchmarks/experiments/sac_stacked_critics_256.py [B]

Session 4 measured the stacked ensemble slower on a Xeon and split the critics into two networks;
on the Zen 3 hosts of sessions 24-29 Eigen's products run about as fast as YNNPACK's (session 24's
`ynn_off`: 0.985), so the batched products were timed again. Variants, in alternating windows
(`gtsjax.bench.interleaved_windows`) beside ours and brax's update:
  stacked:       every critic layer as one `einsum` over the stacked members' weights (n, in, out);
  stacked_wide:  the same, but the observation's share of the first layer as one (B, 96) x (96, n*h)
                 product, reshaped and transposed to (n, B, h).
The stacked state is ours with each {"members": [...]} stacked leaf by leaf (parameters, targets and
Adam moments), so both start from the same numbers; `check` gives the three losses of one update from
the same state and key (equal up to float rounding). Prints one JSON object.
"""

import contextlib
import json
import statistics
import sys

import jax
import jax.numpy as jnp

from gtsjax.bench import interleaved_windows, window_ratios
from gtsjax.rl import bench, sac

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import sac_codegen_256 as cg  # noqa: E402  (its `patched` swaps functions of gtsjax.rl.networks)

SECONDS, REPEATS = 3.0, 7


def stack_members(tree):
    """Every {"members": [mlp, ...]} in `tree` as {"stacked": mlp with each leaf stacked (n, ...)}."""
    def is_ensemble(x):
        return isinstance(x, dict) and "members" in x

    def conv(x):
        return {"stacked": jax.tree.map(lambda *a: jnp.stack(a), *x["members"])} if is_ensemble(x) else x
    return jax.tree.map(conv, tree, is_leaf=is_ensemble)


def _features(params, obs, matmul_dtype=None):
    w = params["stacked"]["layers"][0]["w"]
    return jnp.einsum("bi,nij->nbj", obs, w[:, : obs.shape[-1]])


def _features_wide(params, obs, matmul_dtype=None):
    w = params["stacked"]["layers"][0]["w"][:, : obs.shape[-1]]  # (n, in, h)
    n, i, h = w.shape
    wide = obs @ jnp.transpose(w, (1, 0, 2)).reshape(i, n * h)
    return jnp.transpose(wide.reshape(obs.shape[0], n, h), (1, 0, 2))


def _apply_features(params, feats, action, matmul_dtype=None):
    layers = params["stacked"]["layers"]
    a = action.shape[-1]
    x = jax.nn.relu(feats + jnp.einsum("bi,nij->nbj", action, layers[0]["w"][:, -a:]) + layers[0]["b"][:, None])
    for i, layer in enumerate(layers[1:]):
        x = jnp.einsum("nbi,nij->nbj", x, layer["w"]) + layer["b"][:, None]
        if i < len(layers) - 2:
            x = jax.nn.relu(x)
    return x[..., 0]


VARIANTS = {
    "stacked": {"critic_obs_features": _features, "critic_apply_features": _apply_features},
    "stacked_wide": {"critic_obs_features": _features_wide, "critic_apply_features": _apply_features},
}


def ours(b, patch=None):
    """((step, carry), losses) of our update at batch b, the critics stacked when `patch` is given."""
    cfg = sac.SACConfig(batch_size=b)
    batch = bench._random_batch(jax.random.key(1), b)
    state = sac.sac_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
    if patch:
        state = stack_members(state)
    with cg.patched(patch or {}):
        f = jax.jit(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[0], donate_argnums=1).lower(
            jax.random.key(2), state).compile()
        m = jax.jit(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[1])(jax.random.key(5), state)

    def step(carry):
        key, s = carry
        key, k = jax.random.split(key)
        return key, f(k, s)
    return (step, (jax.random.key(2), state)), [float(m[k]) for k in ("critic_loss", "actor_loss", "alpha_loss")]


def main():
    b = int(sys.argv[1]) if len(sys.argv) > 1 else 256
    if b < 1:
        raise SystemExit(f"sac_stacked_critics_256.py: batch {b}: expected a positive integer")
    steps, check = {}, {}
    steps["ours"], check["ours"] = ours(b)
    for name, patch in VARIANTS.items():
        steps[name], check[name] = ours(b, patch)
    with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
        update, state = bench._brax_sgd_step(b)
        steps["brax"] = bench._stepper(update, state, jax.random.PRNGKey(2), 1)
    w = interleaved_windows(steps, SECONDS, REPEATS)
    r = {k: statistics.median(v) for k, v in w.items()}
    print(json.dumps({"batch": b, "devices": str(jax.devices()),
                      "updates_per_s": {k: round(v, 2) for k, v in r.items()},
                      "ratio_vs_brax": {k: round(v / r["brax"], 3) for k, v in r.items()},
                      "ratio_vs_ours": {k: round(v / r["ours"], 3) for k, v in r.items()},
                      "windows_vs_ours": {k: window_ratios(w[k], w["ours"]) for k in w if k != "ours"},
                      "check": check}, indent=1))


if __name__ == "__main__":
    main()
