"""Why the SAC / TD3 updates compute a large mini-batch in chunks (docs/benchmarks.md, session 13).

    python benchmarks/experiments/sac_chunks.py > result.json              # ours only
    PYTHONPATH=<brax site> MUJOCO_GL=disable python benchmarks/experiments/sac_chunks.py

Prints one JSON object:
  per_sample: our float32 SAC update (one pass) at batch 256 ... 4096, as 4096-row updates/s
              (updates/s x B / 4096): the rate per sample peaks near 1,024 rows;
  chunk_sizes: the SAC update at batch 4096 in one pass and in chunks of 512 / 1,024 / 2,048
              rows (brax's update beside them when importable, and each ratio to it);
  td3: the TD3 update at batch 4096 in one pass and in chunks of 1,024;
  rounding: the largest difference between the chunked and the one-pass losses and gradients
              at batch 4096 (relative to each leaf's largest value), float32 and mixed precision;
  page_faults: minor page faults (and ms) per update over 20 one-update calls at batch 4096, one
              pass, chunked and brax: the per-call cost the chunks avoid.
Each group is timed in alternating windows in this process (`gtsjax.bench.interleaved_rates`).
Not in it (ad-hoc runs, docs/benchmarks.md says which): the scan-of-updates protocol (that is in
`gtsjax bench sac`), the jemalloc check and the `paper` preset's training-loop timings.
"""

import contextlib
import dataclasses
import json
import resource
import sys
import time

import jax
import jax.numpy as jnp

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench, sac, td3

SECONDS, REPEATS = 3.0, 5


def sac_step(b, grad_chunk, matmul_dtype="float32"):
    cfg = sac.SACConfig(batch_size=b, grad_chunk=grad_chunk, matmul_dtype=matmul_dtype)
    batch = bench._random_batch(jax.random.key(1), b)
    state = sac.sac_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
    return bench._stepper(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[0], state, jax.random.key(2), 1)


def td3_step(b, grad_chunk):
    cfg = td3.TD3Config(batch_size=b, grad_chunk=grad_chunk)
    batch = bench._random_batch(jax.random.key(1), b)
    state = td3.td3_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
    return bench._stepper(lambda k, s: td3.td3_update_unjitted(k, s, batch, cfg)[0], state, jax.random.key(2), 1)


def rounded(rates):
    return {str(k): round(v, 2) for k, v in rates.items()}


def main():
    out = {"devices": str(jax.devices())}
    sizes = (256, 512, 1024, 2048, 4096)
    r = interleaved_rates({b: sac_step(b, 0) for b in sizes}, SECONDS, REPEATS)
    out["per_sample"] = {str(b): round(r[b] * b / 4096, 2) for b in sizes}

    steps = {f"chunk_{c}" if c else "one_pass": sac_step(4096, c) for c in (0, 512, 1024, 2048)}
    try:
        with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
            steps["brax"] = bench._brax_step(4096)
    except ImportError:
        pass
    r = interleaved_rates(steps, SECONDS, REPEATS)
    out["chunk_sizes"] = rounded(r)
    if "brax" in r:
        out["chunk_sizes_ratio_vs_brax"] = {k: round(v / r["brax"], 3) for k, v in r.items() if k != "brax"}

    out["td3"] = rounded(interleaved_rates({"one_pass": td3_step(4096, 0), "chunk_1024": td3_step(4096, 1024)},
                                           SECONDS, REPEATS))

    out["rounding"] = {}
    f = jax.jit(sac.loss_and_grads, static_argnames="config")
    batch = bench._random_batch(jax.random.key(1), 4096)
    for dtype in ("float32", "bfloat16"):
        one = sac.SACConfig(grad_chunk=0, matmul_dtype=dtype)
        state = sac.sac_init(jax.random.key(0), one, bench.OBS_DIM, bench.ACT_DIM)
        a = f(jax.random.key(5), state, batch, config=one)
        b = f(jax.random.key(5), state, batch, config=dataclasses.replace(one, grad_chunk=1024))
        rel = jax.tree.map(lambda x, y: float(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(x)) + 1e-30)), a, b)
        out["rounding"][dtype] = max(jax.tree.leaves(rel))
    out["page_faults"] = {}
    fresh = {"one_pass": sac_step(4096, 0), "chunk_1024": sac_step(4096, 1024)}
    if "brax" in steps:
        fresh["brax"] = bench._brax_step(4096)  # fresh states: the timed ones were donated
    for name, (step, carry) in fresh.items():
        carry = step(carry)
        jax.block_until_ready(carry)
        f0, t0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.perf_counter()
        for _ in range(20):
            carry = step(carry)
        jax.block_until_ready(carry)
        out["page_faults"][name] = {"minor_faults_per_update": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 20,
                                    "ms_per_update": round((time.perf_counter() - t0) / 20 * 1e3, 1)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
