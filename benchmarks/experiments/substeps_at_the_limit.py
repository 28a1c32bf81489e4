"""The built-in AI at pace 1.0 (no grip margin) on four tracks with 40, 20, 10 and 5 physics
substeps: lap times, wall contact, largest sideslip (docs/model.md, "Substeps").

    python benchmarks/experiments/substeps_at_the_limit.py > benchmarks/results/ai_limit_substeps_2026-12-17.jsonl
"""
import json
from gtsjax.opponents.ai import ai_driver_params, drive_laps
from gtsjax.track import get_track
for name in ("expressway", "../shared/tracks/Suzuka.csv", "../shared/tracks/BrandsHatch.csv", "../shared/tracks/Monza.csv"):
    tr = get_track(name)
    for sub in (40, 20, 10, 5):
        c = drive_laps(tr, ai_driver_params(tr, pace=1.0), laps=3, substeps=sub)["cars"][0]
        print(json.dumps({"track": name.split("/")[-1], "pace": 1.0, "laps": 3, "substeps": sub,
                          **{k: c[k] for k in ("lap_times_s", "wall_contact_s", "max_lateral_error_m", "max_sideslip_rad", "spin")}}), flush=True)
