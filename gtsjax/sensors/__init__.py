"""Sensors: the 72-beam lidar and the 96-dim observation of Table I with its normaliser."""
