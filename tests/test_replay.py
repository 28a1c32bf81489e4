"""FIFO ring buffer: wrap-around contents, insert_pos / size, sampling only written rows, aligned fields."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax import replay


def rows(start, n, obs_dim=3, act_dim=2):
    """Rows whose every field encodes its global index i (so alignment can be checked)."""
    i = np.arange(start, start + n, dtype=np.float32)
    return replay.Transition.make(
        obs=jnp.asarray(np.repeat(i[:, None], obs_dim, 1)),
        action=jnp.asarray(np.repeat(-i[:, None], act_dim, 1)),
        reward=jnp.asarray(i * 10),
        next_obs=jnp.asarray(np.repeat(i[:, None] + 0.5, obs_dim, 1)),
        terminated=jnp.asarray(i.astype(int) % 3 == 0),
        truncated=jnp.asarray(i.astype(int) % 5 == 0),
    )


def assert_aligned(t):
    i = np.asarray(t.obs[:, 0])
    np.testing.assert_array_equal(np.asarray(t.obs), np.repeat(i[:, None], t.obs.shape[1], 1))
    np.testing.assert_array_equal(np.asarray(t.action[:, 0]), -i)
    np.testing.assert_array_equal(np.asarray(t.reward), i * 10)
    np.testing.assert_array_equal(np.asarray(t.next_obs[:, 0]), i + 0.5)
    np.testing.assert_array_equal(np.asarray(t.terminated), i.astype(int) % 3 == 0)
    np.testing.assert_array_equal(np.asarray(t.truncated), i.astype(int) % 5 == 0)


def test_init_shapes_dtypes():
    s = replay.init(7, 3, 2)
    assert s.rows.shape == (7, 2 * 3 + 2 + 3) and s.rows.dtype == jnp.float32  # obs|next_obs|action|r|term|trunc
    assert s.counters.shape == (2,) and s.counters.dtype == jnp.int32
    t = replay.contents(s)
    assert t.obs.shape == (7, 3) and t.next_obs.shape == (7, 3) and t.action.shape == (7, 2)
    assert t.reward.shape == (7,) and t.terminated.dtype == jnp.bool_ and t.truncated.dtype == jnp.bool_
    assert s.insert_pos.dtype == jnp.int32 and s.size.dtype == jnp.int32
    assert int(s.size) == 0 and not bool(replay.is_full(s))


def test_transition_make_packs_fields_into_rows_and_views_return_them():
    t = rows(4, 3)
    assert t.data.shape == (3, 11) and t.obs_dim == 3 and t.act_dim == 2
    np.testing.assert_array_equal(np.asarray(t.data[0]), [4, 4, 4, 4.5, 4.5, 4.5, -4, -4, 40, 0, 0])
    np.testing.assert_array_equal(np.asarray(t.data[1, -3:]), [50, 0, 1])  # 5: truncated only
    assert_aligned(t)
    one = replay.Transition.make(jnp.ones(3), jnp.zeros(2), 1.5, jnp.ones(3), True, False)
    assert one.data.shape == (11,) and float(one.reward) == 1.5 and bool(one.terminated)
    u = t.replace(obs=t.obs * 2, next_obs=t.next_obs * 0)
    np.testing.assert_array_equal(np.asarray(u.obs), 2 * np.asarray(t.obs))
    assert not np.asarray(u.next_obs).any()
    np.testing.assert_array_equal(np.asarray(u.data[:, 6:]), np.asarray(t.data[:, 6:]))
    v = t.replace(truncated=np.ones(3, bool))
    assert np.asarray(v.truncated).all() and np.array_equal(np.asarray(v.data[:, :-1]), np.asarray(t.data[:, :-1]))
    with pytest.raises(TypeError, match=r"unknown field\(s\) \['done'\]"):
        t.replace(done=np.ones(3, bool))


@pytest.mark.parametrize("field, value, message", [
    ("next_obs", np.zeros((3, 4)), r"next_obs has shape \(3, 4\), expected \(3, 3\)"),
    ("action", np.zeros((2, 2)), r"action has shape \(2, 2\), expected \(3,\) \+ \(act_dim,\)"),
    ("terminated", np.zeros((3, 1)), r"terminated has shape \(3, 1\), expected \(3,\)"),
    ("obs", np.zeros((3,)), r"obs has shape \(3,\), expected \(3,\) \+ \(obs_dim,\)"),
])
def test_transition_make_names_the_field_whose_shape_does_not_fit(field, value, message):
    f = dict(obs=np.zeros((3, 3)), action=np.zeros((3, 2)), reward=np.zeros(3), next_obs=np.zeros((3, 3)),
             terminated=np.zeros(3, bool), truncated=np.zeros(3, bool))
    f[field] = value
    with pytest.raises(ValueError, match=message):
        replay.Transition.make(**f)


def test_fifo_wraparound_contents_insert_pos_and_size():
    c = 10
    s = replay.init(c, 3, 2)
    add = jax.jit(replay.add)
    written = []
    for k, n in enumerate([4, 4, 4, 3, 7]):  # 22 rows in total, wraps twice
        start = sum(len(w) for w in written)
        s = add(s, rows(start, n))
        written.append(list(range(start, start + n)))
        total = start + n
        assert int(s.insert_pos) == total % c
        assert int(s.size) == min(total, c)
        assert bool(replay.is_full(s)) == (total >= c)
    flat = [i for w in written for i in w]
    # Row r holds the newest global index i with i % c == r.
    expect = np.zeros(c, np.float32)
    for i in flat:
        expect[i % c] = i
    full = replay.contents(s)
    np.testing.assert_array_equal(np.asarray(full.obs[:, 0]), expect)
    assert_aligned(full)
    # The oldest c rows are gone, the newest c remain.
    assert sorted(expect.tolist()) == flat[-c:]


def test_add_full_capacity_batch_and_too_large():
    s = replay.add(replay.init(5, 3, 2), rows(0, 5))
    assert int(s.insert_pos) == 0 and int(s.size) == 5
    with pytest.raises(ValueError, match="exceeds capacity"):
        replay.add(s, rows(0, 6))
    with pytest.raises(ValueError, match=r"batch.obs has shape \(2, 4\), expected \(2, 3\)"):
        replay.add(s, rows(0, 2, obs_dim=4))
    with pytest.raises(ValueError, match=r"batch.action has shape \(2, 1\), expected \(2, 2\)"):
        replay.add(s, rows(0, 2, act_dim=1))
    with pytest.raises(TypeError, match="must be a Transition"):
        replay.add(s, rows(0, 2).data)


def test_donated_add_matches_plain_add():
    s1 = replay.add(replay.add(replay.init(6, 3, 2), rows(0, 4)), rows(4, 4))
    s2 = replay.add_jit(replay.add_jit(replay.init(6, 3, 2), rows(0, 4)), rows(4, 4))
    for a, b in zip(jax.tree.leaves(s1), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_samples_only_written_rows_and_aligned():
    s = replay.add(replay.init(100, 3, 2), rows(1, 7))  # indices 1..7 in rows 0..6; rows 7.. are zeros
    t = jax.jit(replay.sample, static_argnums=2)(jax.random.key(0), s, 2000)
    i = np.asarray(t.obs[:, 0])
    assert set(i.tolist()) == set(range(1, 8))  # every written row is reached, no unwritten row
    assert_aligned(t)
    assert t.obs.dtype == jnp.float32


def test_sample_after_wrap_covers_whole_buffer():
    s = replay.add(replay.add(replay.init(8, 3, 2), rows(0, 8)), rows(8, 3))
    t = replay.sample(jax.random.key(1), s, 4000)
    assert set(np.asarray(t.obs[:, 0]).tolist()) == set(range(3, 11))
    assert_aligned(t)


def test_can_sample_threshold_and_determinism():
    s = replay.add(replay.init(50, 3, 2), rows(0, 20))
    assert bool(replay.can_sample(s, 20)) and not bool(replay.can_sample(s, 21))
    a = replay.sample(jax.random.key(5), s, 64)
    b = replay.sample(jax.random.key(5), s, 64)
    c = replay.sample(jax.random.key(6), s, 64)
    np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs))
    assert not np.array_equal(np.asarray(a.obs), np.asarray(c.obs))


def test_bfloat16_observations():
    s = replay.add(replay.init(4, 3, 2, obs_dtype=jnp.bfloat16), rows(0, 3))
    assert s.rows.dtype == jnp.uint32 and s.rows.shape == (4, 2 * 2 + 2 + 3)  # 3 bfloat16 -> 2 words
    t = replay.sample(jax.random.key(0), s, 16)
    assert t.obs.dtype == jnp.float32
    assert_aligned(t)  # small integers are exact in bfloat16


def test_bfloat16_buffer_rounds_only_the_observations():
    rng = np.random.default_rng(0)
    f = dict(obs=rng.normal(size=(5, 7)), action=rng.uniform(-1, 1, (5, 2)), reward=rng.normal(size=5),
             next_obs=rng.normal(size=(5, 7)), terminated=np.arange(5) % 2 == 0, truncated=np.arange(5) == 3)
    b = replay.Transition.make(**f)
    t = replay.contents(replay.add(replay.init(5, 7, 2, obs_dtype=jnp.bfloat16), b))
    for name in ("obs", "next_obs"):
        want = np.asarray(jnp.asarray(f[name], jnp.float32).astype(jnp.bfloat16).astype(jnp.float32))
        np.testing.assert_array_equal(np.asarray(getattr(t, name)), want)
        assert not np.array_equal(want, np.asarray(f[name], np.float32))  # rounding did happen
    for name in ("action", "reward", "terminated", "truncated"):  # bit-exact float32 / flags
        np.testing.assert_array_equal(np.asarray(getattr(t, name)), np.asarray(getattr(b, name)))


def test_init_refuses_other_observation_dtypes():
    with pytest.raises(ValueError, match="obs_dtype must be float32 or bfloat16, got float16"):
        replay.init(4, 3, 2, obs_dtype=jnp.float16)


def test_memory_at_paper_size_under_budget():
    s = jax.eval_shape(lambda: replay.init(1_000_000, 96, 2))
    nbytes = sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(s))
    assert nbytes == 788_000_008
    assert nbytes < 0.8e9
    half = jax.eval_shape(lambda: replay.init(1_000_000, 96, 2, obs_dtype=jnp.bfloat16))
    assert sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(half)) == 404_000_008


def test_insert_scan_benchmark_writes_fresh_rows_at_each_step_and_wraps():
    from gtsjax.rl.bench import _insert_scan

    cap, rows, length = 10, 4, 3
    batch = replay.Transition.make(jnp.zeros((rows, 2)), jnp.zeros((rows, 1)), jnp.arange(rows, dtype=jnp.float32),
                                   jnp.zeros((rows, 2)), jnp.zeros((rows,), bool), jnp.ones((rows,), bool))
    s = replay.init(cap, 2, 1).with_counters(8, 0)
    s = _insert_scan(batch, length)(s)
    # 12 rows from position 8 wrap twice over a 10-row buffer: step i's rows are reward 0..3 + i
    assert int(s.insert_pos) == (8 + length * rows) % cap and int(s.size) == cap
    expect = np.zeros(cap, np.float32)
    for i in range(length):
        expect[(8 + i * rows + np.arange(rows)) % cap] = np.arange(rows) + i
    t = replay.contents(s)
    np.testing.assert_array_equal(np.asarray(t.reward), expect)
    assert float(t.obs[(8 + 2 * rows) % cap, 0]) == 2.0  # every field but the flags carries the step's offset
    assert float(t.action[(8 + 2 * rows) % cap, 0]) == 2.0
    np.testing.assert_array_equal(np.asarray(t.data[:, -2:]), np.tile([0.0, 1.0], (cap, 1)))  # flags stay 0 / 1


def test_bench_replay_insert_reports_the_call_the_scan_and_the_floor():
    from gtsjax.rl.bench import bench_replay_insert

    r = bench_replay_insert(capacity=1000, n=20, repeats=1, scan_length=10)
    assert set(r) == {"ms_per_insert", "ms_per_insert_in_scan", "ms_per_call_floor"}
    assert all(0 < v < 1e3 for v in r.values())


@pytest.mark.parametrize("obs_dtype", [jnp.float32, jnp.bfloat16])
def test_v1_layout_converts_to_the_same_rows_and_counters(obs_dtype):
    from gtsjax.replay import buffer as rb

    s = replay.add(replay.add(replay.init(6, 3, 2, obs_dtype=obs_dtype), rows(0, 4)), rows(4, 4))  # wrapped
    t = replay.contents(s)
    tmpl = rb.v1_template(s)
    v1 = rb.ReplayStateV1(t.obs.astype(tmpl.obs.dtype), t.action, t.reward, t.next_obs.astype(tmpl.obs.dtype),
                          t.terminated, t.truncated, s.insert_pos, s.size)
    assert [(x.shape, x.dtype) for x in jax.tree.leaves(v1)] == [(x.shape, x.dtype) for x in jax.tree.leaves(tmpl)]
    back = rb.from_v1(v1, replay.init(6, 3, 2, obs_dtype=obs_dtype))
    np.testing.assert_array_equal(np.asarray(back.rows), np.asarray(s.rows))
    assert (int(back.insert_pos), int(back.size)) == (2, 6)
