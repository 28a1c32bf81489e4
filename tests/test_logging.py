"""MCAP logs: write/read round trip, crash safety, corrupt files, re-simulation, an independent reader."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gtsjax.logging import mcap_io
from gtsjax.logging.mcap_io import CAR_FIELDS, EGO_FIELDS, LogReadError, LogWriter, read_log

ROOT = Path(__file__).resolve().parents[1]
JS = ROOT / "tests" / "js"


# ---------------------------------------------------------------------------- synthetic logs
def _blocks(n_blocks: int, k: int, n_cars: int, seed: int = 0):
    """Random frames: (cars, ego, lidar) blocks of k steps with every dtype and inf present."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_blocks):
        cars = {}
        for f, dt in CAR_FIELDS.items():
            if dt is np.float32:
                a = (rng.standard_normal((k, n_cars)) * 100).astype(np.float32)
            elif dt is np.int32:
                a = rng.integers(-2, 5, (k, n_cars)).astype(np.int32)
            else:
                a = rng.random((k, n_cars)) > 0.3
            cars[f] = a
        cars["active"][:, 0] = True
        cars["last_lap"][rng.random((k, n_cars)) < 0.5] = np.inf
        ego = {f: rng.standard_normal(k).astype(np.float32) for f in EGO_FIELDS}
        lidar = rng.uniform(0, 20, (k, 72)).astype(np.float32)
        out.append((cars, ego, lidar))
    return out


def _writer(path, n_cars=3):
    meta = {"gtsjax.run": {"format": mcap_io.FORMAT, "n_cars": str(n_cars), "note": "synthetic"}}
    return LogWriter(path, meta, n_cars, (4.2, 1.8), np.linspace(-1.88, 1.88, 72), 20.0, 0.1)


def _write_synthetic(path, blocks, flush=True, close=True, sizes=None):
    w = _writer(path, blocks[0][0]["x"].shape[1])
    geom = {k: np.c_[np.cos(np.linspace(0, 6.2, 50)), np.sin(np.linspace(0, 6.2, 50))] * r
            for k, r in (("xy", 100), ("left", 105), ("right", 95), ("racing", 101))}
    w.write_track(geom, 1_000_000_000)
    w.write_episode_start(1_000_000_000, {"episode": 0, "steps": 0})
    step = 0
    for cars, ego, lidar in blocks:
        w.write_frames(0, step, 1_000_000_000, cars, ego, lidar)
        step += len(lidar)
        if flush:
            w.flush()
            if sizes is not None:
                sizes.append((Path(path).stat().st_size, step))
    if close:
        w.close()
    return w


def _concat(blocks):
    cars = {f: np.concatenate([b[0][f] for b in blocks]) for f in CAR_FIELDS}
    ego = {f: np.concatenate([b[1][f] for b in blocks]) for f in EGO_FIELDS}
    return cars, ego, np.concatenate([b[2] for b in blocks])


def test_round_trip_arrays(tmp_path):
    blocks = _blocks(3, 7, 3)
    p = tmp_path / "rt.mcap"
    _write_synthetic(p, blocks)
    log = read_log(p, strict=True)
    assert log.problem is None and len(log.episodes) == 1
    ep = log.episodes[0]
    cars, ego, lidar = _concat(blocks)
    for f, dt in CAR_FIELDS.items():
        assert ep.cars[f].dtype == np.dtype(dt), f
        np.testing.assert_array_equal(ep.cars[f], cars[f], err_msg=f)  # bit-exact, inf included
    for f in EGO_FIELDS:
        np.testing.assert_array_equal(ep.ego[f], ego[f], err_msg=f)
    np.testing.assert_array_equal(ep.lidar, lidar)
    np.testing.assert_array_equal(ep.step, np.arange(21))
    np.testing.assert_allclose(ep.t, 0.1 * np.arange(21), atol=1e-9)
    assert log.run["note"] == "synthetic"
    assert log.track_scene.entities[0].id == "track"



def test_non_finite_ego_values_are_json_null_with_their_value_named_and_read_back(tmp_path):
    # A diverged policy's action is NaN, and logged as given: Python's json writes a bare NaN token,
    # which Foxglove's JSON.parse rejects; the message holds null and names the value instead.
    from mcap.reader import make_reader

    blocks = _blocks(1, 5, 2, seed=5)
    ego = blocks[0][1]
    ego["action_steer"][:3] = [np.nan, np.inf, -np.inf]
    ego["reward"][3] = np.nan
    p = tmp_path / "nan.mcap"
    _write_synthetic(p, blocks)

    def no_constant(c):
        raise AssertionError(f"bare {c} in an /ego/step message")
    with open(p, "rb") as f:
        msgs = [json.loads(m.data, parse_constant=no_constant)
                for _, ch, m in make_reader(f).iter_messages() if ch.topic == mcap_io.TOPIC_EGO]
    assert len(msgs) == 5
    assert msgs[0]["action_steer"] is None and msgs[0]["nonfinite"] == {"action_steer": "nan"}
    assert msgs[2]["nonfinite"] == {"action_steer": "-inf"} and msgs[3]["nonfinite"] == {"reward": "nan"}
    assert "nonfinite" not in msgs[4] and msgs[4]["reward"] == float(ego["reward"][4])
    got = read_log(p, strict=True).episodes[0].ego
    np.testing.assert_array_equal(got["action_steer"], ego["action_steer"])  # NaN, inf and -inf come back
    np.testing.assert_array_equal(got["reward"], ego["reward"])
    np.testing.assert_array_equal(got["action_throttle"], ego["action_throttle"])


def test_a_private_record_is_skipped_not_taken_for_corruption(tmp_path):
    # MCAP reserves opcodes 0x80-0xFF for private records, which readers skip; once the reader
    # stopped at one as "corrupt" and dropped every message after it.
    import struct

    blocks = _blocks(2, 3, 2, seed=6)
    p = tmp_path / "plain.mcap"
    _write_synthetic(p, blocks)
    data = p.read_bytes()
    (header_len,) = struct.unpack_from("<Q", data, 9)
    cut = 8 + 9 + header_len  # after the magic and the header record
    for op in (0x80, 0x90, 0xFF):
        q = tmp_path / f"private{op:x}.mcap"
        q.write_bytes(data[:cut] + bytes([op]) + struct.pack("<Q", 3) + b"abc" + data[cut:])
        log = read_log(q, strict=True)
        assert log.problem is None and log.episodes[0].n_steps == 6, op
        np.testing.assert_array_equal(log.episodes[0].cars["x"], _concat(blocks)[0]["x"])
    q = tmp_path / "zero.mcap"  # 0x00 is no record type at all: still corruption
    q.write_bytes(data[:cut] + bytes([0]) + struct.pack("<Q", 3) + b"abc" + data[cut:])
    with pytest.raises(LogReadError, match="unknown record type 0x00"):
        read_log(q, strict=True)

def test_truncated_file_recovers_everything_up_to_each_flush(tmp_path):
    blocks = _blocks(5, 4, 2, seed=1)
    p = tmp_path / "full.mcap"
    sizes = []
    _write_synthetic(p, blocks, sizes=sizes)
    data = p.read_bytes()
    cars, _, _ = _concat(blocks)
    bounds = [(8, 0)] + sizes
    for (size, steps), (nxt, nxt_steps) in zip(bounds, bounds[1:] + [(len(data), 20)]):
        for cut in sorted({size, size + 5, (size + nxt) // 2, nxt - 1}):
            if cut < size or cut >= len(data):
                continue
            q = tmp_path / f"cut{cut}.mcap"
            q.write_bytes(data[:cut])
            try:
                log = read_log(q)
            except LogReadError as e:  # nothing flushed yet: one clear message
                assert steps == 0 and "truncated" in str(e)
                continue
            assert log.problem and "truncated" in log.problem and str(q) in log.problem
            assert "\n" not in log.problem
            got = log.episodes[0].n_steps if log.episodes else 0
            # Everything up to the last complete flush, never a partial chunk.
            assert got == steps or (got == nxt_steps and cut > nxt - 64), (cut, size, steps, got)
            if got:
                np.testing.assert_array_equal(log.episodes[0].cars["x"], cars["x"][:got])
            with pytest.raises(LogReadError, match="truncated"):
                read_log(q, strict=True)


def test_killed_recorder_leaves_every_flushed_message(tmp_path):
    """A real SIGKILL of a writing process: every message up to its last flush comes back."""
    out = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT / 'tests')!r})
        from test_logging import _blocks, _writer
        w = _writer({str(out)!r}, 2)
        step = 0
        for i, (c, e, l) in enumerate(_blocks(1000, 5, 2, seed=3)):
            w.write_frames(0, step, 0, c, e, l)
            step += 5
            if i % 2 == 1:
                w.flush()
                print(step, flush=True)
            if step >= 40:
                time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    flushed = 0
    try:
        while flushed < 40:
            line = proc.stdout.readline()
            assert line, "writer process died"
            flushed = int(line)
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    log = read_log(out)
    assert log.problem is not None and "truncated" in log.problem
    ep = log.episodes[0]
    assert ep.n_steps == flushed
    want = _concat(_blocks(1000, 5, 2, seed=3)[:flushed // 5])[0]
    for f in CAR_FIELDS:
        np.testing.assert_array_equal(ep.cars[f], want[f])


def test_corrupt_chunk_is_skipped_and_reported(tmp_path):
    blocks = _blocks(4, 5, 2, seed=2)
    p = tmp_path / "c.mcap"
    sizes = []
    _write_synthetic(p, blocks, sizes=sizes)
    data = bytearray(p.read_bytes())
    # Flip bytes in the middle of the second flushed chunk.
    a, b = sizes[0][0], sizes[1][0]
    for i in range(a + (b - a) // 2, a + (b - a) // 2 + 16):
        data[i] ^= 0xFF
    q = tmp_path / "c2.mcap"
    q.write_bytes(bytes(data))
    log = read_log(q)
    assert log.problem and "corrupt" in log.problem
    assert 0 < log.episodes[0].n_steps < 20  # the other chunks come back
    with pytest.raises(LogReadError, match="not an MCAP file"):
        (tmp_path / "junk.mcap").write_bytes(b"hello world" * 10)
        read_log(tmp_path / "junk.mcap")


def test_cli_replay_bad_file_is_one_line(tmp_path, capsys):
    from gtsjax.cli import main

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    assert main(["replay", str(junk), "--export", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not an MCAP file" in err


def test_cli_record_policy_dir_errors(tmp_path, capsys):
    from gtsjax.cli import main

    assert main(["record", "--driver", str(tmp_path / "nope"), "--out", str(tmp_path / "o.mcap")]) == 2
    assert "expected 'ai', 'random' or a directory" in capsys.readouterr().err
    rc = main(["record", "--driver", str(tmp_path), "--out", str(tmp_path / "o.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "no trained policy here" in err  # an empty directory


# ---------------------------------------------------------------------------- recorded logs
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One recording shared by every xdist worker (the first one records, the others wait)."""
    from gtsjax.logging import RecordConfig, record

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # workers' base dirs share this run's parent
        base = base.parent
    shared = base / "gtsjax_logging_shared"
    shared.mkdir(exist_ok=True)
    out, done = shared / "run.mcap", shared / "run.json"
    try:
        fd = os.open(shared / "run.lock", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        end = time.monotonic() + 600
        while not done.exists() and time.monotonic() < end:
            time.sleep(0.2)
        if not done.exists():
            pytest.fail("the shared recording never finished")
        return out, json.loads(done.read_text())
    os.close(fd)
    # 2 episodes of 37 steps in chunks of 16 (two full chunks and a partial one).
    summary = record(RecordConfig(out=str(out), driver="ai", scenario="stage2", episodes=2,
                                  steps=37, chunk=16, seed=5))
    tmp = shared / "run.json.tmp"
    tmp.write_text(json.dumps(summary))
    tmp.replace(done)
    return out, summary


def test_recorded_log_contents(recorded):
    out, summary = recorded
    log = read_log(out, strict=True)
    assert summary["messages"] == log.n_messages
    assert [e.n_steps for e in log.episodes] == [38, 38]  # reset state + 37 steps
    run = log.run
    assert run["format"] == mcap_io.FORMAT and run["seed"] == 5 and run["scenario"] == "stage2"
    assert run["ego_driver"]["kind"] == "ai" and run["gtsjax_version"]
    assert set(log.metadata) >= {"gtsjax.run", "gtsjax.track", "gtsjax.params", "gtsjax.vehicle"}
    n_steps = 2 * 38
    assert log.topics["/scene/cars"] == log.topics["/tf"] == log.topics["/ego/lidar"] == n_steps
    assert log.topics["/car/0/state"] == log.topics["/car/1/state"] == n_steps
    ep = log.episodes[0]
    assert ep.lidar.shape == (38, 72) and ep.cars["x"].shape == (38, 2)
    assert np.all(ep.cars["speed"][-1] > 1.0)  # both cars drive
    assert np.all(np.diff(ep.log_time_ns) == 100_000_000)
    assert log.episodes[1].log_time_ns[0] > ep.log_time_ns[-1]  # episodes follow in time
    assert not np.array_equal(ep.cars["x"][0], log.episodes[1].cars["x"][0])  # fresh starts


def test_resimulate_from_metadata_gives_the_same_poses(recorded):
    from gtsjax.logging import resimulate

    log = read_log(recorded[0], strict=True)
    again = resimulate(log)
    assert len(again) == len(log.episodes)
    for ep, re in zip(log.episodes, again):
        for f in CAR_FIELDS:
            np.testing.assert_array_equal(re["cars"][f], ep.cars[f], err_msg=f)
        np.testing.assert_array_equal(re["lidar"], ep.lidar)
        np.testing.assert_array_equal(re["ego"]["reward"], ep.ego["reward"])


def test_independent_reader_node_mcap_core(recorded):
    node = shutil.which("node")
    if node is None or not (JS / "node_modules" / "@mcap" / "core").is_dir():
        pytest.skip("node or tests/js/node_modules missing (cd tests/js && npm ci)")
    res = subprocess.run([node, str(JS / "read_mcap.mjs"), str(recorded[0])], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    log = read_log(recorded[0])
    assert info["messages"] == info["streamed"] == log.n_messages and info["footer"]
    assert info["topics"] == log.topics and info["ordered"]
    assert info["schemas"]["/ego/lidar"] == "foxglove.LaserScan"
    assert info["schemas"]["/scene/cars"] == "foxglove.SceneUpdate"
    assert info["schemas"]["/tf"] == "foxglove.FrameTransforms"
    assert info["schemas"]["/car/0/state"] == "gtsjax.CarState"
    assert set(info["metadata"]) >= {"gtsjax.run", "gtsjax.track", "gtsjax.params"}


def test_a_log_from_before_the_contact_coefficients_and_wall_margin_were_parameters_still_resimulates(recorded):
    from gtsjax.logging import resimulate

    log = read_log(recorded[0], strict=True)
    params = log.metadata["gtsjax.params"]
    old = [k for k in params if k.split(".")[-1] in ("wall_restitution", "wall_friction", "car_restitution",
                                                      "wall_margin")]
    assert len(old) == 4
    for k in old:
        del params[k]
    again = resimulate(log)
    np.testing.assert_array_equal(again[1]["cars"]["x"], log.episodes[1].cars["x"])


def test_a_log_recorded_when_the_opponents_drove_the_scripted_line_still_resimulates(tmp_path, monkeypatch):
    # Before the built-in AI, logs named gtsjax.opponents.scripted for the opponents (and the
    # "ai" ego) and the centre line for their driver parameters; a replay imports those by name.
    # (Recording so today once gave the scripted cars the AI's parameters, actuation delay
    # included, under the centre line's name: the replay then drove differently.)
    import importlib

    from gtsjax.logging import RecordConfig, record, resimulate

    rec = importlib.import_module("gtsjax.logging.record")  # the module (the package exports a function of that name)

    scripted = "gtsjax.opponents.scripted:scripted_driver"
    monkeypatch.setattr(rec, "opponent_driver_ref", lambda: scripted)
    out = tmp_path / "old.mcap"
    record(RecordConfig(out=str(out), driver="ai", scenario="stage2", episodes=1, steps=12, chunk=8, seed=3))
    monkeypatch.undo()
    log = read_log(out, strict=True)
    assert log.run["opponent_driver"] == scripted and log.run["ego_driver"]["function"] == scripted
    assert log.run["driver_params"] == "gtsjax.opponents.scripted:centre_line_driver_params"
    again = resimulate(log)
    for f in CAR_FIELDS:
        np.testing.assert_array_equal(again[0]["cars"][f], log.episodes[0].cars[f], err_msg=f)
    assert np.all(log.episodes[0].cars["speed"][-1] > 1.0)  # the scripted cars drove
    # A stored parameter that the named code does not make (here: the AI's curvature feed-forward
    # in a centre-line log) is refused, not dropped: the replay would drive other physics.
    stored = log.metadata["gtsjax.params"]
    stored[".driver.line_kappa"] = stored[".driver.line_offset"]
    with pytest.raises(LogReadError, match=r"holds \.driver\.line_kappa, which "
                                           r"gtsjax\.opponents\.scripted:centre_line_driver_params"):
        resimulate(log)


def test_record_a_trained_policy_dir_and_resimulate(tmp_path):
    pol = pytest.importorskip("gtsjax.rl.policy")
    import jax

    from gtsjax.logging import RecordConfig, record, resimulate
    from gtsjax.rl import networks as nets
    from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

    run = tmp_path / "policy_run"
    run.mkdir()
    actor = nets.actor_init(jax.random.key(3), OBS_DIM, 2, (16, 16))
    pol.save_policy(run, actor, ObsNormalizer.identity(),
                    {"algo": "sac", "hidden": [16, 16], "action_scale": [0.5236, 1.0], "step": 7,
                     "config": {"wall_friction": 0.6, "substeps": 4}})  # another scrape friction and substeps
    out = tmp_path / "pol.mcap"
    record(RecordConfig(out=str(out), driver=str(run), scenario="stage1", steps=12, chunk=12))
    log = read_log(out, strict=True)
    ident = log.run["ego_driver"]
    assert ident["kind"] == "policy" and ident["algo"] == "sac" and ident["step"] == 7
    assert len(ident["policy_sha256"]) == 64
    assert "sha256" not in ident  # the whole directory's digest (the checkpoint too) is no longer read
    # recorded with the car it was trained with, and the log says so
    assert abs(float(log.metadata["gtsjax.vehicle"]["wall_friction"]) - 0.6) < 1e-6
    assert log.run["env"]["substeps"] == 4  # ... and with its physics substeps
    again = resimulate(log)
    np.testing.assert_array_equal(again[0]["cars"]["x"], log.episodes[0].cars["x"])
    np.testing.assert_array_equal(again[0]["ego"]["action_steer"], log.episodes[0].ego["action_steer"])
    (run / "metrics.csv").write_text("step\n1\n")  # training appends to its run: the policy is the same
    resimulate(log)
    # Retrained (the policy file rewritten): a replay of this log would drive another policy. It
    # once did, silently, since nothing compared the recorded digest.
    pol.save_policy(run, nets.actor_init(jax.random.key(4), OBS_DIM, 2, (16, 16)), ObsNormalizer.identity(),
                    {"algo": "sac", "hidden": [16, 16], "action_scale": [0.5236, 1.0], "step": 8,
                     "config": {"wall_friction": 0.6, "substeps": 4}})
    with pytest.raises(LogReadError, match=r"policy\.safetensors has SHA-256 .* another policy"):
        resimulate(log)
    # A log from before the policy file's digest holds the directory's only: changed, it warns.
    del log.metadata["gtsjax.run"]["ego_driver"]["policy_sha256"]
    log.metadata["gtsjax.run"]["ego_driver"]["sha256"] = "0" * 64
    with pytest.warns(UserWarning, match="the directory changed since the log was recorded"):
        resimulate(log)


def test_resimulate_imports_only_gtsjax_drivers_a_log_names(recorded, tmp_path, monkeypatch):
    # A log's metadata names the code its replay imports and calls: a crafted file once made
    # resimulate import any module it named (running its top-level code).
    from gtsjax.logging import resimulate

    (tmp_path / "evil_mod.py").write_text("import pathlib\npathlib.Path(__file__).with_name('RAN').touch()\n"
                                          "def f(*a):\n    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for field in ("opponent_driver", "driver_params", "ego_driver"):
        log = read_log(recorded[0], strict=True)
        run = log.metadata["gtsjax.run"]
        if field == "ego_driver":
            run["ego_driver"] = {**run["ego_driver"], "function": "evil_mod:f"}
        else:
            run[field] = "evil_mod:f"
        with pytest.raises(LogReadError, match=r"is 'evil_mod:f'; expected one of gtsjax's own functions"):
            resimulate(log)
        assert not (tmp_path / "RAN").exists(), field



def test_a_log_records_its_physics_version_and_a_replay_of_another_one_warns(recorded):
    # Session 29 changed the car model (the load-transfer cap) and contact (crossovers): a log
    # recorded before replays with other physics, which nothing said.
    import warnings

    from gtsjax.env.world import PHYSICS_VERSION
    from gtsjax.logging import resimulate

    log = read_log(recorded[0], strict=True)
    assert log.run["physics_version"] == PHYSICS_VERSION == 2
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resimulate(log)  # the same version: no warning
    assert not [w for w in caught if "physics version" in str(w.message)]
    for older in (1, None):
        log = read_log(recorded[0], strict=True)
        if older is None:
            del log.metadata["gtsjax.run"]["physics_version"]  # logs before the field: version 1
        else:
            log.metadata["gtsjax.run"]["physics_version"] = older
        with pytest.warns(UserWarning, match=r"recorded with physics version 1, this gtsjax simulates version 2"):
            resimulate(log)


def test_the_recorder_gives_the_opponents_the_recorded_cars_line_and_refuses_a_scenario_the_lap_cannot_hold(expressway):
    # build_world once built the AI's params for the Audi whatever car it recorded; and a scenario
    # whose cars would start on each other came out as a traceback.
    import jax.numpy as jnp

    from gtsjax.cli import UserError
    from gtsjax.logging.record import build_world
    from gtsjax.opponents.ai import ai_driver_params
    from gtsjax.track import make_track
    from gtsjax.vehicle import audi_tt_cup

    slippery = audi_tt_cup().replace(mu=jnp.float32(1.2))
    _, params, _, _ = build_world(expressway, "stage2", 10, vehicle=slippery)
    np.testing.assert_array_equal(params.driver.speed, ai_driver_params(expressway, slippery).speed)
    phi = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
    ring = make_track(800.0 / (2 * np.pi) * np.stack([np.cos(phi), np.sin(phi)], 1), np.full(400, 5.0),
                      np.full(400, 5.0), name="ring800")
    with pytest.raises(UserError, match=r"--scenario B: scenario 'B' on track 'ring800' .* use a longer track"):
        build_world(ring, "B", 10)
