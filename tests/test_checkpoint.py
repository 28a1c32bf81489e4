"""Checkpoints: bit-identical round trip of a whole training state, atomic writes, clear errors."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax import replay
from gtsjax.rl import checkpoint as ck
from gtsjax.rl import sac

CFG = sac.SACConfig(hidden=(8, 8))


def train_state(seed=0):
    key = jax.random.key(seed)
    k1, k2, k3 = jax.random.split(key, 3)
    st = sac.sac_init(k1, CFG, 5, 2)
    rb = replay.init(32, 5, 2)
    b = replay.Transition(jax.random.normal(k2, (20, 5)), jax.random.uniform(k2, (20, 2)),
                          jax.random.normal(k3, (20,)), jax.random.normal(k3, (20, 5)),
                          jnp.arange(20) % 4 == 0, jnp.arange(20) % 7 == 0)
    rb = replay.add(replay.add(rb, b), b)  # wrapped: insert_pos 8, size 32
    st, _ = sac.sac_update(k3, st, replay.sample(k2, rb, 16), CFG)
    return {"sac": st, "replay": rb, "key": jax.random.key(seed + 100), "raw_key": jax.random.PRNGKey(seed),
            "stage": 2, "env_steps": np.int64(12345), "obs_bf16": jnp.ones((3, 4), jnp.bfloat16) / 3}


def leaves_as_numpy(tree):
    out = []
    for x in jax.tree.leaves(tree):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        out.append(np.asarray(x))
    return out


def assert_bit_identical(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(leaves_as_numpy(a), leaves_as_numpy(b)):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def test_round_trip_bit_identical(tmp_path):
    tree = train_state()
    p = tmp_path / "ckpt.safetensors"
    ck.save(p, tree, metadata={"config": dataclasses.asdict(CFG), "stage": 2})
    back = ck.restore(p, train_state(seed=1))  # template with other values, same structure
    assert_bit_identical(tree, back)
    assert jnp.issubdtype(back["key"].dtype, jax.dtypes.prng_key)
    assert back["stage"] == 2 and isinstance(back["stage"], int)
    assert int(back["replay"].insert_pos) == 8 and int(back["replay"].size) == 32
    meta = ck.read_metadata(p)
    assert meta["stage"] == 2 and tuple(meta["config"]["hidden"]) == (8, 8)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


def test_restored_state_continues_identically(tmp_path):
    tree = train_state()
    p = tmp_path / "c.safetensors"
    ck.save(p, tree)
    back = ck.restore(p, tree)
    k = jax.random.key(9)
    batch = replay.sample(k, tree["replay"], 16)
    s1, _ = sac.sac_update(k, tree["sac"], batch, CFG)
    s2, _ = sac.sac_update(k, back["sac"], replay.sample(k, back["replay"], 16), CFG)
    assert_bit_identical(s1, s2)


def test_failed_write_leaves_previous_checkpoint(tmp_path, monkeypatch):
    p = tmp_path / "c.safetensors"
    old = train_state(0)
    ck.save(p, old)
    before = p.read_bytes()

    def broken_writer(tensors, path, metadata):
        with open(path, "wb") as f:
            f.write(b"\x00" * 100)  # half-written file, then the process "dies"
        raise KeyboardInterrupt("killed mid-save")

    monkeypatch.setattr(ck, "_save_file", broken_writer)
    with pytest.raises(KeyboardInterrupt):
        ck.save(p, train_state(1))
    assert p.read_bytes() == before
    assert_bit_identical(ck.restore(p, old), old)
    assert os.listdir(tmp_path) == ["c.safetensors"]  # temp file cleaned up


def test_missing_file(tmp_path):
    p = tmp_path / "nope.safetensors"
    with pytest.raises(ck.CheckpointError, match="nope.safetensors: checkpoint file not found"):
        ck.restore(p, train_state())


def test_truncated_file(tmp_path):
    p = tmp_path / "c.safetensors"
    ck.save(p, train_state())
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ck.CheckpointError, match="c.safetensors: corrupt"):
        ck.restore(p, train_state())


def test_garbage_file(tmp_path):
    p = tmp_path / "g.safetensors"
    p.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ck.CheckpointError, match="g.safetensors"):
        ck.restore(p, train_state())


def test_flipped_data_byte_detected(tmp_path):
    p = tmp_path / "c.safetensors"
    ck.save(p, train_state())
    data = bytearray(p.read_bytes())
    data[-3] ^= 0xFF  # inside the last tensor's data
    p.write_bytes(bytes(data))
    with pytest.raises(ck.CheckpointError, match="checksum mismatch"):
        ck.restore(p, train_state())


def test_mismatched_template(tmp_path):
    p = tmp_path / "c.safetensors"
    ck.save(p, train_state())
    bad = train_state()
    bad["replay"] = replay.init(64, 5, 2)  # other capacity
    with pytest.raises(ck.CheckpointError, match=r"leaf \['replay'\]\.obs is array float32\(32, 5\)"):
        ck.restore(p, bad)
    bad = train_state()
    bad["obs_bf16"] = jnp.ones((3, 4), jnp.float32)  # other dtype
    with pytest.raises(ck.CheckpointError, match="bfloat16"):
        ck.restore(p, bad)
    bad = train_state()
    del bad["stage"]
    with pytest.raises(ck.CheckpointError, match="leaves"):
        ck.restore(p, bad)


def test_a_checkpoint_of_another_state_layout_names_the_first_differing_leaf(tmp_path):
    # e.g. a SAC state saved before the actor's optimiser had its two Adam groups
    p = tmp_path / "c.safetensors"
    ck.save(p, {"a": jnp.ones(2), "opt": (jnp.zeros(2),)})
    with pytest.raises(ck.CheckpointError, match=r"has 2 leaves, template has 4; first difference: leaf "
                                                 r"\['opt'\]\[0\] where the template has \['opt'\]\['inner'\]"):
        ck.restore(p, {"a": jnp.ones(2), "opt": {"inner": jnp.zeros(2), "z": jnp.zeros(1)}, "zz": jnp.zeros(1)})


def test_foreign_safetensors_file(tmp_path):
    import safetensors.numpy
    p = tmp_path / "f.safetensors"
    safetensors.numpy.save_file({"a": np.zeros(3, np.float32)}, str(p))
    with pytest.raises(ck.CheckpointError, match="not a gtsjax checkpoint"):
        ck.restore(p, {"a": np.zeros(3, np.float32)})


def test_no_pickle_in_file(tmp_path):
    p = tmp_path / "c.safetensors"
    ck.save(p, train_state())
    n = int.from_bytes(p.read_bytes()[:8], "little")
    header = json.loads(p.read_bytes()[8 : 8 + n])  # plain JSON header, safetensors format
    assert "__metadata__" in header


@pytest.mark.parametrize("field, value, expected", [
    ("hidden", 5, "a list of positive integers"),
    ("hidden", ["a"], "a list of positive integers"),
    ("algo", "ppo", "'sac' or 'td3'"),
    ("action_scale", [1.0], "a list of 2 finite numbers > 0"),
    ("action_scale", [0.5, 0.0], "a list of 2 finite numbers > 0"),
    ("config", [1], "a JSON object"),
    ("config", {"substeps": None}, "an integer >= 1"),
    ("config", {"wall_friction": -1}, "null or a finite number >= 0"),
])
def test_a_policy_whose_metadata_has_the_wrong_types_gives_one_error_naming_file_and_field(
        tmp_path, field, value, expected):
    # Was a bare TypeError / KeyError from the template or the evaluation's physics.
    import jax

    from gtsjax.rl import networks as nets
    from gtsjax.rl.policy import load_policy, save_policy
    from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

    meta = {"algo": "sac", "hidden": [4, 4], "action_scale": [0.5, 1.0], "config": {"substeps": 5}}
    actor = nets.actor_init(jax.random.key(0), OBS_DIM, 2, (4, 4))
    path = save_policy(tmp_path, actor, ObsNormalizer.identity(), meta)
    load_policy(tmp_path)  # the good one loads
    save_policy(tmp_path, actor, ObsNormalizer.identity(), dict(meta, **{field: value}))
    import re

    with pytest.raises(ck.CheckpointError, match=f"{re.escape(str(path))}: metadata field '{field}.*"
                                                  f"expected {re.escape(expected)}"):
        load_policy(tmp_path)


def test_a_sac_checkpoint_saved_with_one_actor_adam_group_resumes_with_the_same_next_step(tmp_path):
    # Checkpoints written before the actor's optimiser had two groups hold one optax.adam state;
    # resuming converts it so that the next update is the one the old optimiser would have made.
    from typing import Any

    import optax
    from flax import struct

    from gtsjax.rl.loop import _restore
    from gtsjax.rl.train import PRESETS

    @struct.dataclass
    class Holder:
        learner: Any

    cfg = dataclasses.replace(PRESETS["smoke"], hidden=(8, 8))
    lcfg = cfg.learner_config()
    s = sac.sac_init(jax.random.key(0), lcfg, 5, 2)
    batch = replay.Transition(obs=jnp.ones((16, 5)) * 0.1, action=jnp.zeros((16, 2)) + 0.2,
                              reward=jnp.ones(16), next_obs=jnp.ones((16, 5)) * 0.2,
                              terminated=jnp.zeros(16, bool), truncated=jnp.zeros(16, bool))
    for i in range(4):
        s, _ = sac.sac_update(jax.random.key(i), s, batch, lcfg)
    groups = {g: m.inner_state[0] for g, m in s.actor_opt_state.inner_states.items()}
    assert int(groups["policy"].count) == int(groups["exploration"].count) == 4
    merged = lambda f: {k: getattr(groups["exploration" if k == "log_std" else "policy"], f)[k] for k in s.actor_params}
    legacy = (optax.ScaleByAdamState(count=groups["policy"].count, mu=merged("mu"), nu=merged("nu")), optax.EmptyState())
    assert jax.tree.structure(legacy) == jax.tree.structure(sac.legacy_actor_opt_state(s.actor_params, lcfg))
    p = tmp_path / "old.safetensors"
    ck.save(p, Holder(learner=s.replace(actor_opt_state=legacy)))
    with pytest.raises(ck.CheckpointError, match="first difference"):  # the plain restore refuses it
        ck.restore(p, Holder(learner=s))
    logged = []
    got = _restore(p, Holder(learner=sac.sac_init(jax.random.key(7), lcfg, 5, 2)), cfg, log=logged.append)
    assert "converted to the two-group layout" in logged[0]
    assert_bit_identical(got.learner, s)
    # Every leaf its own buffer: the training chunk donates the state, and one buffer in two
    # leaves fails there ("donate the same buffer twice"; the first conversion shared the count).
    leaves = jax.tree.leaves(got.learner)
    assert len({x.unsafe_buffer_pointer() for x in leaves}) == len(leaves)
    # The converted state's next step is the old single-group Adam's.
    g = jax.tree.map(lambda x: jnp.full_like(x, 0.3), s.actor_params)
    u_old, _ = optax.adam(lcfg.lr).update(g, legacy, s.actor_params)
    u_new, _ = sac._optimizers(lcfg)[0].update(g, got.learner.actor_opt_state, s.actor_params)
    assert_bit_identical(u_new, u_old)
    # (last: donating deletes the buffers)
    jax.jit(lambda x: jax.tree.map(lambda y: y + 0, x), donate_argnums=0)(got.learner)


def test_a_header_whose_leaf_records_are_malformed_is_one_checkpoint_error(tmp_path):
    import safetensors.numpy

    p = tmp_path / "c.safetensors"
    safetensors.numpy.save_file({"x": np.zeros(2, np.float32)}, str(p), metadata={
        "gtsjax_checkpoint": ck.FORMAT_VERSION, "leaves": json.dumps([{"kind": "array"}]), "user": "{}"})
    for read in (ck.leaf_names, lambda q: ck.restore(q, {"x": jnp.zeros(2)})):
        with pytest.raises(ck.CheckpointError, match="c.safetensors: corrupt checkpoint header"):
            read(p)
