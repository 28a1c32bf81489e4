"""`gtsjax average`: the mean of a run's policy snapshots, and the refusals that keep runs apart."""

import json

import jax
import numpy as np
import pytest
from safetensors.numpy import load_file

from gtsjax.rl import checkpoint
from gtsjax.rl import networks as nets
from gtsjax.rl.policy import average_policies, load_policy, save_policy
from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

META = {"algo": "sac", "hidden": [16, 16], "action_scale": [1.0, 1.0], "track": "procedural:1",
        "config": {"seed": 0, "substeps": 5}}


def _snapshot(folder, i, meta=META, norm=None):
    actor = nets.actor_init(jax.random.key(i), OBS_DIM, 2, (16, 16))
    norm = norm or ObsNormalizer.identity()
    return save_policy(folder, actor, norm, dict(meta, transitions=1000 * i, eval={"lap_time_s": 90.0 + i}),
                       name=f"policy_{1000 * i:010d}.safetensors")


def test_the_average_is_the_leafwise_mean_and_loads_as_a_policy(tmp_path):
    files = [_snapshot(tmp_path, i) for i in (1, 2, 3)]
    meta = average_policies(files, tmp_path / "avg.safetensors")
    raw = [load_file(str(f)) for f in files]
    avg = load_file(str(tmp_path / "avg.safetensors"))
    actor_keys = [k for k in avg if "actor" in k]
    assert len(actor_keys) >= 6
    for k in actor_keys:
        want = (raw[0][k].astype(np.float64) + raw[1][k] + raw[2][k]) / 3
        np.testing.assert_allclose(avg[k], want, rtol=1e-6, atol=1e-7, err_msg=k)
    apply, pparams, read = load_policy(tmp_path / "avg.safetensors")
    assert read == meta and "eval" not in read and read["transitions"] == 3000  # the newest's
    assert [e["transitions"] for e in read["averaged_from"]] == [1000, 2000, 3000]
    assert apply(pparams, np.zeros((2, OBS_DIM), np.float32)).shape == (2, 2)


def test_the_average_does_not_depend_on_the_order_of_the_files(tmp_path):
    files = [_snapshot(tmp_path, i) for i in (1, 2, 3, 4, 5)]
    average_policies(files, tmp_path / "fwd.safetensors")
    average_policies(files[::-1], tmp_path / "rev.safetensors")
    a, b = load_file(str(tmp_path / "fwd.safetensors")), load_file(str(tmp_path / "rev.safetensors"))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_the_average_of_one_policy_is_that_policy_bit_for_bit(tmp_path):
    f = _snapshot(tmp_path, 4)
    average_policies([f], tmp_path / "one.safetensors")
    a, b = load_file(str(f)), load_file(str(tmp_path / "one.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_policies_of_another_run_or_normaliser_are_refused_and_nothing_is_written(tmp_path):
    a = _snapshot(tmp_path, 1)
    other = tmp_path / "other"
    other.mkdir()
    b = _snapshot(other, 2, meta=dict(META, config={"seed": 1, "substeps": 5}))
    with pytest.raises(checkpoint.CheckpointError, match=r"policy_0000002000.*'config' differs.*config.seed is 1, there 0\)"):
        average_policies([a, b], tmp_path / "x.safetensors")
    d = _snapshot(other, 4, meta=dict(META, action_scale=[2.0, 1.0]))
    with pytest.raises(checkpoint.CheckpointError, match=r"'action_scale' differs.*is \[2.0, 1.0\], there \[1.0, 1.0\]"):
        average_policies([a, d], tmp_path / "x.safetensors")
    c = _snapshot(other, 3, norm=ObsNormalizer.identity().replace(
        mean=ObsNormalizer.identity().mean + 1.0))
    with pytest.raises(checkpoint.CheckpointError, match="observation normaliser differs"):
        average_policies([a, c], tmp_path / "x.safetensors")
    assert not (tmp_path / "x.safetensors").exists()
    with pytest.raises(checkpoint.CheckpointError, match="exists"):
        average_policies([a], a)


def test_cli_average_takes_the_newest_k_of_a_runs_snapshots(tmp_path, capsys):
    from gtsjax.cli import main

    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    for i in (3, 1, 2):
        _snapshot(snaps, i)
    out = tmp_path / "avg2.safetensors"
    assert main(["average", str(tmp_path / "run"), "--last", "2", "--out", str(out)]) == 0
    said = json.loads(capsys.readouterr().out)
    assert [e["file"] for e in said["averaged_from"]] == ["policy_0000002000.safetensors",
                                                           "policy_0000003000.safetensors"]
    assert main(["average", str(tmp_path / "run"), "--last", "4", "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--last 4: expected 1 to 3" in err
    run = tmp_path / "plain_run"  # a run without snapshots: its other policy files are not taken
    run.mkdir()
    _snapshot(run, 5).rename(run / "policy.safetensors")
    assert main(["average", str(run), "--out", str(tmp_path / "y")]) == 2
    assert "no policy snapshots" in capsys.readouterr().err
    assert main(["average", str(run / "policy.safetensors"), "--out", str(tmp_path / "y")]) == 0  # named: taken


def test_cli_average_refuses_a_policy_given_twice_and_writes_nothing(tmp_path, capsys):
    # The same folder twice (or a file and its folder) once counted its snapshots double.
    from gtsjax.cli import main

    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    for i in (1, 2):
        _snapshot(snaps, i)
    out = tmp_path / "avg.safetensors"
    assert main(["average", str(tmp_path / "run"), str(tmp_path / "run" / "snapshots"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "policy_0000001000.safetensors: given twice" in err and not out.exists()
    assert main(["average", str(snaps / "policy_0000002000.safetensors"), str(tmp_path / "run"), "--out", str(out)]) == 2
    assert "policy_0000002000.safetensors: given twice" in capsys.readouterr().err and not out.exists()
    assert main(["average", str(tmp_path / "run"), "--out", str(out)]) == 0 and out.exists()


def test_snapshots_name_their_track_by_geometry_so_a_respelled_track_averages_and_another_track_does_not(tmp_path):
    # A resume given --track-file for the track it trained on by name writes the same track_hash.
    h = {"track_hash": "ab" * 32}
    a = _snapshot(tmp_path, 1, meta=dict(META, **h))
    b = _snapshot(tmp_path, 2, meta=dict(META, track="tracks/procedural_1.csv", **h))
    average_policies([a, b], tmp_path / "ok.safetensors")
    c = _snapshot(tmp_path, 3, meta=dict(META, track_hash="cd" * 32))
    with pytest.raises(checkpoint.CheckpointError, match=r"policy_0000003000.*'track_hash' differs"):
        average_policies([a, c], tmp_path / "x.safetensors")
    d = _snapshot(tmp_path, 4, meta=dict(META, track="expressway"))  # no hashes (hand-made files): by name
    with pytest.raises(checkpoint.CheckpointError, match=r"'track' differs.*is 'expressway', there 'procedural:1'"):
        average_policies([_snapshot(tmp_path, 5), d], tmp_path / "x.safetensors")
