"""`gtsjax train` and `gtsjax eval`."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path


def register(sub):
    t = sub.add_parser("train", help="train SAC/TD3 (presets: cpu, paper, smoke)")
    t.add_argument("--preset", choices=["cpu", "paper", "smoke"], default="cpu")
    t.add_argument("--algo", choices=["sac", "td3"], default=None, help="override the preset's algorithm")
    _track_args(t, "expressway")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.safetensors")
    t.add_argument("--overwrite", action="store_true",
                   help="replace the run in --out (its checkpoint, policies, metrics, tb/); without it "
                        "and --resume, a folder that holds a run is refused")
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--total-steps", type=int, default=None, help="override total transitions")
    t.add_argument("--batch-size", type=int, default=None, metavar="B",
                   help="transitions per gradient update (default: the preset's; cpu 256, paper 4096)")
    t.add_argument("--n-step", type=int, default=None, metavar="N",
                   help="rewards summed into each critic target before it bootstraps (default: the "
                        "preset's: cpu 3; paper 1, the paper's one-step target)")
    t.add_argument("--minutes", type=float, default=None, help="stop after this much training time")
    t.add_argument("--stop-at", type=int, default=None, metavar="N",
                   help="stop (saved) after the chunk that reaches N transitions; --resume goes on")
    t.add_argument("--fork-from", default=None, metavar="DIR",
                   help="start this new run from DIR's checkpoint: same options, and the same stages "
                        "up to the one DIR's run has reached (e.g. --curriculum agent3 from an agent2 "
                        "run at 2/3 of --total-steps, where stage 3 starts)")
    t.add_argument("--curriculum", choices=["none", "agent1", "agent2", "agent3", "standard"],
                   default="none", help="paper curriculum: agent1 two stages (total-steps split 1:1), agent2/agent3 three (1:1:1), "
                        "standard one stage of the overtaking reward")
    t.add_argument("--c-w", type=float, default=None,
                   help="wall-contact weight c_w of Eq. (1) for stage-1 training (default: the preset's; "
                        "paper 0.005, cpu preset 0.02)")
    t.add_argument("--c-w-after", default=None, metavar="N:W",
                   help="stage-1 training: from transition N on, use c_w = W (no exploration reset)")
    t.add_argument("--wall-margin", type=float, default=None, metavar="M",
                   help="stage-1 training: charge Eq. (1)'s wall penalty also when the car ends a step "
                        "closer than M metres to a wall (default: the preset's; paper 0 = contact only)")
    t.add_argument("--target-entropy", default=None, metavar="H | H_STEER,H_THROTTLE",
                   help="SAC entropy target (default: the preset's; cpu -4, paper -2 = minus the action "
                        "dimension); two comma-separated values give the steering and the throttle/brake "
                        "each its own temperature, e.g. --target-entropy=-2.5,-1.5 (write it with '=')")
    t.add_argument("--lr-end", type=float, default=None,
                   help="SAC: decay the actor/critic learning rate linearly to this over --total-steps "
                        "(default: constant, as in the paper)")
    t.add_argument("--greedy-egos", type=int, default=None, metavar="N",
                   help="N learning cars act with the deterministic policy (default: the preset's; cpu 4, "
                        "paper 0 = all explore)")
    t.add_argument("--wall-friction", type=float, default=None, metavar="MU",
                   help="scrape friction of the wall contact in training and its evaluations: along-wall "
                        "speed lost per unit of normal speed change (default: the car's 0.15, assumed)")
    # the values of networks.MATMUL_DTYPES, written out: importing it would load jax for --help
    t.add_argument("--matmul-dtype", choices=["float32", "bfloat16"], default=None,
                   help="products of the learner's wide layers in its updates (default: the preset's, "
                        "float32); bfloat16: mixed precision, float32 accumulation and parameters, "
                        "faster on CPUs with AMX/AVX512-BF16 (slower without); --resume needs the same value")
    t.add_argument("--substeps", type=int, default=None, metavar="N",
                   help="physics substeps per 0.1 s step (default: the env's, 5); runs saved before "
                        "the option existed ran 10, so --resume of one needs --substeps 10")
    t.add_argument("--keep-snapshots", action="store_true",
                   help="also write the policy of every training evaluation to DIR/snapshots/ "
                        "(~0.37 MB each at 2 x 256; changes nothing in the training); --resume of a run "
                        "that keeps them keeps them, given or not")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(fn=cmd_train)

    e = sub.add_parser("eval", help="evaluate a trained policy: best flying lap")
    e.add_argument("dir", help="run directory (or a policy.safetensors file)")
    _track_args(e, None)
    e.add_argument("--cars", type=int, default=4)
    e.add_argument("--scenario", choices=["time-trial", "A", "B"], default="time-trial",
                   help="A/B: five AI cars ahead, 50/200 m apart (the paper's overtaking metrics)")
    e.add_argument("--runs", type=int, default=10, help="A/B: repetitions (paper: 10)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(fn=cmd_eval)

    a = sub.add_parser("average", help="average the actor parameters of a run's policy snapshots "
                                       "(train --keep-snapshots) into one policy file")
    a.add_argument("paths", nargs="+", metavar="PATH",
                   help="a run directory (its snapshots/), a snapshots folder, or policy files")
    a.add_argument("--last", type=int, default=None, metavar="K",
                   help="average the K newest (by name: training order) of the files found (default: all)")
    a.add_argument("--out", required=True, help="the policy file to write (refused if it exists)")
    a.set_defaults(fn=cmd_average)


def _track_args(p, default):
    g = p.add_mutually_exclusive_group()
    g.add_argument("--track", default=default,
                   help="track name ('expressway', 'procedural:SEED'); eval: defaults to the training track")
    g.add_argument("--track-file", default=None, help="TUMFTM CSV file")


def _positive(args, *names):
    from gtsjax.cli import UserError

    for n in names:
        v = getattr(args, n)
        if v is not None and not (v > 0 and math.isfinite(v)):  # NaN fails every comparison
            raise UserError(f"--{n.replace('_', '-')} must be a finite number > 0, got {v}")


def parse_target_entropy(text: str) -> float | tuple[float, ...]:
    """'-4' -> -4.0 (one summed target); '-2.5,-1.5' -> (-2.5, -1.5) (steering, throttle/brake)."""
    from gtsjax.cli import UserError
    from gtsjax.rl.networks import GTS_ACTION_SCALE

    n_act = len(GTS_ACTION_SCALE)
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (1, n_act) or not all(math.isfinite(v) for v in vals):
        raise UserError(f"--target-entropy must be one finite number (the summed target) or {n_act} "
                        f"comma-separated ones (steering,throttle), got {text!r}")
    return vals[0] if len(vals) == 1 else tuple(vals)


def _cfg(args):
    from gtsjax.cli import UserError, check_count
    from gtsjax.rl.train import PRESETS

    cfg = PRESETS[args.preset]
    sac = (args.algo or cfg.algo) == "sac"
    over = {}
    if args.algo:
        over["algo"] = args.algo
    if args.seed is not None:
        if not -2**63 <= args.seed < 2**63:  # what jax.random.key takes (int64)
            raise UserError(f"--seed must fit a 64-bit signed integer, got {args.seed}")
        over["seed"] = args.seed
    if args.total_steps is not None:
        over["total_steps"] = args.total_steps
    check_count("--batch-size", args.batch_size)
    if args.batch_size is not None:
        if args.batch_size > cfg.buffer_size:
            raise UserError(f"--batch-size must be at most the preset's replay capacity {cfg.buffer_size:,}, "
                            f"got {args.batch_size:,}")
        over["batch_size"] = args.batch_size
    check_count("--n-step", args.n_step)
    if args.n_step is not None:
        over["n_step"] = args.n_step
    if args.curriculum != "none":
        over["n_opponents"] = max(cfg.n_opponents, 1)
        # The curriculum's stages carry the paper's reward; the config records that (and so
        # resumes runs saved before the cpu preset had a margin).
        over["stage1_wall_margin"] = 0.0
    if args.target_entropy is not None:
        if not sac:
            raise UserError("--target-entropy is a SAC setting; this run uses TD3")
        over["target_entropy"] = parse_target_entropy(args.target_entropy)
    if args.greedy_egos is not None:
        if not 0 <= args.greedy_egos < cfg.n_groups:
            raise UserError(f"--greedy-egos must be in [0, {cfg.n_groups}) (the preset's learning cars), "
                            f"got {args.greedy_egos}")
        over["greedy_egos"] = args.greedy_egos
    if args.lr_end is not None:
        if not sac:
            raise UserError("--lr-end is a SAC setting; this run uses TD3")
        if not (math.isfinite(args.lr_end) and 0 < args.lr_end <= cfg.lr):
            raise UserError(f"--lr-end must be in (0, lr = {cfg.lr}], got {args.lr_end}")
        over["lr_end"] = args.lr_end
    if args.wall_margin is not None:
        if args.curriculum != "none":
            raise UserError("--wall-margin sets the stage-1 reward; a --curriculum carries the paper's")
        if not (math.isfinite(args.wall_margin) and args.wall_margin >= 0):
            raise UserError(f"--wall-margin must be a finite number >= 0 (metres), got {args.wall_margin}")
        over["stage1_wall_margin"] = args.wall_margin
    if args.matmul_dtype is not None:
        over["matmul_dtype"] = args.matmul_dtype
    if args.wall_friction is not None:
        if not (math.isfinite(args.wall_friction) and args.wall_friction >= 0):
            raise UserError(f"--wall-friction must be a finite number >= 0, got {args.wall_friction}")
        over["wall_friction"] = args.wall_friction
    check_count("--substeps", args.substeps)
    if args.substeps is not None:
        over["substeps"] = args.substeps
    return dataclasses.replace(cfg, **over)


def _weight_ok(w: float) -> bool:
    """A reward weight the float32 reward can carry: finite and >= 0 (inf * 0 contact = NaN)."""
    import numpy as np

    return 0 <= w <= float(np.finfo(np.float32).max)  # False for NaN and inf


def _wall_weight_stages(args, cfg):
    """Stage-1 stages from --c-w / --c-w-after, or None when neither is given."""
    total = cfg.total_steps
    if args.c_w is None and args.c_w_after is None:
        return None
    import dataclasses

    from gtsjax.cli import UserError
    from gtsjax.curriculum import Stage
    from gtsjax.rl.loop import stage1_only

    if args.curriculum != "none":
        raise UserError("--c-w / --c-w-after: each sets the stage-1 weight; a --curriculum carries "
                        "the paper's weights")
    if args.c_w is not None and not _weight_ok(args.c_w):
        raise UserError(f"--c-w must be a finite number >= 0, got {args.c_w}")
    first = stage1_only(cfg)  # the preset's c_w unless --c-w
    if args.c_w is not None:
        first = dataclasses.replace(first, c_w=args.c_w)
    if args.c_w_after is None:
        return [first]
    try:
        n_s, w_s = args.c_w_after.split(":")
        n_after, w_after = int(n_s), float(w_s)
    except ValueError:
        raise UserError(f"--c-w-after must be N:W (transitions:weight), got {args.c_w_after!r}") from None
    if not (0 < n_after < total and _weight_ok(w_after)):
        raise UserError(f"--c-w-after: need 0 < N < total steps ({total}) and a finite W >= 0, "
                        f"got {args.c_w_after}")
    # The late stage is the first with another weight; every other field (the margin too) carries over.
    return [dataclasses.replace(first, transitions=n_after),
            dataclasses.replace(first, name="stage1-late", transitions=total - n_after, c_w=w_after,
                                reset_exploration=False)]


def cmd_train(args):
    from gtsjax.cli import UserError
    from gtsjax.curriculum import paper_curriculum, standard_sac
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    _positive(args, "total_steps", "minutes", "stop_at")
    cfg = _cfg(args)
    spec = args.track_file or args.track
    track = get_track(spec)
    stages = None
    third = cfg.total_steps // 3
    if args.curriculum == "standard":
        stages = standard_sac(cfg.total_steps)
    elif args.curriculum in ("agent1",):
        stages = paper_curriculum(cfg.total_steps // 2, cfg.total_steps - cfg.total_steps // 2, agent=1)
    elif args.curriculum in ("agent2", "agent3"):
        stages = paper_curriculum(third, third, cfg.total_steps - 2 * third, agent=int(args.curriculum[-1]))
    stages = _wall_weight_stages(args, cfg) or stages
    if args.resume and args.overwrite:
        raise UserError("--resume continues the run in --out and --overwrite replaces it: give one")
    if args.resume and args.fork_from:
        raise UserError("--resume continues the run in --out and --fork-from starts a new one: give one")
    summary = train(cfg, track, args.out, stages=stages, resume=args.resume, track_spec=spec,
                    overwrite=args.overwrite, stop_at=args.stop_at, fork_from=args.fork_from,
                    progress=not args.no_progress, keep_snapshots=args.keep_snapshots,
                    time_limit_s=None if args.minutes is None else 60.0 * args.minutes)
    print(json.dumps(summary))


def evaluate_dir(run_dir, track=None, cars: int = 4) -> dict:
    from gtsjax.evaluation import time_trial
    from gtsjax.rl.policy import load_policy
    from gtsjax.rl.train import trained_substeps, trained_vehicle
    from gtsjax.track import get_track

    apply, pparams, meta = load_policy(run_dir)
    track = get_track(track or meta.get("track", "expressway"))
    substeps = trained_substeps(meta)
    vehicle = trained_vehicle(meta)
    res = time_trial(track, apply, pparams, n_cars=cars, laps=2.2, vehicle=vehicle,
                     substeps=substeps)
    res["track"] = track.name
    res["substeps"] = substeps  # the physics the policy was trained and is timed with
    res["transitions"] = meta.get("transitions")
    res["trained_s"] = round(float(meta.get("elapsed_s", 0.0)), 1)
    from gtsjax.opponents import reference_laps

    try:
        ref = reference_laps(track, substeps, vehicle)  # the AI and QSS in the policy's car
    except Exception as e:  # noqa: BLE001 - the policy's result must not be lost to a reference failure
        res["reference_error"] = f"{type(e).__name__}: {e}"
        return res
    res["ai_lap_time_s"] = ref.get("ai_lap_time_s")
    res["qss_lap_time_s"] = ref.get("qss_lap_time_s")
    return res


def evaluate_overtaking(run_dir, scenario: str, runs: int = 10, track=None) -> dict:
    """Settings A/B: `runs` repetitions from different starts; the paper's four metrics."""
    import jax.numpy as jnp

    from gtsjax.env import Env
    from gtsjax.evaluation import overtaking, overtaking_summary
    from gtsjax.rl.policy import load_policy
    from gtsjax.rl.train import trained_substeps, trained_vehicle
    from gtsjax.track import get_track

    apply, pparams, meta = load_policy(run_dir)
    track = get_track(track or meta.get("track", "expressway"))
    env = Env.for_track(track, n_sims=1, n_egos=runs, n_opponents=5, substeps=trained_substeps(meta))
    params = env.default_params(track, scenario=scenario, max_steps=100000, vehicle=trained_vehicle(meta))
    params = params.replace(scenario=params.scenario.replace(ego_speed=jnp.full(2, 20.0, jnp.float32)))
    res = overtaking(apply, pparams, params, env, steps=3000)
    return {"summary": overtaking_summary(res["runs"], scenario), **res}


def snapshot_files(paths) -> list:
    """The policy files `gtsjax average` reads from `paths` (run directories' snapshots/, snapshot
    folders, or files), each folder's in name order."""
    from pathlib import Path

    from gtsjax.cli import UserError
    from gtsjax.rl.loop import SNAPSHOTS

    files = []
    for p in map(Path, paths):
        if p.is_dir():
            d = p / SNAPSHOTS if (p / SNAPSHOTS).is_dir() else p
            found = sorted(d.glob("policy_[0-9]*.safetensors"))  # snapshot_name's, not a run's other files
            if not found:
                raise UserError(f"{d}: no policy snapshots (policy_<transitions>.safetensors) here; "
                                "train with --keep-snapshots, or name policy files")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise UserError(f"{p}: no such file or folder")
    seen = {}
    for f in files:  # one file twice would weigh it double in the mean without a word
        if f.resolve() in seen:
            raise UserError(f"{f}: given twice (also as {seen[f.resolve()]}); name each policy once")
        seen[f.resolve()] = f
    return files


def cmd_average(args):
    from gtsjax.cli import UserError
    from gtsjax.rl.policy import average_policies

    files = snapshot_files(args.paths)
    if args.last is not None:
        if not 1 <= args.last <= len(files):
            raise UserError(f"--last {args.last}: expected 1 to {len(files)}, the files found")
        files = files[-args.last:]
    meta = average_policies(files, args.out)
    print(json.dumps({"out": args.out, "averaged_from": meta["averaged_from"],
                      "transitions": meta.get("transitions")}))


def cmd_eval(args):
    _positive(args, "cars", "runs")
    if args.scenario != "time-trial":
        res = evaluate_overtaking(args.dir, args.scenario, args.runs, args.track_file or args.track)
        print(json.dumps(res) if args.json else json.dumps(res, indent=2))
        return
    res = evaluate_dir(args.dir, args.track_file or args.track, args.cars)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
