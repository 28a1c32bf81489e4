"""A scripted driver's laps: the simulator working end to end, before any learning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.env import Env


def drive_laps(track, driver, laps: int = 1, pace: float = 1.0, max_steps: int | None = None,
               params=None, n_opponents: int = 0) -> dict:
    """One car driven by `driver` (a function (key, state, params) -> (G, C, 2)) for `laps` flying
    laps after its start. Returns lap times, wall contact and the largest |lateral offset|."""
    env = Env.for_track(track, n_sims=1, n_egos=1, n_opponents=n_opponents, driver=driver)
    length = float(track.length)
    if max_steps is None:
        max_steps = int((laps + 1.5) * length / 10.0 / 0.1)  # generous: 10 m/s average
    params = env.default_params(track, max_steps=max_steps + 1) if params is None else params
    state, _ = env.reset(jax.random.key(0), params)
    # Start on the centre line at the line, at rest.
    state = state.replace(car=state.car.replace(pos=track.xy[None, :1].repeat(env.n_cars, 1)[:, :env.n_cars],
                                                yaw=jnp.full((1, env.n_cars), jnp.arctan2(track.tangent[0, 1], track.tangent[0, 0])),
                                                vx=jnp.zeros((1, env.n_cars))),
                          s=jnp.zeros((1, env.n_cars)), idx=jnp.zeros((1, env.n_cars), jnp.int32),
                          pace=jnp.full((1, env.n_cars), pace))

    def body(st, key):
        act = driver(key, st, params)[:, 0]
        st, obs, rew, term, trunc, info = env.step(key, st, act, params)
        return st, (info["lap_time"][0], info["rho_w"][0], st.laps[0, 0])

    run = jax.jit(lambda st, k: jax.lax.scan(body, st, jax.random.split(k, max_steps)))
    state, (lap_t, rho_w, lap_count) = run(state, jax.random.key(1))
    lap_t = np.asarray(lap_t)
    times = [float(x) for x in lap_t[np.isfinite(lap_t)]][:laps]
    return {"track": track.name, "length_m": round(length, 1), "laps_completed": len(times),
            "lap_times_s": [round(t, 2) for t in times],
            "wall_contact_steps": int(np.sum(np.asarray(rho_w) > 0))}


def demo(track, laps: int = 1) -> dict:
    from gtsjax.bench.sim import bench_sim
    from gtsjax.opponents import scripted_driver

    out = drive_laps(track, scripted_driver, laps=laps)
    out["bench"] = bench_sim(track, configs=((4, 20, 1),), chunk=20, repeats=3)
    return out
