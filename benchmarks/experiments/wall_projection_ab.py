"""Paired timing of the wall contact's projection: without a search (`project_frame_near`, the
code since 2026-12-17) against the windowed search it replaced (`project_frame`, window 2).

    python benchmarks/experiments/wall_projection_ab.py 4096 1 2 10   # groups, opponents, devices, chunk
    python benchmarks/experiments/wall_projection_ab.py 80 1 1 50

Both variants compile in one process (the search swapped in by patching the contact module) and
are timed in alternating windows (`gtsjax.bench.interleaved_rates`); prints ego steps/s. The env
runs 10 substeps, where the near projection is the path taken (`Env.wall_search` 0; with the
default 5 on a 2 m track the env searches and the two variants would be the same code).
"""

import sys

from gtsjax.devices import request_cpu_devices

G, M, ND, CHUNK = (int(a) for a in sys.argv[1:5])
request_cpu_devices(ND)


import gtsjax.contact as contact  # noqa: E402
from gtsjax.bench import interleaved_rates  # noqa: E402
from gtsjax.bench.sim import timed_rollout  # noqa: E402
from gtsjax.env import Env, ShardedEnv  # noqa: E402
from gtsjax.opponents import scripted_driver  # noqa: E402
from gtsjax.track import get_track  # noqa: E402
from gtsjax.track.geometry import project_frame  # noqa: E402

track = get_track("expressway")
env = Env.for_track(track, n_sims=1, n_egos=G, n_opponents=M, driver=scripted_driver, substeps=10)
assert env.wall_search == 0
if ND > 1:
    env = ShardedEnv.create(env)
params = env.default_params(track, scenario="stage2" if M else "stage1")
near = contact.project_frame_near
steps = {}
for name, f in (("near", near), ("search", lambda tr, pos, idx: project_frame(tr, pos, idx, window=2))):
    contact.project_frame_near = f
    steps[name] = timed_rollout(env, params, CHUNK)  # traced and compiled with f in place
contact.project_frame_near = near
rates = interleaved_rates(steps, seconds=6.0, repeats=7)
print({"groups": G, "opponents": M, "devices": ND, **{k: round(r * G * CHUNK) for k, r in rates.items()}})
