"""Where a float32 SAC update's time goes beyond the products, and XLA CPU options not tried before
(docs/benchmarks.md, session 15).

    python benchmarks/experiments/sac_update_phases.py [B] [phases|options]

Prints one JSON object: updates/s of each variant (one update per jitted call, the state donated,
alternating windows: `gtsjax.bench.interleaved_rates`) and each rate over `adam`'s (the update as
`gtsjax bench sac` runs it).
  phases:  adam   the update as it is (Adam on actor, critics and temperature, Polyak targets);
           sgd    the same gradients applied as plain SGD steps (no moments), Polyak kept;
           grads  the gradients computed and reduced into one scalar, no optimiser, no Polyak:
                  adam - grads is what the whole optimiser phase costs; no restructuring of
                  it (one flat Adam, fewer leaves) can gain more.
  options: the update compiled with one XLA CPU option for this program alone
           (`jax.jit(compiler_options=)`): vector width 512 (XLA prefers 256 on this CPU),
           parallel codegen split 2 and 4, the fusion emitters off.
"""

import json
import sys

import jax
import jax.numpy as jnp
import optax

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench, sac

B = int(sys.argv[1]) if len(sys.argv) > 1 else 256
WHAT = sys.argv[2] if len(sys.argv) > 2 else "phases"
SECONDS, REPEATS = 4.0, 7
OPTIONS = {
    "vector_width_512": {"xla_cpu_prefer_vector_width": 512},
    "codegen_split_2": {"xla_cpu_parallel_codegen_split_count": 2},
    "codegen_split_4": {"xla_cpu_parallel_codegen_split_count": 4},
    "fusion_emitters_off": {"xla_cpu_use_fusion_emitters": False},
}


def _sgd_apply(state, grads, config):
    g_a, g_c, g_al = grads
    step = lambda p, g: jax.tree.map(lambda x, y: x - config.lr * y, p, g)  # noqa: E731
    critic = step(state.critic_params, g_c)
    return state.replace(actor_params=step(state.actor_params, g_a), critic_params=critic,
                         target_critic_params=optax.incremental_update(critic, state.target_critic_params,
                                                                       config.tau),
                         log_alpha=state.log_alpha - config.lr * g_al, step=state.step + 1)


def _grads_only(state, grads, config):
    # The guard's finiteness check already reads every gradient; the scalar below also feeds them
    # into the new state, so XLA cannot drop any of the backward pass.
    s = sum(jnp.sum(g) for g in jax.tree.leaves(grads))
    return state.replace(log_alpha=state.log_alpha + 1e-30 * s, step=state.step + 1)


def _step(apply=None, options=None):
    """(step, carry) of one update per call, traced now with `apply` in place of sac._apply_gradients."""
    cfg = sac.SACConfig(hidden=bench.HIDDEN, batch_size=B)
    state = sac.sac_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
    batch = bench._random_batch(jax.random.key(1), B)
    original = sac._apply_gradients
    if apply is not None:
        sac._apply_gradients = apply
    try:
        step, carry = bench._stepper(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[0], state,
                                     jax.random.key(2), 1, compiler_options=options)
        for _ in range(2):  # compile under the patch (a second call would retrace if the avals moved)
            carry = jax.block_until_ready(step(carry))
    finally:
        sac._apply_gradients = original
    # The patch took effect: only Adam writes its moments (they start at zero).
    moments = sum(float(jnp.sum(jnp.abs(x))) for x in jax.tree.leaves(carry[1].critic_opt_state))
    if (moments > 0) != (apply is None):
        raise SystemExit(f"sac_update_phases.py: Adam moments {moments} after two updates with "
                         f"{'the default' if apply is None else apply.__name__} optimiser step")
    return step, carry


def main():
    steps = {"adam": _step()}
    if WHAT == "phases":
        steps.update(sgd=_step(_sgd_apply), grads=_step(_grads_only))
    elif WHAT == "options":
        steps.update({name: _step(options=o) for name, o in OPTIONS.items()})
    else:
        raise SystemExit(f"sac_update_phases.py: unknown variant set {WHAT!r} (expected phases or options)")
    rates = interleaved_rates(steps, SECONDS, REPEATS)
    out = {"what": WHAT, "batch": B, "devices": str(jax.devices())}
    out.update({k: round(v, 2) for k, v in rates.items()})
    out.update({f"{k}_over_adam": round(v / rates["adam"], 3) for k, v in rates.items() if k != "adam"})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
