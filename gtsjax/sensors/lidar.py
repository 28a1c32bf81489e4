"""2D lidar (Table I): 72 beams spread evenly over -108..+108 deg, 20 m range, walls and cars.

Beams start at the car's CoG (docs/model.md). Walls: only boundary segments within a window of
the car's centre-line index are tested (cheap, and right at crossovers such as Suzuka's bridge).
Cars: the body rectangles (4 segments each) of the other active cars of the same group.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from gtsjax.track.geometry import Track

N_BEAMS = 72
FOV_DEG = 108.0
RANGE_M = 20.0


def beam_angles(n_beams: int = N_BEAMS, fov_deg: float = FOV_DEG) -> jax.Array:
    """(n_beams,) beam angles in the body frame, rad, from -fov to +fov inclusive."""
    return jnp.linspace(-math.radians(fov_deg), math.radians(fov_deg), n_beams)


def window_for(ds: float, range_m: float = RANGE_M) -> int:
    """Half-width (in points) of the boundary window that covers the lidar range."""
    return int(math.ceil((range_m + 4.0) / float(ds))) + 1


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def ray_segments(origin, dirs, seg_a, seg_b, seg_mask=None, max_range: float = RANGE_M):
    """Distance along each ray to the nearest segment.

    Args:
      origin: (..., 2); dirs: (..., B, 2) unit directions; seg_a, seg_b: (..., S, 2);
      seg_mask: optional (..., S) bool, False segments are ignored.
    Returns:
      (..., B) distances, max_range where nothing is hit.
    """
    e = seg_b - seg_a  # (..., S, 2)
    w = seg_a - origin[..., None, :]  # (..., S, 2)
    d = dirs[..., :, None, :]  # (..., B, 1, 2)
    den = _cross(d, e[..., None, :, :])  # (..., B, S)
    safe = jnp.where(jnp.abs(den) < 1e-9, 1e-9, den)
    t = _cross(w[..., None, :, :], e[..., None, :, :]) / safe
    u = _cross(w[..., None, :, :], d) / safe
    ok = (jnp.abs(den) >= 1e-9) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    if seg_mask is not None:
        ok = ok & seg_mask[..., None, :]
    t = jnp.where(ok, t, max_range)
    return jnp.minimum(jnp.min(t, axis=-1), max_range)


def wall_segments(track: Track, idx, window: int):
    """(..., 2*(2*window), 2) start and end points of the boundary segments near `idx`."""
    n = track.xy.shape[0]
    offs = jnp.arange(-window, window, dtype=jnp.int32)
    i0 = (idx[..., None] + offs) % n
    i1 = (i0 + 1) % n
    a = jnp.concatenate([track.left[i0], track.right[i0]], axis=-2)
    b = jnp.concatenate([track.left[i1], track.right[i1]], axis=-2)
    return a, b


def car_segments(corners):
    """Rectangle edges from (..., K, 4, 2) corners: (..., 4K, 2) starts and ends."""
    a = corners
    b = jnp.roll(corners, -1, axis=-2)
    sh = corners.shape[:-3] + (corners.shape[-3] * 4, 2)
    return a.reshape(sh), b.reshape(sh)


def scan(track: Track, pos, yaw, idx, others_corners, others_mask, window: int,
         angles=None, max_range: float = RANGE_M):
    """Lidar distances for egos.

    Args:
      pos: (E, 2), yaw: (E,), idx: (E,) ego centre-line index.
      others_corners: (E, K, 4, 2) footprints of the other cars of each ego's group.
      others_mask: (E, K) bool, active cars.
    Returns:
      (E, B) distances in metres, in (0, max_range].
    """
    angles = beam_angles() if angles is None else angles
    ang = yaw[..., None] + angles
    dirs = jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)  # (E, B, 2)
    wa, wb = wall_segments(track, idx, window)
    if others_corners.shape[-3] > 0:
        ca, cb = car_segments(others_corners)
        cmask = jnp.repeat(others_mask, 4, axis=-1)
        a = jnp.concatenate([wa, ca], axis=-2)
        b = jnp.concatenate([wb, cb], axis=-2)
        mask = jnp.concatenate([jnp.ones(wa.shape[:-1], bool), cmask], axis=-1)
    else:
        a, b, mask = wa, wb, None
    return ray_segments(pos, dirs, a, b, mask, max_range)
