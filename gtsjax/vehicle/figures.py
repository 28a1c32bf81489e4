"""The model against the car's published figures: 0-100 km/h, top speed, braking, lateral g.

`gtsjax figures` (or `python -m gtsjax.vehicle.figures`) prints them; docs/model.md records the
result next to the published values.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.vehicle.dynamics import CarState, forces, substep
from gtsjax.vehicle.params import G, VehicleParams, audi_tt_cup


def _samples(seconds: float, dt: float) -> int:
    return int(round(seconds / dt))


def _run(car, steer, w, p, n, dt):
    def body(c, _):
        c = substep(c, steer, w, p, dt)
        return c, (c.vx, c.vy, c.r, c.pos)

    return jax.lax.scan(body, car, None, length=n)


@functools.partial(jax.jit, static_argnames="dt")
def _accel_trace(p, dt):
    car = CarState.at_rest(jnp.zeros(2), jnp.zeros(()))
    _, (vx, *_rest) = _run(car, 0.0, 1.0, p, _samples(90.0, dt), dt)  # 90 s full throttle
    return vx


@functools.partial(jax.jit, static_argnames="dt")
def _brake_trace(p, dt):
    car = CarState.at_rest(jnp.zeros(2), jnp.zeros(()), speed=jnp.asarray(100 / 3.6))
    _, (vx, _vy, _r, pos) = _run(car, 0.0, -1.0, p, _samples(10.0, dt), dt)
    return vx, pos


@functools.partial(jax.jit, static_argnames="dt")
def _skidpad(p, speed, dt):
    """Constant-speed cornering with the steer rising to 0.15 rad over 30 s; returns the peak
    lateral acceleration (total body-frame lateral force / mass, averaged over 0.5 s so
    transients do not count)."""
    car = CarState.at_rest(jnp.zeros(2), jnp.zeros(()), speed=speed)
    n = _samples(30.0, dt)

    def body(c, i):
        steer = 0.15 * i / n
        c = substep(c, steer, 0.0, p, dt)
        c = c.replace(vx=speed)  # an ideal speed controller: only the lateral limit is measured
        dvx, dvy, dr, _ = forces(c, c.steer, 0.0, 0.0, p)
        return c, dvy + c.vx * c.r

    _, ay = jax.lax.scan(body, car, jnp.arange(float(n)))
    w = _samples(0.5, dt)
    smooth = jnp.convolve(jnp.abs(ay), jnp.ones(w) / w, mode="valid")
    return jnp.max(smooth)


def published_figures(p: VehicleParams | None = None, dt: float | None = None) -> dict:
    """Model figures for comparison with the published ones (see `PUBLISHED`), integrated with
    the physics substep `dt` (s; None: the env's, 0.1 s / `Env.substeps`)."""
    if dt is None:
        from gtsjax.env.world import DT, Env

        dt = DT / Env.substeps
    p = audi_tt_cup() if p is None else p
    vx = np.asarray(_accel_trace(p, dt))
    t = np.arange(1, len(vx) + 1) * dt
    t100 = float(t[np.argmax(vx >= 100 / 3.6)]) if (vx >= 100 / 3.6).any() else float("nan")
    t200 = float(t[np.argmax(vx >= 200 / 3.6)]) if (vx >= 200 / 3.6).any() else float("nan")
    bvx, bpos = (np.asarray(a) for a in _brake_trace(p, dt))
    stop = int(np.argmax(bvx <= 1e-3))
    brake_dist = float(bpos[stop, 0])
    ay = max(float(_skidpad(p, jnp.asarray(v), dt)) for v in (20.0, 30.0, 45.0))
    return {
        "zero_to_100_kmh_s": round(t100, 2),
        "zero_to_200_kmh_s": round(t200, 2),
        "top_speed_kmh": round(float(vx.max()) * 3.6, 1),
        "braking_100_0_m": round(brake_dist, 1),
        "peak_lateral_g": round(ay / G, 2),
    }


# Speeds (m/s) at which `lateral_modes` checks the explicit substep: the low-speed blend to top speed.
MODE_SPEEDS = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0, 50.0, 70.0)


def lateral_modes(dt: float, p: VehicleParams | None = None, speeds=MODE_SPEEDS) -> list[dict]:
    """Stability of one explicit substep of dt seconds: for a car driving straight at each speed,
    the spectral radius of the substep's Jacobian in (v_y, r) (< 1: the lateral and yaw modes
    decay) and whether an eigenvalue is negative ("alternating": the mode changes sign from one
    substep to the next, where the step overshoots). docs/model.md, "Substeps"."""
    p = audi_tt_cup() if p is None else p

    def step(x, v):
        car = CarState(pos=jnp.zeros(2), yaw=jnp.float32(0), vx=v, vy=x[0], r=x[1],
                       steer=jnp.float32(0), ax=jnp.float32(0))
        n = substep(car, jnp.float32(0), jnp.float32(0), p, dt)
        return jnp.stack([n.vy, n.r])

    rows = []
    for v in speeds:
        ev = np.linalg.eigvals(np.asarray(jax.jacobian(step)(jnp.zeros(2), jnp.float32(v)), np.float64))
        rows.append({"v_mps": float(v), "spectral_radius": float(np.max(np.abs(ev))),
                     "alternating": bool(np.any((np.abs(ev.imag) < 1e-9) & (ev.real < -1e-3)))})
    return rows


# Published or reported figures (docs/model.md gives the sources).
PUBLISHED = {
    "zero_to_100_kmh_s": 4.5,  # estimates for the TT Cup 4.4-4.5 s
    "top_speed_kmh": 260.0,  # TCR-class cars of similar power: ~250-265 km/h
    "braking_100_0_m": 30.0,  # slick-shod race car with ABS, ~1.35 g: assumed
    "peak_lateral_g": 1.4,  # ~1.35-1.5 g for a slick-shod touring car, assumed
}


if __name__ == "__main__":
    import json

    print(json.dumps({"model": published_figures(), "published": PUBLISHED}, indent=2))
