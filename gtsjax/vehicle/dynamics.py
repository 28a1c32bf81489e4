"""Force-level dynamic single-track model with Pacejka tyres (docs/model.md, section "Car").

Body frame: x forward, y left, yaw rate r positive counter-clockwise. World pose (x, y, yaw).
All functions are elementwise over any leading batch shape `(...)`, so one call steps every car
of the world; no vmap is needed.

Per substep (explicit Euler, dt = 0.02 s by default: `Env.substeps` = 5 per 0.1 s step):
  1. steering actuator: first-order lag with a rate limit;
  2. axle loads: static + longitudinal transfer (from last substep's achieved a_x) + downforce;
     axle grip with load-sensitive friction, reduced by lateral load transfer;
  3. longitudinal forces: power-limited front-wheel drive, brake split, ABS-like clips;
  4. lateral forces: Pacejka magic formula on the slip angles, scaled by the friction circle;
  5. rigid-body equations, blended smoothly into a kinematic model below ~3 m/s;
  6. no reverse: v_x is clamped at 0 (braking stops the car, it never drives backwards).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from gtsjax.vehicle.params import G, RHO_AIR, VehicleParams


@struct.dataclass
class CarState:
    """Dynamic state of cars with batch shape (...).

    pos: (..., 2) world position of the CoG, m.   yaw: (...,) heading, rad.
    vx, vy: (...,) body-frame velocity, m/s.      r: (...,) yaw rate, rad/s.
    steer: (...,) actual road-wheel angle, rad.   ax: (...,) achieved longitudinal accel, m/s^2
    (lagged one substep, drives the load transfer).
    """

    pos: jax.Array
    yaw: jax.Array
    vx: jax.Array
    vy: jax.Array
    r: jax.Array
    steer: jax.Array
    ax: jax.Array

    @staticmethod
    def at_rest(pos, yaw, speed=None) -> "CarState":
        z = jnp.zeros_like(yaw)
        return CarState(pos=pos, yaw=yaw, vx=z if speed is None else speed, vy=z, r=z,
                        steer=z, ax=z)

    @property
    def speed(self):
        return jnp.sqrt(self.vx**2 + self.vy**2)

    def world_velocity(self):
        c, s = jnp.cos(self.yaw), jnp.sin(self.yaw)
        return jnp.stack([self.vx * c - self.vy * s, self.vx * s + self.vy * c], axis=-1)


def axle_grip(fz, dfz, p: VehicleParams):
    """Total peak force of an axle with load fz (N) and lateral transfer dfz (N).

    Each tyre has mu(Fz) = mu (1 + eps (Fz - Fz0)/Fz0); the sum over the two tyres of
    mu(Fz_i) Fz_i is lower for an uneven split when eps < 0, which is the grip cost of load transfer.
    The transfer is capped at half the axle load: then the inner tyre lifts and the outer one
    carries the whole axle (before the cap the outer tyre's load grew past the axle's, so grip
    rose with more transfer, and in a spin, where v_x r is large, both axles fell to 1 N);
    `lateral_transfer` moves what a lifted axle cannot take to the other one.
    """
    fz0 = p.mass * G / 4.0  # nominal tyre load
    dfz = jnp.clip(dfz, -0.5 * fz, 0.5 * fz)
    fl = 0.5 * fz + dfz
    fr = 0.5 * fz - dfz
    mu_l = p.mu * (1.0 + p.load_sens * (fl - fz0) / fz0)
    mu_r = p.mu * (1.0 + p.load_sens * (fr - fz0) / fz0)
    return jnp.maximum(mu_l * fl + mu_r * fr, 1.0)


def lateral_transfer(fz_f, fz_r, total, p: VehicleParams):
    """(dfz_f, dfz_r): the lateral load transfer `total` = m a_y h / track width (N) split between
    the axles, `roll_front` to the front, each at most half its axle's load (its inner tyre
    lifted). What a lifted axle cannot take moves to the other, since the roll moment m a_y h must
    be reacted by the two together; only with both inner tyres lifted is less reacted (the car
    would roll over). Before session 29 neither was capped (`axle_grip`)."""
    # Written so that with nothing capped the split is exactly roll_front * total and the rest.
    cap_f, cap_r = 0.5 * fz_f, 0.5 * fz_r
    want_r = (1 - p.roll_front) * total
    dfz_r = jnp.clip(want_r, -cap_r, cap_r)
    want_f = p.roll_front * total + (want_r - dfz_r)
    dfz_f = jnp.clip(want_f, -cap_f, cap_f)
    dfz_r = jnp.clip(dfz_r + (want_f - dfz_f), -cap_r, cap_r)  # what the front could not take either
    return dfz_f, dfz_r


def pacejka(alpha, d, fz, p: VehicleParams):
    """Magic formula lateral force; stiffness grows like sqrt(Fz) (B ~ 1/sqrt(Fz))."""
    fz_nom = p.mass * G / 2.0
    b = p.pac_b * jnp.sqrt(fz_nom / jnp.maximum(fz, 100.0))
    ba = b * alpha
    return d * jnp.sin(p.pac_c * jnp.arctan(ba - p.pac_e * (ba - jnp.arctan(ba))))


def forces(car: CarState, steer, throttle, brake, p: VehicleParams):
    """Tyre forces and the resulting body-frame accelerations.

    Returns (dvx, dvy, dr, ax_achieved); throttle, brake in [0, 1].
    """
    vx = jnp.maximum(car.vx, 0.0)
    q = 0.5 * RHO_AIR * vx**2
    downforce = q * p.lift_area
    L = p.wheelbase
    long_transfer = p.mass * car.ax * p.h_cg / L
    fz_f = jnp.maximum(p.mass * G * p.lr / L - long_transfer + p.aero_front * downforce, 100.0)
    fz_r = jnp.maximum(p.mass * G * p.lf / L + long_transfer + (1 - p.aero_front) * downforce, 100.0)
    ay = vx * car.r
    dfz_f, dfz_r = lateral_transfer(fz_f, fz_r, p.mass * ay * p.h_cg / p.track_width, p)
    d_f = axle_grip(fz_f, dfz_f, p)
    d_r = axle_grip(fz_r, dfz_r, p)

    # Longitudinal: power limit P*eta/v, capped by the launch traction cap; brakes fade to zero
    # near standstill so that braking stops the car and never pushes it backwards.
    stop = jnp.tanh(vx / 0.5)
    f_drive = throttle * jnp.minimum(p.max_drive_force, p.power * p.driveline_eff / jnp.maximum(vx, 1.0))
    f_brake = brake * p.max_brake_force * stop
    fx_f = jnp.clip(f_drive - p.brake_front * f_brake, -p.abs_front * d_f, d_f)
    fx_r = jnp.maximum(-(1 - p.brake_front) * f_brake, -p.abs_rear * d_r)

    # Lateral: slip angles, Pacejka, friction circle.
    vx_s = jnp.maximum(vx, 0.5)
    alpha_f = steer - jnp.arctan2(car.vy + p.lf * car.r, vx_s)
    alpha_r = -jnp.arctan2(car.vy - p.lr * car.r, vx_s)
    circ_f = jnp.sqrt(jnp.clip(1.0 - (fx_f / d_f) ** 2, 0.0, 1.0))
    circ_r = jnp.sqrt(jnp.clip(1.0 - (fx_r / d_r) ** 2, 0.0, 1.0))
    fy_f = pacejka(alpha_f, d_f, fz_f, p) * circ_f
    fy_r = pacejka(alpha_r, d_r, fz_r, p) * circ_r

    drag = q * p.drag_area
    rolling = p.rolling_coeff * (p.mass * G + downforce) * stop
    cs, sn = jnp.cos(steer), jnp.sin(steer)
    fx_body = fx_f * cs - fy_f * sn + fx_r - drag - rolling
    fy_body = fx_f * sn + fy_f * cs + fy_r
    dvx = fx_body / p.mass + car.vy * car.r
    dvy = fy_body / p.mass - vx * car.r
    dr = (p.lf * (fy_f * cs + fx_f * sn) - p.lr * fy_r) / p.inertia_z
    return dvx, dvy, dr, fx_body / p.mass


def substep(car: CarState, steer_cmd, w, p: VehicleParams, dt: float) -> CarState:
    """Advance cars by dt seconds under steering command (rad) and throttle/brake w in [-1, 1].

    Inputs must already be finite and in range (the env sanitises them).
    """
    # Steering actuator: lag towards the command, rate-limited.
    rate = jnp.clip((steer_cmd - car.steer) / p.steer_tau, -p.steer_rate, p.steer_rate)
    steer = jnp.clip(car.steer + dt * rate, -p.max_steer, p.max_steer)
    throttle = jnp.maximum(w, 0.0)
    brake = jnp.maximum(-w, 0.0)

    dvx, dvy, dr, ax = forces(car, steer, throttle, brake, p)
    vx_dyn = car.vx + dt * dvx
    vy_dyn = car.vy + dt * dvy
    r_dyn = car.r + dt * dr
    vx = jnp.clip(vx_dyn, 0.0, p.v_max)  # no reverse gear

    # Low-speed blend into the kinematic model (no slip), where explicit Euler on the dynamic
    # model would need tiny steps. A smoothstep (C1) rather than tanh: exactly kinematic below
    # v_blend - 2 width (a car at rest stays at rest) and exactly dynamic above v_blend + 2 width.
    u = jnp.clip((vx - p.v_blend + 2.0 * p.v_blend_width) / (4.0 * p.v_blend_width), 0.0, 1.0)
    lam = u * u * (3.0 - 2.0 * u)
    tan_d = jnp.tan(steer)
    vy_kin = vx * tan_d * p.lr / p.wheelbase
    r_kin = vx * tan_d / p.wheelbase
    vy = jnp.clip(lam * vy_dyn + (1 - lam) * vy_kin, -p.v_max, p.v_max)
    r = jnp.clip(lam * r_dyn + (1 - lam) * r_kin, -10.0, 10.0)

    # Pose: integrate with the new velocities (semi-implicit Euler).
    yaw = car.yaw + dt * r
    yaw = (yaw + jnp.pi) % (2 * jnp.pi) - jnp.pi  # keep the angle bounded
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    vel = jnp.stack([vx * c - vy * s, vx * s + vy * c], axis=-1)
    pos = car.pos + dt * vel
    return CarState(pos=pos, yaw=yaw, vx=vx, vy=vy, r=r, steer=steer, ax=ax)
