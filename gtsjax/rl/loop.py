"""Host side of training: chunks, progress, metrics (CSV + TensorBoard), evaluation, checkpoints.

Run directory layout:
  config.json          the TrainConfig, track and stage list
  metrics.csv          one row per chunk
  tb/                  TensorBoard event files
  checkpoint.safetensors  the whole TrainState (atomic write; resume is bit-exact)
  policy.safetensors   the deterministic policy + normaliser (what `gtsjax eval` loads)
  policy_best_clean.safetensors  the policy of the training evaluation with the fastest lap
                       without wall contact so far (written when one is found; `gtsjax eval
                       DIR/policy_best_clean.safetensors` re-evaluates it)
  eval.json            the last evaluation
  snapshots/           with `keep_snapshots`: the policy at every training evaluation,
                       `policy_<transitions, 10 digits>.safetensors`, each with that evaluation in
                       its metadata (`gtsjax eval FILE` re-evaluates one)

A run can also start from another run's checkpoint (`fork_from`) when its own stages would have
run every chunk that run ran (`_check_fork_stages`): Agent2 forked from Agent1 within their
common stage 1, and Agent3 from Agent2 at the start of stage 3, give the bits of runs of their
own (tests/test_train.py) for 6/9 of the training.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import io
import math
import os
import shutil
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # no flock (Windows): runs are not guarded against a second writer
    fcntl = None

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax import atomic
from gtsjax.curriculum import Stage, stage_params
from gtsjax.evaluation import time_trial
from gtsjax.rl import checkpoint
from gtsjax.rl.policy import POLICY_FILE, make_policy_apply, save_policy
from gtsjax.rl.train import LEGACY_SUBSTEPS, TrainConfig, Trainer, TrainState, make_env

CKPT = "checkpoint.safetensors"
BEST_CLEAN = "policy_best_clean.safetensors"
SNAPSHOTS = "snapshots"


def _jsonable(x):
    if dataclasses.is_dataclass(x):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(x).items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    return x


def _with_defaults(saved, defaults: dict):
    """`saved` (a JSON dict) with the keys it lacks taken from `defaults`; anything else as is."""
    return {**defaults, **saved} if isinstance(saved, dict) else saved


def saved_config(config):
    """A checkpoint's saved TrainConfig (JSON form) with the options added since it was written
    at the values that keep the behaviour the run had (e.g. `wall_friction`: None; `substeps`:
    10, the count before the field, not today's default)."""
    return _with_defaults(config, dict(_jsonable(TrainConfig()), substeps=LEGACY_SUBSTEPS))


def saved_stages(stages):
    """A checkpoint's saved stages (JSON form) with the Stage fields added since at their
    defaults (e.g. `wall_margin`: 0, the reward the run had)."""
    if not isinstance(stages, list):
        return stages
    defaults = {f.name: f.default for f in dataclasses.fields(Stage)
                if f.default is not dataclasses.MISSING}
    return [_with_defaults(s, defaults) for s in stages]


def _stage_at(stages, transitions):
    acc = 0
    for i, st in enumerate(stages):
        acc += st.transitions
        if transitions < acc:
            return i
    return len(stages) - 1


def stage1_only(cfg: TrainConfig) -> Stage:
    """The run without a curriculum: stage 1 for cfg.total_steps at the preset's c_w and wall
    margin."""
    return Stage("stage1", cfg.total_steps, "stage1", c_w=cfg.stage1_c_w,
                 wall_margin=cfg.stage1_wall_margin)


#: What a run writes into its folder (`overwrite` removes these and nothing else).
AVERAGED = "policy_avg.safetensors"  # experiments/main.sh's mean of the last snapshots (`gtsjax average`)
RUN_FILES = (CKPT, POLICY_FILE, BEST_CLEAN, AVERAGED, "config.json", "metrics.csv", "eval.json")
#: Locked (flock) while a process trains in the folder; an empty file, left in place.
LOCK_FILE = ".train.lock"


@contextlib.contextmanager
def _run_lock(out: Path, log=print):
    """Held while a run trains in `out`: a second `train` into the same folder (a sweep started
    twice, a --resume of a run that is still going) is refused instead of interleaving the two
    runs' checkpoints and metrics. The lock goes with the process, however it ends.
    Yields whether the lock is held (False without flock: Windows, or a filesystem that refuses it).
    """
    out.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield False
        return
    with open(out / LOCK_FILE, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise checkpoint.CheckpointError(
                f"{out}: another process is training in this folder; wait for it to end or choose "
                "another --out") from None
        except OSError as e:  # e.g. ENOLCK on some network filesystems: train unguarded
            log(f"{out}: no lock on {LOCK_FILE} ({e}); nothing stops a second process training here")
            yield False
            return
        yield True


def _remove_stale_temporaries(out: Path, min_age_s: float = 600.0) -> None:
    """Temporary files of `atomic` writes into this run's files that a killed process left (a
    checkpoint's is ~0.8 GB with a 1e6 buffer). Only called under the run lock; the age check
    also spares a save in flight by a process that took no lock (code from before the lock)."""
    now = time.time()
    hex12 = "[0-9a-f]" * 12  # atomic.py's names: .<file>.<12 hex digits>.tmp
    stale = [p for name in RUN_FILES for p in out.glob(f".{name}.{hex12}.tmp")]
    stale += (out / SNAPSHOTS).glob(f".{SNAPSHOT_GLOB}.{hex12}.tmp")
    for p in stale:
        with contextlib.suppress(FileNotFoundError):
            if now - p.stat().st_mtime >= min_age_s:
                p.unlink()


def train(cfg: TrainConfig, track, out_dir, stages=None, resume: bool = False, progress=True,
          max_chunks: int | None = None, log=print, time_limit_s: float | None = None,
          track_spec: str | None = None, overwrite: bool = False, stop_at: int | None = None,
          fork_from=None, keep_snapshots: bool = False) -> dict:
    """Train per `stages` (default: one racing stage of cfg.total_steps) and return a summary.

    `max_chunks` stops early (tests, resume checks); `time_limit_s` stops after that much
    wall-clock training time; `stop_at` after the chunk that reaches that many transitions (no
    chunk runs if the run is already there). Everything is saved so that `resume=True` continues
    bit-exactly. `fork_from` (a run folder) starts this new run from that run's checkpoint: the
    same config and track, the same stages before the one its last chunk ran with, that one
    perhaps of another length that still holds that chunk (later ones may differ); its metrics,
    TensorBoard events and best clean policy up to the checkpoint are copied, its clock carried
    on, and the fork saved at once. `keep_snapshots` writes the policy of every training
    evaluation to DIR/snapshots/ (it changes nothing in the training; a fork's start there; a resume
    of a run that kept them keeps them, and drops those of chunks after its checkpoint).
    A folder that already holds a run (any of `RUN_FILES`, tb/ or snapshots/) is neither resumed nor
    replaced unless asked: without `resume` it needs `overwrite`, which removes that run's files
    (and nothing else) once the new run is set up. One process at a time trains in a folder
    (`LOCK_FILE`); temporary files a killed run left there are removed.
    """
    out = Path(out_dir)
    if resume and overwrite:
        raise ValueError("train: resume continues the run in out_dir and overwrite replaces it: give one")
    if resume and fork_from is not None:
        raise ValueError("train: resume continues the run in out_dir and fork_from starts a new one: give one")
    src = None if fork_from is None else Path(fork_from)
    if src is not None and src.resolve() == out.resolve():
        raise checkpoint.CheckpointError(f"{out}: a run cannot fork from its own folder (--resume continues it)")
    if src is not None and not (src / CKPT).is_file():  # before the lock, which would make the folder
        raise checkpoint.CheckpointError(f"{src / CKPT}: --fork-from given but there is no checkpoint")
    with _run_lock(out, log) as locked, contextlib.ExitStack() as src_lock:
        if src is not None:  # held until the fork is saved, then released for src's own training
            src_lock.enter_context(_run_lock(src, log))
        if locked:
            _remove_stale_temporaries(out)
        return _train(cfg, track, out, stages, resume, progress, max_chunks, log, time_limit_s, track_spec,
                      overwrite, stop_at, src, src_lock.close, keep_snapshots)


def _train(cfg, track, out: Path, stages, resume, progress, max_chunks, log, time_limit_s, track_spec,
           overwrite, stop_at=None, src: Path | None = None, release_src=lambda: None,
           keep_snapshots: bool = False) -> dict:
    held = [f for f in (*RUN_FILES, "tb", SNAPSHOTS) if (out / f).exists()]
    if held and not resume and not overwrite:
        raise checkpoint.CheckpointError(
            f"{out}: holds a training run ({', '.join(held)}); pass --resume to continue it, "
            "--overwrite to replace it, or choose another --out")
    stages = list(stages) if stages else [stage1_only(cfg)]
    total = sum(s.transitions for s in stages)
    env = make_env(cfg, track)
    trainer = Trainer(cfg, env)
    ckpt_path = out / CKPT
    from gtsjax.opponents.reference import track_hash

    meta = {"config": _jsonable(cfg), "track": track_spec or track.name,
            "track_hash": track_hash(track), "stages": _jsonable(stages),
            "algo": cfg.algo, "hidden": list(cfg.hidden),
            "action_scale": list(cfg.learner_config().action_scale)}
    from gtsjax.opponents.scripted import default_driver_params

    driver_params = default_driver_params(track, cfg.vehicle())  # the opponents drive the learners' car

    def params_for(i):
        return stage_params(env, track, stages[i], driver_params, max_steps=cfg.episode_steps,
                            vehicle=cfg.vehicle())

    summary = {"first_lap_s": None, "best_eval_lap_s": None, "time_to_first_lap_s": None,
               "best_clean_lap_s": None, "time_to_first_clean_lap_s": None,
               "best_clean_lap_at_s": None, "best_clean_transitions": None}
    best_clean_eval = None  # the evaluation that drove summary's best clean lap
    if resume and not ckpt_path.exists():
        raise checkpoint.CheckpointError(f"{ckpt_path}: --resume given but there is no checkpoint")
    forked = src is not None
    continuing = resume or forked  # from a checkpoint: this run's (resume) or another's (fork)
    src = src if forked else out  # the folder whose checkpoint this run continues
    src_ckpt = src / CKPT
    if continuing:
        # Options first: another config can also mean another state layout, whose leaf-shape
        # error would hide the real cause.
        prev = checkpoint.read_metadata(src_ckpt)
        prev = dict(prev, config=saved_config(prev.get("config")), stages=saved_stages(prev.get("stages")))
        for field in ("config", "track_hash") + (() if forked else ("stages",)):
            if prev.get(field) != meta[field]:
                diff = ""
                if field == "config" and isinstance(prev.get(field), dict):
                    diff = " (" + ", ".join(_field_diffs(prev[field], meta[field])) + ")"
                if field == "stages":
                    diff = _stages_diff(prev[field], meta[field])
                raise checkpoint.CheckpointError(
                    f"{src_ckpt}: saved with a different {field.replace('_', ' ')}{diff}; use a new "
                    "--out directory or the same options")
        lineage = {"forked_from": prev["forked_from"]} if "forked_from" in prev else {}
        if forked:
            _check_fork_stages(src_ckpt, prev, meta["stages"], cfg.chunk_steps * cfg.n_groups)
            # Nested, so a fork of a fork names its whole lineage (Agent3 -> Agent2 -> Agent1).
            lineage = {"forked_from": {"dir": str(src), "transitions": prev.get("transitions"), **lineage}}
        meta.update(lineage)  # a resume keeps its own
        template = jax.eval_shape(lambda: trainer.init(jax.random.key(cfg.seed), params_for(0)))
        template = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), template)
        ts = _restore(src_ckpt, template, cfg, log)
        if forked and int(ts.transitions) != prev.get("transitions"):
            raise checkpoint.CheckpointError(f"{src_ckpt}: its header says {prev.get('transitions')!r} "
                                             f"transitions, its state {int(ts.transitions)}")
        log(f"{'forked' if forked else 'resumed'} from {src_ckpt} at {int(ts.transitions)} transitions")
        for field, kind, what in (("elapsed_s", (int, float), "a number of seconds"),
                                  ("summary", dict, "an object"), ("best_clean_eval", (dict, type(None)), "an object")):
            if field in prev and (not isinstance(prev[field], kind) or isinstance(prev[field], bool)):
                raise checkpoint.CheckpointError(
                    f"{src_ckpt}: metadata field '{field}' is {prev[field]!r}; expected {what}")
        elapsed0 = float(prev.get("elapsed_s", 0.0))
        summary.update(prev.get("summary", {}))
        best_clean_eval = prev.get("best_clean_eval")
        # The stage whose parameters the saved chunk ran with: a checkpoint taken at the end of
        # a chunk that crossed into the next stage must still make that switch (and its
        # exploration reset) on resume, as the straight run does before its next chunk.
        applied = prev.get("stage_index", _stage_at(stages, int(ts.transitions)))  # older runs: no key
        if type(applied) is not int or not 0 <= applied < len(stages):
            raise checkpoint.CheckpointError(
                f"{src_ckpt}: metadata field 'stage_index' is {applied!r}; expected an integer "
                f"in 0..{len(stages) - 1}")
    else:
        ts = trainer.init(jax.random.key(cfg.seed), params_for(0))
        elapsed0 = 0.0
    csv_path, src_csv = out / "metrics.csv", src / "metrics.csv"
    # Read (and check) the old rows before anything in the folder changes.
    kept = _rows_up_to(src_csv, int(ts.chunk), log) if continuing and src_csv.exists() else None
    new_csv = kept is None
    if overwrite:
        # Only now, with the new run set up: a failure before this point leaves the old run whole.
        for f in RUN_FILES:
            (out / f).unlink(missing_ok=True)
        shutil.rmtree(out / "tb", ignore_errors=True)
        shutil.rmtree(out / SNAPSHOTS, ignore_errors=True)
    if forked:
        # The source's history up to the checkpoint: its TensorBoard events (the writer below
        # purges what came after) and the best clean policy its summary claims, if any.
        if (src / "tb").is_dir():
            shutil.copytree(src / "tb", out / "tb")
        best = summary.get("best_clean_transitions")
        try:
            if best is not None and checkpoint.read_metadata(src / BEST_CLEAN).get("transitions") == best:
                shutil.copyfile(src / BEST_CLEAN, out / BEST_CLEAN)
        except checkpoint.CheckpointError as e:  # missing or unreadable: the fork goes on without it
            log(f"warning: {src / BEST_CLEAN} not copied ({e})")
    if continuing:
        _repair_best_clean(out, ts, summary, best_clean_eval, _run_meta(meta, ts, elapsed0), log)
    if resume and (out / SNAPSHOTS).is_dir():
        # A run that kept snapshots goes on keeping them (a gap would let `gtsjax average --last K`
        # mix policies of different ages); those of chunks after the checkpoint go, as their
        # metrics rows do: the chunks run again and write them again (the same parameters).
        if not keep_snapshots:
            log(f"{out / SNAPSHOTS}: this run keeps snapshots; the resumed run keeps them too")
        keep_snapshots = True
        for p in (out / SNAPSHOTS).glob(SNAPSHOT_GLOB):
            if snapshot_transitions(p.name) > int(ts.transitions):
                p.unlink()
    atomic.write_text(out / "config.json", json.dumps(meta, indent=2))

    from tensorboardX import SummaryWriter

    # On resume, TensorBoard drops what an earlier process logged after the checkpoint (those
    # chunks run again), as metrics.csv does above.
    # The suffix: tensorboardX names event files by the second they were opened (and truncates a
    # file of that name), so a resume started within the same second would erase the last one's.
    tb = SummaryWriter(str(out / "tb"), purge_step=int(ts.transitions) + 1 if continuing else None,
                       filename_suffix=f".{time.time_ns()}")
    fields = ["chunk", "stage", "transitions", "elapsed_s", "env_steps_per_s", "updates_per_s",
              "reward", "speed_kmh", "wall_frac", "laps", "best_lap_s", "critic_loss", "alpha_steer",
              "alpha_throttle",
              "skipped_updates", "eval_lap_s", "eval_wall_s", "eval_clean_lap_s"]
    if kept is not None:
        # Rows written after the checkpoint was saved are re-run now: drop them (no duplicates),
        # rewriting the file atomically so that a kill here loses none of it.
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=fields)
        w.writeheader()
        w.writerows({k: r.get(k) for k in fields} for r in kept)
        atomic.write_text(csv_path, buf.getvalue(), durable=True)  # on disk before the next checkpoint
    csv_f = open(csv_path, "w" if new_csv else "a", newline="")
    writer = csv.DictWriter(csv_f, fieldnames=fields)
    if new_csv:
        writer.writeheader()

    policy_apply = make_policy_apply(cfg.algo, cfg.learner_config().action_scale)
    per_chunk = cfg.chunk_steps * cfg.n_groups
    n_chunks_total = math.ceil(total / per_chunk)
    stage_i = applied if continuing else 0
    params = params_for(stage_i)
    last_eval = {}
    elapsed = elapsed0
    t_start = time.perf_counter()
    prog = _Progress(n_chunks_total, int(ts.chunk), enabled=progress,
                     deadline=None if time_limit_s is None else t_start + time_limit_s)
    chunks_run = 0
    saved_elapsed = elapsed
    if forked:  # a complete run in its own folder before any chunk runs (and if none does)
        _save(out, ts, dict(meta, summary=summary, stage_index=stage_i, best_clean_eval=best_clean_eval),
              saved_elapsed)
        release_src()
    reached = lambda: stop_at is not None and int(ts.transitions) >= stop_at
    try:
        while int(ts.transitions) < total and not reached():
            i = _stage_at(stages, int(ts.transitions))
            if i != stage_i:
                # Curriculum switch: traced params only (no recompile); keep the buffer,
                # re-initialise the exploration term.
                stage_i, params = i, params_for(i)
                if stages[i].reset_exploration:
                    ts = ts.replace(learner=trainer.reset_exploration(ts.learner, ts.key))
                log(f"curriculum: stage {stages[i].name} from {int(ts.transitions)} transitions")
            t0 = time.perf_counter()
            upd0 = int(ts.learner.step)
            new_best = evaluated = False
            ts, m = trainer.run_chunk(ts, params)
            m = {k: float(v) for k, v in m.items()}
            m["skipped_updates"] = int(ts.learner.n_skipped_updates)
            dt = time.perf_counter() - t0
            elapsed = elapsed0 + time.perf_counter() - t_start
            chunks_run += 1
            row = {"chunk": int(ts.chunk), "stage": stages[stage_i].name,
                   "transitions": int(ts.transitions), "elapsed_s": round(elapsed, 1),
                   "env_steps_per_s": round(per_chunk / dt, 1),
                   "updates_per_s": round((int(ts.learner.step) - upd0) / dt, 1), **m}
            if cfg.eval_every_chunks and int(ts.chunk) % cfg.eval_every_chunks == 0:
                last_eval = time_trial(track, policy_apply, _pparams(ts), n_cars=2, laps=2.2,
                                       vehicle=cfg.vehicle(), substeps=cfg.substeps)
                evaluated = True
                row["eval_lap_s"] = last_eval["lap_time_s"]
                row["eval_wall_s"] = last_eval["best_lap_wall_contact_s"]
                row["eval_clean_lap_s"] = last_eval["best_clean_lap_s"]
                clean = last_eval["best_clean_lap_s"]
                if clean is not None:
                    if summary["time_to_first_clean_lap_s"] is None:
                        summary["time_to_first_clean_lap_s"] = round(elapsed, 1)
                    b = summary["best_clean_lap_s"]
                    if b is None or clean < b:
                        summary["best_clean_lap_s"] = clean
                        summary["best_clean_lap_at_s"] = round(elapsed, 1)
                        summary["best_clean_transitions"] = int(ts.transitions)
                        best_clean_eval, new_best = last_eval, True
                if last_eval["lap_time_s"] is not None:
                    if summary["time_to_first_lap_s"] is None:
                        summary["time_to_first_lap_s"] = round(elapsed, 1)
                        summary["first_lap_s"] = last_eval["lap_time_s"]
                    b = summary["best_eval_lap_s"]
                    summary["best_eval_lap_s"] = last_eval["lap_time_s"] if b is None else min(b, last_eval["lap_time_s"])
                atomic.write_text(out / "eval.json", json.dumps(last_eval, indent=2))
            writer.writerow({k: row.get(k) for k in fields})
            csv_f.flush()
            for k, v in row.items():
                if isinstance(v, (int, float)) and v is not None and np.isfinite(v):
                    tb.add_scalar(k, v, int(ts.transitions))
            prog.update(row)
            save_every = max(1, cfg.eval_every_chunks or 4)  # every evaluated chunk saves (new_best below)
            done = int(ts.transitions) >= total
            stop = (max_chunks is not None and chunks_run >= max_chunks) or (
                time_limit_s is not None and elapsed - elapsed0 >= time_limit_s) or reached()
            if done or stop or int(ts.chunk) % save_every == 0:
                # On disk before the checkpoint that counts these rows (a power loss then cannot
                # leave the checkpoint ahead of the log).
                os.fsync(csv_f.fileno())
                # The clock as of now, this chunk's evaluation included: a resumed run then counts
                # the time a straight run would have (the row above was stamped before it).
                saved_elapsed = elapsed0 + time.perf_counter() - t_start
                if keep_snapshots and evaluated:
                    # Before the checkpoint: a stop between the two re-runs this chunk on resume,
                    # which writes the same snapshot again (after it, the snapshot would be lost).
                    _save_snapshot(out, ts, _run_meta(meta, ts, saved_elapsed), last_eval)
                _save(out, ts, dict(meta, summary=summary, stage_index=stage_i,
                                    best_clean_eval=best_clean_eval), saved_elapsed)
                if new_best:
                    # Kept so the claim can be re-checked: the policy that drove that lap. After
                    # the checkpoint whose summary claims it, so that a stop between the two saves
                    # leaves the checkpoint's own actor to rewrite it from (_repair_best_clean).
                    _save_best_clean(out, ts, _run_meta(meta, ts, saved_elapsed), best_clean_eval)
            if stop:
                break
    finally:
        prog.close()
        csv_f.close()
        tb.close()
    # The clock of the last save (the last chunk always saves): the checkpoint's and policy's.
    summary.update({"transitions": int(ts.transitions), "chunks": int(ts.chunk),
                    "elapsed_s": round(saved_elapsed, 1), "last_eval": last_eval})
    return summary


def _restore(ckpt_path: Path, template: TrainState, cfg: TrainConfig, log=print) -> TrainState:
    """The checkpoint as a TrainState like `template`; a SAC run saved before the actor's optimiser
    had two Adam groups (one `optax.adam`, leaf `...actor_opt_state[0].count`) is restored into
    that layout and converted (`sac.upgrade_actor_opt_state`), so it resumes as it would have."""
    names = checkpoint.leaf_names(ckpt_path)
    if cfg.algo != "sac" or not any(n.endswith(".actor_opt_state[0].count") for n in names):
        return checkpoint.restore(ckpt_path, template)
    from gtsjax.rl import sac

    lcfg = cfg.learner_config()
    old = template.learner.replace(
        actor_opt_state=sac.legacy_actor_opt_state(template.learner.actor_params, lcfg))
    ts = checkpoint.restore(ckpt_path, template.replace(learner=old))
    try:
        upgraded = sac.upgrade_actor_opt_state(ts.learner.actor_opt_state, ts.learner.actor_params, lcfg)
    except ValueError as e:
        raise checkpoint.CheckpointError(f"{ckpt_path}: the one-group actor optimiser state cannot be "
                                         f"converted ({e})") from None
    log(f"{ckpt_path}: actor optimiser saved as one Adam group; converted to the two-group layout")
    return ts.replace(learner=ts.learner.replace(actor_opt_state=upgraded))


def _check_fork_stages(src_ckpt: Path, prev: dict, given: list, per_chunk: int) -> None:
    """A fork must be able to have run every chunk its source ran: the stages before the one the
    source's last chunk ran with (`stage_index`) the same, that one the same but perhaps of
    another length, still long enough in `given` to hold the start of that last chunk. Later
    stages may differ. (The paper's Agent2 can fork from Agent1 within their common stage 1,
    Agent3 from Agent2 within their common stages 1-2.)"""
    saved, i, t = prev.get("stages"), prev.get("stage_index"), prev.get("transitions")
    if not (isinstance(saved, list) and type(i) is int and 0 <= i < len(saved) and type(t) is int
            and all(isinstance(st, dict) for st in saved)):
        raise checkpoint.CheckpointError(f"{src_ckpt}: its metadata names no stage list, stage index "
                                         f"and transitions to fork from (stage_index {i!r})")
    but_length = lambda st: {k: v for k, v in st.items() if k != "transitions"}
    start = sum(st.get("transitions", 0) for st in saved[:i])  # where stage i begins in both lists
    if len(given) <= i or saved[:i] != given[:i] or but_length(saved[i]) != but_length(given[i]):
        cut = lambda sts: [*sts[:i], but_length(sts[i])] if len(sts) > i else sts
        diff = _stages_diff(cut(saved), cut(given))
        raise checkpoint.CheckpointError(
            f"{src_ckpt}: its run reached stage {i + 1} ({saved[i].get('name')}); a fork must keep "
            + ("" if i == 0 else "stage 1 as it was and " if i == 1 else f"stages 1-{i} as they were and ")
            + f"stage {i + 1} but for its length{diff}")
    if t - per_chunk >= start + given[i]["transitions"]:
        raise checkpoint.CheckpointError(
            f"{src_ckpt}: its last chunk began at transition {t - per_chunk}, at or after the end of "
            f"the fork's stage {i + 1} ({start + given[i]['transitions']}): fork from an earlier "
            "checkpoint (--stop-at)")
    if t - per_chunk < start:  # a stage index that does not fit the transitions (a run resumed
        # from a checkpoint older than the stage index, whose switch may have come late)
        raise checkpoint.CheckpointError(
            f"{src_ckpt}: its last chunk began at transition {t - per_chunk}, before its stage "
            f"{i + 1} ({saved[i].get('name')}) begins at {start}: not a checkpoint to fork from")


def _save_evaluated_policy(folder: Path, name: str, ts: TrainState, run_meta: dict, ev: dict) -> None:
    """The state's policy, with the evaluation it drove in its metadata (`gtsjax eval` re-checks it)."""
    save_policy(folder, ts.learner.actor_params, ts.norm, dict(run_meta, eval=ev), name=name)


def _save_best_clean(out: Path, ts: TrainState, run_meta: dict, ev: dict) -> None:
    _save_evaluated_policy(out, BEST_CLEAN, ts, run_meta, ev)


def snapshot_name(transitions: int) -> str:
    """File name, in DIR/snapshots/, of the policy evaluated after `transitions` transitions
    (zero-padded, so that names sort in training order)."""
    return f"policy_{int(transitions):010d}.safetensors"


#: What `snapshot_name` writes, as a glob pattern.
SNAPSHOT_GLOB = f"policy_{'[0-9]' * 10}.safetensors"


def snapshot_transitions(name: str) -> int:
    """The transitions in a `snapshot_name`."""
    return int(name[len("policy_"):-len(".safetensors")])


def _save_snapshot(out: Path, ts: TrainState, run_meta: dict, ev: dict) -> None:
    (out / SNAPSHOTS).mkdir(exist_ok=True)
    _save_evaluated_policy(out / SNAPSHOTS, snapshot_name(int(ts.transitions)), ts, run_meta, ev)


def _repair_best_clean(out: Path, ts: TrainState, summary: dict, ev, run_meta: dict, log=print) -> None:
    """Rewrites DIR/policy_best_clean from the restored state when the checkpoint's summary claims
    a best clean lap driven at the checkpoint's own transitions and the file is not that policy
    (the process stopped between the checkpoint's save and the file's)."""
    at = summary.get("best_clean_transitions")
    if at is None or at != int(ts.transitions) or not isinstance(ev, dict):
        return
    try:
        have = checkpoint.read_metadata(out / BEST_CLEAN).get("transitions")
    except (OSError, checkpoint.CheckpointError):
        have = None
    if have != at:
        _save_best_clean(out, ts, run_meta, ev)
        log(f"{out / BEST_CLEAN}: rewritten from the checkpoint's actor (it held the policy of "
            f"{have!r} transitions, the checkpoint's best clean lap was driven at {at})")


def _rows_up_to(csv_path: Path, chunk: int, log=print) -> list[dict]:
    """The rows of a run's metrics.csv whose `chunk` is <= chunk; a clear error for a bad file, a
    warning when chunks 1..chunk are not each there once (the run goes on: the log is not state)."""
    kept = []
    with open(csv_path, newline="") as f:
        reader = csv.DictReader(f)
        for r in reader:
            try:
                c = int(r["chunk"])
            except (KeyError, TypeError, ValueError):
                raise checkpoint.CheckpointError(
                    f"{csv_path}: line {reader.line_num}: field 'chunk' is {r.get('chunk')!r}; expected "
                    "an integer (move the file away to resume without it)") from None
            if c <= chunk:
                kept.append(r)
    have = [int(r["chunk"]) for r in kept]
    if have != list(range(1, chunk + 1)):
        missing = sorted(set(range(1, chunk + 1)) - set(have))
        what = (f"lacks {len(missing)} of chunks 1-{chunk} (the first: {missing[0]})" if missing
                else f"holds chunks 1-{chunk} out of order or more than once")
        log(f"warning: {csv_path}: {what}; kept as it is and training goes on")
    return kept


def _pparams(ts: TrainState):
    return {"actor": ts.learner.actor_params, "norm": ts.norm}


def _field_diffs(saved: dict, given: dict, label: str = "") -> list[str]:
    """'<label><key>: saved <v>, given <w>' for each key whose values differ, in key order."""
    return [f"{label}{k}: saved {saved.get(k)!r}, given {given.get(k)!r}"
            for k in sorted(set(saved) | set(given)) if saved.get(k) != given.get(k)]


def _stages_diff(saved, given) -> str:
    """' (stage 3 c_w: saved 0.01, given 0.005; ...)' between two `_jsonable(stages)` lists, so a
    resume with another --curriculum or --c-w says which option differs."""
    if not (isinstance(saved, list) and all(isinstance(s, dict) for s in saved)):
        return f" (saved {saved!r})"
    if len(saved) != len(given):
        names = lambda st: ", ".join(str(s.get("name")) for s in st)
        return f" (saved {len(saved)}: {names(saved)}; given {len(given)}: {names(given)})"
    parts = [d for i, (a, b) in enumerate(zip(saved, given)) for d in _field_diffs(a, b, f"stage {i + 1} ")]
    return " (" + "; ".join(parts) + ")" if parts else ""


def _run_meta(meta: dict, ts: TrainState, elapsed: float) -> dict:
    return dict(meta, elapsed_s=elapsed, transitions=int(ts.transitions))


def _save(out: Path, ts: TrainState, meta: dict, elapsed: float):
    m = _run_meta(meta, ts, elapsed)
    checkpoint.save(out / CKPT, ts, metadata=m)
    save_policy(out, ts.learner.actor_params, ts.norm, m)


def _eta_s(chunks_eta_s: float | None, deadline: float | None, now: float) -> float | None:
    """Seconds left: the chunk budget's estimate (None before one is known) or, under a time limit
    (`deadline`, on the same clock as `now`), whichever comes first: training stops at the sooner."""
    if deadline is None:
        return chunks_eta_s
    left = max(0.0, deadline - now)
    return left if chunks_eta_s is None else min(chunks_eta_s, left)


class _Progress:
    """rich progress bar: env steps/s, updates/s, ETA, current lap time."""

    def __init__(self, total: int, done: int, enabled: bool = True, deadline: float | None = None,
                 get_time=None, console=None):
        self.enabled = enabled
        if not enabled:
            return
        from datetime import timedelta

        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn,
                                   TimeElapsedColumn)
        from rich.text import Text

        clock = get_time or time.perf_counter  # the deadline's clock

        class Eta(ProgressColumn):
            def render(self, task):
                eta = _eta_s(task.time_remaining, deadline, clock())
                return Text("-:--:--" if eta is None else str(timedelta(seconds=int(eta))), style="progress.remaining")

        self.p = Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                          TimeElapsedColumn(), TextColumn("ETA"), Eta(),
                          TextColumn("{task.fields[info]}"),
                          # rich's rate is over the last 30 s by default: a chunk longer than that
                          # (the paper preset) left one sample and no ETA at all.
                          speed_estimate_period=3600.0, get_time=get_time, console=console)
        self.p.start()
        self.task = self.p.add_task("train", total=total, completed=done, info="")

    def update(self, row):
        if not self.enabled:
            return
        lap = row.get("eval_lap_s") or row.get("best_lap_s")
        lap_s = f"{lap:.1f}s" if isinstance(lap, float) and np.isfinite(lap) else "-"
        info = (f"{row['env_steps_per_s']:.0f} env/s {row['updates_per_s']:.0f} upd/s "
                f"{row['speed_kmh']:.0f} km/h lap {lap_s}")
        self.p.update(self.task, advance=1, info=info)

    def close(self):
        if self.enabled:
            self.p.stop()
