"""The model against the car's published figures: 0-100 km/h, top speed, braking, lateral g.

`gtsjax figures` (or `python -m gtsjax.vehicle.figures`) prints them; docs/model.md records the
result next to the published values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.vehicle.dynamics import CarState, forces, substep
from gtsjax.vehicle.params import G, VehicleParams, audi_tt_cup

DT = 0.01


def _run(car, steer, w, p, n):
    def body(c, _):
        c = substep(c, steer, w, p, DT)
        return c, (c.vx, c.vy, c.r, c.pos)

    return jax.lax.scan(body, car, None, length=n)


@jax.jit
def _accel_trace(p):
    car = CarState.at_rest(jnp.zeros(2), jnp.zeros(()))
    _, (vx, *_rest) = _run(car, 0.0, 1.0, p, 9000)  # 90 s full throttle
    return vx


@jax.jit
def _brake_trace(p):
    car = CarState.at_rest(jnp.zeros(2), jnp.zeros(()), speed=jnp.asarray(100 / 3.6))
    _, (vx, _vy, _r, pos) = _run(car, 0.0, -1.0, p, 1000)
    return vx, pos


@jax.jit
def _skidpad(p, speed):
    """Constant-speed cornering with a slowly rising steer; returns the peak lateral acceleration
    (total body-frame lateral force / mass, averaged over 0.5 s so transients do not count)."""
    car = CarState.at_rest(jnp.zeros(2), jnp.zeros(()), speed=speed)

    def body(c, i):
        steer = 0.15 * i / 3000.0
        c = substep(c, steer, 0.0, p, DT)
        c = c.replace(vx=speed)  # an ideal speed controller: only the lateral limit is measured
        dvx, dvy, dr, _ = forces(c, c.steer, 0.0, 0.0, p)
        return c, dvy + c.vx * c.r

    _, ay = jax.lax.scan(body, car, jnp.arange(3000.0))
    smooth = jnp.convolve(jnp.abs(ay), jnp.ones(50) / 50.0, mode="valid")
    return jnp.max(smooth)


def published_figures(p: VehicleParams | None = None) -> dict:
    """Model figures for comparison with the published ones (see `PUBLISHED`)."""
    p = audi_tt_cup() if p is None else p
    vx = np.asarray(_accel_trace(p))
    t = np.arange(1, len(vx) + 1) * DT
    t100 = float(t[np.argmax(vx >= 100 / 3.6)]) if (vx >= 100 / 3.6).any() else float("nan")
    t200 = float(t[np.argmax(vx >= 200 / 3.6)]) if (vx >= 200 / 3.6).any() else float("nan")
    bvx, bpos = (np.asarray(a) for a in _brake_trace(p))
    stop = int(np.argmax(bvx <= 1e-3))
    brake_dist = float(bpos[stop, 0])
    ay = max(float(_skidpad(p, jnp.asarray(v))) for v in (20.0, 30.0, 45.0))
    return {
        "zero_to_100_kmh_s": round(t100, 2),
        "zero_to_200_kmh_s": round(t200, 2),
        "top_speed_kmh": round(float(vx.max()) * 3.6, 1),
        "braking_100_0_m": round(brake_dist, 1),
        "peak_lateral_g": round(ay / G, 2),
    }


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
