"""The racing world: n_sims x n_egos groups, each one learning car plus M opponents.

Layout: every per-car array has shape (G, C) with G = n_sims * n_egos groups and C = 1 + M cars;
car 0 of each group is the ego, cars 1..M are opponents driven by `Env.driver`. Cars of different
groups never touch or see each other (the paper's "4 simulators x 20 cars", with each learning car
in its own copy of the race). How many opponents take part is a traced mask (`active`), so a
curriculum switching from 0 to 1 opponent on an env built with M = 1 does not recompile.

API (pure functions, the env object holds no state):
  state, obs = env.reset(key, params)
  state, obs, reward, terminated, truncated, info = env.step(key, state, action, params)
obs: (G, 96); action: (G, 2) = (steer rad, throttle/brake); reward etc.: (G,).
Episodes are truncated after params.max_steps steps and reset inside the step (a fresh random
start each time); info["final_obs"] holds the observation before that reset, for bootstrapping.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gtsjax.contact import car_contact, footprint_corners, same_stretch, wall_clearance, wall_contact
from gtsjax.env.rewards import RewardParams, overtaking_reward, reward_wall_flag
from gtsjax.opponents.ai import ai_driver, line_heading
from gtsjax.opponents.scripted import DriverParams, default_driver_params
from gtsjax.sensors import lidar
from gtsjax.sensors.observation import CURV_TIMES, OBS_DIM
from gtsjax.track.geometry import Track, index_at, interp_at, pose_at, project_frame, wrap_progress
from gtsjax.vehicle.dynamics import CarState, substep
from gtsjax.vehicle.params import VehicleParams, audi_tt_cup

DT = 0.1  # control step, s (10 Hz, Table III)


@struct.dataclass
class ScenarioParams:
    """Start configuration, drawn fresh at every reset (all traced). M = env.n_opponents.

    n_active: number of opponents that take part (0 .. M).
    gaps: (M,) distance of each opponent ahead of the ego along the centre line, m.
    ego_speed: (2,) range of the ego's start speed, m/s.
    ego_lateral: fraction of the free half-width used for the ego's random lateral start.
    pace: (2,) range of the opponents' pace factor.
    opp_lateral: (2,) range of the opponents' lateral offset from their line, m.
    """

    n_active: jax.Array
    gaps: jax.Array
    ego_speed: jax.Array
    ego_lateral: jax.Array
    pace: jax.Array
    opp_lateral: jax.Array


def make_scenario(n_opponents_max: int, kind: str = "stage1") -> ScenarioParams:
    """Scenarios of the paper: stage1 (alone), stage2/stage3 (one car 200 m ahead), A (five cars
    ahead 50 m apart), B (five cars 200 m apart). `n_opponents_max` is the env's M."""
    table = {"stage1": (0, 0.0), "stage2": (1, 200.0), "stage3": (1, 200.0), "A": (5, 50.0),
             "B": (5, 200.0)}
    if kind not in table:
        raise ValueError(f"unknown scenario {kind!r}; expected one of {sorted(table)}")
    n, gap = table[kind]
    if n > n_opponents_max:
        raise ValueError(f"scenario {kind!r} needs {n} opponents, env has room for {n_opponents_max}")
    gaps = gap * (1.0 + jnp.arange(n_opponents_max, dtype=jnp.float32))
    f = jnp.float32
    return ScenarioParams(n_active=jnp.int32(n), gaps=gaps, ego_speed=jnp.array([0.0, 20.0], f),
                          ego_lateral=f(0.8), pace=jnp.array([1.0, 1.0], f),
                          opp_lateral=jnp.array([0.0, 0.0], f))


#: Bumped whenever a change to the car model, contact or sensors changes trajectories, so that a
#: recording can say which physics it ran (`gtsjax.run` `physics_version`). 1: up to session 28;
#: 2: session 29's lateral load-transfer cap and the crossover mask of contact and lidar.
PHYSICS_VERSION = 2


class StartsOverlapError(ValueError):
    """A scenario's cars would start on top of each other on this track (`check_starts_apart`)."""


def check_starts_apart(sc: ScenarioParams, track: Track, vehicle, kind: str) -> None:
    """StartsOverlapError (a ValueError) when two cars of a scenario would start on top of each other: the gaps wrap
    around a lap shorter than they reach (on an 800 m lap, B's 800 m gap puts car 4 on the ego)."""
    try:
        n, length, body = int(sc.n_active), float(track.length), 2.0 * float(vehicle.length)
        starts = np.concatenate([[0.0], np.asarray(sc.gaps[:n], np.float64)])
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError,
            jax.errors.TracerIntegerConversionError):
        return  # built under a trace (the trainer's `eval_shape` of its state): checked when built for real
    if n == 0:
        return
    apart = np.abs((starts[:, None] - starts[None, :] + 0.5 * length) % length - 0.5 * length)
    np.fill_diagonal(apart, np.inf)
    if apart.min() < body:
        a, b = np.unravel_index(np.argmin(apart), apart.shape)
        raise StartsOverlapError(f"scenario {kind!r} on track {track.name!r} ({length:.0f} m): cars {min(a, b)} and "
                         f"{max(a, b)} would start {apart.min():.1f} m apart (the gaps "
                         f"{', '.join(f'{g:.0f}' for g in starts[1:])} m wrap around the lap); "
                         f"expected starts at least {body:.1f} m apart: use a longer track")


@struct.dataclass
class EnvParams:
    """Everything traced that a curriculum or a sweep may change."""

    track: Track
    vehicle: VehicleParams
    reward: RewardParams
    scenario: ScenarioParams
    driver: DriverParams
    max_steps: jax.Array  # episode length in steps (1000 = 100 s at 10 Hz)


@struct.dataclass
class WorldState:
    """World state. Per-car fields (G, C); per-group fields (G,).

    car: CarState (G, C); idx: nearest centre-line index; s: cp(s) in [0, L); progress: wrapped
    progress since reset, m; active: car takes part; pace, lat_offset: driver parameters.
    prev_steer: (G,) the ego's previous steering command; t: (G,) step in episode.
    rho_w, rho_c: contact flags of the last step; wall_time, car_time: contact durations this
    episode, s. laps: line crossings since reset (forward minus backward); lap_clock, lap_dist,
    lap_wall: time, centre-line distance and wall-contact time since the current lap started;
    last_lap, best_lap: flying-lap times (inf until one is completed); last_lap_wall: wall-contact
    time during the last completed lap. A lap starts at the first forward crossing of s = 0 and
    ends at a forward crossing after at least 90 % of a lap of progress, so a car that jitters
    back and forth over the line never records a short "lap".
    """

    car: CarState
    idx: jax.Array
    s: jax.Array
    progress: jax.Array
    active: jax.Array
    pace: jax.Array
    lat_offset: jax.Array
    prev_steer: jax.Array
    t: jax.Array
    rho_w: jax.Array
    rho_c: jax.Array
    wall_time: jax.Array
    car_time: jax.Array
    laps: jax.Array
    lap_clock: jax.Array
    lap_dist: jax.Array
    lap_wall: jax.Array
    crossed: jax.Array
    last_lap: jax.Array
    best_lap: jax.Array
    last_lap_wall: jax.Array


def wall_window_for(spacing: float, substeps: int) -> int:
    """Search window (points each side) the substeps' wall projection needs on a track of this
    spacing (m): 0 (no search) while a substep at the preset's speed limit `v_max` (120 m/s, far
    above the car's ~70 m/s top speed, which leaves margin for the per-component clip and the
    inside of curves) moves a car at most one spacing, else enough points to cover its travel."""
    travel = VehicleParams().v_max * DT / substeps  # the preset's default, a Python float
    return 0 if travel <= spacing else int(np.ceil(travel / spacing)) + 1


@dataclasses.dataclass(frozen=True)
class Env:
    """Static configuration (shapes and functions); all numbers that may change live in EnvParams.

    n_sims x n_egos groups (default 4 x 20), n_opponents = M opponent slots per group.
    """

    n_sims: int = 4
    n_egos: int = 20
    n_opponents: int = 1
    # Physics substeps per 0.1 s step (20 ms each): the convergence study in docs/model.md
    # ("Substeps"); 10 until session 12, so older runs record their own (`TrainConfig.substeps`).
    substeps: int = 5
    lidar_window: int = 13  # boundary points each side searched by the lidar (2 m spacing -> 24 m)
    # Centre-line points each side searched by the substeps' wall contact; 0: no search
    # (`project_frame_near`), right while a substep moves a car at most one point spacing.
    # None (default): `wall_window_for(point_spacing, substeps)`, derived again whenever
    # `dataclasses.replace` changes either; the value used is `wall_search`.
    wall_window: int | None = None
    point_spacing: float = 2.0  # m, the track's centre-line spacing (`for_track` sets it)
    driver: Callable = ai_driver

    def __post_init__(self):
        if not (isinstance(self.substeps, (int, np.integer)) and self.substeps >= 1):
            raise ValueError(f"Env.substeps: expected an int >= 1, got {self.substeps!r}")

    @property
    def wall_search(self) -> int:
        """The wall contact's search window in use: `wall_window` if set, else derived."""
        if self.wall_window is not None:
            return self.wall_window
        return wall_window_for(self.point_spacing, self.substeps)

    @property
    def n_groups(self) -> int:
        return self.n_sims * self.n_egos

    @property
    def n_cars(self) -> int:
        return 1 + self.n_opponents

    observation_size: int = OBS_DIM
    action_size: int = 2

    def default_params(self, track: Track, scenario: str = "stage1", vehicle=None,
                       reward: RewardParams | None = None, driver: DriverParams | None = None,
                       max_steps: int = 1000, check_starts: bool = True) -> EnvParams:
        """`check_starts`: refuse a scenario whose cars would start on top of each other
        (`check_starts_apart`, a StartsOverlapError); off only to rebuild a recording's params."""
        vehicle = audi_tt_cup() if vehicle is None else vehicle
        sc = make_scenario(self.n_opponents, scenario)
        if check_starts:
            check_starts_apart(sc, track, vehicle, scenario)
        return EnvParams(
            track=track,
            vehicle=vehicle,
            reward=RewardParams.racing() if reward is None else reward,
            scenario=sc,
            # the opponents drive this car too: their line, speed profile and tables are its own
            driver=default_driver_params(track, vehicle) if driver is None else driver,
            max_steps=jnp.int32(max_steps),
        )

    @classmethod
    def for_track(cls, track: Track, **kw) -> "Env":
        """An Env whose lidar window covers 20 m, and whose wall contact keeps up with the car at
        its speed limit, on this track's spacing. `substeps=None` means the default."""
        if kw.get("substeps", 0) is None:
            del kw["substeps"]
        kw.setdefault("point_spacing", float(track.ds))
        return cls(lidar_window=lidar.window_for(float(track.ds)), **kw)

    # ------------------------------------------------------------------ reset
    def reset(self, key, params: EnvParams):
        """Fresh starts for every group. Returns (state, obs (G, 96))."""
        state = self._reset_state(key, params)
        return state, self._observe(state, params, jnp.zeros((self.n_groups, 2)))

    def _reset_state(self, key, params: EnvParams) -> WorldState:
        G, C, M = self.n_groups, self.n_cars, self.n_opponents
        tr, sc, vp = params.track, params.scenario, params.vehicle
        k_s, k_d, k_v, k_p, k_o = jax.random.split(key, 5)
        s_ego = jax.random.uniform(k_s, (G,), maxval=1.0) * tr.length
        s_all = (s_ego[:, None] + jnp.concatenate([jnp.zeros(1), sc.gaps])[None, :]) % tr.length
        # Lateral start: ego uniform in a fraction of the free half-width; opponents on their line.
        w_l = interp_at(tr, tr.w_left, s_ego)
        w_r = interp_at(tr, tr.w_right, s_ego)
        margin = 0.5 * vp.width + 0.3
        u = jax.random.uniform(k_d, (G,), minval=-1.0, maxval=1.0) * sc.ego_lateral
        d_ego = jnp.where(u > 0, u * (w_l - margin), u * (w_r - margin))
        lat_off = jax.random.uniform(k_o, (G, C), minval=sc.opp_lateral[0], maxval=sc.opp_lateral[1])
        lat_off = lat_off.at[:, 0].set(0.0)
        d_opp = interp_at(tr, params.driver.line_offset, s_all) + lat_off
        d_all = d_opp.at[:, 0].set(d_ego)
        pos, yaw = pose_at(tr, s_all, d_all)
        v_ego = jax.random.uniform(k_v, (G,), minval=sc.ego_speed[0], maxval=sc.ego_speed[1])
        pace = jax.random.uniform(k_p, (G, C), minval=sc.pace[0], maxval=sc.pace[1])
        pace = pace.at[:, 0].set(1.0)
        # Opponents start settled on their line: heading along the line (not the centre line),
        # yaw rate and steer of its curvature, 85 % of the profile speed. Started mid-corner at
        # the limit with zero yaw rate, a car would otherwise slide into the wall.
        dp = params.driver
        yaw_opp = yaw + line_heading(tr, dp.line_offset, s_all, d_opp, 0.5 * tr.ds)
        kap_line = interp_at(tr, tr.kappa if dp.line_kappa is None else dp.line_kappa, s_all)
        v_opp = 0.85 * pace * interp_at(tr, dp.speed, s_all)
        speed = v_opp.at[:, 0].set(v_ego)
        is_opp = jnp.arange(C)[None, :] > 0
        yaw = jnp.where(is_opp, yaw_opp, yaw)
        active = jnp.concatenate([jnp.ones((G, 1), bool),
                                  jnp.broadcast_to(jnp.arange(M) < sc.n_active, (G, M))], axis=1)
        # Inactive cars are parked far away so nothing can ever touch or see them.
        pos = jnp.where(active[..., None], pos, 1e6)
        car = CarState.at_rest(pos, yaw, speed)
        car = car.replace(r=jnp.where(is_opp, speed * kap_line, 0.0),
                          steer=jnp.where(is_opp, jnp.clip(vp.wheelbase * kap_line, -vp.max_steer, vp.max_steer), 0.0))
        z = jnp.zeros((G, C))
        inf = jnp.full((G, C), jnp.inf, jnp.float32)
        return WorldState(
            car=car, idx=index_at(tr, s_all), s=s_all, progress=z, active=active, pace=pace,
            lat_offset=lat_off, prev_steer=jnp.zeros(G), t=jnp.zeros(G, jnp.int32),
            rho_w=z, rho_c=z, wall_time=z, car_time=z, laps=jnp.zeros((G, C), jnp.int32),
            lap_clock=z, lap_dist=z, lap_wall=z, crossed=jnp.zeros((G, C), bool), last_lap=inf,
            best_lap=inf, last_lap_wall=z)

    # ------------------------------------------------------------------ step
    def step(self, key, state: WorldState, action, params: EnvParams):
        """One 0.1 s control step for the whole world, with auto-reset.

        Args:
          action: (G, 2) ego actions; clipped to range, NaN/inf replaced by 0 (counted in info).
        Returns:
          (state, obs (G, 96), reward (G,), terminated (G,), truncated (G,), info dict).
          A finished group's state and obs are already its fresh start; info["final_obs"] is the
          observation it finished with.
        """
        k_drv, k_reset = jax.random.split(key)
        new_state, obs, reward, terminated, truncated, info = self.transition(k_drv, state, action, params)
        done = truncated | terminated

        def do_reset(ns):
            fresh = self._reset_state(k_reset, params)
            merged = jax.tree_util.tree_map(
                lambda f, o: jnp.where(done.reshape(done.shape + (1,) * (f.ndim - 1)), f, o), fresh, ns)
            # a fresh start has no acceleration yet; the other groups' rows are discarded below
            obs_r = self._observe(merged, params, jnp.zeros((self.n_groups, 2)))
            return merged, jnp.where(done[:, None], obs_r, obs)

        new_state, obs = jax.lax.cond(jnp.any(done), do_reset, lambda ns: (ns, obs), new_state)
        return new_state, obs, reward, terminated, truncated, info

    def transition(self, key, state: WorldState, action, params: EnvParams):
        """`step` without the auto-reset: the state and obs after the step for every group, done
        or not (`truncated` still says who reached `params.max_steps`). For callers that reset
        by themselves (the brax adapter, whose wrappers own episodes): under `vmap`, `step`'s
        reset branch would run on every step. `key` drives the opponents only.
        """
        G, C = self.n_groups, self.n_cars
        tr, vp = params.track, params.vehicle
        action = jnp.asarray(action, jnp.float32).reshape(G, 2)
        finite = jnp.isfinite(action)
        n_bad = jnp.sum(~finite)
        action = jnp.where(finite, action, 0.0)
        ego_cmd = jnp.stack([jnp.clip(action[:, 0], -vp.max_steer, vp.max_steer),
                             jnp.clip(action[:, 1], -1.0, 1.0)], -1)
        if C > 1:
            opp_cmd = self.driver(key, state, params)[:, 1:]
            opp_cmd = jnp.where(jnp.isfinite(opp_cmd), opp_cmd, 0.0)
            cmd = jnp.concatenate([ego_cmd[:, None], opp_cmd], axis=1)
        else:
            cmd = ego_cmd[:, None]
        steer_cmd = jnp.clip(cmd[..., 0], -vp.max_steer, vp.max_steer)
        w_cmd = jnp.clip(cmd[..., 1], -1.0, 1.0)

        vel0 = state.car.world_velocity()
        dt = DT / self.substeps
        window = self.wall_search  # static: a Python int, resolved before tracing the substeps
        active = state.active
        # Pairs on one stretch of the track (not two branches of a crossover), from the step's
        # start: cars move at most ~12 m per step, far inside SAME_STRETCH_M.
        same = same_stretch(state.s, tr.length) if C > 1 else None

        def sub(_, carry):
            """One physics substep for all cars (G, C): car model, wall contact, car contact."""
            car, idx, wall_n, car_n = carry
            new = substep(car, steer_cmd, w_cmd, vp, dt)
            new, idx, _, _, hit_w = wall_contact(tr, new, idx, vp, window=window)
            hit_w = hit_w & active
            if C > 1:
                new, hit_c = car_contact(new, active, vp, same)  # parked cars take no part
            else:
                hit_c = jnp.zeros_like(hit_w)
            return new, idx, wall_n + hit_w, car_n + hit_c

        zero_n = jnp.zeros((G, C), jnp.int32)
        car, idx, wall_n, car_n = jax.lax.fori_loop(
            0, self.substeps, sub, (state.car, state.idx, zero_n, zero_n))
        # Parked (inactive) cars are integrated with the rest (they touch nothing) and put back
        # here, once per step: masking inside every substep was 117 kernels per step at 80 groups.
        car = jax.tree_util.tree_map(
            lambda a, b: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 2)), a, b), car, state.car)
        idx = jnp.where(active, idx, state.idx)
        s_new, d_new, idx, nrm, w_l, w_r = project_frame(tr, car.pos, idx, window=2)
        # The ego's footprint-to-wall distance at the step's end (the reward's wall margin).
        clearance = wall_clearance(d_new[:, 0], car.yaw[:, 0], nrm[:, 0], w_l[:, 0], w_r[:, 0], vp)
        ds = wrap_progress(s_new - state.s, tr.length) * active
        rho_w = (wall_n > 0).astype(jnp.float32)
        rho_c = (car_n > 0).astype(jnp.float32)

        # Laps: the first forward crossing of s = 0 starts the flying lap; a later forward crossing
        # after >= 90 % of a lap of progress ends it (and starts the next).
        fwd_cross = (ds > 0) & (s_new < state.s)
        bwd_cross = (ds < 0) & (s_new > state.s)
        lap_dist = state.lap_dist + ds
        full = lap_dist >= 0.9 * tr.length
        new_lap = fwd_cross & (~state.crossed | full)
        done_lap = fwd_cross & state.crossed & full
        # Time of the crossing inside the step, by linear interpolation of progress.
        frac = jnp.where(fwd_cross, (tr.length - state.s) / jnp.maximum(ds, 1e-6), 1.0)
        lap_time = state.lap_clock + frac * DT
        wall_step = wall_n * dt * active
        lap_wall = state.lap_wall + wall_step
        last_lap = jnp.where(done_lap, lap_time, state.last_lap)
        best_lap = jnp.where(done_lap, jnp.minimum(state.best_lap, lap_time), state.best_lap)
        lap_clock = jnp.where(new_lap, (1.0 - frac) * DT, state.lap_clock + DT)

        new_state = state.replace(
            car=car, idx=idx, s=s_new, progress=state.progress + ds,
            prev_steer=ego_cmd[:, 0], t=state.t + 1, rho_w=rho_w, rho_c=rho_c,
            wall_time=state.wall_time + wall_step, car_time=state.car_time + car_n * dt * active,
            laps=state.laps + fwd_cross.astype(jnp.int32) - bwd_cross.astype(jnp.int32),
            lap_clock=lap_clock, lap_dist=jnp.where(new_lap, s_new, lap_dist),
            lap_wall=jnp.where(new_lap, 0.0, lap_wall), crossed=state.crossed | new_lap,
            last_lap=last_lap, best_lap=best_lap,
            last_lap_wall=jnp.where(done_lap, lap_wall, state.last_lap_wall))

        # Body-frame acceleration of the ego over the step.
        acc_w = (car.world_velocity()[:, 0] - vel0[:, 0]) / DT
        cy, sy = jnp.cos(car.yaw[:, 0]), jnp.sin(car.yaw[:, 0])
        acc_b = jnp.stack([acc_w[:, 0] * cy + acc_w[:, 1] * sy, -acc_w[:, 0] * sy + acc_w[:, 1] * cy], -1)
        obs = self._observe(new_state, params, acc_b)

        speed = car.speed[:, 0]
        rho_w_reward = reward_wall_flag(rho_w[:, 0], clearance, params.reward.wall_margin)
        reward, term = overtaking_reward(
            ds[:, 0], rho_w_reward, rho_c[:, 0], speed, s_new[:, 0], s_new[:, 1:], ds[:, 1:],
            active[:, 1:].astype(jnp.float32), tr.length, params.reward)

        truncated = new_state.t >= params.max_steps
        terminated = jnp.zeros(G, bool)
        info = {
            "final_obs": obs,
            "n_nonfinite_actions": n_bad,
            "commands": jnp.stack([steer_cmd, w_cmd], -1),  # (G, C, 2) as applied, all cars
            "progress": ds[:, 0],
            "speed": speed,
            "rho_w": rho_w[:, 0],
            "rho_c": rho_c[:, 0],
            "rho_w_reward": rho_w_reward,  # rho_w as the reward charged it (wall margin)
            "wall_clearance": clearance,  # m, footprint to the nearer wall at the step's end
            "overtake_term": term,
            "wall_time": new_state.wall_time[:, 0],
            "car_time": new_state.car_time[:, 0],
            "lap_time": jnp.where(done_lap[:, 0], lap_time[:, 0], jnp.nan),
            "lap_wall_time": jnp.where(done_lap[:, 0], lap_wall[:, 0], jnp.nan),
            "episode_progress": new_state.progress[:, 0],
        }
        return new_state, obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------ observation
    def _observe(self, state: WorldState, params: EnvParams, acc_b):
        """The 96-dim observation of every ego (layout in sensors/observation.py)."""
        tr, vp = params.track, params.vehicle
        car = jax.tree_util.tree_map(lambda a: a[:, 0], state.car)
        G = self.n_groups
        tan = interp_at(tr, tr.tangent, state.s[:, 0])
        theta = car.yaw - jnp.arctan2(tan[:, 1], tan[:, 0])
        theta = jnp.arctan2(jnp.sin(theta), jnp.cos(theta))
        if self.n_cars > 1:
            others = footprint_corners(state.car.pos[:, 1:], state.car.yaw[:, 1:], vp)
            # Not the cars on another branch of a crossover: they pass over or under the ego.
            omask = state.active[:, 1:] & same_stretch(state.s[:, 1:], tr.length, ref=state.s[:, :1])[:, 0]
        else:
            others = jnp.zeros((G, 0, 4, 2))
            omask = jnp.zeros((G, 0), bool)
        dist = lidar.scan(tr, car.pos, car.yaw, state.idx[:, 0], others, omask, self.lidar_window)
        speed = jnp.maximum(car.speed, 1.0)
        curv = interp_at(tr, tr.kappa, state.s[:, 0:1] + jnp.asarray(CURV_TIMES, jnp.float32) * speed[:, None])
        z = jnp.zeros(G)
        return jnp.concatenate([
            jnp.stack([car.vx, car.vy, z, acc_b[:, 0], acc_b[:, 1], z, theta], -1),
            dist,
            jnp.stack([state.prev_steer, state.rho_w[:, 0], state.rho_c[:, 0]], -1),
            curv,
        ], axis=-1)


def adapter_world(track, num_envs: int, n_opponents: int, scenario: str, max_steps: int, substeps, reward, vehicle):
    """(Env, EnvParams) of `num_envs` groups (one simulator) on `track` (a name or a Track): the world
    the Gymnasium and brax adapters wrap, with their arguments checked (one clear ValueError)."""
    from gtsjax.track import get_track

    if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
        raise ValueError(f"num_envs: expected an int >= 1, got {num_envs!r}")
    if not (isinstance(max_steps, (int, np.integer)) and max_steps >= 1):
        raise ValueError(f"max_steps: expected an int >= 1, got {max_steps!r}")
    tr = get_track(track) if isinstance(track, str) else track
    env = Env.for_track(tr, n_sims=1, n_egos=int(num_envs), n_opponents=n_opponents, substeps=substeps)
    params = env.default_params(tr, scenario=scenario, reward=reward, vehicle=vehicle, max_steps=int(max_steps))
    return env, params
