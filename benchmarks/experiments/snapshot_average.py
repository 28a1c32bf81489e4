"""Do averaged policy snapshots drive cleaner laps than the final policy? (issue 4's shortfall)

For each run trained with `--keep-snapshots` (`SNAPSHOTS=1 bash benchmarks/learning.sh ...`):
the final policy, the uniform average of the K newest snapshots for each K of `--last`
(`gtsjax average RUN --last K`, written afresh as RUN/policy_avg<K>.safetensors), and, with `--singles N`, each of the N newest snapshots alone (the
spread a single policy of the same late training has), every one evaluated as `gtsjax eval` does
(4 cars from 4 starts, 2.2 laps each). Usage:
  python benchmarks/experiments/snapshot_average.py RUN... [--last 5 10 20] [--singles 10] [--cars 4] --out JSON [--plot PNG]
  python benchmarks/experiments/snapshot_average.py --from JSON --plot PNG   (the figure of saved rows)
Prints one line per evaluation as it finishes, then a table; writes the rows to JSON; `--plot`
draws each run's share of clean laps per policy (the singles as a box).

`--running K` asks when in training the average first pays: at every `--every`-th snapshot it
evaluates (same protocol) that snapshot alone and the mean of it and the K - 1 before it (fewer
at the start), and prints, per run, the training time (the snapshot's `elapsed_s`, the training
clock with its evaluations) at which each first drove a clean lap faster than the AI, and how
many of its evaluations did, with their clean laps (`--after T`: of the evaluations after T
transitions); `--plot` then draws both best clean laps against the transitions trained:
  python benchmarks/experiments/snapshot_average.py RUN... --running 10 [--every 1] --out JSON [--plot PNG]
  python benchmarks/experiments/snapshot_average.py --from JSON [--after T] [--plot PNG]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gtsjax.cli import UserError
from gtsjax.rl.cli import evaluate_dir, snapshot_files
from gtsjax.rl.policy import POLICY_FILE, average_policies

FIELDS = ("lap_time_s", "best_clean_lap_s", "completed_laps", "clean_laps", "wall_contact_per_lap_s",
          "transitions", "ai_lap_time_s")


def _average_afresh(files: list[Path], out: Path) -> Path:
    """`out` written anew with the mean of `files` (a derived file: one left by an earlier run in
    the same folder could hold other snapshots of the same names)."""
    out.unlink(missing_ok=True)
    average_policies(files, out)
    return out


def _eval_row(run: Path, label: str, path: Path, k, cars: int, file: str | None = None) -> dict:
    """`path` evaluated as `gtsjax eval` does, as one row (`file`: the name to record, default path's)."""
    t0 = time.perf_counter()
    ev = evaluate_dir(path, cars=cars)
    return {"run": str(run), "policy": label, "file": file or path.name, "k": k, "cars": cars,
            **{f: ev.get(f) for f in FIELDS}, "eval_s": round(time.perf_counter() - t0, 1)}


def averaged(run: Path, files: list[Path], k: int) -> Path:
    """RUN/policy_avg<k>.safetensors, written afresh with the mean of `files[-k:]`."""
    if k < 1:
        raise SystemExit(f"snapshot_average.py: --last {k}: expected counts >= 1")
    return _average_afresh(files[-k:], run / f"policy_avg{k}.safetensors")


def running(run: Path, files: list[Path], k: int, cars: int, every: int = 1, log=print) -> list[dict]:
    """Rows for snapshot i = 0, every, 2 every, ...: policy "single" (files[i] alone) and "avg<k>"
    (the mean of files[max(0, i - k + 1) : i + 1], written afresh to RUN/policy_running_avg.safetensors)."""
    from gtsjax.rl import checkpoint

    if k < 1 or every < 1:
        raise SystemExit(f"snapshot_average.py: --running {k} --every {every}: expected counts >= 1")
    rows, tmp = [], run / "policy_running_avg.safetensors"
    for i in range(0, len(files), every):
        meta = checkpoint.read_metadata(files[i])  # its clock unrounded (eval's trained_s is rounded)
        at = {"transitions": meta.get("transitions"), "elapsed_s": meta.get("elapsed_s")}
        n = min(k, i + 1)
        single = dict(_eval_row(run, "single", files[i], 1, cars), **at)
        if n > 1:
            avg = _average_afresh(files[i - n + 1:i + 1], tmp)
            mean = dict(_eval_row(run, f"avg{k}", avg, n, cars, file=files[i].name), **at)
        else:  # a mean of one is the snapshot itself: its row, not a second evaluation
            mean = dict(single, policy=f"avg{k}", eval_s=0.0)
        for row in (single, mean):
            rows.append(row)
            log(json.dumps(row))
    tmp.unlink(missing_ok=True)
    return rows


def first_faster_clean(rows: list[dict], after: int = 0) -> list[dict]:
    """Per run and policy of `running` rows: the training time and transitions of the first
    evaluation whose best clean lap beat the AI's lap (None if none did); and, over the evaluations
    after `after` transitions, how many did, of how many, the clean and completed laps, and how
    many evaluations drove no clean lap."""
    out = []
    for run in dict.fromkeys(r["run"] for r in rows):
        for policy in dict.fromkeys(r["policy"] for r in rows if r["run"] == run):
            mine = [r for r in rows if r["run"] == run and r["policy"] == policy]
            hit = lambda r: (r["best_clean_lap_s"] is not None and r.get("ai_lap_time_s") is not None
                             and r["best_clean_lap_s"] < r["ai_lap_time_s"])  # no AI lap (it failed): no hit
            first = next((r for r in mine if hit(r)), None)
            late = [r for r in mine if (r["transitions"] or 0) > after]
            out.append({"run": run, "policy": policy, "after": after, "evaluations": len(late),
                        "faster_clean": sum(map(hit, late)),
                        "first_s": first["elapsed_s"] if first else None,
                        "first_transitions": first["transitions"] if first else None,
                        "clean_laps": sum(r["clean_laps"] for r in late),
                        "completed_laps": sum(r["completed_laps"] for r in late),
                        "no_clean_lap": sum(r["best_clean_lap_s"] is None for r in late)})
    return out


def plot_running(rows: list[dict], png) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(dict.fromkeys(r["run"] for r in rows))
    fig, axes = plt.subplots(len(runs), 1, figsize=(7.5, 2.3 * len(runs) + 0.6), sharex=True, squeeze=False)
    for ax, run in zip(axes[:, 0], runs):
        for policy, style in zip(dict.fromkeys(r["policy"] for r in rows if r["run"] == run), ("o", "s")):
            mine = [r for r in rows if r["run"] == run and r["policy"] == policy and r["best_clean_lap_s"] is not None]
            # Against transitions, not the clock: the same chunks whatever else ran on the machine.
            ax.plot([r["transitions"] / 1e6 for r in mine], [r["best_clean_lap_s"] for r in mine], style,
                    ms=3, alpha=0.7, label=f"{policy}: best clean lap")
        ai = next((r["ai_lap_time_s"] for r in rows if r["run"] == run and r.get("ai_lap_time_s")), None)
        if ai is not None:
            ax.axhline(ai, color="k", lw=0.8, label=f"built-in AI {ai:.2f} s")
            laps = [r["best_clean_lap_s"] for r in rows if r["run"] == run and r["best_clean_lap_s"] is not None]
            ax.set_ylim(min([ai - 2.5] + [x - 0.3 for x in laps]), ai + 3.5)  # every lap under the AI's shown
        ax.set_ylabel(f"{Path(run).name}\nlap (s)")
    axes[0, 0].legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("transitions (millions)")
    axes[0, 0].set_title(f"Best clean lap of each snapshot and of the running average ({rows[0].get('cars', 4)} starts)")
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def plot(rows: list[dict], png) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(dict.fromkeys(r["run"] for r in rows))
    labels = list(dict.fromkeys(r["policy"] for r in rows if not r["policy"].startswith("single")))
    share = lambda r: r["clean_laps"] / r["completed_laps"] if r["completed_laps"] else 0.0
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    width = 0.8 / (len(labels) + 1)
    for j, label in enumerate(labels):
        ys = [next((share(r) for r in rows if r["run"] == run and r["policy"] == label), float("nan")) for run in runs]
        ax.bar([i + j * width for i in range(len(runs))], ys, width, label=label)
    singles = [[share(r) for r in rows if r["run"] == run and r["policy"].startswith("single")] for run in runs]
    if any(singles):
        pos = [i + len(labels) * width for i in range(len(runs))]
        ax.boxplot(singles, positions=pos, widths=width * 0.9, manage_ticks=False)
        ax.plot([], [], "k-", label=f"single snapshots ({max(len(x) for x in singles)} newest)")
    ax.set_xticks([i + len(labels) * width / 2 for i in range(len(runs))], [Path(r).name for r in runs])
    ax.set_ylabel("clean laps / completed laps")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"Final policy, averaged snapshots and single snapshots ({rows[0].get('cars', 4)} starts each)")
    ax.legend(fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def print_first(summary: list[dict]) -> None:
    after = summary[0]["after"] if summary else 0
    print(f"\n{'run':<40} {'policy':<7} {'first clean lap faster than the AI':>36} | after {after:,} transitions: "
          f"evaluations clean and faster, clean laps, evaluations without one")
    for r in summary:
        first = (f"{r['first_s']:.0f} s, {r['first_transitions']:,} transitions" if r["first_s"] is not None
                 else "none")
        print(f"{r['run'][-40:]:<40} {r['policy']:<7} {first:>36} | {r['faster_clean']:>4}/{r['evaluations']:<5} "
              f"{r['clean_laps']:>4}/{r['completed_laps']:<5} {r['no_clean_lap']:>4}")


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="*", help="run directories trained with --keep-snapshots")
    ap.add_argument("--last", type=int, nargs="*", default=[5, 10, 20], metavar="K")
    ap.add_argument("--singles", type=int, default=0, metavar="N",
                    help="also evaluate each of the N newest snapshots alone")
    ap.add_argument("--cars", type=int, default=4)
    ap.add_argument("--out", help="JSON file for the rows")
    ap.add_argument("--plot", help="PNG of each run's share of clean laps per policy (with --running: "
                                   "best clean laps against the transitions trained)")
    ap.add_argument("--from", dest="rows_from", help="plot the rows of this JSON instead of evaluating")
    ap.add_argument("--running", type=int, metavar="K",
                    help="at every snapshot: it alone and the mean of it and the K - 1 before it")
    ap.add_argument("--every", type=int, default=1, metavar="N", help="with --running: every N-th snapshot")
    ap.add_argument("--after", type=int, default=0, metavar="T",
                    help="with --running: the summary's counts over the evaluations after T transitions")
    args = ap.parse_args(argv)
    if args.running is None and (args.every != 1 or (args.after and not args.rows_from)):
        ap.error("--every N and --after T go with --running K")
    if args.rows_from:
        rows = json.loads(Path(args.rows_from).read_text())
        is_running = any("elapsed_s" in r for r in rows)
        if not is_running and args.after:
            ap.error("--after T goes with --running K or its saved rows")
        if is_running:
            print_first(first_faster_clean(rows, args.after))
        if args.plot:
            (plot_running if is_running else plot)(rows, args.plot)
        return rows
    if not args.runs or not args.out:
        ap.error("give RUN... and --out (or --from JSON --plot PNG)")
    rows = []
    for run in map(Path, args.runs):
        try:
            files = snapshot_files([run])
        except UserError as e:
            raise SystemExit(f"snapshot_average.py: {e}") from None
        if args.running is not None:
            rows += running(run, files, args.running, args.cars, args.every, log=lambda m: print(m, flush=True))
            continue
        todo = [("final", run / POLICY_FILE, None)]
        todo += [(f"avg{k}", averaged(run, files, k), k) for k in args.last if k <= len(files)]
        todo += [(f"single -{i}", f, 1) for i, f in enumerate(reversed(files[-args.singles:] if args.singles else []))]
        for label, path, k in todo:
            row = _eval_row(run, label, path, k, args.cars)
            rows.append(row)
            print(json.dumps(row), flush=True)
    Path(args.out).write_text(json.dumps(rows, indent=1))
    if args.running is not None:
        print_first(first_faster_clean(rows, args.after))
        if args.plot:
            plot_running(rows, args.plot)
        return rows
    print(f"\n{'run':<40} {'policy':<10} {'best lap':>8} {'clean':>6} {'best clean':>10} {'contact/lap':>11}")
    for r in rows:
        clean = f"{r['clean_laps']}/{r['completed_laps']}"
        print(f"{r['run'][-40:]:<40} {r['policy']:<10} {r['lap_time_s'] or '-':>8} {clean:>6} "
              f"{r['best_clean_lap_s'] or '-':>10} {r['wall_contact_per_lap_s'] if r['wall_contact_per_lap_s'] is not None else '-':>11}")
    if args.plot:
        plot(rows, args.plot)
    return rows


if __name__ == "__main__":
    main()
    sys.exit(0)
