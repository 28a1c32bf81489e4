"""Car-vs-car contact: overlapping cars of one group are separated; other groups never touch."""

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.contact import car_contact
from gtsjax.vehicle import CarState, audi_tt_cup

P = audi_tt_cup()


def _cars(pos, yaw, vx):
    pos = jnp.asarray(pos, jnp.float32)
    yaw = jnp.asarray(yaw, jnp.float32)
    return CarState.at_rest(pos, yaw, jnp.asarray(vx, jnp.float32))


def test_rear_end_overlap_is_separated_flagged_and_closing_speed_removed():
    # Group 0: car 1 drives at 40 m/s into car 0 (20 m/s) from 3 m behind (bodies overlap 1.2 m).
    car = _cars([[[0.0, 0.0], [-3.0, 0.0]]], [[0.0, 0.0]], [[20.0, 40.0]])
    new, hit = car_contact(car, jnp.ones((1, 2), bool), P)
    assert np.all(np.asarray(hit))
    gap = float(new.pos[0, 0, 0] - new.pos[0, 1, 0])
    assert gap > 3.0
    # Momentum conserved (equal masses) and the cars no longer approach each other.
    np.testing.assert_allclose(float(new.vx[0, 0] + new.vx[0, 1]), 60.0, rtol=1e-5)
    assert float(new.vx[0, 1]) <= float(new.vx[0, 0]) + 1e-4


def test_car_restitution_is_a_traced_parameter_that_sets_the_separating_speed():
    # The rear-end case of the first test: both cars on the x axis, so the pair normal is exactly
    # x. After the impulse they separate at e times the 20 m/s closing speed, momentum kept; one
    # compile for every e.
    car = _cars([[[0.0, 0.0], [-3.0, 0.0]]], [[0.0, 0.0]], [[20.0, 40.0]])
    fn = jax.jit(lambda p: car_contact(car, jnp.ones((1, 2), bool), p))
    for e in (0.0, 0.2, 0.8):
        new, hit = fn(P.replace(car_restitution=jnp.float32(e)))
        assert np.all(np.asarray(hit))
        np.testing.assert_allclose(float(new.vx[0, 0] - new.vx[0, 1]), e * 20.0, atol=1e-3)
        np.testing.assert_allclose(float(new.vx[0, 0] + new.vx[0, 1]), 60.0, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(new.vy), 0.0, atol=1e-6)
    assert fn._cache_size() == 1


def test_cars_apart_or_inactive_are_untouched():
    car = _cars([[[0.0, 0.0], [-10.0, 0.0]], [[0.0, 0.0], [-3.0, 0.0]]], [[0.0, 0.0]] * 2,
                [[20.0, 30.0]] * 2)
    active = jnp.array([[True, True], [True, False]])
    new, hit = car_contact(car, active, P)
    assert not np.any(np.asarray(hit))
    np.testing.assert_array_equal(np.asarray(new.pos), np.asarray(car.pos))


def test_groups_never_interact():
    # Two groups whose cars share the same coordinates: each group is its own world.
    car = _cars([[[0.0, 0.0], [-10.0, 0.0]], [[0.0, 0.0], [10.0, 0.0]]], [[0.0, 0.0]] * 2,
                [[20.0, 20.0]] * 2)
    new, hit = car_contact(car, jnp.ones((2, 2), bool), P)
    assert not np.any(np.asarray(hit))


def test_side_by_side_overlap_pushes_cars_apart_laterally():
    car = _cars([[[0.0, 0.0], [0.0, 1.5]]], [[0.0, 0.0]], [[30.0, 30.0]])
    new, hit = car_contact(car, jnp.ones((1, 2), bool), P)
    assert np.all(np.asarray(hit))
    assert float(new.pos[0, 1, 1] - new.pos[0, 0, 1]) > 1.5


def test_footprint_extent_equals_the_farthest_corner_along_the_normal():
    from gtsjax.contact import footprint_corners, footprint_extent

    rng = np.random.default_rng(0)
    yaw = jnp.asarray(rng.uniform(-np.pi, np.pi, 64), jnp.float32)
    ang = rng.uniform(-np.pi, np.pi, 64)
    nrm = jnp.asarray(np.stack([np.cos(ang), np.sin(ang)], -1), jnp.float32)
    pos = jnp.asarray(rng.normal(size=(64, 2)) * 100, jnp.float32)
    corners = np.asarray(footprint_corners(pos, yaw, P)) - np.asarray(pos)[:, None]
    along = np.einsum("ncx,nx->nc", corners, np.asarray(nrm))
    ext = np.asarray(footprint_extent(yaw, nrm, P))
    np.testing.assert_allclose(ext, along.max(1), atol=1e-4)
    np.testing.assert_allclose(-ext, along.min(1), atol=1e-4)
    # a car square to the wall reaches out by half its width
    np.testing.assert_allclose(float(footprint_extent(jnp.float32(0.0), jnp.array([0.0, 1.0]), P)), 0.5 * P.width, rtol=1e-6)


def test_wall_scrape_friction_and_restitution_are_traced_parameters(stadium):
    # A car 0.5 m from the left wall of the straight, heading 0.2 rad into it at 40 m/s: the body
    # overlaps the wall. Normal speed 40 sin 0.2 into the wall, 40 cos 0.2 along it.
    from gtsjax.contact import wall_contact

    xy = np.asarray(stadium.xy)
    i0 = int(np.argmin(np.abs(xy[:, 0] - 0.5 * (xy[:, 0].min() + xy[:, 0].max())) + np.abs(xy[:, 1] - xy[:, 1].min())))
    t, n = np.asarray(stadium.tangent[i0]), np.asarray(stadium.normal[i0])
    pos = np.asarray(stadium.xy[i0]) + 4.5 * n
    car = _cars([pos], [np.arctan2(t[1], t[0]) + 0.2], [40.0])
    idx = jnp.array([i0])
    fn = jax.jit(lambda p: wall_contact(stadium, car, idx, p))
    vn0, vt0 = 40.0 * np.sin(0.2), 40.0 * np.cos(0.2)
    for mu, e in [(0.0, 0.1), (0.5, 0.1), (0.5, 0.3)]:
        out, _, _, _, hit = fn(P.replace(wall_friction=jnp.float32(mu), wall_restitution=jnp.float32(e)))
        v = np.asarray(out.world_velocity())[0]
        assert bool(hit[0])
        np.testing.assert_allclose(v @ n, -e * vn0, atol=1e-3)  # bounced back at e times the speed
        np.testing.assert_allclose(v @ t, vt0 - mu * (1 + e) * vn0, atol=1e-3)  # Coulomb scrape
    assert fn._cache_size() == 1  # a sweep over the coefficients compiles once


def test_wall_clearance_is_the_footprint_distance_to_each_wall_and_negative_exactly_on_contact():
    # A straight along +x with unequal widths: left wall (+y) at 3 m, right wall at -6 m.
    from gtsjax.contact import footprint_corners, wall_clearance, wall_contact
    from gtsjax.track import make_track, project_global
    from gtsjax.track.geometry import project_frame

    xs = np.arange(-400.0, 400.0, 2.0)
    # a long thin loop: the bottom straight is the one used (x in [-50, 50], y = 0)
    top = np.stack([xs[::-1], np.full_like(xs, 300.0)], -1)
    arc_r = np.stack([400 + 150 * np.sin(np.linspace(0, np.pi, 240)), 150 - 150 * np.cos(np.linspace(0, np.pi, 240))], -1)
    arc_l = np.stack([-400 - 150 * np.sin(np.linspace(0, np.pi, 240)), 150 + 150 * np.cos(np.linspace(0, np.pi, 240))], -1)
    pts = np.concatenate([np.stack([xs, np.zeros_like(xs)], -1), arc_r[1:-1], top, arc_l[1:-1]])
    n = len(pts)
    tr = make_track(pts, np.full(n, 6.0), np.full(n, 3.0), name="asym")
    rng = np.random.default_rng(3)
    m = 200
    # make_track re-centres the points: locate the bottom straight (y = y0) in its frame
    xy = np.asarray(tr.xy)
    y0, x0 = xy[:, 1].min(), xy[np.argmin(np.abs(xy[:, 1] - xy[:, 1].min()) + np.abs(xy[:, 0] - xy[:, 0].mean())), 0]
    pos = jnp.asarray(np.stack([x0 + rng.uniform(-50, 50, m), y0 + rng.uniform(-7.0, 4.0, m)], -1), jnp.float32)
    yaw = jnp.asarray(rng.uniform(-0.6, 0.6, m), jnp.float32)
    _, _, idx = project_global(tr, pos)
    _, d, idx, nrm, w_l, w_r = project_frame(tr, pos, idx)
    clear = np.asarray(wall_clearance(d, yaw, nrm, w_l, w_r, P))
    # by hand: the corners' y against y = 3 (left) and y = -6 (right)
    cy = np.asarray(footprint_corners(pos, yaw, P))[..., 1] - y0
    np.testing.assert_allclose(clear, np.minimum(3.0 - cy.max(-1), cy.min(-1) + 6.0), atol=2e-3)
    assert (clear < 0).sum() > 20 and (clear > 0).sum() > 20
    car = CarState.at_rest(pos, yaw, jnp.full((m,), 10.0))
    _, _, _, _, hit = wall_contact(tr, car, idx, P)
    clear_ok = np.abs(clear) > 1e-4  # away from the exact touching pose
    np.testing.assert_array_equal(np.asarray(hit)[clear_ok], (clear < 0)[clear_ok])


def _at_the_crossover(track, branches):
    """Cars at the figure-eight's crossing point, car k heading along branch branches[k]: positions,
    yaws, arc lengths and indices, (1, C) each."""
    from gtsjax.track.io import segment_crossings

    i, j, p = segment_crossings(np.asarray(track.xy))[0]
    idx = np.array([{"i": i, "j": j}[b] for b in branches])
    tan = np.asarray(track.tangent)[idx]
    pos = np.repeat(np.asarray(p, np.float32)[None], len(idx), 0)
    return pos[None], np.arctan2(tan[:, 1], tan[:, 0])[None], np.asarray(track.s)[idx][None], idx[None]


def test_cars_on_two_branches_of_a_crossover_neither_touch_nor_see_each_other(figure_eight):
    # Suzuka's bridge: two cars at the same point of the plane on different branches, over 100 m
    # apart along the centre line, once collided, and the ego's lidar saw the car on the other level.
    from gtsjax.contact import same_stretch
    from gtsjax.env import Env
    from gtsjax.sensors.observation import LIDAR
    from gtsjax.sensors.lidar import RANGE_M

    env = Env.for_track(figure_eight, n_sims=1, n_egos=1, n_opponents=1)
    params = env.default_params(figure_eight, scenario="stage2")
    step = jax.jit(env.step)
    results = {}
    for case, branches in (("crossover", "ij"), ("same branch", "ii")):
        pos, yaw, s, idx = _at_the_crossover(figure_eight, branches)
        if case == "same branch":  # the other car 3 m ahead on the ego's branch: they overlap
            pos = pos + np.array([0.0, 3.0], np.float32)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)
            s = s + np.array([[0.0, 3.0]], np.float32)
        state, _ = env.reset(jax.random.key(0), params)
        car = CarState.at_rest(jnp.asarray(pos), jnp.asarray(yaw, jnp.float32), jnp.full((1, 2), 20.0))
        state = state.replace(car=car, s=jnp.asarray(s, jnp.float32), idx=jnp.asarray(idx, jnp.int32))
        assert bool(same_stretch(state.s, figure_eight.length)[0, 0, 1]) == (case == "same branch")
        state, obs, *_ = step(jax.random.key(1), state, jnp.zeros((1, 2)), params)
        results[case] = (float(state.rho_c[0, 0]), float(np.min(np.asarray(obs)[0, LIDAR])))
    assert results["same branch"][0] == 1.0  # the control: cars on one branch do touch
    assert results["crossover"][0] == 0.0
    # The ego, on the centre line of the 8 m wide track, sees the walls 4 m away and nothing
    # nearer; without the mask the car on the other branch read 3.54 m.
    assert 3.8 < results["crossover"][1] <= RANGE_M
