"""The built-in AI: tracks the minimum-curvature line at a pace factor of the QSS speed profile.

`ai_driver(key, state, params) -> (G, C, 2)` is a pure JAX driver (the env calls it inside the
jitted step for every car; the env uses columns 1.. for the opponents). Per car:

Lateral (a path-following controller in curvature, with feed-forward):
  * predict the pose `delay` seconds ahead (the steering lag plus the 0.1 s hold of a command);
  * reference: the racing line shifted by the car's `state.lat_offset`, at the predicted s;
  * curvature command  k = k_line(s_p) + 2 e_y / l^2 + 2 e_psi / l, with lookahead
    l = max(lookahead_min, lookahead_time * v), e_y the lateral and e_psi the course-angle error
    (this is pure pursuit linearised about the line, plus the line's own curvature so that it
    tracks at the limit without cutting corners);
  * steer = the car's steady-state road-wheel angle for a_y = v^2 k at speed v (table from
    `limits.vehicle_limits`, i.e. the inverse of the model's own steady-state cornering,
    understeer included), never less than the kinematic angle atan(L k).
Longitudinal:
  * v_ref = state.pace * speed(s + t_speed v), where `DriverParams.speed` is already the QSS
    profile times the AI's own pace (`ai_driver_params(pace=...)`); desired acceleration =
    the profile's own acceleration (feed-forward) + speed_gain * (v_ref - v);
  * a car ahead in the same group and in this car's path (lateral overlap with its line or its
    current position) caps the speed at sqrt(v_ahead^2 + 2 b gap'), gap' = gap - gap_min -
    headway * v, so it brakes in time and never runs into the back of a slower car;
  * the desired acceleration becomes throttle or brake through the car's drive and brake forces
    (VehicleParams) over the model's coasting resistance (table).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gtsjax.opponents.limits import Limits, speed_profile, vehicle_limits
from gtsjax.opponents.raceline import DEFAULT_MARGIN, racing_line
from gtsjax.opponents.scripted import DriverParams
from gtsjax.track.geometry import Track, interp_at, project, wrap_progress
from gtsjax.vehicle.params import VehicleParams, audi_tt_cup

# The AI's default pace factor on the QSS profile: about 8 % slower than the QSS lap on
# expressway, as the paper's GT Sport AI is to its best agent (86.9 s vs 80.1 s). docs/ai.md
# records the measurement that set it.
DEFAULT_PACE = 0.93
SPIN_SIDESLIP = 0.3  # rad: a sideslip angle |atan(vy / vx)| above this counts as a spin


@struct.dataclass
class AITables:
    """The AI's car model tables and gains (all traced). Nv speeds, Nf lateral fractions.

    v0, dv: speed grid start and step, m/s. a_lat: (Nv,) lateral limit, m/s^2. a_coast: (Nv,)
    net coasting acceleration (< 0). a_brk: (Nv,) full-brake net deceleration (> 0). ss_steer: (Nv, Nf) steady-state steer at a_y = f a_lat(v),
    f = linspace(0, 1, Nf), rad. delay: pose prediction time, s. t_speed: speed preview, s.
    follow_decel: b, m/s^2; follow_gap: gap_min, m (bumper to bumper); follow_headway: s;
    follow_range: cars further ahead than this are ignored, m; lat_clear: extra lateral clearance
    for "in my path", m. yaw_gain: steer per yaw-rate error, rad per rad/s.
    """

    v0: jax.Array
    dv: jax.Array
    a_lat: jax.Array
    a_coast: jax.Array
    a_brk: jax.Array
    ss_steer: jax.Array
    delay: jax.Array = 0.1
    t_speed: jax.Array = 0.2
    follow_decel: jax.Array = 6.0
    follow_gap: jax.Array = 4.0
    follow_headway: jax.Array = 0.4
    follow_range: jax.Array = 150.0
    lat_clear: jax.Array = 0.4
    yaw_gain: jax.Array = 0.15


def tables_from_limits(lim: Limits) -> AITables:
    f = jnp.float32
    return AITables(v0=f(lim.v[0]), dv=f(lim.v[1] - lim.v[0]), a_lat=jnp.asarray(lim.a_lat, f),
                    a_coast=jnp.asarray(lim.a_coast, f), a_brk=jnp.asarray(lim.a_brk, f),
                    ss_steer=jnp.asarray(lim.ss_steer, f),
                    delay=f(0.1), t_speed=f(0.2), follow_decel=f(6.0), follow_gap=f(4.0),
                    follow_headway=f(0.4), follow_range=f(150.0), lat_clear=f(0.4), yaw_gain=f(0.15))


def qss_profile(track: Track, vehicle: VehicleParams | None = None, margin: float = DEFAULT_MARGIN):
    """(RacingLine, Limits, Profile) of `track` for the car (QSS profile at pace 1)."""
    vehicle = audi_tt_cup() if vehicle is None else vehicle
    line = racing_line(track, car_width=float(vehicle.width), margin=margin)
    lim = vehicle_limits(vehicle)
    return line, lim, speed_profile(line.kappa, line.ds, lim)


def ai_driver_params(track: Track, vehicle: VehicleParams | None = None,
                     pace: float = DEFAULT_PACE, margin: float = DEFAULT_MARGIN) -> DriverParams:
    """DriverParams for `ai_driver`: racing line offsets, the QSS profile times `pace`, tables.

    `pace` is the AI's own pace factor (built into `speed`); each car's `state.pace` multiplies
    on top (1.0 = this AI).
    """
    line, lim, prof = qss_profile(track, vehicle, margin)
    f = jnp.float32
    return DriverParams(line_offset=jnp.asarray(line.offset, f),
                        speed=jnp.asarray(pace * prof.v, f),
                        lookahead_min=f(6.0), lookahead_time=f(0.4), speed_gain=f(2.0),
                        line_kappa=jnp.asarray(line.kappa, f), ai=tables_from_limits(lim))


def _table1(tab: AITables, arr, v):
    u = jnp.clip((v - tab.v0) / tab.dv, 0.0, arr.shape[0] - 1.0)
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, arr.shape[0] - 2)
    t = u - i0
    return arr[i0] * (1 - t) + arr[i0 + 1] * t


def _steer_table(tab: AITables, v, frac):
    nv, nf = tab.ss_steer.shape
    u = jnp.clip((v - tab.v0) / tab.dv, 0.0, nv - 1.0)
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, nv - 2)
    tu = u - i0
    w = jnp.clip(frac, 0.0, 1.0) * (nf - 1)
    j0 = jnp.clip(jnp.floor(w).astype(jnp.int32), 0, nf - 2)
    tw = w - j0
    t = tab.ss_steer
    return ((1 - tu) * ((1 - tw) * t[i0, j0] + tw * t[i0, j0 + 1])
            + tu * ((1 - tw) * t[i0 + 1, j0] + tw * t[i0 + 1, j0 + 1]))


def line_heading(track: Track, line_offset, s, off, h):
    """Heading of a line d = line_offset(s) (here offset to `off`) relative to the centre-line
    tangent at arc length s: atan(d'(s) / (1 - kappa(s) off)), d' by central differences over +-h m."""
    dal = (interp_at(track, line_offset, s + h) - interp_at(track, line_offset, s - h)) / (2 * h)
    return jnp.arctan2(dal, 1.0 - interp_at(track, track.kappa, s) * off)


def ai_commands(track: Track, dp: DriverParams, vp: VehicleParams, car, s, idx, lat_offset, pace,
                active):
    """Commands (..., C, 2) for cars of batch shape (..., C) (same group = same leading index)."""
    tab: AITables = dp.ai
    line_kappa = dp.line_kappa if dp.line_kappa is not None else track.kappa
    v = car.speed
    vx = jnp.maximum(car.vx, 1.0)
    _, d, _ = project(track, car.pos, idx, window=2)
    course = car.yaw + jnp.arctan2(car.vy, vx)

    # ---- lateral: predicted pose, reference on the (shifted) line, curvature command
    td = tab.delay
    tan = interp_at(track, track.tangent, s)
    psi_c = jnp.arctan2(tan[..., 1], tan[..., 0])
    rel_course = jnp.arctan2(jnp.sin(course - psi_c), jnp.cos(course - psi_c))
    s_p = s + td * v * jnp.cos(rel_course)
    d_p = d + td * v * jnp.sin(rel_course)
    course_p = course + td * car.r
    off = interp_at(track, dp.line_offset, s_p) + lat_offset
    h = 1.0
    tan_p = interp_at(track, track.tangent, s_p)
    psi_line = jnp.arctan2(tan_p[..., 1], tan_p[..., 0]) + line_heading(track, dp.line_offset, s_p, off, h)
    e_y = off - d_p
    e_psi = psi_line - course_p
    e_psi = jnp.arctan2(jnp.sin(e_psi), jnp.cos(e_psi))
    look = jnp.maximum(dp.lookahead_min, dp.lookahead_time * v)
    k_ff = interp_at(track, line_kappa, s_p)
    k_cmd = k_ff + 2.0 * e_y / look**2 + 2.0 * e_psi / look
    ay = v**2 * jnp.abs(k_cmd)
    a_lat = _table1(tab, tab.a_lat, v)
    frac = ay / a_lat
    k_max = a_lat / jnp.maximum(v, 1.0) ** 2
    mag = (_steer_table(tab, v, frac) + vp.wheelbase * jnp.maximum(jnp.abs(k_cmd) - k_max, 0.0))
    mag = jnp.maximum(mag, jnp.arctan(vp.wheelbase * jnp.abs(k_cmd)))
    # Yaw-rate feedback on top of the feed-forward: the steady-state table is exact only at a
    # steady state; braking into a corner (load on the front) makes the car turn in harder.
    r_des = v * k_cmd
    steer = jnp.sign(k_cmd) * mag + tab.yaw_gain * (r_des - car.r)
    steer = jnp.clip(steer, -vp.max_steer, vp.max_steer)

    # ---- longitudinal: profile with feed-forward, capped by cars ahead in the path
    s_v = s + tab.t_speed * v
    v_ref = pace * interp_at(track, dp.speed, s_v)
    vp2 = pace**2 * (interp_at(track, dp.speed, s_v + h) ** 2 - interp_at(track, dp.speed, s_v - h) ** 2)
    a_ff = vp2 / (4.0 * h)
    a_des = a_ff + dp.speed_gain * (v_ref - v)

    # Cars ahead in the same group: gap along the track and lateral overlap with my path.
    ds = wrap_progress(s[..., None, :] - s[..., :, None], track.length)  # [i, j] = s_j - s_i
    d_j = d[..., None, :]
    # My path at car j's position: the line offset there (one lookup per car) plus my own shift.
    off_at_j = interp_at(track, dp.line_offset, s)[..., None, :] + lat_offset[..., :, None]
    lat_sep = jnp.minimum(jnp.abs(d_j - off_at_j), jnp.abs(d_j - d[..., :, None]))
    n = s.shape[-1]
    ahead = ((ds > 0.0) & (ds < tab.follow_range) & (lat_sep < vp.width + tab.lat_clear)
             & active[..., None, :] & active[..., :, None] & ~jnp.eye(n, dtype=bool))
    gap = ds - vp.length - tab.follow_gap - tab.follow_headway * v[..., :, None]
    v_j = v[..., None, :]
    v_cap = jnp.sqrt(jnp.maximum(v_j**2 + 2.0 * tab.follow_decel * gap, 0.0))
    v_cap = jnp.min(jnp.where(ahead, v_cap, jnp.inf), axis=-1)
    a_follow = dp.speed_gain * (v_cap - v)
    a_des = jnp.minimum(a_des, a_follow)
    # Lateral first: braking only as hard as the friction ellipse leaves room for the cornering
    # that is being asked for (otherwise the braked front axle understeers off the line).
    ell = jnp.sqrt(jnp.clip(1.0 - (ay / a_lat) ** 2, 0.0, 1.0))
    a_des = jnp.maximum(a_des, -jnp.maximum(_table1(tab, tab.a_brk, v) * ell, 1.0))

    a_coast = _table1(tab, tab.a_coast, v)
    f_drive = jnp.minimum(vp.max_drive_force, vp.power * vp.driveline_eff / jnp.maximum(v, 1.0))
    w_thr = vp.mass * (a_des - a_coast) / f_drive
    w_brk = vp.mass * (a_des - a_coast) / vp.max_brake_force
    w = jnp.clip(jnp.where(a_des >= a_coast, w_thr, w_brk), -1.0, 1.0)
    return jnp.stack([steer, w], axis=-1)


def ai_driver(key, state, params):
    """The built-in AI for every car of the world. Returns (G, C, 2) (steer rad, throttle/brake).

    Needs `params.driver` from `ai_driver_params` (line, profile and tables)."""
    del key
    dp = params.driver
    if dp.ai is None:
        raise ValueError("ai_driver needs params.driver = ai_driver_params(track, vehicle)")
    return ai_commands(params.track, dp, params.vehicle, state.car, state.s, state.idx,
                       state.lat_offset, state.pace, state.active)


# ---------------------------------------------------------------------------- laps
@functools.lru_cache(maxsize=8)
def _runner(env, n_steps: int):
    """A jitted lax.scan of n_steps env steps, every car driven by env.driver (cached per env)."""
    driver = env.driver

    def body(carry, key):
        st, params = carry
        track, dp = params.track, params.driver
        act = driver(key, st, params)[:, 0]
        st, _, _, _, _, _ = env.step(key, st, act, params)
        _, d, _ = project(track, st.car.pos, st.idx, window=2)
        d_ref = interp_at(track, dp.line_offset, st.s) + st.lat_offset
        tan = interp_at(track, track.tangent, st.s)
        dpsi = jnp.abs(jnp.arctan2(st.car.vy, jnp.maximum(st.car.vx, 0.1)))  # sideslip angle
        dyaw = st.car.yaw - jnp.arctan2(tan[..., 1], tan[..., 0])
        dyaw = jnp.arctan2(jnp.sin(dyaw), jnp.cos(dyaw))
        out = (st.laps[0], st.last_lap[0], jnp.abs(d - d_ref)[0], dpsi[0], st.car.speed[0],
               st.s[0], (d - d_ref)[0], st.rho_w[0], d[0], dyaw[0])
        return (st, params), out

    def run(state, key, params):
        (state, _), out = jax.lax.scan(body, (state, params), jax.random.split(key, n_steps))
        return state, out

    return jax.jit(run)


def drive_laps(track: Track, driver_params: DriverParams, laps: int = 1, *, driver=None,
               n_cars: int = 1, gap: float = 60.0, paces=None, lat_offsets=None,
               vehicle: VehicleParams | None = None, lead_in: float = 150.0,
               max_time: float | None = None, trace: bool = False,
               substeps: int | None = None) -> dict:
    """Drive `n_cars` cars of one group with `driver` (default `ai_driver`) for `laps` flying laps.

    Car 0 starts `lead_in` m before the line on its line at its profile speed (a flying start);
    car k starts k * gap m AHEAD of it. The run is one jitted lax.scan over env steps.
    Returns per car: lap times (flying laps, the first crossing starts the clock), wall and car
    contact time over the whole run, max |lateral error| from the line, the largest sideslip
    angle and spin (sideslip above SPIN_SIDESLIP, or below 3 m/s after the start).
    `substeps`: physics substeps per step (None: the env's default).
    """
    from gtsjax.env.world import DT, Env

    driver = ai_driver if driver is None else driver
    vehicle = audi_tt_cup() if vehicle is None else vehicle
    env = Env.for_track(track, n_sims=1, n_egos=1, n_opponents=n_cars - 1, driver=driver, substeps=substeps)
    length = float(track.length)
    vmean = max(float(np.mean(np.asarray(driver_params.speed))), 5.0)
    if max_time is None:
        max_time = (laps * length + lead_in + gap * n_cars) / (0.6 * vmean) + 10.0
    n_steps = int(max_time / DT)
    params = env.default_params(track, vehicle=vehicle, driver=driver_params, max_steps=2**30)
    state, _ = env.reset(jax.random.key(0), params)
    C = env.n_cars
    paces = jnp.ones(C) if paces is None else jnp.asarray(paces, jnp.float32)
    lat_off = jnp.zeros(C) if lat_offsets is None else jnp.asarray(lat_offsets, jnp.float32)
    from gtsjax.track.geometry import index_at, pose_at
    from gtsjax.vehicle.dynamics import CarState

    s0 = (-lead_in + gap * jnp.arange(C)) % track.length
    d0 = interp_at(track, driver_params.line_offset, s0) + lat_off
    pos, yaw = pose_at(track, s0, d0)
    v0 = paces * interp_at(track, driver_params.speed, s0)
    car = CarState.at_rest(pos[None], yaw[None], v0[None])
    z = jnp.zeros((1, C))
    state = state.replace(car=car, s=s0[None], idx=index_at(track, s0)[None], pace=paces[None],
                          lat_offset=lat_off[None], active=jnp.ones((1, C), bool),
                          progress=z, laps=jnp.zeros((1, C), jnp.int32), lap_clock=z,
                          crossed=jnp.zeros((1, C), bool), last_lap=jnp.full((1, C), jnp.inf),
                          best_lap=jnp.full((1, C), jnp.inf), wall_time=z, car_time=z)

    run = _runner(env, n_steps)
    state, (lap_n, last_lap, lat_err, dpsi, speed, s_tr, e_tr, w_tr, d_tr, yaw_tr) = run(
        state, jax.random.key(1), params)
    lap_n, last_lap, lat_err, dpsi, speed = (np.asarray(a) for a in (lap_n, last_lap, lat_err,
                                                                     dpsi, speed))
    cars = []
    for c in range(C):
        inc = np.flatnonzero(np.diff(np.concatenate([[0], lap_n[:, c]])) > 0)
        times = [float(last_lap[t, c]) for t in inc[1:]][:laps]
        # Steps until the last counted lap (or the whole run) for the error statistics.
        end = int(inc[len(times)]) + 1 if len(times) and len(inc) > len(times) else n_steps
        settle = min(20, end)
        cars.append({
            "laps_completed": len(times),
            "lap_times_s": [round(t, 3) for t in times],
            "wall_contact_s": round(float(state.wall_time[0, c]), 3),
            "car_contact_s": round(float(state.car_time[0, c]), 3),
            "max_lateral_error_m": round(float(lat_err[:end, c].max()), 3),
            "mean_lateral_error_m": round(float(lat_err[:end, c].mean()), 3),
            "max_sideslip_rad": round(float(dpsi[:end, c].max()), 4),
            "spin": bool((dpsi[:end, c].max() > SPIN_SIDESLIP)
                         or (speed[settle:end, c].min(initial=99.0) < 3.0)),
        })
    out = {"track": track.name, "length_m": round(length, 1), "steps": n_steps, "substeps": env.substeps,
           "cars": cars}
    if trace:
        out["trace"] = {"s": np.asarray(s_tr), "lat_err": np.asarray(e_tr), "speed": speed,
                        "wall": np.asarray(w_tr), "laps": lap_n, "d": np.asarray(d_tr),
                        "dyaw": np.asarray(yaw_tr)}
    return out
