"""Opponent drivers: pure functions `driver(key, state, params) -> (G, C, 2)` actions.

`scripted_driver` follows a line at a crude speed profile; `ai_driver` is the built-in AI: the
minimum-curvature racing line (`raceline`), the QSS speed profile from the car's own limits
(`limits`) times a pace factor, and braking for cars ahead (`ai`).
"""

from gtsjax.opponents.ai import (DEFAULT_PACE, AITables, ai_commands, ai_driver, ai_driver_params,
                                 drive_laps, qss_profile)
from gtsjax.opponents.limits import (Limits, Profile, a_acc, a_dec, check_profile,
                                     cornering_speed, speed_profile, vehicle_limits)
from gtsjax.opponents.raceline import RacingLine, compare_lines, racing_line
from gtsjax.opponents.reference import reference_laps
from gtsjax.opponents.scripted import (DriverParams, centre_line_driver_params,
                                       default_driver_params, follow_line, scripted_driver,
                                       simple_speed_profile)

__all__ = ["DriverParams", "centre_line_driver_params", "default_driver_params", "follow_line",
           "reference_laps", "scripted_driver",
           "simple_speed_profile",
           "DEFAULT_PACE", "AITables", "ai_commands", "ai_driver", "ai_driver_params", "drive_laps",
           "qss_profile",
           "Limits", "Profile", "a_acc", "a_dec", "check_profile", "cornering_speed",
           "speed_profile", "vehicle_limits",
           "RacingLine", "compare_lines", "racing_line"]
