"""Closed-track geometry: an evenly resampled centre line, its frame, widths and boundaries.

Frames and units (see docs/model.md): world frame x east, y north, z up, metres; arc length `s`
in metres from the first centre-line point in the driving direction; lateral offset `d` positive to
the LEFT of the driving direction (along the left normal `normal = rot90(tangent)`).

The track is a `flax.struct.dataclass` of arrays so it can ride inside traced env parameters.
Coordinates are re-centred on the bounding-box centre (`origin` keeps the shift) so float32 keeps
sub-millimetre resolution over the whole track.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.interpolate import CubicSpline


class TrackError(ValueError):
    """A track that cannot be built; the message names the source and the problem."""


@struct.dataclass
class Track:
    """A closed track sampled every `ds` metres. N = number of centre-line points.

    Fields (all float32 unless noted):
      xy:       (N, 2) centre-line points, world frame, re-centred (see `origin`).
      s:        (N,)   arc length of each point, s[0] = 0.
      tangent:  (N, 2) unit tangent in driving direction.
      normal:   (N, 2) unit left normal (tangent rotated +90 deg).
      kappa:    (N,)   signed curvature 1/m, > 0 turning left.
      w_left:   (N,)   width to the left wall, m.
      w_right:  (N,)   width to the right wall, m.
      left:     (N, 2) left boundary polyline (closed).
      right:    (N, 2) right boundary polyline (closed).
      length:   ()     total length L, m.
      ds:       ()     spacing, m (= L / N).
      origin:   (2,)   float64-accurate shift that was subtracted from the input coordinates.
      name:     static string.
    """

    xy: jax.Array
    s: jax.Array
    tangent: jax.Array
    normal: jax.Array
    kappa: jax.Array
    w_left: jax.Array
    w_right: jax.Array
    left: jax.Array
    right: jax.Array
    length: jax.Array
    ds: jax.Array
    origin: jax.Array
    name: str = struct.field(pytree_node=False, default="track")

    @property
    def n_points(self) -> int:
        return int(self.xy.shape[0])


def _segments_intersect(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Vectorised proper-intersection test of segments ab and cd (arrays of shape (..., 2))."""

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    r = b - a
    q = d - c
    den = cross(r, q)
    w = c - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(w, q) / den
        u = cross(w, r) / den
    return (np.abs(den) > 1e-12) & (t > 1e-9) & (t < 1 - 1e-9) & (u > 1e-9) & (u < 1 - 1e-9)


def polyline_self_intersects(poly: np.ndarray, skip: int = 2) -> bool:
    """True when the closed polyline `poly` (M, 2) crosses itself (neighbouring segments ignored)."""
    m = len(poly)
    a = poly
    b = np.roll(poly, -1, axis=0)
    # Grid-bucket the segments so the test is ~O(M) rather than O(M^2) on long tracks.
    seg_len = np.linalg.norm(b - a, axis=1).max() + 1e-9
    cell = max(seg_len * 2.0, 1.0)
    mid = 0.5 * (a + b)
    keys = np.floor(mid / cell).astype(np.int64)
    buckets: dict[tuple[int, int], list[int]] = {}
    for i, (kx, ky) in enumerate(keys):
        buckets.setdefault((kx, ky), []).append(i)
    for i, (kx, ky) in enumerate(keys):
        cand = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                cand.extend(buckets.get((kx + dx, ky + dy), ()))
        cand = np.array([j for j in cand if j > i], dtype=np.int64)
        if cand.size == 0:
            continue
        gap = np.minimum(np.abs(cand - i), m - np.abs(cand - i))
        cand = cand[gap > skip]
        if cand.size == 0:
            continue
        hit = _segments_intersect(a[i][None], b[i][None], a[cand], b[cand])
        if hit.any():
            return True
    return False


def make_track(
    xy,
    w_right,
    w_left,
    *,
    spacing: float = 2.0,
    name: str = "track",
    source: str | None = None,
    check_boundaries: bool = True,
    allow_crossing: bool = False,
) -> Track:
    """Build a `Track` from a closed centre line.

    Args:
      xy: (M, 2) centre-line points in driving order; the loop is closed implicitly (the last point
        must not repeat the first; a repeated last point is dropped).
      w_right, w_left: (M,) widths to the right / left wall, m.
      spacing: target spacing of the resampled centre line, m.
      name: track name (static).
      source: file or generator name used in error messages.
      check_boundaries: reject tracks whose boundary polylines cross themselves.
      allow_crossing: allow boundary crossings (figure-eight tracks with a bridge, e.g. Suzuka);
        the sensors only use boundary segments near the car, so a crossover is harmless there.

    Raises:
      TrackError naming `source` and the problem.
    """
    src = source or name
    xy = np.asarray(xy, dtype=np.float64)
    w_right = np.asarray(w_right, dtype=np.float64).reshape(-1)
    w_left = np.asarray(w_left, dtype=np.float64).reshape(-1)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise TrackError(f"{src}: centre line must have shape (M, 2), got {xy.shape}")
    if not (len(w_right) == len(w_left) == len(xy)):
        raise TrackError(f"{src}: widths and centre line differ in length ({len(xy)} points, "
                         f"{len(w_right)} right widths, {len(w_left)} left widths)")
    for label, arr in (("x_m/y_m", xy), ("w_tr_right_m", w_right), ("w_tr_left_m", w_left)):
        if not np.all(np.isfinite(arr)):
            bad = int(np.argwhere(~np.isfinite(arr.reshape(len(arr), -1)).any(axis=1))[0, 0])
            raise TrackError(f"{src}: column {label} has a non-finite value at point {bad}")
    if np.any(w_right <= 0) or np.any(w_left <= 0):
        raise TrackError(f"{src}: widths must be > 0 m (min right {w_right.min():.3f}, "
                         f"min left {w_left.min():.3f})")
    if len(xy) > 1 and np.linalg.norm(xy[-1] - xy[0]) < 1e-6:
        xy, w_right, w_left = xy[:-1], w_right[:-1], w_left[:-1]
    # Drop duplicate consecutive points, which would give a zero-length spline interval.
    step = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
    keep = step > 1e-6
    xy, w_right, w_left = xy[keep], w_right[keep], w_left[keep]
    if len(xy) < 8:
        raise TrackError(f"{src}: a closed track needs at least 8 distinct points, got {len(xy)}")

    origin = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    pts = xy - origin
    closed = np.vstack([pts, pts[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    wr = np.concatenate([w_right, w_right[:1]])
    wl = np.concatenate([w_left, w_left[:1]])
    spline = CubicSpline(u, closed, bc_type="periodic")
    # Arc length of the spline itself (the chord length undercounts in corners).
    fine = np.linspace(0.0, u[-1], max(20 * len(u), 2000))
    speed = np.linalg.norm(spline(fine, 1), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))])
    length = float(arc[-1])
    n = max(int(round(length / spacing)), 8)
    s = np.arange(n) * (length / n)
    u_s = np.interp(s, arc, fine)
    p = spline(u_s)
    d1 = spline(u_s, 1)
    d2 = spline(u_s, 2)
    sp = np.linalg.norm(d1, axis=1)
    tangent = d1 / sp[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / sp**3
    w_r = np.interp(u_s, u, wr)
    w_l = np.interp(u_s, u, wl)
    left = p + normal * w_l[:, None]
    right = p - normal * w_r[:, None]
    if check_boundaries and not allow_crossing:
        for label, poly in (("left", left), ("right", right)):
            if polyline_self_intersects(poly):
                raise TrackError(f"{src}: the {label} boundary intersects itself (track too tight "
                                 f"for its width, or the centre line crosses itself)")
    f32 = lambda a: jnp.asarray(a, dtype=jnp.float32)  # noqa: E731
    return Track(
        xy=f32(p), s=f32(s), tangent=f32(tangent), normal=f32(normal), kappa=f32(kappa),
        w_left=f32(w_l), w_right=f32(w_r), left=f32(left), right=f32(right),
        length=f32(length), ds=f32(length / n), origin=jnp.asarray(origin, dtype=jnp.float32),
        name=name,
    )


def wrap_progress(delta_s: jax.Array, length: jax.Array) -> jax.Array:
    """Map an arc-length difference to (-L/2, L/2]: crossing start/finish never jumps a lap."""
    return delta_s - length * jnp.round(delta_s / length)


def project(track: Track, pos: jax.Array, idx: jax.Array, window: int = 4):
    """Centre-line projection cp(s): arc length and lateral offset of `pos` near index `idx`.

    Searches the points idx-window .. idx+window only, so it is cheap inside jit and picks the
    right branch where the track passes near itself (crossovers). `window` must cover how far the
    car moves between calls (in points).

    Args:
      pos: (..., 2) positions, world frame (re-centred).
      idx: (...,) int32 last known nearest index.
    Returns:
      s: (...,) arc length in [0, L); d: (...,) lateral offset, + left; idx: (...,) new nearest index.
    """
    s, d, idx, _, _, _ = project_frame(track, pos, idx, window)
    return s, d, idx


def project_frame(track: Track, pos: jax.Array, idx: jax.Array, window: int = 4):
    """`project` plus the local frame at the foot point, sharing one set of gathers.

    Returns (s, d, idx, normal (..., 2), w_left (...,), w_right (...,)).
    """
    n = track.xy.shape[0]
    offs = jnp.arange(-window, window + 1, dtype=jnp.int32)
    cand = (idx[..., None] + offs) % n  # (..., W)
    pts = track.xy[cand]  # (..., W, 2)
    d2 = jnp.sum((pts - pos[..., None, :]) ** 2, axis=-1)
    best = jnp.take_along_axis(cand, jnp.argmin(d2, axis=-1)[..., None], axis=-1)[..., 0]
    return _refine(track, pos, best)


def project_frame_near(track: Track, pos: jax.Array, idx: jax.Array):
    """`project_frame` without the search, for a car that moved less than half a point spacing
    since `idx` was its nearest point: the foot point is refined on the two segments around idx,
    and the returned index is the foot's nearer end of its segment, which keeps that
    precondition from call to call. (A 10 ms physics substep moves a car 1 m at 100 m/s; the
    built-in tracks' spacing is 2 m. The default 20 ms substep could move one 2.4 m at the speed
    limit, so there the env searches instead: `Env.wall_search`.)

    Between half a spacing and one spacing of travel per call, a foot beyond idx +- 1 is clamped to
    that end point for the call: s is short by the overshoot o and d is off by about
    curvature x o x spacing / 2 (8 mm for o = 0.4 m at R = 50 m on 2 m), and the index moves on by
    one point, so the next call is exact again. Beyond one spacing per call the index falls
    behind: use `project_frame` with a window (`Env.wall_search`, `gtsjax.env.world.wall_window_for`).
    In the substeps it gives the same bits as the windowed search (`tests/test_track.py`) and
    takes 9-11 % off the 4096-ego step (docs/benchmarks.md).
    """
    return _refine(track, pos, idx, follow=True)


def project_global(track: Track, pos: jax.Array):
    """Projection by searching every point (use once, e.g. at reset). Shapes as `project`."""
    d2 = jnp.sum((track.xy - pos[..., None, :]) ** 2, axis=-1)
    best = jnp.argmin(d2, axis=-1).astype(jnp.int32)
    s, d, idx, _, _, _ = _refine(track, pos, best)
    return s, d, idx


def _refine(track: Track, pos, best, follow: bool = False):
    """Exact foot point on the segment best->best+1 or best-1->best, whichever is nearer.

    Returns (s, d, idx, normal, w_left, w_right) at the foot point; idx is `best`, or with
    `follow` the foot's nearer end of its segment.
    """
    n = track.xy.shape[0]
    nxt = (best + 1) % n
    prv = (best - 1) % n
    p_prv, p_best, p_nxt = track.xy[prv], track.xy[best], track.xy[nxt]

    def on_seg(a, b):
        e = b - a
        t = jnp.clip(jnp.sum((pos - a) * e, -1) / jnp.maximum(jnp.sum(e * e, -1), 1e-9), 0.0, 1.0)
        foot = a + t[..., None] * e
        return t, foot, jnp.sum((pos - foot) ** 2, -1)

    t_f, foot_f, e_f = on_seg(p_best, p_nxt)
    t_b, foot_b, e_b = on_seg(p_prv, p_best)
    fwd = e_f <= e_b
    base = jnp.where(fwd, best, prv)
    t = jnp.where(fwd, t_f, t_b)
    foot = jnp.where(fwd[..., None], foot_f, foot_b)
    s = (track.s[base] + t * track.ds) % track.length
    # Lateral offset from the interpolated normal, so d is continuous along the track.
    i1 = (base + 1) % n
    tt = t[..., None]
    nrm = track.normal[base] * (1 - tt) + track.normal[i1] * tt
    nrm = nrm / jnp.linalg.norm(nrm, axis=-1, keepdims=True)
    d = jnp.sum((pos - foot) * nrm, -1)
    w_l = track.w_left[base] * (1 - t) + track.w_left[i1] * t
    w_r = track.w_right[base] * (1 - t) + track.w_right[i1] * t
    idx = jnp.where(t >= 0.5, i1, base) if follow else best
    return s, d, idx.astype(jnp.int32), nrm, w_l, w_r


def interp_at(track: Track, field: jax.Array, s: jax.Array) -> jax.Array:
    """Periodic linear interpolation of a per-point `field` (N, ...) at arc length `s` (...,)."""
    n = track.xy.shape[0]
    u = (s % track.length) / track.ds
    i0 = jnp.floor(u).astype(jnp.int32) % n
    t = u - jnp.floor(u)
    i1 = (i0 + 1) % n
    f0 = field[i0]
    f1 = field[i1]
    t = t.reshape(t.shape + (1,) * (f0.ndim - t.ndim))
    return f0 * (1 - t) + f1 * t


def pose_at(track: Track, s: jax.Array, d: jax.Array):
    """World position and heading of the point at arc length `s`, lateral offset `d`."""
    c = interp_at(track, track.xy, s)
    n = interp_at(track, track.normal, s)
    n = n / jnp.linalg.norm(n, axis=-1, keepdims=True)
    t = jnp.stack([n[..., 1], -n[..., 0]], axis=-1)
    return c + n * d[..., None], jnp.arctan2(t[..., 1], t[..., 0])


def index_at(track: Track, s: jax.Array) -> jax.Array:
    """Nearest centre-line index to arc length `s`."""
    n = track.xy.shape[0]
    return (jnp.round((s % track.length) / track.ds).astype(jnp.int32)) % n
