"""Summarise learning runs: time to first completed lap, time to beat the AI, final laps."""

import csv
import json
import sys
from pathlib import Path


EVAL_KEYS = ("lap_time_s", "best_clean_lap_s", "clean_laps", "completed_laps", "wall_contact_per_lap_s")


def summarise(root: Path, ai_lap: float | None):
    rows = []
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        m = list(csv.DictReader(open(run / "metrics.csv")))
        evals = [(float(r["elapsed_s"]), float(r["eval_lap_s"]), float(r["eval_wall_s"] or 0),
                  float(r["eval_clean_lap_s"]) if r.get("eval_clean_lap_s") else None)
                 for r in m if r.get("eval_lap_s")]
        first = evals[0][0] if evals else None
        # Clean: a lap of that evaluation without wall contact (not necessarily its fastest lap).
        beat = next((t for t, _, _, clean in evals if ai_lap and clean and clean < ai_lap), None)
        beat_any = next((t for t, lap, _, _ in evals if ai_lap and lap < ai_lap), None)
        cleans = [e[3] for e in evals if e[3]]
        ev_best = run.parent / f"{run.name}.best_clean.eval.json"
        best_clean_final = json.loads(ev_best.read_text()) if ev_best.exists() else {}
        ev_avg = run.parent / f"{run.name}.avg.eval.json"
        averaged = json.loads(ev_avg.read_text()) if ev_avg.exists() else {}
        ev = run.parent / f"{run.name}.eval.json"
        final = json.loads(ev.read_text()) if ev.exists() else {}
        rows.append({"run": run.name, "transitions": int(m[-1]["transitions"]) if m else 0,
                     "train_s": float(m[-1]["elapsed_s"]) if m else 0,
                     "time_to_first_lap_s": first, "time_to_beat_ai_clean_s": beat,
                     "time_to_beat_ai_s": beat_any,
                     "evals": len(evals),
                     "clean_evals_faster_than_ai": sum(1 for c in cleans if ai_lap and c < ai_lap),
                     "best_eval_lap_s": min((e[1] for e in evals), default=None),
                     "best_eval_clean_lap_s": min(cleans, default=None),
                     "best_clean_policy_reeval": {k: best_clean_final.get(k) for k in EVAL_KEYS} if best_clean_final else None,
                     "averaged_policy_eval": {k: averaged.get(k) for k in EVAL_KEYS} if averaged else None,
                     "final_lap_s": final.get("lap_time_s"),
                     "final_wall_contact_per_lap_s": final.get("wall_contact_per_lap_s"),
                     "final_best_lap_wall_contact_s": final.get("best_lap_wall_contact_s"),
                     "final_best_clean_lap_s": final.get("best_clean_lap_s"),
                     "final_clean_laps": final.get("clean_laps"),
                     "final_completed_laps": final.get("completed_laps"),
                     "ai_lap_time_s": final.get("ai_lap_time_s", ai_lap),
                     "qss_lap_time_s": final.get("qss_lap_time_s")})
    return rows


if __name__ == "__main__":
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/learning")
    ai = float(sys.argv[2]) if len(sys.argv) > 2 else None
    if ai is None:
        evs = [json.loads(p.read_text()) for p in root.glob("*.eval.json")]
        ai = next((e.get("ai_lap_time_s") for e in evs if e.get("ai_lap_time_s")), None)
    print(json.dumps(summarise(root, ai), indent=1))
