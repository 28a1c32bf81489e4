"""The training program: exact resume across processes, no recompiles, a smoke run that learns."""

import dataclasses
import json
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from gtsjax.curriculum import Stage, stage_params
from gtsjax.rl import checkpoint
from gtsjax.rl.train import PRESETS, Trainer, make_env

TINY = dataclasses.replace(PRESETS["smoke"], n_egos=4, hidden=(32, 32), batch_size=64,
                           buffer_size=2000, start_steps=100, chunk_steps=20, total_steps=320,
                           norm_steps=5, episode_steps=50)


def _run_chunks(out, n, resume):
    code = textwrap.dedent(f"""
        import dataclasses, json
        from gtsjax.rl.loop import train
        from gtsjax.rl.train import PRESETS
        from gtsjax.track import get_track
        cfg = dataclasses.replace(PRESETS["smoke"], **json.loads({json.dumps(json.dumps(_cfg_over()))}))
        cfg = dataclasses.replace(cfg, hidden=tuple(cfg.hidden))
        train(cfg, get_track("procedural:1"), {str(out)!r}, resume={resume}, progress=False,
              max_chunks={n}, log=lambda *a: None)
    """)
    subprocess.run([sys.executable, "-c", code], check=True)


def _cfg_over():
    d = dataclasses.asdict(TINY)
    return {k: d[k] for k in ("n_egos", "hidden", "batch_size", "buffer_size", "start_steps",
                              "chunk_steps", "total_steps", "norm_steps", "episode_steps",
                              "eval_every_chunks")}


def _leaves(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


def test_resume_in_a_new_process_is_bit_exact(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    _run_chunks(straight, 4, False)
    _run_chunks(split, 2, False)
    _run_chunks(split, 2, True)
    a, b = _leaves(straight / "checkpoint.safetensors"), _leaves(split / "checkpoint.safetensors")
    assert a.keys() == b.keys() and len(a) > 20
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    meta = checkpoint.read_metadata(split / "checkpoint.safetensors")
    assert meta["transitions"] == 4 * TINY.chunk_steps * TINY.n_groups


def test_second_chunk_and_a_stage_switch_compile_nothing(expressway):
    cfg = dataclasses.replace(TINY, n_opponents=1)
    env = make_env(cfg, expressway)
    tr = Trainer(cfg, env)
    p1 = stage_params(env, expressway, Stage("stage1", 100, "stage1"))
    p2 = stage_params(env, expressway, Stage("stage2", 100, "stage2", c_w=0.01, c_c=0.01, c_r=1.0))
    ts = tr.init(jax.random.key(0), p1)
    ts, _ = tr.run_chunk(ts, p1)
    ts, _ = tr.run_chunk(ts, p1)
    ts = ts.replace(learner=tr.reset_exploration(ts.learner, ts.key))
    ts, m = tr.run_chunk(ts, p2)
    assert tr.run_chunk._cache_size() == 1
    assert np.isfinite(float(m["reward"]))


def test_a_stage_without_exploration_reset_keeps_the_temperature(tmp_path, monkeypatch):
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    calls = []
    orig = Trainer.reset_exploration
    monkeypatch.setattr(Trainer, "reset_exploration", lambda self, *a: calls.append(1) or orig(self, *a))
    cfg = dataclasses.replace(TINY, eval_every_chunks=0)
    stages = [Stage("a", 80, "stage1", c_w=0.005),
              Stage("b", 80, "stage1", c_w=0.02, reset_exploration=False),
              Stage("c", 160, "stage1", c_w=0.02)]
    logs = []
    train(cfg, get_track("procedural:1"), tmp_path, stages=stages, progress=False, log=logs.append)
    assert len(calls) == 1  # entering "c" only
    assert any("stage b" in m for m in logs) and any("stage c" in m for m in logs)
    rows = list(__import__("csv").DictReader(open(tmp_path / "metrics.csv")))
    assert [r["stage"] for r in rows] == ["a", "b", "c", "c"]
    # one summed target: one temperature serves both actions
    assert all(r["alpha_steer"] == r["alpha_throttle"] != "" for r in rows)


def test_resume_from_a_checkpoint_at_a_stage_switch_still_resets_exploration_bit_exactly(tmp_path, monkeypatch):
    # Bug fixed in session 16: the checkpoint of the chunk that ends stage b was restored as
    # already in stage c, so the resumed run skipped c's exploration reset.
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    calls = []
    orig = Trainer.reset_exploration
    monkeypatch.setattr(Trainer, "reset_exploration", lambda self, *a: calls.append(1) or orig(self, *a))
    cfg = dataclasses.replace(TINY, eval_every_chunks=0)
    stages = [Stage("a", 80, "stage1"), Stage("b", 80, "stage1", reset_exploration=False),
              Stage("c", 160, "stage1", c_w=0.02)]
    track = get_track("procedural:1")
    run = lambda out, **kw: train(cfg, track, out, stages=stages, progress=False, log=lambda *a: None, **kw)
    run(tmp_path / "straight")
    assert len(calls) == 1
    run(tmp_path / "split", max_chunks=2)  # 2 x 80 transitions: saved at the end of stage b
    assert checkpoint.read_metadata(tmp_path / "split" / "checkpoint.safetensors")["stage_index"] == 1
    run(tmp_path / "split", resume=True)
    assert len(calls) == 2
    a = _leaves(tmp_path / "straight" / "checkpoint.safetensors")
    b = _leaves(tmp_path / "split" / "checkpoint.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    meta = checkpoint.read_metadata(tmp_path / "split" / "checkpoint.safetensors")
    assert meta["stage_index"] == 2 and meta["transitions"] == 320


@pytest.mark.parametrize("edit, msg", [
    (lambda m: dict(m, stage_index=3), "'stage_index' is 3; expected an integer in 0..0"),
    (lambda m: dict(m, summary=[1]), r"'summary' is \[1\]; expected an object"),
    (lambda m: dict(m, elapsed_s="1 h"), "'elapsed_s' is '1 h'; expected a number of seconds"),
    (lambda m: [m], "metadata is a JSON list; expected an object"),
])
def test_resume_rejects_metadata_of_the_wrong_kind_in_one_line(tmp_path, edit, msg):
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    cfg = dataclasses.replace(TINY, eval_every_chunks=0)
    track = get_track("procedural:1")
    train(cfg, track, tmp_path, progress=False, log=lambda *a: None, max_chunks=1)
    path = tmp_path / "checkpoint.safetensors"
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    with safe_open(str(path), "numpy") as f:
        header = f.metadata()
    header["user"] = json.dumps(edit(json.loads(header["user"])))
    save_file(load_file(str(path)), str(path), metadata=header)
    with pytest.raises(checkpoint.CheckpointError, match=msg):
        train(cfg, track, tmp_path, progress=False, log=lambda *a: None, resume=True)


def test_per_action_temperatures_train_log_and_resume(tmp_path):
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    cfg = dataclasses.replace(TINY, eval_every_chunks=0, target_entropy=(5.0, -5.0))
    track = get_track("procedural:1")
    train(cfg, track, tmp_path, progress=False, max_chunks=2, log=lambda *a: None)
    train(cfg, track, tmp_path, resume=True, progress=False, log=lambda *a: None)  # restores a (2,) log_alpha
    rows = list(__import__("csv").DictReader(open(tmp_path / "metrics.csv")))
    assert [int(r["chunk"]) for r in rows] == [1, 2, 3, 4]
    last = rows[-1]
    # the steering's target is far above its entropy, the throttle's far below: the temperatures part
    assert float(last["alpha_steer"]) > cfg.init_alpha > float(last["alpha_throttle"])
    # resuming with other options names the config, not the first leaf whose shape differs
    with pytest.raises(checkpoint.CheckpointError,
                       match=r"saved with a different config \(target_entropy: saved \[5.0, -5.0\], given -2.0, "
                             r"total_steps: saved 320, given 400\)"):
        train(dataclasses.replace(cfg, target_entropy=-2.0, total_steps=cfg.total_steps + 80), track, tmp_path,
              resume=True, progress=False, log=lambda *a: None)
    # ... and another physics substep count is one of those options
    with pytest.raises(checkpoint.CheckpointError, match=r"\(substeps: saved 5, given 10\)"):
        train(dataclasses.replace(cfg, substeps=10), track, tmp_path, resume=True, progress=False, log=lambda *a: None)
    # ... and so is a one-step run resumed with 3-step targets (a cpu-preset run of before 2026-12-25)
    with pytest.raises(checkpoint.CheckpointError, match=r"\(n_step: saved 1, given 3\)"):
        train(dataclasses.replace(cfg, n_step=3), track, tmp_path, resume=True, progress=False, log=lambda *a: None)


@pytest.mark.parametrize("argv, msg", [
    (["--c-w-after", "oops"], "must be N:W"),
    (["--c-w-after", "0:0.02"], "need 0 < N"),
    (["--c-w", "-1"], "--c-w must be a finite number >= 0"),
    (["--c-w", "inf"], "--c-w must be a finite number >= 0"),  # inf * no contact = NaN rewards
    (["--c-w", "1e39"], "--c-w must be a finite number >= 0"),  # beyond float32
    (["--c-w-after", "100:inf"], "a finite W >= 0"),
    (["--minutes", "nan"], "--minutes must be a finite number > 0"),  # the limit never fired
    (["--minutes", "0"], "--minutes must be a finite number > 0"),
    (["--resume", "--overwrite"], "give one"),
    (["--resume", "--fork-from", "elsewhere"], "give one"),
    (["--stop-at", "0"], "--stop-at must be a finite number > 0"),
    (["--fork-from", "no-such-run"], "no-such-run/checkpoint.safetensors: --fork-from given but there is no checkpoint"),
    (["--seed", str(2**64)], "--seed must fit a 64-bit signed integer"),
    (["--c-w", "0.01", "--curriculum", "agent3"], "sets the stage-1 weight"),
    (["--target-entropy", "-4", "--algo", "td3"], "SAC setting"),
    (["--target-entropy", "nan"], "finite number"),
    (["--target-entropy=-1,-2,-3"], "2 comma-separated"),
    (["--target-entropy=-1,x"], "2 comma-separated"),
    (["--lr-end", "1e-4", "--algo", "td3"], "SAC setting"),
    (["--lr-end", "0"], "--lr-end must be in (0"),
    (["--lr-end", "0.5"], "--lr-end must be in (0"),
    (["--greedy-egos", "8"], "--greedy-egos must be in [0, 8)"),
    (["--greedy-egos", "-1"], "--greedy-egos must be in [0, 8)"),
    (["--wall-friction", "-0.1"], "--wall-friction must be a finite number >= 0"),
    (["--wall-friction", "nan"], "--wall-friction must be a finite number >= 0"),
])
def test_train_cli_rejects_bad_wall_weights_and_entropy_in_one_line(tmp_path, capsys, monkeypatch, argv, msg):
    from gtsjax.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["train", "--preset", "smoke", "--out", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and msg in err
    assert not (tmp_path / "no-such-run").exists()  # a bad --fork-from makes no folder


def test_a_folder_holding_a_run_is_refused_without_resume_or_overwrite_and_overwrite_starts_afresh(tmp_path):
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    cfg = dataclasses.replace(TINY, eval_every_chunks=0)
    track = get_track("procedural:1")
    run = lambda **kw: train(cfg, track, tmp_path, progress=False, log=lambda *a: None, max_chunks=1, **kw)
    run()
    before = _leaves(tmp_path / "checkpoint.safetensors")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(checkpoint.CheckpointError, match="holds a training run .* --resume .* --overwrite"):
        run()
    after = _leaves(tmp_path / "checkpoint.safetensors")
    assert all(np.array_equal(before[k], after[k]) for k in before)  # nothing lost
    (tmp_path / "policy_best_clean.safetensors").write_bytes(b"stale")  # as an earlier run leaves it
    train(cfg, track, tmp_path, progress=False, log=lambda *a: None, max_chunks=2, overwrite=True)
    assert checkpoint.read_metadata(tmp_path / "checkpoint.safetensors")["transitions"] == 160
    assert not (tmp_path / "policy_best_clean.safetensors").exists()  # not the new run's
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only the run's own files go
    rows = list(__import__("csv").DictReader(open(tmp_path / "metrics.csv")))
    assert [r["chunk"] for r in rows] == ["1", "2"]
    # a run killed before its first save leaves config.json / tb/ only: still a run's folder
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "config.json").write_text("{}")
    with pytest.raises(checkpoint.CheckpointError, match=r"holds a training run \(config.json\)"):
        train(cfg, track, killed, progress=False, log=lambda *a: None, max_chunks=1)
    with pytest.raises(ValueError, match="give one"):
        train(cfg, track, killed, progress=False, log=lambda *a: None, resume=True, overwrite=True)


def test_resume_names_a_metrics_csv_it_cannot_read(tmp_path):
    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    cfg = dataclasses.replace(TINY, eval_every_chunks=0)
    track = get_track("procedural:1")
    train(cfg, track, tmp_path, progress=False, log=lambda *a: None, max_chunks=1)
    (tmp_path / "metrics.csv").write_text("chunk,stage\n1,stage1\nx,stage1\n")
    with pytest.raises(checkpoint.CheckpointError, match=r"metrics.csv: line 3: field 'chunk' is 'x'"):
        train(cfg, track, tmp_path, progress=False, log=lambda *a: None, resume=True)
    assert (tmp_path / "metrics.csv").read_text() == "chunk,stage\n1,stage1\nx,stage1\n"  # untouched


def test_the_fastest_clean_training_lap_keeps_its_policy(tmp_path, monkeypatch):
    import gtsjax.rl.loop as loop
    from gtsjax.rl.policy import load_policy
    from gtsjax.track import get_track

    cleans = iter([95.0, None, 93.0, 94.0])  # chunks 1-4: the third is the best clean lap

    def fake_eval(track, apply, pparams, **kw):
        c = next(cleans)
        return {"lap_time_s": 90.0, "best_lap_wall_contact_s": 0.1, "best_clean_lap_s": c}

    monkeypatch.setattr(loop, "time_trial", fake_eval)
    cfg = dataclasses.replace(TINY, eval_every_chunks=1)
    summary = loop.train(cfg, get_track("procedural:1"), tmp_path, progress=False, log=lambda *a: None)
    assert summary["best_clean_lap_s"] == 93.0
    snap = tmp_path / loop.BEST_CLEAN
    meta = checkpoint.read_metadata(snap)
    assert meta["eval"]["best_clean_lap_s"] == 93.0
    assert meta["transitions"] == 3 * TINY.chunk_steps * TINY.n_groups
    _, pp, _ = load_policy(snap)  # loads as a policy file (what `gtsjax eval FILE` does)
    _, last, _ = load_policy(tmp_path)
    diffs = [float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in
             zip(jax.tree_util.tree_leaves(pp["actor"]), jax.tree_util.tree_leaves(last["actor"]))]
    assert max(diffs) > 0  # the snapshot is chunk 3's actor, not the final one


def test_keep_snapshots_writes_the_policy_of_every_evaluation_in_training_order(tmp_path, monkeypatch):
    import gtsjax.rl.loop as loop
    from gtsjax.rl.policy import load_policy
    from gtsjax.track import get_track

    laps = iter([95.0, 94.0, 93.0, 92.0])

    def fake_eval(track, apply, pparams, **kw):
        return {"lap_time_s": next(laps), "best_lap_wall_contact_s": 0.0, "best_clean_lap_s": None}

    monkeypatch.setattr(loop, "time_trial", fake_eval)
    cfg, track = dataclasses.replace(TINY, eval_every_chunks=2), get_track("procedural:1")
    kw = dict(progress=False, log=lambda *a: None)
    loop.train(cfg, track, tmp_path / "plain", max_chunks=4, **kw)
    assert not (tmp_path / "plain" / loop.SNAPSHOTS).exists()  # off by default
    laps = iter([95.0, 94.0])
    loop.train(cfg, track, tmp_path / "kept", max_chunks=4, keep_snapshots=True, **kw)
    n = TINY.chunk_steps * TINY.n_groups  # transitions per chunk
    files = sorted((tmp_path / "kept" / loop.SNAPSHOTS).iterdir())
    assert [f.name for f in files] == [loop.snapshot_name(2 * n), loop.snapshot_name(4 * n)]
    assert [checkpoint.read_metadata(f)["eval"]["lap_time_s"] for f in files] == [95.0, 94.0]
    assert [checkpoint.read_metadata(f)["transitions"] for f in files] == [2 * n, 4 * n]
    first, last = (load_policy(f)[1] for f in files)  # each loads as a policy file
    _, final, _ = load_policy(tmp_path / "kept")
    _, plain, _ = load_policy(tmp_path / "plain")
    for a, b, c, d in zip(*(jax.tree_util.tree_leaves(p["actor"]) for p in (last, final, plain, first))):
        np.testing.assert_array_equal(a, b)  # the last evaluation's is the final policy
        np.testing.assert_array_equal(b, c)  # keeping snapshots changed nothing in the training
    assert any(float(np.abs(np.asarray(a) - np.asarray(d)).max()) > 0 for a, d in
               zip(jax.tree_util.tree_leaves(last["actor"]), jax.tree_util.tree_leaves(first["actor"])))
    # --overwrite removes the replaced run's snapshots with its other files
    laps = iter([95.0])
    loop.train(cfg, track, tmp_path / "kept", max_chunks=2, overwrite=True, **kw)
    assert not (tmp_path / "kept" / loop.SNAPSHOTS).exists()
    (tmp_path / "only" / loop.SNAPSHOTS).mkdir(parents=True)  # a folder holding snapshots holds a run
    with pytest.raises(checkpoint.CheckpointError, match=r"holds a training run \(snapshots\)"):
        loop.train(cfg, track, tmp_path / "only", max_chunks=1, **kw)


def test_a_resumed_snapshot_keeping_run_writes_the_straight_runs_snapshots_and_drops_later_ones(tmp_path, monkeypatch):
    import os
    import time

    import gtsjax.rl.loop as loop
    from gtsjax.track import get_track

    monkeypatch.setattr(loop, "time_trial", lambda *a, **kw: {"lap_time_s": 95.0, "best_lap_wall_contact_s": 0.0,
                                                                "best_clean_lap_s": None})
    cfg, track = dataclasses.replace(TINY, eval_every_chunks=1), get_track("procedural:1")
    kw = dict(progress=False, log=lambda *a: None)
    n = TINY.chunk_steps * TINY.n_groups
    loop.train(cfg, track, tmp_path / "straight", max_chunks=3, keep_snapshots=True, **kw)
    split = tmp_path / "split"
    loop.train(cfg, track, split, max_chunks=1, keep_snapshots=True, **kw)
    snaps = split / loop.SNAPSHOTS
    # As if a later process had written chunk 5's snapshot and died before its checkpoint, mid-write:
    (snaps / loop.snapshot_name(5 * n)).write_bytes(b"not this run's any more")
    tmp = snaps / f".{loop.snapshot_name(2 * n)}.0123456789ab.tmp"
    tmp.write_bytes(b"\0" * 10)
    os.utime(tmp, (time.time() - 3600, time.time() - 3600))
    said = []
    loop.train(cfg, track, split, resume=True, max_chunks=2, progress=False, log=said.append)  # no keep flag
    assert any("the resumed run keeps them too" in m for m in said)
    names = [loop.snapshot_name(k * n) for k in (1, 2, 3)]
    assert sorted(p.name for p in snaps.iterdir()) == names  # chunk 5's and the temporary gone
    for name in names:
        la, lb = _leaves(tmp_path / "straight" / loop.SNAPSHOTS / name), _leaves(snaps / name)
        assert la.keys() == lb.keys() and len(la) > 4
        for k in la:
            np.testing.assert_array_equal(la[k], lb[k], err_msg=f"{name} {k}")


def test_a_stop_between_the_checkpoint_and_the_best_clean_policy_is_mended_on_resume(tmp_path, monkeypatch):
    import gtsjax.rl.loop as loop
    from gtsjax.track import get_track

    def fake_eval(track, apply, pparams, **kw):  # chunk 1 drives a clean lap, chunk 2 none
        c = 93.0 if not seen else None
        seen.append(c)
        return {"lap_time_s": 90.0, "best_lap_wall_contact_s": 0.0, "best_clean_lap_s": c}

    monkeypatch.setattr(loop, "time_trial", fake_eval)
    cfg, track = dataclasses.replace(TINY, eval_every_chunks=1), get_track("procedural:1")
    kw = dict(progress=False, log=lambda *a: None)
    seen = []
    loop.train(cfg, track, tmp_path / "straight", max_chunks=2, **kw)
    real = loop._save_best_clean

    def killed(*a):
        raise KeyboardInterrupt  # the process stops after the checkpoint, before this file

    monkeypatch.setattr(loop, "_save_best_clean", killed)
    seen = []
    with pytest.raises(KeyboardInterrupt):
        loop.train(cfg, track, tmp_path / "split", max_chunks=2, **kw)
    assert not (tmp_path / "split" / loop.BEST_CLEAN).exists()
    monkeypatch.setattr(loop, "_save_best_clean", real)
    said = []
    loop.train(cfg, track, tmp_path / "split", resume=True, max_chunks=1, progress=False, log=said.append)
    assert any("rewritten from the checkpoint's actor" in m for m in said)
    a, b = (tmp_path / d / loop.BEST_CLEAN for d in ("straight", "split"))
    ma, mb = checkpoint.read_metadata(a), checkpoint.read_metadata(b)
    assert mb.pop("elapsed_s") > 0 and ma.pop("elapsed_s") > 0  # each run's own clock
    assert ma == mb and mb["transitions"] == TINY.chunk_steps * TINY.n_groups
    la, lb = _leaves(a), _leaves(b)
    assert la.keys() == lb.keys() and len(la) > 4
    for k in la:
        np.testing.assert_array_equal(la[k], lb[k], err_msg=k)
    meta = checkpoint.read_metadata(tmp_path / "split" / "checkpoint.safetensors")
    assert meta["summary"]["best_clean_transitions"] == TINY.chunk_steps * TINY.n_groups
    assert meta["best_clean_eval"]["best_clean_lap_s"] == 93.0


def test_agent3_forked_from_agent2_forked_from_agent1_gives_the_bits_of_a_run_of_its_own(tmp_path):
    # The paper's Agent2 and Agent3 differ only in stage 3, and Agent2 shares its (shorter) stage 1
    # with Agent1: Agent2 forked from Agent1 within stage 1, Agent3 from Agent2 at stage 3.
    import csv

    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    n = TINY.chunk_steps * TINY.n_groups  # transitions per chunk
    cfg = dataclasses.replace(TINY, n_opponents=1, eval_every_chunks=0)
    agent = lambda c3: [Stage("stage1", 2 * n, "stage1", c_w=0.005),
                        Stage("stage2", 2 * n, "stage2", c_w=0.005, c_c=0.005, c_r=1.0),
                        Stage("stage3", 2 * n, "stage3", c_w=c3, c_c=c3, c_r=1.0)]
    agent1 = [Stage("stage1", 3 * n, "stage1", c_w=0.005),
              Stage("stage2", 3 * n, "stage2", c_w=0.005, c_c=0.005, c_r=1.0)]
    track, kw = get_track("procedural:1"), dict(progress=False, log=lambda *a: None)
    train(cfg, track, tmp_path / "own", stages=agent(0.01), **kw)
    train(cfg, track, tmp_path / "a1", stages=agent1, stop_at=2 * n, **kw)
    train(cfg, track, tmp_path / "a2", stages=agent(0.005), fork_from=tmp_path / "a1", stop_at=4 * n, **kw)
    a2 = checkpoint.read_metadata(tmp_path / "a2" / "checkpoint.safetensors")
    assert a2["transitions"] == 4 * n and a2["stage_index"] == 1  # stopped where stage 3 starts
    # Stages the source has run must stay as they were:
    other = agent(0.01)
    other[1] = dataclasses.replace(other[1], c_c=0.02)
    with pytest.raises(checkpoint.CheckpointError, match=r"a fork must keep stage 1 as it was and stage 2 "
                                                         r"but for its length \(stage 2 c_c: saved 0.005, given 0.02\)"):
        train(cfg, track, tmp_path / "bad", stages=other, fork_from=tmp_path / "a2", **kw)
    with pytest.raises(checkpoint.CheckpointError, match=r"different config \(total_steps: saved 320, given 640\)"):
        train(dataclasses.replace(cfg, total_steps=640), track, tmp_path / "bad", stages=agent(0.01),
              fork_from=tmp_path / "a2", **kw)  # the options first, as on resume
    import fcntl

    from gtsjax.rl.loop import LOCK_FILE

    said, src_locked = [], []

    def log(m):  # is the source's lock held when the fork says so, and once stage 3 starts?
        said.append(m)
        with open(tmp_path / "a2" / LOCK_FILE, "a") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                src_locked.append(False)
                fcntl.flock(f, fcntl.LOCK_UN)
            except BlockingIOError:
                src_locked.append(True)

    train(cfg, track, tmp_path / "a3", stages=agent(0.01), fork_from=tmp_path / "a2", progress=False, log=log)
    assert said[0].startswith("forked from") and said[1].startswith("curriculum: stage stage3")
    assert src_locked[:2] == [True, False]  # held while it is read, free once the fork is saved
    own, fork = (_leaves(tmp_path / d / "checkpoint.safetensors") for d in ("own", "a3"))
    assert own.keys() == fork.keys() and len(own) > 20
    for k in own:
        np.testing.assert_array_equal(own[k], fork[k], err_msg=k)
    meta = checkpoint.read_metadata(tmp_path / "a3" / "checkpoint.safetensors")
    assert meta["forked_from"] == {"dir": str(tmp_path / "a2"), "transitions": 4 * n,
                                   "forked_from": {"dir": str(tmp_path / "a1"), "transitions": 2 * n}}
    rows = lambda d: [(r["chunk"], r["stage"], r["reward"]) for r in csv.DictReader(open(tmp_path / d / "metrics.csv"))]
    assert rows("a3") == rows("own") and len(rows("a3")) == 6  # the source's rows 1-4, then its own
    assert (tmp_path / "a3" / "tb").is_dir()
    # The source goes on as if nothing had happened.
    train(cfg, track, tmp_path / "a2", stages=agent(0.005), resume=True, **kw)
    a2 = checkpoint.read_metadata(tmp_path / "a2" / "checkpoint.safetensors")
    assert a2["transitions"] == 6 * n
    assert a2["forked_from"] == {"dir": str(tmp_path / "a1"), "transitions": 2 * n}  # a resume keeps it
    # Agent1 one chunk further has run a chunk (from 2n) that Agent2's stage 1 does not hold.
    train(cfg, track, tmp_path / "a1", stages=agent1, resume=True, max_chunks=1, **kw)
    with pytest.raises(checkpoint.CheckpointError, match=r"its last chunk began at transition 160, at or "
                                                         r"after the end of the fork's stage 1 \(160\)"):
        train(cfg, track, tmp_path / "bad", stages=agent(0.005), fork_from=tmp_path / "a1", **kw)
    with pytest.raises(checkpoint.CheckpointError, match=r"a fork must keep stage 1 but for its length "
                                                         r"\(stage 1 c_w: saved 0.005, given 0.01\)"):
        train(cfg, track, tmp_path / "bad", stages=[dataclasses.replace(agent1[0], c_w=0.01), agent1[1]],
              fork_from=tmp_path / "a1", **kw)


def test_resume_warns_when_metrics_csv_lacks_a_chunk_the_checkpoint_counts(tmp_path):
    from gtsjax.rl.loop import _rows_up_to

    p = tmp_path / "metrics.csv"
    p.write_text("chunk,stage\n1,stage1\n3,stage1\n4,stage1\n")
    said = []
    assert [r["chunk"] for r in _rows_up_to(p, 3, said.append)] == ["1", "3"]
    assert said == [f"warning: {p}: lacks 1 of chunks 1-3 (the first: 2); kept as it is and training goes on"]
    said.clear()
    p.write_text("chunk,stage\n1,stage1\n2,stage1\n1,stage1\n")
    _rows_up_to(p, 2, said.append)
    assert len(said) == 1 and "out of order or more than once" in said[0]
    said.clear()
    p.write_text("chunk,stage\n1,stage1\n2,stage1\n3,stage1\n")
    assert len(_rows_up_to(p, 2, said.append)) == 2 and said == []


def test_wall_friction_and_substeps_reach_training_its_evaluations_and_gtsjax_eval(tmp_path, monkeypatch):
    import gtsjax.rl.loop as loop
    from gtsjax.env import Env
    from gtsjax.rl.train import trained_substeps
    from gtsjax.rl.train import trained_vehicle as _trained_vehicle
    from gtsjax.track import get_track

    seen = {"train": [], "eval": [], "env": [], "eval_substeps": [], "ref_substeps": [], "ref_vehicle": []}
    orig = loop.stage_params
    monkeypatch.setattr(loop, "stage_params", lambda *a, **kw: seen["train"].append(kw["vehicle"]) or orig(*a, **kw))
    orig_env = loop.make_env
    monkeypatch.setattr(loop, "make_env", lambda *a, **kw: seen["env"].append(orig_env(*a, **kw)) or seen["env"][-1])

    def fake_eval(track, apply, pparams, **kw):
        seen["eval"].append(kw["vehicle"])
        seen["eval_substeps"].append(kw["substeps"])
        return {"lap_time_s": None, "best_lap_wall_contact_s": None, "best_clean_lap_s": None}

    monkeypatch.setattr(loop, "time_trial", fake_eval)
    cfg = dataclasses.replace(TINY, eval_every_chunks=1, wall_friction=0.6, substeps=4)
    loop.train(cfg, get_track("procedural:1"), tmp_path, progress=False, max_chunks=1, log=lambda *a: None)
    assert seen["train"] and seen["eval"]
    # the run's physics: its env and its evaluations step 4 substeps, not the default
    assert cfg.substeps != Env.substeps and [e.substeps for e in seen["env"]] == [4]
    assert seen["eval_substeps"] == [4]
    assert all(abs(float(v.wall_friction) - 0.6) < 1e-6 for v in seen["train"] + seen["eval"])
    # `gtsjax eval` reads it back from the policy's metadata; runs without it keep the car's 0.15
    _, _, meta = __import__("gtsjax.rl.policy", fromlist=["load_policy"]).load_policy(tmp_path)
    assert abs(float(_trained_vehicle(meta).wall_friction) - 0.6) < 1e-6
    assert abs(float(_trained_vehicle({}).wall_friction) - 0.15) < 1e-6
    # ... and the substeps: a config from before the field ran 10; no config: the env's default
    assert trained_substeps(meta) == 4
    assert trained_substeps({"config": {"wall_friction": 0.6}}) == 10 and trained_substeps({}) == Env.substeps
    # gtsjax eval drives the policy with both, and its AI reference drives the same physics
    import gtsjax.evaluation
    import gtsjax.opponents
    from gtsjax.rl.cli import evaluate_dir

    monkeypatch.setattr(gtsjax.evaluation, "time_trial", lambda *a, **kw: seen["eval"].append(kw["vehicle"])
                        or seen["eval_substeps"].append(kw["substeps"]) or {})
    monkeypatch.setattr(gtsjax.opponents, "reference_laps",
                        lambda track, substeps=None, vehicle=None: seen["ref_substeps"].append(substeps)
                        or seen["ref_vehicle"].append(vehicle) or {})
    evaluate_dir(tmp_path, track="procedural:1", cars=1)
    assert abs(float(seen["eval"][-1].wall_friction) - 0.6) < 1e-6
    assert seen["eval_substeps"][-1] == 4 and seen["ref_substeps"] == [4]
    assert abs(float(seen["ref_vehicle"][-1].wall_friction) - 0.6) < 1e-6  # the AI drives the run's car
    # a run saved before the option existed resumes: the missing option takes its default
    from gtsjax.rl.loop import _jsonable, saved_config
    now = _jsonable(cfg)
    before = {k: v for k, v in _jsonable(TINY).items() if k not in ("wall_friction", "substeps")}
    assert saved_config(before) == _jsonable(dataclasses.replace(TINY, substeps=10)) and saved_config(before) != now
    assert float(dataclasses.replace(TINY).vehicle().wall_friction) == float(np.float32(0.15))
    # a run saved before `substeps` existed resumes with the 10 it ran, not today's default
    no_sub = {k: v for k, v in _jsonable(TINY).items() if k != "substeps"}
    assert saved_config(no_sub) == _jsonable(dataclasses.replace(TINY, substeps=10))
    from gtsjax.cli import UserError, build_parser
    from gtsjax.rl.cli import _cfg
    parse = lambda *a: _cfg(build_parser().parse_args(["train", "--out", "x", *a]))
    assert parse().substeps == Env.substeps and parse("--substeps", "10").substeps == 10
    assert parse().batch_size == 256 and parse("--batch-size", "128").batch_size == 128
    with pytest.raises(UserError, match="--batch-size: expected a count >= 1, got 0"):
        parse("--batch-size", "0")
    with pytest.raises(UserError, match="--batch-size must be at most the preset's replay capacity 300,000"):
        parse("--batch-size", "300001")
    with pytest.raises(UserError, match="--substeps"):
        parse("--substeps", "0")
    from gtsjax.evaluation import time_trial_params
    with pytest.raises(ValueError, match="not both"):
        time_trial_params(None, None, 10, params=object(), vehicle=cfg.vehicle())


def _train_args(*argv):
    """`gtsjax train`'s parsed arguments (every option at its default unless argv sets it), so a
    test that edits a few of them keeps working when an option is added."""
    from gtsjax.cli import build_parser

    return build_parser().parse_args(["train", "--out", "x", *argv])


def test_target_entropy_reaches_the_sac_temperature_loss():
    from argparse import Namespace

    from gtsjax.rl.cli import _cfg

    args = _train_args("--target-entropy=-4")
    cfg = _cfg(args)
    assert cfg.target_entropy == -4.0 and cfg.learner_config().target_entropy == -4.0
    # unset: the preset's (cpu: -4); the paper preset leaves SAC's usual -act_dim
    assert _cfg(Namespace(**{**vars(args), "target_entropy": None})).learner_config().target_entropy == -4.0
    paper = Namespace(**{**vars(args), "preset": "paper", "target_entropy": None})
    assert _cfg(paper).learner_config().target_entropy is None
    # two values: one temperature per action (steering, throttle/brake)
    per = _cfg(Namespace(**{**vars(args), "target_entropy": "-2.5,-1.5"})).learner_config()
    assert per.target_entropy == (-2.5, -1.5)
    # through argparse, in the '=' form the help asks for
    assert _cfg(_train_args("--target-entropy=-2.5,-1.5")).learner_config().target_entropy == (-2.5, -1.5)


def test_matmul_dtype_option_reaches_the_learner_and_defaults_to_float32():
    from gtsjax.cli import build_parser
    from gtsjax.rl.cli import _cfg

    parse = lambda *a: _cfg(build_parser().parse_args(["train", "--out", "x", *a]))
    assert parse().learner_config().matmul_dtype == "float32"
    assert parse("--matmul-dtype", "bfloat16").learner_config().matmul_dtype == "bfloat16"
    assert parse("--algo", "td3", "--matmul-dtype", "bfloat16").learner_config().matmul_dtype == "bfloat16"
    with pytest.raises(SystemExit):
        parse("--matmul-dtype", "float16")
    # a run saved before the option existed resumes as float32
    from gtsjax.rl.loop import _jsonable, saved_config
    before = {k: v for k, v in _jsonable(TINY).items() if k not in ("matmul_dtype", "substeps")}
    assert saved_config(before) == _jsonable(dataclasses.replace(TINY, substeps=10))
    assert _jsonable(TINY)["matmul_dtype"] == "float32"
    assert saved_config(before) != _jsonable(dataclasses.replace(TINY, matmul_dtype="bfloat16"))


def test_lr_end_decays_over_the_updates_of_the_total_steps():
    from argparse import Namespace

    from gtsjax.rl.cli import _cfg

    args = _train_args("--lr-end", "1e-4")
    cfg = _cfg(args)
    lc = cfg.learner_config()
    # cpu preset: (2,000,000 - 8,000) transitions / 16 cars * 2 updates per world step
    assert (lc.lr_end, lc.lr_decay_updates) == (1e-4, 249_000)
    assert _cfg(Namespace(**{**vars(args), "lr_end": None})).learner_config().lr_decay_updates == 0


def test_greedy_egos_store_the_deterministic_action_and_the_rest_explore(expressway):
    cfg = dataclasses.replace(TINY, greedy_egos=2, start_steps=0)
    env = make_env(cfg, expressway)
    tr = Trainer(cfg, env)
    params = stage_params(env, expressway, Stage("stage1", 100, "stage1"))
    ts0 = tr.init(jax.random.key(0), params)
    det = np.asarray(tr._act(jax.random.key(5), ts0.learner, ts0.norm(ts0.obs), True))
    obs0 = np.asarray(ts0.obs)
    ts, _ = tr.run_chunk(ts0, params)
    first = np.asarray(ts.buffer.action[: env.n_groups])  # world step 1: before any update
    np.testing.assert_array_equal(np.asarray(ts.buffer.obs[: env.n_groups]), obs0)
    np.testing.assert_allclose(first[:2], det[:2], rtol=1e-6, atol=1e-7)
    assert np.abs(first[2:] - det[2:]).min() > 1e-4  # the others sample around the mean
    with pytest.raises(ValueError, match="greedy_egos"):
        Trainer(dataclasses.replace(TINY, greedy_egos=env.n_groups), env)


def test_the_cpu_preset_trains_stage1_with_its_own_wall_weight_and_the_paper_preset_with_the_papers(
        tmp_path, monkeypatch):
    from argparse import Namespace

    from gtsjax.rl.cli import _wall_weight_stages

    assert (PRESETS["cpu"].stage1_c_w, PRESETS["paper"].stage1_c_w) == (0.02, 0.005)
    ns = Namespace(c_w=None, c_w_after="1000:0.05", curriculum="none")
    first, late = _wall_weight_stages(ns, PRESETS["cpu"])
    assert (first.c_w, late.c_w, first.transitions) == (0.02, 0.05, 1000)
    assert _wall_weight_stages(Namespace(**{**vars(ns), "c_w_after": None}), PRESETS["cpu"]) is None
    # without --c-w flags, train()'s own default stage carries the preset's weight
    import gtsjax.rl.loop as loop

    seen = []
    real = loop.stage_params
    monkeypatch.setattr(loop, "stage_params", lambda env, track, st, *a, **k: seen.append(st.c_w) or real(env, track, st, *a, **k))
    from gtsjax.track import get_track

    loop.train(dataclasses.replace(TINY, stage1_c_w=0.03), get_track("procedural:1"), tmp_path,
               progress=False, max_chunks=1, log=lambda *a: None)
    assert seen and set(seen) == {0.03}


def test_wall_margin_option_reaches_the_stage1_reward_and_old_runs_still_resume(tmp_path):
    from gtsjax.cli import UserError, build_parser
    from gtsjax.rl.cli import _cfg, _wall_weight_stages
    from gtsjax.rl.loop import _jsonable, saved_config, saved_stages, stage1_only

    parsed = build_parser().parse_args(["train", "--out", "x", "--wall-margin", "0.5", "--c-w-after", "1000:0.06"])
    cfg = _cfg(parsed)
    assert cfg.stage1_wall_margin == 0.5
    # the cpu preset carries 0.2 m (docs/results.md), the paper preset the paper's contact-only flag
    assert (PRESETS["cpu"].stage1_wall_margin, PRESETS["paper"].stage1_wall_margin) == (0.2, 0.0)
    assert _cfg(build_parser().parse_args(["train", "--out", "x"])).stage1_wall_margin == 0.2
    assert _cfg(build_parser().parse_args(["train", "--out", "x", "--wall-margin", "0"])).stage1_wall_margin == 0.0
    # a cpu run saved while the preset carried 0.3 m (and before matmul_dtype existed) resumes
    # with --wall-margin 0.3, and not without it
    old_run = {k: v for k, v in _jsonable(dataclasses.replace(PRESETS["cpu"], stage1_wall_margin=0.3)).items()
               if k not in ("matmul_dtype", "substeps")}
    with_flag = _cfg(build_parser().parse_args(["train", "--out", "x", "--wall-margin", "0.3", "--substeps", "10"]))
    assert saved_config(old_run) == _jsonable(with_flag)
    assert saved_config(old_run) != _jsonable(_cfg(build_parser().parse_args(["train", "--out", "x"])))
    # a curriculum keeps the paper's reward, and its config says so (older curriculum runs resume)
    assert _cfg(build_parser().parse_args(["train", "--out", "x", "--curriculum", "agent3"])).stage1_wall_margin == 0.0
    first, late = _wall_weight_stages(parsed, cfg)  # a late weight change keeps the margin
    assert (first.wall_margin, late.wall_margin, late.c_w) == (0.5, 0.5, 0.06)
    from gtsjax.track import get_track

    track = get_track("procedural:1")
    assert float(stage_params(make_env(TINY, track), track, late).reward.wall_margin) == np.float32(0.5)
    assert stage1_only(cfg).wall_margin == 0.5
    for bad in (["--wall-margin", "-0.1"], ["--wall-margin", "nan"], ["--wall-margin", "0.3", "--curriculum", "agent3"]):
        with pytest.raises(UserError, match="--wall-margin"):
            _cfg(build_parser().parse_args(["train", "--out", "x", *bad]))
    # stages saved before the field existed compare equal to today's defaults (resume works)
    old = [{k: v for k, v in s.items() if k != "wall_margin"} for s in _jsonable([stage1_only(TINY)])]
    assert saved_stages(old) == _jsonable([stage1_only(TINY)])
    assert saved_stages(old) != _jsonable([stage1_only(cfg)])


def test_progress_eta_is_the_sooner_of_the_chunk_budget_and_the_time_limit():
    # `gtsjax train --minutes 3` showed "ETA 0:55:52" (the 500-chunk budget) at 3 minutes.
    from gtsjax.rl.loop import _eta_s

    assert _eta_s(3000.0, None, 0.0) == 3000.0 and _eta_s(None, None, 5.0) is None
    assert _eta_s(3000.0, 180.0, 100.0) == 80.0  # the time limit comes first
    assert _eta_s(None, 180.0, 100.0) == 80.0  # before the first chunk has a rate
    assert _eta_s(30.0, 180.0, 100.0) == 30.0  # the chunks run out first
    assert _eta_s(3000.0, 180.0, 200.0) == 0.0  # past the limit: the last chunk is finishing


def test_progress_eta_stays_known_when_chunks_take_longer_than_30_s():
    import io

    from rich.console import Console

    from gtsjax.rl.loop import _Progress

    now = [0.0]
    p = _Progress(10, 0, get_time=lambda: now[0], console=Console(file=io.StringIO()))
    try:
        for _ in range(2):
            now[0] += 45.0
            p.update({"env_steps_per_s": 600.0, "updates_per_s": 80.0, "speed_kmh": 150.0})
        assert p.p.tasks[0].time_remaining == pytest.approx(8 * 45.0)
    finally:
        p.close()


@pytest.mark.parametrize("noise", [0.0, 0.2])
def test_td3_trainer_explores_with_the_noise_of_its_config(expressway, monkeypatch, noise):
    # Bug fixed in session 16: the chunk called td3_act with its default noise of 0.1.
    from gtsjax.rl.td3 import TD3Config, td3_init
    from gtsjax.rl.train import TrainConfig

    monkeypatch.setattr(TrainConfig, "learner_config", lambda self: TD3Config(
        hidden=self.hidden, batch_size=self.batch_size, exploration_noise=noise))
    cfg = dataclasses.replace(TINY, algo="td3")
    tr = Trainer(cfg, make_env(cfg, expressway))
    learner = td3_init(jax.random.key(0), tr.lcfg, 96, 2)
    obs = jax.random.normal(jax.random.key(1), (512, 96))
    mu = tr._act(jax.random.key(2), learner, obs, True)
    a = tr._act(jax.random.key(2), learner, obs, False)
    # the actor's mean sits well inside [-1, 1] at initialisation, so clipping rarely acts
    assert float(np.max(np.abs(mu))) < 0.5
    assert float(np.std(np.asarray(a - mu))) == pytest.approx(noise, abs=0.02)


def test_no_update_runs_before_start_steps_and_then_updates_per_step_per_world_step():
    from gtsjax.track import get_track

    cfg = dataclasses.replace(TINY, updates_per_step=2)
    track = get_track("procedural:1")
    env = make_env(cfg, track)
    tr = Trainer(cfg, env)
    params = stage_params(env, track, Stage("stage1", 1000, "stage1"))
    ts = tr.init(jax.random.key(0), params)
    ts, _ = tr.run_chunk(ts, params)  # transitions 0-80 < start_steps = 100: random actions only
    assert int(ts.transitions) == 80 and int(ts.learner.step) == 0
    ts, _ = tr.run_chunk(ts, params)
    # world steps after which >= 100 transitions are stored: 100, 104, ..., 160 (4 cars each)
    assert int(ts.learner.step) == 16 * 2


def test_n_step_option_samples_n_step_targets_with_the_cars_as_stride(monkeypatch):
    from gtsjax.cli import UserError, build_parser
    from gtsjax.replay import buffer as rb
    from gtsjax.rl.cli import _cfg
    from gtsjax.rl.loop import _jsonable, saved_config
    from gtsjax.track import get_track

    parse = lambda *a: _cfg(build_parser().parse_args(["train", "--out", "x", *a]))
    # the cpu preset (the default) sums 3 rewards, the paper's keeps the one-step target
    assert (parse().n_step, parse("--preset", "paper").n_step, parse("--n-step", "1").n_step) == (3, 1, 1)
    with pytest.raises(UserError, match="--n-step"):
        parse("--n-step", "0")
    # a run saved before the option existed resumes with one-step targets
    assert saved_config({k: v for k, v in _jsonable(TINY).items() if k != "n_step"})["n_step"] == 1
    calls = []
    real = rb.sample_nstep
    monkeypatch.setattr(rb, "sample_nstep", lambda *a: calls.append(a[2:]) or real(*a))
    cfg = dataclasses.replace(TINY, n_step=3, n_sims=2)  # 2 x 4 cars: the stride is all 8, not n_egos
    track = get_track("procedural:1")
    env = make_env(cfg, track)
    tr = Trainer(cfg, env)
    params = stage_params(env, track, Stage("stage1", 1000, "stage1"))
    ts = tr.init(jax.random.key(0), params)
    for _ in range(2):
        ts, m = tr.run_chunk(ts, params)
    assert calls == [(cfg.batch_size, 3, 8, cfg.gamma)]  # traced once, stride = every car
    # updates from the world step at which 100 (start_steps) transitions are stored: 104, ..., 160
    # in the first chunk (8 steps), all 20 in the second
    assert int(ts.learner.step) == 28 and np.isfinite(float(m["critic_loss"]))
    with pytest.raises(ValueError, match="n_step"):
        Trainer(dataclasses.replace(TINY, n_step=0), env)


def _tb_events(tb_dir):
    """Every event of every event file in tb_dir, file by file in name (= opening) order."""
    import struct

    from tensorboardX.proto.event_pb2 import Event

    files = []
    for p in sorted(tb_dir.glob("events.out.tfevents.*")):
        data, i, events = p.read_bytes(), 0, []
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            e = Event()
            e.ParseFromString(data[i + 12:i + 12 + n])  # length, its crc, the record, its crc
            events.append(e)
            i += 12 + n + 4
        files.append(events)
    return files


def test_resume_drops_rows_logged_after_the_checkpoint_from_csv_and_tensorboard_and_stale_temporaries(tmp_path):
    import csv
    import shutil

    from gtsjax.rl.loop import train
    from gtsjax.track import get_track

    track, out = get_track("procedural:1"), tmp_path / "run"
    per_chunk = TINY.chunk_steps * TINY.n_groups
    kw = dict(progress=False, log=lambda *a: None)
    train(TINY, track, out, max_chunks=2, **kw)
    ckpt = out / "checkpoint.safetensors"
    shutil.copy(ckpt, tmp_path / "at_chunk_2")
    train(TINY, track, out, resume=True, max_chunks=1, **kw)
    # As if the process had been killed after logging chunk 3 and before saving it, mid-save:
    shutil.copy(tmp_path / "at_chunk_2", ckpt)
    import os
    import time

    stale, fresh = out / ".checkpoint.safetensors.0123456789ab.tmp", out / ".metrics.csv.ba9876543210.tmp"
    stale.write_bytes(b"\0" * 100)
    fresh.write_bytes(b"\0")  # a save in flight (from a process that took no lock) is left alone
    os.utime(stale, (time.time() - 3600, time.time() - 3600))
    train(TINY, track, out, resume=True, max_chunks=1, **kw)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["chunk"]) for r in rows] == [1, 2, 3]
    assert not stale.exists() and fresh.exists()
    files = _tb_events(out / "tb")
    assert len(files) == 3
    starts = [e.step for e in files[-1] if e.HasField("session_log")]
    assert starts == [2 * per_chunk + 1]  # TensorBoard drops the earlier chunk-3 points from here on
    steps = lambda evs: [e.step for e in evs if e.HasField("summary") and e.summary.value[0].tag == "reward"]
    assert steps(files[1]) == [3 * per_chunk] and steps(files[2]) == [3 * per_chunk]


def test_a_second_process_training_in_the_same_folder_is_refused(tmp_path):
    import fcntl

    from gtsjax.rl.loop import LOCK_FILE, train
    from gtsjax.track import get_track

    out = tmp_path / "run"
    out.mkdir()
    with open(out / LOCK_FILE, "a") as held:  # what a running `gtsjax train` holds
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(checkpoint.CheckpointError, match="another process is training in this folder"):
            train(TINY, get_track("procedural:1"), out, max_chunks=1, progress=False, log=lambda *a: None)
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]  # nothing of a run was written


def test_the_saved_clock_includes_the_chunks_evaluation_so_a_resume_counts_it(tmp_path, monkeypatch):
    import csv
    import time

    import gtsjax.rl.loop as loop
    from gtsjax.track import get_track

    def slow_eval(track, apply, pparams, **kw):
        time.sleep(1.0)
        return {"lap_time_s": None, "best_lap_wall_contact_s": None, "best_clean_lap_s": None}

    monkeypatch.setattr(loop, "time_trial", slow_eval)
    cfg = dataclasses.replace(TINY, eval_every_chunks=1)
    summary = loop.train(cfg, get_track("procedural:1"), tmp_path, max_chunks=1, progress=False, log=lambda *a: None)
    row = next(csv.DictReader(open(tmp_path / "metrics.csv")))
    saved = checkpoint.read_metadata(tmp_path / "checkpoint.safetensors")["elapsed_s"]
    assert saved >= float(row["elapsed_s"]) + 0.95  # the row is stamped before the evaluation
    assert summary["elapsed_s"] == round(saved, 1)  # what train prints is the saved clock


def test_resume_with_other_stages_names_the_stage_and_the_option_that_differ():
    from gtsjax.rl.loop import _stages_diff

    saved = [{"name": "stage1", "transitions": 500, "c_w": 0.005}, {"name": "stage3", "transitions": 500, "c_w": 0.01}]
    given = [{"name": "stage1", "transitions": 500, "c_w": 0.005}, {"name": "stage3", "transitions": 500, "c_w": 0.005}]
    assert _stages_diff(saved, given) == " (stage 2 c_w: saved 0.01, given 0.005)"
    assert _stages_diff(saved, given[:1]) == " (saved 2: stage1, stage3; given 1: stage1)"
    assert _stages_diff("junk", given) == " (saved 'junk')"
    assert _stages_diff([{"name": "s", "x": None}], [{"name": "s"}]) == ""  # no empty "()"


def test_a_folder_whose_filesystem_refuses_flock_trains_unlocked_with_a_warning(tmp_path, monkeypatch):
    import errno

    import gtsjax.rl.loop as loop

    def no_locks(f, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(loop.fcntl, "flock", no_locks)
    said = []
    with loop._run_lock(tmp_path / "run", said.append) as locked:
        assert locked is False
    assert len(said) == 1 and "No locks available" in said[0] and "nothing stops a second process" in said[0]


def test_keep_snapshots_option_reaches_train_and_is_off_by_default(monkeypatch):
    import gtsjax.rl.loop as loop
    from gtsjax.rl.cli import cmd_train

    seen = []
    monkeypatch.setattr(loop, "train", lambda *a, **kw: seen.append(kw["keep_snapshots"]) or {})
    cmd_train(_train_args("--track", "procedural:1"))
    cmd_train(_train_args("--track", "procedural:1", "--keep-snapshots"))
    assert seen == [False, True]
