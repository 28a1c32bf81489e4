"""A/B: the SAC update with the actor's two Adam groups (optax.multi_transform, session 20) against
one optax.adam over the whole actor (before), same process, alternating windows.

    python benchmarks/experiments/actor_adam_groups_ab.py [--batches 256 4096] [--seconds 12] [--repeats 7]

Prints JSON: per batch, updates/s of each and the ratio groups / one (median, and [min, median,
max] within rounds). The one-group variant is traced with `sac._optimizers` patched to return the
old optimiser; everything else is the library's update.
"""

import argparse
import contextlib
import json
import statistics

import jax
import optax

from gtsjax.bench import interleaved_windows, window_ratios
from gtsjax.rl import bench, sac


@contextlib.contextmanager
def one_group():
    orig = sac._optimizers

    def old(config):
        _, c, al = orig(config)
        return optax.adam(config.lr), c, al

    sac._optimizers = old
    try:
        yield
    finally:
        sac._optimizers = orig


def step_for(b, legacy):
    cfg = sac.SACConfig(hidden=bench.HIDDEN, batch_size=b)
    ctx = one_group if legacy else contextlib.nullcontext
    state = sac.sac_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
    if legacy:  # (sac_init is jitted per config: its cache would hand back the two-group state)
        state = state.replace(actor_opt_state=sac.legacy_actor_opt_state(state.actor_params, cfg))
    batch = bench._random_batch(jax.random.key(1), b)

    def update(k, s):
        with ctx():  # active while jit traces this function
            return sac.sac_update_unjitted(k, s, batch, cfg)[0]

    return bench._stepper(update, state, jax.random.key(2), 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 4096])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    out = []
    for b in a.batches:
        w = interleaved_windows({"groups": step_for(b, False), "one": step_for(b, True)}, a.seconds, a.repeats)
        g, o = statistics.median(w["groups"]), statistics.median(w["one"])
        out.append({"batch": b, "two_groups_updates_per_s": round(g, 2), "one_group_updates_per_s": round(o, 2),
                    "ratio": round(g / o, 3), "ratio_windows": window_ratios(w["groups"], w["one"])})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
