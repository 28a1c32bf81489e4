"""Contact: car vs wall and car vs car, resolved inside every physics substep.

Walls are offset curves of the centre line (d = +w_left, d = -w_right), so wall contact is tested
in track coordinates: the footprint's lateral extent along the normal at the CoG's foot point
(`footprint_extent`) is compared with the widths there. The corners' own foot points are not
projected: on a bend of radius R a corner 2.1 m ahead sits about 2.1^2 / (2 R) further out than
that (~4 cm at R = 55 m, ~11 cm at R = 20 m), so contact on the outside of tight bends is found that
much late.
This cannot tunnel (a car beyond a wall at any speed is pushed back), unlike a segment-crossing
test. Cars are three discs each (radius = half the body width, centres spaced along the body so
the capsule spans the body length); overlapping discs of cars in the same group are separated
and the approach velocity is removed with an impulse. The coefficients (wall restitution and
scrape friction, car restitution) are `VehicleParams` fields, traced.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.track.geometry import Track, project_frame, project_frame_near, wrap_progress
from gtsjax.vehicle.dynamics import CarState
from gtsjax.vehicle.params import VehicleParams


def footprint_corners(pos, yaw, p: VehicleParams):
    """(..., 4, 2) corners of the body rectangle."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    fwd = jnp.stack([c, s], -1)[..., None, :]
    lft = jnp.stack([-s, c], -1)[..., None, :]
    sx = jnp.array([1.0, 1.0, -1.0, -1.0]) * 0.5 * p.length
    sy = jnp.array([1.0, -1.0, -1.0, 1.0]) * 0.5 * p.width
    return pos[..., None, :] + sx[..., None] * fwd + sy[..., None] * lft


def footprint_extent(yaw, nrm, p: VehicleParams):
    """Largest offset of a body corner from the CoG along the unit vector nrm (..., 2): (...,).

    The corners are +-L/2 forward and +-W/2 left of the CoG, so the extreme is
    L/2 |fwd . n| + W/2 |left . n|, the same as the max over `footprint_corners` without building
    the (..., 4, 2) corner array (components written out: XLA CPU does not fuse sums over a size-2
    axis).
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    fn = c * nrm[..., 0] + s * nrm[..., 1]
    ln = -s * nrm[..., 0] + c * nrm[..., 1]
    return 0.5 * p.length * jnp.abs(fn) + 0.5 * p.width * jnp.abs(ln)


def wall_clearance(d, yaw, nrm, w_l, w_r, p: VehicleParams):
    """Distance from the body's footprint to the nearer wall (negative: beyond it), m.

    d, w_l, w_r: (...,) lateral offset and local widths of the CoG's foot point; nrm: (..., 2)
    the centre line's left normal there (`project_frame`); yaw: (...,).
    """
    ext = footprint_extent(yaw, nrm, p)
    return jnp.minimum(w_l - (d + ext), w_r + (d - ext))


def wall_contact(track: Track, car: CarState, idx, p: VehicleParams, window: int = 0):
    """Resolve contact of cars with both walls.

    Args:
      car: CarState with batch shape (...); idx: (...,) nearest centre-line index.
      window: centre-line points searched each side of idx; 0: no search (`project_frame_near`,
        for cars that move at most one point spacing per call; `Env.wall_search`).
    Returns:
      (car, idx, s, d, hit): corrected car, updated index, arc length and lateral offset of the
      CoG after correction, and a (...,) bool flag.
    """
    if window:
        s, d, idx, nrm, w_l, w_r = project_frame(track, car.pos, idx, window=window)
    else:
        s, d, idx, nrm, w_l, w_r = project_frame_near(track, car.pos, idx)
    ext = footprint_extent(car.yaw, nrm, p)
    pen_l = jnp.maximum(d + ext - w_l, 0.0)  # beyond the left wall
    pen_r = jnp.maximum(-w_r - (d - ext), 0.0)  # beyond the right wall
    hit = (pen_l > 0) | (pen_r > 0)
    shift = pen_r - pen_l  # along +normal
    pos = car.pos + shift[..., None] * nrm

    # Velocity: keep the component along the wall (less a little scrape friction), remove the
    # component into the wall and return a small bounce.
    vel = car.world_velocity()
    vn = jnp.sum(vel * nrm, -1)
    into = jnp.where(pen_l > 0, jnp.maximum(vn, 0.0), 0.0) + jnp.where(pen_r > 0, jnp.minimum(vn, 0.0), 0.0)
    dvn = -(1.0 + p.wall_restitution) * into
    vt = vel - vn[..., None] * nrm
    vt_mag = jnp.linalg.norm(vt, axis=-1)
    scale = jnp.maximum(vt_mag - p.wall_friction * jnp.abs(dvn), 0.0) / jnp.maximum(vt_mag, 1e-6)
    vt = jnp.where(hit[..., None], vt * scale[..., None], vt)
    new_vel = vt + (vn + dvn)[..., None] * nrm
    car = _set_world_velocity(car.replace(pos=pos), new_vel)
    car = car.replace(r=jnp.where(hit, 0.5 * car.r, car.r))  # the scrape damps the yaw motion
    return car, idx, s, d + shift, hit


def _set_world_velocity(car: CarState, vel) -> CarState:
    c, s = jnp.cos(car.yaw), jnp.sin(car.yaw)
    vx = vel[..., 0] * c + vel[..., 1] * s
    vy = -vel[..., 0] * s + vel[..., 1] * c
    return car.replace(vx=jnp.maximum(vx, 0.0), vy=vy)


def _discs(pos, yaw, p: VehicleParams):
    """(..., 3, 2) disc centres along the body and the disc radius."""
    rad = 0.5 * p.width
    half = 0.5 * p.length - rad
    off = jnp.array([-1.0, 0.0, 1.0]) * half
    fwd = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1)
    return pos[..., None, :] + off[:, None] * fwd[..., None, :], rad


#: Cars further apart than this along the centre line are on different stretches of the track,
#: which can meet in the plane only at a crossover (Suzuka's bridge): they neither touch
#: (`car_contact`'s `same_stretch`) nor see each other (the env's lidar). Touching cars on one
#: stretch are within a body length or two of each other; a car moves at most 12 m per 0.1 s step.
SAME_STRETCH_M = 60.0


def same_stretch(s, length, ref=None):
    """(..., R, C) bool: [r, c] when car c is within SAME_STRETCH_M of reference car r along the
    centre line; s (..., C) arc lengths, m; ref (..., R) the reference cars' (None: s itself,
    every pair, (..., C, C)); length: the lap, m."""
    ref = s if ref is None else ref
    return jnp.abs(wrap_progress(ref[..., :, None] - s[..., None, :], length)) < SAME_STRETCH_M


def car_contact(car: CarState, active, p: VehicleParams, same=None):
    """Resolve contacts between the C cars of each group (cars of other groups never interact).

    Broad phase: if no two active cars of any group are closer than a body length plus a width,
    nothing can touch and the narrow phase is skipped (`lax.cond`; same result, and on a CPU the
    narrow phase's many small kernels cost more than the arithmetic). Narrow phase: only the
    C (C - 1) / 2 unordered pairs are evaluated (1 pair for C = 2, 15 for C = 6).

    Args:
      car: CarState with batch shape (G, C); active: (G, C) bool (inactive cars take no part);
      same: (G, C, C) bool or None, the pairs that may touch (`same_stretch`; None: every pair).
    Returns:
      (car, hit): corrected cars and a (G, C) bool flag.
    """
    n_cars = car.pos.shape[-2]
    ii, jj = np.triu_indices(n_cars, k=1)  # static pair list
    dc = car.pos[:, :, None, :] - car.pos[:, None, :, :]
    reach = p.length + p.width
    pair_ok = active[:, :, None] & active[:, None, :] & ~jnp.eye(n_cars, dtype=bool)
    if same is not None:
        pair_ok = pair_ok & same
    near = jnp.any(pair_ok & (jnp.sum(dc * dc, -1) < reach * reach))
    no_hit = jnp.zeros(active.shape, bool)
    pair_may = active[:, ii] & active[:, jj] if same is None else pair_ok[:, ii, jj]
    return jax.lax.cond(near, lambda c: _narrow_phase(c, pair_may, p, ii, jj), lambda c: (c, no_hit), car)


def _narrow_phase(car: CarState, pair_may, p: VehicleParams, ii, jj):
    n_cars = car.pos.shape[-2]
    disc, rad = _discs(car.pos, car.yaw, p)  # (G, C, 3, 2)
    delta = disc[:, ii, :, None, :] - disc[:, jj, None, :, :]  # (G, P, 3, 3, 2), from j to i
    dist2 = jnp.sum(delta**2, -1)
    pen = jnp.maximum(2.0 * rad - jnp.sqrt(dist2 + 1e-12), 0.0)
    pen = pen * pair_may[..., None, None]
    pen_pair = jnp.max(pen, axis=(-1, -2))  # (G, P)
    touching = pen_pair > 0
    # Pair normal: penetration-weighted mean of the disc normals (from j towards i).
    n_pair = jnp.sum(pen[..., None] * delta * jax.lax.rsqrt(dist2 + 1e-12)[..., None], axis=(-2, -3))
    n_pair = n_pair * jax.lax.rsqrt(jnp.sum(n_pair**2, -1, keepdims=True) + 1e-18)
    vel = car.world_velocity()  # (G, C, 2)
    vn = jnp.sum((vel[:, ii] - vel[:, jj]) * n_pair, -1)
    # Equal masses: each car takes half the separation and half the impulse.
    sep = 0.5 * pen_pair[..., None] * n_pair
    imp = jnp.where(touching & (vn < 0), -0.5 * (1.0 + p.car_restitution) * vn, 0.0)[..., None] * n_pair
    # Scatter the pair results back to cars with a static incidence matrix (+1 for car i, -1 for
    # car j of each pair): a tiny dense contraction, much cheaper on a CPU than a scatter-add.
    inc = np.zeros((n_cars, len(ii)), np.float32)
    inc[ii, np.arange(len(ii))] = 1.0
    inc[jj, np.arange(len(ii))] = -1.0
    inc = jnp.asarray(inc)
    d_pos = jnp.einsum("cp,gpk->gck", inc, sep)
    d_vel = jnp.einsum("cp,gpk->gck", inc, imp)
    hit = jnp.einsum("cp,gp->gc", jnp.abs(inc), touching.astype(jnp.float32)) > 0
    car = _set_world_velocity(car.replace(pos=car.pos + d_pos), vel + d_vel)
    return car, hit
