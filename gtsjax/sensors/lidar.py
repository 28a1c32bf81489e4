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
    """Half-width (in points) of the boundary window that covers the lidar range.

    A wall point 20 m away in a straight line can be further along the centre line on the inside
    of a corner (inner wall radius / centre radius >= 0.88 for R >= 50 m, 6 m half-width), plus
    up to one point of offset between the car and its nearest index: 20 / 0.88 + ds ~ 23 m + ds.
    """
    return int(math.ceil((range_m / 0.88) / float(ds))) + 1


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def ray_segments(origin, dirs, seg_a, seg_b, seg_mask=None, max_range: float = RANGE_M):
    """Distance along each ray to the nearest segment (general directions; reference version).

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


def body_frame_rays(pos, yaw, seg_a, seg_b, seg_mask, cos_b, sin_b, max_range: float = RANGE_M):
    """Fast path of `ray_segments` for beams at fixed body-frame angles.

    The segments are moved into each car's body frame once, so that per (segment, beam) only the
    two cross products with the constant beam direction remain (cross(w, e) does not depend on the
    beam). The work array is laid out (E, S, B) and reduced over S, so the beam axis stays
    contiguous and vectorises (about 2x faster than (E, B, S) on a CPU). A zero denominator gives
    inf/NaN, which fails every comparison and so counts as a miss.
    Shapes: pos (E, 2), yaw (E,), seg_a/b (E, S, 2), seg_mask (E, S) or None, cos_b/sin_b (B,).
    Returns (E, B).
    """
    c, s = jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]
    wa = seg_a - pos[:, None, :]
    e = seg_b - seg_a
    ax, ay = wa[..., 0] * c + wa[..., 1] * s, -wa[..., 0] * s + wa[..., 1] * c  # (E, S)
    ex, ey = e[..., 0] * c + e[..., 1] * s, -e[..., 0] * s + e[..., 1] * c
    tn = ax * ey - ay * ex  # cross(w, e)
    if seg_mask is not None:
        tn = jnp.where(seg_mask, tn, jnp.nan)  # masked segments never hit
    cb, sb = cos_b[None, None, :], sin_b[None, None, :]
    inv = 1.0 / (cb * ey[..., None] - sb * ex[..., None])  # 1 / cross(d, e): (E, S, B)
    t = tn[..., None] * inv
    u = (ax[..., None] * sb - ay[..., None] * cb) * inv  # cross(w, d) / cross(d, e)
    t = jnp.where((t >= 0.0) & (u >= 0.0) & (u <= 1.0), t, max_range)
    return jnp.minimum(jnp.min(t, axis=1), max_range)


def wall_segments(track: Track, idx, window: int, stride: int = 1):
    """(..., 2 * n, 2) start and end points of the boundary segments near `idx`.

    With stride k every k-th boundary point is used (chords k times longer: fewer segments, a
    chord error of (k ds)^2 / (8 R), 4 cm for k = 2, ds = 2 m, R = 50 m).
    """
    n = track.xy.shape[0]
    offs = jnp.arange(-window, window, stride, dtype=jnp.int32)
    i0 = (idx[..., None] + offs) % n
    i1 = (i0 + stride) % n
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
         angles=None, max_range: float = RANGE_M, stride: int = 1, block: int = 128):
    """Lidar distances for egos.

    Args:
      pos: (E, 2), yaw: (E,), idx: (E,) ego centre-line index.
      others_corners: (E, K, 4, 2) footprints of the other cars of each ego's group.
      others_mask: (E, K) bool, active cars.
      stride: use every stride-th boundary point (see `wall_segments`).
      block: egos per block. Large batches run block by block (`lax.map`) so the (block, S, B)
        work array stays in cache: 3x faster at E = 4096 on a CPU, same results.
    Returns:
      (E, B) distances in metres, in (0, max_range].
    """
    angles = beam_angles() if angles is None else angles
    n = pos.shape[0]
    if n <= block:
        return _scan(track, pos, yaw, idx, others_corners, others_mask, window, angles, max_range, stride)
    nb = -(-n // block)
    pad = nb * block - n

    def blocked(x):
        x = jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)], axis=0) if pad else x
        return x.reshape((nb, block) + x.shape[1:])

    out = jax.lax.map(
        lambda a: _scan(track, *a, window, angles, max_range, stride),
        tuple(blocked(x) for x in (pos, yaw, idx, others_corners, others_mask)))
    return out.reshape((nb * block,) + out.shape[2:])[:n]


def _scan(track, pos, yaw, idx, others_corners, others_mask, window, angles, max_range, stride):
    wa, wb = wall_segments(track, idx, window, stride)
    if others_corners.shape[-3] > 0:
        ca, cb = car_segments(others_corners)
        cmask = jnp.repeat(others_mask, 4, axis=-1)
        a = jnp.concatenate([wa, ca], axis=-2)
        b = jnp.concatenate([wb, cb], axis=-2)
        mask = jnp.concatenate([jnp.ones(wa.shape[:-1], bool), cmask], axis=-1)
    else:
        a, b, mask = wa, wb, None
    return body_frame_rays(pos, yaw, a, b, mask, jnp.cos(angles), jnp.sin(angles), max_range)
