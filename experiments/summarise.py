"""Tables from experiment outputs: `summarise.py table2 DIR` or `summarise.py fig45 DIR [DIR ...]`."""

import json
import sys
from pathlib import Path


def table2(root: Path):
    rows = []
    for ev in sorted(root.glob("*.eval.json")):
        d = json.loads(ev.read_text())
        rows.append((ev.name.split(".")[0].upper(), d.get("lap_time_s"), d.get("avg_speed_kmh"),
                     d.get("wall_contact_per_lap_s")))
        ai, qss = d.get("ai_lap_time_s"), d.get("qss_lap_time_s")
    print("| | lap (s) | avg speed (km/h) | wall contact / lap (s) |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} |")
    if rows:
        print(f"| built-in AI | {ai} | | |\n| QSS limit | {qss} | | |")


def _fig45_row(agent, s, where=""):
    r = lambda k, nd: None if s[k] is None else round(s[k], nd)  # medians of two runs can be long floats
    return (f"| {where}{agent} | {s['scenario']} | {s['all_five_passed']}/{s['runs']} | {r('median_travel_time_s', 1)} | "
            f"{r('median_travel_distance_m', 1)} | {r('median_car_contact_s', 2)} | {r('median_wall_contact_s', 2)} |")


def fig45(*roots: Path):
    """One row per agent and setting of each sweep folder (runs/fig45, runs/fig45_seed1, ...);
    with several folders also the medians over all their runs pooled (10 per seed)."""
    print("| agent | setting | all 5 passed | travel time (s) | distance (m) | car contact (s) | wall contact (s) |")
    print("|---|---|---|---|---|---|---|")
    pooled = {}
    for root in roots:
        for f in sorted(root.glob("*.[AB].json")):  # run.A.json / run.B.json, not configs or summaries
            d = json.loads(f.read_text())
            agent = f.name.rsplit(".", 2)[0]  # agent names may hold dots
            print(_fig45_row(agent, d["summary"], f"{root.name}: " if len(roots) > 1 else ""))
            pooled.setdefault((agent, d["summary"]["scenario"]), []).extend(d["runs"])
    if len(roots) > 1:
        from gtsjax.evaluation import overtaking_summary

        for (agent, sc), runs in sorted(pooled.items()):
            print(_fig45_row(agent, overtaking_summary(runs, sc), f"{len(roots)} sweeps pooled: "))


if __name__ == "__main__":
    {"table2": table2, "fig45": fig45}[sys.argv[1]](*map(Path, sys.argv[2:]))
