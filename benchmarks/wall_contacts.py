"""Where a trained policy touches the walls: every contact step of a time trial, grouped by corner.

Usage: python benchmarks/wall_contacts.py RUN_DIR_OR_POLICY [--cars 8] [--steps 2000] [--json]

The deterministic policy drives `--cars` cars alone from rest (starts spread over the lap, as in
`gtsjax eval`); the first 300 steps (the standing start) are skipped. A contact step is a 0.1 s
step with any wall contact in its substeps (rho_w = 1, the flag Eq. (1) penalises). Consecutive
contact steps of one car form one contact; contacts are grouped by where on the lap they happen
(within 60 m). For each place: the wall (inner or outer of the bend, from the sign of the lateral
offset against the curvature), the speed, the bend radius, and the lateral acceleration
the car's path held during the contact (median of the per-contact peaks; above what the tyres
give in steady cornering, the wall carries part of the load).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from gtsjax.evaluation import policy_trace
from gtsjax.track import geometry as geo

SKIP = 300


def contact_steps(policy, track_name="expressway", cars=8, steps=2000, seed=7):
    def collect(track, st, info):
        _, d, _ = geo.project(track, st.car.pos[:, 0], st.idx[:, 0], window=2)
        return st.s[:, 0], d, info["rho_w"], info["speed"], st.car.world_velocity()[:, 0]

    track, (s, d, rho, v, vel) = policy_trace(policy, collect, track_name, cars, steps, seed)
    kappa = np.interp(s, np.asarray(track.s), np.asarray(track.kappa))
    # Lateral acceleration of the car's path (tyres and wall together): the central difference of
    # the world velocity, across the direction of travel.
    acc = np.gradient(vel, 0.1, axis=0)
    a_lat = np.abs(vel[..., 0] * acc[..., 1] - vel[..., 1] * acc[..., 0]) / np.maximum(v, 1.0)
    sl = slice(SKIP, None)
    return track, s[sl], d[sl], rho[sl] > 0, v[sl], kappa[sl], a_lat[sl]


def places(track, s, d, hit, v, kappa, a_lat, gap_m=60.0):
    """Contacts grouped by lap position: list of dicts sorted by s."""
    rows = []
    for c in range(hit.shape[1]):
        k = 0
        while k < hit.shape[0]:
            if hit[k, c]:
                e = k
                while e + 1 < hit.shape[0] and hit[e + 1, c]:
                    e += 1
                sl = slice(k, e + 1)
                outer = np.sign(d[sl, c]) != np.sign(kappa[sl, c])
                rows.append({"s": float(s[k, c]), "steps": e - k + 1, "outer": bool(outer.mean() > 0.5),
                             "left": bool(np.mean(d[sl, c] > 0) > 0.5),
                             "v": float(v[sl, c].mean()), "kappa": float(np.abs(kappa[sl, c]).max()),
                             "a_lat": float(a_lat[sl, c].max())})
                k = e + 1
            else:
                k += 1
    rows.sort(key=lambda r: r["s"])
    groups: list[list[dict]] = []
    for r in rows:
        if groups and r["s"] - groups[-1][-1]["s"] < gap_m:
            groups[-1].append(r)
        else:
            groups.append([r])
    out = []
    for g in groups:
        v = np.array([r["v"] for r in g])
        kap = max(r["kappa"] for r in g)
        out.append({
            "s_m": round(g[0]["s"], 1), "contacts": len(g), "steps": int(sum(r["steps"] for r in g)),
            # Inner / outer of the bend; on a straight, the side.
            "wall": (("outer" if np.mean([r["outer"] for r in g]) > 0.5 else "inner") if kap > 1e-4
                     else ("left" if np.mean([r["left"] for r in g]) > 0.5 else "right")),
            "speed_kmh": round(3.6 * float(np.median(v)), 1),
            "radius_m": round(1.0 / kap, 1) if kap > 1e-4 else None,  # None: a straight
            "lat_acc_g": round(float(np.median([r["a_lat"] for r in g])) / 9.81, 2),
        })
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="a run folder or a .safetensors policy file")
    ap.add_argument("--track", default="expressway")
    ap.add_argument("--cars", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    track, s, d, hit, v, kappa, a_lat = contact_steps(a.policy, a.track, a.cars, a.steps)
    res = {"car_steps": int(hit.size), "contact_steps": int(hit.sum()),
           "laps_driven": round(float(v.sum() * 0.1 / float(track.length)), 2),
           "places": places(track, s, d, hit, v, kappa, a_lat)}
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{res['contact_steps']} contact steps in {res['car_steps']} car-steps "
          f"(~{res['laps_driven']} laps driven in all)")
    print(f"{'s (m)':>8} {'contacts':>8} {'steps':>6} {'wall':>6} {'km/h':>7} {'R (m)':>8} {'a_lat (g)':>9}")
    for p in res["places"]:
        r = "straight" if p["radius_m"] is None else f"{p['radius_m']:.1f}"
        print(f"{p['s_m']:8.1f} {p['contacts']:8d} {p['steps']:6d} {p['wall']:>6} {p['speed_kmh']:7.1f} "
              f"{r:>8} {p['lat_acc_g']:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
