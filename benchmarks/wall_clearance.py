"""How close a trained policy passes the walls: the footprint-to-wall distance at every step.

Usage: python benchmarks/wall_clearance.py RUN_DIR_OR_POLICY [RUN ...] [--cars 8] [--steps 2000] [--json]

The deterministic policy drives `--cars` cars alone from rest (starts spread over the lap, as in
`gtsjax eval`), with the car it was trained with; the first 300 steps (the standing start) are
skipped. For each step: `info["wall_clearance"]` (m, footprint to the nearer wall at the step's
end; about 0 after a contact, which pushes the car back to the wall) and the contact flag rho_w. Prints the fraction
of car-steps in contact and within 0.1 / 0.25 / 0.5 m of a wall, and clearance percentiles: the
numbers behind the reward wall margin (docs/training.md, docs/results.md).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

SKIP = 300
NEAR_M = (0.1, 0.25, 0.5)


def stats(clearance: np.ndarray, rho_w: np.ndarray) -> dict:
    """clearance, rho_w: (T, C) arrays -> contact and near-wall fractions of the car-steps."""
    c = np.asarray(clearance, float).ravel()
    out = {"car_steps": int(c.size), "contact_frac": round(float(np.mean(np.asarray(rho_w) > 0)), 5)}
    for m in NEAR_M:
        out[f"within_{m}m_frac"] = round(float(np.mean(c < m)), 5)
    out["clearance_pct_m"] = {str(q): round(float(np.percentile(c, q)), 3) for q in (0.1, 1, 5, 50)}
    return out


def rollout(policy, track_name="expressway", cars=8, steps=2000, seed=7):
    """(clearance, rho_w), each (steps - SKIP, cars)."""
    from gtsjax.evaluation import policy_trace

    _, (clear, rho) = policy_trace(policy, lambda track, st, info: (info["wall_clearance"], info["rho_w"]),
                                   track_name, cars, steps, seed)
    return clear[SKIP:], rho[SKIP:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--cars", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = {}
    for r in a.runs:
        res[r] = stats(*rollout(r, cars=a.cars, steps=a.steps))
        if not a.json:
            s = res[r]
            print(f"{r}: contact {100 * s['contact_frac']:.2f} % of car-steps; within 0.1 / 0.25 / 0.5 m: "
                  f"{100 * s['within_0.1m_frac']:.2f} / {100 * s['within_0.25m_frac']:.2f} / "
                  f"{100 * s['within_0.5m_frac']:.2f} %; clearance percentiles {s['clearance_pct_m']}")
    if a.json:
        print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
