"""FIFO ring buffer: wrap-around contents, insert_pos / size, sampling only written rows, aligned fields."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax import replay


def rows(start, n, obs_dim=3, act_dim=2):
    """Rows whose every field encodes its global index i (so alignment can be checked)."""
    i = np.arange(start, start + n, dtype=np.float32)
    return replay.Transition(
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
    assert s.obs.shape == (7, 3) and s.next_obs.shape == (7, 3) and s.action.shape == (7, 2)
    assert s.reward.shape == (7,) and s.terminated.dtype == jnp.bool_ and s.truncated.dtype == jnp.bool_
    assert s.insert_pos.dtype == jnp.int32 and s.size.dtype == jnp.int32
    assert int(s.size) == 0 and not bool(replay.is_full(s))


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
    np.testing.assert_array_equal(np.asarray(s.obs[:, 0]), expect)
    full = replay.Transition(s.obs, s.action, s.reward, s.next_obs, s.terminated, s.truncated)
    assert_aligned(full)
    # The oldest c rows are gone, the newest c remain.
    assert sorted(expect.tolist()) == flat[-c:]


def test_add_full_capacity_batch_and_too_large():
    s = replay.add(replay.init(5, 3, 2), rows(0, 5))
    assert int(s.insert_pos) == 0 and int(s.size) == 5
    with pytest.raises(ValueError, match="exceeds capacity"):
        replay.add(s, rows(0, 6))
    with pytest.raises(ValueError, match="batch.obs has shape"):
        replay.add(s, rows(0, 2, obs_dim=4))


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
    assert s.obs.dtype == jnp.bfloat16
    t = replay.sample(jax.random.key(0), s, 16)
    assert t.obs.dtype == jnp.float32
    assert_aligned(t)  # small integers are exact in bfloat16


def test_memory_at_paper_size_under_budget():
    s = jax.eval_shape(lambda: replay.init(1_000_000, 96, 2))
    nbytes = sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(s))
    assert nbytes == 782_000_008
    assert nbytes < 0.8e9


def test_insert_scan_benchmark_writes_fresh_rows_at_each_step_and_wraps():
    from gtsjax.rl.bench import _insert_scan

    cap, rows, length = 10, 4, 3
    batch = replay.Transition(jnp.zeros((rows, 2)), jnp.zeros((rows, 1)), jnp.arange(rows, dtype=jnp.float32),
                              jnp.zeros((rows, 2)), jnp.zeros((rows,), bool), jnp.zeros((rows,), bool))
    s = replay.init(cap, 2, 1).replace(insert_pos=jnp.int32(8))
    s = _insert_scan(batch, length)(s)
    # 12 rows from position 8 wrap twice over a 10-row buffer: step i's rows are reward 0..3 + i
    assert int(s.insert_pos) == (8 + length * rows) % cap and int(s.size) == cap
    expect = np.zeros(cap, np.float32)
    for i in range(length):
        expect[(8 + i * rows + np.arange(rows)) % cap] = np.arange(rows) + i
    np.testing.assert_array_equal(np.asarray(s.reward), expect)
    assert float(s.obs[(8 + 2 * rows) % cap, 0]) == 2.0  # every float leaf carries the step's offset


def test_bench_replay_insert_reports_the_call_the_scan_and_the_floor():
    from gtsjax.rl.bench import bench_replay_insert

    r = bench_replay_insert(capacity=1000, n=20, repeats=1, scan_length=10)
    assert set(r) == {"ms_per_insert", "ms_per_insert_in_scan", "ms_per_call_floor"}
    assert all(0 < v < 1e3 for v in r.values())


# ------------------------------------------------------------------------------------- n-step


def _nstep_reference(rew, term, trunc, first, n, stride, gamma):
    """(return, last row, discount, rewards summed) of a sample starting at buffer row `first`,
    walked row by row."""
    c = len(rew)
    ret, k = 0.0, 0
    while True:
        row = (first + k * stride) % c
        ret += gamma ** k * rew[row]
        k += 1
        if term[row] or trunc[row] or k == n:
            return ret, row, gamma ** k, k


# before and after the ring wraps (capacity 12 = 6 steps of 2 cars), and a capacity that is not a
# multiple of the cars (a step's rows straddle the wrap)
@pytest.mark.parametrize("steps,cap", [(5, 12), (13, 12), (9, 13)])
def test_nstep_sums_discounted_rewards_stops_at_episode_ends_and_discounts_the_bootstrap(steps, cap):
    cars, n, gamma = 2, 3, 0.9
    rng = np.random.default_rng(steps)
    st = replay.init(cap, 3, 2)
    for t in range(steps):
        batch = rows(t * cars, cars)
        st = replay.add(st, batch.replace(reward=jnp.asarray(rng.normal(size=cars), jnp.float32),
                                          terminated=jnp.asarray(rng.random(cars) < 0.2),
                                          truncated=jnp.asarray(rng.random(cars) < 0.2)))
    b = replay.sample_nstep(jax.random.key(1), st, 400, n, cars, gamma)
    rew, term, trunc = (np.asarray(x) for x in (st.reward, st.terminated, st.truncated))
    first_ids = np.asarray(b.obs[:, 0]).astype(int)  # rows() writes the global index into obs
    written = steps * cars
    oldest = max(0, written - cap)
    # first rows: every written row with n - 1 successors, and only those
    assert set(first_ids) == set(range(oldest, written - (n - 1) * cars))
    for j, gid in enumerate(first_ids):
        ret, last_row, disc, m = _nstep_reference(rew, term, trunc, gid % cap, n, cars, gamma)
        np.testing.assert_allclose(float(b.reward[j]), ret, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(float(b.discount[j]), disc, rtol=1e-6)
        assert float(b.next_obs[j, 0]) == float(st.next_obs[last_row, 0])
        assert bool(b.terminated[j]) == term[last_row] and bool(b.truncated[j]) == trunc[last_row]
        assert float(b.action[j, 0]) == -gid  # the first row's action
        # the look-ahead stays with the same car: the last row is that car's m - 1 steps later
        assert int(st.obs[last_row, 0]) == gid + (m - 1) * cars


def test_nstep_of_one_is_the_one_step_transition_with_gamma_and_bad_arguments_are_refused():
    st = replay.add(replay.init(20, 3, 2), rows(0, 20))
    b = replay.sample_nstep(jax.random.key(0), st, 64, 1, 4, 0.99)
    assert_aligned(b)
    np.testing.assert_allclose(np.asarray(b.discount), 0.99)
    assert replay.sample(jax.random.key(0), st, 64).discount is None
    for n, stride in [(0, 4), (2, 0), (6, 4)]:  # (6 - 1) * 4 = 20 rows of look-ahead: no room
        with pytest.raises(ValueError, match="sample_nstep"):
            replay.sample_nstep(jax.random.key(0), st, 8, n, stride, 0.99)


def test_add_refuses_a_batch_that_carries_a_discount_instead_of_dropping_it():
    b = rows(0, 4)
    with pytest.raises(ValueError, match="replay.add: batch.discount must be None"):
        replay.add(replay.init(7, 3, 2), b.replace(discount=jnp.full((4,), 0.9, jnp.float32)))
    assert int(replay.add(replay.init(7, 3, 2), b).size) == 4
