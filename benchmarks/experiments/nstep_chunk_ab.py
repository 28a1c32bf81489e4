"""Training chunks per second of the `cpu` preset (SAC, expressway, stage 1) with one-step and
n-step critic targets, side by side in one process (docs/benchmarks.md, session 32).

    python benchmarks/experiments/nstep_chunk_ab.py [--n 3] [--seconds 40] [--repeats 5]

Both trainers start from the same key, run past the random start phase (so every timed chunk
holds its 500 updates), and are then timed in alternating windows (`interleaved_windows`).
Prints one JSON line: chunks/s per window of each, their medians and the per-window ratios.
"""

import argparse
import dataclasses
import json
import statistics

import jax

from gtsjax.bench import interleaved_windows, window_ratios
from gtsjax.curriculum import Stage, stage_params
from gtsjax.rl.train import PRESETS, Trainer, make_env
from gtsjax.track import get_track

ap = argparse.ArgumentParser()
ap.add_argument("--n", type=int, default=3)
ap.add_argument("--seconds", type=float, default=40.0)
ap.add_argument("--repeats", type=int, default=5)
a = ap.parse_args()

track = get_track("expressway")
steps = {}
for n in (1, a.n):
    cfg = dataclasses.replace(PRESETS["cpu"], n_step=n)
    env = make_env(cfg, track)
    tr = Trainer(cfg, env)
    p = stage_params(env, track, Stage("stage1", 10**6, "stage1"))
    ts = tr.init(jax.random.key(0), p)
    while int(ts.transitions) < cfg.start_steps + cfg.chunk_steps * env.n_groups:
        ts, _ = tr.run_chunk(ts, p)
    steps[f"n_step={n}"] = (lambda s, tr=tr, p=p: tr.run_chunk(s, p)[0], ts)
rates = interleaved_windows(steps, a.seconds, a.repeats)
one, many = rates["n_step=1"], rates[f"n_step={a.n}"]
print(json.dumps({"chunks_per_s": {k: [round(x, 4) for x in v] for k, v in rates.items()},
                  "median": {k: round(statistics.median(v), 4) for k, v in rates.items()},
                  f"ratio_n{a.n}_over_n1": window_ratios(many, one)}))
