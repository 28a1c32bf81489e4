"""Where a trained policy loses time against the built-in AI: speed and line, bin by bin of the lap.

Usage: python benchmarks/speed_gap.py RUN_DIR_OR_POLICY [--bins 40] [--cars 4] [--steps 2000] [--json]

The deterministic policy drives `--cars` cars alone from rest (as in `gtsjax eval`, the car and
physics substeps it was trained with; the first 300 steps, the standing start, skipped); the AI
drives its first 2 flying laps at its default pace in the same car (`gtsjax.opponents.drive_laps`). The lap
is cut into `--bins` equal stretches of the centre line; in each, the median speed of each driver
over every 0.1 s step spent there, the time that stretch takes at that speed (length / speed),
the median |lateral offset| from the centre line, and the bend's tightest radius. Prints the
stretches where the policy loses the most time, and the totals (an estimate of the lap from the
stretches' medians, not a timed lap).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

SKIP = 300


def binned(s, v, d, length: float, bins: int):
    """s, v, d: matching arrays (any shape) of positions (m), speeds (m/s) and lateral offsets
    (m) -> (median speed (bins,), median |d| (bins,), samples (bins,)); NaN where no sample."""
    s, v, d = (np.asarray(a, float).ravel() for a in (s, v, d))
    k = np.clip((np.mod(s, length) / length * bins).astype(int), 0, bins - 1)
    speed, off, n = np.full(bins, np.nan), np.full(bins, np.nan), np.bincount(k, minlength=bins)
    for b in np.flatnonzero(n):
        speed[b] = np.median(v[k == b])
        off[b] = np.median(np.abs(d[k == b]))
    return speed, off, n


def gap_table(track, pol, ai, bins: int) -> dict:
    """pol, ai: (s, v, d) arrays of the policy and the AI -> per-stretch rows and the totals."""
    length = float(track.length)
    pv, pd, pn = binned(*pol, length, bins)
    av, ad, an = binned(*ai, length, bins)
    seg = length / bins
    kappa = np.abs(np.asarray(track.kappa, float))
    ks = np.clip((np.asarray(track.s, float) / length * bins).astype(int), 0, bins - 1)
    rows = []
    for b in range(bins):
        kmax = float(kappa[ks == b].max()) if np.any(ks == b) else 0.0
        tp = seg / pv[b] if pv[b] > 0 else np.nan
        ta = seg / av[b] if av[b] > 0 else np.nan
        rows.append({"from_m": round(b * seg, 1), "radius_m": round(1.0 / kmax, 1) if kmax > 1e-4 else None,
                     "policy_kmh": round(3.6 * pv[b], 1), "ai_kmh": round(3.6 * av[b], 1),
                     "lost_s": round(float(tp - ta), 3),
                     "policy_offset_m": round(float(pd[b]), 2), "ai_offset_m": round(float(ad[b]), 2),
                     "samples": [int(pn[b]), int(an[b])]})
    ok = np.flatnonzero((pv > 0) & (av > 0))  # stretches both drove (NaN compares False)
    est = lambda v: round(float(np.sum(seg / v[ok])), 2)
    for r in rows:  # no sample: None, not NaN (strict JSON has no NaN)
        r.update({k: None for k, x in r.items() if isinstance(x, float) and not np.isfinite(x)})
    return {"track": track.name, "bins": bins, "stretch_m": round(seg, 1), "rows": rows,
            "stretches_counted": int(ok.size),
            "policy_lap_estimate_s": est(pv), "ai_lap_estimate_s": est(av),
            "lost_s": round(float(np.sum(seg / pv[ok] - seg / av[ok])), 2),
            "policy_offset_median_m": round(float(np.nanmedian(np.abs(np.asarray(pol[2], float)))), 2),
            "ai_offset_median_m": round(float(np.nanmedian(np.abs(np.asarray(ai[2], float)))), 2)}


def traces(policy, track_name: str, cars: int, steps: int):
    """((s, v, d) of the policy after the standing start, (s, v, d) of the AI's run, track)."""
    from gtsjax.evaluation import policy_trace
    from gtsjax.opponents import ai_driver_params, drive_laps
    from gtsjax.rl.policy import load_policy
    from gtsjax.rl.train import trained_substeps, trained_vehicle
    from gtsjax.track import geometry as geo

    def collect(track, st, info):
        _, d, _ = geo.project(track, st.car.pos[:, 0], st.idx[:, 0], window=2)
        return st.s[:, 0], info["speed"], d

    track, (s, v, d) = policy_trace(policy, collect, track_name, cars, steps)
    _, _, meta = load_policy(policy)
    vehicle = trained_vehicle(meta)
    run = drive_laps(track, ai_driver_params(track, vehicle), laps=2, vehicle=vehicle,
                     substeps=trained_substeps(meta), trace=True)
    tr = run["trace"]
    on = (tr["laps"][:, 0] >= 1) & (tr["laps"][:, 0] <= 2)  # the first two flying laps
    ai = (tr["s"][on, 0], tr["speed"][on, 0], tr["d"][on, 0])
    return (s[SKIP:], v[SKIP:], d[SKIP:]), ai, track


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy")
    ap.add_argument("--track", default="expressway")
    ap.add_argument("--bins", type=int, default=40)
    ap.add_argument("--cars", type=int, default=4)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--top", type=int, default=8, help="stretches to print, the most time lost first")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.bins < 1 or a.steps <= SKIP or a.cars < 1:
        raise SystemExit(f"speed_gap.py: expected --bins >= 1, --cars >= 1 and --steps > {SKIP}")
    pol, ai, track = traces(a.policy, a.track, a.cars, a.steps)
    out = gap_table(track, pol, ai, a.bins)
    if a.json:
        print(json.dumps(out))
        return
    print(f"{a.policy}: lap from the median speeds of {out['stretches_counted']} of {a.bins} stretches "
          f"{out['policy_lap_estimate_s']} s, the AI's {out['ai_lap_estimate_s']} s ({out['lost_s']:+.2f} s); median |offset| from the centre line "
          f"{out['policy_offset_median_m']} m, the AI's {out['ai_offset_median_m']} m")
    print("| from (m) | bend radius (m) | policy km/h | AI km/h | lost (s) | policy |offset| (m) | AI |offset| (m) |")
    print("|---|---|---|---|---|---|---|")
    for r in sorted((r for r in out["rows"] if r["lost_s"] is not None), key=lambda r: -r["lost_s"])[:a.top]:
        print(f"| {r['from_m']} | {r['radius_m'] or 'straight'} | {r['policy_kmh']} | {r['ai_kmh']} | "
              f"{r['lost_s']:+.3f} | {r['policy_offset_m']} | {r['ai_offset_m']} |")


if __name__ == "__main__":
    main()
