"""Eq. (1) and Eq. (2) against hand-computed cases."""

import jax.numpy as jnp
import numpy as np

from gtsjax.env.rewards import RewardParams, overtaking_reward, racing_reward, reward_wall_flag
from gtsjax.track import wrap_progress

L = 1000.0


def test_racing_reward_is_progress_minus_wall_penalty():
    # 8 m of progress at 40 m/s with a wall hit: 8 - 0.005 * 1600 = 0
    assert float(racing_reward(8.0, 1.0, 40.0, 0.005)) == np.float32(0.0)
    assert float(racing_reward(8.0, 0.0, 40.0, 0.005)) == 8.0


def test_reward_wall_flag_is_contact_or_within_the_margin():
    rho = jnp.array([0.0, 1.0, 0.0, 0.0, 1.0])
    clear = jnp.array([0.29, 0.5, 0.31, -0.01, 0.0])
    np.testing.assert_array_equal(np.asarray(reward_wall_flag(rho, clear, 0.3)), [1, 1, 0, 1, 1])
    # margin 0: the paper's flag, whatever the clearance (even a rounding-negative one)
    np.testing.assert_array_equal(np.asarray(reward_wall_flag(rho, clear, 0.0)), np.asarray(rho))


def test_progress_across_start_finish_adds_not_jumps_back():
    # From s = 998 to s = 3: 5 m forward, never -995.
    assert np.isclose(float(wrap_progress(jnp.float32(3.0 - 998.0), L)), 5.0)
    # Backwards across the line: from s = 2 to s = 997 is -5 m.
    assert np.isclose(float(wrap_progress(jnp.float32(997.0 - 2.0), L)), -5.0)


def test_overtaking_reward_hand_computed_with_wrap():
    rp = RewardParams.overtaking(c_w=0.005, c_c=0.01, c_r=0.5, c_d=100.0)
    # Ego at s=999 moved 6 m (wrapping past the line to s=5); opponent A 50 m ahead (at s=55)
    # moved 4 m; opponent B 150 m ahead (beyond c_d) moved 1 m; ego touched a car at 30 m/s.
    s_ego = jnp.array(5.0)
    s_opp = jnp.array([55.0, 155.0])
    ds_opp = jnp.array([4.0, 1.0])
    r, term = overtaking_reward(jnp.array(6.0), 0.0, 1.0, jnp.array(30.0), s_ego, s_opp, ds_opp,
                                jnp.ones(2), L, rp)
    # racing 6 - car penalty 0.01 * 900 + 0.5 * (6 - 4) for A only
    assert np.isclose(float(term), 1.0)
    assert np.isclose(float(r), 6.0 - 9.0 + 1.0)


def test_overtaking_term_rewards_pulling_away_after_the_pass_and_across_the_line():
    rp = RewardParams.overtaking(c_w=0.0, c_c=0.0, c_r=1.0, c_d=100.0)
    # Opponent just behind the ego across the start line: ego at s=2, opponent at s=990 (12 m back).
    r, term = overtaking_reward(jnp.array(8.0), 0.0, 0.0, jnp.array(50.0), jnp.array(2.0),
                                jnp.array([990.0]), jnp.array([7.0]), jnp.ones(1), L, rp)
    assert np.isclose(float(term), 1.0)  # gained 1 m on the car behind
    assert np.isclose(float(r), 9.0)


def test_inactive_opponents_never_count():
    rp = RewardParams.overtaking(c_r=1.0)
    r, term = overtaking_reward(jnp.array(8.0), 0.0, 0.0, jnp.array(0.0), jnp.array(0.0),
                                jnp.array([10.0]), jnp.array([0.0]), jnp.zeros(1), L, rp)
    assert float(term) == 0.0 and float(r) == 8.0


def test_stage_one_weights_reduce_eq2_to_eq1():
    rp = RewardParams.racing(c_w=0.005)
    r, _ = overtaking_reward(jnp.array(7.0), 1.0, 1.0, jnp.array(20.0), jnp.array(0.0),
                             jnp.array([10.0]), jnp.array([3.0]), jnp.ones(1), L, rp)
    assert np.isclose(float(r), float(racing_reward(7.0, 1.0, 20.0, 0.005)))
