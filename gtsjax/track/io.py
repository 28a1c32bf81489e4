"""Reading and writing tracks in the TUMFTM racetrack-database CSV format.

Format (one closed loop, the last point does not repeat the first; about 5 m between points):

    # x_m,y_m,w_tr_right_m,w_tr_left_m
    3.105069,0.142074,7.185,7.433
    ...

The header may also come without the leading `#`; a file with no header is read as the four columns
in that order. Extra columns are ignored. Every problem with a file is reported as ONE `TrackError`
whose message starts with the file path, so a user sees which file is wrong and why, never a numpy
traceback.

Figure-eight tracks (Suzuka: a bridge carries the track over itself) have boundary polylines that
cross in the plane. The loader accepts that only for a clean crossover: the centre line crosses
itself exactly once, and every boundary crossing lies near that one centre-line crossing. Any other
boundary self-intersection (a track too tight for its width, a bad GPS trace) is an error.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gtsjax.atomic import atomic_path
from gtsjax.track.geometry import Track, TrackError, make_track

COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
MIN_POINTS = 8


def _fail(path, msg: str) -> TrackError:
    return TrackError(f"{path}: {msg}")


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")  # -sig: tolerate a BOM
    except FileNotFoundError:
        raise _fail(path, "file not found") from None
    except IsADirectoryError:
        raise _fail(path, "is a directory, not a CSV file") from None
    except PermissionError:
        raise _fail(path, "permission denied") from None
    except UnicodeDecodeError as e:
        raise _fail(path, f"not a text file (UTF-8 decode failed at byte {e.start})") from None
    except OSError as e:
        raise _fail(path, f"cannot read file ({e.strerror or e})") from None


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _parse(path: Path, text: str) -> np.ndarray:
    """Parse the CSV text into an (M, 4) float64 array in COLUMNS order, checking every value."""
    lines = [(k + 1, ln.strip()) for k, ln in enumerate(text.splitlines())]
    lines = [(k, ln) for k, ln in lines if ln]
    if not lines:
        raise _fail(path, "file is empty")
    first_no, first = lines[0]
    tokens = [t.strip() for t in first.lstrip("#").split(",")]
    if not first.startswith("#") and all(_is_number(t) for t in tokens):
        # Headerless file: the standard column order.
        names = list(COLUMNS[: len(tokens)])
        data_lines = lines
    else:
        names = [t.lower() for t in tokens]
        data_lines = lines[1:]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise _fail(path, f"missing column(s) {', '.join(missing)} (header on line {first_no} "
                          f"has {', '.join(names) or 'nothing'}; expected {','.join(COLUMNS)})")
    col_idx = [names.index(c) for c in COLUMNS]
    need = max(col_idx) + 1

    rows = []
    for line_no, ln in data_lines:
        if ln.startswith("#"):  # a later comment line
            continue
        toks = [t.strip() for t in ln.split(",")]
        if len(toks) < need:
            raise _fail(path, f"line {line_no}: {len(toks)} value(s), expected at least {need}")
        row = []
        for c, j in zip(COLUMNS, col_idx):
            try:
                v = float(toks[j])
            except ValueError:
                raise _fail(path, f"line {line_no}, column {c}: value {toks[j]!r} is not a "
                                  f"number") from None
            if not math.isfinite(v):
                raise _fail(path, f"line {line_no}, column {c}: value is {toks[j]!r} (NaN/inf "
                                  f"not allowed)")
            row.append(v)
        rows.append((line_no, row))

    if len(rows) < MIN_POINTS:
        raise _fail(path, f"too few points: {len(rows)} (a closed track needs at least "
                          f"{MIN_POINTS})")
    data = np.array([r for _, r in rows], dtype=np.float64)
    for c, j in (("w_tr_right_m", 2), ("w_tr_left_m", 3)):
        bad = np.flatnonzero(data[:, j] <= 0.0)
        if bad.size:
            line_no = rows[bad[0]][0]
            raise _fail(path, f"line {line_no}, column {c}: width {data[bad[0], j]:g} m must be "
                              f"> 0 ({bad.size} such row(s))")
    return data


def segment_crossings(poly: np.ndarray, skip: int = 2) -> list[tuple[int, int, np.ndarray]]:
    """All proper crossings of the closed polyline `poly` (M, 2) with itself.

    Returns a list of (i, j, point) with i < j: segment i (poly[i] -> poly[i+1]) crosses segment j
    at `point` (2,). Segments within `skip` of each other along the loop are not compared (they
    share end points). Grid-bucketed, so about O(M) on tracks.
    """
    poly = np.asarray(poly, dtype=np.float64)
    m = len(poly)
    a = poly
    b = np.roll(poly, -1, axis=0)
    seg_len = float(np.linalg.norm(b - a, axis=1).max()) + 1e-9
    cell = max(2.0 * seg_len, 1.0)
    # Bucket each segment by every cell its bounding box touches (a cell >= 2 segment lengths wide,
    # so that is at most 4 cells), then compare only segments sharing a cell.
    lo = np.floor(np.minimum(a, b) / cell).astype(np.int64)
    hi = np.floor(np.maximum(a, b) / cell).astype(np.int64)
    buckets: dict[tuple[int, int], list[int]] = {}
    for i in range(m):
        for kx in range(lo[i, 0], hi[i, 0] + 1):
            for ky in range(lo[i, 1], hi[i, 1] + 1):
                buckets.setdefault((kx, ky), []).append(i)
    pairs = set()
    for members in buckets.values():
        for p in range(len(members)):
            for q in range(p + 1, len(members)):
                i, j = sorted((members[p], members[q]))
                gap = min(j - i, m - (j - i))
                if gap > skip:
                    pairs.add((i, j))
    out = []
    for i, j in sorted(pairs):
        r = b[i] - a[i]
        s = b[j] - a[j]
        den = r[0] * s[1] - r[1] * s[0]
        if abs(den) < 1e-12:
            continue
        w = a[j] - a[i]
        t = (w[0] * s[1] - w[1] * s[0]) / den
        u = (w[0] * r[1] - w[1] * r[0]) / den
        if 1e-9 < t < 1 - 1e-9 and 1e-9 < u < 1 - 1e-9:
            out.append((i, j, a[i] + t * r))
    return out


def build_checked(xy, w_right, w_left, *, spacing: float, name: str, source: str) -> Track:
    """`make_track` with the figure-eight rule of this module (see the module docstring).

    xy: (M, 2); w_right, w_left: (M,). Raises TrackError naming `source`.
    """
    xy = np.asarray(xy, dtype=np.float64)
    w_right = np.asarray(w_right, dtype=np.float64)
    w_left = np.asarray(w_left, dtype=np.float64)
    centre_x = segment_crossings(xy)
    try:
        if not centre_x:
            return make_track(xy, w_right, w_left, spacing=spacing, name=name, source=source)
        if len(centre_x) > 1:
            raise TrackError(f"{source}: the centre line crosses itself {len(centre_x)} times "
                             f"(a bridge crossover crosses once); the trace is not a valid track")
        track = make_track(xy, w_right, w_left, spacing=spacing, name=name, source=source,
                           allow_crossing=True)
    except TrackError:
        raise
    except Exception as e:  # scipy/numpy failures on degenerate geometry: still one TrackError
        raise TrackError(f"{source}: cannot build a track from this centre line ({e})") from None

    # A clean crossover: every boundary crossing must sit near the one centre-line crossing. Near
    # means within the distance two road strips of full width crossing at the local angle can put
    # a boundary crossing from the centre crossing, plus a margin for the curvature there.
    i, j, p = centre_x[0]
    ti = xy[(i + 1) % len(xy)] - xy[i]
    tj = xy[(j + 1) % len(xy)] - xy[j]
    sin_a = abs(ti[0] * tj[1] - ti[1] * tj[0]) / (np.linalg.norm(ti) * np.linalg.norm(tj))
    w_max = float(np.max(w_right + w_left))
    reach = 2.0 * w_max / max(sin_a, 0.2) + 10.0
    origin = np.asarray(track.origin, dtype=np.float64)
    for label, poly in (("left", track.left), ("right", track.right)):
        poly = np.asarray(poly, np.float64)
        for _, _, q in segment_crossings(poly):
            dist = float(np.linalg.norm(q + origin - p))
            if dist > reach:
                raise TrackError(f"{source}: the {label} boundary intersects itself "
                                 f"{dist:.0f} m from the centre-line crossover at "
                                 f"({p[0]:.1f}, {p[1]:.1f}) (track too tight for its width)")
    return track


def load_csv(path, *, spacing: float = 2.0, name: str | None = None) -> Track:
    """Load a TUMFTM-format track CSV and resample it every `spacing` metres.

    Args:
      path: CSV file (str or Path).
      spacing: target centre-line spacing of the returned Track, m.
      name: track name; defaults to the file stem ("Spa" for Spa.csv).
    Returns:
      Track with N ~ length / spacing points, coordinates re-centred (Track.origin keeps the shift).
    Raises:
      TrackError, message starting with the path: unreadable/missing file, missing column,
      non-numeric or NaN/inf value (line and column), fewer than 8 points, width <= 0,
      self-intersecting boundary (except a clean figure-eight crossover, see module docstring).
    """
    path = Path(path)
    data = _parse(path, _read_text(path))
    return build_checked(data[:, :2], data[:, 2], data[:, 3], spacing=spacing,
                         name=name or path.stem, source=str(path))


def save_csv(track_or_arrays, path) -> None:
    """Write a track in the same CSV format, atomically (temp file in the same folder, os.replace).

    Args:
      track_or_arrays: a Track (written in world coordinates, i.e. with `origin` added back), or a
        tuple (xy (M, 2), w_right (M,), w_left (M,)).
      path: destination file.
    """
    if isinstance(track_or_arrays, Track):
        t = track_or_arrays
        xy = np.asarray(t.xy, np.float64) + np.asarray(t.origin, np.float64)
        w_right = np.asarray(t.w_right, np.float64)
        w_left = np.asarray(t.w_left, np.float64)
    else:
        xy, w_right, w_left = (np.asarray(a, np.float64) for a in track_or_arrays)
    xy = xy.reshape(-1, 2)
    data = np.column_stack([xy, w_right.reshape(-1), w_left.reshape(-1)])
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write("# " + ",".join(COLUMNS) + "\n")
        for row in data:
            f.write(",".join(f"{v:.6f}" for v in row) + "\n")
