"""The float32 SAC update at batch 256 without its narrowest products (docs/benchmarks.md, session 26).

    MUJOCO_GL=disable python benchmarks/experiments/sac_narrow_products_256.py [B]

Our compiled update runs more matrix products than brax's (`kernels` below counts them): it
computes each critic's first layer as the shared observation product plus a separate
K = act_dim = 2 product of the action (6 of them, each writing a B x 256 result that a loop fusion
reads back), and the actor's mean and log-std heads as two N = 2 products where brax has one
N = 4 head. The variants:
  action_fma  the action's share of each critic's first layer as act_dim broadcast multiply-adds
              inside the bias-plus-ReLU fusion (no K = 2 product forward; backward, XLA's
              reductions for the weight and action gradients);
  one_head    the two heads as one (256, 2 * act_dim) product of their weights side by side (the
              parameters stay two leaves, for the optimiser's two groups), split after;
  both        the two together.
Prints one JSON object: updates/s (one update per jitted call, as `gtsjax bench sac` makes them,
alternating windows, `gtsjax.bench.interleaved_rates`), each over brax's and over ours; the
kernels of each compiled program and its matrix products among them (`kernels`); and the three
losses of one update from the same state and key (equal to ours up to float rounding: the same
update; alpha_loss is 0 at the initial state, log alpha = 0, so the other two are the check).
"""

import contextlib
import json
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench
from gtsjax.rl import networks as nets

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sac_codegen_256 as cg  # noqa: E402  (its `ours` builds the update under a patch)
import sac_critical_path as cp  # noqa: E402  (its HLO parser)

SECONDS, REPEATS = 3.0, 9


def _critic_apply_features_fma(params, obs_features, action, matmul_dtype=None):
    act_dim = action.shape[-1]
    out = []
    for m, f in zip(params["members"], obs_features):
        first, rest = m["layers"][0], m["layers"][1:]
        w_a = first["w"][-act_dim:]
        z = f + first["b"]
        for i in range(act_dim):  # act_dim is 2: a multiply-add per action component
            z = z + action[..., i:i + 1] * w_a[i]
        out.append(nets.mlp_apply({"layers": rest}, jax.nn.relu(z), matmul_dtype=matmul_dtype)[..., 0])
    return jnp.stack(out)


def _actor_apply_one_head(params, obs, matmul_dtype=None):
    h = nets.mlp_apply(params["torso"], obs, activate_last=True, matmul_dtype=matmul_dtype)
    w = jnp.concatenate([params["mean"]["w"], params["log_std"]["w"]], axis=1)
    b = jnp.concatenate([params["mean"]["b"], params["log_std"]["b"]])
    y = nets.matmul(h, w, matmul_dtype) + b
    a = params["mean"]["w"].shape[1]
    return y[..., :a], jnp.clip(y[..., a:], nets.LOG_STD_MIN, nets.LOG_STD_MAX)


VARIANTS = {
    "action_fma": {"critic_apply_features": _critic_apply_features_fma},
    "one_head": {"actor_apply": _actor_apply_one_head},
    "both": {"critic_apply_features": _critic_apply_features_fma, "actor_apply": _actor_apply_one_head},
}


SKIP = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}


def kernels(text: str) -> dict:
    """{kernels, ynn_products, eigen_products} of a compiled program's text: the instructions that
    run as kernels in its entry computation and in every computation its conditionals, loops and
    calls hold (a loop body's once; both branches of a conditional, though a call runs one), and
    of those the YNNPACK product fusions and the plain dots (XLA CPU runs those with Eigen)."""
    entry, comps = cp.computations(text)
    run, todo, seen = [], [entry], set()
    while todo:
        c = todo.pop()
        if c in seen:
            continue
        seen.add(c)
        for name, op, _, called in comps[c]:
            if op in cp.CONTAINERS:
                todo += called
            elif op not in SKIP:
                run.append((name, op))
    ynn = set(re.findall(r'%([\w.\-]+) = [^\n]*? fusion\([^\n]*"kind":"__ynn_fusion"', text))
    return {"kernels": len(run), "ynn_products": sum(op == "fusion" and n in ynn for n, op in run),
            "eigen_products": sum(op == "dot" for _, op in run)}


def main():
    if len(sys.argv) > 2:
        raise SystemExit(f"sac_narrow_products_256.py: expected at most one argument (the batch), got {sys.argv[1:]}")
    if len(sys.argv) > 1:
        if not sys.argv[1].isdigit() or int(sys.argv[1]) < 1:
            raise SystemExit(f"sac_narrow_products_256.py: batch {sys.argv[1]!r}: expected a positive integer")
        cg.B = int(sys.argv[1])
    steps, losses, count = {}, {}, {}
    steps["ours"], losses["ours"] = cg.ours()
    for name, patch in VARIANTS.items():
        steps[name], losses[name] = cg.ours(patch=patch)
    assert nets.actor_apply is not _actor_apply_one_head and nets.critic_apply_features is not _critic_apply_features_fma
    for name, (step, _) in steps.items():
        count[name] = kernels(step.compiled.as_text())
    with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
        update, state = bench._brax_sgd_step(cg.B)
        steps["brax"] = bench._stepper(update, state, jax.random.PRNGKey(2), 1, None)
        count["brax"] = kernels(jax.jit(update, donate_argnums=1).lower(jax.random.PRNGKey(2), state)
                                .compile().as_text())
    r = interleaved_rates(steps, SECONDS, REPEATS)
    print(json.dumps({
        "batch": cg.B, "devices": str(jax.devices()),
        "rates": {k: [round(v, 2), round(v / r["brax"], 3), round(v / r["ours"], 3)] for k, v in r.items()},
        "kernels": count, "losses": losses}, indent=1))


if __name__ == "__main__":
    main()
