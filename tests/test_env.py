"""The world: determinism, batching, auto-reset, sanitised actions, no recompiles, contact."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax.env import Env, RewardParams, racing_reward
from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer


def _roll(env, params, key, n=5, act=None):
    state, obs = env.reset(key, params)
    step = jax.jit(env.step)
    act = jnp.tile(jnp.array([0.05, 0.7]), (env.n_groups, 1)) if act is None else act
    outs = []
    for i in range(n):
        state, obs, r, te, tr, info = step(jax.random.fold_in(key, i), state, act, params)
        outs.append((obs, r))
    return state, outs


@pytest.fixture(scope="module")
def small(expressway):
    env = Env.for_track(expressway, n_sims=1, n_egos=4, n_opponents=1)
    return env, env.default_params(expressway, scenario="stage2")


def test_same_key_gives_identical_arrays_and_another_key_differs(small):
    env, params = small
    s1, o1 = _roll(env, params, jax.random.key(3))
    s2, o2 = _roll(env, params, jax.random.key(3))
    s3, o3 = _roll(env, params, jax.random.key(4))
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(s1.car.pos), np.asarray(s3.car.pos))


def test_batched_step_equals_single_group_steps(small, expressway):
    env, params = small
    state, _ = env.reset(jax.random.key(0), params)
    act = jnp.array([[0.1, 1.0], [-0.2, 0.5], [0.0, -1.0], [0.3, 0.2]])
    key = jax.random.key(9)
    batched = jax.jit(env.step)(key, state, act, params)
    one = Env.for_track(expressway, n_sims=1, n_egos=1, n_opponents=1)
    step1 = jax.jit(one.step)
    for g in range(4):
        sg = jax.tree_util.tree_map(lambda x: x[g:g + 1], state)
        out = step1(key, sg, act[g:g + 1], params)
        np.testing.assert_allclose(np.asarray(out[1]), np.asarray(batched[1][g:g + 1]), rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(np.asarray(out[0].car.pos), np.asarray(batched[0].car.pos[g:g + 1]), atol=1e-4)


def test_jitted_step_equals_unjitted(small):
    env, params = small
    state, _ = env.reset(jax.random.key(1), params)
    act = jnp.tile(jnp.array([0.1, 1.0]), (4, 1))
    a = jax.jit(env.step)(jax.random.key(2), state, act, params)
    b = env.step(jax.random.key(2), state, act, params)
    np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b[1]), rtol=1e-5, atol=1e-4)


def test_observation_has_table_one_layout(small):
    env, params = small
    state, obs = env.reset(jax.random.key(0), params)
    assert obs.shape == (4, OBS_DIM)
    lid = np.asarray(obs[:, 7:79])
    assert np.all(lid > 0) and np.all(lid <= 20.0)
    np.testing.assert_allclose(np.asarray(obs[:, 0]), np.asarray(state.car.vx[:, 0]), rtol=1e-6)


def test_nonfinite_and_out_of_range_actions_are_replaced_clipped_and_counted(small):
    env, params = small
    state, _ = env.reset(jax.random.key(0), params)
    act = jnp.array([[jnp.nan, 1.0], [jnp.inf, -jnp.inf], [50.0, -50.0], [0.0, 0.0]])
    new, obs, r, te, tr, info = jax.jit(env.step)(jax.random.key(1), state, act, params)
    assert int(info["n_nonfinite_actions"]) == 3
    assert np.all(np.isfinite(np.asarray(obs)))
    assert np.isclose(float(new.prev_steer[2]), float(params.vehicle.max_steer))
    assert float(new.prev_steer[0]) == 0.0


def test_truncation_resets_inside_jit_with_a_fresh_start_and_keeps_final_obs(expressway):
    env = Env.for_track(expressway, n_sims=1, n_egos=3, n_opponents=0)
    params = env.default_params(expressway, max_steps=3)
    state, _ = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    act = jnp.tile(jnp.array([0.0, 1.0]), (3, 1))
    starts = []
    for i in range(7):
        state, obs, r, te, tr, info = step(jax.random.key(100 + i), state, act, params)
        if bool(tr[0]):
            assert np.all(np.asarray(state.t) == 0)
            assert not np.allclose(np.asarray(obs), np.asarray(info["final_obs"]))
            starts.append(np.asarray(state.s[:, 0]))
    assert len(starts) == 2
    assert not np.allclose(starts[0], starts[1])  # each reset draws a new start


def test_changing_traced_params_never_recompiles(expressway):
    env = Env.for_track(expressway, n_sims=1, n_egos=2, n_opponents=1)
    p1 = env.default_params(expressway, scenario="stage1")
    step = jax.jit(env.step)
    state, _ = env.reset(jax.random.key(0), p1)
    act = jnp.zeros((2, 2))
    step(jax.random.key(1), state, act, p1)
    p2 = env.default_params(expressway, scenario="stage2", reward=RewardParams.overtaking(0.01, 0.01, wall_margin=0.3))
    p2 = p2.replace(vehicle=p2.vehicle.replace(mu=jnp.float32(1.3)))
    step(jax.random.key(1), state, act, p2)
    assert step._cache_size() == 1


def test_the_opponents_drive_the_car_the_params_give_on_its_own_speed_profile(expressway):
    # The default driver params once came from the Audi whatever `vehicle` was: with less grip the
    # opponents drove the Audi's speeds, line and tables in a car that cannot take them.
    from gtsjax.opponents.ai import ai_driver_params
    from gtsjax.vehicle import audi_tt_cup

    env = Env.for_track(expressway, n_sims=1, n_egos=1, n_opponents=1)
    slippery = audi_tt_cup().replace(mu=jnp.float32(1.2))
    got = env.default_params(expressway, scenario="stage2", vehicle=slippery).driver
    np.testing.assert_array_equal(got.speed, ai_driver_params(expressway, slippery).speed)
    np.testing.assert_array_equal(got.ai.a_lat, ai_driver_params(expressway, slippery).ai.a_lat)
    audi = env.default_params(expressway, scenario="stage2").driver
    assert float(jnp.mean(got.speed)) < 0.97 * float(jnp.mean(audi.speed))  # slower, as a car with less grip

def test_a_scenario_whose_gaps_wrap_onto_another_car_is_refused_with_the_track_and_cars_named():
    # Setting B's opponents start 200-1000 m ahead: on an 800 m lap car 4 once started on the ego.
    from gtsjax.track import make_track

    phi = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
    R = 800.0 / (2.0 * np.pi)
    ring = make_track(R * np.stack([np.cos(phi), np.sin(phi)], 1), np.full(400, 5.0), np.full(400, 5.0),
                      name="ring800")
    env = Env.for_track(ring, n_sims=1, n_egos=1, n_opponents=5)
    with pytest.raises(ValueError, match=r"scenario 'B' on track 'ring800' \(800 m\): cars 0 and 4 would start "
                                         r"0\.\d m apart .* use a longer track"):
        env.default_params(ring, scenario="B")
    env.default_params(ring, scenario="A")  # 50-250 m: apart on this lap too

def test_stage_two_scenario_places_one_opponent_200m_ahead(expressway):
    env = Env.for_track(expressway, n_sims=1, n_egos=8, n_opponents=1)
    params = env.default_params(expressway, scenario="stage2")
    state, _ = env.reset(jax.random.key(5), params)
    from gtsjax.track import wrap_progress

    gap = np.asarray(wrap_progress(state.s[:, 1] - state.s[:, 0], expressway.length))
    np.testing.assert_allclose(gap, 200.0, atol=0.5)
    assert np.all(np.asarray(state.active))
    # Starts are spread over the track.
    assert np.ptp(np.asarray(state.s[:, 0])) > 0.3 * float(expressway.length)


def test_wall_never_tunnelled_head_on_at_300_kmh(stadium):
    env = Env.for_track(stadium, n_sims=1, n_egos=2, n_opponents=0)
    params = env.default_params(stadium)
    state, _ = env.reset(jax.random.key(0), params)
    # Both cars mid-straight (y = -100), pointing straight at the left (inner) or right wall.
    pos = jnp.array([[[0.0, -100.0]], [[10.0, -100.0]]])
    yaw = jnp.array([[np.pi / 2], [-np.pi / 2]])
    from gtsjax.track import project_global

    s, d, idx = project_global(stadium, pos)
    state = state.replace(car=state.car.replace(pos=pos, yaw=yaw, vx=jnp.full((2, 1), 300 / 3.6),
                                                vy=jnp.zeros((2, 1))), s=s, idx=idx)
    step = jax.jit(env.step)
    hit = []
    for i in range(30):
        state, obs, r, te, tr, info = step(jax.random.key(i), state, jnp.array([[0.0, 1.0], [0.0, 1.0]]), params)
        _, d, _ = project_global(stadium, state.car.pos)
        assert np.all(np.abs(np.asarray(d)) < 5.0 - 0.85), np.asarray(d)
        hit.append(np.asarray(info["rho_w"]))
    assert np.all(hit[0] == 1.0)
    assert np.all(np.isfinite(np.asarray(obs)))


def test_wall_margin_charges_the_penalty_near_a_wall_but_the_contact_flags_stay_true(stadium):
    from gtsjax.track import project_global

    env = Env.for_track(stadium, n_sims=1, n_egos=3, n_opponents=0)
    base = env.default_params(stadium)
    state, _ = env.reset(jax.random.key(0), base)
    half_w = 0.5 * float(base.vehicle.width)
    # Mid bottom straight (tangent +x, left normal +y, 5 m each side), 20 m/s along it: 0.2 m
    # from the left wall, 0.2 m from the right wall, and on the centre line.
    y = jnp.array([-100.0 + 5.0 - half_w - 0.2, -100.0 - 5.0 + half_w + 0.2, -100.0])
    pos = jnp.stack([jnp.zeros(3), y], -1)[:, None]
    s, d, idx = project_global(stadium, pos)
    state = state.replace(car=state.car.replace(pos=pos, yaw=jnp.zeros((3, 1)), vx=jnp.full((3, 1), 20.0),
                                                vy=jnp.zeros((3, 1)), r=jnp.zeros((3, 1))), s=s, idx=idx)
    drifting = state.replace(car=state.car.replace(vy=jnp.array([[0.0], [0.0], [3.0]])))
    act = jnp.zeros((3, 2))
    step = jax.jit(env.step)
    out = {}
    for m in (0.0, 0.1, 0.3):
        params = base.replace(reward=RewardParams.racing(c_w=0.005, wall_margin=m))
        _, obs, r, _, _, info = step(jax.random.key(1), state, act, params)
        out[m] = np.asarray(r)
        np.testing.assert_array_equal(np.asarray(info["rho_w"]), 0.0)  # no contact: the true flag
        np.testing.assert_array_equal(np.asarray(obs)[:, 80], 0.0)  # and the observed one
        np.testing.assert_allclose(np.asarray(info["wall_clearance"]), [0.2, 0.2, 5.0 - half_w], atol=2e-3)
        np.testing.assert_array_equal(np.asarray(info["rho_w_reward"]), [1.0, 1.0, 0.0] if m == 0.3 else 0.0)
    assert step._cache_size() == 1
    speed = np.asarray(info["speed"])
    # margin 0 is Eq. (1) exactly
    np.testing.assert_array_equal(out[0.0], np.asarray(racing_reward(info["progress"], info["rho_w"], info["speed"],
                                                                     jnp.float32(0.005))))
    # the clearance is the end-of-step pose's (the centre car drifts left during the step)
    from gtsjax.contact import wall_clearance
    from gtsjax.track.geometry import project_frame

    st2, *_, info2 = step(jax.random.key(1), drifting, act, base)
    _, d2, _, nrm2, wl2, wr2 = project_frame(stadium, st2.car.pos[:, 0], st2.idx[:, 0])
    np.testing.assert_allclose(np.asarray(info2["wall_clearance"]),
                               np.asarray(wall_clearance(d2, st2.car.yaw[:, 0], nrm2, wl2, wr2, base.vehicle)), atol=1e-5)
    assert float(info2["wall_clearance"][2]) < 5.0 - half_w - 0.1
    np.testing.assert_array_equal(out[0.1], out[0.0])  # 0.2 m is outside a 0.1 m margin
    np.testing.assert_allclose(out[0.0] - out[0.3], [0.005 * speed[0] ** 2, 0.005 * speed[1] ** 2, 0.0],
                               rtol=1e-5)


def test_normalizer_zscores_features_and_minmax_scales_lidar(small):
    env, params = small
    state, obs = env.reset(jax.random.key(0), params)
    norm = ObsNormalizer.fit(obs)
    z = np.asarray(norm(obs))
    assert np.all(np.isfinite(z))
    np.testing.assert_allclose(z[:, 7:79], np.asarray(obs[:, 7:79]) / 20.0, rtol=1e-6)
    # v_z is constant 0: std falls back to 1, no division by zero.
    assert float(norm.std[2]) == 1.0 and np.allclose(z[:, 2], 0.0)


def test_jittering_over_the_line_never_records_a_short_lap(stadium):
    from gtsjax.track import pose_at, project_global

    env = Env.for_track(stadium, n_sims=1, n_egos=1, n_opponents=0)
    params = env.default_params(stadium)
    state, _ = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    L = float(stadium.length)

    def place(st, s):
        pos, yaw = pose_at(stadium, jnp.array([[s]]), jnp.zeros((1, 1)))
        ss, _, idx = project_global(stadium, pos)
        return st.replace(car=st.car.replace(pos=pos, yaw=yaw, vx=jnp.full((1, 1), 10.0),
                                             vy=jnp.zeros((1, 1)), r=jnp.zeros((1, 1))),
                          s=ss, idx=idx)

    act = jnp.array([[0.0, 0.0]])
    for _ in range(3):  # cross forward, teleport back before the line, cross again
        state = place(state, L - 0.5)
        state, *_rest, info = step(jax.random.key(1), state, act, params)
        assert not np.isfinite(float(info["lap_time"][0]))
    assert bool(state.crossed[0, 0])
    assert not np.isfinite(float(state.best_lap[0, 0]))


def test_params_built_under_a_trace_skip_the_start_check_and_keep_their_structure(expressway):
    # The trainer builds its state's shapes with jax.eval_shape, which traces default_params: the
    # start check must not turn a tracer into a number there (it once failed every resume).
    env = Env.for_track(expressway, n_sims=1, n_egos=1, n_opponents=1)
    driver = env.default_params(expressway, scenario="stage2").driver
    shapes = jax.eval_shape(lambda: env.default_params(expressway, scenario="stage2", driver=driver))
    assert shapes.scenario.gaps.shape == (1,) and shapes.max_steps.dtype == jnp.int32
