"""Seeded random tracks, for training on more than one layout and for tests.

Generator (in the style of gymnasium's CarRacing): `n_points` control points at evenly spaced angles
around a circle of radius `mean_radius`, each angle jittered by up to +-30 % of the angular step
(so the points stay in angular order and the loop is star-shaped about the centre) and each radius
scaled by a factor in [0.75, 1.25]. `make_track`'s periodic cubic spline through the points gives a
smooth closed centre line of constant width. A candidate is rejected, and a new one drawn, when

  * its minimum radius of curvature is below `min_radius` (too tight for the car) or below half
    the width (the inner boundary would fold back; make_track's polyline-crossing test can miss a
    fold that is a clean 180 deg reversal), or
  * a boundary intersects itself (the track passes too close to itself at this width).

Attempt k of seed `seed` draws from `numpy.random.default_rng([seed, k])`, so the result depends
only on the arguments: same seed -> identical track, different seeds -> different tracks.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from gtsjax.track.geometry import Track, TrackError, make_track

# Jitter sizes: larger jitter gives wilder tracks but the chord-length spline then kinks more, so
# fewer candidates pass min_radius (about a third pass at 40 m with the defaults below).
ANGLE_JITTER = 0.3  # fraction of the angular step 2*pi/n_points
RADIUS_JITTER = 0.25  # radius factor drawn from [1 - RADIUS_JITTER, 1 + RADIUS_JITTER]
_TIGHT = "radius below max(min_radius, width/2)"


def control_points(rng: np.random.Generator, n_points: int, mean_radius: float) -> np.ndarray:
    """(n_points, 2) control points, counter-clockwise around the origin."""
    step = 2.0 * np.pi / n_points
    ang = np.arange(n_points) * step + rng.uniform(-ANGLE_JITTER, ANGLE_JITTER, n_points) * step
    rad = mean_radius * rng.uniform(1.0 - RADIUS_JITTER, 1.0 + RADIUS_JITTER, n_points)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)


def spline_min_radius(pts: np.ndarray, samples: int = 4000) -> float:
    """Minimum radius of curvature, m, of the periodic chord-length cubic spline through the closed
    polygon `pts` (M, 2): the same spline `make_track` builds, sampled densely. Cheap, so hopeless
    candidates are rejected before make_track's boundary check runs."""
    closed = np.vstack([pts, pts[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    spline = CubicSpline(u, closed, bc_type="periodic")
    f = np.linspace(0.0, u[-1], samples, endpoint=False)
    d1 = spline(f, 1)
    d2 = spline(f, 2)
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    return 1.0 / max(float(np.abs(kappa).max()), 1e-12)


def procedural(
    seed: int,
    *,
    n_points: int = 12,
    mean_radius: float = 300.0,
    width: float = 12.0,
    spacing: float = 2.0,
    min_radius: float = 40.0,
    max_tries: int = 100,
) -> Track:
    """A random closed track, reproducible from `seed`.

    Args:
      seed: any int >= 0.
      n_points: control points (>= 8, make_track's minimum).
      mean_radius: mean distance of the control points from the centre, m (the lap is about
        2 * pi * mean_radius long).
      width: wall-to-wall width, m (constant; half on each side).
      spacing: centre-line spacing of the returned Track, m.
      min_radius: smallest allowed radius of curvature, m.
      max_tries: candidates drawn before giving up.
    Returns:
      Track named "procedural:SEED", N ~ length / spacing points.
    Raises:
      TrackError if no candidate passes within max_tries, or on bad arguments.
    """
    src = f"procedural:{seed}"
    if n_points < 8:
        raise TrackError(f"{src}: n_points must be >= 8, got {n_points}")
    if not (width > 0 and mean_radius > 0 and spacing > 0):
        raise TrackError(f"{src}: width, mean_radius and spacing must be > 0")
    if seed < 0:
        raise TrackError(f"{src}: seed must be >= 0")
    half = np.full(n_points, 0.5 * width)
    r_needed = max(min_radius, 0.5 * width)
    reasons: dict[str, int] = {}
    for attempt in range(max_tries):
        rng = np.random.default_rng([seed, attempt])
        pts = control_points(rng, n_points, mean_radius)
        if spline_min_radius(pts) < r_needed:
            reasons[_TIGHT] = reasons.get(_TIGHT, 0) + 1
            continue
        try:
            track = make_track(pts, half, half, spacing=spacing, name=src, source=src)
        except TrackError:
            reasons["boundary self-intersection"] = reasons.get("boundary self-intersection", 0) + 1
            continue
        r_min = 1.0 / max(float(np.abs(np.asarray(track.kappa)).max()), 1e-12)
        if r_min < r_needed:
            reasons[_TIGHT] = reasons.get(_TIGHT, 0) + 1
            continue
        return track
    why = ", ".join(f"{n} x {r}" for r, n in reasons.items())
    raise TrackError(f"{src}: no valid track in {max_tries} tries ({why}); loosen min_radius "
                     f"(= {min_radius} m), narrow the track (width = {width} m) or raise "
                     f"mean_radius (= {mean_radius} m)")
