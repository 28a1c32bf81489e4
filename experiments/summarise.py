"""Tables from experiment outputs: `summarise.py table2 DIR`, `summarise.py fig45 [--unpaired]
[--resamples N] [--plot FILE.png] [--pairing] DIR [DIR ...]` or `summarise.py fig3 [...same options] DIR [DIR ...]` (one DIR per
seed; with several, also the pooled medians and the paired differences between the agents, or
between the curriculum and the standard run, with a bootstrap interval and a sign-flip test over
seeds; `--pairing` adds how much run i of the two agents share). `--unpaired --resamples 2000` is the bootstrap of before 2026-12-24 (each agent's runs
drawn on their own, 2,000 resamples), which made the tables of docs/results.md up to Fig. 4/5
seed 5; the default pairs the runs and draws 10,000 resamples."""

import csv
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling plot_fig45, also when loaded by path
from plot_fig45 import agent_order, repeated  # noqa: E402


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
    # The runs carry 1 (travel) or 2 (contact) decimals; a median of an even count is a midpoint, so
    # one decimal more prints it whole (171.15 s, which round(x, 1) turned into 171.1).
    r = lambda k, nd: None if s[k] is None else round(s[k], nd + 1)
    return (f"| {where}{agent} | {s['scenario']} | {s['all_five_passed']}/{s['runs']} | {r('median_travel_time_s', 1)} | "
            f"{r('median_travel_distance_m', 1)} | {r('median_car_contact_s', 2)} | {r('median_wall_contact_s', 2)} |")


_METRICS = (("travel time (s)", "travel_time_s"), ("car contact (s)", "car_contact_s"),
            ("wall contact (s)", "wall_contact_s"))


def _signed(x, nd):
    """x with its sign and nd decimals; a value that rounds to zero prints +0.0.., not -0.0.."""
    return f"{round(x, nd) + 0.0:+.{nd}f}"


def _median(runs, key):
    """The fig45 median of one metric, as the tables give it (`overtaking_summary`: travel time
    over the runs that passed all five, None if none did; contact times over all runs)."""
    from gtsjax.evaluation import overtaking_summary

    return overtaking_summary(runs, "")[f"median_{key}"]


RESAMPLES = 10_000  # end points move ~1-3 s of travel time between bootstrap seeds at 2,000 (docs/results.md)


def paired_differences(by_seed: dict, a: str, b: str, sc: str, key: str, resamples: int = RESAMPLES, seed: int = 0,
                       paired: bool = True, names: list | None = None):
    """Agent `a` minus agent `b` in one setting and metric, over sweeps (seeds) that ran both.

    by_seed: {(agent, setting): [runs of seed 0, runs of seed 1, ...]} (lists aligned by seed).
    Returns (per-seed differences of medians, the difference of the pooled medians, its 95 %
    interval from a two-level bootstrap: seeds drawn with replacement, then each drawn seed's
    runs; resamples where either agent has no value are dropped, None if all are).

    paired: run i of both agents is drawn together (run i of `gtsjax eval --scenario A|B` starts
    every policy of the same track and run count from the same state, `evaluate_overtaking`), so
    the interval keeps what the two agents' runs share; False draws each agent's runs on their own
    (wider than paired where the two agents' runs covary positively, narrower where negatively).
    names: the sweeps' folder names, for the error that a paired draw needs equal run counts.
    (The draws follow numpy's `Generator.integers` stream, which numpy does not promise to keep
    across versions: the pinned intervals of the tests assume the pinned numpy.)"""
    import numpy as np

    ra, rb = by_seed[(a, sc)], by_seed[(b, sc)]
    assert len(ra) == len(rb), f"{a} and {b} in {sc}: {len(ra)} and {len(rb)} sweeps (expected them aligned)"
    if paired and (bad := [i for i, (x, y) in enumerate(zip(ra, rb)) if len(x) != len(y)]):
        where = names[bad[0]] if names else f"sweep {bad[0]}"
        raise SystemExit(f"summarise.py: {a} and {b} in {sc}: {where} holds {len(ra[bad[0]])} and "
                         f"{len(rb[bad[0]])} runs; a paired bootstrap needs the same runs of both (or --unpaired)")
    diff = lambda x, y: None if x is None or y is None else x - y
    per_seed = [diff(_median(x, key), _median(y, key)) for x, y in zip(ra, rb)]
    pooled = diff(_median(sum(ra, []), key), _median(sum(rb, []), key))
    rng, draws = np.random.default_rng(seed), []
    draw = lambda runs: rng.integers(0, len(runs), len(runs))
    for _ in range(resamples):
        seeds = rng.integers(0, len(ra), len(ra))
        ia = [draw(ra[i]) for i in seeds]
        ib = ia if paired else [draw(rb[i]) for i in seeds]  # (unpaired: the draws, in order, of before 2026-12-24)
        d = diff(_median([ra[i][j] for i, js in zip(seeds, ia) for j in js], key),
                 _median([rb[i][j] for i, js in zip(seeds, ib) for j in js], key))
        if d is not None:
            draws.append(d)
    ci = tuple(float(q) for q in np.percentile(draws, [2.5, 97.5])) if draws else None
    return per_seed, pooled, ci


def pairing_correlation(ra: list, rb: list, key: str, names: list | None = None, what: str = "the two agents"):
    """How much run i of two agents share: the Pearson correlation of agent a's and agent b's run-i
    values of one metric, pooled over the sweeps after centring each agent's values of a sweep on
    their mean over that sweep's counted pairs (so that differences between seeds do not count).

    ra, rb: per sweep, the two agents' runs (lists aligned by sweep and by run index; a sweep
    whose two agents ran different numbers of runs is refused, naming it from `names` and the
    agents and setting from `what`). A run pair
    counts where both have a value (travel time: both passed all five), in a sweep with at least
    two such pairs (one pair alone has nothing to vary within its sweep). Returns (r, pairs); r is
    None with fewer than 3 pairs or no spread (all centred values zero to float rounding). Near 0,
    the paired bootstrap's interval is the unpaired one's to its own noise; positive, pairing
    narrows it; negative, widens it."""
    import numpy as np

    xs, ys, scale = [], [], 0.0
    for i, (a, b) in enumerate(zip(ra, rb, strict=True)):
        if len(a) != len(b):
            raise SystemExit(f"summarise.py: {what}: {names[i] if names else f'sweep {i}'} holds {len(a)} and "
                             f"{len(b)} runs; --pairing needs the same runs of both")
        both = [(x[key], y[key]) for x, y in zip(a, b) if x[key] is not None and y[key] is not None]
        if len(both) >= 2:
            x, y = np.array(both, dtype=float).T
            xs.extend(x - x.mean())
            ys.extend(y - y.mean())
            scale = max(scale, float(np.abs(both).max()))
    x, y = np.array(xs), np.array(ys)
    tiny = 1e-9 * max(scale, 1.0)  # centring a constant 0.1 leaves ~1e-17, not 0
    if len(x) < 3 or not (np.abs(x).max() > tiny and np.abs(y).max() > tiny):
        return None, len(x)
    return float(np.corrcoef(x, y)[0, 1]), len(x)


def sign_flip_p(per_seed: list):
    """Two-sided p of the mean per-seed difference under a sign-flip (randomisation) test: the
    share of the 2^k ways to flip the signs of the k seeds' differences whose mean is at least as
    far from 0 as the one observed. It treats each seed as one unit (no assumption on the runs
    within it; under the null each seed's difference is taken as symmetric about 0) and cannot go
    below 2 / 2^k (1/32 for six seeds). Seeds without a difference are left out; None if fewer
    than two remain."""
    import itertools

    d = [x for x in per_seed if x is not None]
    if len(d) < 2:
        return None
    obs = abs(sum(d))
    hits = sum(abs(sum(s * x for s, x in zip(signs, d))) >= obs - 1e-9 * (1 + obs)
               for signs in itertools.product((1, -1), repeat=len(d)))
    return hits / 2 ** len(d)


def _refuse_repeats(roots, plot=None, table="fig45", pairing=False):
    """A folder given twice would count its runs twice in the pooled rows and the bootstrap; a
    plot of differences and the pairing table need two folders (checked before any table prints)."""
    if (root := repeated(roots)) is not None:
        raise SystemExit(f"summarise.py: {root} given twice (expected one folder per seed)")
    for asked, flag, what in ((plot is not None, f"--plot {plot}", "the differences"),
                              (pairing, "--pairing", "the pooled pairs")):
        if asked and len(roots) < 2:
            raise SystemExit(f"summarise.py {table}: {flag}: {what} need at least two sweep folders")


def _fig45_data(roots, plot=None, pairing=False):
    """The A/B evaluations of the sweep folders: (per-sweep rows, {(agent, setting): {folder: runs}},
    the agents in order, in_both(a, b, setting) -> the folders holding both). Refuses --plot and
    --pairing when no agent and the one before it ran in two folders (fig3 calls it before its
    own table prints, so that nothing is printed before the refusal)."""
    by_seed, rows = {}, []  # (agent, setting) -> {sweep folder: runs}; the per-sweep rows
    for root in roots:
        for f in sorted(root.glob("*.[AB].json")):  # run.A.json / run.B.json, not configs or summaries
            d = json.loads(f.read_text())
            agent = f.name.rsplit(".", 2)[0]  # agent names may hold dots
            rows.append(_fig45_row(agent, d["summary"], f"{root.name}: " if len(roots) > 1 else ""))
            by_seed.setdefault((agent, d["summary"]["scenario"]), {})[root] = d["runs"]
    agents = agent_order({a for a, _ in by_seed})  # agent2 before agent10
    in_both = lambda a, b, sc: [r for r in roots if r in by_seed.get((a, sc), {}) and r in by_seed.get((b, sc), {})]
    if (plot is not None or pairing) and not any(
            len(in_both(a, b, sc)) >= 2 for b, a in zip(agents, agents[1:]) for sc in ("A", "B")):
        raise SystemExit(f"summarise.py: {'--plot ' + str(plot) if plot is not None else '--pairing'}: no agent and "
                         "the one before it (agent2 and agent1, ...) ran in two of the sweeps, nothing to compare")
    return rows, by_seed, agents, in_both


def fig45(*roots: Path, paired: bool = True, resamples: int = RESAMPLES, plot: Path | None = None,
          pairing: bool = False):
    """One row per agent and setting of each sweep folder (runs/fig45, runs/fig45_seed1, ...);
    with several folders also the medians over all their runs pooled (10 per seed) and, for each
    agent against the one before it, the differences of those medians per seed and pooled, with
    a 95 % interval over seeds and runs (`paired_differences`) and the sign-flip p over seeds
    (`sign_flip_p`); `plot`: also draws those differences into that PNG (`plot_differences`);
    `pairing`: also how much run i of the two agents share (`pairing_correlation`)."""
    _refuse_repeats(roots, plot, pairing=pairing)
    rows, by_seed, agents, in_both = _fig45_data(roots, plot, pairing)
    print("| agent | setting | all 5 passed | travel time (s) | distance (m) | car contact (s) | wall contact (s) |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if len(roots) > 1:
        from gtsjax.evaluation import overtaking_summary

        for (agent, sc), runs in sorted(by_seed.items()):
            print(_fig45_row(agent, overtaking_summary(sum(runs.values(), []), sc), f"{len(roots)} sweeps pooled: "))
        lines, drawn, shared = [], [], []
        for b, a in zip(agents, agents[1:]):
            for sc in ("A", "B"):
                both = in_both(a, b, sc)
                if len(both) < 2:
                    continue
                aligned = {(x, sc): [by_seed[(x, sc)][r] for r in both] for x in (a, b)}
                # a sweep that lacks either agent is left out of the pair: say which remain
                over = "" if len(both) == len(roots) else " (" + ", ".join(r.name for r in both) + ")"
                for name, key in _METRICS:
                    # medians of an even count are midpoints: travel times 0.05 s apart, contact 0.005 s
                    nd = 2 if key == "travel_time_s" else 3
                    fmt = lambda x: "n/a" if x is None else _signed(x, nd)
                    per, pool, ci = paired_differences(aligned, a, b, sc, key, resamples, paired=paired,
                                                       names=[r.name for r in both])
                    interval = "" if ci is None else f" [{fmt(ci[0])}, {fmt(ci[1])}]"
                    p = sign_flip_p(per)
                    drawn.append({"pair": f"{a} - {b}, {sc}" + (f" ({len(both)} sweeps)" if over else ""),
                                  "metric": name, "per_seed": per, "pooled": pool,
                                  "ci": ci, "p": p})
                    lines.append(f"| {a} - {b} | {sc} | {name} | {', '.join(map(fmt, per))}{over} | {fmt(pool)}{interval} | "
                                 f"{'n/a' if p is None else f'{p:.3f}'} |")
                    if pairing:
                        corr, n = pairing_correlation(aligned[(a, sc)], aligned[(b, sc)], key, [r.name for r in both],
                                                      f"{a} and {b} in {sc}")
                        shared.append(f"| {a}, {b} | {sc} | {name}{over} | {n} | {'n/a' if corr is None else _signed(corr, 2)} |")
        kind = f"{'paired' if paired else 'unpaired'}, {resamples:,} resamples"
        if lines:
            print(f"\n| difference | setting | metric | per sweep | pooled [95 % interval, {kind}] | "
                  "sign-flip p (mean per-sweep difference) |"
                  "\n|---|---|---|---|---|---|")
            print("\n".join(lines))
        if shared:
            print("\n| agents | setting | metric | run pairs | correlation of run i, centred per sweep |"
                  "\n|---|---|---|---|---|")
            print("\n".join(shared))
        if plot is not None:
            plot_differences(drawn, plot, f"{len(roots)} sweeps, 95 % interval {kind}")
            print(f"\n{plot}")


def plot_differences(rows: list, out: Path, what: str):
    """A forest plot of `fig45`'s differences: a panel per metric, a line per pair of agents and
    setting; each seed's difference a grey dot, the pooled one a black diamond, its interval a bar
    (none where the bootstrap gave none; a percentile interval need not contain the pooled value,
    so the bar is drawn from its ends, not as errors around the diamond), the sign-flip p at the
    panel's edge. Written atomically (`gtsjax.atomic`); returns the figure."""
    from matplotlib.figure import Figure  # not pyplot: no global backend, nothing left open

    from gtsjax.atomic import atomic_path

    pairs = list(dict.fromkeys(r["pair"] for r in rows))
    fig = Figure(figsize=(4.2 * len(_METRICS), 0.5 * len(pairs) + 1.4))
    axes = fig.subplots(1, len(_METRICS), squeeze=False)
    for ax, (name, _) in zip(axes[0], _METRICS):
        for r in (r for r in rows if r["metric"] == name):
            y = len(pairs) - 1 - pairs.index(r["pair"])
            seeds = [d for d in r["per_seed"] if d is not None]
            ax.plot(seeds, [y] * len(seeds), "o", color="0.6", ms=4, zorder=2)
            if r["ci"] is not None:
                ax.hlines(y, *r["ci"], color="k", lw=1.5, zorder=3)
                ax.vlines(r["ci"], y - 0.12, y + 0.12, color="k", lw=1.5, zorder=3)
            if r["pooled"] is not None:
                ax.plot([r["pooled"]], [y], "D", color="k", ms=5, zorder=4)
            if r["p"] is not None:  # at the panel's right edge, clear of the dots
                ax.text(1.02, y, f"p={r['p']:.3f}", transform=ax.get_yaxis_transform(), fontsize=7, va="center")
        ax.axvline(0.0, color="0.3", lw=0.8, ls="--", zorder=1)
        ax.set_yticks(range(len(pairs)), pairs[::-1], fontsize=8)
        ax.set_ylim(-0.6, len(pairs) - 0.4)
        ax.set_title(f"difference in {name}", fontsize=9)
        ax.tick_params(axis="x", labelsize=8)
    fig.suptitle(f"differences of medians, {what}: dots per seed, diamonds pooled; p: sign-flip over seeds "
                 "(descriptive where the row was picked from these seeds)", fontsize=9)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return fig


_FIG3_COLUMNS = ("transitions", "reward", "wall_frac", "eval_lap_s")


def _metrics_rows(metrics: Path) -> list:
    """[(transitions, reward, wall_frac, eval_lap_s or None)] of a metrics.csv (one row per chunk;
    `eval_lap_s` empty or nan where no evaluation ran or no lap was completed)."""
    try:
        rows = [(int(r["transitions"]), float(r["reward"]), float(r["wall_frac"]),
                 None if r["eval_lap_s"] in ("", "nan") else float(r["eval_lap_s"]))
                for r in csv.DictReader(metrics.read_text().splitlines())]
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise SystemExit(f"summarise.py fig3: {metrics}: not a `gtsjax train` metrics.csv ({type(e).__name__}: {e}); "
                         f"expected the columns {', '.join(_FIG3_COLUMNS)} in every row")
    if not rows:
        raise SystemExit(f"summarise.py fig3: {metrics} has no chunk (expected a finished run)")
    return rows


def _training_halves(rows: list, half: int):
    """(reward per step, wall-contact fraction, evaluated laps) of a run's chunks past `half`
    transitions, and the evaluated laps of those up to it."""
    late = [r for r in rows if r[0] > half]
    laps = lambda rs: [r[3] for r in rs if r[3] is not None]
    return (statistics.mean(r[1] for r in late), statistics.mean(r[2] for r in late),
            laps(late), laps([r for r in rows if r[0] <= half]))


def fig3(*roots: Path, paired: bool = True, resamples: int = RESAMPLES, plot: Path | None = None,
         pairing: bool = False):
    """Per seed folder (runs/fig3, runs/fig3_seed1, ... or their copies under benchmarks/results,
    which hold `<run>.metrics.csv` instead of `<run>/metrics.csv`): each run's reward per step and
    wall-contact fraction over its second half of transitions and its median evaluated lap in each
    half, then the A/B evaluations as `fig45` gives them
    (with several folders, pooled and as the standard run's paired differences from the
    curriculum's). Both runs of a folder must have reached the same transitions; the split is at
    half of them, not at the `stage` column, so that both runs are cut at the same point (for
    fig3_curriculum.sh's 1:1 curriculum it is the stage switch)."""
    _refuse_repeats(roots, plot, "fig3", pairing)
    if plot is not None or pairing:
        _fig45_data(roots, plot, pairing)  # refuses them with nothing to compare, before any table
    print("| seed folder | run | reward / step, 2nd half | wall-contact fraction, 2nd half | "
          "eval lap 2nd half (median, s) | eval lap 1st half (median, s) |\n|---|---|---|---|---|---|")
    med = lambda xs: "n/a" if not xs else f"{statistics.median(xs):.2f}"
    for root in roots:
        rows = {}
        for run in ("curriculum", "standard"):
            m = next((p for p in (root / run / "metrics.csv", root / f"{run}.metrics.csv") if p.exists()), None)
            if m is None:
                raise SystemExit(f"summarise.py fig3: {root} has no {run}/metrics.csv or {run}.metrics.csv")
            rows[run] = _metrics_rows(m)
        ends = {run: r[-1][0] for run, r in rows.items()}
        if len(set(ends.values())) != 1:
            raise SystemExit(f"summarise.py fig3: {root}: the runs end at different transitions "
                             f"({', '.join(f'{k} {v:,}' for k, v in ends.items())}); expected both to reach the same transitions")
        for run, r in rows.items():
            reward, wall, late, early = _training_halves(r, ends[run] // 2)
            print(f"| {root.name} | {run} | {reward:.2f} | {wall:.3f} | {med(late)} | {med(early)} |")
    print()
    fig45(*roots, paired=paired, resamples=resamples, plot=plot, pairing=pairing)


def main(argv: list) -> None:
    commands = {"table2": table2, "fig45": fig45, "fig3": fig3}
    usage = ("usage: summarise.py table2 DIR | fig45 [--unpaired] [--resamples N] [--plot FILE.png] [--pairing] DIR [DIR ...] | "
             "fig3 [same options] DIR [DIR ...]")
    if argv[:1] in (["-h"], ["--help"]) or argv[1:2] in (["-h"], ["--help"]):  # not an option's value
        print(f"{usage}\n\n{__doc__ or ''}")
        return
    if not argv or argv[0] not in commands:
        raise SystemExit(f"summarise.py: {argv[0] + ': unknown table' if argv else 'no table named'}\n{usage}")
    cmd, rest, kw, dirs = argv[0], list(argv[1:]), {}, []
    while rest:
        x = rest.pop(0)
        if cmd != "table2" and x == "--unpaired":
            kw["paired"] = False
        elif cmd != "table2" and x == "--pairing":
            kw["pairing"] = True
        elif cmd != "table2" and x == "--resamples":
            n = rest.pop(0) if rest else ""
            if not (n.isascii() and n.isdigit()) or int(n) < 1:
                raise SystemExit(f"summarise.py {cmd}: --resamples {n or '(missing)'}: expected a whole number >= 1\n{usage}")
            kw["resamples"] = int(n)
        elif cmd != "table2" and x == "--plot":
            out = rest.pop(0) if rest else ""
            if not out.lower().endswith(".png"):
                raise SystemExit(f"summarise.py {cmd}: --plot {out or '(missing)'}: expected a FILE.png\n{usage}")
            kw["plot"] = Path(out)
        elif x.startswith("--"):
            raise SystemExit(f"summarise.py {cmd}: {x}: unknown option\n{usage}")
        else:
            dirs.append(Path(x))
    if not dirs or (cmd == "table2" and len(dirs) != 1):
        raise SystemExit(f"summarise.py {cmd}: {len(dirs)} folders given\n{usage}")
    if missing := [d for d in dirs if not d.is_dir()]:
        raise SystemExit(f"summarise.py {cmd}: {missing[0]}: no such folder (expected a sweep's output folder)")
    commands[cmd](*dirs, **kw)


if __name__ == "__main__":
    main(sys.argv[1:])
