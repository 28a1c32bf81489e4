"""A scripted line-following driver and the interface every opponent driver implements.

A driver is a pure function `driver(key, state, params) -> (G, C, 2)` actions (steer rad,
throttle/brake in [-1, 1]) for every car of the world; the env uses it for the opponents
(columns 1..C-1). It reads the line to follow and its speed profile from `params.driver`
(`DriverParams`), and each car's pace factor and lateral offset from the state, so all of them
are traced.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gtsjax.track.geometry import Track, interp_at


@struct.dataclass
class DriverParams:
    """What a line-following driver follows. N = track points.

    line_offset: (N,) lateral offset of the line to follow from the centre line, m (+ left).
    speed: (N,) target speed profile along the line, m/s (before the pace factor).
    lookahead_min: m; lookahead_time: s (pure-pursuit lookahead = max(min, time * v)).
    speed_gain: throttle per m/s of speed error.
    line_kappa: (N,) curvature of the line at each point, 1/m, or None (the built-in AI's
      feed-forward; gtsjax.opponents.ai fills it).
    ai: the built-in AI's tables and gains (`gtsjax.opponents.ai.AITables`), or None.
    """

    line_offset: jax.Array
    speed: jax.Array
    lookahead_min: jax.Array = 6.0
    lookahead_time: jax.Array = 0.5
    speed_gain: jax.Array = 0.5
    line_kappa: jax.Array | None = None
    ai: Any = None


def simple_speed_profile(track: Track, a_lat: float = 12.0, a_brake: float = 9.0,
                         v_top: float = 70.0) -> np.ndarray:
    """Crude curvature-limited profile with a backward braking pass (numpy, offline)."""
    k = np.abs(np.asarray(track.kappa))
    k = np.convolve(np.r_[k[-5:], k, k[:5]], np.ones(11) / 11, "valid")
    v = np.minimum(np.sqrt(a_lat / np.maximum(k, 1e-6)), v_top)
    ds = float(track.ds)
    for _ in range(2):  # two passes round the closed loop
        for i in range(len(v) - 1, -1, -1):
            j = (i + 1) % len(v)
            v[i] = min(v[i], np.sqrt(v[j] ** 2 + 2 * a_brake * ds))
    return v.astype(np.float32)


def centre_line_driver_params(track: Track) -> DriverParams:
    n = track.xy.shape[0]
    return DriverParams(line_offset=jnp.zeros(n, jnp.float32),
                        speed=jnp.asarray(simple_speed_profile(track)),
                        lookahead_min=jnp.float32(6.0), lookahead_time=jnp.float32(0.5),
                        speed_gain=jnp.float32(0.5))


def follow_line(track: Track, dp: DriverParams, pos, yaw, speed, s, lat_offset, pace,
                wheelbase, max_steer):
    """Pure pursuit on the line + a P speed controller. Shapes (...); returns (..., 2)."""
    look = jnp.maximum(dp.lookahead_min, dp.lookahead_time * speed)
    s_t = s + look
    c = interp_at(track, track.xy, s_t)
    nrm = interp_at(track, track.normal, s_t)
    off = interp_at(track, dp.line_offset, s_t) + lat_offset
    target = c + nrm * off[..., None]
    rel = target - pos
    alpha = jnp.arctan2(rel[..., 1], rel[..., 0]) - yaw
    alpha = jnp.arctan2(jnp.sin(alpha), jnp.cos(alpha))
    dist = jnp.maximum(jnp.linalg.norm(rel, axis=-1), 1.0)
    steer = jnp.clip(jnp.arctan(2.0 * wheelbase * jnp.sin(alpha) / dist), -max_steer, max_steer)
    v_ref = pace * interp_at(track, dp.speed, s + 0.5 * speed)
    w = jnp.clip(dp.speed_gain * (v_ref - speed), -1.0, 1.0)
    return jnp.stack([steer, w], axis=-1)


def scripted_driver(key, state, params):
    """Line following at each car's pace, no awareness of other cars. Returns (G, C, 2)."""
    del key
    car = state.car
    return follow_line(params.track, params.driver, car.pos, car.yaw, car.speed, state.s,
                       state.lat_offset, state.pace, params.vehicle.wheelbase,
                       params.vehicle.max_steer)


def default_driver_params(track, vehicle=None) -> DriverParams:
    """The built-in AI's racing line, QSS speed profile (at its default pace) and tables."""
    from gtsjax.opponents.ai import ai_driver_params

    return ai_driver_params(track, vehicle)
