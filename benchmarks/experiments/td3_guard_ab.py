"""TD3's non-finite guard at a git revision against the working tree's (docs/benchmarks.md, session 14).

    python benchmarks/experiments/td3_guard_ab.py 8950368     # the select-between-two-states guard

Loads gtsjax/rl/td3.py as it was at the revision beside the current one and prints one JSON
object: per batch (256, 4096) the updates/s of both (one update per jitted call, state donated,
alternating windows), their ratio, and the copy ops in each compiled update's HLO (`copy_kernels`:
every computation, fusion bodies included).
"""

import importlib.util
import json
import os
import subprocess
import sys
import tempfile

import jax

from gtsjax.bench import interleaved_rates
from gtsjax.rl import bench, td3

# The select helper the old guard imported from sac.py (removed with it).
SELECT = ("def select_tree(pred, on_true, on_false):\n"
          "    return jax.lax.cond(pred, lambda: on_true, lambda: on_false)\n")


def old_td3(rev: str):
    src = subprocess.run(["git", "show", f"{rev}:gtsjax/rl/td3.py"], check=True, capture_output=True, text=True).stdout
    old_import = "from gtsjax.rl.sac import finite_step, select_tree"
    if old_import in src:  # revisions before the guard moved into the branch
        src = src.replace(old_import, "from gtsjax.rl.sac import finite_step\n" + SELECT)
    # a revision whose guard selects must now define the helper here (its import line changed?)
    assert "select_tree(ok" not in src or SELECT in src, f"td3.py at {rev}: select_tree used but not defined"
    path = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
    path.write(src)
    path.close()
    try:
        spec = importlib.util.spec_from_file_location("td3_old", path.name)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["td3_old"] = mod  # dataclasses look their module up
        spec.loader.exec_module(mod)
    finally:
        os.unlink(path.name)
    return mod


def main():
    old = old_td3(sys.argv[1] if len(sys.argv) > 1 else "8950368")
    out = {"devices": str(jax.devices())}
    for b in (256, 4096):
        steps, copies = {}, {}
        for name, mod in (("old", old), ("new", td3)):
            cfg, batch = mod.TD3Config(batch_size=b), bench._random_batch(jax.random.key(1), b)
            st = mod.td3_init(jax.random.key(0), cfg, bench.OBS_DIM, bench.ACT_DIM)

            def update(k, s, mod=mod, cfg=cfg, batch=batch):
                return mod.td3_update_unjitted(k, s, batch, cfg)[0]

            copies[name] = jax.jit(update, donate_argnums=1).lower(jax.random.key(2), st).compile().as_text().count(" copy(")
            steps[name] = bench._stepper(update, st, jax.random.key(2), 1)
        r = interleaved_rates(steps, 3.0 if b == 256 else 6.0, 7)
        out[str(b)] = {"updates_per_s": {k: round(v, 2) for k, v in r.items()}, "new_over_old": round(r["new"] / r["old"], 3),
                       "copy_kernels": copies}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
