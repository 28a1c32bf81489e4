"""How much exploration noise a trained SAC policy puts on each action, on the states it visits.

Usage: python benchmarks/policy_noise.py RUN_DIR_OR_POLICY [...] [--cars 8] [--steps 1200] [--json]

The deterministic policy drives `--cars` cars alone on expressway (the first 300 steps, the
standing start, are skipped); on every visited state the actor's pre-tanh Gaussian (mean,
std) is read. Printed per action (steering, throttle/brake): the median std, the median |mean|,
how often tanh(mean) is saturated (|.| > 0.99), and the median -log(1 - tanh(mean)^2), the
entropy the tanh squash takes away from that action. With one summed target (SAC's usual),
the temperature holds the *sum* over actions of the squashed entropy at its target, so a
saturated throttle leaves the rest of the budget to the steering (docs/results.md); with one
target per action (`--target-entropy=H_S,H_T`) each action is held at its own.
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import numpy as np

from gtsjax.env import Env
from gtsjax.rl import networks as nets
from gtsjax.rl.policy import load_policy
from gtsjax.rl.train import trained_substeps, trained_vehicle
from gtsjax.sensors.observation import OBS_DIM
from gtsjax.track import get_track

ACTIONS = ("steer", "throttle")
SKIP = 300


def stats(mean: np.ndarray, std: np.ndarray) -> list[dict]:
    """Per action column of mean, std (N, A): the summary described in the module docstring."""
    squash = -np.asarray(nets.tanh_log_det_jacobian(mean))
    return [{"action": ACTIONS[i] if i < len(ACTIONS) else str(i),
             "median_std": round(float(np.median(std[:, i])), 4),
             "median_abs_mean": round(float(np.median(np.abs(mean[:, i]))), 3),
             "saturated_frac": round(float(np.mean(np.abs(np.tanh(mean[:, i])) > 0.99)), 3),
             "median_squash_nats": round(float(np.median(squash[:, i])), 2)}
            for i in range(mean.shape[1])]


def visited_states(policy, cars=8, steps=1200, seed=3):
    apply, pp, meta = load_policy(policy)
    if meta["algo"] != "sac":
        raise SystemExit(f"{policy}: a {meta['algo']} policy has no exploration noise to measure")
    track = get_track("expressway")
    env = Env.for_track(track, n_sims=1, n_egos=cars, n_opponents=0, substeps=trained_substeps(meta))
    params = env.default_params(track, vehicle=trained_vehicle(meta))  # the car it was trained with

    @jax.jit
    def run(key):
        st, obs = env.reset(key, params)

        def body(c, k):
            st, obs = c
            st, nxt, *_ = env.step(k, st, apply(pp, obs), params)
            return (st, nxt), obs

        return jax.lax.scan(body, (st, obs), jax.random.split(key, steps))[1]

    obs = run(jax.random.key(seed))[SKIP:].reshape(-1, OBS_DIM)
    mean, log_std = nets.actor_apply(pp["actor"], pp["norm"](obs))
    return np.asarray(mean), np.exp(np.asarray(log_std))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="run folders or .safetensors policy files")
    ap.add_argument("--cars", type=int, default=8)
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = {p: stats(*visited_states(p, a.cars, a.steps)) for p in a.policies}
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    for p, rows in out.items():
        for r in rows:
            print(f"{p} {r['action']:>8}: std {r['median_std']:.4f}  |mean| {r['median_abs_mean']:.3f}  "
                  f"saturated {r['saturated_frac']:.3f}  squash {r['median_squash_nats']:.2f} nats")
    return 0


if __name__ == "__main__":
    sys.exit(main())
