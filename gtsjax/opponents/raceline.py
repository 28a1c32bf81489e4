"""Minimum-curvature racing line: an iterated sparse QP (OSQP) on offsets along the normals.

Each centre-line point c_i moves along its left normal n_i by alpha_i: p_i = c_i + alpha_i n_i.
The curvature of the closed polyline p at point i is the three-point finite-difference estimate

    kappa_i = cross(p'_i, p''_i) / |p'_i|^3,  p'_i = (p_{i+1} - p_{i-1}) / 2,
                                              p''_i = p_{i+1} - 2 p_i + p_{i-1},

which depends on alpha_{i-1}, alpha_i, alpha_{i+1} only. Around the current offsets a0 it is
linearised, kappa ~ kappa(a0) + J (alpha - a0) with J cyclic tridiagonal, and the QP

    min  sum_i kappa_i^2 ds_i   (+ a tiny ridge on the step)
    s.t. -(w_right_i - b) <= alpha_i <= w_left_i - b,   |alpha_i - a0_i| <= trust,
         b = half the car's width + margin

is solved with OSQP on sparse matrices; the step is taken and the QP re-linearised until the
largest change is below 1 mm (a few iterations). The result is deterministic (same arrays in,
same line out) and cached twice: in memory, and as an .npz file under ~/.cache/gtsjax (or
$GTSJAX_CACHE_DIR; GTSJAX_CACHE_DIR="" disables the disk cache) keyed by a SHA-256 of the track
arrays and the options. No pickle anywhere: `np.load(..., allow_pickle=False)`.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import CubicSpline

from gtsjax.atomic import atomic_path
from gtsjax.track.geometry import Track

CACHE_VERSION = 1
DEFAULT_MARGIN = 1.0  # m kept free between the car's side and the wall (tracking error + yaw)
DEFAULT_CAR_WIDTH = 1.8  # m, the TT Cup's body width (VehicleParams.width)


class RacingLine(NamedTuple):
    """A racing line on a track of N centre-line points (numpy float64).

    offset: (N,) lateral offset from the centre line along the left normal, m (+ left).
    xy: (N, 2) the line's points in the track's (re-centred) frame.
    kappa: (N,) the line's signed curvature, 1/m (periodic spline through xy).
    ds: (N,) length of the line's segment i -> i+1, m.
    lower, upper: (N,) the bounds the offsets were held in.
    iterations: QP iterations used.
    """

    offset: np.ndarray
    xy: np.ndarray
    kappa: np.ndarray
    ds: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    iterations: int


def _np(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def discrete_curvature(p: np.ndarray) -> np.ndarray:
    """Three-point curvature (N,) of the closed polyline p (N, 2) (the QP's objective)."""
    pn, pp = np.roll(p, -1, 0), np.roll(p, 1, 0)
    d1 = 0.5 * (pn - pp)
    d2 = pn - 2.0 * p + pp
    s = np.linalg.norm(d1, axis=1)
    return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / s**3


def _curv_and_jac(c, nrm, alpha):
    """Discrete curvature and its sparse Jacobian w.r.t. alpha at `alpha`."""
    n = len(alpha)
    p = c + alpha[:, None] * nrm
    pn, pp = np.roll(p, -1, 0), np.roll(p, 1, 0)
    nn, npv = np.roll(nrm, -1, 0), np.roll(nrm, 1, 0)
    d1 = 0.5 * (pn - pp)
    d2 = pn - 2.0 * p + pp
    S = np.linalg.norm(d1, axis=1)
    C = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    kappa = C / S**3

    def cross(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    def dk(dd1, dd2):
        dC = cross(dd1, d2) + cross(d1, dd2)
        dS = np.sum(d1 * dd1, axis=1) / S
        return dC / S**3 - 3.0 * C * dS / S**4

    zero = np.zeros_like(nrm)
    j_prev = dk(-0.5 * npv, npv)  # d kappa_i / d alpha_{i-1}
    j_self = dk(zero, -2.0 * nrm)  # d kappa_i / d alpha_i
    j_next = dk(0.5 * nn, nn)  # d kappa_i / d alpha_{i+1}
    i = np.arange(n)
    rows = np.concatenate([i, i, i])
    cols = np.concatenate([(i - 1) % n, i, (i + 1) % n])
    J = sp.csc_matrix((np.concatenate([j_prev, j_self, j_next]), (rows, cols)), shape=(n, n))
    return kappa, J


def _solve(c, nrm, lower, upper, max_iter: int, trust: float, tol: float):
    import osqp

    n = len(c)
    alpha = np.clip(np.zeros(n), lower, upper)
    ds = np.linalg.norm(np.roll(c, -1, 0) - c, axis=1)
    w = ds / ds.mean()  # weight of each point's curvature: its share of the lap
    eye = sp.identity(n, format="csc")

    def objective(a):
        return float(np.sum(w * discrete_curvature(c + a[:, None] * nrm) ** 2))

    obj = objective(alpha)
    it = 0
    for it in range(1, max_iter + 1):
        kappa, J = _curv_and_jac(c, nrm, alpha)
        W = sp.diags(w)
        # Scale the objective so OSQP sees O(1) numbers (curvatures are ~1e-2 1/m).
        scale = 1.0 / max(float(np.mean(kappa**2)), 1e-12)
        P = (2.0 * scale) * (J.T @ W @ J) + 1e-8 * eye
        q = (2.0 * scale) * (J.T @ (w * kappa))
        lo = np.maximum(lower - alpha, -trust)
        hi = np.minimum(upper - alpha, trust)
        prob = osqp.OSQP()
        prob.setup(P=sp.triu(P).tocsc(), q=q, A=eye, l=lo, u=hi, verbose=False, eps_abs=1e-5,
                   eps_rel=1e-5, max_iter=4000, polishing=True, warm_starting=False)
        res = prob.solve(raise_error=False)
        x = np.asarray(res.x, dtype=np.float64)
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise RuntimeError(f"racing line QP failed (OSQP status {res.info.status})")
        step = np.clip(x, lo, hi)
        alpha = np.clip(alpha + step, lower, upper)
        new_obj = objective(alpha)
        # Converged: the step is tiny, or the objective no longer moves (the line then only drifts
        # by centimetres along directions in which the curvature hardly changes).
        if np.max(np.abs(step)) < tol or abs(obj - new_obj) < 1e-6 * obj:
            break
        obj = new_obj
    return alpha, it


def _spline_curvature(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Curvature (N,) at the points of the closed line xy (periodic chord-length cubic spline) and
    the segment lengths (N,)."""
    closed = np.vstack([xy, xy[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(seg)])
    spl = CubicSpline(u, closed, bc_type="periodic")
    d1 = spl(u[:-1], 1)
    d2 = spl(u[:-1], 2)
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    return kappa, seg


def _track_key(track: Track, car_width: float, margin: float, max_iter: int, trust: float) -> str:
    h = hashlib.sha256()
    h.update(f"raceline-v{CACHE_VERSION}:{car_width:.6f}:{margin:.6f}:{max_iter}:{trust:.6f}".encode())
    for a in (track.xy, track.normal, track.w_left, track.w_right):
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float32))
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()[:32]


def _cache_dir() -> Path | None:
    env = os.environ.get("GTSJAX_CACHE_DIR")
    if env is not None:
        return Path(env).expanduser() if env.strip() else None
    return Path.home() / ".cache" / "gtsjax"


_MEMORY: dict[str, RacingLine] = {}


def _load_cached(path: Path, n: int) -> RacingLine | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            line = RacingLine(offset=z["offset"], xy=z["xy"], kappa=z["kappa"], ds=z["ds"],
                              lower=z["lower"], upper=z["upper"], iterations=int(z["iterations"]))
    except (OSError, KeyError, ValueError):
        return None
    if line.offset.shape != (n,) or not np.all(np.isfinite(line.offset)):
        return None
    return line


def _save_cached(path: Path, line: RacingLine) -> None:
    try:
        # A file object, so np.savez does not append ".npz" to the temporary name.
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **{k: np.asarray(v) for k, v in line._asdict().items()})
    except OSError:
        pass  # a read-only home is no reason to fail; the line is simply recomputed next time


def racing_line(track: Track, car_width: float = DEFAULT_CAR_WIDTH, margin: float = DEFAULT_MARGIN,
                *, max_iter: int = 20, trust: float = 3.0, use_cache: bool = True) -> RacingLine:
    """The minimum-curvature racing line of `track` (see the module docstring).

    Args:
      car_width: body width, m; margin: free space between the body and each wall, m.
      max_iter: QP re-linearisations at most; trust: largest offset change per iteration, m.
      use_cache: look up / store the result in the memory and disk caches.
    Returns:
      RacingLine with offsets inside [-(w_right - b), w_left - b], b = car_width / 2 + margin
      (where the track is narrower than 2 b the bounds collapse to the middle of the free width).
    """
    key = _track_key(track, float(car_width), float(margin), int(max_iter), float(trust))
    n = track.n_points
    if use_cache and key in _MEMORY:
        return _MEMORY[key]
    cdir = _cache_dir() if use_cache else None
    path = cdir / f"raceline-{key}.npz" if cdir is not None else None
    if path is not None and path.exists():
        line = _load_cached(path, n)
        if line is not None:
            _MEMORY[key] = line
            return line

    c = _np(track.xy)
    nrm = _np(track.normal)
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    b = 0.5 * float(car_width) + float(margin)
    upper = _np(track.w_left) - b
    lower = -(_np(track.w_right) - b)
    narrow = lower > upper
    mid = 0.5 * (lower + upper)
    upper = np.where(narrow, mid, upper)
    lower = np.where(narrow, mid, lower)
    alpha, iters = _solve(c, nrm, lower, upper, int(max_iter), float(trust), 1e-3)
    xy = c + alpha[:, None] * nrm
    kappa, seg = _spline_curvature(xy)
    line = RacingLine(offset=alpha, xy=xy, kappa=kappa, ds=seg, lower=lower, upper=upper,
                      iterations=iters)
    if use_cache:
        _MEMORY[key] = line
        if path is not None:
            _save_cached(path, line)
    return line


# ---------------------------------------------------------------------------- comparison
def _dist_to_polyline(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (M, 2) to the closed polyline poly (K, 2) (exact, KD-tree seeded)."""
    from scipy.spatial import cKDTree

    k = len(poly)
    tree = cKDTree(poly)
    _, idx = tree.query(pts, k=min(8, k))
    best = np.full(len(pts), np.inf)
    for col in range(idx.shape[1]):
        for off in (-1, 0):
            i0 = (idx[:, col] + off) % k
            a = poly[i0]
            e = poly[(i0 + 1) % k] - a
            t = np.clip(np.sum((pts - a) * e, 1) / np.maximum(np.sum(e * e, 1), 1e-12), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(pts - (a + t[:, None] * e), axis=1))
    return best


def summed_squared_curvature(xy: np.ndarray, step: float = 2.0) -> float:
    """Integral of kappa^2 ds over the closed line xy (N, 2), 1/m, after resampling at `step` m
    along a periodic spline (so lines sampled differently are measured the same way)."""
    closed = np.vstack([xy, xy[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    spl = CubicSpline(u, closed, bc_type="periodic")
    m = max(int(round(u[-1] / step)), 8)
    pts = spl(np.arange(m) * (u[-1] / m))
    kappa = discrete_curvature(pts)  # three-point curvature, 1/m
    return float(np.sum(kappa**2) * (u[-1] / m))


def compare_lines(track: Track, line: RacingLine, ref_xy) -> dict:
    """Our line against a reference line given in the track's ORIGINAL coordinates (as in the CSV).

    Returns mean and max lateral distance (m, from each of our points to the reference
    polyline) and the ratio of summed squared curvature (ours / reference, same resampling).
    """
    ref = _np(ref_xy) - _np(track.origin)
    dist = _dist_to_polyline(line.xy, ref)
    ours = summed_squared_curvature(line.xy)
    theirs = summed_squared_curvature(ref)
    return {"mean_dist_m": float(dist.mean()), "max_dist_m": float(dist.max()),
            "ksq_ours": ours, "ksq_ref": theirs, "ksq_ratio": ours / theirs}
