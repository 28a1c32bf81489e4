"""Tables from experiment outputs: `summarise.py table2 DIR` or `summarise.py fig45 DIR`."""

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


def fig45(root: Path):
    print("| agent | setting | all 5 passed | travel time (s) | distance (m) | car contact (s) | wall contact (s) |")
    print("|---|---|---|---|---|---|---|")
    for f in sorted(root.glob("*.[AB].json")):  # run.A.json / run.B.json, not configs or summaries
        s = json.loads(f.read_text())["summary"]
        agent = f.name.rsplit(".", 2)[0]  # agent names may hold dots
        r = lambda k, nd: None if s[k] is None else round(s[k], nd)  # medians of two runs can be long floats
        print(f"| {agent} | {s['scenario']} | {s['all_five_passed']}/{s['runs']} | {r('median_travel_time_s', 1)} | "
              f"{r('median_travel_distance_m', 1)} | {r('median_car_contact_s', 2)} | {r('median_wall_contact_s', 2)} |")


if __name__ == "__main__":
    {"table2": table2, "fig45": fig45}[sys.argv[1]](Path(sys.argv[2]))
