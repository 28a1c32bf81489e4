"""Reference lap times a learning result is compared with: the QSS lap (the car's physical limit
on the racing line) and the built-in AI's flying lap at its default pace."""

from __future__ import annotations

import functools
import hashlib

import numpy as np

from gtsjax.opponents.ai import ai_driver_params, drive_laps, qss_profile


def track_hash(track) -> str:
    """SHA-256 of the track's geometry (centre line and widths)."""
    h = hashlib.sha256()
    for a in (track.xy, track.w_left, track.w_right):
        h.update(np.asarray(a).tobytes())
    return h.hexdigest()


@functools.lru_cache(maxsize=16)
def _reference(track_holder, substeps: int) -> dict:
    track = track_holder.track
    _, _, prof = qss_profile(track)
    run = drive_laps(track, ai_driver_params(track), laps=2, substeps=substeps)
    laps = run["cars"][0]["lap_times_s"]
    return {"qss_lap_time_s": round(float(prof.lap_time), 2),
            "ai_lap_time_s": round(float(np.mean(laps)), 2) if laps else None,
            "ai_wall_contact_s": run["cars"][0]["wall_contact_s"]}


class _Holder:
    """Hashable by the track's content hash so lru_cache works on tracks."""

    def __init__(self, track, key):
        self.track, self.key = track, key

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Holder) and other.key == self.key


def reference_laps(track, substeps: int | None = None) -> dict:
    """{'qss_lap_time_s', 'ai_lap_time_s' (mean of 2 flying laps at the default pace),
    'ai_wall_contact_s'} for `track` (cached per track content), the AI driving with `substeps`
    physics substeps per step (None: the env's default; a policy's evaluation passes its run's)."""
    from gtsjax.env.world import Env

    k = track_hash(track)
    return dict(_reference(_Holder(track, k), Env.substeps if substeps is None else int(substeps)))
