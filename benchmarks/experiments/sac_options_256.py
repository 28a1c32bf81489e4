"""XLA CPU compile options for our float32 SAC update at batch 256, each for our program alone
(docs/benchmarks.md, sessions 24 and 25).

    MUJOCO_GL=disable python benchmarks/experiments/sac_options_256.py [B] [VARIANT ...]

Prints one JSON object: for each variant [updates/s, ratio to brax's default, ratio to our
default] (one update per jitted call, the state donated, alternating windows:
`gtsjax.bench.interleaved_rates`), the options it set, the three losses of one update from the
same state and key (an option that changed the arithmetic would show there), and whether the
compiled program's HLO, source locations left out (`program_text`), differs from our default's
(`program_differs`: an option that changes only how kernels run, such as Eigen's threading, or
only the machine code XLA's LLVM backend emits for them, such as `ftz` or fast min/max, leaves it
the same; before session 25 the source locations were hashed too, so every variant "differed").
`default_again` (no option) is the run's noise floor. An option this jax's
XLA does not accept is listed under `rejected` with XLA's message, not timed. Options are passed
as `jax.jit(compiler_options=)`, so brax's update keeps the defaults.
"""

import contextlib
import json
import re
import sys

import jax

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import sac_codegen_256 as cg  # noqa: E402  (its `ours` builds the update with compile options)

_YNN = "LIBRARY_FUSION_TYPE_"
VARIANTS = {
    "ynn_off": {"xla_cpu_experimental_ynn_fusion_type": ""},
    "eigen_one_thread": {"xla_cpu_multi_thread_eigen": False},
    "ynn_off_eigen_one_thread": {"xla_cpu_experimental_ynn_fusion_type": "",
                                 "xla_cpu_multi_thread_eigen": False},
    "ynn_off_scheduler_off": {"xla_cpu_experimental_ynn_fusion_type": "",
                              "xla_cpu_enable_concurrency_optimized_scheduler": False},
    "fusion_emitters_off": {"xla_cpu_use_fusion_emitters": False},
    # Reassociates float32 arithmetic: not like for like with brax's, timed to bound what it buys.
    "fast_math": {"xla_cpu_enable_fast_math": True},
    "thunk_runtime_off": {"xla_cpu_use_thunk_runtime": False},
    "custom_matmul_tiling": {"xla_cpu_enable_custom_matmul_tiling": True},
    "experimental_deallocation": {"xla_cpu_enable_experimental_deallocation": True},
    # Session 25: YNNPACK's fusion types named by their enum (a bare "dot" is rejected), ...
    "ynn_dot": {"xla_cpu_experimental_ynn_fusion_type": f"{_YNN}DOT"},
    "ynn_individual_dot": {"xla_cpu_experimental_ynn_fusion_type": f"{_YNN}INDIVIDUAL_DOT"},
    "ynn_dot_eltwise": {"xla_cpu_experimental_ynn_fusion_type": f"{_YNN}DOT,{_YNN}ELTWISE"},
    "ynn_dot_eltwise_reduce": {"xla_cpu_experimental_ynn_fusion_type": f"{_YNN}DOT,{_YNN}ELTWISE,{_YNN}REDUCE"},
    # ... the loop fusions left whole (XLA splits each over the two threads), and options not tried before.
    "no_task_partitions": {"xla_disable_hlo_passes": "cpu-parallel-task-assigner"},
    # Max without NaN propagation, and subnormals flushed to zero: equal on finite normal values only.
    "fast_min_max": {"xla_cpu_enable_fast_min_max": True},
    "ftz": {"xla_cpu_ftz": True},
    "opt_preset_3": {"xla_cpu_opt_preset": 3},
    "tiling_propagation": {"xla_cpu_experimental_enable_tiling_propagation": True},
    "region_analysis_off": {"xla_cpu_copy_insertion_use_region_analysis": False},
    # No option: our default compiled again and timed as a variant, the run's noise floor.
    "default_again": {},
}
SECONDS, REPEATS = 2.0, 7


def program_text(text: str) -> str:
    """A compiled module's text without its source locations: the file-location and stack-frame
    tables and each instruction's `metadata={...}`, which name the Python call site (two compiles of
    the same program from different lines differ only there)."""
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if re.match(r"(ENTRY )?%", line)), len(lines))
    return "\n".join(re.sub(r", metadata=\{[^}]*\}", "", line) for line in lines[start:])


def main():
    args = sys.argv[1:]
    if args and args[0].isdigit():
        cg.B = int(args.pop(0))
        if cg.B < 1:
            raise SystemExit(f"sac_options_256.py: batch {cg.B}: expected a positive integer")
    names = args or list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"sac_options_256.py: unknown variant(s) {', '.join(unknown)}; expected some of {', '.join(VARIANTS)}")
    steps, losses, rejected, differs = {}, {}, {}, {}
    steps["ours"], losses["ours"] = cg.ours()
    text = lambda name: program_text(steps[name][0].compiled.as_text())  # noqa: E731
    base = text("ours")
    for name in names:
        try:
            steps[name], losses[name] = cg.ours(opts=VARIANTS[name])
        except jax.errors.JaxRuntimeError as e:
            if "No such compile option" not in str(e):
                raise
            rejected[name] = (str(e).splitlines() or [""])[0][:200]
            continue
        differs[name] = text(name) != base
    with contextlib.redirect_stdout(sys.stderr):  # brax's imports print to stdout
        update, state = bench._brax_sgd_step(cg.B)
        steps["brax"] = bench._stepper(update, state, jax.random.PRNGKey(2), 1, None)
    r = interleaved_rates(steps, SECONDS, REPEATS)
    print(json.dumps({
        "batch": cg.B, "devices": str(jax.devices()),
        "rates": {k: [round(v, 2), round(v / r["brax"], 3), round(v / r["ours"], 3)] for k, v in r.items()},
        "options": {k: VARIANTS[k] for k in names if k not in rejected},
        "program_differs": differs, "losses": losses, "rejected": rejected}, indent=1))


if __name__ == "__main__":
    main()
