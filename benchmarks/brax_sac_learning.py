"""brax's SAC trainer on our simulator (gtsjax.env.brax_env), scored like our learning benchmark.

Stage-1 training (racing reward, no opponents) on `expressway` with brax 0.14.2's
`brax.training.agents.sac.train`, set as close to our `cpu` preset as brax's options allow, then
every checkpoint timed with our time trial (the in-training evaluation of `gtsjax train`: 2 cars
from rest, 2.2 laps) and the last one as `gtsjax eval` does (4 cars). Prints and writes the
wall-clock time to the first completed lap and to a clean lap faster than the built-in AI, so a
row sits beside our SAC's in docs/results.md.

    python benchmarks/brax_sac_learning.py --minutes 30 --seed 0 --out runs/brax_sac

Same as the cpu preset: 16 cars, batch 256, 2 updates per env step, lr 1e-3, gamma 0.99, tau
0.005, reward x 0.1, buffer 300,000, no update before 8,000 transitions (brax's
`min_replay_size`), 1,000-step episodes with fresh random starts (`wrap_fresh_starts`),
c_w = 0.02 with the 0.2 m wall margin, 2 x 256 networks. brax's own (no option for them): the
first 8,000 transitions come from the untrained policy (ours: uniform random actions),
temperature from 1.0 (ours 0.2) with Adam at 3e-4 (ours at lr), entropy target -0.5 x 2 = -1
(ours -4), observation normalisation by running statistics (ours: a fixed z-score from AI
rollouts), every car exploring (ours: 4 of 16 on the noise-free policy), a time-limit
transition left out of the critic loss (ours bootstraps from the final observation), the
temperature, critic and actor updates one after another (ours in one pass). `elapsed_s` of a checkpoint is the
wall time since `train()` began less that checkpoint's own brax evaluation, as our loop's metrics
rows read its clock before their evaluation (earlier evaluations are in both).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")


class _TimeUp(Exception):
    pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="training wall-clock budget")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/brax_sac", help="folder; the run goes to OUT/seedS")
    ap.add_argument("--evals", type=int, default=150, help="checkpoints over --max-transitions")
    ap.add_argument("--max-transitions", type=int, default=3_000_000,
                    help="brax's num_timesteps (training stops at --minutes first)")
    ap.add_argument("--overwrite", action="store_true", help="replace a run already in OUT/seedS")
    a = ap.parse_args(argv)
    from gtsjax.rl.train import PRESETS

    cfg = PRESETS["cpu"]
    warmup = cfg.start_steps  # brax's min_replay_size
    if not (math.isfinite(a.minutes) and a.minutes > 0) or a.evals < 2 or a.max_transitions <= warmup:
        print(f"brax_sac_learning: --minutes must be > 0, --evals >= 2, --max-transitions > {warmup:,} "
              "(the replay warm-up)", file=sys.stderr)
        return 2
    run = Path(a.out) / f"seed{a.seed}"
    if run.is_file() or (run.is_dir() and any(run.iterdir()) and not a.overwrite):
        print(f"brax_sac_learning: {run} holds a run; --overwrite replaces it", file=sys.stderr)
        return 1

    import jax
    import jax.numpy as jnp

    from gtsjax.env.brax_env import BraxEnv, quiet_stdout, wrap_fresh_starts
    from gtsjax.evaluation import time_trial
    from gtsjax.opponents import reference_laps
    from gtsjax.rl.loop import stage1_only
    from gtsjax.track import get_track

    with quiet_stdout():
        from brax.training import checkpoint as brax_ckpt
        from brax.training.agents.sac import networks as sac_networks
        from brax.training.agents.sac import train as brax_sac

    track = get_track("expressway")
    reward = stage1_only(cfg).reward  # the reward `gtsjax train --preset cpu` trains with
    env = BraxEnv(track=track, reward=reward, vehicle=cfg.vehicle(), substeps=cfg.substeps)
    ref = reference_laps(track, cfg.substeps, cfg.vehicle())
    ai = ref["ai_lap_time_s"]

    t0 = time.perf_counter()
    marks = []  # (env steps, wall s since train() began, brax's eval episode reward)

    def progress(step, metrics):
        wall = time.perf_counter() - t0
        # the clock as this checkpoint was saved, before brax evaluated it
        marks.append((int(step), wall - float(metrics.get("eval/epoch_eval_time", 0.0)),
                      float(metrics.get("eval/episode_reward", float("nan")))))
        rate = step / max(wall, 1e-9)
        print(f"[brax sac] {step:>9,d} transitions  {wall:7.0f} s  {rate:6.0f} transitions/s  "
              f"eval reward {marks[-1][2]:8.1f}  left {max(0.0, 60 * a.minutes - wall):5.0f} s",
              file=sys.stderr, flush=True)
        if step > 0 and wall >= 60.0 * a.minutes:  # step 0 (before training) has no checkpoint
            raise _TimeUp

    if run.exists():  # --overwrite: the old run goes only now that the new one is set up
        shutil.rmtree(run)
    run.mkdir(parents=True)
    ckpt_dir = (run / "checkpoints").resolve()
    try:
        brax_sac.train(
            environment=env, num_timesteps=a.max_transitions, episode_length=cfg.episode_steps,
            wrap_env_fn=wrap_fresh_starts, num_envs=cfg.n_groups, num_eval_envs=4,
            learning_rate=cfg.lr, discounting=cfg.gamma, seed=a.seed, batch_size=cfg.batch_size,
            num_evals=a.evals, normalize_observations=True, reward_scaling=cfg.reward_scale,
            tau=cfg.tau, min_replay_size=cfg.start_steps, max_replay_size=cfg.buffer_size,
            grad_updates_per_step=cfg.updates_per_step, deterministic_eval=True,
            progress_fn=progress, checkpoint_logdir=str(ckpt_dir))
    except _TimeUp:
        pass

    # Every checkpoint through our time trial (steps are the folder names brax gives them).
    steps = sorted(int(p.name) for p in ckpt_dir.iterdir() if p.name.isdigit()) if ckpt_dir.is_dir() else []
    if not steps:
        print(f"brax_sac_learning: brax saved no checkpoint in {ckpt_dir}", file=sys.stderr)
        return 1
    config = brax_ckpt.load_config(ckpt_dir / f"{steps[0]:012d}" / "sac_network_config.json")
    make_policy = sac_networks.make_inference_fn(brax_ckpt.get_network(config, sac_networks.make_sac_networks))
    scale = jnp.array([float(env.params.vehicle.max_steer), 1.0], jnp.float32)

    def apply(pp, obs):  # one function for every checkpoint: the time trial compiles once
        return make_policy(pp, deterministic=True)(obs, jax.random.PRNGKey(0))[0] * scale

    wall_at = {s: w for s, w, _ in marks}
    rows = []
    for s in steps:
        pp = brax_ckpt.load(ckpt_dir / f"{s:012d}")
        ev = time_trial(track, apply, pp, n_cars=2, laps=2.2, vehicle=cfg.vehicle(), substeps=cfg.substeps)
        rows.append({"transitions": s, "elapsed_s": round(wall_at.get(s, float("nan")), 1),
                     "eval_lap_s": ev["lap_time_s"], "eval_clean_lap_s": ev["best_clean_lap_s"],
                     "eval_wall_s": ev["best_lap_wall_contact_s"], "completed_laps": ev["completed_laps"]})
    with open(run / "evals.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    final = time_trial(track, apply, brax_ckpt.load(ckpt_dir / f"{steps[-1]:012d}"), n_cars=4, laps=2.2,
                       vehicle=cfg.vehicle(), substeps=cfg.substeps)
    first = next((r["elapsed_s"] for r in rows if r["eval_lap_s"] is not None), None)
    beat = next((r["elapsed_s"] for r in rows if r["eval_clean_lap_s"] and r["eval_clean_lap_s"] < ai), None)
    summary = {"impl": "brax 0.14.2 SAC on gtsjax.env.brax_env", "seed": a.seed,
               "minutes": a.minutes, "transitions": steps[-1], "train_s": round(marks[-1][1], 1),
               "time_to_first_lap_s": first, "time_to_beat_ai_clean_s": beat,
               "best_eval_clean_lap_s": min((r["eval_clean_lap_s"] for r in rows if r["eval_clean_lap_s"]),
                                            default=None),
               "final": {k: final[k] for k in ("lap_time_s", "best_clean_lap_s", "clean_laps",
                                               "completed_laps", "wall_contact_per_lap_s")},
               "ai_lap_time_s": ai, "qss_lap_time_s": ref.get("qss_lap_time_s"),
               "jax_backend": jax.default_backend(), "evals": len(rows)}
    (run / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
