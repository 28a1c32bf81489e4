"""Where the world step's time goes: cores busy, per-thread kernel time, kernels by source line.

    python benchmarks/experiments/profile_step.py 4096 2     # groups (1 opponent each), devices

Times 20 chunks of 10 steps for process CPU time over wall time (how many cores are busy), then
traces 3 chunks with `jax.profiler` (perfetto JSON) and maps each XLA CPU kernel to the source
line of the op it was fused from (the compiled HLO's stack frames). Kernel times under the
profiler are inflated (~30 %); compare shares, not absolute times. Loops, conditionals and calls
are left out of the sums, since their time is that of the kernels inside. The env has its
default substeps (5 since session 12; the recorded profiles of 2026-12-17 ran 10).
"""

import collections
import glob
import gzip
import json
import os
import re
import statistics
import sys
import tempfile
import time

from gtsjax.devices import request_cpu_devices

G, ND = int(sys.argv[1]), int(sys.argv[2])
request_cpu_devices(ND)

import jax  # noqa: E402

from gtsjax.bench.sim import _rollout_fn  # noqa: E402
from gtsjax.env import Env, ShardedEnv  # noqa: E402
from gtsjax.opponents import scripted_driver  # noqa: E402
from gtsjax.track import get_track  # noqa: E402

CHUNK = 10
CONTAINERS = ("while", "conditional", "call")  # their time is the kernels' inside them
track = get_track("expressway")
env = Env.for_track(track, n_sims=1, n_egos=G, n_opponents=1, driver=scripted_driver)
if ND > 1:
    env = ShardedEnv.create(env)
params = env.default_params(track, scenario="stage2")
st0, _ = jax.jit(env.reset)(jax.random.key(0), params)
run = _rollout_fn(env, params, CHUNK)
jax.block_until_ready(run(st0, jax.random.key(2)))

ts, c0, t0 = [], os.times(), time.perf_counter()
for _ in range(20):
    t1 = time.perf_counter()
    jax.block_until_ready(run(st0, jax.random.key(2)))
    ts.append(time.perf_counter() - t1)
wall, c1 = time.perf_counter() - t0, os.times()
print(f"{G} groups x 1 opponent on {ND} device(s): {G * CHUNK / statistics.median(ts):,.0f} ego steps/s, "
      f"cores busy (CPU time / wall time) {(c1.user - c0.user + c1.system - c0.system) / wall:.2f}")

hlo = run.lower(st0, jax.random.key(2)).compile().as_text()
tables = {"FileNames": {}, "FunctionNames": {}, "FileLocations": {}, "StackFrames": {}}
section = None
for line in hlo.splitlines():
    if line in tables:
        section = line
        continue
    m = re.match(r"\s*(\d+)\s+(.*)", line) if section else None
    if not m:
        section = None
        continue
    tables[section][int(m.group(1))] = m.group(2).strip('"')


def source(frame_id):
    """The innermost gtsjax source line of a stack frame (file:line(function))."""
    while frame_id in tables["StackFrames"]:
        fl, parent = map(int, re.findall(r"=(\d+)", tables["StackFrames"][frame_id])[:2])
        fid, fn, ln = map(int, re.findall(r"=(\d+)", tables["FileLocations"][fl])[:3])
        path = tables["FileNames"][fid]
        if "site-packages" not in path:
            return f"{path.split('/')[-1]}:{ln}({tables['FunctionNames'][fn]})"
        if parent == frame_id:
            break
        frame_id = parent
    return "?"


src = {m.group(1): source(int(m.group(2))) for m in
       re.finditer(r"%([\w.\-]+) = [^\n]*?stack_frame_id=(\d+)", hlo) if not m.group(1).startswith(CONTAINERS)}

with tempfile.TemporaryDirectory() as d:
    with jax.profiler.trace(d, create_perfetto_trace=True):
        for _ in range(3):
            jax.block_until_ready(run(st0, jax.random.key(2)))
    events = json.load(gzip.open(glob.glob(d + "/**/*.json.gz", recursive=True)[0]))["traceEvents"]

kernels = [e for e in events if e.get("ph") == "X" and e["name"] in src]
by_thread = collections.defaultdict(list)
for e in kernels:
    by_thread[e["tid"]].append(e)
for tid, es in by_thread.items():
    span = max(e["ts"] + e["dur"] for e in es) - min(e["ts"] for e in es)
    print(f"thread {tid}: kernels {sum(e['dur'] for e in es) / 1e3:,.0f} ms in a span of {span / 1e3:,.0f} ms")
per_line = collections.Counter()
for e in kernels:
    per_line[src[e["name"]]] += e["dur"]
steps = 3 * CHUNK * ND  # per device and world step
total = sum(per_line.values())
print(f"kernels per device and world step: {total / steps / 1e3:.1f} ms")
for k, v in per_line.most_common(30):
    print(f"{v / steps / 1e3:7.2f} ms {100 * v / total:5.1f} %  {k}")
