"""The car's acceleration limits, derived from the simulator's own model, and the QSS speed profile.

Nothing here is typed in by hand: every limit is a numerical experiment on
`gtsjax.vehicle.dynamics.forces` with the given `VehicleParams`:

  * `a_fwd(v)`:   net longitudinal acceleration at full throttle, straight (power limit, launch
                  traction cap, front-axle grip, longitudinal load transfer solved as a fixed point,
                  drag and rolling resistance included);
  * `a_grip(v)`:  the same with unlimited power: the traction (front-axle grip) limit alone;
  * `a_coast(v)`: net acceleration with no pedal (drag + rolling, negative);
  * `a_brk(v)`:   net deceleration at full brake (ABS clips, load transfer, drag helping), > 0;
  * `a_lat(v)`:   the largest steady-state lateral acceleration: a steer sweep at constant speed
                  (the skidpad, solved rather than simulated): for each road-wheel angle up to
                  max_steer, Newton on dvx = dvy = dr = 0 for (vy, r, throttle/brake w) with
                  |w| <= 1, continued from the previous angle; a_lat is the peak of a_y = v r.
                  Downforce, lateral load transfer, load-sensitive friction, the steering lock
                  and the friction circle used by the throttle that holds the speed against
                  drag and cornering drag are therefore all included.
  * `ss_steer(v, f)`: the steady-state road-wheel angle at a_y = f * a_lat(v) (the AI's
                  feed-forward: the inverse of the car's steady-state cornering).

Speed profile (`speed_profile`): v_lat from v^2 |kappa| = a_lat(v) (bisection), capped at the top
speed (a_fwd(v) = 0); then a forward pass with the available acceleration
    a_acc(v, a_y) = min(a_fwd(v), a_grip(v) * e),   e = sqrt(1 - (a_y / a_lat(v))^2),
and a backward pass with the available deceleration a_dec(v, a_y) = a_brk(v) * e (a friction
ellipse on the grip-limited parts; at the lateral limit only a steady state is left, which the
a_lat solve already holds against drag). Each pass repeats round the closed loop until nothing
changes (two laps or more). The discrete scheme, per segment i -> i+1 of length ds_i:
    v_{i+1}^2 - v_i^2 <=  2 ds_i a_acc(v_i, v_i^2 |k_i|)
    v_i^2 - v_{i+1}^2 <=  2 ds_i a_dec(v_{i+1}, v_{i+1}^2 |k_{i+1}|)
    v_i^2 |k_i| <= a_lat(v_i),   v_i <= v_top
`check_profile` verifies exactly these. Lap time: sum 2 ds_i / (v_i + v_{i+1}).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.vehicle.dynamics import CarState, forces
from gtsjax.vehicle.params import VehicleParams, audi_tt_cup

V_GRID = np.arange(2.0, 101.0, 1.0)  # m/s: the speeds at which the limits are tabulated
F_GRID = np.linspace(0.0, 1.0, 11)  # fractions of a_lat(v) for the steady-state steer table
STEER_STEPS = 400  # road-wheel angles in the steady-state steer sweep


class Limits(NamedTuple):
    """Tabulated limits of one car (numpy float64). All (Nv,) on `v`, ss_steer (Nv, Nf) on (v, f).

    Accelerations in m/s^2: a_fwd, a_grip, a_coast (<= 0) are net accelerations; a_brk (> 0) is
    the net deceleration; a_lat (> 0) the lateral limit; ss_steer in rad (>= 0, left turn);
    ss_drag (>= 0): the extra deceleration of steady cornering at a_y = f a_lat(v) over going
    straight (cornering drag), which the engine must also overcome.
    v_top: top speed, m/s (first zero of a_fwd).
    """

    v: np.ndarray
    a_fwd: np.ndarray
    a_grip: np.ndarray
    a_coast: np.ndarray
    a_brk: np.ndarray
    a_lat: np.ndarray
    f: np.ndarray
    ss_steer: np.ndarray
    ss_drag: np.ndarray
    v_top: float

    def at(self, name: str, v):
        """Linear interpolation of table `name` at speeds v (clamped to the grid ends)."""
        return np.interp(v, self.v, getattr(self, name))


def _car(vx, vy=0.0, r=0.0, steer=0.0, ax=0.0) -> CarState:
    z = jnp.zeros_like(vx)
    return CarState(pos=jnp.stack([z, z], -1), yaw=z, vx=vx, vy=z + vy, r=z + r, steer=z + steer,
                    ax=z + ax)


def _straight(v, throttle, brake, p: VehicleParams):
    """Net longitudinal acceleration going straight at speed v; load transfer as a fixed point."""
    def body(_, ax):
        return forces(_car(v, ax=ax), 0.0, throttle, brake, p)[3]

    ax = jax.lax.fori_loop(0, 30, body, jnp.zeros_like(v))
    return forces(_car(v, ax=ax), 0.0, throttle, brake, p)[0]


def _ss_residual(z, v, steer, p: VehicleParams):
    """Steady-state residual for unknowns z = (vy, r, w) at speed v and road-wheel angle steer."""
    vy, r, w = z[0], z[1], z[2]
    # At a steady state dvx = 0, so the achieved body-frame accel fx/m equals -vy r.
    car = _car(v, vy=vy, r=r, steer=steer, ax=-vy * r)
    dvx, dvy, dr, _ = forces(car, steer, jnp.maximum(w, 0.0), jnp.maximum(-w, 0.0), p)
    return jnp.stack([dvx, dvy, dr])


_ss_jac = jax.jacfwd(_ss_residual)


def _steer_sweep(v, p: VehicleParams, n: int = STEER_STEPS):
    """Steady states along a slowly rising steer at constant speed v (the skidpad, solved).

    Newton (8 steps) on (vy, r, w) at each of n road-wheel angles in (0, max_steer], continued
    from the previous angle. Returns (steer, a_y, ok, hold), each (n,): a_y = v r; ok marks a
    converged steady state with |w| <= 1 on a branch continued without a failure from steer 0;
    hold = the net deceleration of that state with the pedal released.
    """
    steers = p.max_steer * jnp.arange(1, n + 1, dtype=jnp.float32) / n

    def newton(z, steer):
        def body(_, z):
            res = _ss_residual(z, v, steer, p)
            dz = jnp.linalg.solve(_ss_jac(z, v, steer, p) + 1e-9 * jnp.eye(3), -res)
            return z + dz
        z = jax.lax.fori_loop(0, 8, body, z)
        res = _ss_residual(z, v, steer, p)
        ok = (jnp.max(jnp.abs(res)) < 1e-3) & (jnp.abs(z[2]) <= 1.0) & jnp.all(jnp.isfinite(z))
        return z, ok

    def step(carry, steer):
        z, alive = carry
        z_new, ok = newton(z, steer)
        alive = alive & ok
        z = jnp.where(alive, z_new, z)
        # Longitudinal resistance of this cornering state with the pedal released (drag, rolling,
        # cornering drag of the steered front tyres, the v_y r term): what the engine must hold.
        car = _car(v, vy=z_new[0], r=z_new[1], steer=steer, ax=-z_new[0] * z_new[1])
        hold = -forces(car, steer, 0.0, 0.0, p)[0]
        return (z, alive), (v * z_new[1], alive, hold)

    z0 = jnp.stack([jnp.zeros_like(v), jnp.zeros_like(v), jnp.full_like(v, 0.02)])
    _, (ay, ok, hold) = jax.lax.scan(step, (z0, jnp.bool_(True)), steers)
    return steers, ay, ok, hold


@jax.jit
def _tables(p: VehicleParams, v):
    # "Unlimited": more drive force than any tyre can pass (front grip is ~12 kN), no power cap.
    unlimited = p.replace(power=jnp.float32(1e8), max_drive_force=jnp.float32(3e4))
    a_fwd = _straight(v, 1.0, 0.0, p)
    a_grip = _straight(v, 1.0, 0.0, unlimited)
    a_coast = _straight(v, 0.0, 0.0, p)
    a_brk = -_straight(v, 0.0, 1.0, p)
    # The lateral limit is a grip limit: the sweep runs on the car with unlimited power, so that
    # the throttle holding the speed costs front grip (friction circle) but power never binds;
    # the power the cornering costs is accounted for in the forward pass (ss_drag).
    steers, ay, ok, hold = jax.vmap(lambda vv: _steer_sweep(vv, unlimited))(v)
    return a_fwd, a_grip, a_coast, a_brk, steers, jnp.where(ok, ay, -jnp.inf), hold


def _params_key(p: VehicleParams) -> tuple:
    return tuple(float(np.asarray(x)) for x in jax.tree_util.tree_leaves(p))


@functools.lru_cache(maxsize=16)
def _limits_cached(key: tuple) -> Limits:
    leaves = [jnp.float32(x) for x in key]
    p = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(VehicleParams()), leaves)
    v = jnp.asarray(V_GRID, jnp.float32)
    a_fwd, a_grip, a_coast, a_brk, steers, ay, hold = (np.asarray(a, np.float64)
                                                        for a in _tables(p, v))
    # a_lat(v): the peak of the steady-state a_y(steer) curve; ss_steer and ss_drag: the rising
    # part of the curve, inverted, at fractions F_GRID of a_lat.
    k_peak = np.argmax(ay, axis=1)
    a_lat = ay[np.arange(len(V_GRID)), k_peak]
    if not np.all(np.isfinite(a_lat) & (a_lat > 0)):
        raise ValueError("no steady cornering state found at some speed: check the VehicleParams")
    steer = np.zeros((len(V_GRID), len(F_GRID)))
    drag = np.zeros((len(V_GRID), len(F_GRID)))
    for i in range(len(V_GRID)):
        k = k_peak[i] + 1
        rise = np.maximum.accumulate(np.concatenate([[0.0], ay[i, :k]]))
        steer[i] = np.interp(F_GRID * a_lat[i], rise, np.concatenate([[0.0], steers[i, :k]]))
        h = np.concatenate([[-a_coast[i]], hold[i, :k]])
        drag[i] = np.maximum(np.interp(F_GRID * a_lat[i], rise, h) + a_coast[i], 0.0)
    pos = a_fwd > 0
    if pos.all():
        v_top = float(V_GRID[-1])
    else:
        k = int(np.argmax(~pos))  # first speed with no net acceleration left
        v0, v1, a0, a1 = V_GRID[k - 1], V_GRID[k], a_fwd[k - 1], a_fwd[k]
        v_top = float(v0 + (v1 - v0) * a0 / (a0 - a1))
    return Limits(v=V_GRID.copy(), a_fwd=a_fwd, a_grip=a_grip, a_coast=a_coast, a_brk=a_brk,
                  a_lat=a_lat, f=F_GRID.copy(), ss_steer=np.maximum(steer, 0.0), ss_drag=drag,
                  v_top=v_top)


def vehicle_limits(p: VehicleParams | None = None) -> Limits:
    """The limits of car `p` (default: the Audi TT Cup), computed once per parameter set."""
    return _limits_cached(_params_key(audi_tt_cup() if p is None else p))


# ---------------------------------------------------------------------------- speed profile
def _e(lim: Limits, v, ay):
    return np.sqrt(np.clip(1.0 - (ay / lim.at("a_lat", v)) ** 2, 0.0, 1.0))


def cornering_drag(lim: Limits, v, ay):
    """Extra deceleration of steady cornering at speed v and lateral acceleration ay (bilinear)."""
    v = np.clip(np.asarray(v, np.float64), lim.v[0], lim.v[-1])
    f = np.clip(np.abs(ay) / lim.at("a_lat", v), 0.0, 1.0)
    dv = lim.v[1] - lim.v[0]
    df = lim.f[1] - lim.f[0]
    iv = np.clip(((v - lim.v[0]) / dv).astype(int), 0, len(lim.v) - 2)
    jf = np.clip((f / df).astype(int), 0, len(lim.f) - 2)
    tv = (v - lim.v[iv]) / dv
    tf = (f - lim.f[jf]) / df
    t = lim.ss_drag
    return ((1 - tv) * ((1 - tf) * t[iv, jf] + tf * t[iv, jf + 1])
            + tv * ((1 - tf) * t[iv + 1, jf] + tf * t[iv + 1, jf + 1]))


def a_acc(lim: Limits, v, ay):
    """Available net acceleration at speed v with lateral acceleration ay: the engine's surplus
    over drag and cornering drag, or the tyres' grip left inside the friction ellipse."""
    v = np.asarray(v, np.float64)
    return np.minimum(lim.at("a_fwd", v) - cornering_drag(lim, v, ay),
                      lim.at("a_grip", v) * _e(lim, v, np.abs(ay)))


def a_dec(lim: Limits, v, ay):
    """Available net deceleration (> 0) at speed v with lateral acceleration ay."""
    v = np.asarray(v, np.float64)
    return lim.at("a_brk", v) * _e(lim, v, np.abs(ay))


def cornering_speed(lim: Limits, kappa) -> np.ndarray:
    """Largest v with v^2 |kappa| <= a_lat(v), capped at the top speed (vectorised bisection)."""
    k = np.abs(np.asarray(kappa, np.float64))
    lo = np.zeros_like(k)
    hi = np.full_like(k, lim.v_top)
    top_ok = hi**2 * k <= lim.at("a_lat", hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ok = mid**2 * k <= lim.at("a_lat", mid)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return np.where(top_ok, lim.v_top, lo)


class Profile(NamedTuple):
    """A QSS speed profile on a closed line of N points.

    v: (N,) speed at each point, m/s; v_lat: (N,) the pure cornering limit; ds: (N,) length of
    segment i -> i+1, m; kappa: (N,) curvature of the line, 1/m; lap_time: s.
    """

    v: np.ndarray
    v_lat: np.ndarray
    ds: np.ndarray
    kappa: np.ndarray
    lap_time: float


def speed_profile(kappa, ds, lim: Limits, max_laps: int = 20) -> Profile:
    """Forward-backward QSS speed profile on a closed loop (see the module docstring).

    Args:
      kappa: (N,) signed curvature of the line at each point, 1/m.
      ds: (N,) length of segment i -> i+1 (the last one closes the loop), m.
      lim: limits from `vehicle_limits`.
    """
    kappa = np.asarray(kappa, np.float64)
    ds = np.asarray(ds, np.float64)
    n = len(kappa)
    v_lat = cornering_speed(lim, kappa)
    v = v_lat.copy()
    k = np.abs(kappa)
    # Per-point limits are re-evaluated only where a speed changed; the passes alternate until a
    # whole forward and a whole backward lap round the loop change nothing.
    for _ in range(max_laps):
        changed = False
        for i in range(n):  # forward: acceleration from point i to i + 1
            j = (i + 1) % n
            vi = v[i]
            cap = np.sqrt(max(vi * vi + 2.0 * ds[i] * float(a_acc(lim, vi, vi * vi * k[i])), 0.0))
            if cap < v[j] - 1e-12:
                v[j] = cap
                changed = True
        for i in range(n - 1, -1, -1):  # backward: braking from point i into i + 1
            j = (i + 1) % n
            vj = v[j]
            cap = np.sqrt(vj * vj + 2.0 * ds[i] * float(a_dec(lim, vj, vj * vj * k[j])))
            if cap < v[i] - 1e-12:
                v[i] = cap
                changed = True
        if not changed:
            break
    v_next = np.roll(v, -1)
    lap = float(np.sum(2.0 * ds / np.maximum(v + v_next, 1e-6)))
    return Profile(v=v, v_lat=v_lat, ds=ds, kappa=kappa, lap_time=lap)


def check_profile(prof: Profile, lim: Limits, rtol: float = 1e-6) -> dict:
    """Largest violations of each limit the profile was built from (<= 0 means none).

    Returns a dict of the worst excess of: lateral (v^2|k| - a_lat(v)), acceleration and
    deceleration (per segment, in m/s^2), and speed over v_top, each minus an rtol slack.
    """
    v, ds, k = prof.v, prof.ds, np.abs(prof.kappa)
    vn = np.roll(v, -1)
    kn = np.roll(k, -1)
    acc = (vn**2 - v**2) / (2.0 * ds)
    lat = v**2 * k - lim.at("a_lat", v) * (1 + rtol)
    fwd = acc - a_acc(lim, v, v**2 * k) - rtol * (1 + np.abs(acc))
    bwd = -acc - a_dec(lim, vn, vn**2 * kn) - rtol * (1 + np.abs(acc))
    return {"lateral": float(lat.max()), "accel": float(fwd.max()), "decel": float(bwd.max()),
            "top_speed": float((v - lim.v_top * (1 + rtol)).max())}
