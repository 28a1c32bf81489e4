"""Where the two cores' time goes in the float32 SAC update at batch 256, ours against brax's, and
two rewrites of ours (three variants) measured against it (docs/benchmarks.md, session 25).

    MUJOCO_GL=disable python benchmarks/experiments/sac_cpu_budget_256.py [B]

Prints one JSON object:
  budget: for ours and brax, in alternating blocks of one-update calls (as `gtsjax bench sac`
      makes them: a host-side key split, then the jitted update with the state donated), medians
      over the blocks of the wall time per update, the process's CPU time per update (user + system,
      `resource.getrusage`: every thread), the calling thread's CPU time per update
      (`time.thread_time`: Python, the key split and the dispatch of the call), and minor page
      faults per update. CPU over wall is how many of the cores the update keeps busy.
  rates: updates/s (alternating windows, `gtsjax.bench.interleaved_rates`), each over brax's and
      over ours, of
      split2            the gradients of the two halves of the batch as two independent parts of
                        one program (not a `lax.scan`), averaged: the runtime may run one half on
                        each core;
      split2_one_thread the same with Eigen single-threaded and YNNPACK's fusions off (every
                        product an Eigen kernel on one thread), so that the cores' parallelism can
                        come only from the two halves;
      narrow_dw         the weight gradients of the layers with at most 4 outputs (the actor's two
                        heads, the critics' outputs) as (g^T x) materialised then transposed (the
                        form Eigen runs fast: ~20 us against ~120 us per head in a profile), not
                        the x^T g that XLA emits;
  losses: the three losses of one update from the same state and key for each variant (equal to
      ours up to float rounding: each is the same update; alpha_loss is 0 at the initial state, so
      the critic and actor losses are the check).
"""

import contextlib
import json
import resource
import statistics
import sys
import time
from unittest import mock

import jax

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench, chunks, sac
from gtsjax.rl import networks as nets

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import sac_codegen_256 as cg  # noqa: E402  (its `ours` builds the update under a patch and options)

ONE_THREAD = {"xla_cpu_experimental_ynn_fusion_type": "", "xla_cpu_multi_thread_eigen": False}
BLOCKS, CALLS = 7, 150
SECONDS, REPEATS = 2.0, 9


def _split_mean_value_and_grad(f, params, rows, n):
    """`chunks.mean_value_and_grad` with the batch in two halves written out (no scan), whatever n."""
    vg = jax.value_and_grad(f, has_aux=True)
    b = jax.tree.leaves(rows)[0].shape[0]
    halves = [vg(params, jax.tree.map(lambda x, i=i: x[i * b // 2:(i + 1) * b // 2], rows)) for i in range(2)]
    return jax.tree.map(lambda x, y: (x + y) / 2, *halves)


@jax.custom_vjp
def _narrow_matmul(x, w):
    return x @ w


def _narrow_fwd(x, w):
    return x @ w, (x, w)


def _narrow_bwd(res, g):
    x, w = res
    x2, g2 = x.reshape(-1, x.shape[-1]), g.reshape(-1, g.shape[-1])
    dw_t = jax.lax.dot_general(g2, x2, (((0,), (0,)), ((), ())))  # (n_out, n_in)
    # A plain .T would be folded back into x^T g; the 3-d view's transpose is not.
    return g @ w.T, nets._physical_transpose(dw_t)


_narrow_matmul.defvjp(_narrow_fwd, _narrow_bwd)
_plain_matmul = nets.matmul


def _matmul_narrow_dw(x, w, matmul_dtype=None):
    if matmul_dtype in (None, "float32") and w.shape[-1] <= 4 < w.shape[0]:
        return _narrow_matmul(x, w)
    return _plain_matmul(x, w, matmul_dtype)


def budget(steps: dict) -> dict:
    """{name: medians over BLOCKS alternating blocks of CALLS calls: wall, CPU, calling-thread CPU
    (ms per update), minor faults per update, CPU / wall}. Each step's carry in `steps` is replaced
    by its last one (the old one was donated)."""
    out = {name: {"wall": [], "cpu": [], "thread": [], "faults": []} for name in steps}
    carries = {}
    for name, (step, carry) in steps.items():
        for _ in range(20):
            carry = step(carry)
        carries[name] = jax.block_until_ready(carry)
    for _ in range(BLOCKS):
        for name, (step, _) in steps.items():
            carry = carries[name]
            r0, c0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.thread_time(), time.perf_counter()
            for _ in range(CALLS):
                carry = step(carry)
            c1 = time.thread_time()
            carries[name] = jax.block_until_ready(carry)
            t1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
            o = out[name]
            o["wall"].append((t1 - t0) / CALLS * 1e3)
            o["cpu"].append((r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) / CALLS * 1e3)
            o["thread"].append((c1 - c0) / CALLS * 1e3)
            o["faults"].append((r1.ru_minflt - r0.ru_minflt) / CALLS)
    for name, (step, _) in list(steps.items()):
        steps[name] = (step, carries[name])
    res = {}
    for name, o in out.items():
        m = {k: statistics.median(v) for k, v in o.items()}
        res[name] = {"wall_ms": round(m["wall"], 3), "cpu_ms": round(m["cpu"], 3),
                     "calling_thread_cpu_ms": round(m["thread"], 3), "minor_faults": round(m["faults"], 2),
                     "cores_busy": round(statistics.median(c / w for c, w in zip(o["cpu"], o["wall"])), 2)}
    return res


def main():
    if len(sys.argv) > 2:
        raise SystemExit(f"sac_cpu_budget_256.py: expected at most one argument (the batch), got {sys.argv[1:]}")
    if len(sys.argv) > 1:
        if not sys.argv[1].isdigit() or int(sys.argv[1]) < 2 or int(sys.argv[1]) % 2:
            raise SystemExit(f"sac_cpu_budget_256.py: batch {sys.argv[1]!r}: expected an even integer >= 2")
        cg.B = int(sys.argv[1])
    steps, losses = {}, {}
    steps["ours"], losses["ours"] = cg.ours()
    with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
        update, state = bench._brax_sgd_step(cg.B)
        steps["brax"] = bench._stepper(update, state, jax.random.PRNGKey(2), 1, None)
    cpu = budget(steps)
    with mock.patch.object(sac, "mean_value_and_grad", _split_mean_value_and_grad):
        steps["split2"], losses["split2"] = cg.ours()
        steps["split2_one_thread"], losses["split2_one_thread"] = cg.ours(opts=ONE_THREAD)
    steps["narrow_dw"], losses["narrow_dw"] = cg.ours(patch={"matmul": _matmul_narrow_dw})
    assert sac.mean_value_and_grad is chunks.mean_value_and_grad and nets.matmul is _plain_matmul
    r = interleaved_rates(steps, SECONDS, REPEATS)
    print(json.dumps({
        "batch": cg.B, "devices": str(jax.devices()), "budget": cpu,
        "rates": {k: [round(v, 2), round(v / r["brax"], 3), round(v / r["ours"], 3)] for k, v in r.items()},
        "losses": losses}, indent=1))


if __name__ == "__main__":
    main()
