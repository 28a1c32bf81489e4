"""Tracks: geometry, the built-in expressway, seeded procedural tracks and CSV files.

This package is the one door to tracks; import from `gtsjax.track`, not its modules.
Frames (docs/tracks.md): `s` is arc length in metres from the first centre-line point in the
driving direction, `d` the lateral offset, positive to the LEFT; curvature > 0 turns left.

    from gtsjax.track import get_track
    track = get_track("expressway")          # built-in default (~4.4 km, 13 corners)
    track = get_track("procedural:7")        # seeded random track
    track = get_track("tracks/Spa.csv")      # TUMFTM-format CSV
"""

from __future__ import annotations

from pathlib import Path

from gtsjax.track.expressway import corner_table, count_corners, expressway
from gtsjax.track.geometry import (
    Track,
    TrackError,
    index_at,
    interp_at,
    make_track,
    polyline_self_intersects,
    pose_at,
    project,
    project_global,
    wrap_progress,
)
from gtsjax.track.io import load_csv, save_csv
from gtsjax.track.procedural import procedural

# Built-in track names accepted by get_track. "procedural" takes an optional ":SEED" (default 0);
# anything else is read as a CSV path.
TRACK_NAMES: tuple[str, ...] = ("expressway", "procedural")

__all__ = [
    "TRACK_NAMES", "Track", "TrackError", "corner_table", "count_corners", "expressway",
    "get_track", "index_at", "interp_at", "load_csv", "make_track", "polyline_self_intersects",
    "pose_at", "procedural", "project", "project_global", "save_csv", "wrap_progress",
]


def get_track(name_or_path: str, spacing: float = 2.0) -> Track:
    """Resolve a track spec: "expressway", "procedural" / "procedural:SEED", or a CSV file path.

    Raises TrackError for an unknown name, a bad seed, or any problem with the file.
    """
    spec = str(name_or_path).strip()
    key = spec.lower()
    if key == "expressway":
        return expressway(spacing)
    if key == "procedural" or key.startswith("procedural:"):
        seed_txt = spec.split(":", 1)[1].strip() if ":" in spec else "0"
        try:
            seed = int(seed_txt)
        except ValueError:
            raise TrackError(f"{spec}: the seed after 'procedural:' must be an integer, got "
                             f"{seed_txt!r}") from None
        return procedural(seed, spacing=spacing)
    path = Path(spec).expanduser()
    if path.suffix.lower() == ".csv" or path.exists():
        return load_csv(path, spacing=spacing)
    raise TrackError(f"{spec}: unknown track; use one of {', '.join(TRACK_NAMES)} "
                     f"('procedural:SEED' for a seed) or a path to a .csv file")
