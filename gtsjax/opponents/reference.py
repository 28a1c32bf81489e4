"""Reference lap times a learning result is compared with: the QSS lap (the car's physical limit
on the racing line) and the built-in AI's flying lap at its default pace, both for the car the
policy drove (a run may change the car, `rl.train.trained_vehicle`)."""

from __future__ import annotations

import functools
import hashlib

import jax
import numpy as np

from gtsjax.opponents.ai import ai_driver_params, drive_laps, qss_profile


def track_hash(track) -> str:
    """SHA-256 of the track's geometry (centre line and widths)."""
    h = hashlib.sha256()
    for a in (track.xy, track.w_left, track.w_right):
        h.update(np.asarray(a).tobytes())
    return h.hexdigest()


def vehicle_hash(vehicle) -> str:
    """SHA-256 of a VehicleParams' field names and float32 values."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_leaves_with_path(vehicle):
        h.update(jax.tree_util.keystr(path).encode())
        h.update(np.asarray(leaf, np.float32).tobytes())
    return h.hexdigest()


@functools.lru_cache(maxsize=16)
def _reference(holder, substeps: int) -> dict:
    track, vehicle = holder.track, holder.vehicle
    _, _, prof = qss_profile(track, vehicle)
    run = drive_laps(track, ai_driver_params(track, vehicle), laps=2, vehicle=vehicle,
                     substeps=substeps)
    laps = run["cars"][0]["lap_times_s"]
    return {"qss_lap_time_s": round(float(prof.lap_time), 2),
            "ai_lap_time_s": round(float(np.mean(laps)), 2) if laps else None,
            "ai_wall_contact_s": run["cars"][0]["wall_contact_s"]}


class _Holder:
    """Hashable by the track's and the car's content hashes so lru_cache works on them."""

    def __init__(self, track, vehicle, key):
        self.track, self.vehicle, self.key = track, vehicle, key

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Holder) and other.key == self.key


def reference_laps(track, substeps: int | None = None, vehicle=None) -> dict:
    """{'qss_lap_time_s', 'ai_lap_time_s' (mean of 2 flying laps at the default pace),
    'ai_wall_contact_s'} for `track` and the car `vehicle` (None: `audi_tt_cup`; cached per track
    and car content), the AI driving with `substeps` physics substeps per step (None: the env's
    default). A policy's evaluation passes its run's car and substeps."""
    from gtsjax.env.world import Env
    from gtsjax.vehicle import audi_tt_cup

    vehicle = audi_tt_cup() if vehicle is None else vehicle
    key = (track_hash(track), vehicle_hash(vehicle))
    return dict(_reference(_Holder(track, vehicle, key),
                           Env.substeps if substeps is None else int(substeps)))
