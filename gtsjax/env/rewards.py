"""The paper's rewards: Eq. (1) racing and Eq. (2) overtaking.

Eq. (1):  r_racing = (cp(s_t) - cp(s_{t-1})) - c_w rho_w |v_t|^2
With RewardParams.wall_margin > 0, rho_w in the reward (not in the observation or the metrics)
is also 1 when the ego ends the step within wall_margin of a wall: a safety margin, not the
paper's (docs/training.md).
Eq. (2):  r_overtaking = r_racing - c_c rho_c |v_t|^2
                         + sum_{i != k} rho^i c_r [dcp(s^i_{t-1}, s^k_{t-1}) - dcp(s^i_t, s^k_t)]
          dcp(s^i, s^k) = cp(s^i) - cp(s^k),  rho^i = 1 if |dcp(s^i_t, s^k_t)| < c_d else 0

cp differences are wrapped to (-L/2, L/2] so crossing start/finish never jumps a lap. With
c_c = c_r = 0 (or no opponents) Eq. (2) is Eq. (1): one function serves every curriculum stage.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from gtsjax.track.geometry import wrap_progress


@struct.dataclass
class RewardParams:
    """Reward weights, all traced (a curriculum stage switch never recompiles).

    c_w: wall-contact penalty weight (paper: 0.005 in the overtaking stages, 0.01 in stage 3 of
    Agent3; it gives none for stage 1, where we use 0.005 too), s^2/m.
    c_c: car-contact penalty weight (paper: as c_w), s^2/m.
    c_r: overtaking weight (not given in the paper; default 1.0: a metre gained on a nearby car
         counts as much as a metre of progress), dimensionless.
    c_d: detection range of the overtaking term (not given; default 100 m: half the stage-2 start
         gap, so the term switches on once the ego has closed in), m.
    wall_margin: the wall penalty also applies when the ego's footprint ends a step closer than
         this to a wall (0: only on contact, the paper's Eq. (1)), m.
    """

    c_w: jax.Array = 0.005
    c_c: jax.Array = 0.005
    c_r: jax.Array = 1.0
    c_d: jax.Array = 100.0
    wall_margin: jax.Array = 0.0

    @staticmethod
    def racing(c_w=0.005, wall_margin=0.0):
        return RewardParams(c_w=jnp.float32(c_w), c_c=jnp.float32(0.0), c_r=jnp.float32(0.0),
                            c_d=jnp.float32(100.0), wall_margin=jnp.float32(wall_margin))

    @staticmethod
    def overtaking(c_w=0.005, c_c=0.005, c_r=1.0, c_d=100.0, wall_margin=0.0):
        f = jnp.float32
        return RewardParams(c_w=f(c_w), c_c=f(c_c), c_r=f(c_r), c_d=f(c_d), wall_margin=f(wall_margin))


def reward_wall_flag(rho_w, clearance, wall_margin):
    """rho_w as the reward charges it: contact during the step, or (wall_margin > 0) a footprint
    closer than wall_margin to a wall at the step's end. rho_w, clearance: (...,); 0/1 out."""
    near = (clearance < wall_margin) & (wall_margin > 0)
    return jnp.maximum(rho_w, near.astype(rho_w.dtype))


def racing_reward(ds_ego, rho_w, speed, c_w):
    """Eq. (1). ds_ego: wrapped centre-line progress this step (m); rho_w: 0/1; speed: |v_t| m/s."""
    return ds_ego - c_w * rho_w * speed**2


def overtaking_reward(ds_ego, rho_w, rho_c, speed, s_ego, s_opp, ds_opp, opp_mask, length,
                      rp: RewardParams):
    """Eq. (2) for egos with batch shape (...,) and K opponents each.

    Args:
      ds_ego: (...,) wrapped progress of the ego this step; s_ego: (...,) cp(s^k_t) in [0, L).
      s_opp: (..., K) cp(s^i_t); ds_opp: (..., K) wrapped progress of each opponent this step.
      opp_mask: (..., K) 1 for opponents that exist (inactive ones never count).
    Returns:
      (reward, term) where term is the summed overtaking term (for logging).
    """
    gap_t = wrap_progress(s_opp - s_ego[..., None], length)  # dcp(s^i_t, s^k_t)
    # dcp_{t-1} - dcp_t = (ds_ego - ds_opp): metres gained on opponent i this step.
    gained = ds_ego[..., None] - ds_opp
    rho_i = (jnp.abs(gap_t) < rp.c_d).astype(jnp.float32) * opp_mask
    term = jnp.sum(rho_i * rp.c_r * gained, axis=-1)
    r = racing_reward(ds_ego, rho_w, speed, rp.c_w) - rp.c_c * rho_c * speed**2 + term
    return r, term
