"""How much parallel work the compiled SAC update offers two threads (docs/benchmarks.md, session 14).

    python benchmarks/experiments/sac_critical_path.py 256 ours
    PYTHONPATH=<brax site> MUJOCO_GL=disable python benchmarks/experiments/sac_critical_path.py 256 brax

Profiles 30 one-update calls (`jax.profiler`, perfetto JSON), takes each kernel's median time,
and walks the entry computation of the compiled update in program order: a node finishes at its
latest operand's finish plus its own time (a `conditional`, the non-finite guard, is charged the
time of every kernel not in the entry computation, i.e. those of its branch). Prints the summed
kernel time, the longest dependency chain (critical path), their ratio (the parallelism the DAG
offers), and the chain's kernels over 50 us. Kernel times under the profiler are inflated;
compare ratios. With 2 threads the update cannot beat max(path, sum / 2).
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

KERNEL = re.compile(r"^(loop_|input_|wrapped_|ynn_|dot|copy|add|reduce|slice|multiply|fusion|compare|and|"
                    r"exponential|concatenate|custom|select|broadcast|transpose|bitcast)")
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


def entry_nodes(hlo: str) -> dict:
    """{name: (op, operand names)} of the entry computation, in program order."""
    body = hlo[hlo.index("\nENTRY "):]
    body = body[: body.index("\n}")]
    nodes = {}
    for line in body.splitlines()[1:]:
        m = re.match(r"\s+(ROOT )?%([\w.\-]+) = .*? ([a-z][\w\-]*)\((.*?)\)(, |$)", line)
        if m:
            nodes[m.group(2)] = (m.group(3), re.findall(r"%([\w.\-]+)", m.group(4)))
    return nodes


def main():
    b, impl = int(sys.argv[1]), sys.argv[2]
    update, state, key = update_and_state(b, impl)
    f = jax.jit(update, donate_argnums=1)
    nodes = entry_nodes(f.lower(key, state).compile().as_text())
    for _ in range(5):
        key, k = jax.random.split(key)
        state = f(k, state)
    jax.block_until_ready(state)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(N):
                key, k = jax.random.split(key)
                state = f(k, state)
            jax.block_until_ready(state)
        events = json.load(gzip.open(glob.glob(d + "/**/*.json.gz", recursive=True)[0]))["traceEvents"]
    durs = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X" and KERNEL.match(e["name"]):
            durs[e["name"]].append(e["dur"])
    dur = {n: statistics.median(v) for n, v in durs.items()}
    in_branches = sum(statistics.median(v) * len(v) / N for n, v in durs.items() if n not in nodes)
    finish, prev, total = {}, {}, 0.0
    for name, (op, deps) in nodes.items():
        d = in_branches if op == "conditional" else dur.get(name, 0.0)
        total += d
        start, before = max(((finish.get(x, 0.0), x) for x in deps), default=(0.0, None))
        finish[name], prev[name] = start + d, before
    end = max(finish, key=finish.get)
    chain, n = [], end
    while n:
        chain.append(n)
        n = prev.get(n)
    print(json.dumps({
        "impl": impl, "batch": b, "kernel_ms": round(total / 1e3, 3), "critical_path_ms": round(finish[end] / 1e3, 3),
        "parallelism": round(total / finish[end], 2),
        "path_kernels_over_50us": [f"{n}:{dur[n]:.0f}" for n in reversed(chain) if dur.get(n, 0) > 50]}))


if __name__ == "__main__":
    main()
