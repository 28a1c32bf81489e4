"""Paired simulator timing for A/B comparisons on a noisy machine.

    python benchmarks/ab_sim.py 80,4096 ['{"xla_cpu_enable_fast_math": true}' ...]

Times the world step (`gtsjax bench sim`'s rollout: random actions, scripted opponents, stage-2
scenario) for each size ("80" = 4 x 20 x 1 with 50-step chunks, "4096" = 1 x 4096 x 1 with
10-step chunks) under the default compiler options and under each JSON dict of XLA compiler
options given, in 7 alternating timing windows per variant (`gtsjax.bench.interleaved_rates`,
so machine noise hits all variants alike), and prints the median ego steps/s. To compare two
versions of the code, run it alternately from both checkouts
(`PYTHONPATH=<other checkout> python benchmarks/ab_sim.py ...`), several times each. The env
has its default substeps (5 since session 12; the A/B figures in docs/benchmarks.md before
that section ran 10).
"""

import json
import sys


from gtsjax.bench import interleaved_rates
from gtsjax.bench.sim import timed_rollout
from gtsjax.env import Env
from gtsjax.opponents import scripted_driver
from gtsjax.track import get_track

SIZES = {"80": (4, 20, 1, 50), "4096": (1, 4096, 1, 10)}  # sims, egos, opponents, chunk


def main(argv):
    track = get_track("expressway")
    variants = {"default": None, **{a: json.loads(a) for a in argv[1:]}}
    for name in argv[0].split(","):
        ns, ne, m, chunk = SIZES[name]
        env = Env.for_track(track, n_sims=ns, n_egos=ne, n_opponents=m, driver=scripted_driver)
        params = env.default_params(track, scenario="stage2")
        steps = {k: timed_rollout(env, params, chunk, opts) for k, opts in variants.items()}
        rates = interleaved_rates(steps, seconds=7.0, repeats=7)
        for k, r in rates.items():
            print(json.dumps({"size": name, "variant": k, "ego_steps_per_s": round(r * env.n_groups * chunk)}),
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or ["80,4096"])
