"""The 96-dim observation of Table I and its normalisation.

Layout (index ranges):
  0:3    body-frame linear velocity (v_x, v_y, v_z = 0), m/s
  3:6    body-frame linear acceleration (a_x, a_y, a_z = 0), m/s^2, over the last 0.1 s step
  6      angle between heading and centre-line tangent, rad in (-pi, pi]
  7:79   72 lidar distances, m
  79     previous steering command, rad
  80     wall-contact flag rho_w (any contact during the last step)
  81     car-contact flag rho_c
  82:96  14 centre-line curvatures (1/m) looked up ahead at times linspace(0.2, 3.0, 14) s at the
         current speed (a 0.2154 s step: the paper's "14 samples over 0.2-3.0 s" cannot have an even
         0.2 s step; we keep both ends and spread the samples evenly between them)

Normalisation (paper, Sec. III-B): z-score from sampled states for every feature except the lidar,
which is min-max scaled with the sensor's own range [0, 20 m]. A feature whose sampled standard
deviation is ~0 (v_z, a_z) keeps std 1, so it never divides by zero.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

OBS_DIM = 96
LIDAR = slice(7, 79)
CURV_TIMES = np.linspace(0.2, 3.0, 14)
NAMES = (["v_x", "v_y", "v_z", "a_x", "a_y", "a_z", "theta"] + [f"lidar_{i}" for i in range(72)]
         + ["prev_steer", "rho_w", "rho_c"] + [f"curv_{t:.2f}s" for t in CURV_TIMES])


@struct.dataclass
class ObsNormalizer:
    """Statistics that travel with a policy. mean, std: (96,); lidar_max: () metres."""

    mean: jax.Array
    std: jax.Array
    lidar_max: jax.Array

    @staticmethod
    def identity(lidar_max: float = 20.0) -> "ObsNormalizer":
        return ObsNormalizer(jnp.zeros(OBS_DIM), jnp.ones(OBS_DIM), jnp.float32(lidar_max))

    @staticmethod
    def fit(samples, lidar_max: float = 20.0, min_std: float = 1e-6) -> "ObsNormalizer":
        """z-score statistics from (n, 96) sampled observations."""
        x = jnp.asarray(samples, jnp.float32).reshape(-1, OBS_DIM)
        mean = jnp.mean(x, 0)
        std = jnp.std(x, 0)
        std = jnp.where(std < min_std, 1.0, std)
        # The lidar block is min-max normalised: its z-score stats are unused.
        mean = mean.at[LIDAR].set(0.0)
        std = std.at[LIDAR].set(1.0)
        return ObsNormalizer(mean, std, jnp.float32(lidar_max))

    def __call__(self, obs):
        z = (obs - self.mean) / self.std
        lid = obs[..., LIDAR] / self.lidar_max  # min = 0, max = sensor range
        return z.at[..., LIDAR].set(lid)
