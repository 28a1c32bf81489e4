"""Do averaged policy snapshots drive cleaner laps than the final policy? (issue 4's shortfall)

For each run trained with `--keep-snapshots` (`SNAPSHOTS=1 bash benchmarks/learning.sh ...`):
the final policy, the uniform average of the K newest snapshots for each K of `--last`
(`gtsjax average RUN --last K`, written as RUN/policy_avg<K>.safetensors, or reused when the
file holds that average), and, with `--singles N`, each of the N newest snapshots alone (the
spread a single policy of the same late training has), every one evaluated as `gtsjax eval` does
(4 cars from 4 starts, 2.2 laps each). Usage:
  python benchmarks/experiments/snapshot_average.py RUN... [--last 5 10 20] [--singles 10] --out JSON
Prints one line per evaluation as it finishes, then a table; writes the rows to JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gtsjax.rl import checkpoint
from gtsjax.rl.cli import evaluate_dir, snapshot_files
from gtsjax.rl.policy import POLICY_FILE, average_policies

FIELDS = ("lap_time_s", "best_clean_lap_s", "completed_laps", "clean_laps", "wall_contact_per_lap_s",
          "transitions", "ai_lap_time_s")


def averaged(run: Path, files: list[Path], k: int) -> Path:
    """RUN/policy_avg<k>.safetensors holding the mean of `files[-k:]` (written, or checked)."""
    out = run / f"policy_avg{k}.safetensors"
    names = [f.name for f in files[-k:]]
    if out.exists():
        have = [e.get("file") for e in checkpoint.read_metadata(out).get("averaged_from", [])]
        if have != names:
            raise SystemExit(f"snapshot_average.py: {out} averages {have[:1]}...{have[-1:]}, not the "
                             f"{k} newest snapshots; move it away")
        return out
    average_policies(files[-k:], out)
    return out


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories trained with --keep-snapshots")
    ap.add_argument("--last", type=int, nargs="*", default=[5, 10, 20], metavar="K")
    ap.add_argument("--singles", type=int, default=0, metavar="N",
                    help="also evaluate each of the N newest snapshots alone")
    ap.add_argument("--cars", type=int, default=4)
    ap.add_argument("--out", required=True, help="JSON file for the rows")
    args = ap.parse_args(argv)
    rows = []
    for run in map(Path, args.runs):
        files = snapshot_files([run])
        todo = [("final", run / POLICY_FILE, None)]
        todo += [(f"avg{k}", averaged(run, files, k), k) for k in args.last if k <= len(files)]
        todo += [(f"single -{i}", f, 1) for i, f in enumerate(reversed(files[-args.singles:] if args.singles else []))]
        for label, path, k in todo:
            t0 = time.perf_counter()
            ev = evaluate_dir(path, cars=args.cars)
            row = {"run": str(run), "policy": label, "file": path.name, "k": k,
                   **{f: ev.get(f) for f in FIELDS}, "eval_s": round(time.perf_counter() - t0, 1)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    Path(args.out).write_text(json.dumps(rows, indent=1))
    print(f"\n{'run':<40} {'policy':<10} {'best lap':>8} {'clean':>6} {'best clean':>10} {'contact/lap':>11}")
    for r in rows:
        clean = f"{r['clean_laps']}/{r['completed_laps']}"
        print(f"{r['run'][-40:]:<40} {r['policy']:<10} {r['lap_time_s'] or '-':>8} {clean:>6} "
              f"{r['best_clean_lap_s'] or '-':>10} {r['wall_contact_per_lap_s']:>11}")
    return rows


if __name__ == "__main__":
    sys.exit(main() and 0)
