"""Learning curves from run directories' metrics.csv: reward and evaluated lap time against
transitions; a dashed line marks each curriculum stage switch.

`--smooth K` draws the reward as a trailing mean over K chunks: a chunk covers part of an episode
(the cpu preset: 250 of 1,000 steps), so raw per-chunk rewards swing with where on the track the
cars are; K = episode steps / chunk steps (4 for the cpu preset) averages whole episodes."""

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default="learning_curves.png")
    ap.add_argument("--ai", type=float, default=None, help="draw the built-in AI's lap time (s)")
    ap.add_argument("--smooth", type=int, default=1, help="reward: trailing mean over this many chunks")
    a = ap.parse_args()
    if a.smooth < 1:
        ap.error(f"--smooth: expected an int >= 1, got {a.smooth}")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    names = [Path(r).name for r in a.runs]
    for run in a.runs:
        rows = list(csv.DictReader(open(Path(run) / "metrics.csv")))
        # runs from several folders often share a name (seed0, ...): then label with the folder
        label = Path(run).name if names.count(Path(run).name) == 1 else f"{Path(run).parent.name}/{Path(run).name}"
        x = [int(r["transitions"]) for r in rows]
        rew = [float(r["reward"]) for r in rows]
        # Trailing window, shortened at the start and never across a stage switch (rewards differ).
        start = [0] * len(rows)
        for i in range(1, len(rows)):
            start[i] = i if rows[i]["stage"] != rows[i - 1]["stage"] else start[i - 1]
        lo = [max(start[i], i - a.smooth + 1) for i in range(len(rows))]
        ax1.plot(x, [sum(rew[lo[i]:i + 1]) / (i + 1 - lo[i]) for i in range(len(rows))], label=label)
        ev = [(int(r["transitions"]), float(r["eval_lap_s"])) for r in rows if r["eval_lap_s"]]
        if ev:
            (line,) = ax2.plot(*zip(*ev), ".-", lw=0.8, label=label)
            # Laps without wall contact (the criterion) as large markers.
            clean = [(int(r["transitions"]), float(r["eval_clean_lap_s"])) for r in rows
                     if r.get("eval_clean_lap_s")]
            if clean:
                ax2.plot(*zip(*clean), "*", ms=10, c=line.get_color(), mec="k", label=f"{label} clean lap")
        for i in range(1, len(rows)):
            if rows[i]["stage"] != rows[i - 1]["stage"]:
                ax1.axvline(x[i], ls="--", c="r", lw=0.8)
    if a.ai:
        ax2.axhline(a.ai, c="k", ls=":", lw=1, label=f"built-in AI {a.ai:.2f} s")
    ax1.set(xlabel="transitions", ylabel="mean reward / step" + (f" (mean of {a.smooth} chunks)" if a.smooth > 1 else ""))
    ax2.set(xlabel="transitions", ylabel="evaluated flying lap (s)")
    ax1.legend(), ax2.legend()
    fig.tight_layout()
    fig.savefig(a.out, dpi=120)
    print(a.out)


if __name__ == "__main__":
    main()
