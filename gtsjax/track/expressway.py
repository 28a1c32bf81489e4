"""The built-in default track: a stand-in for GT Sport's "Tokyo Expressway - Central Outer Loop".

The paper trains and evaluates on Tokyo Expressway Central Outer Loop. Its geometry is not public,
so this module builds a track with the facts that matter for the learning problem, not a replica:

  * a closed loop of about 4.4 km (4,405 m; the whole layout is scaled to hit it),
  * 13 corners, all medium or high speed: the tightest apex radius is 51 m (>= 45 m, no hairpins),
  * short straights between the corners (41-265 m; the start/finish straight, the longest, is
    662 m with the line 255 m along it) and long flat-out stretches (straights joined by
    sweepers of 160-330 m radius that a car takes at or near full throttle),
  * narrow: 10-12 m wall to wall, varying gently along the lap (5.0-6.0 m each side),
  * walls on both sides and no run-off: the boundaries of the Track ARE the walls.

Design. The centre line is a table of pieces: straights (length) and corners (turn angle, radius),
driven counter-clockwise from the start/finish straight. Each corner is a constant-radius arc with
clothoid (linear-curvature) entry and exit ramps, so the curvature is continuous and the radius in
the table is the apex (minimum) radius. Headings close because the turn angles sum to +360 deg.
Positions close exactly because the lengths of two straights that point in different directions
(the back straight and the one after corner 9, marked "S?" below) are solved from a 2x2 linear
system: a straight only adds `length * direction` to the end point and never changes later
headings. The whole layout is then scaled uniformly (scaling keeps closure and angles) to the
target length, sampled every metre and handed to `make_track`, whose periodic spline resamples it
at `spacing`.
No randomness: the same code always gives the same arrays.

Corners (see `corner_table()`, radii after scaling, rounded):

   #  angle     radius  character
   1   +60 deg   122 m  medium left at the end of the start/finish straight
   2   -25 deg   306 m  flat-out right kink
   3   +55 deg    92 m  medium left
   4   +40 deg   224 m  fast left sweeper
   5   -30 deg   112 m  medium right, start of an S
   6   +70 deg    51 m  the tightest corner, medium-speed left onto the back straight
   7   +35 deg   326 m  long flat-out left sweeper
   8   -20 deg   306 m  flat-out right kink
   9   +60 deg    82 m  medium left
  10   +45 deg   163 m  fast left
  11   -35 deg   102 m  medium right, start of an S
  12   +50 deg    71 m  medium left
  13   +55 deg   224 m  fast left onto the start/finish straight

The scale factor is about 1.019 (the table below is in metres before scaling); the closing
straights come out at 265 m (back straight) and 242 m (after corner 9).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from gtsjax.track.geometry import Track, TrackError, make_track

TARGET_LENGTH = 4405.0  # m, the length of Central Outer Loop in GT Sport
RAMP_FRACTION = 0.3  # share of each corner's |angle|*R arc length spent on each clothoid ramp
HALF_WIDTH = 5.5  # m, mean centre-to-wall distance; varies by +-0.5 m (10-12 m wall to wall)

# The layout, in metres and degrees before scaling (the scale factor comes out near 1.02).
# ("S", L) is a straight, ("S?", guess) a straight whose length closes the loop (the guess is
# documentation only), ("C", angle, R) a corner (angle > 0 turns left).
_PIECES: tuple = (
    ("S", 400.0),  # start/finish straight from the line (s = 0) on; its first part ends the table
    ("C", +60, 120), ("S", 150.0),
    ("C", -25, 300), ("S", 120.0),
    ("C", +55, 90), ("S", 60.0),
    ("C", +40, 220), ("S", 250.0),
    ("C", -30, 110), ("S", 40.0),
    ("C", +70, 50), ("S?", 200.0),  # back straight, closing unknown #1 (guess not used)
    ("C", +35, 320), ("S", 150.0),
    ("C", -20, 300), ("S", 200.0),
    ("C", +60, 80), ("S?", 70.0),  # closing unknown #2 (the guess is not used)
    ("C", +45, 160), ("S", 150.0),
    ("C", -35, 100), ("S", 40.0),
    ("C", +50, 70), ("S", 120.0),
    ("C", +55, 220), ("S", 250.0),  # start/finish straight up to the line
)


def _corner_points(heading: float, angle_deg: float, radius: float, step: float):
    """Integrate one corner (clothoid ramp, arc, clothoid ramp) from the origin.

    Returns (points (K, 2) excluding the start point, final heading, arc length).
    """
    ang = math.radians(angle_deg)
    k = math.copysign(1.0 / radius, ang)
    ramp = RAMP_FRACTION * abs(ang) * radius
    arc = abs(ang) * radius - ramp  # k * (arc + ramp) = ang: each ramp turns k * ramp / 2
    total = arc + 2.0 * ramp
    n = max(int(math.ceil(total / step)), 4)
    h = total / n
    # Curvature at the midpoint of each sub-step (exact for the piecewise-linear profile except in
    # the two sub-steps that straddle a ramp/arc junction; the heading is renormalised below).
    sm = (np.arange(n) + 0.5) * h
    kap = np.where(sm < ramp, k * sm / ramp,
                   np.where(sm > ramp + arc, k * (total - sm) / ramp, k))
    dtheta = kap * h
    dtheta *= ang / dtheta.sum()  # exact turn angle, so the loop's headings close exactly
    theta = heading + np.concatenate([[0.0], np.cumsum(dtheta)])
    mid = 0.5 * (theta[1:] + theta[:-1])
    steps = h * np.stack([np.cos(mid), np.sin(mid)], axis=1)
    return np.cumsum(steps, axis=0), float(theta[-1]), total


def _layout(pieces, scale: float, step: float = 1.0):
    """Centre line (M, 2) of `pieces` with closing straights solved; also lengths of the unknowns.

    Lengths and radii are multiplied by `scale`. Raises TrackError if closure needs a negative
    straight (the table is then wrong).
    """
    # Pass 1: walk the pieces with the closing straights at zero length to find the gap.
    heading = 0.0
    pos = np.zeros(2)
    unknown_dirs = []
    for p in pieces:
        if p[0] == "S":
            pos = pos + scale * p[1] * np.array([math.cos(heading), math.sin(heading)])
        elif p[0] == "S?":
            unknown_dirs.append(np.array([math.cos(heading), math.sin(heading)]))
        else:
            pts, heading, _ = _corner_points(heading, p[1], scale * p[2], step)
            pos = pos + pts[-1]
    if len(unknown_dirs) != 2:
        raise TrackError("expressway: the table needs exactly two closing straights")
    if abs(heading - 2.0 * math.pi) > 1e-9:
        raise TrackError(f"expressway: corner angles sum to {math.degrees(heading):.3f} deg, "
                         f"not 360")
    # Solve L1 * dir1 + L2 * dir2 = -gap.
    lengths = np.linalg.solve(np.stack(unknown_dirs, axis=1), -pos)
    if np.any(lengths <= 0.0):
        raise TrackError(f"expressway: closing straights come out non-positive {lengths}")

    # Pass 2: emit points every ~step metres.
    heading = 0.0
    pos = np.zeros(2)
    out = [pos]
    k = 0
    for p in pieces:
        if p[0] in ("S", "S?"):
            length = scale * p[1] if p[0] == "S" else float(lengths[k])
            k += p[0] == "S?"
            n = max(int(math.ceil(length / step)), 1)
            d = np.array([math.cos(heading), math.sin(heading)])
            pts = pos + np.outer(np.arange(1, n + 1) * (length / n), d)
        else:
            rel, heading, _ = _corner_points(heading, p[1], scale * p[2], step)
            pts = pos + rel
        out.append(pts)
        pos = pts[-1]
    xy = np.vstack(out)
    # The last point lands on the first (closure); make_track wants the loop open.
    assert np.linalg.norm(xy[-1] - xy[0]) < 1e-6, "closure failed"
    return xy[:-1], lengths


def _total_length(pieces, lengths) -> float:
    """Analytic length of the layout at scale 1 (closing straights given)."""
    total = float(lengths.sum())
    for p in pieces:
        if p[0] == "S":
            total += p[1]
        elif p[0] == "C":
            total += abs(math.radians(p[1])) * p[2] * (1.0 + RAMP_FRACTION)
    return total


@functools.lru_cache(maxsize=None)
def _scale() -> float:
    """The uniform scale factor that makes the layout TARGET_LENGTH long (closed form: the closing
    straights and every other length scale linearly, so the total does too)."""
    _, lengths = _layout(_PIECES, 1.0, step=0.5)
    return TARGET_LENGTH / _total_length(_PIECES, lengths)


def corner_table() -> list[tuple[float, float]]:
    """The 13 corners as (signed turn angle in degrees, apex radius in metres after scaling);
    angle > 0 is a left turn."""
    s = _scale()
    return [(float(p[1]), float(p[2]) * s) for p in _PIECES if p[0] == "C"]


def count_corners(track: Track, kappa_min: float = 1.0 / 600.0, min_angle_deg: float = 10.0) -> int:
    """Count corners on a built track: maximal runs where |kappa| > kappa_min with one sign, that
    turn by at least `min_angle_deg`. Straights and gentle bends between them split the runs."""
    kappa = np.asarray(track.kappa, np.float64)
    ds = float(track.ds)
    sign = np.where(kappa > kappa_min, 1, np.where(kappa < -kappa_min, -1, 0))
    # Rotate so the lap starts outside a corner (a corner spanning s = 0 counts once).
    zeros = np.flatnonzero(sign == 0)
    if zeros.size == 0:
        return 1 if abs(kappa.sum() * ds) > math.radians(min_angle_deg) else 0
    sign = np.roll(sign, -zeros[0])
    kappa = np.roll(kappa, -zeros[0])
    count = 0
    start = None
    for i in range(len(sign) + 1):
        cur = sign[i] if i < len(sign) else 0
        if start is not None and cur != sign[start]:
            if abs(kappa[start:i].sum() * ds) >= math.radians(min_angle_deg):
                count += 1
            start = None
        if start is None and cur != 0:
            start = i
    return count


@functools.lru_cache(maxsize=8)
def expressway(spacing: float = 2.0) -> Track:
    """The default track (see the module docstring): ~4,405 m, 13 corners, 10-12 m wide.

    Cached per spacing (a Track is immutable). Returns Track with N = round(L / spacing) points,
    starting mid start/finish straight, counter-clockwise.
    """
    xy, _ = _layout(_PIECES, _scale(), step=1.0)
    # Arc length along the (1 m) polyline, for a gentle width variation: three slow waves a lap.
    seg = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    half = HALF_WIDTH + 0.5 * np.sin(2.0 * math.pi * 3.0 * s / seg.sum() + 0.7)
    return make_track(xy, half, half, spacing=spacing, name="expressway",
                      source="expressway (built-in)")
