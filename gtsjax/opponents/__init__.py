"""Opponent drivers: pure functions `driver(key, state, params) -> (G, C, 2)` actions."""

from gtsjax.opponents.scripted import (DriverParams, centre_line_driver_params,
                                       default_driver_params, follow_line,
                                       scripted_driver, simple_speed_profile)

__all__ = ["DriverParams", "centre_line_driver_params", "default_driver_params", "follow_line", "scripted_driver",
           "simple_speed_profile"]
