"""Lidar against geometry computed by hand: a straight corridor, a car dead ahead."""

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.contact import footprint_corners
from gtsjax.sensors import lidar
from gtsjax.track import project_global
from gtsjax.vehicle import audi_tt_cup

P = audi_tt_cup()


def _scan(track, pos, yaw, others=None):
    pos = jnp.asarray(pos, jnp.float32)[None]
    yaw = jnp.asarray([yaw], jnp.float32)
    _, _, idx = project_global(track, pos)
    if others is None:
        oc, om = jnp.zeros((1, 0, 4, 2)), jnp.zeros((1, 0), bool)
    else:
        opos, oyaw = others
        oc = footprint_corners(jnp.asarray(opos, jnp.float32)[None], jnp.asarray(oyaw, jnp.float32)[None], P)
        om = jnp.ones(oc.shape[:2], bool)
    return np.asarray(lidar.scan(track, pos, yaw, idx, oc, om, lidar.window_for(float(track.ds))))[0]


def test_beams_spread_evenly_over_plus_minus_108_degrees():
    a = np.degrees(np.asarray(lidar.beam_angles()))
    assert a.shape == (72,) and np.isclose(a[0], -108) and np.isclose(a[-1], 108)
    assert np.allclose(np.diff(a), 216 / 71, atol=1e-4)


def test_straight_corridor_distances_are_exact(stadium):
    # Mid bottom straight of the stadium, heading +x; walls at y = -95 (left) and y = -105 (right).
    y0 = -100.0 + 1.0  # 1 m left of the centre line: 4 m to the left wall, 6 m to the right wall
    dist = _scan(stadium, [0.0, y0], 0.0)
    ang = np.asarray(lidar.beam_angles())
    expect = np.full(72, 20.0)
    left = ang > 0
    expect[left] = np.minimum(4.0 / np.sin(ang[left]), 20.0)
    expect[~left] = np.minimum(6.0 / np.sin(-ang[~left]), 20.0)
    np.testing.assert_allclose(dist, expect, atol=2e-3)


def test_car_dead_ahead_is_seen_at_its_rear_bumper(stadium):
    ang = np.asarray(lidar.beam_angles())
    dist = _scan(stadium, [0.0, -100.0], 0.0, others=([[10.0, -100.0]], [0.0]))
    rear = 10.0 - 0.5 * float(P.length)
    # Beams that hit the rear face (|lateral| <= half width at x = rear) see rear / cos(angle).
    hits = np.abs(rear * np.tan(ang)) <= 0.5 * float(P.width)
    hits &= np.abs(ang) < np.pi / 2
    np.testing.assert_allclose(dist[hits], rear / np.cos(ang[hits]), atol=2e-3)
    assert hits.sum() >= 2
    # Far-off-axis beams see the walls exactly as without the car.
    alone = _scan(stadium, [0.0, -100.0], 0.0)
    off_axis = np.abs(ang) > np.radians(30)
    np.testing.assert_allclose(dist[off_axis], alone[off_axis], atol=1e-5)
    assert np.all(alone[hits] > rear + 1.0)
