"""Paired timing of 10 against 5 physics substeps per step (both compiled in one process,
alternating windows): python benchmarks/experiments/substeps_ab.py GROUPS OPPONENTS DEVICES CHUNK.
With 5 substeps the env keeps the wall projection's search (`Env.wall_search` 3), since a
substep can then carry a car more than one point spacing at v_max."""
import sys
from gtsjax.devices import request_cpu_devices
G, M, ND, CHUNK = (int(a) for a in sys.argv[1:5])
request_cpu_devices(ND)
from gtsjax.bench import interleaved_rates
from gtsjax.bench.sim import timed_rollout
from gtsjax.env import Env, ShardedEnv
from gtsjax.opponents import scripted_driver
from gtsjax.track import get_track
track = get_track("expressway")
steps = {}
for sub in (10, 5):
    env = Env.for_track(track, n_sims=1, n_egos=G, n_opponents=M, driver=scripted_driver, substeps=sub)
    if ND > 1: env = ShardedEnv.create(env)
    params = env.default_params(track, scenario="stage2" if M else "stage1")
    steps[f"substeps{sub}_window{env.wall_search}"] = timed_rollout(env, params, CHUNK)
rates = interleaved_rates(steps, seconds=6.0, repeats=7)
print({"groups": G, "devices": ND, **{k: round(r * G * CHUNK) for k, r in rates.items()}})
