"""How much parallel work the compiled SAC update's data dependencies allow (docs/benchmarks.md, session 14).

    python benchmarks/experiments/sac_critical_path.py 256 ours
    PYTHONPATH=<brax site> MUJOCO_GL=disable python benchmarks/experiments/sac_critical_path.py 256 brax

Profiles 30 one-update calls (`jax.profiler`, perfetto JSON; the keys are split before the
trace, so only the update's kernels run in it), takes the median time of each kernel named after
an instruction of the compiled module, and walks the entry computation in program order: a node
finishes at its latest operand's finish plus its own time; a `conditional` (the non-finite guard)
is charged the time of every kernel of the module outside the entry computation, as one serial
block (conservative). Prints the summed kernel time, the longest chain of HLO data dependencies
(critical path), their ratio, and the chain's kernels over 50 us. This is the HLO's data-
dependency graph: XLA CPU also orders kernels that share a buffer, so its ratio is an upper
bound on the parallelism the runtime can use. Kernel times under the profiler are inflated;
compare ratios.
"""

import collections
import contextlib
import glob
import gzip
import json
import re
import statistics
import sys
import tempfile

import jax

from gtsjax.rl import bench, sac

N = 30


def update_and_state(b: int, impl: str):
    if impl == "ours":
        cfg = sac.SACConfig(batch_size=b)
        batch = bench._random_batch(jax.random.key(1), b)
        state = sac.sac_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)
        return (lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[0]), state, jax.random.key(2)
    with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
        update, state = bench._brax_sgd_step(b)
    return update, state, jax.random.PRNGKey(2)


CONTAINERS = ("while", "conditional", "call")


def computations(hlo: str) -> tuple[str, dict]:
    """(entry name, {computation: [(instruction, op, operands, called computations)]}) in program
    order; only containers (while, conditional, call) list the computations they run."""
    comps, entry, cur = {}, None, None
    for line in hlo.splitlines():
        head = re.match(r"^(ENTRY )?%([\w.\-]+) ", line)
        if head and line.rstrip().endswith("{"):
            cur = head.group(2)
            comps[cur] = []
            entry = cur if head.group(1) else entry
            continue
        m = re.match(r"\s+(?:ROOT )?%([\w.\-]+) = .*? ([a-z][\w\-]*)\((.*?)\)(, .*|$)", line) if cur else None
        if m:
            comps[cur].append((m.group(1), m.group(2), re.findall(r"%([\w.\-]+)", m.group(3)),
                               re.findall(r"%([\w.\-]+)", m.group(4)) if m.group(2) in CONTAINERS else []))
    for body in comps.values():  # keep the references that name computations
        body[:] = [(n, op, deps, [c for c in called if c in comps]) for n, op, deps, called in body]
    return entry, comps


def main():
    b, impl = int(sys.argv[1]), sys.argv[2]
    update, state, key = update_and_state(b, impl)
    f = jax.jit(update, donate_argnums=1)
    entry, comps = computations(f.lower(key, state).compile().as_text())
    keys = list(jax.random.split(key, N + 5))
    jax.block_until_ready(keys)
    for k in keys[:5]:
        state = f(k, state)
    jax.block_until_ready(state)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for k in keys[5:]:
                state = f(k, state)
            jax.block_until_ready(state)
        events = json.load(gzip.open(glob.glob(d + "/**/*.json.gz", recursive=True)[0]))["traceEvents"]
    kernels = {name for body in comps.values() for name, op, _, _ in body if op not in CONTAINERS}
    per_update = collections.Counter()  # us per update: a kernel in a loop body runs several times
    for e in events:
        if e.get("ph") == "X" and e["name"] in kernels:
            per_update[e["name"]] += e["dur"] / N

    def cost(name, op, called):
        """A kernel's time, or a container's: every kernel it runs, as one serial block (conservative)."""
        if op not in CONTAINERS:
            return per_update[name]
        return sum(cost(n, o, c) for comp in called for n, o, _, c in comps.get(comp, []))

    finish, prev, own, total = {}, {}, {}, 0.0
    for name, op, deps, called in comps[entry]:
        own[name] = d = cost(name, op, called)
        total += d
        start, before = max(((finish.get(x, 0.0), x) for x in deps), default=(0.0, None))
        finish[name], prev[name] = start + d, before
    end = max(finish, key=finish.get)
    chain, n = [], end
    while n:
        chain.append(n)
        n = prev.get(n)
    print(json.dumps({
        "impl": impl, "batch": b, "devices": str(jax.devices()), "kernel_ms": round(total / 1e3, 3), "critical_path_ms": round(finish[end] / 1e3, 3),
        "parallelism": round(total / finish[end], 2),
        "path_over_50us": [f"{n}:{own[n]:.0f}" for n in reversed(chain) if own[n] > 50]}))


if __name__ == "__main__":
    main()
