"""Two ways to run the same float32 SAC update at batch 256 on other kernels (docs/benchmarks.md, session 14).

    PYTHONPATH=<brax site> MUJOCO_GL=disable python benchmarks/experiments/sac_codegen_256.py [B]

Prints one JSON object of updates/s (one update per jitted call, alternating windows,
`gtsjax.bench.interleaved_rates`) and each rate over brax's default:
  ours, brax:                 as `gtsjax bench sac` compiles them;
  ours_ynn_off, brax_ynn_off: that program alone compiled with
      `--xla_cpu_experimental_ynn_fusion_type=` (no YNNPACK dot fusions, so XLA CPU runs every
      product with its Eigen kernels; an isolated chain of 256 x 256 x 256 products ran 1.6-1.8x
      faster on this host, ad-hoc), passed as `jax.jit(compiler_options=)`, not process-wide;
  ours_feature_major:         the networks' activations kept as (features, B) between one
      transpose of the input and one of the output (products `w^T h`, which XLA CPU also sends
      to Eigen; the losses are unchanged, checked below).
`check` gives the three losses of one update from the same state and key, default against
feature-major (equal up to float rounding).
"""

import contextlib
import json
import sys

import jax
import jax.numpy as jnp

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench, sac
from gtsjax.rl import networks as nets

B = int(sys.argv[1]) if __name__ == "__main__" and len(sys.argv) > 1 else 256  # imported: set B
YNN_OFF = {"xla_cpu_experimental_ynn_fusion_type": ""}
SECONDS, REPEATS = 3.0, 7


def _lin(w, h_t):
    """w (in, out), h_t (in, B) -> (out, B)."""
    return jax.lax.dot_general(w, h_t, (((0,), (0,)), ((), ())))


def _mlp(layers, h_t, activate_last):
    for i, layer in enumerate(layers):
        h_t = _lin(layer["w"], h_t) + layer["b"][:, None]
        if i < len(layers) - 1 or activate_last:
            h_t = jax.nn.relu(h_t)
    return h_t


def _actor_apply(params, obs, matmul_dtype=None):
    h_t = _mlp(params["torso"]["layers"], nets._physical_transpose(obs), True)
    mean = (_lin(params["mean"]["w"], h_t) + params["mean"]["b"][:, None]).T
    log_std = (_lin(params["log_std"]["w"], h_t) + params["log_std"]["b"][:, None]).T
    return mean, jnp.clip(log_std, nets.LOG_STD_MIN, nets.LOG_STD_MAX)


def _critic_obs_features(params, obs, matmul_dtype=None):
    obs_t = nets._physical_transpose(obs)
    return [_lin(m["layers"][0]["w"][: obs.shape[-1]], obs_t) for m in params["members"]]


def _critic_apply_features(params, feats, action, matmul_dtype=None):
    out = []
    for m, f in zip(params["members"], feats):
        first = m["layers"][0]
        x = jax.nn.relu(f + _lin(first["w"][-action.shape[-1]:], action.T) + first["b"][:, None])
        out.append(_mlp(m["layers"][1:], x, False)[0])
    return jnp.stack(out)


FEATURE_MAJOR = {"actor_apply": _actor_apply, "critic_obs_features": _critic_obs_features,
                 "critic_apply_features": _critic_apply_features}


@contextlib.contextmanager
def patched(fns):
    old = {k: getattr(nets, k) for k in fns}
    for k, v in fns.items():
        setattr(nets, k, v)
    try:
        yield
    finally:
        for k, v in old.items():
            setattr(nets, k, v)


def ours(patch=None, opts=None):
    """((step, carry), losses), traced and compiled now (under `patch`, a {name: function} of
    `gtsjax.rl.networks`); `step.compiled` is the timed program (for its text)."""
    cfg = sac.SACConfig(batch_size=B)
    batch = bench._random_batch(jax.random.key(1), B)
    state = sac.sac_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
    with patched(patch or {}):
        # timed: the state alone, as `gtsjax bench sac` jits it; checked: the metrics too
        f = jax.jit(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[0], donate_argnums=1,
                    compiler_options=opts).lower(jax.random.key(2), state).compile()
        losses = jax.jit(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[1], compiler_options=opts)(
            jax.random.key(5), state)

    def step(carry):
        key, s = carry
        key, k = jax.random.split(key)
        return key, f(k, s)
    step.compiled = f
    return (step, (jax.random.key(2), state)), [float(losses[k]) for k in ("critic_loss", "actor_loss", "alpha_loss")]


def main():
    steps, check = {}, {}
    (steps["ours"], check["ours"]), (steps["ours_ynn_off"], _) = ours(), ours(opts=YNN_OFF)
    steps["ours_feature_major"], check["ours_feature_major"] = ours(patch=FEATURE_MAJOR)
    with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
        for name, opts in (("brax", None), ("brax_ynn_off", YNN_OFF)):
            update, state = bench._brax_sgd_step(B)
            steps[name] = bench._stepper(update, state, jax.random.PRNGKey(2), 1, opts)
    r = interleaved_rates(steps, SECONDS, REPEATS)
    print(json.dumps({"batch": B, "devices": str(jax.devices()),
                      "updates_per_s": {k: round(v, 2) for k, v in r.items()},
                      "ratio_vs_brax": {k: round(v / r["brax"], 3) for k, v in r.items()},
                      "check": check}, indent=1))


if __name__ == "__main__":
    main()
