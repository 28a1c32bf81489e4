"""Convergence of the physics in the substep count: how far 20, 10, 8, 5 and 4 substeps per
0.1 s step are from 40 (2.5 ms, the reference), and whether the explicit substep is stable.

    python benchmarks/experiments/substeps_convergence.py [N ...]   # default 40 20 10 8 5 4

For each N: the built-in AI's flying laps of `expressway` (`drive_laps`, 3 laps) and, on its
first flying lap, its path and speed against the reference's at the same arc length (largest
|difference| of the lateral offset d(s) and of the speed); the car's published-figure checks at
dt = 0.1 s / N; the spectral radius of one substep's Jacobian in (v_y, r) on a straight at 2-70
m/s (< 1: the lateral/yaw modes decay; a negative eigenvalue, flagged, alternates sign from one
substep to the next). Prints one JSON object.
"""

import json
import sys

import numpy as np

from gtsjax.env.world import DT
from gtsjax.opponents import default_driver_params
from gtsjax.opponents.ai import drive_laps
from gtsjax.track import get_track
from gtsjax.vehicle.figures import lateral_modes, published_figures


def lateral_modes_summary(dt: float) -> dict:
    rows = [dict(r, spectral_radius=round(r["spectral_radius"], 3)) for r in lateral_modes(dt)]
    return {"max_spectral_radius": max(r["spectral_radius"] for r in rows), "per_speed": rows}


def first_lap_profile(out: dict, grid: np.ndarray):
    tr = out["trace"]
    on = np.flatnonzero(tr["laps"][:, 0] == 1)  # steps of the first flying lap

    def car0(a):
        return a[on, 0] if a.ndim == 2 else a[on]

    s = car0(tr["s"])
    order = np.argsort(s)
    return np.interp(grid, s[order], car0(tr["d"])[order]), np.interp(grid, s[order], car0(tr["speed"])[order])


def main(subs):
    track = get_track("expressway")
    grid = np.linspace(20.0, float(track.length) - 20.0, 2000)
    out, ref = {}, None
    for sub in subs:
        r = drive_laps(track, default_driver_params(track), laps=3, trace=True, substeps=sub)
        d, v = first_lap_profile(r, grid)
        row = {"ai": r["cars"][0], "figures": published_figures(dt=DT / sub),
               "lateral_modes": lateral_modes_summary(DT / sub)}
        if ref is None:
            ref = (d, v, r["cars"][0]["lap_times_s"])
        else:
            row["vs_reference"] = {
                "substeps": subs[0],
                "max_abs_d_m": round(float(np.max(np.abs(d - ref[0]))), 3),
                "max_abs_speed_kmh": round(float(np.max(np.abs(v - ref[1])) * 3.6), 2),
                "lap_time_diff_s": [round(a - b, 3) for a, b in zip(r["cars"][0]["lap_times_s"], ref[2])]}
        out[f"substeps_{sub}"] = row
        print(f"substeps {sub}: laps {row['ai']['lap_times_s']} {row.get('vs_reference', '')} "
              f"rho {row['lateral_modes']['max_spectral_radius']}", file=sys.stderr, flush=True)
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [40, 20, 10, 8, 5, 4])
