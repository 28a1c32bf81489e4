"""Seconds per training chunk of the `cpu` preset (SAC, expressway, stage 1), for A/B runs of two
checkouts of the library (docs/benchmarks.md, sessions 18-19).

    git archive <commit> | tar -x -C /tmp/a        # one tree per version under test
    cd /tmp && PYTHONPATH=/tmp/a python /path/to/chunk_rate.py [--scheduler-off]

Prints one JSON line: the library's path, 6 timed chunks after 3 warm-up chunks, their median.
Run the versions alternately, several processes each (this host's speed drifts by 2x), and
compare medians of the per-process medians. `--scheduler-off` compiles the chunk's program
alone with XLA's concurrency-optimised scheduler off (`jax.jit(compiler_options=)`).
The preset is each checkout's own: since b415ebb (2026-12-25) it has 3-step targets, before it
one step, so an A/B across that commit needs `--n-step 1` (or 3) to time the same work (a
checkout before a66da86 has no n-step targets at all).
"""

import argparse
import dataclasses
import json
import statistics
import time

import jax

import gtsjax
from gtsjax.curriculum import Stage, stage_params
from gtsjax.rl.train import PRESETS, Trainer, make_env
from gtsjax.track import get_track

ap = argparse.ArgumentParser()
ap.add_argument("--scheduler-off", action="store_true")
ap.add_argument("--warmup", type=int, default=3)
ap.add_argument("--chunks", type=int, default=6)
ap.add_argument("--n-step", type=int, default=None, help="override the checkout's preset n_step")
a = ap.parse_args()

cfg = PRESETS["cpu"] if a.n_step is None else dataclasses.replace(PRESETS["cpu"], n_step=a.n_step)
track = get_track("expressway")
env = make_env(cfg, track)
tr = Trainer(cfg, env)
if a.scheduler_off:
    tr.run_chunk = jax.jit(tr._chunk, donate_argnums=(0,),
                           compiler_options={"xla_cpu_enable_concurrency_optimized_scheduler": False})
p = stage_params(env, track, Stage("stage1", 10**6, "stage1"))
ts = tr.init(jax.random.key(0), p)
for _ in range(a.warmup):
    ts, _ = tr.run_chunk(ts, p)
jax.block_until_ready(ts)
t = []
for _ in range(a.chunks):
    t0 = time.perf_counter()
    ts, _ = tr.run_chunk(ts, p)
    jax.block_until_ready(ts)
    t.append(time.perf_counter() - t0)
print(json.dumps({"code": gtsjax.__file__, "scheduler_off": a.scheduler_off,
                  "chunk_s": [round(x, 3) for x in t], "median_s": round(statistics.median(t), 3)}))
